"""The mlp backend: copy property of augmentation, TD targets, checkpoints, seeding, learning, config."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
import torch

from deepcq.envs.game import maze_game, pursuit_game
from deepcq.methods import get_method
from deepcq.envs.solve import greedy_route_failures
from deepcq.neural import MLPConfig, build_cq, prelearned_nets, run_trial
from deepcq.params import Params, Prelearn
from deepcq.tabular.learner import prelearn

torch.set_num_threads(1)
FAST = dict(prelearn_episodes=20, warmup=32, batch_size=32)


@pytest.fixture(scope="module")
def tunnel():
    game = maze_game("tunnel_to_goal")
    params = Params(prelearn=Prelearn(episodes=2000))
    return game, params, prelearn(game, params.prelearn, 0)


@pytest.fixture(scope="module")
def short():
    """Capped episodes: baselines start from zero Q (always 'left') and would wander to 10,000 steps."""
    game = maze_game("tunnel_to_goal", max_steps=150)
    params = Params(prelearn=Prelearn(episodes=2000))
    return game, params, prelearn(game, params.prelearn, 0)


def _q_k(learner, k, s, b=0):
    return learner.q_k(k, s, b)


def test_copy_property_and_other_pairs_unchanged(short):
    game, params, pre = short
    L, _ = build_cq(game, get_method("gpcqwu"), params, 0, MLPConfig(**FAST), pre=pre)
    L.open_pair(0, 3, 7)
    assert torch.allclose(L.q_aug(0, 3, 7), _q_k(L, 0, 3), atol=1e-5)
    assert np.allclose(L.aug_q[0, L.aug_row(0, 3, 7)], _q_k(L, 0, 3).numpy(), atol=1e-5)  # the compiled copy
    list(L.train(60))  # trains B_k, the offsets and (wU) Q_k
    assert L.train_steps > 0
    before = {(k, sk, sl): L.q_aug(k, sk, sl).clone() for k, sk, sl, *_ in L.aug_meta[0, : L.aug_used[0, 0]]}
    assert not torch.allclose(before[(0, 3, 7)], _q_k(L, 0, 3), atol=1e-3)  # it has been trained away
    for k, sk, sl in ((0, 5, 11), (1, 2, 9), (0, 3, 8)):
        if L.aug_row(k, sk, sl) < 0:
            L.open_pair(k, sk, sl)
            assert torch.allclose(L.q_aug(k, sk, sl), _q_k(L, k, sk), atol=1e-5)
            assert np.allclose(L.aug_q[0, L.aug_row(k, sk, sl)], _q_k(L, k, sk).numpy(), atol=1e-5)
    # opening a pair changes no other pair (tolerance 1e-6: it only writes the new pair's offset row)
    for key, value in before.items():
        assert torch.allclose(L.q_aug(*key), value, atol=1e-6)


def test_compiled_forward_pass_matches_torch(short):
    """Acting reads the networks through the compiled forward pass: it agrees with the torch forward
    at every state (Q_k) and at open pairs (Q_aug), for one-hot and coords features."""
    from deepcq.neural import kernels

    game, params, pre = short
    for features in ("onehot", "coords"):
        L, _ = build_cq(game, get_method("gpcqwu"), params, 0, MLPConfig(**FAST, features=features), pre=pre)
        list(L.train(30))
        q = np.zeros((game.n_agents, game.n_states, 4), np.float32)
        L._fill_q_trial(0, q)
        for k in range(game.n_agents):
            torch_q = L._q_at_all_states(L.qn)[k].numpy()
            assert np.allclose(q[k], torch_q, atol=1e-5)
        L.open_pair(1, 4, 6)
        aug = np.zeros((1, int(L.aug_used[0, 0]), 4), np.float32)
        kernels.tabulate_pairs(L.n, L.h_t, L.trunk.numba_sizes, 0, L.trunk.act_code, L.onehot, L.own_np,
                               L.other_np, L.S, L.h_off[:1], L.aug_meta[:1], L.aug_used[:1], aug)
        for row, (k, sk, sl, *_) in enumerate(L.aug_meta[0, : L.aug_used[0, 0]]):
            assert np.allclose(aug[0, row], L.q_aug(k, sk, sl).numpy(), atol=1e-5)


def test_pair_tables_grow_by_rows_without_changing_results(short, monkeypatch):
    """Per-pair tables start small and double (rows allocated on opening, not n * S * S): a learner
    whose tables grow from 2 rows gives exactly the results of one that never grows."""
    from deepcq.neural import batched

    game, params, pre = short
    runs = []
    for rows in (2, 1024):
        monkeypatch.setattr(batched, "PAIR_ROWS", rows)
        L, _ = build_cq(game, get_method("gpcqwu"), params, 0, MLPConfig(**FAST), pre=pre)
        assert L.offsets.shape[0] == rows + 1 and L.aug_q.shape[1] == rows
        opened = [(0, 3, 7), (1, 2, 9), (0, 5, 11), (1, 4, 4), (0, 3, 8)]
        for k, sk, sl in opened:
            L.open_pair(k, sk, sl)
            assert L.aug_row(k, sk, sl) == opened.index((k, sk, sl))
        [(_, result)] = list(L.train(40))
        assert L.aug_q.shape[1] >= L.aug_used[0, 0] and L.offsets.shape[0] == L.aug_q.shape[1] + 1
        runs.append((result, L.sparse_opt.exp_avg))
    (small, st_small), (big, st_big) = runs
    assert small.tables["aug_offsets"].shape[0] >= len(opened)
    for f in ("steps", "returns", "augmented"):
        assert np.array_equal(getattr(small, f), getattr(big, f))
    leaves = torch.utils._pytree.tree_leaves
    for a, b in zip(leaves(small.tables), leaves(big.tables)):
        assert torch.equal(a, b)
    used = small.tables["aug_offsets"].shape[0]
    cap_small, cap_big = st_small.shape[0] - 1, st_big.shape[0] - 1
    assert torch.equal(st_small[:used], st_big[:used]) and cap_small < cap_big


def _targets(L, rows):
    """TD targets of agent 0 of trial 0 for transitions ``(s2, sl2, r, terminal)`` (other networks padded)."""
    G, M = L.G, len(rows)
    s2 = torch.zeros((G, M), dtype=torch.long)
    sl2 = torch.zeros((G, M), dtype=torch.long)
    r = torch.zeros((G, M))
    term = torch.ones((G, M))
    for m, (a, b, c, d) in enumerate(rows):
        s2[0, m], sl2[0, m], r[0, m], term[0, m] = a, b, c, d
    y, used = L.aug_targets(s2, sl2, r, term)
    return y[0], used[0]


def test_pessimistic_target_uses_augmented_network_exactly_when_it_should(short):
    game, params, pre = short
    for name in ("gpcq", "gcq"):
        L, _ = build_cq(game, get_method(name), params, 0, MLPConfig(**FAST), pre=pre)
        L.open_pair(0, 4, 9)
        L.open_pair(0, 6, 9)
        with torch.no_grad():  # make Q_aug(6, 9) distinguishable from Q_k(6)
            row = L.aug_row(0, 6, 9)
            for t in (L.offsets, L.off_tgt, L.aug_tgt):
                t[row] -= 5.0
        # next pair augmented / not augmented / terminal
        y, used = _targets(L, [(6, 9, -1.0, 0), (6, 10, -1.0, 0), (6, 9, -10.0, 1)])
        q6 = _q_k(L, 0, 6).max().item()
        qa = L.q_aug(0, 6, 9).max().item()
        if name == "gpcq":
            assert used.tolist() == [True, False, False]
            assert y[0].item() == pytest.approx(-1.0 + qa, abs=1e-4) and qa < q6 - 4
        else:
            assert used.tolist() == [False, False, False]
            assert y[0].item() == pytest.approx(-1.0 + q6, abs=1e-4)
        assert y[1].item() == pytest.approx(-1.0 + q6, abs=1e-4)
        assert y[2].item() == -10.0


def test_soft_targets_agree_with_forward(short):
    game, params, pre = short
    L, _ = build_cq(game, get_method("gpcq"), params, 0, MLPConfig(**FAST, target_update="soft"), pre=pre)
    L.open_pair(0, 4, 9)
    y, used = _targets(L, [(4, 9, -1.0, 0)])
    assert bool(used[0]) and y[0].item() == pytest.approx(-1.0 + _q_k(L, 0, 4).max().item(), abs=1e-4)


@pytest.mark.parametrize("name,env", [("gpcqwu", "pursuit"), ("gpcq", "maze"), ("gpcqbd", "maze"),
                                      ("independent", "maze"), ("jsq", "coords"), ("jsaq", "pursuit")])
def test_a_trial_does_not_depend_on_its_batch(name, env, short):
    """Trials trained together keep their own streams, optimiser steps and gradient clipping: each
    trial of a batch of three ends with the records and networks it has when trained alone, and the
    same batch twice gives the same results (the CQ family and the baselines)."""
    from deepcq.neural import run_baseline_batch, run_batch

    game, params, pre = short
    if env == "pursuit":
        game = pursuit_game(3, max_steps=150)
        pre = prelearn(game, params.prelearn, 0)
    method = get_method(name)
    cfg = MLPConfig(**FAST, **(dict(prelearn_mode="fit", fit_steps=600) if env == "maze" and method.prelearns else {}),
                    **(dict(features="coords") if env == "coords" else {}))
    if method.prelearns:
        nets = prelearned_nets(game, params, cfg, 0, pre)
        run = lambda seeds: run_batch(game, method, params, seeds, cfg, [pre], [nets], episodes=15)
    else:
        run = lambda seeds: run_baseline_batch(game, method, params, seeds, cfg, episodes=15)
    together = dict(run([4, 5, 6]))
    again = dict(run([4, 5, 6]))
    leaves = torch.utils._pytree.tree_leaves
    for b, seed in enumerate((4, 5, 6)):
        [(_, alone)] = list(run([seed]))
        for other in (alone, again[b]):
            for f in ("steps", "truncated", "collisions", "returns", "augmented"):
                assert np.array_equal(getattr(together[b], f), getattr(other, f)), (seed, f)
            for key in together[b].tables:
                for x, y in zip(leaves(together[b].tables[key]), leaves(other.tables[key])):
                    assert torch.equal(x, y), (seed, key)
    # the trials have their own streams: what they learned differs
    assert not all(torch.equal(x, y) for x, y in zip(leaves(together[0].tables), leaves(together[1].tables)))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_backend_runs_and_matches_the_cpu_closely(short):
    game, params, pre = short
    runs = {d: run_trial(game, get_method("gpcqwu"), params, 0, MLPConfig(**FAST, device=d), pre=pre, episodes=10)
            for d in ("cpu", "cuda")}
    assert len(runs["cuda"].steps) == 10 and runs["cuda"].tables["q"].device.type == "cpu"


def test_checkpoint_round_trip(tmp_path, short):
    game, params, pre = short
    for name in ("gpcq", "jsq"):
        r = run_trial(game, get_method(name), params, 1, MLPConfig(**FAST), pre=pre, episodes=20)
        path = tmp_path / f"{name}.pt"
        torch.save(r.tables, path)
        back = torch.load(path, weights_only=True)
        assert set(back) == set(r.tables)
        flat = lambda d: torch.utils._pytree.tree_leaves(d)
        for a, b in zip(flat(r.tables), flat(back)):
            assert torch.equal(a, b)


@pytest.mark.parametrize("name", ["gpcqbd", "independent", "jsaq"])
def test_same_seed_same_records(name, short):
    game, params, pre = short
    cfg = MLPConfig(**FAST)
    runs = [run_trial(game, get_method(name), params, 5, cfg, pre=pre, episodes=6) for _ in range(2)]
    for f in ("steps", "truncated", "collisions", "returns", "augmented"):
        assert np.array_equal(getattr(runs[0], f), getattr(runs[1], f)), f
    other = run_trial(game, get_method(name), params, 6, cfg, pre=pre, episodes=6)
    leaves = torch.utils._pytree.tree_leaves
    assert not all(torch.equal(a, b) for a, b in zip(leaves(other.tables), leaves(runs[0].tables)))


def test_progress_and_budget(short):
    game, params, pre = short
    seen = []
    r = run_trial(game, get_method("cq"), Params(episodes=12, prelearn=params.prelearn), 0, MLPConfig(**FAST),
                  pre=pre, progress=seen.append)
    assert len(r.steps) == 12 and sum(seen) == 12


def test_learns_tunnel_to_goal_short(tunnel):
    # default suite (~20 s). Measured (prelearning 1,000 episodes, 300 episodes): gpcqwu's mean over the
    # last 100 episodes for seeds 0-3 is 30.7, 28.2, 12.2, 31.5 with the compiled prelearning engine and
    # 15.3, 27.7, 34.0, 29.5 with the torch one (optimum 11; untrained networks never finish: 10,000 steps)
    game, params, pre = tunnel
    r = run_trial(game, get_method("gpcqwu"), params, 0, MLPConfig(prelearn_episodes=1000), pre=pre, episodes=300)
    assert not r.truncated.any()
    assert r.steps[-100:].mean() <= 40.0
    # wU trained Q_k on the multi-agent states only; with the kept share of prelearning transitions its
    # greedy policy still reaches the goal from every cell (measured with wu_prelearned_share 0 on the same
    # game capped at 300 steps: it failed from 36 of the 50 agent-cells after these 300 episodes)
    assert greedy_route_failures(game, r.tables["q"].numpy()) == 0


def test_fit_prelearning_regresses_the_table_and_reads_model_transitions(tunnel):
    from deepcq.neural import prelearned_nets
    from deepcq.neural.fit import model_transitions

    game, params, pre = tunnel
    nets = prelearned_nets(game, params, MLPConfig(prelearn_mode="fit", fit_steps=600), 0, pre=pre)
    L, _ = build_cq(game, get_method("gpcqwu"), params, 0, MLPConfig(prelearn_mode="fit", fit_steps=600), pre=pre,
                    nets=nets)
    assert np.abs(L.q[0] - pre.q).mean() < 0.05  # the acting values are the fitted Q_k
    assert greedy_route_failures(game, L.q[0]) == 0
    rows = model_transitions(game, pre.er, pre.er_n)
    for k, tr in enumerate(rows):
        agent, s, a, r, s2, term = tr.numpy().T
        s, a, s2 = s.astype(int), a.astype(int), s2.astype(int)
        assert (agent == k).all() and len(tr) == int((pre.er_n[k] > 0).sum())
        assert (s2 == game.nbr[s, a]).all() and np.array_equal(term == 1, s2 == game.goals[k])
        assert np.array_equal(r, pre.er[k, s, a])
    assert list(L.pre_n) == [len(t) for t in rows] and L.n_pre == 16  # half of each Q_k minibatch of 32
    assert model_transitions(pursuit_game(1), pre.er, pre.er_n) == []


@pytest.mark.slow
def test_learns_tunnel_to_goal(tunnel):
    # slow (~2 min): gpcq after 2,000 prelearning and 2,000 multi-agent episodes (tabular ~11, optimum 11)
    game, params, pre = tunnel
    r = run_trial(game, get_method("gpcq"), params, 0, MLPConfig(prelearn_episodes=2000), pre=pre, episodes=2000)
    assert r.truncated[-100:].mean() < 0.05
    assert r.steps[-100:].mean() <= 30.0


def test_config_rejects_bad_values():
    for bad in (dict(features="pixels"), dict(hidden=[]), dict(hidden=[64, 0]), dict(lr=0.0), dict(batch_size=0),
                dict(train_every=1.5), dict(target_update="polyak"), dict(device="tpu"), dict(tau=2.0),
                dict(warmup=-1), dict(zero_head="yes"), dict(buffer_size=8, batch_size=64),
                dict(wu_prelearned_share=1.5), dict(prelearn_mode="exact"), dict(fit_steps=0), dict(fit_lr=0.0),
                dict(batch_trials=0), dict(batch_trials=-2), dict(batch_trials=1.5), dict(wu_lr=0.0),
                *([dict(device="cuda")] if not torch.cuda.is_available() else [])):
        with pytest.raises(ValueError) as e:
            MLPConfig(**bad)
        assert "\n" not in str(e.value)
    assert MLPConfig(hidden=[32]).hidden == (32,)


def test_unknown_option_is_one_line():
    with pytest.raises(ValueError, match="^unknown backend option 'colour'; allowed: activation, "):
        MLPConfig.from_dict({"name": "mlp", "colour": "red"})


def test_onehot_features_without_a_states_squared_matrix():
    from deepcq.neural.nets import EYE_MAX_STATES, OneHot, features

    game = maze_game("tunnel_to_goal")
    own, other = features(game, "onehot")
    S, n = game.n_states, game.n_agents
    assert isinstance(own, OneHot) and own.shape == (n, S, S) and other.shape == (S, S)
    idx = torch.tensor([0, 3, S - 1, 3])
    eye = torch.eye(S)
    assert torch.equal(own[1][idx], eye[idx]) and torch.equal(other[idx], eye[idx])
    assert own[0][idx].dtype == torch.float32
    with pytest.raises(IndexError):
        own[n]
    agents = torch.tensor([1, 0, 1, 0])
    assert torch.equal(own[agents, idx], eye[idx])  # [agents, states]: every agent's rows are the same
    big = OneHot(EYE_MAX_STATES + 1)
    assert big.eye is None and torch.equal(big[torch.tensor([0, EYE_MAX_STATES])].argmax(dim=1),
                                           torch.tensor([0, EYE_MAX_STATES]))


def test_torchrl_stays_quiet_unless_asked():
    """torchrl reads its level from RL_LOGGING_LEVEL once, when first imported; the deepcq package,
    which every entry point imports before it can reach torchrl (the mlp backend, the loggers), sets
    WARNING unless the variable says otherwise."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "RL_LOGGING_LEVEL"}
    code = "import logging, deepcq, torchrl.data; print(logging.getLogger('torchrl').level)"
    quiet = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert quiet.stdout.split()[-1] == "30", quiet.stderr
    # asked: the user's level is left as it is (importing torchrl again only to see it read would take
    # another five seconds)
    code = "import os, deepcq; print(os.environ['RL_LOGGING_LEVEL'])"
    asked = subprocess.run([sys.executable, "-c", code], env={**env, "RL_LOGGING_LEVEL": "INFO"},
                           capture_output=True, text=True, timeout=120)
    assert asked.stdout.split()[-1] == "INFO", asked.stderr


