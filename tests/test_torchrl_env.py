"""The native TorchRL env (deepcq/envs/torchrl_env.py): specs, agreement with the PettingZoo env and
the dynamics, finished agents, done and truncation, partial reset, seeding, bad input."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs, step_mdp

from deepcq.envs.dynamics import joint_step
from deepcq.envs.grid_env import GridParallelEnv
from deepcq.envs.torchrl_env import GAMES, GROUP, game_by_name, make

THESIS_GAMES = GAMES[:12]
A = GROUP


def random_actions(env, gen):
    return torch.randint(0, 4, (env.batch_size[0], env.n_agents), generator=gen)


def rollout(env, steps, seed=0):
    """``env.rollout`` with auto-reset and random actions from a seeded generator."""
    gen = torch.Generator().manual_seed(seed)

    def policy(td):
        return td.set((A, "action"), random_actions(env, gen))

    return env.rollout(steps, policy, break_when_any_done=False)


def test_the_twelve_thesis_games_and_two_larger_ones():
    assert THESIS_GAMES == ("tunnel_to_goal", "isr", "cit", "cmu", "tunnel_to_goal3",
                            *(f"pursuit{k}" for k in range(1, 8)))
    assert GAMES[12:] == ("generated", "pursuit_large")


@pytest.mark.parametrize("name", GAMES)
def test_check_env_specs(name):
    env = make(name, batch_size=2, seed=0)
    check_env_specs(env, seed=0)
    td = env.reset()
    n, S = env.n_agents, env.n_states
    assert td[A, "observation"].shape == (2, n, S) and td[A, "observation"].dtype == torch.float32
    assert td[A, "state_index"].shape == (2, n) and td[A, "state_index"].dtype == torch.int64
    assert td[A, "mask"].all() and not td["done"].any()
    assert torch.equal(td[A, "observation"].argmax(-1), td[A, "state_index"])
    assert td[A, "observation"].sum(-1).eq(1).all()


@pytest.mark.parametrize("name", ["tunnel_to_goal", "tunnel_to_goal3", "pursuit7", "pursuit_large"])
def test_rollout_agrees_with_the_pettingzoo_env(name):
    """The same actions through :class:`GridParallelEnv`, one copy per sub-environment, started anew
    where the native one is done (random placements from the same generator): observations, rewards,
    collisions, masks and done flags agree."""
    max_steps, seed = 60, 4
    env = make(name, batch_size=3, max_steps=max_steps, seed=seed)
    td = rollout(env, 200)
    game = dataclasses.replace(game_by_name(name), max_steps=max_steps)
    names = [f"agent_{i + 1}" for i in range(env.n_agents)]
    ends = {"terminated": 0, "truncated": 0}
    for b, child in enumerate(np.random.SeedSequence(seed).spawn(3)):
        pz, rng = GridParallelEnv(game), np.random.default_rng(child)
        pz.start(rng)
        finished = np.zeros(env.n_agents, bool)
        for t in range(td.shape[1]):
            step = td[b, t]
            assert step[A, "state_index"].tolist() == pz.local_states().tolist()
            assert step[A, "mask"].tolist() == [n in pz.agents for n in names]
            actions = {n: int(step[A, "action"][i]) for i, n in enumerate(names) if n in pz.agents}
            _, rewards, terms, truncs, _ = pz.step(actions)
            nxt = step["next"]
            for k in terms:
                finished[names.index(k)] |= terms[k]
            assert nxt[A, "reward"].squeeze(-1).tolist() == [rewards.get(n, 0.0) for n in names]
            assert nxt[A, "collisions"].tolist() == pz.collided.tolist()
            assert nxt[A, "state_index"].tolist() == pz.local_states().tolist()
            assert nxt[A, "terminated"].squeeze(-1).tolist() == finished.tolist()
            assert nxt[A, "truncated"].squeeze(-1).tolist() == [n in truncs and truncs[n] for n in names]
            assert nxt["done"].item() == (not pz.agents)
            assert nxt["truncated"].item() == any(truncs.values())
            if not pz.agents:
                ends["truncated" if nxt["truncated"].item() else "terminated"] += 1
                pz.start(rng)
                finished[:] = False
    assert ends["truncated"] > 0  # random walks: most episodes run into max_steps


@pytest.mark.parametrize("name", ["pursuit_large", "generated"])
def test_steps_agree_with_joint_step(name):
    """Every copy's step equals a direct call of :func:`joint_step` from the state before it."""
    env = make(name, batch_size=4, seed=3)
    g = env.game
    gen = torch.Generator().manual_seed(1)
    td = env.reset()
    for _ in range(40):
        pos, active, target = env.pos.copy(), env.active.copy(), env.target.copy()
        td.set((A, "action"), random_actions(env, gen))
        td = env.step(td)
        actions = td[A, "action"].numpy()
        for b in range(4):
            n = env.n_agents
            new_pos, rew, coll = np.empty(n, np.int64), np.empty(n), np.empty(n, bool)
            ended = joint_step(g.nbr, g.cell_rc, g.goals, target[b], g.rewards, pos[b], active[b], actions[b], new_pos,
                               rew, coll)
            assert env.pos[b].tolist() == pos[b].tolist()
            assert td["next", A, "reward"][b].squeeze(-1).tolist() == rew.tolist()
            assert td["next", A, "collisions"][b].tolist() == coll.tolist()
            assert td["next", "terminated"][b].item() == ended
        td = step_mdp(td)
    if name == "pursuit_large":
        assert len({tuple(p) for p in env.pos.tolist()}) == 4  # every copy has its own placement


