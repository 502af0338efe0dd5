"""The CQ family's rules (docs/behaviour.md 4-5), each pinned in a tiny constructed situation.

Situations are corridors drawn as cell grids (cells numbered left to right, so a cell's index is
its column), ``max_steps`` caps episodes to the one or two joint steps under test, and the tables
are set by hand through :class:`Prelearned` and :meth:`CQLearner.augment`.  ``er_n = 0`` turns the
detector off (pairs never seen cannot be tested), so only the rule under test acts.  Which action an
agent took in a state is read off its stage-1 window counts ``state.w1_n[k, s * 4 + a]``.
"""

import numpy as np
import pytest

from deepcq.envs.dynamics import joint_step
from deepcq.envs.game import maze_game
from deepcq.methods import CQ_FAMILY, THESIS_METHODS, get_method
from deepcq.params import Params, Prelearn
from deepcq.tabular import kernels
from deepcq.results import Prelearned
from deepcq.tabular.learner import CQLearner, prelearn, run_cq, run_trial

L, D, R, U = 0, 1, 2, 3

# agent 1 (k=0) on cell 1, agent 2 (k=1) on cell 3 of a five-cell corridor; goals far away
CORRIDOR = "@goal 1 0,4\n@goal 2 0,0\n.1.2.\n"
# both agents step into their shared goal (cell 1) and end the episode
SHARED_GOAL = "1G2\n"
# three agents: k=0 on cell 0 (row 0), k=1 on cell 5, k=2 on cell 9 (row 1)
THREE = "@goal 1 0,4\n@goal 2 1,2\n@goal 3 1,2\n1....\n2...3\n"


def tables(game, q=None):
    """Hand-set prelearned tables with the detector off (no expected reward was ever seen)."""
    shape = (game.n_agents, game.n_states, 4)
    q = np.zeros(shape) if q is None else np.asarray(q, dtype=np.float64)
    return Prelearned(q, np.zeros(shape), np.zeros(shape, dtype=np.int64), np.zeros((game.n_agents, 1), np.int64))


def learner(game, method, pre, seed=0, **params):
    return CQLearner(game, get_method(method), Params(**params), pre, seed)


def counts(lrn, k, s):
    """How often agent ``k`` took each action in state ``s`` (its stage-1 window counts)."""
    return lrn.state.w1_n[k, s * 4 : s * 4 + 4].copy()


def corridor_q(game):
    """Both agents' greedy action on their start cell is 'up' (a wall bump: nobody moves).

    The margin is large so that wU's own updates of Q_k (0.1 per bump) keep 'up' greedy.
    """
    q = np.zeros((2, game.n_states, 4))
    q[0, 1, U] = 100.0
    q[1, 3, U] = 100.0
    return q


# -- 5.2 action selection: the G switch -------------------------------------------------------


@pytest.mark.parametrize("method", ["gcq", "gpcq", "gpcqbd", "gpcqwu"])
def test_greedy_methods_act_greedily_in_unaugmented_states_even_with_epsilon_one(method):
    game = maze_game(CORRIDOR, max_steps=1)
    lrn = learner(game, method, tables(game, corridor_q(game)), epsilon=1.0)
    lrn.train(200)
    assert counts(lrn, 0, 1).tolist() == [0, 0, 0, 200]
    assert counts(lrn, 1, 3).tolist() == [0, 0, 0, 200]


@pytest.mark.parametrize("method", ["cq", "pcq"])
def test_non_greedy_methods_act_at_random_in_unaugmented_states_with_epsilon_one(method):
    game = maze_game(CORRIDOR, max_steps=1)
    lrn = learner(game, method, tables(game, corridor_q(game)), epsilon=1.0)
    lrn.train(400)
    c = counts(lrn, 0, 1)
    assert c.sum() == 400 and c.min() >= 60  # uniform: about 100 each
    # and greedily with epsilon = 0
    lrn = learner(game, method, tables(game, corridor_q(game)), epsilon=0.0)
    lrn.train(50)
    assert counts(lrn, 0, 1).tolist() == [0, 0, 0, 50]


