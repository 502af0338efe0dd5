"""The POGEMA bridge (deepcq/neural/pogema_bridge.py).  pogema 1.4.0's pins cannot share this project's
environment, so POGEMA runs in an interpreter of its own (``make pogema``: ``.venv-pogema``); the
tests that need it skip where none is found.  The bad-input lines are tested without it."""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np
import pytest

from deepcq.envs import mapf
from deepcq.neural import pogema_bridge as pb
from deepcq.envs.layout import MOVES

HAND_MAP = """
.......
.##.#..
...#...
.#...#.
.......
"""
# (row, col) of the map without POGEMA's padding
STARTS = [(0, 0), (4, 6), (2, 4)]
GOALS = [(4, 2), (0, 6), (2, 1)]


@pytest.fixture(scope="module")
def proc():
    try:
        python = pb.find_python()
    except pb.BridgeError as exc:
        pytest.skip(str(exc))
    with pb.PogemaProcess(python) as p:
        yield p


def _reset(proc, **extra):
    cfg = dict(pb.BENCHMARK_ENV, map=HAND_MAP.strip(), num_agents=len(STARTS), agents_xy=[list(s) for s in STARTS],
               targets_xy=[list(g) for g in GOALS], max_episode_steps=32, **extra)
    return proc.request({"cmd": "reset", "config": cfg})


def _project_view(st, m, r):
    """mapf.observe's channels (and transfer's distance) for POGEMA's state, positions unpadded."""
    from deepcq.neural import transfer

    xy = np.asarray(st["xy"]) - r
    txy = np.asarray(st["target_xy"]) - r
    pos = m.game.cell_index[xy[:, 0], xy[:, 1]]
    goals = m.game.cell_index[txy[:, 0], txy[:, 1]]
    obs = mapf.observe(m, pos, goals, r)
    bank = transfer.MapBank([m], r)
    dist = bank.features(np.zeros(len(pos), dtype=np.int64), pos, goals, ("distance",))[:, 0]
    return obs, dist


def test_the_channels_built_from_pogema_equal_mapf_observe(proc):
    r = pb.BENCHMARK_ENV["obs_radius"]
    m = mapf.map_from_grid(HAND_MAP)
    st = _reset(proc)
    dist = pb.goal_distances(np.asarray(st["global_obstacles"]), st["target_xy"])
    names = ("obstacles", "agents", "goal", "cost_to_go", "distance")
    for step in range(4):
        ours = pb.features(st, dist, names, r)
        want, want_dist = _project_view(st, m, r)
        for c in range(4):
            np.testing.assert_array_equal(ours[:, c], want[:, c], err_msg=f"{names[c]} at step {step}")
        np.testing.assert_array_equal(ours[:, 4], want_dist)
        st = proc.request({"cmd": "step", "actions": [2, 4, 3]})  # down, right, left


def test_the_project_actions_map_to_pogema_s_by_displacement(proc):
    st = _reset(proc)
    table = pb.action_table(st["moves"])
    assert [st["moves"][i] for i in table] == [list(m) for m in MOVES.tolist()]
    assert sorted(table.tolist()) == [1, 2, 3, 4]  # never stay


class _Shortest:
    """Test policy: the project action whose neighbour is nearest the goal (first on ties)."""

    def reset(self, n, rng):
        pass

    def act(self, x, state, dist, home):
        xy = np.asarray(state["xy"])
        nxt = xy[:, None, :] + MOVES[None, :, :]
        d = dist[np.arange(len(xy))[:, None], nxt[..., 0], nxt[..., 1]]
        return np.argmin(d, axis=1)


class _Left:
    def reset(self, n, rng):
        pass

    def act(self, x, state, dist, home):
        return np.zeros(len(home), dtype=np.int64)  # project action 0: left


def _hand_count(ep, cap):
    arrival = np.asarray(ep["arrival"])
    home = np.asarray(ep["home"])
    cost = np.where(home, arrival, cap)
    return {"CSR": float(home.all()), "ISR": float(home.mean()), "SoC": float(cost.sum()),
            "makespan": float(cost.max())}


@pytest.mark.parametrize("policy,ends_early", [(_Shortest(), True), (_Left(), False)])
def test_an_episode_runs_to_its_end_and_pogema_s_metrics_match_a_hand_count(proc, policy, ends_early):
    env = {"agents_xy": [list(s) for s in STARTS], "targets_xy": [list(g) for g in GOALS]}
    ep = pb.run_episode(proc, HAND_MAP.strip(), len(STARTS), policy, ("obstacles",), max_steps=32, env=env)
    assert (ep["steps"] < 32) == ends_early
    want = _hand_count(ep, 32)
    assert {k: ep["metrics"][k] for k in want} == want
    if ends_early:  # all home at once: POGEMA terminates, and every path was a shortest one (no conflicts here)
        assert ep["metrics"]["CSR"] == 1.0 and ep["metrics"]["SoC"] >= ep["lower_bound"]
    else:
        assert ep["metrics"]["CSR"] == 0.0 and ep["steps"] == 32


