"""Every movement rule of docs/behaviour.md 2-3, hand-worked on tiny layouts, plus property tests.

Layouts are cell-grid drawings with ``@goal`` directives; steps go through the public
PettingZoo API (which calls :func:`deepcq.envs.dynamics.joint_step`).
"""

import dataclasses

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deepcq.envs import maze_v0
from deepcq.envs.dynamics import joint_step
from deepcq.envs.game import pursuit_game
from deepcq.envs.grid_env import GridParallelEnv

L, D, R, U = 0, 1, 2, 3


def maze(drawing: str, **goals):
    """A maze env from a drawing and goals given as ``a1=(r, c)``."""
    head = "".join(f"@goal {k[1:]} {r},{c}\n" for k, (r, c) in goals.items())
    env = maze_v0.parallel_env(head + drawing)
    env.reset(seed=0)
    return env


def pursuit(agents, target, size=5):
    """A pursuit env with agents and target at the given ``(row, col)``."""
    base = pursuit_game(None, size=size, n_agents=len(agents))
    game = dataclasses.replace(
        base, random_placement=False, starts=np.array([base.cell(a) for a in agents], np.int64), target=base.cell(target)
    )
    env = GridParallelEnv(game)
    env.reset(seed=0)
    return env


def step(env, *actions):
    """Step with actions given for the live agents in order; returns rewards, terminations, positions."""
    acts = dict(zip(env.agents, actions, strict=True))
    _, rew, term, trunc, info = env.step(acts)
    return rew, term, [tuple(map(int, p)) for p in env.positions()], info


def test_wall_bump_costs_one_and_stays():
    env = maze("1..\n...\n2..\n", a1=(0, 2), a2=(2, 2))
    rew, term, pos, info = step(env, L, U)
    assert rew == {"agent_1": -1.0, "agent_2": -1.0}
    assert pos == [(0, 0), (1, 0)]
    assert not info["agent_1"]["collided"] and not any(term.values())


def test_same_cell_collision():
    env = maze("1.2\n...\n", a1=(1, 2), a2=(1, 0))
    rew, _, pos, info = step(env, R, L)
    assert rew == {"agent_1": -10.0, "agent_2": -10.0} and pos == [(0, 0), (0, 2)]
    assert info["agent_1"]["collided"] and info["agent_2"]["collided"]


def test_swap_collision():
    env = maze("12\n..\n", a1=(1, 1), a2=(1, 0))
    rew, _, pos, _ = step(env, R, L)
    assert rew == {"agent_1": -10.0, "agent_2": -10.0} and pos == [(0, 0), (0, 1)]


def test_chain_blocked_agent_blocks_the_one_behind():
    """3 bumps the wall, 2 runs into 3, 1 runs into 2: all get -10, the stationary 3 included."""
    env = maze("123\n...\n", a1=(1, 0), a2=(1, 1), a3=(1, 2))
    rew, _, pos, _ = step(env, R, R, R)
    assert rew == {"agent_1": -10.0, "agent_2": -10.0, "agent_3": -10.0}
    assert pos == [(0, 0), (0, 1), (0, 2)]


def test_mover_into_a_bumping_agent():
    env = maze("12\n..\n", a1=(1, 0), a2=(1, 1))
    rew, _, pos, _ = step(env, R, U)
    assert rew == {"agent_1": -10.0, "agent_2": -10.0} and pos == [(0, 0), (0, 1)]


def test_follower_moves_into_vacated_cell():
    env = maze("12.\n...\n", a1=(1, 0), a2=(1, 2))
    rew, _, pos, _ = step(env, R, R)
    assert rew == {"agent_1": -1.0, "agent_2": -1.0} and pos == [(0, 1), (0, 2)]


def test_rotation_of_four_moves():
    env = maze("12.\n43.\n...\n", a1=(2, 0), a2=(2, 1), a3=(2, 2), a4=(0, 2))
    rew, _, pos, _ = step(env, R, D, L, U)
    assert set(rew.values()) == {-1.0}
    assert pos == [(0, 1), (1, 1), (1, 0), (0, 0)]


