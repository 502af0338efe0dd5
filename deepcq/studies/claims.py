"""The thesis's qualitative claims as checks over run summaries: the project's regression suite.

A claim maps results ``{(method, game): summary}`` to ``(holds, measured)``; the report prints
them, the default tests check the cheapest on reduced budgets and ``pytest -m slow`` all of them on
the full protocol.  A claim whose cells are missing reports ``None``.
"""

from __future__ import annotations

import dataclasses
import json
from importlib import resources
from pathlib import Path
from typing import Callable

from deepcq.runs.rundir import run_name


def thesis_tables() -> dict:
    """The thesis's figures (copied from the project's spec; source: the thesis's tables 4.3-5.3)."""
    return json.loads(resources.files("deepcq").joinpath("data", "thesis_tables.json").read_text())


MIN_STEPS = thesis_tables()["min_steps"]

Results = dict  # {(method, game): summary}


def load_results(out_dir: str | Path, tagged: bool = False) -> Results:
    """Every ``<game>/<method>-tabular-seed*/summary.json`` under ``out_dir``: the cells at reproduce's
    default settings (with ``tagged``, those at other settings too, ``...-seed0-<tag>``)."""
    from deepcq.studies.reproduce import is_tagged

    results = {}
    for path in sorted(Path(out_dir).glob(f"*/{run_name('*', 'tabular', '*')}/summary.json")):
        if is_tagged(path.parent.name) and not tagged:
            continue
        s = json.loads(path.read_text())
        results[(s["method"], path.parent.parent.name)] = s
    return results


@dataclasses.dataclass(frozen=True)
class Claim:
    key: str
    text: str
    cells: tuple[tuple[str, str], ...]
    check: Callable[[Results], tuple[bool, str]]

    def evaluate(self, results: Results) -> tuple[bool | None, str]:
        missing = [c for c in self.cells if c not in results]
        if missing:
            return None, f"missing {len(missing)} cells, e.g. {missing[0][0]} on {missing[0][1]}"
        return self.check(results)


def _fmt(s: dict) -> str:
    return f"{s['steps_mean']:.2f}±{s['steps_std']:.2f}"


def _all(results, cells, pred, show) -> tuple[bool, str]:
    ok = all(pred(results[c]) for c in cells)
    return ok, "; ".join(f"{m} {g}: {show(results[(m, g)])}" for m, g in cells)


def _minimum_zero_spread(games, methods):
    cells = tuple((m, g) for g in games for m in methods)

    def check(r):
        ok = all(abs(r[c]["steps_mean"] - MIN_STEPS[c[1]]) < 1e-9 and r[c]["steps_std"] == 0.0 for c in cells)
        return ok, "; ".join(f"{m} {g}: {_fmt(r[(m, g)])} (min {MIN_STEPS[g]})" for m, g in cells)

    return cells, check


def _finished(games, methods, pred):
    cells = tuple((m, g) for g in games for m in methods)

    def check(r):
        return _all(r, cells, lambda s: pred(s["finished_share"]), lambda s: f"finished {s['finished_share']:.2f}")

    return cells, check


def _zero_spread(games, methods):
    cells = tuple((m, g) for g in games for m in methods)

    def check(r):
        return _all(r, cells, lambda s: s["steps_std"] == 0.0 and s["finished_share"] == 1.0, _fmt)

    return cells, check


def _fewer(key, better, worse, games):
    cells = tuple((m, g) for g in games for m in (better, worse))
    label = "steps" if key == "steps_mean" else "augmented pairs"

    def check(r):
        ok = all(r[(better, g)][key] < r[(worse, g)][key] for g in games)
        shown = "; ".join(f"{g}: {better} {r[(better, g)][key]:.2f} vs {worse} {r[(worse, g)][key]:.2f}" for g in games)
        return ok, f"{label}: {shown}"

    return cells, check


