"""IQL, VDN and QMIX on the mapf family (deepcq/neural/transfer_deep.py): the observation against
mapf.observe, one network shared by all agents, the team target on the summed reward, QMIX's
monotonic mixer, the exact copy of Q_k with --init-qk, determinism, the command's output and errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import HAND_GRID as GRID
from deepcq import io as dio
from deepcq.envs import mapf
from deepcq.neural import transfer as T
from deepcq.neural import transfer_deep as D

TINY = dict(frames=150, n_agents=3, envs=2, batch=4, warmup=8, target_every=5)


@pytest.fixture(scope="module")
def bank():
    return T.MapBank([mapf.map_from_grid(GRID, name="hand")])


def _joint(m, rows, n, seed):
    rng = np.random.default_rng(seed)
    pos = np.stack([rng.choice(m.n_free, n, replace=False) for _ in range(rows)])
    goals = np.stack([rng.choice(m.n_free, n, replace=False) for _ in range(rows)])
    return pos, goals


def test_observation_is_mapf_observe_with_the_agents_channel(bank):
    m = bank.maps[0]
    pos, goals = _joint(m, 6, 5, 1)
    x = D.observe(bank, np.zeros(6, dtype=np.int64), pos, goals, bank.radius)
    ref = mapf.observe(m, pos, goals, bank.radius)  # obstacles, agents, goal, cost_to_go
    for name, k in (("obstacles", 0), ("agents", 1), ("goal", 2), ("cost_to_go", 3)):
        assert np.array_equal(x[:, :, D.CHANNELS.index(name)], ref[:, :, k]), name


@pytest.mark.parametrize("method", ["iql", "qmix"])
def test_same_seed_same_network(bank, method):
    a = D.train(D.DeepConfig(method=method, **TINY), maps=bank)
    b = D.train(D.DeepConfig(method=method, **TINY), maps=bank)
    assert a.info["updates"] > 10 and a.info["frames"] >= TINY["frames"]
    sa, sb = a.policy.state_dict(), b.policy.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    torch.manual_seed(0)  # the network train starts from (seed 0)
    start = T.make_net(len(D.CHANNELS), bank.radius, "mlp", 128).state_dict()
    assert not any(torch.equal(sa[k], start[k]) for k in sa)  # every layer learnt
    if method == "qmix":
        ma, mb = a.mixer.state_dict(), b.mixer.state_dict()
        assert all(torch.equal(ma[k], mb[k]) for k in ma)


def test_one_network_shared_by_every_agent(bank):
    tr = D.train(D.DeepConfig(method="vdn", **TINY), maps=bank)
    one = T.make_net(len(D.CHANNELS), bank.radius, "mlp", 128)
    count = sum(p.numel() for p in tr.policy.net.parameters())
    assert count == sum(p.numel() for p in one.parameters()) and tr.mixer is None  # one parameter set, nothing per agent
    pos, goals = _joint(bank.maps[0], 1, 4, 2)
    perm = np.array([2, 0, 3, 1])
    with torch.no_grad():
        q = [tr.policy.net(torch.from_numpy(D.observe(bank, [0], p, g, bank.radius)[0])) for p, g in
             ((pos, goals), (pos[:, perm], goals[:, perm]))]
    assert torch.allclose(q[0][perm], q[1])  # relabelling the agents relabels their values: no agent id anywhere


def test_team_target_sums_the_agents_rewards():
    r = np.array([[[-1.0, -10.0, 0.0], [-1.0, -1.0, 0.0]]], dtype=np.float32)  # [B=1, N=2, n=3]
    disc = np.array([1.0, 0.9], dtype=np.float32)
    assert D.team_return(r, np.ones((1, 2), bool), disc)[0] == pytest.approx(-11.0 + 0.9 * -2.0)
    assert D.team_return(r, np.array([[True, False]]), disc)[0] == pytest.approx(-11.0)  # the episode ended after step 1
    q_next = torch.tensor([[1.0, 2.0, 4.0]])
    loss, y = D.team_loss(torch.zeros(1, 3), q_next, torch.ones(1, 3), torch.tensor([[1.0, 1.0, 0.0]]),
                          torch.tensor([-12.8]), torch.tensor([0.81]))
    assert y.item() == pytest.approx(-12.8 + 0.81 * 3.0)  # VDN: the sum of the playing agents' values


def test_qmix_mixer_is_monotonic():
    torch.manual_seed(0)
    mixer = D.QMixer(4, 24, 8)
    with torch.no_grad():
        for p in mixer.parameters():
            p.uniform_(-2.0, -0.1)  # negative hypernetwork weights: the mixing weights are their absolute values
    q = torch.randn(64, 4, requires_grad=True)
    s = torch.randn(64, 24)
    mixer(q, s).sum().backward()
    assert (q.grad >= 0).all() and (q.grad > 0).any()
    w1 = mixer.w1(s).abs()
    assert (w1 >= 0).all()
    _, y = D.team_loss(q.detach(), q.detach(), torch.ones(64, 4), torch.ones(64, 4), torch.zeros(64), torch.ones(64),
                       mixer, s, s, mixer)
    assert torch.allclose(y, mixer(q.detach(), s))


def test_init_qk_is_q_k_exactly(bank, tmp_path):
    torch.manual_seed(3)
    qk_net = T.make_net(len(T.DEFAULT_CHANNELS), bank.radius, "mlp", 128)
    path = tmp_path / "qk.pt"
    cfg = T.TransferConfig()
    dio.torch_save(str(path), {"config": {**cfg.__dict__, "channels": list(cfg.channels)}, "state_dict": qk_net.state_dict()})
    net = D.agent_net(D.DeepConfig(init_qk=str(path)))
    pos, goals = _joint(bank.maps[0], 3, 4, 4)
    x = torch.from_numpy(D.observe(bank, np.zeros(3, dtype=np.int64), pos, goals, bank.radius).reshape(12, len(D.CHANNELS), 11, 11))
    with torch.no_grad():
        assert torch.equal(net(x), qk_net(x[:, :len(T.DEFAULT_CHANNELS)]))


def test_epsilon_policy_is_greedy_at_zero_and_seeded(bank):
    pre = T.Prelearned(net=T.make_net(len(D.CHANNELS), bank.radius, "mlp", 128), config=T.TransferConfig(channels=D.CHANNELS), info={})
    pos, goals = _joint(bank.maps[0], 40, 4, 5)
    x = D.observe(bank, np.zeros(40, dtype=np.int64), pos, goals, bank.radius).reshape(160, len(D.CHANNELS), 11, 11)
    assert np.array_equal(D.EpsilonPolicy(pre, 0.0, 0).greedy(x), pre.greedy(x))
    a, b = D.EpsilonPolicy(pre, 1.0, 0).greedy(x), D.EpsilonPolicy(pre, 1.0, 0).greedy(x)
    assert np.array_equal(a, b) and len(np.unique(a)) == T.N_ACTIONS and not np.array_equal(a, pre.greedy(x))


def test_command_writes_only_its_json(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert D.main(["--method", "vdn", "--frames", "200", "--maps", "2", "--agents", "2", "--envs", "2",
                   "--eval-maps", "2", "--log-every", "0", "--json", "out/deep.json"]) == 0
    files = [p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file()]
    assert files == ["out/deep.json"]
    rec = json.loads((tmp_path / "out/deep.json").read_text())
    assert rec["config"]["method"] == "vdn" and rec["train"]["frames"] >= 200 and rec["eval"]["maps"] == 2
    assert set(rec["eval"]["net"]) >= {"csr", "agent_success", "soc_ratio", "collisions"}
    assert rec["eval_epsilon"]["epsilon"] == 0.05 and rec["eval_epsilon"]["maps"] == 2
    assert "wrote out/deep.json" in capsys.readouterr().out


@pytest.mark.parametrize("argv, words", [
    (["--method", "qplex"], ["--method", "qplex", "'iql', 'vdn', 'qmix'"]),
    (["--frames", "0"], ["--frames", ">= 1"]),
    (["--init-qk", "no/such.pt"], ["--init-qk", "no/such.pt", "not a file"]),
])
def test_bad_input_is_one_line(argv, words, capsys):
    with pytest.raises(SystemExit) as exit_info:
        D.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and len(err) == 1, err
    assert all(w in err[0] for w in words), err[0]