def test_finished_agent_is_masked_gets_zero_and_stays():
    env = make("tunnel_to_goal", batch_size=8, seed=0)
    td = rollout(env, 300)
    mask, nxt = td[A, "mask"], td["next"]
    seen = 0
    for b in range(8):
        for t in range(td.shape[1] - 1):
            for i in range(env.n_agents):
                if mask[b, t, i] and not nxt[A, "mask"][b, t, i] and not nxt["done"][b, t]:
                    seen += 1  # agent i reached its goal at step t, the other still plays
                    assert nxt[A, "terminated"][b, t, i] and nxt[A, "done"][b, t, i]
                    assert nxt[A, "state_index"][b, t, i] == env.game.goals[i]
                    u = t + 1
                    while not nxt["done"][b, u - 1] and u < td.shape[1]:
                        assert not mask[b, u, i] and nxt[A, "reward"][b, u, i] == 0
                        assert nxt[A, "state_index"][b, u, i] == env.game.goals[i]  # not moved
                        assert nxt[A, "terminated"][b, u, i]
                        u += 1
    assert seen > 0


def test_done_only_when_every_agent_is_done():
    env = make("isr", batch_size=8, seed=0)
    td = rollout(env, 300)
    nxt = td["next"]
    agents_done = nxt[A, "done"].squeeze(-1).all(-1)
    assert torch.equal(nxt["done"].squeeze(-1), agents_done)
    assert torch.equal(nxt["done"], nxt["terminated"] | nxt["truncated"])
    assert torch.equal(nxt[A, "done"], nxt[A, "terminated"] | nxt[A, "truncated"])
    assert nxt["terminated"].any()


def test_one_reward_key_each_agents_own_or_the_teams():
    """TorchRL's ``reward_key`` needs one reward key: each agent's by default, the team's (the sum of the
    agents' rewards, the same steps otherwise) with ``team_reward=True``; ``done_key`` and ``terminated_key``
    are the flags at the reward's level."""
    agents, team = make("isr", batch_size=4, max_steps=30, seed=0), make("isr", batch_size=4, max_steps=30, seed=0,
                                                                          team_reward=True)
    assert agents.reward_keys == [(A, "reward")] and agents.reward_key == (A, "reward")
    assert (agents.done_key, agents.terminated_key) == ((A, "done"), (A, "terminated"))
    assert team.reward_keys == ["reward"] and (team.reward_key, team.done_key, team.terminated_key) == (
        "reward", "done", "terminated")
    a, t = rollout(agents, 80), rollout(team, 80)
    assert "reward" not in a["next"].keys() and "reward" not in t["next", A].keys()
    assert torch.equal(a[A, "state_index"], t[A, "state_index"]) and torch.equal(a["next", "done"], t["next", "done"])
    assert torch.equal(t["next", "reward"].squeeze(-1), a["next", A, "reward"].squeeze(-1).sum(-1))
    assert t["next", "reward"].lt(-10).any()  # a collision and a move in one step: the sum of two rewards


