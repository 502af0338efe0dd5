"""The environments against the PettingZoo, torchrl and Gymnasium contracts, and our own determinism."""

import warnings

import gymnasium
import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from deepcq.envs import maze_v0, pursuit_v0, single_agent_env
from deepcq.envs.dynamics import joint_step
from deepcq.envs.layout import BUILTIN_LAYOUTS
from deepcq.envs.solve import single_agent_steps

GAMES = [("maze", name) for name in BUILTIN_LAYOUTS] + [("pursuit", p) for p in range(10)] + [("pursuit", None)]
IDS = [f"{kind}-{arg}" for kind, arg in GAMES]


def make(kind, arg, **kw):
    return maze_v0.parallel_env(arg, **kw) if kind == "maze" else pursuit_v0.parallel_env(arg, **kw)


@pytest.mark.parametrize(("kind", "arg"), GAMES, ids=IDS)
def test_parallel_api(kind, arg):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PettingZoo reports contract slips as warnings
        parallel_api_test(make(kind, arg, max_steps=300), num_cycles=400)


@pytest.mark.parametrize(("kind", "arg"), GAMES, ids=IDS)
def test_spaces_and_state(kind, arg):
    env = make(kind, arg)
    obs, infos = env.reset(seed=3)
    g = env.game
    assert env.possible_agents == [f"agent_{i + 1}" for i in range(g.n_agents)]
    assert env.observation_space("agent_1") == gymnasium.spaces.Discrete(g.n_states)
    assert env.action_space("agent_1") == gymnasium.spaces.Discrete(4)
    assert env.state_space.contains(env.state())
    assert list(env.state()) == [obs[n] for n in env.possible_agents]
    positions = infos["agent_1"]["positions"]
    assert positions.shape == (g.n_agents, 2)
    assert [g.state_of(g.cell(rc), env.target) for rc in positions] == list(env.state())


def test_pursuit_observation_is_the_offset_to_the_target():
    env = pursuit_v0.parallel_env(0)
    obs, _ = env.reset(seed=0)
    # agent 1 at (0,2), target (4,3): (4-0+6)*13 + (3-2+6)
    assert obs["agent_1"] == 10 * 13 + 7 and env.game.n_states == 169


@pytest.mark.parametrize(("kind", "arg"), [("maze", "isr"), ("maze", "tunnel_to_goal3"), ("pursuit", None), ("pursuit", 5)])
def test_same_seed_and_actions_give_the_same_trajectory(kind, arg):
    def run():
        env = make(kind, arg, max_steps=50)
        rng = np.random.default_rng(7)
        obs, info = env.reset(seed=11)
        out = [(obs, info["agent_1"]["positions"].tolist())]
        for _ in range(200):
            if not env.agents:
                obs, info = env.reset()  # unseeded reset continues the generator
                out.append(("reset", obs, env.positions().tolist(), int(env.target)))
                continue
            acts = {n: int(rng.integers(4)) for n in env.agents}
            obs, rew, term, trunc, info = env.step(acts)
            out.append((obs, rew, term, trunc, env.positions().tolist()))
        return out

    assert run() == run()


def test_random_pursuit_placements_follow_the_seed():
    env = pursuit_v0.parallel_env(None, n_agents=3)
    starts = []
    for seed in (1, 1, 2):
        env.reset(seed=seed)
        starts.append((env.positions().tolist(), env.target))
    assert starts[0] == starts[1] != starts[2]
    cells = list(env.pos) + [env.target]
    assert len(set(cells)) == 4


def test_truncation_at_max_steps():
    env = maze_v0.parallel_env("cmu", max_steps=5)
    env.reset(seed=0)
    for t in range(5):
        _, _, term, trunc, _ = env.step({n: 0 for n in env.agents})
    assert trunc == {"agent_1": True, "agent_2": True} and not any(term.values()) and env.agents == []


