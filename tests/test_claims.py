"""The thesis's claims as regression tests.

Default suite: the cheapest claims on reduced budgets (few trials, fixed seeds), through the same
runner as the CLI.  ``pytest -m slow``: every claim on the full protocol's outputs (``make reproduce``
first; the test runs it when the outputs are missing).
"""

from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path

import pytest

from deepcq.studies.claims import CLAIMS_BY_KEY, load_results
from deepcq.studies.reproduce import GAMES, GRID_METHODS, cell_config, env_overrides, is_done
from deepcq.runs.run import run

ROOT = Path(__file__).resolve().parents[1]

CACHE = ROOT / ".cache" / "prelearn"


@functools.lru_cache(maxsize=None)
def _summary(method: str, game: str, trials: int, extra: tuple[str, ...], tmp: str) -> dict:
    cfg = cell_config(method, game, trials, list(extra))
    budget = "-".join(x.replace("=", "") for x in extra) or "default"
    return run(cfg, Path(tmp) / game / f"{method}-{trials}-{budget}", log=lambda *_: None)


def reduced_results(claim_key: str, tmp_path_factory, trials: int, *extra: str) -> dict:
    tmp = str(tmp_path_factory.getbasetemp() / "claims")
    claim = CLAIMS_BY_KEY[claim_key]
    return {(m, g): _summary(m, g, trials, tuple(extra), tmp) for m, g in claim.cells}


# (claim, trials, overrides): budgets small enough for the default suite, large enough to be honest
REDUCED = [
    ("pursuit_1_3_minimum", 3, ()),
    ("pursuit_5_7_bd_wu_finish", 3, ("episodes=3000",)),
    ("pursuit_4_7_wu_zero_spread", 3, ("episodes=3000",)),
    ("maze_gpcq_fewer_steps", 5, ()),
    ("maze_gpcq_fewer_augmented", 5, ()),
    ("gpcqwu_minimum", 3, ()),
    # JSQ and JSAQ on CMU and TunnelToGoal3 at the full 10,000 episodes: 15 s, and the reduced budget only
    # makes "far from the optimum" easier to hold; the full-protocol check below covers it (-m slow)
    pytest.param("joint_far_from_optimum", 1, (), marks=pytest.mark.slow),
]


@pytest.mark.parametrize("key, trials, extra", REDUCED, ids=[(r.values if hasattr(r, "values") else r)[0] for r in REDUCED])
def test_claim_on_reduced_budget(key, trials, extra, tmp_path_factory):
    results = reduced_results(key, tmp_path_factory, trials, *extra)
    holds, measured = CLAIMS_BY_KEY[key].evaluate(results)
    assert holds, measured


def test_gpcq_and_gcq_deadlock_on_pursuit5_reduced(tmp_path_factory):
    """The cheapest half of the deadlock claim: on pattern 5 GPCQ and GCQ stay stuck (capped episodes)."""
    tmp = str(tmp_path_factory.getbasetemp() / "claims")
    for method in ("gcq", "gpcq"):
        s = _summary(method, "pursuit5", 2, ("episodes=2000", "max_steps=200"), tmp)
        assert s["finished_share"] < 0.5, (method, s["finished_share"])
    s = _summary("gpcqbd", "pursuit5", 2, ("episodes=2000", "max_steps=200"), tmp)
    assert s["finished_share"] >= 0.95, s["finished_share"]


def test_claim_checks_can_fail():
    """A claim evaluated on contradicting figures reports 'does not hold' (the checks are not vacuous)."""
    claim = CLAIMS_BY_KEY["maze_gpcq_fewer_steps"]
    fake = {c: {"steps_mean": 10.0 if c[0] == "gpcq" else 5.0, "steps_std": 0.0, "finished_share": 1.0}
            for c in claim.cells}
    assert claim.evaluate(fake)[0] is False
    assert claim.evaluate({})[0] is None


#: Claims that do not hold on the full protocol, with the reason investigated (docs/results.md).
DOES_NOT_HOLD: dict[str, str] = {
    "pursuit_5_7_deadlock": "holds on pattern 5 only; on 6-7 part of the episodes finish (partly the reproduce's "
                            "1,000-step pursuit cap, partly trials that escape), see docs/results.md",
    "independent_highest": "holds on TunnelToGoal; on CIT the thesis's own Table 4.4 has GCQ and JSAQ above "
                           "independent learners too (a difference in the thesis), see docs/results.md",
}


def _full_results() -> dict:
    out = ROOT / "outputs" / "thesis"
    if not all(is_done(out / g / f"{m}-tabular-seed0", 50) for g in GAMES for m in GRID_METHODS):
        subprocess.run([sys.executable, "-m", "deepcq.reproduce"], cwd=ROOT, check=True)
    return load_results(out)


@pytest.mark.slow
@pytest.mark.parametrize("key", list(CLAIMS_BY_KEY))
def test_claim_on_full_protocol(key):
    if key in DOES_NOT_HOLD:
        pytest.xfail(DOES_NOT_HOLD[key])
    holds, measured = CLAIMS_BY_KEY[key].evaluate(_full_results())
    assert holds, measured


def test_env_overrides_name_extra_patterns():
    assert env_overrides("pursuit_id3") == ["env=pursuit", "env.pattern=3", "env.name=pursuit_id3"]
    assert env_overrides("isr") == ["env=isr"]