def test_truncation_at_max_steps_and_auto_reset():
    env = make("isr", batch_size=2, max_steps=5, seed=0)
    start = env.reset()[A, "state_index"].clone()
    td = rollout(env, 12)
    trunc = td["next", "truncated"].squeeze(-1)
    assert trunc[:, [4, 9]].all() and trunc.sum() == 4
    assert not td["next", "terminated"].any()
    assert not td["next", A, "mask"][:, 4].any() and td["next", A, "truncated"][:, 4].all()
    assert torch.equal(td[:, 5][A, "state_index"], start)  # auto-reset: the next episode starts afresh
    assert td[:, 5][A, "mask"].all()
    assert env.max_steps == 5 and make("isr").max_steps == env.game.max_steps == 10_000


def test_partial_reset_resets_only_the_masked_sub_envs():
    env = make("cmu", batch_size=3, seed=0)
    start = env.reset()
    td = rollout(env, 10)
    current = step_mdp(td[:, -1])
    pos = env.pos.copy()
    current["_reset"] = torch.tensor([[True], [False], [False]])
    after = env.reset(current)
    assert torch.equal(after[0][A, "state_index"], start[0][A, "state_index"])
    assert env.pos[0].tolist() == env.game.starts.tolist() and env.t[0] == 0
    assert env.pos[1:].tolist() == pos[1:].tolist() and (env.t[1:] == 10).all()
    assert env.positions()[0].tolist() == env.game.cell_rc[env.game.starts].tolist()
    assert torch.equal(after[1:][A, "state_index"], td[1:, -1]["next", A, "state_index"])
    assert "_reset" not in after.keys()
    assert torch.equal(after[A, "action"][0], torch.zeros(env.n_agents, dtype=torch.int64))  # as torchrl pads


def test_same_seed_same_rollout():
    def run(seed):
        env = make("pursuit_large", batch_size=4, seed=seed)
        return rollout(env, 30, seed=5)

    a, b, c = run(7), run(7), run(8)
    assert (a == b).all()
    assert not torch.equal(a[A, "state_index"], c[A, "state_index"])
    env = make("pursuit_large", batch_size=4, seed=7)
    env.set_seed(7)
    assert torch.equal(env.reset()[A, "state_index"], a[:, 0][A, "state_index"])


def test_stepping_an_ended_episode_changes_nothing():
    env = make("isr", batch_size=2, max_steps=3, seed=0)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        td = step_mdp(env.step(td.set((A, "action"), random_actions(env, gen))))
    assert td["done"].all()
    pos = env.pos.copy()
    out = env.step(td.set((A, "action"), random_actions(env, gen)))["next"]
    assert env.pos.tolist() == pos.tolist() and out["done"].all() and not out[A, "reward"].any()


def test_partial_step_key():
    env = make("isr", batch_size=2, seed=0)
    td = env.reset()
    td.set((A, "action"), torch.full((2, 2), 2, dtype=torch.int64))
    td["_step"] = torch.tensor([True, False])
    out = env.step(td)["next"]
    assert env.t.tolist() == [1, 0]
    assert out[A, "reward"][1].eq(0).all() and out[A, "reward"][0].ne(0).all()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(GAMES), st.integers(0, 2**16), st.integers(1, 60))