def test_step_uses_joint_step(monkeypatch):
    """The environment has no rules of its own: replacing joint_step changes what it does."""
    import deepcq.envs.grid_env as grid_env

    calls = []

    def spy(*args):
        calls.append(args)
        return joint_step(*args)

    monkeypatch.setattr(grid_env, "joint_step", spy)
    env = maze_v0.parallel_env("isr")
    env.reset(seed=0)
    env.step({"agent_1": 0, "agent_2": 1})
    assert len(calls) == 1 and calls[0][0] is env.game.nbr


def test_bad_input_errors():
    env = maze_v0.parallel_env("isr")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"^action for agent_1 must be an integer in 0\.\.3 .*, got 7$"):
        env.step({"agent_1": 7, "agent_2": 0})
    with pytest.raises(ValueError, match="no action for live agent 'agent_2'"):
        env.step({"agent_1": 0})
    with pytest.raises(ValueError, match="unknown agents"):
        env.step({"agent_1": 0, "agent_2": 0, "bob": 1})
    with pytest.raises(ValueError, match=r"^unknown render_mode 'window'; allowed: None, 'human', 'ansi', 'rgb_array'$"):
        maze_v0.parallel_env("isr", render_mode="window")
    with pytest.raises(ValueError, match="unknown pursuit pattern 12"):
        pursuit_v0.parallel_env(12)
    with pytest.raises(ValueError, match="unknown reward 'bonus'"):
        maze_v0.parallel_env("isr", rewards={"bonus": 1})


@pytest.mark.parametrize("action", [1.7, "2", True, np.True_, "x", None, 4, -1, np.float64(1.0), np.array([1]),
                                    np.array(2.0), np.arange(50)], ids=repr)
def test_step_refuses_non_integer_actions_naming_agent_and_value(action):
    """int() would take 1.7, "2" and True as moves 1, 2, 1; the refusal names the agent and the value, on one line."""
    env = maze_v0.parallel_env("isr")
    env.reset(seed=0)
    with pytest.raises(ValueError) as info:
        env.step({"agent_1": 0, "agent_2": action})
    message = str(info.value)
    assert "\n" not in message and message.startswith("action for agent_2 must be an integer in 0..3")
    shown = " ".join(repr(action).split())
    assert message.endswith(f"got {shown}") or (len(shown) > 60 and message.endswith("..."))
    assert env.num_steps == 0 and env.positions().tolist() == [[6, 3], [7, 0]]  # nothing moved


@pytest.mark.parametrize("action", [1, np.int64(1), np.int8(1), np.uint16(1), np.array(1), np.array(1, dtype=np.uint8)], ids=repr)
def test_step_takes_python_and_numpy_integers(action):
    env = maze_v0.parallel_env("isr")
    env.reset(seed=0)
    env.step({"agent_1": action, "agent_2": np.int64(0)})
    assert env.positions().tolist() == [[7, 3], [7, 0]]  # agent 1 moved down, agent 2 bumped into the edge


