"""CQ coordination keyed on local signatures (deepcq/neural/transfer_cq.py): the signature, the head's
exact copy at opening, a head-on corridor opening a signature that is matched on another map,
determinism, agreement with independent greedy Q_k when nothing is open, the command's errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn

from conftest import HAND_GRID as GRID  # the hand-made 7 x 9 map both mapf-family test files use
from deepcq.envs import mapf
from deepcq.neural import transfer as T
from deepcq.neural import transfer_cq as C

CORRIDOR = """
###########
...........
###########
"""

# another map: a horizontal corridor at another place, with rooms around
OTHER = """
..........
.########.
.#......#.
...####.#.
.#......#.
.########.
..........
"""


HORIZONTAL = 0b11100111  # obstacles above and below, free left and right (bits: row-major, centre left out)


class CostToGo(nn.Module):
    """A hand-made ``Q_k``: each action's value is the cost-to-go channel at the cell it leads to."""

    def forward(self, x):
        r = x.shape[-1] // 2
        ctg = x[:, T.DEFAULT_CHANNELS.index("cost_to_go")]
        return torch.stack([ctg[:, r, r - 1], ctg[:, r + 1, r], ctg[:, r, r + 1], ctg[:, r - 1, r]], dim=1)


def _qk():
    return T.Prelearned(net=CostToGo(), config=T.TransferConfig(), info={})


def _bank(*grids):
    return T.MapBank([mapf.map_from_grid(g, name=f"m{i}") for i, g in enumerate(grids)])


def _cell(m, r, c):
    cell = int(m.game.cell_index[r, c])
    assert cell >= 0, (r, c)
    return cell


def test_signature_carries_across_places_and_maps_and_differs_with_the_offset():
    mb = _bank(CORRIDOR, OTHER)
    pat = C.pattern_ids(mb)
    a, b = mb.maps
    in_a = [mb.offset[0] + _cell(a, 1, c) for c in (2, 5, 8)]  # three places of one corridor
    in_b = [mb.offset[1] + _cell(b, 2, c) for c in (4, 5)]  # places of another map's corridor
    assert set(pat[in_a + in_b]) == {HORIZONTAL}
    rc = np.array([[1, 4], [1, 5], [1, 6], [3, 4]])
    off = C.offset_ids(rc)
    assert C.OFFSETS[off[0, 1]] == (0, 1) and C.OFFSETS[off[1, 0]] == (0, -1) and C.OFFSETS[off[0, 2]] == (0, 2)
    assert off[0, 3] == C.OFFSETS.index((2, 0)) and off[2, 3] == -1 and off[0, 0] == -1  # 4 moves apart: none
    sigs = {C.signature(HORIZONTAL, off[0, j]) for j in (1, 2, 3)}
    assert len(sigs) == 3  # the same place, other offsets: other signatures
    # translated elsewhere (another map, another row): the same offsets
    assert np.array_equal(C.offset_ids(rc + [7, -3]), off)
    assert len(C.OFFSETS) == 12 and C.N_SIGNATURES == 256 * 12


def _head_on(cq, mb, map_id, learn, epsilon=0.0):
    m = mb.maps[map_id]
    row = 1 if map_id == 0 else 2
    cols = (4, 5) if map_id == 0 else (4, 5)
    pl = mapf.Placement(starts=np.array([_cell(m, row, cols[0]), _cell(m, row, cols[1])]),
                        goals=np.array([_cell(m, row, cols[1] + 1), _cell(m, row, cols[0] - 1)]), episode_seed=0)
    return C.run_episode(cq, mb, C.pattern_ids(mb), map_id, pl, np.random.default_rng(0), learn=learn, epsilon=epsilon)


def test_head_on_corridor_opens_its_signature_and_it_is_matched_on_another_map():
    cfg = C.CQConfig(window=3, max_steps=12, epsilon=0.0, warmup=4, batch=4, buffer=64, update_every=1)
    mb = _bank(CORRIDOR, OTHER)
    cq = C.TransferCQ(cfg, _qk())
    res = _head_on(cq, mb, 0, learn=True)
    # pushing into each other every step: -9 against the lone agent's -1; stage 1 full after 3 steps,
    # stage 2's (pattern, action, offset) after 3 more: the pair opens at the 5th step
    expect = {C.signature(HORIZONTAL, C.OFFSETS.index((0, 1))), C.signature(HORIZONTAL, C.OFFSETS.index((0, -1)))}
    assert set(np.flatnonzero(cq.opened)) == expect
    assert set(cq.cause[list(expect)]) == {C.BY_COLLISION}
    assert res["collisions"] >= 2 * 5 and res["matched_steps"] > 0
    # nothing open: pushing into each other until the cap, on one cell each: both stalled, no finished agent near
    alone = _head_on(C.TransferCQ(dataclasses_replace(cfg, max_steps=20), _qk()), mb, 0, learn=False)
    assert alone["stalled"].all() and not alone["by_finished"].any() and alone["collisions"] == 2 * 20
    # the windows must fill first: 4 steps are one too few, 5 open it
    for steps, opens in ((4, False), (5, True)):
        early = C.TransferCQ(dataclasses_replace(cfg, max_steps=steps), _qk())
        _head_on(early, mb, 0, learn=True)
        assert early.opened.any() == opens
    # frozen, on the other map (never trained on): the same meeting is matched from its first step
    frozen = _head_on(cq, mb, 1, learn=False)
    assert frozen["matched_steps"] == frozen["acted_steps"] > 0 and frozen["signatures"] == expect


