"""Why many agents stall on large generated mazes: ``python -m deepcq.bench coordination``.

``coordination --size S --agents N [--method M] [--trials T] [--episodes E] [--partners ...] [--json PATH]``
(docs/scaling.md, "Coordination with many agents"): one generated maze (``goal_mode=swap``, maze seed
0), the CQ-family method (default GPCQBD) trained from three prelearned tables:

* ``plain``: ``prelearn.stop=auto`` as Q-learning leaves it (``prelearn.settle=false``);
* ``settled``: the generated games' default (``auto`` with ``prelearn.settle=true``);
* ``exact``: the shortest-path tables (what prelearning converges to; :func:`exact_prelearned`).

For each: the share of cells from which each agent's greedy route alone reaches its goal, the
prelearning's episodes and seconds, and, for each ``detector_radius`` of ``--radii`` (0: the thesis's
detector), the trials' steps (last 100 episodes pooled), finished share and seconds against the
optimum, the pairs opened, and in one traced episode how far apart an agent and the agent of the pair
it acted on were.  The optimum is the lower bound (the longest single-agent shortest
path) when the reference planner (:mod:`deepcq.envs.planner`) finds a plan of that makespan, so
``steps / optimum`` is against a reachable figure.  Then the capped episodes under ``plain`` are traced:
for each agent still out at the cap, where it spent its last 500 steps (cells, whether the greedy
route from them holds, moves off its route, share acted on a pair, collisions).  ``--partners``
adds rows of the partner rules (docs/behaviour.md 5 step 2) on the exact tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from deepcq.envs.generated import generated_game
from deepcq.envs.solve import lower_bound_steps
from deepcq.methods import get_method
from deepcq.params import PARTNERS, Params, Prelearn
from deepcq.runs.resolvers import generated_prelearn_cap
from deepcq.studies.scaling import exact_prelearned
from deepcq.tabular import routes
from deepcq.tabular.learner import CQLearner, prelearn

COMMAND = "python -m deepcq.bench coordination"
TRACED = 500  # last steps of a capped episode read per agent
TABLES = ("plain", "settled", "exact")
TRACE_EPISODES = 50
SHOWN = 8  # stalled agents listed (all are counted)  # episodes traced after a plain trial, looking for capped ones


def sound_share(game, q: np.ndarray) -> np.ndarray:
    """Per agent, the share of cells from which its greedy route alone reaches its goal."""
    cells = np.arange(game.n_states, dtype=np.int64)
    none = np.full(game.n_states, -1, np.int64)
    return np.array([routes.holds(game.single_agent(k), q[k], cells, none).mean() for k in range(game.n_agents)])


def off_route(game, q: np.ndarray, k: int) -> np.ndarray:
    """Moves from each cell to agent ``k``'s greedy route from its start (breadth-first over the maze)."""
    nxt = game.nbr[np.arange(game.n_states), np.argmax(q, axis=1)]
    route = [int(game.starts[k])]
    while route[-1] != game.goals[k] and len(route) <= game.n_states:
        route.append(int(nxt[route[-1]]))
    dist = np.full(game.n_states, -1)
    front = np.unique(route)
    dist[front], d = 0, 0
    while len(front):
        d += 1
        front = np.unique(game.nbr[front])
        front = front[dist[front] < 0]
        dist[front] = d
    return dist


def train_rows(game, method, pre, trials: int, episodes: int, partner: str = "random", radius: int = 0) -> dict:
    """The trials' steps (last 100 pooled), finished share and seconds, then one more episode of trial 0
    traced: how far the agent acted on was, over every step an agent acted on a pair."""
    t0 = time.perf_counter()
    last = []
    for seed in range(trials):
        learner = CQLearner(game, method, Params(partner=partner, detector_radius=radius), pre, seed)
        last.append(np.asarray(learner.train(episodes).steps)[-100:])
    row = {"steps": float(np.concatenate(last).mean()), "std": float(np.concatenate(last).std()),
           "finished": float((np.concatenate(last) < game.max_steps).mean()), "seconds": time.perf_counter() - t0,
           "pairs": int(learner.state.aug_used[0])}
    learner.train(1, trace_episode=0)  # the last trial's next episode (its records are not counted)
    tr, rc = learner.trace, game.cell_rc
    t, k = np.nonzero(tr.info[:, :, 2] >= 0)
    apart = np.abs(rc[tr.cells[t, k]] - rc[tr.cells[t, tr.info[t, k, 2]]]).sum(axis=1)
    acting = np.count_nonzero(tr.info[:, :, 0] >= 0)
    row.update({"on_pair_share": len(t) / max(1, acting),
                "partner_apart_median": float(np.median(apart)) if len(apart) else None,
                "partner_within_2": float((apart <= 2).mean()) if len(apart) else None})
    return row


