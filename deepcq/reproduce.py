"""The thesis's evaluation as one command: every method on every game, with the thesis's protocol.

    python -m deepcq.reproduce [trials=50] [games=isr,cmu] [methods=cq,gpcq] [jobs=2] [pursuit_max_steps=1000]

Each (method, game) cell is a normal run directory (the same one ``train.py experiment=thesis``
writes: ``outputs/thesis/<game>/<method>-tabular-seed0``), run through :func:`deepcq.run.run`.
Cells run in parallel over the local cores (joblib processes), heaviest first; a finished cell is
skipped when rerun and an unfinished one resumes from its finished trials.  Every invocation's wall
time is logged in ``outputs/thesis/reproduce.json``; the report states their sum.

Deviation (documented in docs/results.md): the pursuit cells cap episodes at ``pursuit_max_steps``
(default 1,000) instead of docs/behaviour.md's 10,000.  GCQ and GPCQ deadlock on pursuit patterns 5-7,
so every one of their 10,000 episodes runs to the cap: at 10,000 those cells alone take about
2 x 10^10 joint steps (hours on two cores); at 1,000 the whole protocol fits the 30-minute target.
Runs that finish never come near the cap (their truncated share is reported).
``pursuit_max_steps=10000`` runs the exact protocol.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from deepcq import io as dio
from deepcq.methods import BASELINES, CQ_FAMILY

ROOT = Path(__file__).resolve().parents[1]
MAZES = ("tunnel_to_goal", "isr", "cit", "cmu", "tunnel_to_goal3")
THESIS_PURSUIT = tuple(f"pursuit{i}" for i in range(1, 8))
EXTRA_PURSUIT = ("pursuit_id3", "pursuit_id5", "pursuit_id9")  # the original's patterns the thesis did not use
GAMES = MAZES + THESIS_PURSUIT + EXTRA_PURSUIT
GRID_METHODS = BASELINES + CQ_FAMILY  # the reproduce grid, baselines first (methods.METHODS is the registry)
#: Rough relative cost of a cell (for scheduling the heaviest first).
_HEAVY = {("jsaq", "cmu"): 40, ("jsaq", "tunnel_to_goal3"): 30, ("jsq", "tunnel_to_goal3"): 15, ("jsq", "cmu"): 12}


def env_overrides(game: str) -> list[str]:
    if game.startswith("pursuit_id"):
        return ["env=pursuit", f"env.pattern={int(game[len('pursuit_id'):])}", f"env.name={game}"]
    return [f"env={game}"]


PURSUIT_MAX_STEPS = 1_000


def cell_config(method: str, game: str, trials: int, extra: list[str], pursuit_max_steps: int = PURSUIT_MAX_STEPS) -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    cap = [f"max_steps={pursuit_max_steps}"] if game.startswith("pursuit") else []
    overrides = [f"method={method}", *env_overrides(game), "experiment=thesis", f"trials={trials}", *cap,
                 "progress=false", "resume=true", "save_tables=first", "episodes_csv=false",
                 f"cache_dir={ROOT / '.cache' / 'prelearn'}", *extra]
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose(config_name="config", overrides=overrides)
    return OmegaConf.to_container(cfg, resolve=True)


def cell_dir(out: Path, method: str, game: str, seed: int = 0) -> Path:
    return out / game / f"{method}-tabular-seed{seed}"


def is_done(run_dir: Path, trials: int) -> bool:
    path = run_dir / "summary.json"
    if not path.exists():
        return False
    s = json.loads(path.read_text())
    return bool(s.get("complete")) and s.get("trials") == trials


def run_cell(method: str, game: str, trials: int, out: str, extra: list[str], pursuit_max_steps: int) -> tuple[str, str, float]:
    """Run one cell in this process (numba single-threaded)."""
    from deepcq.run import run

    cfg = cell_config(method, game, trials, extra, pursuit_max_steps)
    t0 = time.perf_counter()
    run(cfg, cell_dir(Path(out), method, game, cfg["seed"]), log=lambda *_: None)
    return method, game, time.perf_counter() - t0


def _cost(method: str, game: str) -> float:
    if (method, game) in _HEAVY:
        return _HEAVY[(method, game)]
    if method in ("gcq", "gpcq") and game in ("pursuit5", "pursuit6", "pursuit7", "pursuit_id5", "pursuit_id9"):
        return 35  # deadlocked episodes run to the cap
    return 1


def parse_grid_args(argv: list[str], defaults: dict) -> dict:
    """``key=value`` arguments of the grid commands (reproduce, compare): the keys of ``defaults``
    (``trials``, ``jobs``, ``pursuit_max_steps`` integers >= 1; ``games``, ``methods`` comma lists,
    checked), every other ``key=value`` passed on as a train.py override (``extra``)."""
    opts, extra = dict(defaults), []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep:
            raise ValueError(f"argument {arg!r} is not key=value; allowed keys: {', '.join(opts)}, or any train.py override")
        if key in opts:
            opts[key] = value
        else:
            extra.append(arg)
    try:
        trials, jobs, cap = int(opts["trials"]), int(opts["jobs"]), int(opts["pursuit_max_steps"])
    except ValueError:
        raise ValueError(f"trials, jobs and pursuit_max_steps must be integers, got trials={opts['trials']!r} "
                         f"jobs={opts['jobs']!r} pursuit_max_steps={opts['pursuit_max_steps']!r}") from None
    if trials < 1 or jobs < 1 or cap < 1:
        raise ValueError(f"trials, jobs and pursuit_max_steps must be >= 1, got {trials}, {jobs}, {cap}")
    games = [g for g in opts["games"].split(",") if g]
    methods = [m for m in opts["methods"].split(",") if m]
    for g in games:
        if g not in GAMES:
            raise ValueError(f"unknown game {g!r}; allowed: {', '.join(GAMES)}")
    for m in methods:
        if m not in GRID_METHODS:
            raise ValueError(f"unknown method {m!r}; allowed: {', '.join(GRID_METHODS)}")
    return {**opts, "trials": trials, "jobs": jobs, "games": games, "methods": methods, "extra": extra,
            "pursuit_max_steps": cap}


def parse_args(argv: list[str]) -> dict:
    opts = {"trials": "50", "games": ",".join(GAMES), "methods": ",".join(GRID_METHODS), "jobs": str(os.cpu_count() or 1),
            "out": str(ROOT / "outputs" / "thesis"), "pursuit_max_steps": str(PURSUIT_MAX_STEPS)}
    args = parse_grid_args(argv, opts)
    args["out"] = Path(args["out"])
    return args


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
        from deepcq.run import check_config

        check_config(cell_config(args["methods"][0], args["games"][0], args["trials"], args["extra"]))  # fail early
    except Exception as exc:  # one line, whatever Hydra or we raised
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    from joblib import Parallel, delayed
    from tqdm import tqdm

    cells = [(m, g) for g in args["games"] for m in args["methods"]]
    todo = [c for c in cells if not is_done(cell_dir(args["out"], *c), args["trials"])]
    todo.sort(key=lambda c: -_cost(*c))
    print(f"{len(cells)} cells, {len(cells) - len(todo)} already finished, {len(todo)} to run on {args['jobs']} jobs")
    t0 = time.perf_counter()
    results = Parallel(n_jobs=args["jobs"], return_as="generator_unordered")(
        delayed(run_cell)(m, g, args["trials"], str(args["out"]), args["extra"], args["pursuit_max_steps"]) for m, g in todo
    )
    for method, game, seconds in tqdm(results, total=len(todo), desc="cells", unit="cell"):
        tqdm.write(f"{method:12s} {game:16s} {seconds:8.1f} s")
    wall = time.perf_counter() - t0
    print(f"wall time {wall:.0f} s for {len(todo)} cells")
    if todo:  # every invocation that ran cells is logged; the report sums them
        log_path = args["out"] / "reproduce.json"
        log = json.loads(log_path.read_text()) if log_path.exists() else {"runs": []}
        log["runs"].append({
            "wall_s": wall, "cells_run": len(todo), "trials": args["trials"], "jobs": args["jobs"],
            "cpus": os.cpu_count(), "extra": args["extra"], "pursuit_max_steps": args["pursuit_max_steps"],
            "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
        })
        dio.write_json(log_path, log)
    return 0


if __name__ == "__main__":
    sys.exit(main())
