"""The compiled prelearning engine (deepcq.neural.compiled_dqn): the arithmetic of torch's DQN step,
networks independent of their batch, deterministic, and learning a maze's routes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from numba import njit

from deepcq.envs.solve import greedy_route_failures
from deepcq.neural import MLPConfig, prelearned_nets
from deepcq.neural import compiled_dqn as cd
from deepcq.neural.nets import features, make_mlp
from deepcq.neural.stacked import Stacked
from deepcq.params import Params, Prelearn
from deepcq.envs.game import maze_game, pursuit_game
from deepcq.tabular.kernels import rand_int


@njit
def _draws(rng, n, size):
    out = np.empty(n, np.int64)
    for i in range(n):
        out[i] = rand_int(size, rng)
    return out


@pytest.mark.parametrize("activation,loss,clip,kind,hard", [("relu", "mse", 10.0, "onehot", True),
                                                            ("tanh", "huber", 0.01, "coords", False),
                                                            ("elu", "mse", 0.0, "onehot", False)])
def test_three_steps_equal_torch_autograd_and_adam(activation, loss, clip, kind, hard):
    """Three steps on the same minibatches as torch (mean loss, clip_grad_norm_, Adam, targets) give the
    same weights to float rounding, while the steps moved them by about 3e-3."""
    game = maze_game("isr")
    S = game.n_states
    cfg = MLPConfig(activation=activation, loss=loss, grad_clip=clip, zero_head=False, features=kind,
                    target_update="hard" if hard else "soft")
    own = np.zeros((S, 0), np.float32) if kind == "onehot" else np.ascontiguousarray(features(game, kind)[0][0].numpy())
    n_in = S if kind == "onehot" else own.shape[1]
    torch.manual_seed(0)
    net = make_mlp(n_in, 4, cfg)
    start = Stacked(1, [n_in, 64, 64, 4], activation, "cpu", requires_grad=False)
    start.load(0, net.state_dict())
    w = start.flat.numpy().copy()
    wt = w.copy()
    m, v, grad = (np.zeros_like(w) for _ in range(3))
    sizes = start.numba_sizes
    offs = np.array([0, sizes[1] * sizes[2] + sizes[2], 0], np.int64)
    offs[2] = offs[1] + sizes[2] * sizes[3] + sizes[3]
    rep = np.array([[0, 5, 2, -1.0, 6, 0.0], [0, 7, 1, -1.0, 8, 0.0], [0, 9, 3, 0.0, 10, 1.0]])
    table = np.zeros((S, 4), np.float32)
    work = cd.train_scratch(sizes, own.shape[1], 32)
    hp = np.array([1e-3, 0.9, 0.999, 1e-8, clip, 0.01, 1.0, 0.8])
    ip = np.array([32, 16, 1, 1, 100, 100, hard, loss == "huber"])
    cd._tabulate(wt, sizes, offs, start.act_code, kind == "onehot", own, work[0], work[4], work[5], table)
    rng = np.array([1, 2, 3, 4], np.uint64)
    rows = _draws(rng.copy(), 3 * 32, 3).reshape(3, 32)
    for step in range(3):
        cd._train_step(w, wt, m, v, grad, step, sizes, offs, start.act_code, kind == "onehot", own, rep, 3, table,
                       work, hp, ip, rng)
    target = make_mlp(n_in, 4, cfg)
    target.load_state_dict(net.state_dict())
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    inputs = torch.eye(S) if kind == "onehot" else torch.from_numpy(own)
    for step in range(3):
        b = torch.from_numpy(rep[rows[step]])
        with torch.no_grad():
            y = (b[:, 3] + (1 - b[:, 5]) * target(inputs[b[:, 4].long()]).max(1).values.double()).float()
        pred = net(inputs[b[:, 1].long()]).gather(1, b[:, 2].long()[:, None])[:, 0]
        fn = torch.nn.functional.smooth_l1_loss if loss == "huber" else torch.nn.functional.mse_loss
        opt.zero_grad()
        (fn(pred, y, reduction="sum") / 32).backward()
        if clip > 0:
            torch.nn.utils.clip_grad_norm_(net.parameters(), clip)
        opt.step()
        if not hard:
            with torch.no_grad():
                for pt, po in zip(target.parameters(), net.parameters()):
                    pt.lerp_(po, 0.01)
    ref = Stacked(1, [n_in, 64, 64, 4], activation, "cpu", requires_grad=False)
    ref.load(0, net.state_dict())
    assert np.abs(ref.flat.numpy() - start.flat.numpy()).max() > 1e-3
    np.testing.assert_allclose(w, ref.flat.numpy(), atol=5e-7, rtol=0)


def _leaves(result):
    nets, steps, replays = result
    return [t for net in nets for t in net.values()] + [torch.from_numpy(steps)] + list(replays)


def test_a_network_does_not_depend_on_its_batch_and_a_seed_repeats():
    game = maze_game("tunnel_to_goal")
    cfg = MLPConfig()
    both = cd.prelearn_compiled(game, 1.0, 0.8, cfg, [3, 4], 60)
    alone = cd.prelearn_compiled(game, 1.0, 0.8, cfg, [4], 60)
    again = cd.prelearn_compiled(game, 1.0, 0.8, cfg, [4], 60)
    for a, b, c in zip(_leaves(both[1]), _leaves(alone[0]), _leaves(again[0])):
        assert torch.equal(torch.as_tensor(a), torch.as_tensor(b)) and torch.equal(torch.as_tensor(b), torch.as_tensor(c))
    assert not all(torch.equal(torch.as_tensor(a), torch.as_tensor(b)) for a, b in zip(_leaves(both[0]), _leaves(both[1])))


def _greedy_failures(game, nets) -> int:
    q = np.zeros((game.n_agents, game.n_states, 4), np.float32)
    for k, state in enumerate(nets):
        net = Stacked(1, [game.n_states, 64, 64, 4], "relu", "cpu", requires_grad=False)
        net.load(0, state)
        q[k] = net.forward(net.onehot_first([torch.arange(game.n_states)[None]]))[0].numpy()
    return greedy_route_failures(game, q)


def test_learns_every_route_of_tunnel_to_goal():
    # measured: 0 failures for seeds 0-4 after 1,000 episodes, with this engine and with the torch one
    game = maze_game("tunnel_to_goal")
    nets = prelearned_nets(game, Params(prelearn=Prelearn(episodes=1000)), MLPConfig(), 0)
    assert nets.steps.shape == (2, 1000)
    assert nets.steps[:, -200:].mean() < nets.steps[:, :200].mean()
    assert _greedy_failures(game, nets.nets) == 0
    assert [int(r[:, 0].unique().item()) for r in nets.replay] == [0, 1]
    assert all(len(r) == 50_000 for r in nets.replay)


def test_pursuit_prelearns_one_agent_and_copies_it():
    game = pursuit_game(3)
    nets = prelearned_nets(game, Params(prelearn=Prelearn(episodes=30)), MLPConfig(), 0)
    assert len(nets.nets) == game.n_agents and nets.steps.shape == (game.n_agents, 30)
    for k in range(1, game.n_agents):
        assert all(torch.equal(nets.nets[0][name], nets.nets[k][name]) for name in nets.nets[0])
        assert np.array_equal(nets.steps[0], nets.steps[k])
        assert int(nets.replay[k][:, 0].unique().item()) == k


def test_engine_setting_and_cache_keys():
    with pytest.raises(ValueError, match="^backend.prelearn_engine must be one of compiled, torch, got 'numba'$"):
        MLPConfig(prelearn_engine="numba")
    torch_fields = dict(MLPConfig(prelearn_engine="torch").prelearning_fields())
    assert "prelearn_engine" not in torch_fields  # the torch engine keeps the cache keys it had
    assert dict(MLPConfig().prelearning_fields())["prelearn_engine"] == "compiled"
    game = maze_game("tunnel_to_goal")
    serial = prelearned_nets(game, Params(prelearn=Prelearn(episodes=3)), MLPConfig(prelearn_engine="torch"), 0)
    assert serial.steps.shape == (2, 3)
