"""Prelearning Q_k across maps (deepcq/neural/transfer.py): features, dynamics, determinism, learning, the command."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import HAND_GRID as GRID  # the hand-made 7 x 9 map both mapf-family test files use
from deepcq.envs import mapf
from deepcq.envs.dynamics import joint_step_into
from deepcq.neural import transfer as T

OPEN = """
........
..##....
...#..#.
.#....#.
.#..###.
........
"""

TINY = dict(kind="maze", size=16, maps=6, envs=16, batch=32, buffer=4096, warmup=64, hidden=32, target_every=50)


def _hand():
    return mapf.map_from_grid(GRID, name="hand")


def test_features_equal_observe_and_read_the_window_on_a_hand_made_map():
    m = _hand()
    bank = T.MapBank([m])
    start, goal = m.game.cell((0, 0)), m.game.cell((2, 4))
    f = bank.features([0], [start], [goal], T.DEFAULT_CHANNELS)
    assert T.DEFAULT_CHANNELS == ("obstacles", "goal", "cost_to_go", "distance")
    assert f.shape == (1, 4, 11, 11) and f.dtype == np.float32
    full = mapf.observe(m, np.array([[start]]), np.array([goal]))[:, 0]
    assert np.array_equal(f[:, :3], full[:, [0, 2, 3]])
    assert np.array_equal(bank.features([0], [start], [goal], mapf.CHANNELS), full)
    obst, goal_ch, ctg, dist = f[0]
    r = 5  # the agent at the centre (5, 5) is on (0, 0): row/col 4 is POGEMA's frame, beyond it empty
    assert obst[r, r] == 0 and obst[r + 1, r + 1] == 1 and obst[r - 1, r] == 1 and obst[r - 2, r] == 0
    assert goal_ch.sum() == 1 and goal_ch[r + 2, r + 4] == 1
    d = m.distances[goal]
    assert d[start] == 6
    # right (0, 1) lies one step closer (+1 / (2 r)), down (1, 0) one step farther; an obstacle reads -1
    assert d[m.game.cell((0, 1))] == 5 and d[m.game.cell((1, 0))] == 7
    assert ctg[r, r + 1] == pytest.approx(0.1) and ctg[r + 1, r] == pytest.approx(-0.1)
    assert ctg[r + 1, r + 1] == -1 and ctg[r, r] == 0
    # distance: d / 128 on free cells, 1 on obstacles and outside
    assert dist[r, r] == pytest.approx(6 / 128) and dist[r, r + 1] == pytest.approx(5 / 128)
    assert dist[r + 1, r + 1] == 1 and dist[0, 0] == 1
    far = m.game.cell((6, 8))  # goal outside the window: projected onto its border
    g2 = bank.features([0], [start], [far], ("goal",))[0, 0]
    assert g2[10, 10] == 1 and g2.sum() == 1


def test_bank_features_match_observe_across_maps_of_different_sizes():
    maps = [mapf.make_map("maze", 16, 3), mapf.make_map("random", 20, 1_000_002), _hand()]
    bank = T.MapBank(maps)
    rng = np.random.default_rng(0)
    mid = rng.integers(0, 3, size=40)
    s, g = bank.random_pairs(mid, rng)
    assert np.all(s != g) and np.all(s < bank.n_free[mid]) and np.all(g < bank.n_free[mid])
    f = bank.features(mid, s, g, mapf.CHANNELS)
    for i in range(40):
        assert np.array_equal(f[i], mapf.observe(maps[mid[i]], s[i:i + 1, None], g[i:i + 1, None])[0, 0])


def test_bank_step_is_the_project_dynamics_for_a_lone_agent():
    m = mapf.make_map("maze", 16, 5)
    bank = T.MapBank([m])
    rng = np.random.default_rng(1)
    game = m.game
    goal = np.array([7], dtype=np.int64)
    pos = np.array([0], dtype=np.int64)
    active = np.ones(1, dtype=np.bool_)
    new_pos, reward, collided = np.empty(1, np.int64), np.empty(1), np.zeros(1, np.bool_)
    for a in rng.integers(0, 4, size=300):
        if not active[0]:
            pos[0], active[0] = int(rng.integers(8, m.n_free)), True
        mine = bank.step(np.array([0]), pos.copy(), np.array([a]))[0]
        done = joint_step_into(game.nbr, game.cell_rc, goal, -1, game.rewards, pos, active, np.array([a]), new_pos,
                               reward, collided, np.empty(1, np.int64), np.empty((4, 1), np.bool_))
        assert mine == pos[0]
        assert reward[0] == (0.0 if mine == goal[0] else -1.0) and done == (mine == goal[0])


def test_same_seed_same_network_other_seed_other_network():
    cfg = T.TransferConfig(steps=120, seed=3, **TINY)
    bank = T.bank(cfg.kind, cfg.size, cfg.train_seeds())
    first = T.train(cfg, maps=bank)
    assert first.info["updates"] > 50
    a = first.state_dict()
    b = T.train(cfg, maps=bank).state_dict()
    c = T.train(T.TransferConfig(steps=120, seed=4, **TINY), maps=bank).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_prelearning_lowers_the_loss_and_picks_closer_moves_than_chance():
    m = mapf.map_from_grid(OPEN, name="open")
    bank = T.MapBank([m])
    cfg = T.TransferConfig(steps=800, envs=16, batch=32, hidden=32, target_every=25, lr=3e-3, eps_frac=0.5,
                           buffer=4096, warmup=64, maps=1)
    pre = T.train(cfg, maps=bank)
    assert pre.info["loss_last"] < 0.5 * pre.info["loss_first"], pre.info
    f = m.n_free
    cell, goal = (x.ravel() for x in np.meshgrid(np.arange(f), np.arange(f)))
    keep = cell != goal
    cell, goal = cell[keep], goal[keep]
    z = np.zeros(len(cell), dtype=np.int64)
    d = bank.distance(z, cell, goal)

    def closer(a):
        return (bank.distance(z, bank.step(z, cell, a), goal) < d).mean()

    chance = np.mean([closer(np.full(len(cell), a)) for a in range(T.N_ACTIONS)])
    assert closer(pre.greedy(bank.features(z, cell, goal, cfg.channels))) > chance + 0.05


def test_bad_values_are_one_line_errors(capsys):
    for kwargs, word in ((dict(net="cnn"), "net"), (dict(channels="obstacles,walls"), "walls"), (dict(steps=0), "steps"),
                         (dict(gamma=1.5), "gamma"), (dict(kind="warehouse"), "warehouse"), (dict(size=8), "size"),
                         (dict(batch=64, buffer=32), "batch")):
        with pytest.raises(ValueError, match=word):
            T.TransferConfig(**kwargs)
    for argv, word in ((["--maps", "0"], "--maps"), (["--steps", "x"], "--steps"), (["--channels", "goal,goal"], "twice"),
                       (["--eval-kinds", "warehouse"], "warehouse"), (["--agents", "1"], "--agents")):
        with pytest.raises(SystemExit) as exc:
            T.main(argv + ["--json", "/nonexistent/never.json"])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and word in err, err


def test_training_refuses_held_out_maps():
    cfg = T.TransferConfig(steps=10, **TINY)
    with pytest.raises(ValueError, match="training maps only"):
        T.train(cfg, maps=T.bank(cfg.kind, cfg.size, mapf.map_seeds("held_out", 2)))


def test_command_trains_on_training_maps_and_evaluates_on_disjoint_held_out_maps(tmp_path, capsys):
    out = tmp_path / "t.json"
    assert T.main(["--size", "16", "--maps", "3", "--steps", "40", "--envs", "8", "--batch", "16", "--hidden", "16",
                   "--eval-maps", "2", "--eval-kinds", "maze", "--agents", "2", "--log-every", "0", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "path/shortest" in printed and "planner" in printed and "wall time" in printed
    r = json.loads(out.read_text())
    assert list(tmp_path.iterdir()) == [out]
    train = set(range(r["train_maps"][0], r["train_maps"][1] + 1))
    held = set(range(r["held_out_maps"][0], r["held_out_maps"][1] + 1))
    assert train == set(mapf.map_seeds("train", 3).tolist()) and not train & held
    assert min(held) >= mapf.HELD_OUT_START
    assert [row["split"] for row in r["single"]] == ["train", "held_out", "held_out"]
    assert r["multi"][0]["split"] == "held_out" and 0 <= r["multi"][0]["planner"]["csr"] <= 1
    assert r["command"].startswith("python -m deepcq.neural.transfer --size 16")


def test_help_says_what_it_writes_and_takes(capsys):
    with pytest.raises(SystemExit) as exc:
        T.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "writes" in out and "akes" in out and "--json" in out