@pytest.mark.parametrize("method", CQ_FAMILY)
def test_augmented_states_are_epsilon_greedy_on_q_aug_for_every_method(method):
    game = maze_game(CORRIDOR, max_steps=1)
    # epsilon = 1: uniform in the augmented state, whatever G says
    lrn = learner(game, method, tables(game, corridor_q(game)), epsilon=1.0)
    lrn.augment(0, 1, 3)
    lrn.train(400)
    c = counts(lrn, 0, 1)
    assert c.sum() == 400 and c.min() >= 60
    # epsilon = 0: the greedy action of Q_aug(s_k, s_l) ('down'), not that of Q_k(s_k) ('up')
    lrn = learner(game, method, tables(game, corridor_q(game)), epsilon=0.0)
    lrn.augment(0, 1, 3)
    lrn.q_aug(0, 1, 3)[:] = [0.0, 200.0, 0.0, 0.0]
    lrn.train(50)
    assert counts(lrn, 0, 1).tolist() == [0, 50, 0, 0]
    assert counts(lrn, 1, 3).tolist() == [0, 0, 0, 50]  # agent 2 is not augmented


# -- 5.6 the update: pessimistic target, all matches, wU, terminal ----------------------------


def _pessimistic_case(method, augment_next):
    """k=0 on cell 1 with (1, 3) augmented moves right to cell 2; k=1 stays on cell 3 (wall bump)."""
    game = maze_game(CORRIDOR, max_steps=1)
    q = corridor_q(game)
    q[0, 2] = [-2.0, -4.0, -6.0, -8.0]  # max Q_k(s'_k) = -2
    lrn = learner(game, method, tables(game, q), epsilon=0.0, gamma=0.9)
    lrn.augment(0, 1, 3)
    lrn.q_aug(0, 1, 3)[:] = [0.0, 0.0, 5.0, 0.0]
    for sl in augment_next:
        lrn.augment(0, 2, sl)
        lrn.q_aug(0, 2, sl)[:] = [-7.0, -3.0, -9.0, -8.0]  # max Q_aug = -3
    lrn.train(1)
    return lrn, q


@pytest.mark.parametrize("method", ["pcq", "gpcq", "gpcqbd", "gpcqwu"])
def test_pessimistic_target_is_q_aug_when_the_next_pair_is_augmented(method):
    lrn, q = _pessimistic_case(method, augment_next=[3])
    # reward -1 for the move; target -1 + 0.9 * max Q_aug(2, 3)
    assert lrn.q_aug(0, 1, 3)[R] == 5.0 + 0.1 * ((-1.0 + 0.9 * -3.0) - 5.0)
    assert lrn.q_aug(0, 1, 3)[[L, D, U]].tolist() == [0.0, 0.0, 0.0]
    assert lrn.q_aug(0, 2, 3).tolist() == [-7.0, -3.0, -9.0, -8.0]  # the bootstrap row is not updated
    assert np.array_equal(lrn.state.q[0], q[0])  # Q_k untouched in an augmented state (even with wU)


@pytest.mark.parametrize("method", ["pcq", "gpcq"])
@pytest.mark.parametrize("augment_next", [[], [4], [0]])
def test_pessimistic_target_is_q_k_when_the_next_pair_is_not_augmented(method, augment_next):
    # (2, 4) and (2, 0) are augmented pairs of s'_k, but nobody stands on 4 or 0 after the step
    lrn, _ = _pessimistic_case(method, augment_next)
    assert lrn.q_aug(0, 1, 3)[R] == 5.0 + 0.1 * ((-1.0 + 0.9 * -2.0) - 5.0)


