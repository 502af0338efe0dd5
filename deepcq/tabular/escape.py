"""``escape=probe``: a way out of the local minima wU's updates of ``Q_k`` can leave (docs/behaviour.md
5, "Escape"; the thesis's future work 4).

Why they arise (traced on CIT, docs/extensions.md): with wU every unaugmented step is a Q-learning
update of ``Q_k``, so the collisions of the first, chaotic episodes are learned into ``Q_k`` before 20
differing rewards fill the detector's stage-1 windows.  ``Q_k`` sees only the agent's own state, so
the only avoidance it can express is a fixed other route; once an agent keeps to it, the agents
never meet, no pair opens, and the route is kept for good although waiting for the other agent (what
an augmented pair can express) is shorter.

The probe tests that: at episode ``after`` (then after twice the previous gap, and so on) it keeps a
copy of the learner's state, puts every ``Q_k`` back to its prelearned values and runs ``probe``
episodes without wU (the method's other switches unchanged), so that the meetings happen again and
the detector opens the pairs; then ``window`` episodes with wU again.  It keeps the probe's state if
those ``window`` episodes are shorter than the ``window`` before it by Welch's one-sided t-test at
p < 0.05, and otherwise goes back to the copy (``Q_k``, pairs, windows; the episode count and the
random stream go on).  The probes' episodes are learning episodes like any other and are recorded;
the trial's tables get ``probes``: one row per probe, its first episode and whether it was kept.
"""

from __future__ import annotations

import copy
import dataclasses
import time
import warnings

import numpy as np
from scipy import stats

from deepcq.results import RECORD_FIELDS, TrialResult

ALPHA = 0.05


@dataclasses.dataclass
class ProbeLog:
    """What the probes did: the episode each began at, and whether its state was kept."""

    starts: list[int] = dataclasses.field(default_factory=list)
    kept: list[bool] = dataclasses.field(default_factory=list)


def probe_starts(episodes: int, after: int, probe: int, window: int, last: int = 100) -> list[int]:
    """Episodes at which probes begin: ``after``, then each one twice the previous gap later, as long
    as a probe and its comparison window end before the last ``last`` episodes."""
    starts, at, gap = [], after, after
    while at >= window and at + probe + window <= episodes - last:
        starts.append(at)
        at, gap = at + probe + window + 2 * gap, 2 * gap
    return starts


def shorter(after: np.ndarray, before: np.ndarray) -> bool:
    """Whether episodes ``after`` are shorter than ``before`` (Welch's one-sided t-test, p < ALPHA)."""
    if np.array_equal(np.sort(after), np.sort(before)):
        return False
    with warnings.catch_warnings():  # scipy warns of nearly identical windows
        warnings.simplefilter("ignore", RuntimeWarning)
        p = stats.ttest_ind(after, before, equal_var=False, alternative="less").pvalue
    return bool(np.isfinite(p) and p < ALPHA)


def train_with_probes(learner, episodes: int, chunk: int = 500, progress=None) -> tuple[TrialResult, ProbeLog]:
    """``learner.train(episodes)`` with the probes of :func:`probe_starts`; returns the records of all
    ``episodes`` and the probes' log."""
    params = learner.params
    starts = probe_starts(episodes, params.escape_after, params.escape_probe, params.escape_window)
    with_wu, without_wu = learner.method, dataclasses.replace(learner.method, update_unaugmented=False)
    parts, log, done, t0 = [], ProbeLog(), 0, time.perf_counter()

    def run(n: int, method) -> None:
        nonlocal done
        learner.method = method
        parts.append(learner.train(n, chunk=chunk, progress=progress))
        done += n

    for at in starts:
        run(at - done, with_wu)
        steps = np.concatenate([p.steps for p in parts])
        before = steps[-params.escape_window:]
        saved = copy.deepcopy(learner.state)
        learner.state.q[:] = learner.prelearned_q
        run(params.escape_probe, without_wu)
        run(params.escape_window, with_wu)
        keep = shorter(parts[-1].steps, before)
        if not keep:
            saved.ep[:] = learner.state.ep  # the episode count goes on
            learner.state = saved
        log.starts.append(at)
        log.kept.append(keep)
    run(episodes - done, with_wu)
    learner.method = with_wu
    records = {f: np.concatenate([getattr(p, f) for p in parts]) for f in RECORD_FIELDS}
    tables = {**learner.state.tables(), "probes": np.array(list(zip(log.starts, log.kept)), np.int64).reshape(-1, 2)}
    return TrialResult(**records, tables=tables, wall_s=time.perf_counter() - t0), log