def test_shared_goal_entered_together_ends_episode():
    env = maze("1G2\n...\n")
    rew, term, pos, _ = step(env, R, L)
    assert rew == {"agent_1": 0.0, "agent_2": 0.0} and pos == [(0, 1), (0, 1)]
    assert all(term.values()) and env.agents == []


def test_entering_shared_goal_where_a_finished_agent_stands():
    env = maze("1G.2\n....\n")
    rew, term, pos, _ = step(env, R, L)
    assert rew == {"agent_1": -1.0, "agent_2": -1.0}  # the arriving move costs -1 when the episode goes on
    assert term == {"agent_1": True, "agent_2": False} and env.agents == ["agent_2"]
    rew, term, pos, _ = step(env, L)
    assert rew == {"agent_2": 0.0} and term == {"agent_2": True}  # the finished agent gets nothing
    assert pos == [(0, 1), (0, 1)] and env.agents == []


def test_finished_agent_blocks_an_agent_with_another_goal():
    env = maze("1.2\n###\n", a1=(0, 1), a2=(0, 0))
    rew, term, pos, _ = step(env, R, R)
    assert rew == {"agent_1": -1.0, "agent_2": -1.0} and term["agent_1"] and pos == [(0, 1), (0, 2)]
    rew, term, pos, info = step(env, L)
    assert rew == {"agent_2": -10.0} and not term["agent_2"]
    assert pos == [(0, 1), (0, 2)] and info["agent_2"]["collided"]


def test_final_step_gives_every_acting_agent_zero():
    """Both arrive at their own goals in the last step: 0 instead of -1 for each."""
    env = maze("1.\n2.\n", a1=(0, 1), a2=(1, 1))
    rew, term, _, _ = step(env, R, R)
    assert rew == {"agent_1": 0.0, "agent_2": 0.0} and all(term.values())


def test_goal_overrides_penalties_with_custom_rewards():
    """With a non-zero goal reward, the last step's reward is exactly the goal reward for all acting agents."""
    env = maze_v0.parallel_env("@goal 1 0,1\n@goal 2 1,1\n1.\n2.\n", rewards={"goal": 5.0})
    env.reset(seed=0)
    rew, _, _, _ = step(env, R, R)
    assert rew == {"agent_1": 5.0, "agent_2": 5.0}


def test_pursuit_pushing_into_target_stays_and_touch_overrides():
    """1 pushes into T: stays, collides, but touches T so gets 0; 2 runs into 1 and gets -10."""
    env = pursuit([(1, 2), (0, 2)], target=(2, 2))
    rew, term, pos, info = step(env, D, D)
    assert pos == [(1, 2), (0, 2)]
    assert info["agent_1"]["collided"] and info["agent_2"]["collided"]
    assert rew == {"agent_1": 0.0, "agent_2": -10.0} and not any(term.values())


def test_pursuit_stepping_onto_target_is_a_collision():
    """Pushing into T is a collision that keeps the agent in place (the touch then overrides the -10)."""
    game = pursuit([(1, 2)], target=(2, 2)).game
    pos, active = game.starts.copy(), np.ones(1, np.bool_)
    new_pos, reward, collided = np.empty(1, np.int64), np.empty(1), np.empty(1, np.bool_)
    done = joint_step(game.nbr, game.cell_rc, game.goals, game.target, game.rewards, pos, active, np.array([D]),
                      new_pos, reward, collided)
    assert collided[0] and pos[0] == game.starts[0]
    assert done and reward[0] == 0.0  # one agent touching T: the episode ends, touch overrides -10


def test_pursuit_episode_ends_when_all_touch():
    env = pursuit([(0, 2), (2, 0)], target=(2, 2))
    rew, term, _, _ = step(env, D, R)  # 1 -> (1,2) touches, 2 -> (2,1) touches
    assert rew == {"agent_1": 0.0, "agent_2": 0.0} and all(term.values()) and env.agents == []