def dataclasses_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def test_augmented_head_is_exactly_q_k_at_every_opening():
    cfg = C.CQConfig(window=3, max_steps=16, warmup=8, batch=8, buffer=256, update_every=1, seed=3)
    mb = _bank(GRID)
    torch.manual_seed(0)
    qk = T.Prelearned(net=T.make_net(len(T.DEFAULT_CHANNELS), hidden=16), config=T.TransferConfig(), info={})
    cq = C.train(dataclasses_replace(cfg, episodes=0, n_agents=3), qk, mb)
    f = torch.randn(32, C.N_FEATURES)
    q = torch.randn(32, C.N_ACTIONS)
    sig = torch.from_numpy(np.arange(32) * 37 % C.N_SIGNATURES)
    assert torch.equal(cq.head(q, f, sig), q)  # before any learning
    cq = C.train(dataclasses_replace(cfg, episodes=6, n_agents=3), qk, mb)
    opened = np.flatnonzero(cq.opened)
    assert cq.updates > 0 and len(opened) > 0
    moved = cq.head.gate.detach().numpy()[opened]
    assert np.any(moved != 0.0)  # the opened signatures' gates learnt
    fresh = np.setdiff1d(np.arange(C.N_SIGNATURES), opened)[:16]
    for s in fresh:
        cq.open(int(s), C.BY_COLLISION, 99)
    s = torch.from_numpy(np.resize(fresh, 32))
    assert torch.equal(cq.head(q, f, s), q)  # a pair opened after learning: still Q_k exactly
    assert not torch.equal(cq.head(q, f, torch.from_numpy(np.resize(opened, 32))), q)


def test_same_seed_same_learner_and_nothing_open_is_independent_greedy():
    cfg = C.CQConfig(window=3, max_steps=16, warmup=8, batch=8, buffer=256, update_every=1, n_agents=3, episodes=5,
                     seed=1)
    mb = _bank(GRID)
    torch.manual_seed(0)
    qk = T.Prelearned(net=T.make_net(len(T.DEFAULT_CHANNELS), hidden=16), config=T.TransferConfig(), info={})
    a, b = C.train(cfg, qk, mb), C.train(cfg, qk, mb)
    assert np.array_equal(a.opened, b.opened) and a.updates == b.updates > 0
    for k, v in a.head.state_dict().items():
        assert torch.equal(v, b.head.state_dict()[k])
    c = C.train(dataclasses_replace(cfg, seed=2), qk, mb)
    assert not all(torch.equal(v, c.head.state_dict()[k]) for k, v in a.head.state_dict().items())
    # nothing open: the loop is independent greedy Q_k, step for step
    m = mb.maps[0]
    none = C.TransferCQ(cfg, qk)
    for seed in range(4):
        pl = mapf.place(m, 3, seed)
        mine = C.run_episode(none, mb, C.pattern_ids(mb), 0, pl, np.random.default_rng(0), learn=False)
        theirs = T.run_multi(qk, mb, 0, pl, max_steps=16)
        assert np.array_equal(mine["arrival"], theirs["arrival"]) and mine["collisions"] == theirs["collisions"]


def test_bad_input_is_one_line(tmp_path, capsys):
    for kw, word in ((dict(window=1), "window"), (dict(p_th=1.5), "p_th"), (dict(epsilon=-0.1), "epsilon"),
                     (dict(kind="hex"), "kind"), (dict(batch=10, buffer=5), "batch")):
        with pytest.raises(ValueError, match=word) as e:
            C.CQConfig(**kw)
        assert "\n" not in str(e.value) and str(e.value).startswith("transfer_cq:")
    junk = tmp_path / "junk.pt"
    junk.write_text("not a checkpoint")
    for argv, word in ((["--window", "1"], "--window"), (["--qk", str(tmp_path / "none.pt")], "is not a file"),
                       (["--qk", str(junk)], "not a Q_k checkpoint"), (["--p-th", "x"], "--p-th")):
        with pytest.raises(SystemExit) as e:
            C.main(argv + ["--json", str(tmp_path / "x.json")])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert word in err and err.count("\n") == 1
    assert not (tmp_path / "x.json").exists()


def test_command_writes_only_its_json(tmp_path, capsys):
    torch.manual_seed(0)
    cfg = T.TransferConfig(size=16, maps=4, hidden=8)
    net = T.make_net(len(cfg.channels), cfg.radius, cfg.net, cfg.hidden)
    ck = tmp_path / "qk.pt"
    torch.save({"config": {**__import__("dataclasses").asdict(cfg), "channels": list(cfg.channels)},
                "state_dict": net.state_dict()}, ck)
    out = tmp_path / "o" / "r.json"
    assert C.main(["--qk", str(ck), "--size", "16", "--maps", "4", "--agents", "3", "--episodes", "2",
                   "--eval-maps", "2", "--eval-agents", "3", "--log-every", "0", "--json", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["qk.pt", "r.json"]
    res = json.loads(out.read_text())
    assert res["eval"][0]["n_agents"] == 3 and {"cq", "independent", "planner"} <= set(res["eval"][0])
    assert "CSR" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:  # a Q_k of another size
        C.main(["--qk", str(ck), "--json", str(tmp_path / "y.json")])
    assert e.value.code == 2 and "16x16" in capsys.readouterr().err