@pytest.mark.parametrize(("kind", "arg"), [("maze", "isr"), ("maze", "tunnel_to_goal"), ("pursuit", 3)])
def test_renders(kind, arg):
    env = make(kind, arg, render_mode="ansi")
    env.reset(seed=0)
    text = env.render()
    assert "1" in text and "2" in text and (kind == "maze" or "T" in text)
    env = make(kind, arg, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    g = env.game
    assert img.dtype == np.uint8 and img.shape == (g.height * 16, g.width * 16, 3)


def test_pettingzoo_registry():
    env = pettingzoo.make("parallel", "deepcq/Maze-v0", layout="isr")
    assert env.game.n_cells == 43
    env = pettingzoo.make("parallel", "deepcq/Pursuit-v0", pattern=4)
    assert env.game.n_agents == 2


# -- torchrl --------------------------------------------------------------------------------------


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
@pytest.mark.parametrize(("kind", "arg"), GAMES, ids=IDS)
def test_torchrl_wrapper(kind, arg):
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    # use_mask: maze agents leave when they finish; done_on_any=False: the episode ends when all are done
    env = PettingZooWrapper(env=make(kind, arg, max_steps=40), use_mask=True, done_on_any=False, return_state=True, seed=0)
    check_env_specs(env)
    rollout = env.rollout(60, break_when_any_done=True)
    assert rollout["next", "agent", "reward"].shape[-2] == env.game.n_agents


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_torchrl_masks_finished_agents():
    import torch
    from torchrl.envs import PettingZooWrapper

    env = PettingZooWrapper(env=maze_v0.parallel_env("1G.2\n....\n"), use_mask=True, done_on_any=False, seed=0)
    td = env.reset()
    td["agent", "action"] = torch.tensor([2, 0])  # agent 1 finishes, agent 2 moves on
    out = env.step(td)["next"]
    assert out["agent", "mask"].tolist() == [False, True] and not out["done"].item()
    assert out["agent", "terminated"].flatten().tolist() == [True, False]
    td = out.clone()
    td["agent", "action"] = torch.tensor([0, 0])  # the finished agent's action is ignored
    out = env.step(td)["next"]
    assert out["done"].item() and out["agent", "reward"].flatten().tolist() == [0.0, 0.0]


# -- single-agent versions ------------------------------------------------------------------------


SINGLE = [("maze", name, k) for name in BUILTIN_LAYOUTS for k in range(maze_v0.parallel_env(name).game.n_agents)]
SINGLE += [("pursuit", p, 0) for p in (None, *range(10))]


@pytest.mark.parametrize(("kind", "arg", "k"), SINGLE, ids=[f"{a}-{b}-{c}" for a, b, c in SINGLE])
def test_single_agent_check_env(kind, arg, k):
    env = single_agent_env(make(kind, arg, render_mode="ansi"), k)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*alternative render modes.*")
        check_env(env, skip_render_check=False)


@pytest.mark.parametrize("name", BUILTIN_LAYOUTS)
def test_single_agent_maze_is_agent_k_alone(name):
    multi = maze_v0.parallel_env(name)
    paths = single_agent_steps(multi.game)
    for k in range(multi.game.n_agents):
        env = single_agent_env(multi, k)
        env.reset(seed=0)
        assert env.inner.pos[0] == multi.game.starts[k] and env.game.goals[0] == multi.game.goals[k]
        assert single_agent_steps(env.game) == [paths[k]]


def test_single_agent_follows_shortest_path_to_goal():
    env = single_agent_env(maze_v0.parallel_env("isr"), 0)
    env.reset(seed=0)
    g = env.game
    from deepcq.envs.solve import distances_from

    to_goal = distances_from(g, int(g.goals[0]))
    total, steps = 0.0, 0
    while True:
        cell = env.inner.pos[0]
        a = next(a for a in range(4) if to_goal[g.nbr[cell, a]] == to_goal[cell] - 1)
        _, r, term, trunc, _ = env.step(a)
        total, steps = total + r, steps + 1
        if term or trunc:
            break
    assert term and steps == 4 and total == -3.0  # the goal-reaching step of a lone agent gets 0


def test_single_agent_pursuit_places_at_random_and_ends_on_touch():
    env = single_agent_env(pursuit_v0.parallel_env(2), 0)
    seen = set()
    for seed in range(20):
        env.reset(seed=seed)
        assert env.inner.pos[0] != env.inner.target
        seen.add((int(env.inner.pos[0]), int(env.inner.target)))
    assert len(seen) > 10
    env.reset(seed=0)
    for _ in range(10_000):
        _, r, term, trunc, _ = env.step(env.action_space.sample())
        if term:
            assert r == 0.0
            t, p = env.game.cell_rc[env.inner.target], env.game.cell_rc[env.inner.pos[0]]
            assert abs(t - p).sum() == 1
            break
    else:
        pytest.fail("random walk never touched the target")


def test_single_agent_env_rejects_other_input():
    with pytest.raises(ValueError, match="expected a Game or GridParallelEnv, got str"):
        single_agent_env("isr", 0)
    with pytest.raises(ValueError, match="agent 2 out of range 0..1"):
        single_agent_env(maze_v0.parallel_env("isr"), 2)
