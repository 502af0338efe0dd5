"""``detector=return`` (docs/behaviour.md 5, "Detector"): the one-step return bootstrapped from the
prelearned values, tested against what those values predict, on hand-made situations."""

from __future__ import annotations

import numpy as np
import pytest

from deepcq.envs.game import maze_game
from deepcq.methods import get_method
from deepcq.params import Params, Prelearn
from deepcq.runs.run import ConfigError, check_config
from deepcq.tabular import kernels
from deepcq.tabular.learner import CQLearner, prelearn

L, D, R, U = 0, 1, 2, 3
# agent 1 on cell 0 heads right to cell 2, agent 2 on cell 2 heads left to cell 0: with one step an
# episode, both step into cell 1 every episode and bounce (a collision)
HEAD_ON = "@goal 1 0,2\n@goal 2 0,0\n1.2\n"
# two corridors walled apart: the agents never meet
APART = "@goal 1 0,3\n@goal 2 2,3\n1...\n####\n2...\n"


def _learner(layout, method="gcq", collision=-1.0, max_steps=1, seed=0, pre=None, **params):
    game = maze_game(layout, rewards={"collision": collision}, max_steps=max_steps)
    pre = pre or prelearn(game, Prelearn(episodes=2000), seed=0)
    return CQLearner(game, get_method(method), Params(epsilon=0.0, **params), pre, seed), pre


def test_a_collision_that_costs_what_a_move_costs_is_blind_to_the_reward_detector():
    lrn, pre = _learner(HEAD_ON)
    assert pre.er[0, 0, R] == -1.0 and pre.er_n[0, 0, R] > 0  # a move costs -1, and so does this collision
    assert lrn.train(100).augmented.max() == 0


def test_the_return_detector_opens_the_pair_of_a_collision_that_costs_what_a_move_costs():
    lrn, pre = _learner(HEAD_ON, detector="return")
    # the bounce leaves the agent one move further from its goal than the prelearned values predict:
    # r + max Q0(s') - Q0(s, a) = -1 + V(0) - V(0) = -1 at every step; stage 1 is significant from
    # episode 19 on, stage 2's window of (0, right, s_l=2) holds 20 at episode 38
    res = lrn.train(38)
    assert res.augmented.max() == 0
    lrn.train(1)
    pairs = lrn.state.augmented_pairs().tolist()
    assert [0, 0, 2, kernels.BY_COLLISION, 38] in pairs and [1, 2, 0, kernels.BY_COLLISION, 38] in pairs
    assert np.allclose(lrn.state.w1_buf[0, 0 * 4 + R], -1.0)
    assert lrn.q_aug(0, 0, 2).tolist() == pre.q[0, 0].tolist()  # opened as a copy of Q_k, as always


def test_steps_the_single_agent_game_predicts_never_open_a_pair():
    # real prelearned tables: every greedy step of an agent alone returns what its values predict, so
    # the windows hold zeros (to rounding) and nothing opens, at the goal step (bootstrapped from 0) too
    game = maze_game(APART, max_steps=50)
    pre = prelearn(game, Prelearn(episodes=3000), seed=0)
    lrn = CQLearner(game, get_method("gcq"), Params(detector="return"), pre, 0)
    res = lrn.train(300)
    assert res.augmented.max() == 0 and res.truncated.sum() == 0 and (res.steps == 3).all()
    full = lrn.state.w1_n >= 20
    assert full.sum() == 6 and np.abs(lrn.state.w1_buf[full]).max() < 1e-9
    # an action prelearning tried too rarely has values that have not converged: such a step is off
    # its prediction although nobody interferes (here by a whole move), which the least effect cannot
    # tell from interference (docs/extensions.md counts these as pairs opened far apart)
    lrn = CQLearner(game, get_method("cq"), Params(epsilon=0.3, detector="return"), pre, 0)
    lrn.train(300)
    full = lrn.state.w1_n >= 20
    assert np.abs(lrn.state.w1_buf[full]).max() >= 0.5


