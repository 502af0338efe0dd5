"""``backend.engine=compiled`` (deepcq.neural.compiled_cq): the torch training step's arithmetic to float
rounding, trials independent of their batch bit for bit, mid-trial resume, and one-line refusals."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
import torch

from deepcq.envs.game import maze_game
from deepcq.methods import get_method
from deepcq.neural import MLPConfig, build_batch, prelearned_nets
from deepcq.params import Params, Prelearn
from deepcq.runs import run as runmod
from deepcq.runs.rundir import config_digest, result_settings
from deepcq.tabular.learner import prelearn
from test_checkpoints import ROOT, assert_resumes_mid_batch, config

torch.set_num_threads(1)
FAST = dict(prelearn_episodes=20, warmup=32, batch_size=32)
BIG = 10**6


@pytest.fixture(scope="module")
def short():
    game = maze_game("tunnel_to_goal", max_steps=150)
    params = Params(prelearn=Prelearn(episodes=200))
    return game, params, prelearn(game, params.prelearn, 0)


def _open_pairs(learner, b: int) -> None:
    """A fixed quarter of every agent's pairs opened by hand in trial ``b`` (as the detector would), so
    that the augmented networks have transitions to train on from the first episodes."""
    S = learner.S
    for k in range(learner.n):
        for sk in range(S):
            for sl in range(S):
                if (7 * sk + 3 * sl + k) % 4 == 0:
                    learner.open_pair(k, sk, sl, b)


def _records(B: int, n: int):
    return (np.zeros((B, BIG), np.int64), np.zeros((B, BIG), np.bool_), np.zeros((B, BIG), np.int64),
            np.zeros((B, BIG, n)), np.zeros((B, BIG, n), np.int64))


#: the default suite keeps the two that between them take every branch (hard tables without wU, soft
#: target networks with wU); the other two behind ``slow``
SLOW = pytest.mark.slow


@pytest.mark.parametrize("name,target", [("gpcq", "hard"), pytest.param("gpcqwu", "hard", marks=SLOW),
                                         pytest.param("gpcq", "soft", marks=SLOW), ("gpcqwu", "soft")])
def test_the_engines_train_the_same_networks_to_float_rounding(name, target, short):
    """From the same state and minibatches, six compiled steps (hard targets copied every two) give
    the torch engine's networks, offsets and target tables to float rounding, while the steps moved
    them by some 5e-3."""
    game, params, pre = short
    cfg = MLPConfig(**FAST, target_update=target, target_period=2)
    nets = prelearned_nets(game, params, cfg, 0, pre)
    method = get_method(name)
    learners = [build_batch(game, method, params, [3, 4], c, [pre], [nets])[0]
                for c in (cfg, dataclasses.replace(cfg, engine="compiled"))]
    start = {"trunk": learners[0].h_t.copy(), "q": learners[0].h_q.copy()}
    for L in learners:
        for b in range(2):
            _open_pairs(L, b)
        out = _records(2, game.n_agents)
        for _ in range(150):
            L.act(BIG, out)
    torch_l, comp = learners
    assert type(comp).__name__ == "CompiledCQ" and (torch_l.rep_aug_n >= cfg.batch_size).all()
    assert np.array_equal(torch_l.rep_aug, comp.rep_aug)
    for _ in range(6):
        for L in learners:
            L.train_step()
    wu = method.update_unaugmented
    pairs = {"trunk": (torch_l.h_t, comp.h_t), "trunk target": (torch_l.h_tt, comp.h_tt),
             "offsets": (torch_l.h_off, comp.h_off), "target offsets": (torch_l.h_off_tgt, comp.h_off_tgt),
             "Q_aug target table": (torch_l.h_aug_tgt, comp.h_aug_tgt), "Q_k": (torch_l.h_q, comp.h_q),
             "Q_k target table": (torch_l.q_tgt_tab.numpy(), comp.q_tgt_tab.numpy())}
    if wu:
        pairs["Q_k target"] = (torch_l.q_tgt.flat.numpy(), comp.h_qt)
    for what, (a, c) in pairs.items():
        np.testing.assert_allclose(c, a, rtol=1e-4, atol=1e-4 * max(np.abs(a).max(), 1e-3), err_msg=what)
    assert np.abs(comp.h_t - start["trunk"]).max() > 1e-3 and np.abs(comp.h_off).max() > 1e-3
    assert (np.abs(comp.h_q - start["q"]).max() > 1e-4) == wu  # Q_k trains under wU only


@pytest.mark.parametrize("name,target", [pytest.param("gpcq", "hard", marks=SLOW), ("gpcqwu", "hard"),
                                         pytest.param("gpcqwu", "soft", marks=SLOW)])
def test_a_trial_does_not_depend_on_its_batch(name, target, short):
    """Under the compiled engine each trial of a batch of three (pairs opened by hand, trials dropped
    as they finish) ends with the records and tables it has when trained alone, bit for bit."""
    game, params, pre = short
    cfg = MLPConfig(**FAST, target_update=target, target_period=5, engine="compiled")
    nets = prelearned_nets(game, params, cfg, 0, pre)
    method = get_method(name)

    def run(seeds):
        learner, _ = build_batch(game, method, params, seeds, cfg, [pre], [nets])
        for b in range(len(seeds)):
            _open_pairs(learner, b)
        return {seeds[i]: r for i, r in learner.train(25)}

    together = run([4, 5, 6])
    leaves = torch.utils._pytree.tree_leaves
    for seed in (4, 5, 6):
        alone = run([seed])[seed]
        for f in ("steps", "truncated", "collisions", "returns", "augmented"):
            assert np.array_equal(getattr(together[seed], f), getattr(alone, f)), (seed, f)
        assert together[seed].tables.keys() == alone.tables.keys()
        for key in alone.tables:
            for x, y in zip(leaves(together[seed].tables[key]), leaves(alone.tables[key])):
                assert torch.equal(x, y), (seed, key)
    assert not all(torch.equal(x, y) for x, y in zip(leaves(together[4].tables), leaves(together[5].tables)))


def test_a_compiled_run_interrupted_mid_batch_resumes_to_the_uninterrupted_files(tmp_path, monkeypatch):
    """Mid-trial resume restores the engine's Adam moments with the networks: the files are the
    uninterrupted run's, bit for bit."""
    cfg = config("backend=mlp", "env=tunnel_to_goal", "experiment=quick", "prelearn.episodes=60", "max_steps=60",
                 "backend.hidden=[16]", "backend.batch_size=16", "backend.buffer_size=256", "backend.warmup=16",
                 "progress=false", "method=gpcqwu", "trials=2", "episodes=8", "backend.engine=compiled",
                 f"cache_dir={tmp_path / 'cache'}")
    assert_resumes_mid_batch(cfg, tmp_path, monkeypatch)