@pytest.mark.parametrize("method", ["cq", "gcq"])
def test_without_p_the_target_is_q_k_even_when_the_next_pair_is_augmented(method):
    lrn, _ = _pessimistic_case(method, augment_next=[3])
    assert lrn.q_aug(0, 1, 3)[R] == 5.0 + 0.1 * ((-1.0 + 0.9 * -2.0) - 5.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("method", ["gpcq", "cq"])
def test_every_match_is_updated_with_its_own_bootstrap(method, seed):
    game = maze_game(THREE, max_steps=1)
    q = np.zeros((3, game.n_states, 4))
    q[0, 0] = [0.0, 0.0, 1.0, 0.0]
    q[0, 1] = [-2.0, -2.0, -2.0, -2.0]
    q[1, 5, L] = 1.0  # k=1 bumps into the left border, stays on 5
    q[2, 9, R] = 1.0  # k=2 bumps into the right border, stays on 9
    lrn = learner(game, method, tables(game, q), seed=seed, epsilon=0.0)
    lrn.augment(0, 0, 5)
    lrn.augment(0, 0, 9)
    lrn.augment(0, 1, 5)
    lrn.q_aug(0, 0, 5)[:] = [0.0, 0.0, 4.0, 0.0]
    lrn.q_aug(0, 0, 9)[:] = [0.0, 0.0, 6.0, 1.0]
    lrn.q_aug(0, 1, 5)[:] = [-3.0, -3.0, -3.0, -3.0]
    lrn.train(1)
    assert counts(lrn, 0, 0).tolist() == [0, 0, 1, 0]  # 'right' moves k=0 to cell 1
    with_p = get_method(method).pessimistic
    assert lrn.q_aug(0, 0, 5)[R] == 4.0 + 0.1 * ((-1.0 + (-3.0 if with_p else -2.0)) - 4.0)
    assert lrn.q_aug(0, 0, 9)[R] == 6.0 + 0.1 * ((-1.0 - 2.0) - 6.0)  # (1, 9) is not augmented
    assert lrn.q_aug(0, 0, 9)[U] == 1.0


@pytest.mark.parametrize("method", ["gpcqwu", "gpcq"])
def test_wu_does_q_learning_on_q_k_in_unaugmented_states(method):
    game = maze_game(CORRIDOR, max_steps=1)
    q = np.zeros((2, game.n_states, 4))
    q[0, 1] = [0.0, 0.0, 3.0, 0.0]  # k=0 moves right to cell 2
    q[0, 2] = [-2.0, -4.0, -6.0, -8.0]
    q[1, 3] = [0.0, 0.0, 0.0, 1.0]  # k=1 bumps up, stays on 3
    lrn = learner(game, method, tables(game, q), epsilon=0.0)
    lrn.train(1)
    expect = q.copy()
    if get_method(method).update_unaugmented:
        expect[0, 1, R] = 3.0 + 0.1 * ((-1.0 - 2.0) - 3.0)
        expect[1, 3, U] = 1.0 + 0.1 * ((-1.0 + 1.0) - 1.0)
    assert np.array_equal(lrn.state.q, expect)
    assert lrn.state.aug_used[0] == 0


@pytest.mark.parametrize("method", [m for m in CQ_FAMILY if m != "gpcqwu"])
def test_without_wu_q_k_never_changes(method):
    game = maze_game("tunnel_to_goal")
    pre = prelearn(game, Prelearn(episodes=300), seed=1)
    lrn = CQLearner(game, get_method(method), Params(), pre, seed=1)
    lrn.train(100)
    assert np.array_equal(lrn.state.q, pre.q)
    assert lrn.state.aug_used[0] > 0  # the detector did open pairs meanwhile


@pytest.mark.parametrize("method", ["gpcqwu", "pcq"])
def test_the_step_that_ends_the_episode_bootstraps_from_zero(method):
    game = maze_game(SHARED_GOAL, max_steps=5)
    q = np.zeros((2, game.n_states, 4))
    q[0, 0] = [0.0, 0.0, 1.0, 0.0]  # k=0: right, into the shared goal
    q[0, 1] = [100.0] * 4
    q[1, 2] = [7.0, 0.0, 0.0, 0.0]  # k=1: left, into the shared goal
    q[1, 1] = [100.0] * 4
    lrn = learner(game, method, tables(game, q), epsilon=0.0)
    lrn.augment(0, 0, 2)
    lrn.augment(0, 1, 1)  # (s'_k, s'_l) is augmented: P would bootstrap from it if not terminal
    lrn.q_aug(0, 0, 2)[:] = [0.0, 0.0, 5.0, 0.0]
    lrn.q_aug(0, 1, 1)[:] = [50.0] * 4
    res = lrn.train(1)
    assert res.steps.tolist() == [1] and not res.truncated[0]
    assert res.returns.tolist() == [[0.0, 0.0]]
    assert lrn.q_aug(0, 0, 2)[R] == 5.0 + 0.1 * (0.0 - 5.0)
    assert lrn.state.q[1, 2, L] == (7.0 + 0.1 * (0.0 - 7.0) if method == "gpcqwu" else 7.0)


def test_a_truncated_step_bootstraps_normally():
    # the same move as above but the episode is cut after one step elsewhere: not terminal
    game = maze_game(CORRIDOR, max_steps=1)
    q = np.zeros((2, game.n_states, 4))
    q[0, 1] = [0.0, 0.0, 3.0, 0.0]
    q[0, 2] = [4.0, 0.0, 0.0, 0.0]
    q[1, 3] = [0.0, 0.0, 0.0, 1.0]
    lrn = learner(game, "gpcqwu", tables(game, q), epsilon=0.0)
    res = lrn.train(1)
    assert res.truncated[0]
    assert lrn.state.q[0, 1, R] == 3.0 + 0.1 * ((-1.0 + 4.0) - 3.0)


# -- 5.5 break deadlock --------------------------------------------------------------------------


def _deadlock_case(method, max_steps=2, k1_moves=False, k0_stays=False, sig_window=None):
    """k=0 leaves the augmented pair (1, 3) for cell 0 (unaugmented) and greedily comes back.

    k=1 bumps up on cell 3 (it is there at t-1 and t+1), or with ``k1_moves`` steps right to cell 4
    first.  ``k0_stays``: k=0 bumps left on cell 0 instead of coming back (no oscillation).
    """
    game = maze_game(CORRIDOR, max_steps=max_steps)
    q = np.zeros((2, game.n_states, 4))
    q[0, 0] = [5.0, 0.0, 0.0, 0.0] if k0_stays else [0.0, 0.0, 5.0, 0.0]
    q[1, 3] = [0.0, 0.0, 1.0, 0.0] if k1_moves else [0.0, 0.0, 0.0, 1.0]
    q[1, 4] = [0.0, 0.0, 0.0, 1.0]
    pre = tables(game, q)
    if sig_window is not None:  # stage 1 of (0, right) on cell 0 gets tested
        pre.er[0, 0, R], pre.er_n[0, 0, R] = -1.0, 20
    lrn = learner(game, method, pre, epsilon=0.0)
    for sl in (3, 4):
        lrn.augment(0, 1, sl)
        lrn.q_aug(0, 1, sl)[:] = [5.0, 0.0, 0.0, 0.0]  # 'left' to cell 0
    if sig_window is not None:
        row = 0 * 4 + R
        lrn.state.w1_buf[0, row, :] = sig_window
        lrn.state.w1_n[0, row] = 19  # the step's reward lands in slot 19 and fills the window
    lrn.train(1)
    return lrn, q


def test_bd_augments_on_a_two_step_oscillation():
    lrn, q = _deadlock_case("gpcqbd")
    assert counts(lrn, 0, 0).tolist() == [0, 0, 1, 0]
    assert lrn.q_aug(0, 0, 3) is not None
    assert lrn.q_aug(0, 0, 3).tolist() == q[0, 0].tolist()  # a copy of Q_k(s_k(t))
    pairs = lrn.state.augmented_pairs()
    assert pairs[-1].tolist() == [0, 0, 3, kernels.BY_DEADLOCK, 0]
    assert lrn.q_aug(0, 0, 4) is None


@pytest.mark.parametrize(
    "method, kw",
    [
        ("gpcq", {}),  # BD off
        ("gpcqbd", {"max_steps": 1}),  # no step t+1
        ("gpcqbd", {"k0_stays": True}),  # s_k(t+1) != s_k(t-1)
        ("gpcqbd", {"k1_moves": True}),  # (1, 4) matched at t+1, but the agent was on 3 at t-1
        ("gpcqbd", {"sig_window": [-10.0] * 19 + [0.0]}),  # stage 1 significant at t
    ],
)
def test_bd_does_not_augment_otherwise(method, kw):
    lrn, _ = _deadlock_case(method, **kw)
    assert lrn.q_aug(0, 0, 3) is None and lrn.q_aug(0, 0, 4) is None
    assert lrn.state.aug_used[0] == 2


def test_bd_control_with_an_insignificant_stage_1_window_still_augments():
    lrn, _ = _deadlock_case("gpcqbd", sig_window=[-1.0] * 20)  # window equal to ER: not significant
    assert lrn.q_aug(0, 0, 3) is not None


# -- 5.3-5.4 the two-stage detector ---------------------------------------------------------------


def _bump_case(er_value, method="gcq"):
    """Both agents bump up every step (-1); k=0's expected reward for that is ``er_value``."""
    game = maze_game(CORRIDOR, max_steps=1)
    pre = tables(game, corridor_q(game))
    pre.q[0, 1] = [0.5, 0.25, -0.5, 1.0]
    pre.er[0, 1, U], pre.er_n[0, 1, U] = er_value, 20
    return learner(game, method, pre, epsilon=0.0), pre


def test_a_pair_is_augmented_once_the_stage_2_window_holds_20_differing_rewards():
    # stage 1 fills at episode 19 (0-based) and is significant from then on; each such step adds
    # one reward to the stage-2 window of (1, up, s_l=3), which holds 20 at episode 38
    lrn, pre = _bump_case(0.0)
    res = lrn.train(38)
    assert lrn.q_aug(0, 1, 3) is None and res.augmented[:, 0].max() == 0
    res = lrn.train(1)
    assert res.augmented.tolist() == [[1, 0]]
    assert lrn.q_aug(0, 1, 3).tolist() == pre.q[0, 1].tolist()
    assert lrn.state.augmented_pairs().tolist() == [[0, 1, 3, kernels.BY_COLLISION, 38]]
    # the same run in one go: the per-episode count steps from 0 to 1 at episode 38
    lrn2, _ = _bump_case(0.0)
    res = lrn2.train(60)
    assert res.augmented[:38, 0].max() == 0 and res.augmented[38:, 0].min() == 1


def test_a_reward_higher_than_expected_is_augmented_as_waiting():
    lrn, _ = _bump_case(-5.0)
    lrn.train(39)
    assert lrn.state.augmented_pairs().tolist() == [[0, 1, 3, kernels.BY_WAITING, 38]]


def test_rewards_as_expected_never_augment():
    lrn, _ = _bump_case(-1.0)
    res = lrn.train(100)
    assert res.augmented.max() == 0
    assert lrn.state.w2_used[0] == 0  # stage 2 never ran: stage 1 was never significant


def test_pairs_never_seen_in_prelearning_are_not_tested():
    lrn, _ = _bump_case(0.0)
    lrn.state.er_n[0, 1, U] = 0
    assert lrn.train(100).augmented.max() == 0


def test_constant_non_integer_rewards_equal_to_er_never_augment():
    # rewards of -0.1: twenty of them sum to a rounding residue; ER and the constant window must
    # still compare equal (docs/behaviour.md 5.3 zero-variance rule), in prelearning and in the detector
    game = maze_game(CORRIDOR, rewards={"move": -0.1, "wall": -0.1}, max_steps=1)
    pre = prelearn(game, Prelearn(episodes=300), seed=0)
    assert pre.er_n[0, 1, U] == 20 and pre.er[0, 1, U] == -0.1
    pre.q[0, 1], pre.q[1, 3] = [0.0, 0.0, 0.0, 100.0], [0.0, 0.0, 0.0, 100.0]
    lrn = learner(game, "gcq", pre, epsilon=0.0)
    assert lrn.train(100).augmented.max() == 0


# -- 4 prelearning: expected rewards ------------------------------------------------------------


def _python_prelearn(single, episodes, epsilon, alpha, gamma, seed):
    """An independent recount: the same Q-learning in plain Python, recording every reward seen."""
    np.random.seed(seed)  # numba's generator and NumPy's legacy one draw the same sequence

    def rand_int(n):
        return min(int(np.random.random() * n), n - 1)

    q = np.zeros((single.n_states, 4))
    seen = {}
    for _ in range(episodes):
        if single.random_placement:  # pursuit: agent, then target, on distinct random cells
            pos = np.array([rand_int(single.n_cells)])
            while (target := rand_int(single.n_cells)) == pos[0]:
                pass
        else:
            pos, target = single.starts.copy(), -1
        active = np.ones(1, bool)
        for _t in range(single.max_steps):
            s = single.state_of(pos[0], target)
            a = rand_int(4) if np.random.random() < epsilon else int(np.argmax(q[s]))
            new_pos, rew, col = np.empty(1, np.int64), np.empty(1), np.empty(1, bool)
            done = joint_step(single.nbr, single.cell_rc, single.goals, target, single.rewards, pos, active,
                              np.array([a]), new_pos, rew, col)
            r = float(rew[0])
            seen.setdefault((s, a), []).append(r)
            q[s, a] += alpha * ((r if done else r + gamma * q[single.state_of(pos[0], target)].max()) - q[s, a])
            if done:
                break
    er, n = np.zeros((single.n_states, 4)), np.zeros((single.n_states, 4), np.int64)
    for (s, a), rs in seen.items():
        er[s, a], n[s, a] = np.mean(rs[-20:]), min(20, len(rs))
    return q, er, n


def test_maze_expected_rewards_match_a_recount():
    # distinct move and wall rewards and an unreachable cell; the recount checks counts, values and
    # the Q-table bit for bit
    layout = "@goal 1 0,3\n1...\n#..#\n...#\n.##.\n"
    game = maze_game(layout, rewards={"move": -1.0, "wall": -3.0, "goal": 0.0}, max_steps=50)
    params = Prelearn(episodes=60)
    pre = prelearn(game, params, seed=7)
    q, er, n = _python_prelearn(game.single_agent(0), 60, params.epsilon, params.alpha, params.gamma, seed=7)
    assert np.array_equal(pre.q[0], q)
    assert np.array_equal(pre.er_n[0], n)
    assert np.array_equal(pre.er[0], er)
    goal, lonely = game.cell((0, 3)), game.cell((3, 3))
    assert pre.er_n[0, goal].tolist() == [0] * 4 and pre.er_n[0, lonely].tolist() == [0] * 4
    assert n.max() == 20 and ((n > 0) & (n < 20)).any()  # both full and partial windows occur
    # known values: -1 per move, -3 per bump, 0 for the move that arrives on the goal
    assert pre.er[0, game.cell((0, 2)), R] == 0.0
    assert pre.er[0, game.cell((0, 0)), U] == -3.0
    assert pre.er[0, game.cell((0, 0)), R] == -1.0


def test_pursuit_expected_rewards_are_the_mean_of_the_last_20_rewards_seen():
    # in pursuit a (offset, action) pair pays -1 (move), -3 (bump) or -10 (into the target) depending
    # on where on the field it happens, so the windows mix values and "last 20" matters
    from deepcq.envs.game import pursuit_game

    game = pursuit_game(None, size=3, n_agents=2, rewards={"wall": -3.0}, max_steps=30)
    params = Prelearn(episodes=400)
    pre = prelearn(game, params, seed=5)
    q, er, n = _python_prelearn(game.single_agent(0), 400, params.epsilon, params.alpha, params.gamma, seed=5)
    assert np.array_equal(pre.q[0], q) and np.array_equal(pre.er_n[0], n) and np.array_equal(pre.er[0], er)
    assert np.array_equal(pre.q[0], pre.q[1]) and np.array_equal(pre.er[0], pre.er[1])  # one shared run
    assert (er != np.round(er)).any()  # some windows mix rewards
    centre = (game.height - 1) * (2 * game.width - 1) + (game.width - 1)  # agent on the target: never
    assert pre.er_n[0, centre].tolist() == [0] * 4


# -- determinism, sanity -------------------------------------------------------------------------

_FIELDS = ("steps", "truncated", "collisions", "returns", "augmented")


@pytest.mark.parametrize("method", THESIS_METHODS)
def test_a_seed_gives_bit_identical_results_and_seeds_differ(method):
    game = maze_game("tunnel_to_goal", max_steps=200)
    params = Params(episodes=60, prelearn=Prelearn(episodes=200))
    a = run_trial(game, get_method(method), params, seed=11)
    b = run_trial(game, get_method(method), params, seed=11)
    c = run_trial(game, get_method(method), params, seed=12)
    for f in _FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    for key in a.tables:
        assert np.array_equal(a.tables[key], b.tables[key]), key
    assert not np.array_equal(a.steps, c.steps)


def test_chunking_does_not_change_results():
    game = maze_game("isr")
    pre = prelearn(game, Prelearn(episodes=500), seed=0)
    a = run_cq(game, get_method("gpcqbd"), Params(), pre, seed=4, episodes=300, chunk=7)
    b = run_cq(game, get_method("gpcqbd"), Params(), pre, seed=4, episodes=300, chunk=500)
    for f in _FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


def test_gpcq_learns_tunnel_to_goal():
    # measured: 11.19-11.32 over seeds 0-9 (the joint optimum is 11 steps; epsilon = 0.1 explores)
    game = maze_game("tunnel_to_goal")
    res = run_trial(game, get_method("gpcq"), Params(episodes=2000), seed=0)
    last = res.steps[-100:]
    assert not res.truncated.any()
    assert 11.0 <= last.mean() <= 12.0
    assert res.augmented[-1, 0] > 0


def test_prelearning_estimates_er_over_the_run_s_window_and_keys_the_cache_by_it():
    """ER_k averages the last ``window`` prelearning rewards of a state-action (docs/behaviour.md 4), the
    detector's window; the thesis's 20 keeps the cache keys they had before the window was read."""
    from deepcq.params import Params, Prelearn
    from deepcq.prelearning import game_digest
    from deepcq.tabular.learner import prelearn as run_prelearn

    game = maze_game("isr")
    short = Params(window=7, prelearn=Prelearn(episodes=300))
    assert short.prelearn.window == 7
    pre = run_prelearn(game, short.prelearn, 0)
    assert pre.er_n.max() == 7
    assert run_prelearn(game, Params(prelearn=Prelearn(episodes=300)).prelearn, 0).er_n.max() == 20
    assert game_digest(game, short.prelearn, 0) != game_digest(game, Prelearn(episodes=300), 0)
    assert game_digest(game, Prelearn(episodes=300), 0) == game_digest(game, Prelearn(episodes=300, window=20), 0)


def test_prelearning_in_chunks_gives_the_tables_of_one_call(monkeypatch):
    """Fixed-length prelearning runs in compiled calls of ``PRELEARN_CHUNK`` episodes (so Ctrl-C is
    seen between them); the chunks go on with the same tables and random stream."""
    from deepcq.tabular import learner as tab

    game = maze_game("isr")
    pres = []
    for chunk in (10**9, 333):
        monkeypatch.setattr(tab, "PRELEARN_CHUNK", chunk)
        pres.append(prelearn(game, Prelearn(episodes=1500), seed=4))
    one_call, chunked = ((p.q, p.er, p.er_n, p.steps) for p in pres)
    assert all(np.array_equal(a, b) for a, b in zip(one_call, chunked))
