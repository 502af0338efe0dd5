"""The environments under other projects' tools: PettingZoo's own test suite (AEC and parallel) on every
thesis game, its registry and ``max_cycles``, SuperSuit's vector envs, and a TorchRL-tutorial training loop."""

import functools
import types
import warnings

import numpy as np
import pettingzoo
import pytest
import torch
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test, render_test, seed_test

from deepcq.envs import maze_v0, pursuit_v0
from deepcq.envs.game import THESIS_PURSUIT_IDS
from deepcq.envs.grid_env import aec_env
from deepcq.envs.layout import BUILTIN_LAYOUTS

#: the thesis's twelve games: five mazes and the seven pursuit patterns
GAMES = [(maze_v0, name) for name in BUILTIN_LAYOUTS] + [(pursuit_v0, pid) for pid in THESIS_PURSUIT_IDS.values()]
IDS = [f"maze-{name}" for name in BUILTIN_LAYOUTS] + [f"pursuit{num}" for num in THESIS_PURSUIT_IDS]
CAP = 12  # episode cap: short episodes keep PettingZoo's tests fast (some maze agents finish early, some not)


def seeded(par_env, seed: int = 0):
    """The env reset once with ``seed``: later unseeded resets, and PettingZoo's ``action_space(...).sample()``,
    continue from it, so a test that neither seeds nor samples reproducibly runs the same every time."""
    par_env.reset(seed=seed)
    return par_env


@pytest.mark.parametrize(("mod", "game"), GAMES, ids=IDS)
def test_pettingzoo_test_suite(mod, game, capsys):
    """``api_test`` and ``seed_test`` on the AEC env, ``parallel_api_test`` and ``parallel_seed_test`` on the
    parallel one, ``render_test`` in every render mode (``human`` prints the board), ``max_cycles_test``."""
    make = functools.partial(mod.parallel_env, game, max_steps=CAP)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PettingZoo reports contract slips as warnings
        api_test(mod.env(game, max_steps=CAP), num_cycles=CAP + 2)
        parallel_api_test(make(), num_cycles=CAP + 2)
    seed_test(functools.partial(mod.env, game, max_steps=CAP), num_cycles=CAP + 2)
    parallel_seed_test(make, num_cycles=CAP + 2)
    render_test(functools.partial(mod.env, game, max_steps=CAP))
    assert "1" in capsys.readouterr().out  # human mode printed the boards
    # a game module as max_cycles_test takes one; seeded: pursuit pattern 5 can end in 3 steps of random moves
    max_cycles_test(types.SimpleNamespace(
        parallel_env=lambda max_cycles: seeded(mod.parallel_env(game, max_cycles=max_cycles)),
        env=lambda max_cycles: aec_env(seeded(mod.parallel_env(game, max_cycles=max_cycles)))))


def test_max_cycles_test_on_the_modules_as_pettingzoo_calls_them():
    """``max_cycles_test(module)`` with the modules' default games (TunnelToGoal, pursuit pattern 1)."""
    max_cycles_test(maze_v0)
    max_cycles_test(pursuit_v0)


def test_max_cycles_is_max_steps():
    assert maze_v0.parallel_env("isr", max_cycles=7).game.max_steps == 7
    assert pursuit_v0.parallel_env(2, max_cycles=7, max_steps=7).game.max_steps == 7
    assert maze_v0.parallel_env("isr").game.max_steps == 10_000
    with pytest.raises(ValueError) as err:
        maze_v0.parallel_env("isr", max_steps=5, max_cycles=50)
    assert str(err.value) == ("max_steps=5 and max_cycles=50 differ; they are one setting (max_cycles is "
                              "PettingZoo's name for it): give one")
    with pytest.raises(ValueError, match="max_steps must be a positive integer, got 0"):
        pursuit_v0.parallel_env(0, max_cycles=0)


def test_registry_makes_aec_and_parallel_envs_by_name():
    """``pettingzoo.make`` (PettingZoo's own registry, filled by importing ``deepcq.envs``), ``max_cycles`` included."""
    env = pettingzoo.make("aec", "deepcq/Maze-v0", layout="cit", max_cycles=50)
    assert isinstance(env, pettingzoo.AECEnv) and env.unwrapped.game.max_steps == 50
    assert env.unwrapped.game.n_cells == maze_v0.parallel_env("cit").game.n_cells
    env.reset(seed=0)
    assert env.agent_selection == "agent_1"
    env = pettingzoo.make("parallel", "deepcq/Pursuit-v0", pattern=4, max_cycles=9, obs_type="one_hot")
    assert isinstance(env, pettingzoo.ParallelEnv) and env.game.max_steps == 9
    assert pettingzoo.make("aec", "deepcq/Pursuit").unwrapped.game.n_agents == 2  # the latest version
    assert isinstance(maze_v0.raw_env("isr"), pettingzoo.AECEnv)