def test_a_bias_below_the_least_effect_is_not_interference_and_above_it_is():
    game = maze_game(APART, max_steps=1)
    pre = prelearn(game, Prelearn(episodes=2000), seed=0)
    pre.q[0, 0, R] += 0.01  # a constant residue: t-significant (a constant window), but 0.01 of a move
    pairs = {}
    for effect in (0.5, 0.0):
        lrn = CQLearner(game, get_method("gcq"), Params(epsilon=0.0, detector="return", detector_effect=effect),
                        pre, 0)
        lrn.train(60)
        pairs[effect] = lrn.state.augmented_pairs()[:, :3].tolist()
    assert pairs[0.5] == []
    # without the least effect the bias opens agent 0's pair, and agent 1's window of float residues
    # (-4e-16: -1 + V(s') - Q0(s, a) in floating point) opens a pair with nothing behind it at all
    assert [0, 0, 4] in pairs[0.0] and [1, 4, 0] in pairs[0.0]


def test_the_prelearned_values_stay_the_prediction_while_wu_moves_q_k():
    lrn, pre = _learner(HEAD_ON, method="gpcqwu", detector="return")
    before = lrn.det_q.copy()
    lrn.train(60)
    assert not np.array_equal(lrn.state.q, pre.q) or lrn.state.aug_used[0] > 0
    assert np.array_equal(lrn.det_q, before)


def test_the_mlp_backend_takes_the_detector():
    """The neural loop calls the same step, with the prelearned networks' values as ``Q0``: a bounce
    leaves the agent where it was, so for its greedy action ``x = r + max Q0(s) - Q0(s, a) = r = -1``
    however good those values are."""
    import torch

    from deepcq.neural import MLPConfig, build_cq

    torch.set_num_threads(1)
    game = maze_game(HEAD_ON, rewards={"collision": -1.0}, max_steps=1)
    pre = prelearn(game, Prelearn(episodes=500), seed=0)
    opened = {}
    for d in ("reward", "return"):
        cfg = MLPConfig(prelearn_episodes=500, hidden=(16,))
        lrn, _ = build_cq(game, get_method("gcq"), Params(epsilon=0.0, detector=d), 0, cfg, pre=pre)
        for _, res in lrn.train(40):
            pass
        opened[d] = lrn.aug_meta[0, : lrn.aug_used[0, 0], :3].tolist()
    assert opened["reward"] == [] and [0, 0, 2] in opened["return"] and [1, 2, 0] in opened["return"]


def test_the_default_is_the_thesis_reward_detector():
    assert Params().detector == "reward"
    lrn, _ = _learner(HEAD_ON, collision=-10.0)
    # -10 against ER -1: the reward detector sees this collision and opens the same pairs at episode 38
    lrn.train(39)
    assert [0, 0, 2, kernels.BY_COLLISION, 38] in lrn.state.augmented_pairs().tolist()


def _cfg(**over):
    from deepcq.studies.reproduce import cell_config

    return cell_config(over.pop("method", "gpcq"), "isr", 1, [f"{k}={v}" for k, v in over.items()])


@pytest.mark.parametrize("over, message", [
    ({"detector": "bogus"}, "detector must be one of reward, return, got 'bogus'"),
    ({"detector_effect": -1}, "detector_effect must be a finite number >= 0, got -1"),
    ({"detector": "return", "method": "independent"}, "detector=return applies to the CQ family"),
])
def test_bad_detector_settings_are_one_line(over, message):
    with pytest.raises(ConfigError) as info:
        check_config(_cfg(**over))
    assert message in str(info.value) and "\n" not in str(info.value)


# -- the study (python -m deepcq.extensions detector) and its headline ----------------------------