def stalls(game, method, pre, episodes: int) -> list[dict]:
    """Trial 0 trained ``episodes``, then up to :data:`TRACE_EPISODES` traced: the agents out at the cap."""
    learner = CQLearner(game, method, Params(), pre, 0)
    learner.train(episodes)
    dists = [off_route(game, pre.q[k], k) for k in range(game.n_agents)]
    found = []
    for _ in range(TRACE_EPISODES):
        learner.train(1, trace_episode=0)
        tr = learner.trace
        if tr.info.shape[0] < game.max_steps:
            continue
        for k in range(game.n_agents):
            if tr.cells[-1, k] == game.goals[k]:
                continue
            seen = np.unique(tr.cells[-TRACED:, k]).astype(np.int64)
            holds = routes.holds(game.single_agent(k), pre.q[k], seen, np.full(len(seen), -1, np.int64))
            found.append({"agent": k + 1, "cells": len(seen), "route_holds_from": int(holds.sum()),
                          "moves_off_route": int(dists[k][seen].max()),
                          "acted_on_pair": float((tr.info[-TRACED:, k, 2] >= 0).mean()),
                          "collisions": float((tr.reward[-TRACED:, k] <= game.rewards[2]).mean())})
    return found


def coordination(opts) -> dict:
    game = generated_game(opts.size, opts.agents, 0, "swap")
    method = get_method(opts.method)
    bound = lower_bound_steps(game)
    from deepcq.envs.planner import evaluate

    planned = evaluate(game, 16, 0)
    out = {"game": game.name, "method": method.name, "lower_bound": bound, "planner": planned, "tables": {}}
    cap = generated_prelearn_cap(opts.size)
    for name in opts.tables:
        t0 = time.perf_counter()
        if name == "exact":
            pre, episodes = exact_prelearned(game), None
        else:
            pre = prelearn(game, Prelearn(stop="auto", episodes=cap, settle=name == "settled"), 0)
            episodes = pre.episodes_run.tolist()
        row = {"prelearn_s": time.perf_counter() - t0, "prelearn_episodes": episodes,
               "sound": sound_share(game, pre.q).tolist()}
        row["radius"] = {r: train_rows(game, method, pre, opts.trials, opts.episodes, radius=r) for r in opts.radii}
        if name == "plain":
            row["stalled"] = stalls(game, method, pre, opts.episodes)
        if name == "exact" and opts.partners:
            row["partners"] = {p: train_rows(game, method, pre, 1, opts.episodes, p) for p in opts.partners}  # radius 0
        out["tables"][name] = row
        if opts.verbose:
            print(f"[{name}] {json.dumps(row, default=float)}", file=sys.stderr, flush=True)
    return out