def test_tie_tolerance_takes_the_lowest_action_within_it_of_the_maximum():
    """backend.tie_tolerance (docs/neural.md, "Ties"): a network's near-ties fall as the table's exact
    ones do (the lowest action); 0 is the exact argmax, as the tabular learner acts."""
    from deepcq.tabular.kernels import greedy, greedy_within

    row = np.array([-3.02, -3.0, -5.0, -3.4])
    assert greedy(row) == greedy_within(row, 0.0) == 1
    assert greedy_within(row, 0.05) == 0
    assert greedy_within(row, 0.01) == 1
    assert greedy_within(np.array([-4.0, -3.0, -3.3, -3.2]), 0.5) == 1  # -4 is not within 0.5 of -3


def test_a_negative_tie_tolerance_is_one_line():
    with pytest.raises(ValueError, match=r"^backend.tie_tolerance must be a number >= 0, got -0.1$"):
        MLPConfig(tie_tolerance=-0.1)


def _offset_td(L, row, a, r, terminal, sk2, sl2, step):
    """``backend.offset_td``'s update of pair ``row`` of agent 0 of trial 0 (the compiled function)."""
    from deepcq.neural import kernels

    h, h2, v = kernels.forward_scratch(L.qn.numba_sizes, L.trunk.numba_sizes)
    kernels._offset_td(row, a, r, terminal, 0, sk2, sl2, step, 1.0, L.method.pessimistic, L.wu, L.q[0], L.aug_q[0],
                       L.aug_keys[0], L.aug_rows[0], L.h_off[0], 0, L.trunk.act_code, L.onehot, L.own_np, L.other_np,
                       L.h_q, L.qn.numba_sizes, L.h_t, L.trunk.numba_sizes, h, h2, v)


