"""Overlay the learning curves of any run directories and print their final statistics.

    python -m deepcq.plot RUN_DIR [RUN_DIR ...] [--out FILE.png] [--metric steps|return|augmented|finished]
                          [--block 100] [--x episodes|frames] [--last 100]

A RUN_DIR may be a run directory, a glob (quoted) or any directory above runs (a sweep's
``multirun/...``): every run below it is taken. Each curve is the mean over a run's trials per
block of episodes, with a band from the 10th to the 90th percentile of the trials; it is labelled
by the settings in which the runs' resolved configs differ (``method=gpcqwu backend=mlp``). The
table gives the metric's mean and standard deviation over the last ``--last`` episodes of all
trials pooled (docs/behaviour.md 6), the finished share, the trials, and Welch's t-test p-value of
the trials' final means against the first run. Works for every backend: it reads only the records
every run writes (``trials/trial_NNN.npz``, ``config.yaml``).
"""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path

import numpy as np
import yaml

METRICS = {"steps": "steps per episode", "return": "return per episode (mean over agents)",
           "augmented": "augmented pairs (sum over agents)", "finished": "finished share"}
#: settings that do not change what a run learns: never used to tell runs apart
IGNORED = {"resume", "progress", "cache_dir", "episodes_csv", "save_tables", "hydra"}


class NotARun(ValueError):
    """A path that is not a run directory and has none below it (one line)."""


def find_runs(specs: list[str]) -> list[Path]:
    """The run directories that ``specs`` name (in order, each once)."""
    runs: list[Path] = []
    for spec in specs:
        paths = [Path(p) for p in sorted(glob.glob(spec))] if any(c in spec for c in "*?[") else [Path(spec)]
        if not paths:
            raise NotARun(f"{spec}: no such file or directory")
        for path in paths:
            if is_run(path):
                found = [path]
            elif path.is_dir():
                found = sorted(p.parent for p in path.rglob("config.yaml") if is_run(p.parent))
            else:
                found = []
            if not found:
                raise NotARun(f"{path}: not a run directory (no config.yaml with trials/trial_*.npz), nor any below it")
            runs += [p for p in found if p not in runs]
    return runs


def is_run(path: Path) -> bool:
    return (path / "config.yaml").is_file() and any((path / "trials").glob("trial_*.npz"))