def test_pursuit_one_touching_does_not_end():
    env = pursuit([(0, 2), (4, 0)], target=(2, 2))
    rew, term, _, _ = step(env, D, R)
    assert rew == {"agent_1": 0.0, "agent_2": -1.0} and not any(term.values())
    rew, term, _, _ = step(env, U, R)  # 1 leaves the target again
    assert rew == {"agent_1": -1.0, "agent_2": -1.0} and len(env.agents) == 2


# -- properties over random layouts --------------------------------------------------------------


def reachable(free, start):
    """Free cells reachable from ``start`` (mazes with a goal out of reach are refused)."""
    seen, stack = {start}, [start]
    while stack:
        r, c = stack.pop()
        for dr, dc in ((0, -1), (1, 0), (0, 1), (-1, 0)):
            rc = (r + dr, c + dc)
            if 0 <= rc[0] < free.shape[0] and 0 <= rc[1] < free.shape[1] and free[rc] and rc not in seen:
                seen.add(rc)
                stack.append(rc)
    return seen


@st.composite
def random_maze(draw):
    h, w = draw(st.integers(2, 5)), draw(st.integers(2, 5))
    n = draw(st.integers(2, 3))
    free = np.array(draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w)), bool).reshape(h, w)
    cells = [(r, c) for r in range(h) for c in range(w)]
    picks = draw(st.permutations(cells))
    starts = picks[:n]
    for r, c in starts:
        free[r, c] = True
        if len(reachable(free, (r, c))) == 1:  # walled in: open a neighbour so it has a goal to reach
            nbrs = [(r + dr, c + dc) for dr, dc in ((0, -1), (1, 0), (0, 1), (-1, 0))]
            free[draw(st.sampled_from([rc for rc in nbrs if 0 <= rc[0] < h and 0 <= rc[1] < w]))] = True
    free_cells = [rc for rc in cells if free[rc]]
    shared = draw(st.booleans())
    goal_pool = [rc for rc in free_cells if rc not in starts and all(rc in reachable(free, s) for s in starts)]
    goals = []
    for k in range(n):
        options = sorted(reachable(free, starts[k]) - {starts[k]})
        if shared and goal_pool:
            goals.append(goal_pool[0])
        else:
            goals.append(draw(st.sampled_from(options)))
    rows = [["." if free[r, c] else "#" for c in range(w)] for r in range(h)]
    for k, (r, c) in enumerate(starts):
        rows[r][c] = str(k + 1)
    head = "".join(f"@goal {k + 1} {r},{c}\n" for k, (r, c) in enumerate(goals))
    actions = draw(st.lists(st.lists(st.integers(0, 3), min_size=n, max_size=n), min_size=1, max_size=60))
    return head + "\n".join("".join(row) for row in rows) + "\n", actions


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_maze())
def test_random_mazes_keep_the_invariants(case):
    drawing, action_seq = case
    env = maze_v0.parallel_env(drawing)
    env.reset(seed=0)
    g = env.game
    allowed = {-1.0, -10.0, 0.0}
    for joint in action_seq:
        if not env.agents:
            break
        before = env.pos.copy()
        was_active = env.active.copy()
        acts = {name: joint[i] for i, name in enumerate(env.possible_agents) if name in env.agents}
        _, rew, term, trunc, _ = env.step(acts)
        after = env.pos
        assert set(rew.values()) <= allowed and set(rew) == set(acts)
        for i in range(g.n_agents):
            if was_active[i]:
                assert after[i] in (before[i], g.nbr[before[i], joint[i]])  # at most one move, to a neighbour
            else:
                assert after[i] == before[i] == g.goals[i]  # finished agents never move
            assert g.free[tuple(g.cell_rc[after[i]])]
            for j in range(i + 1, g.n_agents):
                if after[i] == after[j]:
                    assert g.goals[i] == g.goals[j] == after[i]  # only a shared goal holds two agents
        for name, finished in term.items():
            i = env.possible_agents.index(name)
            assert finished == (after[i] == g.goals[i])
        all_home = bool(np.all(after == g.goals))
        assert (env.agents == []) == all_home
        assert not any(trunc.values())