def test_invariants_under_random_actions(name, seed, steps):
    """Agents stay on free cells, never share a cell except a goal that is theirs both (behaviour.md
    2, rule 2), never stand on the pursuit target, and finished agents stay where they finished."""
    env = make(name, batch_size=3, max_steps=40, seed=seed)
    g = env.game
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    for _ in range(steps):
        before, was_active = env.pos.copy(), env.active.copy()
        td = env.step(td.set((A, "action"), random_actions(env, gen)))
        nxt = td["next"]
        allowed = set(g.rewards.tolist()) | {0.0}
        assert set(nxt[A, "reward"].flatten().tolist()) <= allowed
        for b in range(3):
            cells = env.pos[b]
            assert g.free[g.cell_rc[cells, 0], g.cell_rc[cells, 1]].all()
            for i in range(g.n_agents):
                if not was_active[b, i]:
                    assert cells[i] == before[b, i] and nxt[A, "reward"][b, i] == 0
                for j in range(i + 1, g.n_agents):
                    if cells[i] == cells[j]:
                        assert g.goals[i] == g.goals[j] == cells[i]
            if g.kind == "pursuit":
                assert env.target[b] not in cells.tolist()
        assert torch.equal(nxt[A, "mask"], torch.from_numpy(env.active))
        td = env.maybe_reset(step_mdp(td))