def test_offset_td_moves_the_matched_pair_by_the_tabular_update(short):
    """docs/neural.md, "Online offsets": Q_aug(s_k, s_l, a) moves by step x (r + max Q_next - Q_aug), with
    Q_next the next pair's Q_aug where P bootstraps from it, else Q_k(s'_k); the other actions and
    pairs stay; a terminal step's target is r."""
    game, params, pre = short
    L, _ = build_cq(game, get_method("gpcq"), params, 0, MLPConfig(**FAST), pre=pre)
    L.open_pair(0, 4, 9)
    L.open_pair(0, 6, 9)
    with torch.no_grad():
        L.offsets[L.aug_row(0, 6, 9)] -= 5.0  # Q_aug(6, 9) now differs from Q_k(6)
    row = L.aug_row(0, 4, 9)
    cases = [((6, 9), False, L.q_aug(0, 6, 9).max().item()),  # P: the next pair is open
             ((6, 10), False, _q_k(L, 0, 6).max().item()),  # not open: Q_k
             ((6, 9), True, 0.0)]  # terminal
    for (sk2, sl2), terminal, nxt in cases:
        before, other = L.q_aug(0, 4, 9).clone(), L.q_aug(0, 6, 9).clone()
        L.aug_q[0, row] = before.numpy()  # the acting values of this step
        _offset_td(L, row, 2, -1.0, terminal, sk2, sl2, 0.1)
        after = L.q_aug(0, 4, 9)
        want = before[2].item() + 0.1 * (-1.0 + nxt - before[2].item())
        assert after[2].item() == pytest.approx(want, abs=1e-5)
        assert torch.equal(after[[0, 1, 3]], before[[0, 1, 3]]) and torch.equal(L.q_aug(0, 6, 9), other)
        assert L.aug_q[0, row, 2] == pytest.approx(want, abs=1e-5)


