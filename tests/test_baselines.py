"""The baselines (docs/behaviour.md 5): what each conditions on, JSAQ's shared reward, the memory guard.

One-step episodes (``max_steps=1``) from zero tables with ``epsilon = 0``: every agent's greedy
action is 0 ('left'), so the single update of each table entry can be computed by hand.
"""

import numpy as np
import pytest

from deepcq.envs.game import maze_game
from deepcq.methods import get_method
from deepcq.params import Params
from deepcq.tabular import kernels
from deepcq.tabular.learner import check_memory, joint_table_shape, run_baseline

# k=0 on cell 0 bumps into the border (-3); k=1 on cell 2 moves left to cell 1 (-1)
ROW = "@goal 1 0,3\n@goal 2 0,4\n1.2..\n"
J = 0 + 5 * 2  # the joint state: agent 1's cell + n_cells * agent 2's cell
REWARDS = {"move": -1.0, "wall": -3.0}


def one_step(method, **params):
    game = maze_game(ROW, rewards=REWARDS, max_steps=1)
    res = run_baseline(game, get_method(method), Params(episodes=1, epsilon=0.0, **params), seed=0)
    return game, res, res.tables["q"]


def run_kernel(game, mode, q, episodes=1, epsilon=0.0):
    """The baseline loop on a hand-set table ``q`` (mode 0 independent, 1 JSQ, 2 JSAQ)."""
    out = (np.zeros(episodes, np.int64), np.zeros(episodes, bool), np.zeros(episodes, np.int64),
           np.zeros((episodes, game.n_agents)))
    kernels.seed_rng(0)
    kernels.baseline_run(game.nbr, game.cell_rc, game.height, game.width, game.starts, game.goals, game.target,
                         False, game.rewards, game.max_steps, mode, epsilon, 0.1, 1.0, 0, episodes, q, *out)
    return out


def only_nonzero(q, index, value):
    expect = np.zeros_like(q)
    expect[index] = value
    assert np.array_equal(q, expect)


def test_independent_conditions_on_the_local_state():
    game, res, q = one_step("independent")
    assert q.shape == (2, game.n_states, 4)
    assert res.returns.tolist() == [[-3.0, -1.0]]
    expect = np.zeros_like(q)
    expect[0, 0, 0] = 0.1 * -3.0
    expect[1, 2, 0] = 0.1 * -1.0
    assert np.array_equal(q, expect)


def test_jsq_conditions_on_the_joint_state_and_chooses_its_own_action():
    game, _, q = one_step("jsq")
    assert q.shape == (2, game.n_cells**2, 4)
    expect = np.zeros_like(q)
    expect[0, J, 0] = 0.1 * -3.0
    expect[1, J, 0] = 0.1 * -1.0
    assert np.array_equal(q, expect)


def test_jsaq_learns_the_mean_reward_of_the_joint_action():
    game, _, q = one_step("jsaq")
    assert q.shape == (1, game.n_cells**2, 16)
    only_nonzero(q, (0, J, 0), 0.1 * (-3.0 + -1.0) / 2)


def test_jsaq_joint_action_decodes_agent_1_as_the_lowest_base_4_digit():
    # Q set so that the greedy joint action is 1 + 4 * 2: agent 1 'down' (a bump: -3), agent 2 'right'
    game = maze_game(ROW, rewards=REWARDS, max_steps=1)
    q = np.zeros((1, game.n_cells**2, 16))
    q[0, J, 1 + 4 * 2] = 1.0
    q[0, 0 + 5 * 3, 5] = 0.5  # the next joint state (agent 2 on cell 3): bootstraps from 0.5
    out = run_kernel(game, 2, q)
    assert out[3].tolist() == [[-3.0, -1.0]]  # agent 1 bumped, agent 2 moved right
    assert q[0, J, 9] == 1.0 + 0.1 * ((-2.0 + 0.5) - 1.0)


@pytest.mark.parametrize("mode", [0, 1, 2])
def test_the_step_that_ends_the_episode_bootstraps_from_zero(mode):
    # "1G2": agent 1 steps right and agent 2 left into their shared goal; Q(s') is large but unused
    game = maze_game("1G2\n", max_steps=5)
    j, j2 = 0 + 3 * 2, 1 + 3 * 1  # joint codes before and after
    if mode == 0:
        q = np.full((2, 3, 4), 100.0)
        q[0, 0] = q[1, 2] = 0.0
        q[0, 0, 2], q[1, 2, 0] = 1.0, 1.0
        entries = [(0, 0, 2), (1, 2, 0)]
    elif mode == 1:
        q = np.zeros((2, 9, 4))
        q[:, j2] = 100.0
        q[0, j, 2], q[1, j, 0] = 1.0, 1.0
        entries = [(0, j, 2), (1, j, 0)]
    else:
        q = np.zeros((1, 9, 16))
        q[0, j2] = 100.0
        q[0, j, 2 + 4 * 0] = 1.0
        entries = [(0, j, 2)]
    steps, truncated, _, returns = run_kernel(game, mode, q)
    assert steps.tolist() == [1] and not truncated[0] and returns.tolist() == [[0.0, 0.0]]
    for e in entries:
        assert q[e] == 1.0 + 0.1 * (0.0 - 1.0)


@pytest.mark.parametrize("method", ["independent", "jsq", "jsaq"])
def test_baselines_learn_tunnel_to_goal_a_little(method):
    # not a reproduction, a smoke test: greedy-ish play after 3000 episodes beats the first 100
    game = maze_game("tunnel_to_goal", max_steps=2000)
    res = run_baseline(game, get_method(method), Params(episodes=3000), seed=0)
    assert res.steps[-100:].mean() < 0.5 * res.steps[:100].mean()


def test_check_memory_refuses_oversized_joint_tables_in_one_line_before_allocating():
    rows = ["1" + "." * 28 + "3", *["." * 30] * 4, "4" + "." * 28 + "2"]
    big = maze_game("@goal 1 5,29\n@goal 2 0,0\n@goal 3 5,0\n@goal 4 0,29\n" + "\n".join(rows) + "\n")
    assert big.n_agents == 4 and big.n_cells == 180
    assert check_memory(big, "independent") == (4, 180, 4)
    for family in ("jsq", "jsaq"):
        with pytest.raises(MemoryError) as info:
            check_memory(big, family)
        msg = str(info.value)
        assert "\n" not in msg and family in msg and "memory_limit" in msg
        assert " x ".join(map(str, joint_table_shape(big, family))) in msg
    # run_baseline refuses before allocating (numpy would fail with its own message otherwise:
    # the JSAQ table is 180**4 * 256 * 8 bytes = 2 TiB)
    with pytest.raises(MemoryError, match="memory_limit"):
        run_baseline(big, get_method("jsaq"), Params(episodes=1), seed=0)


def test_check_memory_limit_is_configurable():
    game = maze_game("tunnel_to_goal")
    assert check_memory(game, "jsaq") == (1, 625, 16)
    with pytest.raises(MemoryError, match="jsaq on tunnel_to_goal needs a 1 x 625 x 16 table"):
        run_baseline(game, get_method("jsaq"), Params(episodes=1), seed=0, memory_limit=625 * 16 * 8 - 1)
    run_baseline(game, get_method("jsaq"), Params(episodes=1), seed=0, memory_limit=625 * 16 * 8)