def report(r: dict) -> str:
    best = r["lower_bound"]
    p = r["planner"]
    lines = [f"{r['game']}, {r['method']}: lower bound {best}; planner makespan {p['makespan']} "
             f"(every agent home: {p['csr'] == 1.0}, {p['wall_s']:.1f} s)", "",
             "| tables | cells with a sound greedy route (agents: min / mean) | prelearning episodes per agent | "
             "prelearning s | detector_radius | steps (last 100, pooled) | finished | steps / optimum | pairs (last trial) | "
             "steps on a pair | partner: median cells apart / share within 2 | seconds |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, t in r["tables"].items():
        eps = "-" if t["prelearn_episodes"] is None else f"{min(t['prelearn_episodes']):,}-{max(t['prelearn_episodes']):,}"
        for radius, v in t["radius"].items():
            apart = ("-" if v["partner_apart_median"] is None
                     else f"{v['partner_apart_median']:.0f} / {v['partner_within_2']:.3f}")
            lines.append(f"| {name} | {min(t['sound']):.2f} / {np.mean(t['sound']):.2f} | {eps} | {t['prelearn_s']:.1f} | "
                         f"{radius} | {v['steps']:.1f} ± {v['std']:.1f} | {v['finished']:.3f} | {v['steps'] / best:.2f} | "
                         f"{v['pairs']:,} | {v['on_pair_share']:.2f} | {apart} | {v['seconds']:.1f} |")
    stalled = r["tables"].get("plain", {}).get("stalled")
    if stalled:
        lines += ["", "Agents out at the cap under `plain`, detector_radius 0 (last 500 steps of each capped episode traced):", "",
                  "| agent | cells visited | of them, greedy route holds from | most moves off its route | acted on a pair | collisions |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {s['agent']} | {s['cells']} | {s['route_holds_from']} | {s['moves_off_route']} | "
                  f"{s['acted_on_pair']:.2f} | {s['collisions']:.2f} |" for s in stalled[:SHOWN]]
        unsound = sum(s["route_holds_from"] == 0 for s in stalled)
        lines += ["", f"{len(stalled)} agents out at the cap in all ({', '.join(map(str, sorted({s['agent'] for s in stalled})))}); "
                  f"{unsound} of them on cells none of whose greedy routes holds; "
                  f"{min(s['moves_off_route'] for s in stalled)}-{max(s['moves_off_route'] for s in stalled)} moves off their routes"
                  + (f" (the first {SHOWN} shown)" if len(stalled) > SHOWN else "")]
    partners = r["tables"].get("exact", {}).get("partners") or {}
    if partners:
        lines += ["", "Partner rules on the exact tables (1 trial, detector_radius 0):", "",
                  "| partner | steps (last 100) | finished | steps / optimum |", "|---|---|---|---|"]
        lines += [f"| {k} | {v['steps']:.1f} ± {v['std']:.1f} | {v['finished']:.3f} | {v['steps'] / best:.2f} |"
                  for k, v in partners.items()]
    return "\n".join(lines)


def coordination_main(argv: list[str]) -> dict:
    ap = argparse.ArgumentParser(prog=COMMAND, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                 epilog="writes: nothing but the tables on stdout, unless --json PATH. takes: about "
                                        "1 min for --size 128 --agents 8, 8 min for --size 256 --agents 16 (2 cores)")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--agents", type=int, default=8)
    ap.add_argument("--method", default="gpcqbd")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--partners", nargs="*", default=[], choices=PARTNERS, metavar="RULE",
                    help=f"partner rules to add on the exact tables ({', '.join(PARTNERS)})")
    ap.add_argument("--tables", nargs="+", default=list(TABLES), choices=TABLES,
                    help="the prelearned tables to compare (plain auto prelearning takes minutes from 256 x 256 on)")
    ap.add_argument("--radii", nargs="+", type=int, default=[0, 2], metavar="R",
                    help="detector_radius values each table is trained with (0: the thesis's detector)")
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--quiet", dest="verbose", action="store_false")
    opts = ap.parse_args(argv)
    for name in ("trials", "episodes"):
        if getattr(opts, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(opts, name)}")
    if any(r < 0 for r in opts.radii):
        ap.error(f"--radii must be >= 0, got {' '.join(map(str, opts.radii))}")
    try:
        if not get_method(opts.method).prelearns:
            ap.error(f"--method {opts.method}: a CQ-family method (cq, gcq, pcq, gpcq, gpcqbd, gpcqwu)")
        result = coordination(opts)
    except ValueError as exc:
        ap.error(str(exc))
    result["command"] = " ".join([COMMAND, *argv])
    print(report(result))
    if opts.json:
        from deepcq.io import write_text

        write_text(Path(opts.json), json.dumps(result, indent=1, default=float) + "\n")
    return result