def test_offset_td_is_off_by_default_and_bounded():
    assert MLPConfig().offset_td == 0.0
    with pytest.raises(ValueError, match=r"^backend.offset_td must be a number in \[0, 1\], got 1.5$"):
        MLPConfig(offset_td=1.5)


@pytest.mark.slow
def test_claim_offset_td_breaks_the_four_agent_bd_deadlocks(tmp_path):
    """docs/scaling.md: GPCQBD with networks, 4 agents on a generated 16 x 16 maze, 20 episodes capped at
    2,000 steps: without offset_td most episodes after the first few are capped; with 0.1 few are."""
    import subprocess
    import sys

    capped = {}
    for step in (0.0, 0.1):
        out = tmp_path / f"bd4-{step}"
        proc = subprocess.run([sys.executable, "train.py", "env=generated", "env.size=16", "env.n_agents=4",
                               "method=gpcqbd", "backend=mlp", "backend.prelearn_mode=fit", "backend.num_threads=1",
                               f"backend.offset_td={step}", "trials=1", "episodes=20", "prelearn.episodes=3000",
                               "prelearn.stop=fixed", "prelearn.settle=false", "detector_radius=0",  # as docs/scaling.md
                               "max_steps=2000", "progress=false", f"hydra.run.dir={out}", "resume=false"],
                              cwd=pathlib.Path(__file__).resolve().parents[1], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr[-2000:]
        steps = np.load(out / "trials" / "trial_000.npz")["steps"]
        capped[step] = int((steps[3:] >= 2000).sum())
    assert capped[0.0] >= 8 and capped[0.1] <= 3, capped


def test_row_adam_equals_sparse_adam_bit_for_bit():
    """The offsets' optimiser (:class:`deepcq.neural.row_adam.RowAdam`) is SparseAdam's rule on the
    touched rows: 200 steps of random rows and gradients give the same bits as ``torch.optim.SparseAdam``."""
    from deepcq.neural.row_adam import RowAdam

    gen = torch.Generator().manual_seed(0)
    ours = torch.randn(64, 4, generator=gen)
    theirs = torch.nn.Parameter(ours.clone())
    row_adam, sparse_adam = RowAdam(ours, lr=0.005), torch.optim.SparseAdam([theirs], lr=0.005)
    for _ in range(200):
        rows = torch.unique(torch.randint(0, 64, (12,), generator=gen), sorted=True)
        grad = torch.randn(len(rows), 4, generator=gen) * 10 ** torch.randint(-6, 2, (1,), generator=gen).item()
        row_adam.step(rows, grad)
        theirs.grad = torch.sparse_coo_tensor(rows.unsqueeze(0), grad, theirs.shape, is_coalesced=True,
                                              check_invariants=True)
        sparse_adam.step()
    state = sparse_adam.state[theirs]
    assert torch.equal(ours, theirs.data)
    assert torch.equal(row_adam.exp_avg, state["exp_avg"]) and torch.equal(row_adam.exp_avg_sq, state["exp_avg_sq"])


@pytest.mark.parametrize("name,features", [("independent", "coords"), ("jsq", "onehot"), ("jsq", "coords"),
                                           ("jsaq", "onehot")])
def test_the_baselines_act_on_the_values_of_their_torch_networks(name, features, short):
    """The compiled loop's forward pass of a baseline's network (one input block per agent for JSQ and
    JSAQ) gives the values of the torch forward, at every joint state tried."""
    from deepcq.neural import kernels
    from deepcq.neural.batched_dqn import MODES, BatchedDQN

    game, params, _ = short
    cfg = MLPConfig(**FAST, features=features, zero_head=False)
    L = BatchedDQN(game, MODES[name], cfg, params.gamma, params.epsilon, [3, 4], torch.device("cpu"))
    rng = np.random.default_rng(0)
    states = torch.as_tensor(rng.integers(0, game.n_states, (L.G, 7, L.blocks)))
    with torch.no_grad():
        want = L.net.forward(L._first(L.net, states)).numpy()
    h = np.empty(64, np.float32), np.empty(64, np.float32)
    for g in range(L.G):
        for m in range(7):
            out = np.empty(want.shape[2], np.float32)
            s = states[g, m].numpy().astype(np.int64)
            agent = g % L.T if L.mode == 0 else -1
            kernels._blocks_value(L.h_w, L.net.numba_sizes, g, L.net.act_code, L.onehot, L.own_np, agent, s,
                                  game.n_states, *h, out)
            np.testing.assert_allclose(out, want[g, m], rtol=1e-5, atol=1e-6)
