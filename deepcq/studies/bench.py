"""Throughput of the learners, in agent-steps per second: ``python -m deepcq.bench``.

``python -m deepcq.bench [--json PATH] [--methods M ...] [--envs E ...] [--episodes N] [--backends B ...]``

``python -m deepcq.bench scaling [--json PATH]`` and ``python -m deepcq.bench learning [--json PATH]``:
the two studies on generated mazes, speed and memory (:mod:`deepcq.studies.scaling`) and steps to
goal (:mod:`deepcq.studies.learning`), docs/scaling.md; ``python -m deepcq.bench tables PATH.json``
prints the tables of a saved run of either.

``python -m deepcq.bench torchrl_env [--json PATH]``: the native TorchRL env against TorchRL's
``PettingZooWrapper`` (:mod:`deepcq.studies.torchrl_bench`, docs/torchrl_env.md).

For every backend, method and game it times the multi-agent phase (``phase="multi"``) and, once per
game, prelearning (``phase="prelearn"``, shared by the six CQ-family methods: its record's method is
``"cq-family"``; with ``--mlp-torch-prelearning`` the mlp backend's serial torch engine is timed
beside its compiled one, as ``"cq-family/torch"``).  ``agent_steps`` = joint steps times the number of agents that play them
(:attr:`TrialResult.agent_steps`; prelearning has one agent per run).  Every compiled loop is run
once on a tiny budget first, so compile and cache-load time are excluded; short runs are repeated and
the median is reported.  The process is pinned to one CPU (the loops are single-threaded anyway).

Output (``--json PATH``): JSON lines, one record per measurement, with exactly the keys
``method, env, backend, phase, trials, agent_steps, seconds, agent_steps_per_s``.  ``backend`` is
``"tabular"`` for the compiled loops and ``"tabular-python"`` for the same loops run as plain Python
(``NUMBA_DISABLE_JIT=1`` in a subprocess) on the first episodes of the same seed; the table prints
the two side by side with the speed-up, measured on those same episodes.

Each backend of :data:`deepcq.backends.BACKENDS` has its benchmark in :data:`BENCHMARKS`
(``name -> fn(games, methods, options) -> records``; a new backend adds one there):
``tabular`` and ``mlp`` (``--mlp-trials`` trials batched, ``trials`` in its records).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from deepcq.envs.game import THESIS_GAMES, Game, maze_game, thesis_game
from deepcq.methods import CQ_FAMILY, THESIS_METHODS, get_method
from deepcq.neural.config import ENGINES
from deepcq.params import Params, Prelearn
from deepcq.pinning import pin_one_cpu
from deepcq.results import Prelearned, TrialResult
from deepcq.tabular.learner import prelearn, run_baseline, run_cq

RECORD_KEYS = ("method", "env", "backend", "phase", "trials", "agent_steps", "seconds", "agent_steps_per_s")
PHASES = ("prelearn", "multi")
DEFAULT_ENVS = ("isr", "cmu", "tunnel_to_goal")
PRELEARN_METHOD = "cq-family"
TARGET_PER_S = 1_000_000  # multi-agent phase, CQ family, isr and cmu, one core
TARGET_ENVS = ("isr", "cmu")


def record(method: str, env: str, backend: str, phase: str, agent_steps: int, seconds: float, trials: int = 1) -> dict:
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {PHASES}, got {phase!r}")
    return {"method": method, "env": env, "backend": backend, "phase": phase, "trials": int(trials),
            "agent_steps": int(agent_steps),
            "seconds": float(seconds), "agent_steps_per_s": float(agent_steps / seconds) if seconds > 0 else float("inf")}


def game_by_name(name: str) -> Game:
    """A built-in maze (``isr``, ``cmu``, ...) or a thesis pursuit pattern (``pursuit1`` .. ``pursuit7``)."""
    game = thesis_game(name)
    if game is None:
        raise ValueError(f"unknown env {name!r}; allowed: {', '.join(THESIS_GAMES)}")
    return game


def _timed(fn: Callable[[], int], repeat: int, min_seconds: float) -> tuple[int, float]:
    """Run ``fn`` (returns agent-steps) once, again up to ``repeat`` times while runs are short; median time."""
    times, steps = [], None
    while True:
        t0 = time.perf_counter()
        n = fn()
        times.append(time.perf_counter() - t0)
        if steps is not None and n != steps:
            raise RuntimeError(f"a repeated run gave {n} agent-steps, the first {steps}: not deterministic")
        steps = n
        if len(times) >= repeat or sum(times) >= min_seconds:
            return steps, statistics.median(times)


def _prelearn_steps(pre: Prelearned) -> int:
    return int(pre.steps.sum())


def _multi(game: Game, method: str, params: Params, pre: Prelearned | None, seed: int, episodes: int) -> TrialResult:
    m = get_method(method)
    if m.prelearns:
        return run_cq(game, m, params, pre, seed, episodes=episodes)
    return run_baseline(game, m, params, seed, episodes=episodes)


def _first_episodes(steps: np.ndarray, n_agents: int, budget: int) -> int:
    """Fewest leading episodes whose agent-steps reach ``budget`` (all of them if they never do)."""
    cum = np.cumsum(steps) * n_agents
    return int(min(len(steps), np.searchsorted(cum, budget) + 1))


def bench_tabular(games: dict[str, Game], methods: list[str], opts: argparse.Namespace) -> list[dict]:
    """The compiled loops, plus (unless ``--no-python``) the same loops as plain Python."""
    seed = opts.seed
    params = Params(prelearn=Prelearn(episodes=opts.prelearn_episodes))
    # warm-up: compile (or load from cache) every loop before any timing
    warm = maze_game("tunnel_to_goal", max_steps=50)
    warm_pre = prelearn(warm, Prelearn(episodes=5), seed)
    for m in methods:
        _multi(warm, m, Params(), warm_pre, seed, 3)
    records, python_jobs = [], []
    for env, game in games.items():
        pre = None
        if any(get_method(m).prelearns for m in methods):
            holder = {}

            def run_pre():
                holder["pre"] = prelearn(game, params.prelearn, seed)
                return _prelearn_steps(holder["pre"])

            steps, sec = _timed(run_pre, opts.repeat, opts.min_seconds)
            pre = holder["pre"]
            records.append(record(PRELEARN_METHOD, env, "tabular", "prelearn", steps, sec))
            if opts.python:
                n_ep = _first_episodes(pre.steps.reshape(-1)[: pre.steps.shape[1]], 1, opts.python_steps)
                short = Prelearn(episodes=n_ep)
                c_steps, c_sec = _timed(lambda: _prelearn_steps(prelearn(game, short, seed)), 1000, 0.05)
                python_jobs.append({"env": env, "method": PRELEARN_METHOD, "phase": "prelearn", "episodes": n_ep,
                                    "compiled": record(PRELEARN_METHOD, env, "tabular", "prelearn", c_steps, c_sec)})
        for m in methods:
            family = get_method(m).family
            episodes = opts.episodes if opts.episodes is not None else params.budget(family)
            holder = {}

            def run_multi():
                holder["res"] = _multi(game, m, params, pre, seed, episodes)
                return holder["res"].agent_steps

            steps, sec = _timed(run_multi, opts.repeat, opts.min_seconds)
            records.append(record(m, env, "tabular", "multi", steps, sec))
            if opts.python:
                n_ep = _first_episodes(holder["res"].steps, game.n_agents, opts.python_steps)
                c_steps, c_sec = _timed(lambda: _multi(game, m, params, pre, seed, n_ep).agent_steps, 1000, 0.05)
                python_jobs.append({"env": env, "method": m, "phase": "multi", "episodes": n_ep,
                                    "compiled": record(m, env, "tabular", "multi", c_steps, c_sec)})
        if pre is not None:
            for job in python_jobs:
                if job["env"] == env:
                    job["pre"] = {k: getattr(pre, k) for k in ("q", "er", "er_n", "steps")}
    if opts.python and python_jobs:
        records += _python_records(python_jobs, params, seed, opts)
    return records


def _python_records(jobs: list[dict], params: Params, seed: int, opts) -> list[dict]:
    """Run the same loops with ``NUMBA_DISABLE_JIT=1`` in one subprocess; check they agree with the compiled ones."""
    with tempfile.TemporaryDirectory() as tmp:
        spec = []
        for i, job in enumerate(jobs):
            pre_path = None
            if "pre" in job and job["phase"] == "multi" and get_method(job["method"]).prelearns:
                pre_path = os.path.join(tmp, f"pre{i}.npz")
                np.savez(pre_path, **job["pre"])
            spec.append({k: job[k] for k in ("env", "method", "phase", "episodes")} | {"pre": pre_path})
        spec_path = os.path.join(tmp, "jobs.json")
        Path(spec_path).write_text(json.dumps({"jobs": spec, "seed": seed, "prelearn_episodes": params.prelearn.episodes}))
        env = dict(os.environ, NUMBA_DISABLE_JIT="1")
        proc = subprocess.run([sys.executable, "-m", "deepcq.bench", "--python-worker", spec_path], env=env,
                              capture_output=True, text=True, timeout=opts.python_timeout)
        if proc.returncode != 0:
            raise RuntimeError(f"plain-Python worker failed: {proc.stderr.strip().splitlines()[-1:]}")
        results = json.loads(proc.stdout.strip().splitlines()[-1])
    out = []
    for job, res in zip(jobs, results, strict=True):
        if res["agent_steps"] != job["compiled"]["agent_steps"]:
            raise RuntimeError(f"{job['method']} on {job['env']}: plain Python ran {res['agent_steps']} agent-steps, "
                               f"compiled {job['compiled']['agent_steps']}: the two paths disagree")
        rec = record(job["method"], job["env"], "tabular-python", job["phase"], res["agent_steps"], res["seconds"])
        rec["_compiled_same_run"] = job["compiled"]  # for the table; dropped before writing
        out.append(rec)
    return out


def _python_worker(spec_path: str) -> None:
    """Inside the ``NUMBA_DISABLE_JIT=1`` subprocess: time each job, print one JSON list."""
    spec = json.loads(Path(spec_path).read_text())
    seed = spec["seed"]
    params = Params(prelearn=Prelearn(episodes=spec["prelearn_episodes"]))
    results = []
    for job in spec["jobs"]:
        game = game_by_name(job["env"])
        t0 = time.perf_counter()
        if job["phase"] == "prelearn":
            steps = _prelearn_steps(prelearn(game, Prelearn(episodes=job["episodes"]), seed))
            t0_end = time.perf_counter()
        else:
            pre = None
            if job["pre"]:
                with np.load(job["pre"]) as z:
                    pre = Prelearned(z["q"], z["er"], z["er_n"], z["steps"])
            t0 = time.perf_counter()
            steps = _multi(game, job["method"], params, pre, seed, job["episodes"]).agent_steps
            t0_end = time.perf_counter()
        results.append({"agent_steps": steps, "seconds": t0_end - t0})
    print(json.dumps(results))


WARMUP_EPISODES = 5  # untimed episodes before each mlp measurement


def bench_mlp(games: dict[str, Game], methods: list[str], opts: argparse.Namespace) -> list[dict]:
    """The neural backend on one thread: the multi-agent phase with ``--mlp-trials`` trials batched
    (aggregate agent-steps of all trials over the batch's wall time), for the CQ family and the
    baselines alike, and neural prelearning (DQN, once per game, timed apart)."""
    import torch

    from deepcq.neural import MLPConfig, prelearned_nets

    torch.set_num_threads(1)
    config = MLPConfig()
    params = Params(prelearn=Prelearn(episodes=opts.prelearn_episodes))
    episodes, trials = opts.mlp_episodes, opts.mlp_trials
    seeds = list(range(opts.seed, opts.seed + trials))
    records = []
    for env, game in games.items():
        pre = prelearn(game, params.prelearn, opts.seed) if any(get_method(m).prelearns for m in methods) else None
        nets = None
        for m in methods:
            method = get_method(m)
            if method.prelearns:
                if nets is None:  # prelearned once per game (as the runner does), timed apart
                    prelearned_nets(game, Params(prelearn=Prelearn(episodes=2)), config, opts.seed)  # compile
                    t0 = time.perf_counter()
                    nets = prelearned_nets(game, params, config, opts.seed)
                    records.append(record(PRELEARN_METHOD, env, "mlp", "prelearn", int(nets.steps.sum()),
                                          time.perf_counter() - t0))
                    if opts.mlp_torch_prelearning:  # the serial torch engine, beside it
                        t0 = time.perf_counter()
                        serial = prelearned_nets(game, params, dataclasses.replace(config, prelearn_engine="torch"),
                                                 opts.seed)
                        records.append(record(PRELEARN_METHOD + "/torch", env, "mlp", "prelearn",
                                              int(serial.steps.sum()), time.perf_counter() - t0))
            for engine in opts.mlp_engines:  # backend.engine: the training step's engine
                cfg = dataclasses.replace(config, engine=engine)
                # a short untimed run first: one-time costs (loading compiled loops, first calls into
                # torch) are not part of the steady rate
                list(_run_mlp(game, method, params, seeds[:2], cfg, pre, nets, WARMUP_EPISODES))
                t0 = time.perf_counter()
                results = [r for _, r in _run_mlp(game, method, params, seeds, cfg, pre, nets, episodes)]
                seconds = time.perf_counter() - t0
                records.append(record(m, env, "mlp" if engine == "torch" else f"mlp/{engine}", "multi",
                                      sum(r.agent_steps for r in results), seconds, trials))
                if opts.mlp_profile:
                    profile_rounds(game, method, params, seeds, cfg, pre, nets)
                if opts.mlp_stragglers:
                    straggler_rounds(game, method, params, seeds, cfg, pre, nets, records[-1]["backend"])
    return records


def _run_mlp(game: Game, method, params: Params, seeds: list[int], config, pre, nets, episodes: int):
    """``(i, TrialResult)`` of the trials ``seeds`` of ``method`` trained as a batch (the CQ family's from
    its prelearned ``nets``)."""
    from deepcq.neural import run_baseline_batch, run_batch

    if method.prelearns:
        return run_batch(game, method, params, seeds, config, [pre], [nets], episodes=episodes)
    return run_baseline_batch(game, method, params, seeds, config, episodes=episodes)


def _batch(game: Game, method, params: Params, seeds: list[int], config, pre, nets):
    """The batched learner a run of ``method`` trains (the CQ family's with its prelearned ``nets``)."""
    from deepcq.neural import build_baseline_batch, build_batch

    if method.prelearns:
        return build_batch(game, method, params, seeds, config, [pre], [nets])[0]
    return build_baseline_batch(game, method, params, seeds, config)


def _steady_rounds(learner, n_agents: int, rounds: int) -> tuple[float, float]:
    """Seconds spent acting and training in ``rounds`` rounds of ``learner``, after as many untimed ones
    (the replay filled, the compiled loops loaded)."""
    B, big = learner.B, 10**5  # a round is train_every joint steps: far fewer episodes than this
    out = (np.zeros((B, big), np.int64), np.zeros((B, big), np.bool_), np.zeros((B, big), np.int64),
           np.zeros((B, big, n_agents)), np.zeros((B, big, n_agents), np.int64))
    for _ in range(rounds):
        learner.act(big, out)
        learner.train_step()
    acting = training = 0.0
    for _ in range(rounds):
        t0 = time.perf_counter()
        learner.act(big, out)
        t1 = time.perf_counter()
        learner.train_step()
        acting, training = acting + t1 - t0, training + time.perf_counter() - t1
    return acting, training


def straggler_rounds(game: Game, method, params: Params, seeds: list[int], config, pre, nets, backend: str,
                     episodes: int = 300) -> list[float]:
    """What a round costs when 1, 2 or 3 trials of a batch are left (the trials that have not finished when
    the others have: a deadlocking one can hold a phase for minutes), in ms, printed and returned.  Timed
    in the run's own loop (``TrialBatch.train``, its bookkeeping included), from the round where the
    trials have run ``episodes`` episodes each (the replay filled) to the first trial's end, at
    ``2 * episodes``, divided by the rounds between."""
    costs = []
    for k in (1, 2, 3):
        batch = _batch(game, method, params, [seeds[0] + i for i in range(k)], config, pre, nets)
        marks, total = [], [0]

        def progress(n):
            total[0] += n
            if total[0] >= k * episodes:
                marks.append((time.perf_counter(), batch.train_steps))

        rounds = batch.train(2 * episodes, progress=progress)
        next(rounds)  # up to the first trial's end
        rounds.close()
        (t0, s0), (t1, s1) = marks[0], marks[-1]
        costs.append((t1 - t0) / max(s1 - s0, 1) * 1e3)
    print(f"stragglers {method.name} on {game.name}, {backend}: a round ({config.train_every} joint steps and a "
          f"training step) with 1 / 2 / 3 trials left costs {' / '.join(f'{c:.2f}' for c in costs)} ms "
          f"(the run's loop, from episode {episodes} of each trial to the first trial's end at {2 * episodes})")
    return costs


def profile_rounds(game: Game, method, params: Params, seeds: list[int], config, pre, nets, rounds: int = 50) -> None:
    """Where a round's time goes, in the steady state (after 50 untimed rounds): acting against training
    (timers), and the training step's operations (``torch.profiler``), printed."""
    import torch
    from torch.profiler import ProfilerActivity, profile

    learner = _batch(game, method, params, seeds, config, pre, nets)
    acting, training = _steady_rounds(learner, game.n_agents, rounds)
    print(f"profile {method.name} on {game.name}, {learner.B} trials: a round ({config.train_every} joint steps) "
          f"acts in {acting / rounds * 1e3:.2f} ms and trains in {training / rounds * 1e3:.2f} ms")
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(rounds):
            learner.train_step()
    print(f"the training step's operations over {rounds} steps:")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
    del torch


def ratios(records: list[dict]) -> list[str]:
    """mlp over tabular agent-steps/s for every method and game measured with both in this run."""
    tab = {(r["method"], r["env"]): r for r in records if r["backend"] == "tabular" and r["phase"] == "multi"}
    out = []
    for r in records:
        t = tab.get((r["method"], r["env"]))
        if r["backend"].startswith("mlp") and r["phase"] == "multi" and t is not None:
            ratio = r["agent_steps_per_s"] / t["agent_steps_per_s"]
            out.append(f"{r['method']} on {r['env']}: {r['backend']} ({r['trials']} trials) {_si(r['agent_steps_per_s'])} / tabular "
                       f"{_si(t['agent_steps_per_s'])} agent-steps/s = 1/{1 / ratio:,.0f}")
    return out


#: backend name (:data:`deepcq.backends.BACKENDS`) -> its benchmark: function(games, methods, options) -> records
BENCHMARKS: dict[str, Callable[[dict, list, argparse.Namespace], list[dict]]] = {"tabular": bench_tabular,
                                                                                 "mlp": bench_mlp}


def public(rec: dict) -> dict:
    return {k: rec[k] for k in RECORD_KEYS}


def table(records: list[dict]) -> str:
    """A readable table: compiled agent-steps/s, the plain-Python ones beside them, and the speed-up."""
    python = {(r["method"], r["env"], r["phase"]): r for r in records if r["backend"] == "tabular-python"}
    head = f"{'backend':<8} {'phase':<8} {'env':<15} {'method':<12} {'agent-steps':>12} {'seconds':>9} {'steps/s':>10}"
    head += f" {'python/s':>9} {'speed-up':>9}"
    lines = [head, "-" * len(head)]
    for r in records:
        if r["backend"] == "tabular-python":
            continue
        line = (f"{r['backend']:<8} {r['phase']:<8} {r['env']:<15} {r['method']:<12} {r['agent_steps']:>12,d} "
                f"{r['seconds']:>9.3f} {_si(r['agent_steps_per_s']):>10}")
        p = python.get((r["method"], r["env"], r["phase"]))
        if p is not None:
            same = p["_compiled_same_run"]
            line += f" {_si(p['agent_steps_per_s']):>9} {same['agent_steps_per_s'] / p['agent_steps_per_s']:>8.0f}x"
        lines.append(line)
    if python:
        lines.append("python/s: the same loops with NUMBA_DISABLE_JIT=1 on the first episodes of the same seed; "
                     "speed-up: compiled vs python on exactly those episodes")
    return "\n".join(lines)


def _si(x: float) -> str:
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if x >= scale:
            return f"{x / scale:.2f}{unit}"
    return f"{x:.0f}"


def target_check(records: list[dict]) -> tuple[bool, list[str]]:
    """The throughput target: >= 1M agent-steps/s, multi-agent phase, every CQ-family method on isr and cmu."""
    msgs, ok = [], True
    for r in records:
        if r["backend"] == "tabular" and r["phase"] == "multi" and r["method"] in CQ_FAMILY and r["env"] in TARGET_ENVS:
            if r["agent_steps_per_s"] < TARGET_PER_S:
                ok = False
                msgs.append(f"below target: {r['method']} on {r['env']}: {r['agent_steps_per_s']:,.0f} agent-steps/s")
    return ok, msgs


def saved_tables(argv: list[str]) -> list[dict]:
    """``python -m deepcq.bench tables PATH.json``: the tables of a saved scaling or learning run."""
    from deepcq.studies.learning import learning_table
    from deepcq.studies.scaling import compact_table

    data = json.loads(Path(argv[0]).read_text())
    print(f"command: {data['command']}  ({data['wall_s']:.0f} s)")
    recs = data["records"]
    if recs and "optimum" in recs[0]:
        print(learning_table(recs))
    else:
        print(compact_table(recs))
        print(json.dumps({"fits": data["fits"], "gpcq_speed_ratio": data["gpcq_speed_ratio"]}, indent=1))
    return recs


#: the subcommands of ``python -m deepcq.bench`` (each answers ``--help``)
SUBCOMMANDS = {"scaling": "speed and memory on generated mazes (docs/scaling.md; about 8 min)",
               "learning": "steps to goal on generated mazes against the optimum (docs/scaling.md; about 7 min)",
               "coordination": "why many agents stall on a large generated maze (docs/scaling.md; 1-8 min)",
               "torchrl_env": "the native TorchRL env against PettingZooWrapper (docs/torchrl_env.md; seconds)",
               "tables": "PATH.json: print the tables of a saved scaling or learning run"}
EPILOG = ("subcommands (python -m deepcq.bench SUB --help): "
          + "; ".join(f"{k}: {v}" for k, v in SUBCOMMANDS.items())
          + ". writes: nothing but the table on stdout, unless --json PATH (JSON lines; the committed records are "
            "docs/bench_*.jsonl, written only when --json names them). takes: about 1 to 4 minutes with the "
            "defaults (tabular, the thesis's nine methods on isr, cmu and tunnel_to_goal, plain Python beside them; "
            "measured: 37 s of CPU, 4 min 23 s of wall time at low priority on the busy 2-core build machine)")


def main(argv: list[str] | None = None) -> list[dict]:
    args = sys.argv[1:] if argv is None else list(argv)
    if args[:1] == ["tables"] and (len(args) != 2 or args[1] in ("-h", "--help")):
        print("usage: python -m deepcq.bench tables PATH.json\n\nprints the tables of a saved run of "
              "python -m deepcq.bench scaling|learning --json PATH.json; writes nothing; takes a second")
        if len(args) == 2:
            return []
        raise SystemExit(2)
    if args[:1] == ["scaling"]:  # speed and memory on generated mazes (deepcq/studies/scaling.py)
        from deepcq.studies import scaling

        return scaling.scaling_main(args[1:])
    if args[:1] == ["learning"]:  # steps to goal on generated mazes (deepcq/studies/learning.py)
        from deepcq.studies import learning

        return learning.learning_main(args[1:])
    if args[:1] == ["coordination"]:  # prelearned tables and stalls on one generated maze (deepcq/studies/coordination.py)
        from deepcq.studies import coordination

        return coordination.coordination_main(args[1:])
    if args[:1] == ["tables"]:
        return saved_tables(args[1:])
    if args[:1] == ["torchrl_env"]:  # the native TorchRL env against PettingZooWrapper (deepcq/studies/torchrl_bench.py)
        from deepcq.studies import torchrl_bench

        return torchrl_bench.main(args[1:])
    ap = argparse.ArgumentParser(prog="python -m deepcq.bench", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                 epilog=EPILOG)
    ap.add_argument("--json", metavar="PATH", help="write the records as JSON lines")
    ap.add_argument("--methods", nargs="+", default=list(THESIS_METHODS), metavar="M",
                    help=f"default: the thesis's nine ({', '.join(THESIS_METHODS)})")
    ap.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS), metavar="E", help=f"default: {' '.join(DEFAULT_ENVS)}")
    ap.add_argument("--episodes", type=int, default=None, help="multi-agent episodes (default: the thesis budget, "
                    "10,000 for the CQ family, 20,000 for the baselines)")
    ap.add_argument("--prelearn-episodes", type=int, default=10_000)
    ap.add_argument("--backends", nargs="+", default=["tabular"], choices=sorted(BENCHMARKS))
    ap.add_argument("--mlp-episodes", type=int, default=300, help="multi-agent episodes per mlp measurement")
    ap.add_argument("--mlp-trials", type=int, default=50, help="trials batched in each mlp measurement")
    ap.add_argument("--mlp-engines", nargs="+", default=["torch"], choices=ENGINES, metavar="ENGINE",
                    help=f"backend.engine of each mlp measurement ({', '.join(ENGINES)}; "
                         "compiled is recorded as backend mlp/compiled)")
    ap.add_argument("--mlp-profile", action="store_true", help="after each mlp measurement, profile its rounds")
    ap.add_argument("--mlp-stragglers", action="store_true",
                    help="after each mlp measurement, time a round with 1, 2 and 3 trials left")
    ap.add_argument("--mlp-torch-prelearning", action="store_true",
                    help="also time neural prelearning with backend.prelearn_engine=torch (the serial engine)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=5, help="repeat runs shorter than --min-seconds up to this often")
    ap.add_argument("--min-seconds", type=float, default=0.5)
    ap.add_argument("--no-python", dest="python", action="store_false", help="skip the plain-Python comparison")
    ap.add_argument("--python-steps", type=int, default=20_000, help="agent-steps of each plain-Python run (about)")
    ap.add_argument("--python-timeout", type=float, default=900)
    ap.add_argument("--cpu", type=int, default=None, help="the CPU to pin to (default: the last allowed one)")
    ap.add_argument("--no-pin", dest="pin", action="store_false", help="do not pin the process to one CPU")
    ap.add_argument("--python-worker", metavar="JOBS", help=argparse.SUPPRESS)
    opts = ap.parse_args(args)
    if opts.python_worker:
        _python_worker(opts.python_worker)
        return []
    try:
        methods = [get_method(m).name for m in opts.methods]
        if other := [m for m in methods if m not in THESIS_METHODS]:  # the deep family has no kernel loop to time
            raise ValueError(f"--methods: the benchmark times the thesis's methods ({', '.join(THESIS_METHODS)}), "
                             f"not {other[0]}")
        games = {e: game_by_name(e) for e in opts.envs}
        if opts.episodes is not None and opts.episodes < 1:
            raise ValueError(f"--episodes must be a positive integer, got {opts.episodes}")
        if opts.mlp_trials < 1:
            raise ValueError(f"--mlp-trials must be a positive integer, got {opts.mlp_trials}")
        if opts.prelearn_episodes < 1:
            raise ValueError(f"--prelearn-episodes must be a positive integer, got {opts.prelearn_episodes}")
        cpu = pin_one_cpu(opts.cpu) if opts.pin else None
    except ValueError as e:
        ap.error(str(e))
    records = []
    for backend in opts.backends:
        records += BENCHMARKS[backend](games, methods, opts)
    print(table(records))
    for line in ratios(records):
        print(line)
    if cpu is not None:
        print(f"pinned to CPU {cpu}")
    ok, msgs = target_check(records)
    checked = "tabular" in opts.backends and [e for e in TARGET_ENVS if e in games] and [m for m in methods if m in CQ_FAMILY]
    if checked:
        print(f"target >= {TARGET_PER_S:,} agent-steps/s (multi, CQ family, {'/'.join(TARGET_ENVS)}): "
              f"{'met' if ok else 'NOT met'}")
        for m in msgs:
            print("  " + m)
    if opts.json:
        with open(opts.json, "w") as f:
            for r in records:
                f.write(json.dumps(public(r)) + "\n")
    return [public(r) for r in records]


if __name__ == "__main__":
    main()