def test_collector_and_qmixer_loss():
    """TorchRL's collector runs it with auto-reset, and QMixerLoss takes its keys (team reward, root done)."""
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.collectors import Collector
    from torchrl.modules import MLP, QMixer, QValueModule
    from torchrl.objectives import QMixerLoss

    env = make("tunnel_to_goal3", batch_size=4, max_steps=20, seed=0, team_reward=True)
    n, S = env.n_agents, env.n_states
    net = TensorDictModule(MLP(in_features=S, out_features=4, num_cells=[8]), in_keys=[(A, "observation")],
                           out_keys=[(A, "action_value")])
    policy = TensorDictSequential(net, QValueModule(action_value_key=(A, "action_value"), action_space="categorical",
                                                    out_keys=[(A, "action"), (A, "action_value"),
                                                              (A, "chosen_action_value")]))
    collector = Collector(env, policy, frames_per_batch=4 * 25, total_frames=4 * 50,
                          auto_register_policy_transforms=False)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0]["next", "truncated"].any()
    data = batches[-1].reshape(-1)
    data["state"] = data[A, "observation"].flatten(-2)
    data["next", "state"] = data["next", A, "observation"].flatten(-2)
    mixer = TensorDictModule(QMixer(state_shape=(n * S,), mixing_embed_dim=4, n_agents=n, device="cpu"),
                             in_keys=[(A, "chosen_action_value"), "state"], out_keys=["chosen_action_value"])
    loss = QMixerLoss(policy, mixer, delay_value=False, action_space="categorical")
    loss.set_keys(action_value=(A, "action_value"), local_value=(A, "chosen_action_value"),
                  global_value="chosen_action_value", action=(A, "action"), reward=env.reward_key,
                  done=env.done_key, terminated=env.terminated_key)
    assert torch.isfinite(loss(data)["loss"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_device_matches_cpu():
    a = rollout(make("isr", batch_size=4, seed=0), 20)
    b = rollout(make("isr", batch_size=4, device="cuda", seed=0), 20)
    assert b.device.type == "cuda" and (a == b.cpu()).all()


@pytest.mark.parametrize("kwargs, message", [
    (dict(game="isr", batch_size=0), "batch_size must be a positive integer (the number of game copies), got 0"),
    (dict(game="isr", batch_size=-2), "batch_size must be a positive integer (the number of game copies), got -2"),
    (dict(game="isr", batch_size=2.5), "batch_size must be a positive integer (the number of game copies), got 2.5"),
    (dict(game="isr", batch_size=True), "batch_size must be a positive integer (the number of game copies), got True"),
    (dict(game="isrr"), "unknown game 'isrr'; allowed: tunnel_to_goal, isr, cit, cmu, tunnel_to_goal3, pursuit1, "),
    (dict(game=3), "game must be a name (tunnel_to_goal, isr, "),
    (dict(game="isr", max_steps=0), "max_steps must be a positive integer, got 0"),
    (dict(game="isr", max_steps=-1), "max_steps must be a positive integer, got -1"),
    (dict(game="isr", max_steps=1.5), "max_steps must be a positive integer, got 1.5"),
    (dict(game="isr", team_reward="yes"), "team_reward must be True or False, got 'yes'"),
    (dict(game="isr", categorical_actions=None), "categorical_actions must be True or False, got None"),
])
def test_bad_arguments_give_one_line(kwargs, message):
    with pytest.raises(ValueError) as err:
        make(**kwargs)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_bad_action_gives_one_line_and_steps_nothing():
    env = make("isr", batch_size=2, seed=0)
    td = env.reset()
    td.set((A, "action"), torch.tensor([[0, 1], [4, 0]]))
    with pytest.raises(ValueError, match=r"^action of agent 0 in sub-environment 1 must be in 0..3 .*got 4$"):
        env.step(td)
    assert env.t.tolist() == [0, 0]


ONE_HOT = torch.nn.functional.one_hot(torch.tensor([[2, 0], [1, 3]]), 4)


@pytest.mark.parametrize("action, message", [
    (torch.tensor([[1.7, 0.0], [1.0, 2.0]]), "actions must be integers 0..3 (0 left, 1 down, 2 right, 3 up) in an "
                                            "integer tensor, got dtype torch.float32"),
    (torch.tensor([[True, False], [False, True]]), "actions must be integers 0..3 (0 left, 1 down, 2 right, 3 up) in "
                                                   "an integer tensor, got dtype torch.bool"),
    (ONE_HOT, "actions must have shape [2, 2] (indices per sub-environment and agent), got [2, 2, 4] (one-hot "
              "actions need make(..., categorical_actions=False))"),
], ids=["float", "bool", "one-hot"])
def test_float_bool_and_one_hot_actions_are_refused_in_one_line(action, message):
    """A cast would take 1.7 as move 1 (the PettingZoo env refuses it too); one-hot rows need the one-hot spec."""
    env = make("isr", batch_size=2, seed=0)
    td = env.reset().set((A, "action"), action)
    with pytest.raises(ValueError) as err:
        env.step(td)
    assert str(err.value) == message and env.t.tolist() == [0, 0]


def test_one_hot_actions_step_as_their_indices():
    """``categorical_actions=False``: a ``OneHot`` spec, one-hot actions of any dtype taken as their index;
    a row that is not one-hot is refused for a playing agent."""
    index, one_hot = make("isr", batch_size=2, seed=0), make("isr", batch_size=2, seed=0, categorical_actions=False)
    assert one_hot.full_action_spec[A, "action"].shape == (2, 2, 4)
    check_env_specs(one_hot, seed=0)
    for action in (ONE_HOT, ONE_HOT.bool(), ONE_HOT.float()):
        a = index.step(index.reset().set((A, "action"), ONE_HOT.argmax(-1)))["next"]
        b = one_hot.step(one_hot.reset().set((A, "action"), action))["next"]
        assert torch.equal(a[A, "state_index"], b[A, "state_index"]) and torch.equal(a[A, "reward"], b[A, "reward"])
    bad = ONE_HOT.clone()
    bad[1, 0] = torch.tensor([1, 1, 0, 0])
    with pytest.raises(ValueError, match=r"^action of agent 0 in sub-environment 1 must be one-hot over the 4 moves "
                                         r"\(left, down, right, up\), got \[1, 1, 0, 0\]$"):
        one_hot.step(one_hot.reset().set((A, "action"), bad))


def test_bench_records(tmp_path):
    from deepcq.studies import bench

    path = tmp_path / "r.jsonl"
    bench.main(["torchrl_env", "--game", "tunnel_to_goal", "--batch-size", "4", "--steps", "20", "--wrapper-steps",
                "10", "--no-pin", "--json", str(path)])
    records = [json.loads(line) for line in path.read_text().splitlines()]
    assert [r["impl"] for r in records] == ["native", "pettingzoo_wrapper"]
    assert records[0]["joint_steps"] == 80 and 0 < records[0]["agent_steps"] <= 160
    assert all(r["agent_steps_per_s"] > 0 for r in records)