def test_human_render_prints_the_ansi_board_and_returns_none(capsys):
    env = maze_v0.parallel_env("isr", render_mode="human")
    env.reset(seed=0)
    assert capsys.readouterr().out == env.render_text() + "\n\n"  # after reset, as gymnasium's human mode does
    env.step({"agent_1": 1, "agent_2": 0})
    assert env.render() is None
    out = capsys.readouterr().out
    assert out == 2 * (env.render_text() + "\n\n")
    from deepcq.envs import single_agent_env

    alone = single_agent_env(env, 1)  # the Gymnasium view keeps the render mode
    alone.reset(seed=0)
    assert capsys.readouterr().out == alone.inner.render_text() + "\n\n" and "2" not in alone.inner.render_text()


@pytest.mark.parametrize("mod, game", [(maze_v0, "tunnel_to_goal3"), (pursuit_v0, None)], ids=["maze", "pursuit"])
def test_one_hot_observations_are_the_index_as_a_box(mod, game):
    index, one_hot = mod.parallel_env(game, max_steps=30), mod.parallel_env(game, max_steps=30, obs_type="one_hot")
    space = one_hot.observation_space("agent_1")
    assert space.shape == (index.game.n_states,) and space.dtype == np.float32
    assert (space.low == 0).all() and (space.high == 1).all()
    a, _ = index.reset(seed=3)
    b, _ = one_hot.reset(seed=3)
    rng = np.random.default_rng(0)
    while index.agents:
        assert a.keys() == b.keys() and all(space.contains(b[n]) and b[n].argmax() == a[n] == np.flatnonzero(b[n])
                                            for n in a)
        acts = {n: int(rng.integers(4)) for n in index.agents}
        a, ra, *_ = index.step(acts)
        b, rb, *_ = one_hot.step(acts)
        assert ra == rb
    with pytest.raises(ValueError, match=r"^unknown obs_type 'pixels'; allowed: 'index', 'one_hot'$"):
        mod.parallel_env(game, obs_type="pixels")


# -- SuperSuit --------------------------------------------------------------------------------------


def _vector(black_death, copies=2):
    """docs/envs.md's recipe: one-hot observations, a black-death wrapper (maze agents finish at different
    times), SuperSuit's vector env of the agents, concatenated over copies of the game."""
    import supersuit as ss  # a dev extra (pyproject.toml)
    env = maze_v0.parallel_env("1G.2\n....\n", obs_type="one_hot", max_steps=6)
    vec = ss.pettingzoo_env_to_vec_env_v1(black_death(env))
    return ss.concat_vec_envs_v1(vec, copies, num_cpus=0, base_class="gymnasium")


def test_supersuit_vector_env_over_pettingzoos_black_death():
    """Agent 1 steps onto the goal at once and plays no more (zero observation and reward, not done) while
    agent 2 walks two steps to it; then both are done and the copy restarts."""
    from pettingzoo.utils.wrappers import BlackDeathParallelV4

    vec = _vector(BlackDeathParallelV4)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (4, 8) and obs.dtype == np.float32 and (obs.sum(1) == 1).all()
    right_left = np.array([2, 0, 2, 0])  # each copy: agent 1 right, agent 2 left
    obs, rew, term, trunc, _ = vec.step(right_left)
    assert rew.tolist() == [-1, -1, -1, -1] and not term.any() and not trunc.any()
    obs, rew, term, trunc, _ = vec.step(right_left)
    assert rew.tolist() == [0, 0, 0, 0] and term.all()  # agent 2 reaches the goal: the episode ends
    assert (obs.sum(1) == 1).all()  # the copies were reset
    vec.step(np.array([2, 3, 0, 3]))  # copy 2's agent 1 bumps; both agents 2 bump into the top edge
    obs, rew, term, trunc, _ = vec.step(np.array([0, 0, 0, 0]))
    assert obs[0].sum() == 0 and rew[0] == 0 and not term.any()  # copy 1's agent 1 is on its goal: black death
    assert obs[2].sum() == 1


