"""How a run and a sweep end on the terminal: one line per run (the whole summary stays in
``summary.json``; ``verbose=true`` prints it) and, at the end of ``train.py -m``, one table with a row
per job: the settings that vary, the final statistics, the wall time and the run directory."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def summary_line(summary: dict, run_dir) -> str:
    """``gpcq tabular tunnel_to_goal: 12.4 ± 1.3 steps (last 100 episodes), finished 100 %, ... -> DIR``."""
    return (f"{summary.get('method')} {summary.get('backend')} {summary.get('env')}: "
            f"{summary['steps_mean']:.2f} ± {summary['steps_std']:.2f} steps (last 100 episodes of every trial), "
            f"finished {100 * summary['finished_share']:.0f} %, augmented pairs {summary.get('augmented_mean', 0):.1f}, "
            f"{summary.get('trials_done')} of {summary.get('trials')} trials, {summary.get('wall_s', 0):.1f} s -> {run_dir}")


def print_sweep_table(jobs, out=sys.stdout) -> int:
    """The sweep's table (rows sorted by final mean steps, best first); returns the exit status: 1 when
    a job left no summary (its error is on a line of its own above), else 0."""
    rows, failed = [], 0
    for job in jobs:
        try:
            s = json.loads((Path(job.run_dir) / "summary.json").read_text())
        except (OSError, ValueError):
            s = None
        if s is None or not s.get("complete"):
            failed += 1
        rows.append((job, s))
    keys = sorted({k for job, _ in rows for k in job.varying})
    head = [*keys, "steps (last 100)", "finished", "trials", "wall s", "run directory"]
    table = []
    for job, s in sorted(rows, key=lambda r: (r[1] is None, r[1]["steps_mean"] if r[1] else 0.0)):
        cells = [job.varying.get(k, "") for k in keys]
        if s is None:
            cells += ["failed", "", "", "", str(job.run_dir)]
        else:
            cells += [f"{s['steps_mean']:.2f} ± {s['steps_std']:.2f}", f"{100 * s['finished_share']:.0f} %",
                      f"{s.get('trials_done')}/{s.get('trials')}", f"{s.get('wall_s', 0):.1f}", str(job.run_dir)]
        table.append(cells)
    widths = [max(len(str(c)) for c in col) for col in zip(head, *table)]
    fmt = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    print(f"\nsweep: {len(jobs)} jobs, best first" + (f"; {failed} failed or unfinished" if failed else ""), file=out)
    print(fmt(head), file=out)
    for cells in table:
        print(fmt(cells), file=out)
    return 1 if failed else 0
