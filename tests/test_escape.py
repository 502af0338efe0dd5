"""escape=probe (deepcq/tabular/escape.py; docs/behaviour.md 5, "Escape"): GPCQwU's way out of the
local minima wU's updates of Q_k leave (the thesis's future work 4)."""

from __future__ import annotations

import numpy as np
import pytest

from deepcq.envs.game import maze_game
from deepcq.methods import get_method
from deepcq.params import Params, Prelearn
from deepcq.tabular import escape
from deepcq.tabular.learner import CQLearner, prelearn, run_cq


def test_the_probes_begin_at_after_then_after_doubled_gaps_and_end_before_the_last_100():
    assert escape.probe_starts(10_000, 500, 300, 100) == [500, 1900, 4300, 8700]
    assert escape.probe_starts(1_000, 500, 300, 100) == [500]
    assert escape.probe_starts(899, 500, 300, 100) == []  # 500 + 400 > 899 - 100
    assert escape.probe_starts(10_000, 50, 300, 100) == []  # no full window before the first


def test_a_probe_is_kept_only_when_it_is_significantly_shorter():
    rng = np.random.default_rng(0)
    before = 24 + rng.normal(0, 1, 100)
    assert escape.shorter(14 + rng.normal(0, 1, 100), before)
    assert not escape.shorter(before[::-1], before)  # the same episodes
    assert not escape.shorter(30 + rng.normal(0, 1, 100), before)  # longer
    assert not escape.shorter(np.full(100, 6.0), np.full(100, 6.0))  # constant and equal: no test


def test_a_probe_that_is_not_kept_leaves_no_pair_it_opened():
    """ISR: GPCQ's probe episodes open pairs, but GPCQwU is already at the minimum, so no probe is kept
    and the state goes back to the copy: no pair of the final tables was opened during a probe."""
    game = maze_game("isr")
    params = Params(escape="probe", escape_after=200, escape_probe=200, escape_window=100)
    pre = prelearn(game, Prelearn(episodes=2000), 0)
    result, log = escape.train_with_probes(CQLearner(game, get_method("gpcqwu"), params, pre, 0), 1200)
    assert log.starts == [200] and log.kept == [False]
    opened = result.tables["aug_pairs"][:, 4]
    assert not ((opened >= 200) & (opened < 500)).any()
    assert result.augmented[200:400].sum(axis=1).max() > result.augmented[199].sum()  # the probe did open pairs
    assert len(result.steps) == 1200 and (result.tables["probes"] == [[200, 0]]).all()


def test_probe_records_are_deterministic_and_the_default_runs_no_probe():
    game = maze_game("cit")
    pre = prelearn(game, Prelearn(episodes=2000), 0)
    probe = Params(escape="probe", escape_after=300)
    a = run_cq(game, get_method("gpcqwu"), probe, pre, 3, episodes=1500)
    b = run_cq(game, get_method("gpcqwu"), probe, pre, 3, episodes=1500)
    assert np.array_equal(a.steps, b.steps) and np.array_equal(a.tables["q"], b.tables["q"])
    plain = run_cq(game, get_method("gpcqwu"), Params(), pre, 3, episodes=1500)
    assert "probes" not in plain.tables
    assert np.array_equal(plain.steps[:300], a.steps[:300])  # the same learner until the first probe


def test_claim_the_probe_takes_gpcqwu_off_its_24_step_route_on_cit():
    """The headline of docs/extensions.md ("GPCQwU's local minima") on a reduced budget (2,000
    prelearning episodes, 3,000 episodes, the first probe at 300, 8 trials): without the escape every
    trial ends on the 24-step route; with it every trial ends shorter (13.5-17.8 when written)."""
    game = maze_game("cit")
    pre = prelearn(game, Prelearn(episodes=2000), 0)
    final = {}
    for name in ("none", "probe"):
        params = Params(escape=name, escape_after=300)
        final[name] = np.array([run_cq(game, get_method("gpcqwu"), params, pre, i, episodes=3000).steps[-100:].mean()
                                for i in range(8)])
    assert (final["none"] == 24).all()
    assert (final["probe"] < 20).all() and final["probe"].mean() < 17


@pytest.mark.parametrize("overrides, expected", [
    (["escape=sideways"], "escape must be one of none, probe, got 'sideways'"),
    (["escape_window=1"], "escape_window must be an integer >= 2, got 1"),
    (["escape=probe", "method=gpcq"], "escape=probe applies to methods that update Q_k (wU: gpcqwu); gpcq does not"),
    (["escape=probe", "backend=mlp"], "escape=probe is built for backend=tabular only, not backend=mlp"),
])
def test_bad_escape_settings_are_one_line_and_exit_2(tmp_path, cli_error, overrides, expected):
    method = [] if any(o.startswith("method=") for o in overrides) else ["method=gpcqwu"]
    assert expected in cli_error(f"hydra.run.dir={tmp_path / 'run'}", "experiment=quick", *method, *overrides)
    assert not any(tmp_path.iterdir())
