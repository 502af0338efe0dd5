"""Learning at scale: ``python -m deepcq.bench learning [--json PATH]``.

Steps to goal of independent, GPCQ and GPCQwU (tabular, and ``NAME-mlp`` rows) with real
prelearning on generated mazes, against the exact optimum (:func:`deepcq.envs.solve.min_joint_steps`)
where the joint search fits, else the lower bound (longest single-agent shortest path).
Rows name a method on a backend as in the scaling study (:func:`deepcq.studies.scaling.parse_row`).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import yaml

from deepcq.backends import Starts, get_backend
from deepcq.envs.game import Game
from deepcq.envs.generated import DEFAULT_MAX_STEPS, generated_game
from deepcq.envs.solve import MAX_JOINT_STATES, lower_bound_steps, min_joint_steps
from deepcq.methods import get_method
from deepcq.params import Params, Prelearn
from deepcq.studies.scaling import parse_row, record_label
from deepcq.tabular.learner import prelearn

LEARNING_COMMAND = "python -m deepcq.bench learning --json docs/figures/learning.json"

LEARN_SIZES = (16, 32, 64)
LEARN_AGENTS = (2, 4)
LEARN_METHODS = ("independent", "gpcq", "gpcqwu")  # rows on the tabular backend; NAME-mlp (gpcq-mlp) adds mlp ones
LEARN_MLP_SIZES = (8,)  # neural prelearning with epsilon 0.8 is a random walk: larger mazes cost minutes per agent
LEARN_MLP_AGENTS = (2,)


def optimum(game: Game) -> tuple[int, str]:
    if game.n_cells ** game.n_agents <= MAX_JOINT_STATES:
        return min_joint_steps(game), "exact"
    return lower_bound_steps(game), "lower bound"


def _learning_settings(backend: str, opts):
    """A backend's settings for the learning study (mlp: one thread, ``--mlp-prelearn``, ``--mlp-option``)."""
    group = {"name": backend}
    if backend == "mlp":
        group.update({"num_threads": 1, "prelearn_mode": opts.mlp_prelearn, **opts.mlp_options})
    return get_backend(backend).check({"backend": group})


def learning(opts) -> list[dict]:
    records = []
    for size in opts.sizes:
        for n in opts.agents:
            game = generated_game(size, n, opts.seed, opts.goal_mode, max_steps=opts.max_steps)
            best, kind = optimum(game)
            pre_eps = opts.prelearn_episodes.get(size, max(opts.prelearn_episodes.values()))
            t0 = time.perf_counter()
            pre = prelearn(game, Prelearn(episodes=pre_eps), opts.seed)
            pre_s = time.perf_counter() - t0
            starts, starts_s = {}, {}  # per backend: prelearned once on a game, shared by its methods
            for name, backend_name in opts.rows:
                if backend_name == "mlp" and (size not in opts.mlp_sizes or n not in opts.mlp_agents):
                    continue
                m, backend = get_method(name), get_backend(backend_name)
                episodes = opts.cq_episodes if m.prelearns else opts.baseline_episodes
                params = Params(episodes=episodes, prelearn=Prelearn(episodes=pre_eps))
                settings = _learning_settings(backend_name, opts)
                if m.prelearns and backend_name not in starts:
                    t1 = time.perf_counter()
                    starts[backend_name] = backend.prelearn(game, params, settings, opts.seed, None, pre)
                    starts_s[backend_name] = time.perf_counter() - t1
                seeds = {trial: opts.seed + trial for trial in range(opts.trials)}
                shared = Starts(shared=starts[backend_name]) if m.prelearns else None
                # mlp: the CQ family's trials batched (wall_s of a trial: its share of the batch's)
                results = [r for _, r in sorted(backend.trials(game, m, params, settings, seeds, shared, None),
                                                key=lambda item: item[0])]
                tails, truncs, augs, wall = [], [], [], 0.0
                for res in results:
                    tails.append(res.steps[-100:])
                    truncs.append(res.truncated[-100:])
                    augs.append(int(res.augmented[-1].sum()))
                    wall += res.wall_s
                tail = np.concatenate(tails).astype(float)
                prelearn_s = pre_s + starts_s[backend_name] if m.prelearns else 0.0
                label = "mlp-fit" if backend_name == "mlp" and opts.mlp_prelearn == "fit" else backend_name
                rec = {"size": size, "n_agents": n, "cells": game.n_cells, "goal_mode": opts.goal_mode,
                       "method": name, "backend": label, "trials": opts.trials,
                       "episodes": episodes, "prelearn_episodes": pre_eps if m.prelearns else 0,
                       "prelearn_s": prelearn_s, "steps_mean": float(tail.mean()),
                       "steps_std": float(tail.std(ddof=1)) if len(tail) > 1 else 0.0,
                       "finished_share": float(1 - np.concatenate(truncs).mean()), "optimum": best,
                       "optimum_kind": kind, "ratio_to_optimum": float(tail.mean() / best),
                       "augmented_pairs_all_agents": float(np.mean(augs)), "learn_s": wall}
                records.append(rec)
                if opts.verbose:
                    print(_learn_row(rec), flush=True)
    return records