def test_the_documented_supersuit_recipe_runs_episodes_to_their_end():
    """docs/envs.md's recipe, run as written: 8 copies of ISR, 16 agent entries; under random moves agents
    finish one by one (zero rows: black death), and a copy whose agents are all on their goals is done
    for both entries at once and restarts."""
    from deepcq.envs.docs import SUPERSUIT_RECIPE

    space = {}
    exec(SUPERSUIT_RECIPE, space)
    vec, obs = space["vec"], space["obs"]
    assert obs.shape == (16, 43) and obs.dtype == np.float32 and vec.action_space.n == 4
    rng = np.random.default_rng(0)
    ended = black = 0
    for _ in range(300):
        obs, rew, term, trunc, _ = vec.step(rng.integers(0, 4, 16))
        done = (term | trunc).reshape(8, 2)
        assert (done.all(1) == done.any(1)).all()  # a copy ends for both agents at once
        ended += int(term.reshape(8, 2).all(1).sum())  # every agent on its goal
        finished = obs.sum(1) == 0
        black += int(finished.sum())
        assert (rew[finished] == 0).all() and (obs[~finished].sum(1) == 1).all()
        assert not finished[np.repeat(done.all(1), 2)].any()  # ended copies restarted
    assert ended >= 3 and black > 0


def test_supersuit_black_death_v3_never_ends_an_episode():
    """SuperSuit 3.11's own ``black_death_v3`` takes the episode's end for every agent terminated *and*
    truncated, so it steps the finished env (docs/envs.md names PettingZoo's ``BlackDeathParallelV4`` instead)."""
    import supersuit as ss  # a dev extra (pyproject.toml)
    vec = _vector(ss.black_death_v3)
    vec.reset(seed=0)
    vec.step(np.array([2, 0, 2, 0]))
    _, rew, term, trunc, _ = vec.step(np.array([2, 0, 2, 0]))  # agent 2 on the goal too: the episode is over
    assert rew.tolist() == [0, 0, 0, 0] and not term.any() and not trunc.any()  # but not done
    with pytest.raises(RuntimeError, match=r"^step\(\) called on a finished episode; call reset\(\) first$"):
        vec.step(np.array([2, 0, 2, 0]))


# -- TorchRL ----------------------------------------------------------------------------------------


def test_torchrl_tutorial_loop():
    """The multi-agent tutorials' pieces on the native env: ``RewardSum(in_keys=[env.reward_key])``, a
    collector, a replay buffer, ``DQNLoss`` with ``set_keys(reward=env.reward_key, done=..., terminated=...)``,
    soft target updates and a few Adam steps."""
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.envs import RewardSum, TransformedEnv
    from torchrl.envs.utils import check_env_specs
    from torchrl.modules import EGreedyModule, MultiAgentMLP, QValueModule
    from torchrl.objectives import DQNLoss, SoftUpdate, ValueEstimators

    from deepcq.envs.torchrl_env import make

    torch.manual_seed(0)
    base = make("tunnel_to_goal", batch_size=4, max_steps=15, seed=0)
    env = TransformedEnv(base, RewardSum(in_keys=[base.reward_key], out_keys=[("agents", "episode_reward")]))
    check_env_specs(env, seed=0)
    n, S = base.n_agents, base.n_states
    net = TensorDictModule(MultiAgentMLP(S, 4, n, centralized=False, share_params=True, num_cells=[16]),
                           in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")])
    policy = TensorDictSequential(net, QValueModule(action_value_key=("agents", "action_value"),
                                                    spec=env.full_action_spec_unbatched,
                                                    out_keys=[env.action_key, ("agents", "action_value"),
                                                              ("agents", "chosen_action_value")]))
    explore = TensorDictSequential(policy, EGreedyModule(env.full_action_spec_unbatched, eps_init=0.5,
                                                         action_key=env.action_key))
    collector = Collector(env, explore, frames_per_batch=4 * 15, total_frames=4 * 15 * 3,
                          auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(1000), batch_size=32)
    loss = DQNLoss(policy, action_space=env.full_action_spec_unbatched[env.action_key], delay_value=True)
    loss.set_keys(reward=env.reward_key, action=env.action_key, done=base.done_key, terminated=env.terminated_key,
                  action_value=("agents", "action_value"), value=("agents", "chosen_action_value"))
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    target = SoftUpdate(loss, tau=0.1)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-2)
    before = [p.detach().clone() for p in net.parameters()]
    steps = []
    for k, data in enumerate(collector):
        if k == 0:  # RewardSum: at each copy's first episode end, each agent's reward summed since the reset
            nxt = data["next"]
            for b in range(4):
                t = int(nxt["done"][b].flatten().nonzero()[0])  # max_steps 15 = frames per copy: one end at least
                assert torch.equal(nxt["agents", "episode_reward"][b, t], nxt["agents", "reward"][b, :t + 1].sum(0))
        buffer.extend(data.reshape(-1))
        for _ in range(2):
            value = loss(buffer.sample())["loss"]
            optim.zero_grad()
            value.backward()
            optim.step()
            target.step()
            steps.append(float(value.detach()))
    collector.shutdown()
    assert len(steps) == 6 and all(np.isfinite(steps))
    assert any(not torch.equal(a, b) for a, b in zip(before, net.parameters()))