def test_summarise_published_takes_the_means_per_algorithm_and_agent_count(tmp_path):
    rows = [{"metrics": {"CSR": c, "ISR": i, "SoC": s, "makespan": mk}, "env_grid_search": {"num_agents": n, "map_name": f"m{j}"}}
            for j, (n, c, i, s, mk) in enumerate([(8, 1.0, 1.0, 100, 20), (8, 0.0, 0.5, 300, 128), (16, 0.0, 0.25, 900, 128)])]
    (tmp_path / "XQL.json").write_text(json.dumps(rows))
    got = pb.summarise_published(tmp_path, agents=(8, 16, 32))
    assert got == {"XQL": {"8": {"maps": 2, "CSR": 0.5, "ISR": 0.75, "SoC": 200.0, "makespan": 74.0},
                           "16": {"maps": 1, "CSR": 0.0, "ISR": 0.25, "SoC": 900.0, "makespan": 128.0}}}
    stored = pb.load_published()
    assert {"IQL", "QMIX", "DCC"} <= set(stored) and stored["IQL"]["8"]["maps"] == 128


# ---------------------------------------------------------------- bad input: one line, no POGEMA needed


def _one_line(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        pb.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def _tiny_qk(tmp_path, size=20):
    """An untrained Q_k checkpoint as python -m deepcq.neural.transfer --save writes it."""
    from deepcq import io as dio
    from deepcq.neural import transfer

    cfg = transfer.TransferConfig(size=size, hidden=8)
    net = transfer.make_net(len(cfg.channels), cfg.radius, cfg.net, cfg.hidden)
    path = tmp_path / f"qk{size}.pt"
    dio.torch_save(path, {"config": {**dataclasses.asdict(cfg), "channels": list(cfg.channels)},
                          "state_dict": net.state_dict()})
    return str(path)


def test_bad_input_is_one_line(capsys, tmp_path):
    err = _one_line(capsys, ["--agents", "7"])
    assert "--agents must be one of the benchmark's counts 8, 16, 24, 32, 48, 64, got '7'" in err
    err = _one_line(capsys, ["--agents", "8", "--maps", "1", "--pogema-python", str(tmp_path / "none" / "python")])
    assert "no interpreter at" in err and "pogema==1.4.0" in err
    err = _one_line(capsys, ["--agents", "8", "--maps", "1", "--pogema-python", sys.executable,
                             "--qk", str(tmp_path / "missing.pt")])
    assert "missing.pt" in err and "is not a file" in err
    err = _one_line(capsys, ["--agents", "8", "16", "--maps", "1", "2", "3"])
    assert "--maps takes one count or one per --agents" in err
    err = _one_line(capsys, ["--maps", "129", "--agents", "8"])
    assert "exceeds the 128 maps" in err
    err = _one_line(capsys, ["--policies", "cq", "--agents", "8", "--maps", "1"])
    assert "need --cq" in err


def test_a_python_without_pogema_is_one_line_naming_the_install(capsys, tmp_path):
    import importlib.util

    if importlib.util.find_spec("pogema") is not None:
        pytest.skip("pogema imports in this interpreter")
    err = _one_line(capsys, ["--agents", "8", "--maps", "1", "--qk", _tiny_qk(tmp_path), "--pogema-python", sys.executable,
                             "--json", str(tmp_path / "out.json")])
    assert "pogema does not import" in err and "make pogema" in err and "pogema==1.4.0" in err
    assert not (tmp_path / "out.json").exists()


def test_the_saved_cq_phase_loads_back_and_with_nothing_open_acts_as_q_k(tmp_path, proc):
    from deepcq.neural import transfer_cq as tcq

    qk = tcq.load_qk(_tiny_qk(tmp_path))
    cq = tcq.TransferCQ(tcq.CQConfig(buffer=128, batch=128), qk)
    path = tmp_path / "cq.pt"
    tcq.save_cq(path, cq)
    back = tcq.load_cq(path, qk)
    assert not back.opened.any()
    st = _reset(proc)
    dist = pb.goal_distances(np.asarray(st["global_obstacles"]), st["target_xy"])
    x = pb.features(st, dist, qk.config.channels, qk.config.radius)
    home = np.zeros(len(STARTS), dtype=bool)
    pol = pb.CQPolicy(back)
    pol.reset(len(STARTS), np.random.default_rng(0))
    np.testing.assert_array_equal(pol.act(x, st, dist, home), pb.QkPolicy(qk).act(x, st, dist, home))
    cq.opened[:] = True  # every signature open, the head trained a little: the loaded copy acts the same
    with __import__("torch").no_grad():
        cq.head.gate[:] = 1.0
    tcq.save_cq(path, cq)
    back = tcq.load_cq(path, qk)
    acts = []
    for c in (cq, back):
        pol = pb.CQPolicy(c)
        pol.reset(len(STARTS), np.random.default_rng(0))
        acts.append(pol.act(x, st, dist, home))
    np.testing.assert_array_equal(acts[0], acts[1])
    with pytest.raises(ValueError, match="is not a CQ phase saved by"):
        tcq.load_cq(_tiny_qk(tmp_path), qk)


def test_transfer_cq_save_writes_the_phase_that_load_cq_reads(tmp_path, capsys):
    from deepcq.neural import transfer_cq as tcq

    ck = _tiny_qk(tmp_path, size=16)
    saved = tmp_path / "cq.pt"
    assert tcq.main(["--qk", ck, "--size", "16", "--maps", "4", "--agents", "3", "--episodes", "2", "--eval-maps", "1",
                     "--eval-agents", "3", "--log-every", "0", "--json", str(tmp_path / "r.json"),
                     "--save", str(saved)]) == 0
    assert f"wrote {saved}" in capsys.readouterr().out
    back = tcq.load_cq(saved, tcq.load_qk(ck))
    assert back.cfg.n_agents == 3 and back.cfg.episodes == 2 and back.info["episodes"] == 2
    assert int(back.opened.sum()) == back.info["opened"]
