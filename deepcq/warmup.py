"""Compile every numba loop of the package once, into numba's on-disk cache, before parallel users start.

    python -m deepcq.warmup [PART,...]      PART: tabular, mlp-cq, mlp-others; default: all of them

On a fresh clone the cache is empty, so every process that runs a loop first compiles it: the two
pytest workers and the tests' subprocesses would each compile the same loops at the same time.
Tiny runs of every method on both backends (and of the native TorchRL environment) fill the cache
once; with no part named, in two processes side by side (the CQ family with networks in one, the
rest in the other: about the same compile time each).  Later processes load from the cache.  The
test suite's ``tests/conftest.py`` runs it when no cache file exists.  Nothing is written outside a
temporary folder and numba's ``__pycache__`` folders.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
import tempfile
from pathlib import Path

#: a tiny protocol: enough steps for every loop to run once
TINY = ["trials=2", "episodes=4", "prelearn.episodes=4", "max_steps=40", "save_tables=all"]
MLP = ["backend=mlp", "backend.num_threads=1", "backend.warmup=8", "backend.batch_size=8", "backend.fit_steps=5", "backend.deep.frames=null",
       "backend.deep.envs=2", "backend.deep.batch_size=8", "backend.deep.hidden=[8]"]


def _runs(part: str) -> list[tuple[str, list[str]]]:
    """``(method, overrides)`` of every tiny run of ``part``."""
    from deepcq.methods import BASELINES, CQ_FAMILY, DEEP

    if part == "tabular":
        return [(m, ["backend=tabular"]) for m in BASELINES + CQ_FAMILY]
    if part == "mlp-cq":  # the default engine (compiled: one loop for every method), and one run under torch
        return [(m, MLP) for m in CQ_FAMILY] + [("gpcqwu", [*MLP, "backend.engine=torch"])]
    return [(m, MLP) for m in BASELINES + DEEP] + [("jsq", [*MLP, "backend.engine=torch"])]  # the baselines' one


PARTS = ("tabular", "mlp-cq", "mlp-others")
#: the parts in each of the two processes of a full warm-up (mlp-others first: by the time the
#: tabular part starts, the other process has compiled and cached the prelearning loop both need)
HALVES = ("mlp-cq", "mlp-others,tabular")


def warm(part: str) -> None:
    """Run every method of ``part`` on a tiny protocol, in this process (whose runs then compile as they
    go, not through :func:`deepcq.runs.phases.compile_once`)."""
    import os

    from deepcq.runs.phases import WARMING

    os.environ[WARMING] = "1"
    from deepcq.runs import run as runmod
    from deepcq.studies.reproduce import cell_config

    runs = _runs(part)
    with tempfile.TemporaryDirectory() as tmp:
        for i, (method, overrides) in enumerate(runs):
            cfg = cell_config(method, "tunnel_to_goal", 2, [*TINY, *overrides, f"cache_dir={tmp}/c"])
            runmod.run(cfg, Path(tmp) / str(i), log=lambda *_: None)
        if part == "tabular":  # the traced replay of a learning episode (the last run: a CQ-family one), the joint-state search
            from deepcq.viewers import evaluate
            from deepcq.envs.game import maze_game
            from deepcq.envs.solve import min_joint_steps

            with contextlib.redirect_stdout(io.StringIO()):
                evaluate.main([str(Path(tmp) / str(len(runs) - 1)), "--episode", "1"])
            min_joint_steps(maze_game("tunnel_to_goal"))
    if part == "mlp-others":
        from deepcq.envs.torchrl_env import make

        make("tunnel_to_goal", batch_size=2, max_steps=20).rollout(5, break_when_any_done=False)


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m deepcq.warmup", description=__doc__.splitlines()[0],
        epilog="writes: numba's cache (__pycache__ folders of the package) only; the tiny runs go to a temporary "
               "folder. takes: about a minute from an empty cache (63 s measured on the 2-core build machine, "
               "docs/performance.md), a few seconds when the cache is filled")
    ap.add_argument("parts", nargs="?", help=f"comma list of {', '.join(PARTS)} (default: all, in two processes)")
    argv = ap.parse_args(sys.argv[1:] if argv is None else argv)
    parts = argv.parts.split(",") if argv.parts else None
    bad = [p for p in parts or [] if p not in PARTS]
    if bad:
        print(f"error: unknown part {bad[0]!r}; allowed: {', '.join(PARTS)}", file=sys.stderr)
        return 2
    if parts is None:
        procs = [subprocess.Popen([sys.executable, "-m", "deepcq.warmup", half]) for half in HALVES]
        return max(p.wait() for p in procs)
    for part in parts:
        warm(part)
    return 0


if __name__ == "__main__":
    sys.exit(main())