def test_engine_torch_keeps_the_digests_and_keys_of_earlier_runs():
    torch_cfg, compiled = config("backend=mlp", "backend.engine=torch"), config("backend=mlp", "backend.engine=compiled")
    assert "backend.engine" not in result_settings(torch_cfg)
    assert result_settings(compiled)["backend.engine"] == "compiled"
    assert config_digest(torch_cfg) != config_digest(compiled)
    assert MLPConfig().prelearning_fields() == MLPConfig(engine="compiled").prelearning_fields()


@pytest.mark.parametrize("overrides,engine", [(["method=gpcq"], "compiled"), (["method=gpcqwu"], "compiled"),
                                              (["method=independent"], "compiled"), (["method=jsaq"], "compiled"),
                                              (["method=qmix"], "torch"), (["method=iql"], "torch"),
                                              (["method=gpcq", "backend.features=coords"], "torch"),
                                              (["method=gpcq", "backend.engine=torch"], "torch")])
def test_the_engine_not_typed_is_compiled_where_it_covers_the_run(overrides, engine):
    """The default engine: compiled for the CQ family and the baselines with one-hot features, torch
    for what it does not train; a typed engine wins; the default and the typed value share a digest."""
    cfg = config("backend=mlp", *overrides)
    assert cfg["backend"]["engine"] == engine
    assert config_digest(cfg) == config_digest(config("backend=mlp", *overrides, f"backend.engine={engine}"))
    runmod.check_config(cfg)


@pytest.mark.parametrize("kw,words", [(dict(engine="fast"), ("backend.engine", "torch, compiled")),
                                      (dict(engine="compiled", features="coords"), ("features=coords", "onehot"))])
def test_settings_the_engine_does_not_cover_are_one_line(kw, words):
    with pytest.raises(ValueError) as e:
        MLPConfig(**kw)
    assert "\n" not in str(e.value) and all(w in str(e.value) for w in words), str(e.value)


@pytest.mark.slow  # a subprocess (2 s); the one-line rule of train.py is pinned in test_cli.py, the message above
def test_train_py_refuses_an_unknown_engine_in_one_line(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, str(ROOT / "train.py"), "backend=mlp", "backend.engine=fast",
                           f"hydra.run.dir={run_dir}"], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "backend.engine" in lines[0] and "torch, compiled" in lines[0], proc.stderr
    assert not run_dir.exists()


def test_the_row_shortcuts_give_the_whole_computation_bit_for_bit():
    """The first layer's squared norm read on the minibatch's rows only is the whole sum's bits (the
    zero rows left out), and the distinct inputs come in order of first appearance with each sample's row."""
    from deepcq.neural.compiled_cq import _distinct, _sum_squares, _sum_squares_rows

    rng = np.random.default_rng(3)
    rows = rng.random(86) < 0.2
    x = (rng.standard_normal((86, 64)) * rows[:, None]).astype(np.float32).ravel()
    assert _sum_squares_rows(x, rows, 64) == _sum_squares(x)
    assert _sum_squares_rows(x[:86 * 60], rows, 60) == _sum_squares(x[:86 * 60])  # width not a multiple of 8
    pairs = np.array([[3, 0], [1, 4], [3, 0], [2, 0], [1, 4]])  # the trunk's (s_k, s_l) of five samples
    distinct, where = np.empty_like(pairs), np.empty(5, np.int64)
    U = _distinct(pairs, distinct, where)
    assert U == 3 and distinct[:3, 0].tolist() == [3, 1, 2] and distinct[:3, 1].tolist() == [0, 4, 0]
    assert where.tolist() == [0, 1, 0, 2, 1]
