"""Overlay the learning curves of any run directories and print their final statistics.

    python -m deepcq.plot RUN_DIR [RUN_DIR ...] [--out FILE.png] [--metric steps|return|augmented|finished]
                          [--block 100] [--x episodes|frames] [--last 100] [--by-seed]

A RUN_DIR may be a run directory, a glob (quoted) or any directory above runs (a sweep's
``multirun/...``): every finished run below it is taken, and an unfinished one (no ``summary.json``, or
one that is not complete: a run in progress or interrupted) is skipped with a one-line note, as is a
glob's match that holds no run; a run named itself is drawn from the trials it has finished.  Runs of
one configuration that differ only in their seed (or trial count) are pooled into one curve, the mean
over all their trials per block of episodes, with a band from the 10th to the 90th percentile of those
trials; ``--by-seed`` keeps every run apart.  A curve is labelled by the settings in which the runs'
resolved configs (``config.yaml``) differ (``method=gpcqwu backend=mlp``), never by the directory's
name; the title gives what they share.  The table gives the metric's mean and standard deviation over
the last ``--last`` episodes of all trials pooled (docs/behaviour.md 6), the finished share, the
trials, and Welch's t-test p-value of the trials' final means against the first curve's.  Works for
every backend: it reads only the records every run writes (``trials/trial_NNN.npz``, ``config.yaml``).
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import sys
from pathlib import Path

import numpy as np
import yaml

METRICS = {"steps": "steps per episode", "return": "return per episode (mean over agents)",
           "augmented": "augmented pairs (sum over agents)", "finished": "finished share"}
#: settings that do not change what a run learns: never used to tell runs apart
IGNORED = {"resume", "overwrite", "verbose", "progress", "cache_dir", "episodes_csv", "save_tables", "hydra",
           "checkpoint_every", "logger"}
#: settings in which the runs of one configuration may differ and still be pooled into one curve
POOLED = ("seed", "trials")


class NotARun(ValueError):
    """A path that is not a run directory and has none below it (one line)."""


@dataclasses.dataclass
class Curve:
    """The runs drawn as one curve (one run, or one configuration's seeds) and its label."""

    runs: list[Path]
    label: str = ""


def find_runs(specs: list[str], note=lambda line: print(line, file=sys.stderr)) -> list[Path]:
    """The run directories that ``specs`` name (in order, each once).  A glob's match or a directory
    scanned for runs yields its finished runs only; what it skips is told by ``note`` (one line each)."""
    runs: list[Path] = []
    for spec in specs:
        pattern = any(c in spec for c in "*?[")
        paths = [Path(p) for p in sorted(glob.glob(spec))] if pattern else [Path(spec)]
        if not paths:
            raise NotARun(f"{spec}: no such file or directory")
        found_any = False
        for path in paths:
            if is_run(path):
                if pattern and not finished(path):
                    note(f"note: skipped {path}: {unfinished_why(path)}")
                    continue
                if not finished(path):
                    note(f"note: {path}: {unfinished_why(path)}; drawn from the trials it has finished")
                found = [path]
            elif path.is_dir():
                below = sorted(p.parent for p in path.rglob("config.yaml") if is_run(p.parent))
                found = [p for p in below if finished(p)]
                for p in below:
                    if not finished(p):
                        note(f"note: skipped {p}: {unfinished_why(p)}")
                if not found and pattern:
                    if not below:
                        note(f"note: skipped {path}: not a run directory, nor any below it")
                    continue
            else:
                found = []
                if pattern:
                    note(f"note: skipped {path}: not a run directory")
                    continue
            if not found:
                raise NotARun(f"{path}: not a run directory (no config.yaml with trials/trial_*.npz), nor any "
                              "finished run below it")
            found_any = True
            runs += [p for p in found if p not in runs]
        if not found_any:
            raise NotARun(f"{spec}: no finished run matches")
    return runs


def is_run(path: Path) -> bool:
    return (path / "config.yaml").is_file() and any((path / "trials").glob("trial_*.npz"))


def _summary(run: Path) -> dict | None:
    try:
        return json.loads((run / "summary.json").read_text())
    except (OSError, ValueError):
        return None


def finished(run: Path) -> bool:
    """Whether ``run`` has finished: its ``summary.json`` says complete."""
    s = _summary(run)
    return bool(s and s.get("complete"))


def unfinished_why(run: Path) -> str:
    s = _summary(run)
    done = len(list((run / "trials").glob("trial_*.npz")))
    if s is None:
        return f"unfinished (no summary.json; {done} trials on disk)"
    return f"unfinished ({s.get('trials_done', done)} of {s.get('trials', '?')} trials)"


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


def curve_records(curve: Curve, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """The trials of every run of ``curve`` together (aligned to the shortest)."""
    parts = [records(r, metric) for r in curve.runs]
    n = min(v.shape[1] for v, _ in parts)
    return np.concatenate([v[:, :n] for v, _ in parts]), np.concatenate([s[:, :n] for _, s in parts])


def flat_config(run: Path) -> dict:
    from deepcq.runs.schema import flatten

    cfg = yaml.safe_load((run / "config.yaml").read_text()) or {}
    return flatten({k: v for k, v in cfg.items() if k not in IGNORED})


def group_runs(runs: list[Path], by_seed: bool = False) -> list[Curve]:
    """One curve per configuration (its runs differing only in :data:`POOLED`), in the order of each
    configuration's first run; with ``by_seed``, one per run."""
    if by_seed:
        return [Curve([r]) for r in runs]
    curves: dict[str, Curve] = {}
    for run in runs:
        key = json.dumps({k: v for k, v in flat_config(run).items() if k not in POOLED}, sort_keys=True, default=str)
        curves.setdefault(key, Curve([])).runs.append(run)
    return list(curves.values())


def _shown(k: str, v) -> str:
    return f"{k.removesuffix('.name')}={v}"


def labels(curves: list[Curve]) -> tuple[list[str], str]:
    """Each curve's label, the settings in which the curves differ (``*.name`` shown by its group's name,
    the seed when a curve is one run among others of its configuration), and the title's common part
    (method, backend, game)."""
    configs = [flat_config(c.runs[0]) for c in curves]
    pooled = [len(c.runs) > 1 for c in curves]
    keys = sorted({k for c in configs for k in c})
    differ = [k for k in keys if len({repr(c.get(k)) for c in configs}) > 1
              and (k not in POOLED or not any(pooled))]
    # a group's other keys follow its name (method.switches...): show the group's name only
    names = {k.rsplit(".", 1)[0] for k in differ if k.endswith(".name")}
    shown = [k for k in differ if k.endswith(".name") or k.split(".", 1)[0] not in names]
    out = []
    for curve, cfg in zip(curves, configs):
        parts = [_shown(k, cfg.get(k)) for k in shown if k not in POOLED]
        if len(curve.runs) > 1:
            parts.append(f"{len(curve.runs)} seeds")
        elif "seed" in shown:
            parts.append(f"seed={cfg.get('seed')}")
        out.append(" ".join(parts) if parts else " ".join(
            _shown(k, cfg.get(k)) for k in ("method.name", "backend.name", "env.name") if k in cfg))
    if len(set(out)) < len(out):  # the same settings twice (copies of one run): number them
        out = [f"{lab} #{i + 1}" for i, lab in enumerate(out)]
    common = [_shown(k, configs[0][k]) for k in ("method.name", "backend.name", "env.name")
              if k not in differ and k in configs[0]]
    return out, " ".join(common)


def block_means(values: np.ndarray, block: int) -> np.ndarray:
    n = values.shape[1] // block
    return values[:, : n * block].reshape(len(values), n, block).mean(axis=2)


def summary_rows(curves: list[Curve], metric: str, last: int) -> list[dict]:
    from deepcq.significance import welch_p

    rows, first = [], None
    for curve in curves:
        values, _ = curve_records(curve, metric)
        finished_, _ = curve_records(curve, "finished")
        tail = values[:, -last:]
        means = tail.mean(axis=1)
        p = welch_p(first, means) if first is not None else float("nan")
        first = means if first is None else first
        pooled = tail.ravel()
        rows.append({"label": curve.label, "mean": float(pooled.mean()),
                     "std": float(pooled.std(ddof=1)) if pooled.size > 1 else 0.0,
                     "finished": float(finished_[:, -last:].mean()), "trials": len(values), "runs": len(curve.runs),
                     "p": p})
    return rows


def table(rows: list[dict], metric: str, last: int) -> str:
    head = (f"{'run':40s} {metric + f' (last {last})':>22s} {'finished':>9s} {'trials':>6s} {'runs':>5s} "
            f"{'p vs first':>10s}")
    lines = [head]
    for r in rows:
        p = "-" if np.isnan(r["p"]) else f"{r['p']:.2g}"
        lines.append(f"{r['label'][:40]:40s} {r['mean']:>12.4g} ± {r['std']:<7.3g} {r['finished']:>9.3f} "
                     f"{r['trials']:>6d} {r['runs']:>5d} {p:>10s}")
    return "\n".join(lines)


def ylabel(metric: str, block: int) -> str:
    """What the y axis shows: ``mean steps per episode, blocks of 100 episodes``."""
    return f"mean {METRICS[metric]}, blocks of {block} episodes"


def plot(runs: list[Path], out: Path, metric: str = "steps", block: int = 100, x: str = "episodes",
         by_seed: bool = False) -> list[Curve]:
    """Draw the curves of ``runs`` (pooled by configuration unless ``by_seed``) into ``out``; returns them,
    labelled."""
    from deepcq.viewers import figures

    curves = group_runs(runs, by_seed)
    names, common = labels(curves)
    drawn, xs = {}, {}
    for curve, name in zip(curves, names):
        curve.label = name
        values, steps = curve_records(curve, metric)
        b = max(1, min(block, values.shape[1]))
        drawn[name] = block_means(values, b)
        if x == "frames":  # joint steps so far at each block's end, mean over trials
            xs[name] = np.cumsum(steps, axis=1)[:, b - 1::b][:, : drawn[name].shape[1]].mean(axis=0)
        else:
            xs[name] = (np.arange(drawn[name].shape[1]) + 1) * b
    out.parent.mkdir(parents=True, exist_ok=True)
    title = (f"{common}: " if common else "") + "mean over trials, band 10th-90th percentile"
    figures.learning_curves(out, drawn, title=title, xs=xs, xlabel="joint steps" if x == "frames" else "episode",
                            ylabel=ylabel(metric, block), log=metric == "steps")
    return curves


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m deepcq.plot", description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog="Runs of one configuration that differ only in seed are one curve (mean over all their trials, band "
               "10th-90th percentile over those trials) unless --by-seed. writes: the figure --out only (a file the "
               "repository tracks only with --overwrite) and the table on stdout. takes: a second or two (reading "
               "the runs' trial files)")
    ap.add_argument("runs", nargs="+", help="run directories, globs, or directories with runs below them")
    ap.add_argument("--out", type=Path, default=Path("curves.png"), help="the figure")
    ap.add_argument("--metric", choices=list(METRICS), default="steps", help="what the y axis shows")
    ap.add_argument("--block", type=int, default=100, help="episodes per point")
    ap.add_argument("--x", choices=("episodes", "frames"), default="episodes", help="frames: joint steps")
    ap.add_argument("--last", type=int, default=100, help="episodes of the final statistic")
    ap.add_argument("--by-seed", action="store_true", help="one curve per run, not per configuration")
    ap.add_argument("--overwrite", action="store_true", help="let --out replace a file the repository tracks")
    args = ap.parse_args(argv)
    from deepcq.io import refuse_tracked

    try:
        if args.block < 1 or args.last < 1:
            raise NotARun(f"--block and --last must be positive integers, got {args.block} and {args.last}")
        if not args.overwrite and (why := refuse_tracked(args.out)):
            raise NotARun(why)
        runs = find_runs(args.runs)
        curves = plot(runs, args.out, args.metric, args.block, args.x, args.by_seed)
        rows = summary_rows(curves, args.metric, args.last)
    except (NotARun, OSError, yaml.YAMLError) as exc:
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    print(table(rows, args.metric, args.last))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
