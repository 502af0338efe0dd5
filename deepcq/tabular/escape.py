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
from deepcq.checkpoint import NO_SLOT, Slot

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


def train_with_probes(learner, episodes: int, chunk: int = 500, progress=None,
                      slot: Slot = NO_SLOT) -> tuple[TrialResult, ProbeLog]:
    """``learner.train(episodes)`` with the probes of :func:`probe_starts`; returns the records of all
    ``episodes`` and the probes' log.  ``slot``: checkpoints between chunks (:mod:`deepcq.checkpoint`),
    which hold where the schedule is, the records so far and, during a probe, the state it may go
    back to; resumed from ``slot.state`` when it has one."""
    params = learner.params
    starts = probe_starts(episodes, params.escape_after, params.escape_probe, params.escape_window)
    with_wu, without_wu = learner.method, dataclasses.replace(learner.method, update_unaugmented=False)
    # the schedule: Q_k-updating stretches, and each probe's episodes without wU then its window with wU
    segments, at_end = [], 0
    for at in starts:
        segments += [("wu", at - at_end), ("probe", params.escape_probe), ("window", params.escape_window)]
        at_end = at + params.escape_probe + params.escape_window
    segments.append(("wu", episodes - at_end))
    ctx = {"segment": 0, "parts": [], "saved": None, "before": None, "log": ProbeLog(), "inner": None,
           "spent": 0.0}
    if slot.state is not None:
        ctx = slot.state["probes"]
        learner.restore(slot.state["learner"])
    parts, log = ctx["parts"], ctx["log"]
    t0 = time.perf_counter() - ctx["spent"]

    def boundary(inner: dict | None) -> None:
        """Between chunks (``inner``: the train call's progress) or between segments (None)."""
        cut = [] if inner is None else [inner["out"][i][: inner["done"]] for i in range(len(RECORD_FIELDS))]
        slot.records(0, lambda: {f: np.concatenate([p[f] for p in parts] + cut[i:i + 1])
                                 for i, f in enumerate(RECORD_FIELDS)})
        done = sum(len(p["steps"]) for p in parts) + (0 if inner is None else inner["done"])
        slot.boundary(lambda: {"learner": learner.capture(),
                               "probes": {**ctx, "inner": inner, "spent": time.perf_counter() - t0}},
                      lambda: {0: done}, episodes)

    for i in range(ctx["segment"], len(segments)):
        kind, n = segments[i]
        resume, ctx["inner"], ctx["segment"] = ctx["inner"], None, i
        if kind == "probe" and resume is None:
            steps = np.concatenate([p["steps"] for p in parts])
            ctx["before"] = steps[-params.escape_window:]
            ctx["saved"] = copy.deepcopy(learner.state)
            learner.state.q[:] = learner.prelearned_q
        learner.method = without_wu if kind == "probe" else with_wu
        result = learner.train(n, chunk=chunk, progress=progress, boundary=boundary if slot.active else None,
                               resume=resume, hold=slot.atomic)
        parts.append({f: getattr(result, f) for f in RECORD_FIELDS})
        if kind == "window":
            keep = shorter(parts[-1]["steps"], ctx["before"])
            if not keep:
                saved = ctx["saved"]
                saved.ep[:] = learner.state.ep  # the episode count goes on
                learner.state = saved
            ctx["saved"] = None
            log.starts.append(len(np.concatenate([p["steps"] for p in parts])) - params.escape_probe
                              - params.escape_window)
            log.kept.append(keep)
        if slot.active and i + 1 < len(segments):
            ctx["segment"] = i + 1
            boundary(None)
    learner.method = with_wu
    records = {f: np.concatenate([p[f] for p in parts]) for f in RECORD_FIELDS}
    tables = {**learner.state.tables(), "probes": np.array(list(zip(log.starts, log.kept)), np.int64).reshape(-1, 2)}
    return TrialResult(**records, tables=tables, wall_s=time.perf_counter() - t0), log
