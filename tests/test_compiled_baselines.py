"""``backend.engine=compiled`` for the baselines (deepcq.neural.compiled_baselines): the torch training
step's arithmetic to float rounding, trials independent of their batch bit for bit, mid-trial resume,
and the deep family still refused in one line."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from deepcq.envs.game import maze_game, pursuit_game
from deepcq.methods import get_method
from deepcq.neural import MLPConfig, run_baseline_batch
from deepcq.neural.batched_dqn import MODES, BatchedDQN
from deepcq.neural.compiled_baselines import CompiledBaselines, _distinct
from deepcq.params import Params
from deepcq.runs import run as runmod
from test_checkpoints import assert_resumes_mid_batch, config

torch.set_num_threads(1)
FAST = dict(warmup=32, batch_size=32)
BIG = 10**6


def _records(B: int, n: int):
    return (np.zeros((B, BIG), np.int64), np.zeros((B, BIG), np.bool_), np.zeros((B, BIG), np.int64),
            np.zeros((B, BIG, n)), np.zeros((B, BIG, n), np.int64))


@pytest.mark.parametrize("mode,target,loss", [("independent", "hard", "mse"), ("jsq", "soft", "huber"),
                                              ("jsaq", "hard", "mse"), ("jsq", "hard", "mse"),
                                              ("jsaq", "soft", "huber"), ("independent", "soft", "huber")])
def test_the_engines_train_the_same_networks_to_float_rounding(mode, target, loss):
    """From the same replay and minibatches, six compiled steps (hard targets copied every two) give the
    torch engine's networks and targets to float rounding, while the steps moved them by some 6e-3."""
    game = maze_game("tunnel_to_goal", max_steps=150)
    cfg = MLPConfig(**FAST, target_update=target, target_period=2, loss=loss)
    learners = [BatchedDQN(game, MODES[mode], cfg, 0.9, 0.2, [3, 4], "cpu"),
                CompiledBaselines(game, MODES[mode], dataclasses.replace(cfg, engine="compiled"), 0.9, 0.2, [3, 4],
                                  "cpu")]
    start = learners[0].h_w.copy()
    for L in learners:
        out = _records(2, game.n_agents)
        for _ in range(40):
            L.act(BIG, out)
    torch_l, comp = learners
    assert np.array_equal(torch_l.rep, comp.rep)
    for _ in range(6):
        for L in learners:
            L.train_step()
    assert comp.valid.all()
    for what, a, c in (("networks", torch_l.h_w, comp.h_w), ("targets", torch_l.tgt.flat.numpy(), comp.h_tgt)):
        np.testing.assert_allclose(c, a, rtol=1e-4, atol=1e-4 * np.abs(a).max(), err_msg=what)
    assert np.abs(comp.h_w - start).max() > 1e-3
    assert torch_l.sync.steps == comp.sync.steps == 6


@pytest.mark.parametrize("name,env", [("independent", "maze"), ("jsaq", "pursuit"), ("jsq", "maze")])
def test_a_trial_does_not_depend_on_its_batch(name, env):
    """Under the compiled engine each trial of a batch of three (trials dropped as they finish) ends
    with the records and networks it has when trained alone, bit for bit."""
    game = pursuit_game(3, max_steps=150) if env == "pursuit" else maze_game("tunnel_to_goal", max_steps=150)
    method = get_method(name)
    cfg = MLPConfig(**FAST, engine="compiled")
    run = lambda seeds: dict(run_baseline_batch(game, method, Params(), seeds, cfg, episodes=15))
    together = run([4, 5, 6])
    leaves = torch.utils._pytree.tree_leaves
    for b, seed in enumerate((4, 5, 6)):
        alone = run([seed])[0]
        for f in ("steps", "truncated", "collisions", "returns"):
            assert np.array_equal(getattr(together[b], f), getattr(alone, f)), (seed, f)
        for key in alone.tables:
            for x, y in zip(leaves(together[b].tables[key]), leaves(alone.tables[key])):
                assert torch.equal(x, y), (seed, key)
    assert not all(torch.equal(x, y) for x, y in zip(leaves(together[0].tables), leaves(together[1].tables)))


def test_a_compiled_baseline_interrupted_mid_batch_resumes_to_the_uninterrupted_files(tmp_path, monkeypatch):
    """Mid-trial resume restores the engine's Adam moments with the networks: the files are the
    uninterrupted run's, bit for bit."""
    cfg = config("backend=mlp", "env=tunnel_to_goal", "experiment=quick", "max_steps=60", "backend.hidden=[16]",
                 "backend.batch_size=16", "backend.buffer_size=256", "backend.warmup=16", "progress=false",
                 "method=jsq", "trials=2", "episodes=8", "backend.engine=compiled", f"cache_dir={tmp_path / 'cache'}")
    assert_resumes_mid_batch(cfg, tmp_path, monkeypatch)


def test_the_deep_family_under_the_compiled_engine_is_refused_before_anything_is_written():
    with pytest.raises(runmod.ConfigError, match="not method qmix; allowed with it: the CQ family, independent"):
        runmod.check_config(config("backend=mlp", "method=qmix", "backend.engine=compiled"))


def test_distinct_inputs_come_in_order_of_first_appearance():
    states = np.array([[3, 0], [1, 4], [3, 0], [2, 0], [1, 4], [3, 1]])
    distinct, where = np.empty_like(states), np.empty(6, np.int64)
    U = _distinct(states, distinct, where)
    assert U == 4 and distinct[:U].tolist() == [[3, 0], [1, 4], [2, 0], [3, 1]]
    assert where.tolist() == [0, 1, 0, 2, 1, 3]