def _learn_row(r: dict) -> str:
    name = record_label(r)
    return (f"| {r['size']} | {r['n_agents']} | {r['cells']} | {name} | {r['steps_mean']:.1f} ± {r['steps_std']:.1f} | "
            f"{r['finished_share']:.2f} | {r['optimum']} ({r['optimum_kind']}) | {r['ratio_to_optimum']:.2f} | "
            f"{r['augmented_pairs_all_agents']:.0f} | {r['learn_s'] + r['prelearn_s']:.1f} |")


def learning_table(records: list[dict]) -> str:
    head = ("| size | agents | cells | method | steps (last 100, pooled) | finished | optimum | steps / optimum "
            "| aug. pairs (all agents) | seconds |\n|---|---|---|---|---|---|---|---|---|---|")
    return "\n".join([head] + [_learn_row(r) for r in records])


def learning_main(argv: list[str]) -> list[dict]:
    ap = argparse.ArgumentParser(
        prog="python -m deepcq.bench learning", description="steps to goal on generated mazes against the optimum",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog=f"writes: the table on stdout and, with --json PATH, the records (`{LEARNING_COMMAND}` rewrites the "
               "committed ones). takes: about 7 minutes with the defaults (docs/figures/learning.json records 403 s on "
               "the 2-core build machine)")
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--sizes", nargs="+", type=int, default=list(LEARN_SIZES))
    ap.add_argument("--agents", nargs="+", type=int, default=list(LEARN_AGENTS))
    ap.add_argument("--methods", nargs="+", default=list(LEARN_METHODS), metavar="NAME[-BACKEND]",
                    help="rows: a method on the tabular backend, or NAME-BACKEND (e.g. gpcq-mlp)")
    ap.add_argument("--mlp-sizes", nargs="+", type=int, default=list(LEARN_MLP_SIZES), help="sizes of the mlp rows")
    ap.add_argument("--mlp-agents", nargs="+", type=int, default=list(LEARN_MLP_AGENTS), help="agents of the mlp rows")
    ap.add_argument("--mlp-prelearn", default="dqn", choices=("dqn", "fit"),
                    help="mlp Q_k: DQN at the prelearning epsilon, or regressed on the tabular prelearned Q")
    ap.add_argument("--mlp-option", action="append", default=[], metavar="KEY=VALUE",
                    help="an mlp backend option (MLPConfig field), e.g. lr=0.0001; repeatable")
    ap.add_argument("--goal-mode", default="swap", choices=("swap", "shared"))
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--cq-episodes", type=int, default=2000)
    ap.add_argument("--baseline-episodes", type=int, default=4000)
    ap.add_argument("--prelearn", nargs="+", default=["16:3000", "32:5000", "64:10000"], metavar="SIZE:EPISODES",
                    help="prelearning episodes per size")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS,
                    help=f"the episode cap of every row (default {DEFAULT_MAX_STEPS:,}, the generated games' own)")
    ap.add_argument("--quiet", dest="verbose", action="store_false")
    opts = ap.parse_args(argv)
    if opts.max_steps < 1:
        ap.error(f"--max-steps must be a positive integer, got {opts.max_steps}")
    try:
        opts.prelearn_episodes = {int(a): int(b) for a, b in (s.split(":") for s in opts.prelearn)}
        opts.mlp_options = {k: yaml.safe_load(v) for k, v in (o.split("=", 1) for o in opts.mlp_option)}
        opts.rows = [parse_row(m) for m in opts.methods]
        if opts.mlp_options:
            _learning_settings("mlp", opts)  # one-line ValueError on a bad key or value
    except ValueError as exc:
        ap.error(str(exc))
    t0 = time.perf_counter()
    records = learning(opts)
    print(learning_table(records))
    result = {"command": "python -m deepcq.bench learning " + " ".join(argv), "wall_s": time.perf_counter() - t0,
              "config": {k: v for k, v in vars(opts).items() if k not in ("json", "verbose", "rows")},
              "records": records}
    if opts.json:
        Path(opts.json).parent.mkdir(parents=True, exist_ok=True)
        Path(opts.json).write_text(json.dumps(result, indent=1) + "\n")
    return records