def _reaches_minimum(method, games):
    cells = tuple((method, g) for g in games)

    def check(r):
        ok = all(r[(method, g)]["steps_mean"] < MIN_STEPS[g] + 0.5 and r[(method, g)]["finished_share"] == 1.0
                 for g in games)
        return ok, "; ".join(f"{g}: {_fmt(r[(method, g)])} (min {MIN_STEPS[g]})" for g in games)

    return cells, check


def _far_from_optimum(methods, games, factor=2.0):
    cells = tuple((m, g) for g in games for m in methods)

    def check(r):
        ok = all(r[c]["steps_mean"] > factor * MIN_STEPS[c[1]] for c in cells)
        return ok, "; ".join(f"{m} {g}: {_fmt(r[(m, g)])} (min {MIN_STEPS[g]})" for m, g in cells)

    return cells, check


MAZE_METHODS = ("independent", "jsq", "jsaq", "cq", "gcq", "pcq", "gpcq", "gpcqbd", "gpcqwu")


def _highest(method, games):
    cells = tuple((m, g) for g in games for m in MAZE_METHODS)

    def check(r):
        ok, parts = True, []
        for g in games:
            top = max(MAZE_METHODS, key=lambda m: r[(m, g)]["steps_mean"])
            ok &= top == method
            parts.append(f"{g}: {method} {r[(method, g)]['steps_mean']:.2f}, highest {top} {r[(top, g)]['steps_mean']:.2f}")
        return ok, "; ".join(parts)

    return cells, check


def _claim(key, text, spec):
    cells, check = spec
    return Claim(key, text, cells, check)


P = [f"pursuit{i}" for i in range(1, 8)]
G4 = ("gcq", "gpcq", "gpcqbd", "gpcqwu")
CLAIMS = (
    _claim("pursuit_1_3_minimum", "Pursuit patterns 1-3: GCQ, GPCQ, GPCQBD and GPCQwU finish in the minimum steps with zero spread.",
           _minimum_zero_spread(P[:3], G4)),
    _claim("pursuit_5_7_deadlock", "Pursuit patterns 5-7: GPCQ and GCQ rarely finish (deadlock; finished share below 0.5).",
           _finished(P[4:], ("gcq", "gpcq"), lambda f: f < 0.5)),
    _claim("pursuit_5_7_bd_wu_finish", "Pursuit patterns 5-7: GPCQBD and GPCQwU finish almost always (finished share at least 0.95).",
           _finished(P[4:], ("gpcqbd", "gpcqwu"), lambda f: f >= 0.95)),
    _claim("pursuit_4_7_wu_zero_spread", "GPCQwU has zero spread on pursuit patterns 4-7.", _zero_spread(P[3:], ("gpcqwu",))),
    _claim("maze_gpcq_fewer_steps", "Mazes: GPCQ has fewer mean steps than CQ on TunnelToGoal, ISR, CIT and CMU.",
           _fewer("steps_mean", "gpcq", "cq", ("tunnel_to_goal", "isr", "cit", "cmu"))),
    _claim("maze_gpcq_fewer_augmented", "Mazes: GPCQ has fewer augmented states than CQ on TunnelToGoal, CIT and CMU.",
           _fewer("augmented_mean", "gpcq", "cq", ("tunnel_to_goal", "cit", "cmu"))),
    _claim("gpcqwu_minimum", "GPCQwU reaches ISR's minimum (6) and CMU's (33) (mean below minimum + 0.5, all finished).",
           _reaches_minimum("gpcqwu", ("isr", "cmu"))),
    _claim("joint_far_from_optimum", "JSQ and JSAQ are far from the optimum on CMU and TunnelToGoal3 within the budget (mean above twice the minimum).",
           _far_from_optimum(("jsq", "jsaq"), ("cmu", "tunnel_to_goal3"))),
    _claim("independent_highest", "Independent learners have the highest steps on TunnelToGoal and CIT among the maze methods.",
           _highest("independent", ("tunnel_to_goal", "cit"))),
)
CLAIMS_BY_KEY = {c.key: c for c in CLAIMS}