def records(run: Path, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """``[trials, episodes]`` of ``metric`` and of the steps (for the joint-step axis), finished trials only."""
    values, steps = [], []
    for path in sorted((run / "trials").glob("trial_*.npz")):
        try:
            with np.load(path) as z:
                s = z["steps"].astype(float)
                if metric == "steps":
                    v = s
                elif metric == "return":
                    v = z["returns"].astype(float).mean(axis=1)
                elif metric == "augmented":
                    v = z["augmented"].astype(float).sum(axis=1)
                else:
                    v = 1.0 - z["truncated"].astype(float)
        except Exception as exc:  # noqa: BLE001 - any unreadable trial file: one line naming it
            raise NotARun(f"{path} is damaged ({type(exc).__name__})") from None
        values.append(v)
        steps.append(s)
    n = min(len(v) for v in values)  # an interrupted run may hold trials of another length: align
    return np.stack([v[:n] for v in values]), np.stack([s[:n] for s in steps])


def flat_config(run: Path) -> dict:
    from deepcq.runs.schema import flatten

    cfg = yaml.safe_load((run / "config.yaml").read_text()) or {}
    return flatten({k: v for k, v in cfg.items() if k not in IGNORED})


def labels(runs: list[Path]) -> list[str]:
    """Each run's label: the settings in which the runs differ (``*.name`` shown by its group), else its directory."""
    configs = [flat_config(r) for r in runs]
    keys = sorted({k for c in configs for k in c})
    differ = [k for k in keys if len({repr(c.get(k)) for c in configs}) > 1]
    # a group's other keys follow its name (method.switches...): show the group's name only
    names = {k.rsplit(".", 1)[0] for k in differ if k.endswith(".name")}
    shown = [k for k in differ if k.endswith(".name") or k.split(".", 1)[0] not in names]
    out = []
    for run, cfg in zip(runs, configs):
        parts = [f"{k.removesuffix('.name')}={cfg.get(k)}" for k in shown]
        out.append(" ".join(parts) if parts else run.name)
    if len(set(out)) < len(out):  # same settings (e.g. the same run twice): the directories tell them apart
        out = [f"{lab} ({run})" for lab, run in zip(out, runs)]
    return out


def block_means(values: np.ndarray, block: int) -> np.ndarray:
    n = values.shape[1] // block
    return values[:, : n * block].reshape(len(values), n, block).mean(axis=2)


def summary_rows(runs: list[Path], names: list[str], metric: str, last: int) -> list[dict]:
    from deepcq.significance import welch_p

    rows, first = [], None
    for run, name in zip(runs, names):
        values, _ = records(run, metric)
        finished, _ = records(run, "finished")
        tail = values[:, -last:]
        means = tail.mean(axis=1)
        p = welch_p(first, means) if first is not None else float("nan")
        first = means if first is None else first
        pooled = tail.ravel()
        rows.append({"label": name, "mean": float(pooled.mean()),
                     "std": float(pooled.std(ddof=1)) if pooled.size > 1 else 0.0,
                     "finished": float(finished[:, -last:].mean()), "trials": len(values), "p": p})
    return rows


def table(rows: list[dict], metric: str, last: int) -> str:
    head = f"{'run':40s} {metric + f' (last {last})':>22s} {'finished':>9s} {'trials':>6s} {'p vs first':>10s}"
    lines = [head]
    for r in rows:
        p = "-" if np.isnan(r["p"]) else f"{r['p']:.2g}"
        lines.append(f"{r['label'][:40]:40s} {r['mean']:>12.4g} ± {r['std']:<7.3g} {r['finished']:>9.3f} "
                     f"{r['trials']:>6d} {p:>10s}")
    return "\n".join(lines)


def plot(runs: list[Path], out: Path, metric: str = "steps", block: int = 100, x: str = "episodes") -> list[str]:
    from deepcq.viewers import figures

    names = labels(runs)
    curves, xs = {}, {}
    for run, name in zip(runs, names):
        values, steps = records(run, metric)
        b = max(1, min(block, values.shape[1]))
        curves[name] = block_means(values, b)
        if x == "frames":  # joint steps so far at each block's end, mean over trials
            xs[name] = np.cumsum(steps, axis=1)[:, b - 1::b][:, : curves[name].shape[1]].mean(axis=0)
        else:
            xs[name] = (np.arange(curves[name].shape[1]) + 1) * b
    out.parent.mkdir(parents=True, exist_ok=True)
    figures.learning_curves(out, curves, title=f"{METRICS[metric]}, mean over trials per {block} episodes",
                            xs=xs, xlabel="joint steps" if x == "frames" else "episode",
                            ylabel=f"{metric} per {block} episodes", log=metric == "steps")
    return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m deepcq.plot", description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories, globs, or directories with runs below them")
    ap.add_argument("--out", type=Path, default=Path("curves.png"))
    ap.add_argument("--metric", choices=list(METRICS), default="steps")
    ap.add_argument("--block", type=int, default=100, help="episodes per point")
    ap.add_argument("--x", choices=("episodes", "frames"), default="episodes", help="frames: joint steps")
    ap.add_argument("--last", type=int, default=100, help="episodes of the final statistic")
    args = ap.parse_args(argv)
    try:
        if args.block < 1 or args.last < 1:
            raise NotARun(f"--block and --last must be positive integers, got {args.block} and {args.last}")
        runs = find_runs(args.runs)
        names = plot(runs, args.out, args.metric, args.block, args.x)
        rows = summary_rows(runs, names, args.metric, args.last)
    except (NotARun, OSError, yaml.YAMLError) as exc:
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    print(table(rows, args.metric, args.last))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