def test_study_page_on_a_tiny_budget(tmp_path):
    """Two trials of 30 episodes on one game: three tables (one per collision reward), a row each, the
    command on the page; the study's settings cannot be overridden."""
    from deepcq.studies import extensions

    argv = ["detector", "trials=2", "games=isr", "episodes=30", "prelearn.episodes=300", "max_steps=200",
            f"out={tmp_path / 'out'}", f"docs={tmp_path}"]
    assert extensions.main(argv) == 0
    text = (tmp_path / extensions.PAGE).read_text()
    assert "## Interference that changes no immediate reward" in text
    assert "`python -m deepcq.extensions detector trials=2 games=isr" in text
    rows = [ln for ln in text.splitlines() if ln.startswith("| isr | gpcq |")]
    assert len(rows) == 3 and all(r.endswith("| 2 |") for r in rows)
    for bad in ("detector=return", "rewards.collision=-1"):
        assert extensions.main(["detector", bad]) == 2


def test_return_detector_headline_on_a_reduced_budget(tmp_path):
    """docs/extensions.md, "Interference that changes no immediate reward", on 3 trials of 300 episodes
    (the page: 50 of 10,000): at collision reward -1 the reward detector opens no pair on ISR and GPCQ's
    agents bounce against each other until the cap in every last episode, while the return detector
    opens the collision pairs and finishes every one of them."""
    from deepcq.runs.run import load_records, run
    from deepcq.studies.compare import final_steps
    from deepcq.studies.reproduce import cell_config

    out = {}
    for d in ("reward", "return"):
        cfg = cell_config("gpcq", "isr", 3, [f"detector={d}", "rewards.collision=-1", "episodes=300",
                                             "prelearn.episodes=2000", "max_steps=300"])
        run(cfg, tmp_path / d, log=lambda *_: None)
        recs = [load_records(tmp_path / d, i) for i in range(3)]
        out[d] = (final_steps(tmp_path / d), [r["augmented"][-1].sum() for r in recs],
                  np.mean([r["truncated"][-100:].mean() for r in recs]))
    assert out["reward"][1] == [0, 0, 0] and out["reward"][2] == 1.0
    assert min(out["return"][1]) > 0 and out["return"][2] == 0.0 and out["return"][0].mean() < 10


def test_partner_significant_ranks_windows_against_the_detector_s_prediction():
    """Under ``detector=return`` the stage-2 windows hold ``x`` (0 when nothing interferes), so the
    ``significant`` rule ranks them against 0, not against ``ER_k``: agent 0's window with agent 1
    (a move lost at every step) is then the stronger one."""
    from deepcq.tabular import sparse

    n, S = 3, 4
    s = np.array([0, 1, 2])
    keys, rows = sparse.new_map(16)
    w2_buf, w2_n = np.zeros((2, 20)), np.full(2, 20)
    w2_buf[0] = -1.0  # with agent 1: x = -1 every time
    w2_buf[1] = np.tile([0.0, -0.5], 10)  # with agent 2: x of 0 and -0.5
    for row, l in enumerate((1, 2)):
        sparse.insert(keys, rows, kernels.w2_key(0, s[0], 0, s[l], S, 4), row)
    match_agent = np.array([[1, 2], [0, 0], [0, 0]])
    match_row, aug_n = np.zeros((n, 2), np.int64), np.zeros(4, np.int64)
    pos, cell_rc = np.zeros(n, np.int64), np.zeros((S, 2), np.int64)

    def score(mu, m):
        return kernels.partner_score(kernels.SIGNIFICANT, 0, m, s, pos, cell_rc, mu, match_agent, match_row, aug_n,
                                     keys, rows, w2_buf, w2_n)

    er = np.full((n, S, 4), -1.0)  # what the reward detector tests against: a move's reward
    assert score(er, 1) > score(er, 0)  # against -1, the constant -1 window is no evidence at all
    zeros = np.zeros_like(er)
    assert score(zeros, 0) > score(zeros, 1)  # against 0 it is the strongest (|t| = inf, a whole move)
