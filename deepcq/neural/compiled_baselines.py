"""The baselines' training step in one compiled call (``backend.engine=compiled``): independent, JSQ
and JSAQ DQN.

:class:`~deepcq.neural.batched_dqn.BatchedDQN` acts in numba and trains in torch; at 50 trials its
step is a few dozen batched operator calls over every network, and the time goes to their dispatch
and to the fused Adam over all weights.  :func:`train_round` does ``BatchedDQN.train_step`` on the
numpy views of the same tensors, network by network: the TD target from the target network's
forward pass at the next states, the forward and backward pass at the minibatch's states (one-hot
input: one weight row per input block, the agent's own local state or every agent's), the slopes of
the trial's mean loss (its networks' valid samples counted together), gradient-norm clipping per
trial (``clip_grad_norm_``'s rule), Adam (torch's defaults and update rule,
:func:`deepcq.neural.compiled_dqn.adam`) and the target sync (a hard copy every ``target_period``
steps, or the soft lerp).

The passes run once per distinct input of a minibatch (the samples' output slopes summed per input),
as :mod:`deepcq.neural.compiled_cq` runs them, and each network's arithmetic reads only its own
trial's arrays, so a trial's records do not depend on its batch.  Acting, replay and sampling are
the torch engine's own compiled loops, so both engines draw the same random numbers.  Covered:
one-hot features on the CPU (``MLPConfig`` refuses the rest in one line).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from deepcq import numba_cache
from deepcq.neural import kernels
from deepcq.neural.batched_dqn import BatchedDQN
from deepcq.neural.compiled_cq import (_adam_network, _blocks_forward, _distinct, _lerp, _scale, _scatter_rows,
                                       _sq_norm)
from deepcq.neural.compiled_dqn import (ADAM_EPSILON, BETAS, _block, _layer, _upper_backward, stacked_offsets,
                                        train_scratch)
from deepcq.neural.stacked import Stacked

_previous_cache = numba_cache.key_on(__name__, "deepcq.neural.compiled_dqn", "deepcq.neural.compiled_cq",
                                     "deepcq.neural.kernels")

#: float settings (``hp``) of :func:`train_round`, by position
LR, BETA1, BETA2, ADAM_EPS, GRAD_CLIP, TAU, GAMMA = range(7)


@njit(cache=True)
def train_round(T, n_states, act, hp, huber, copy_targets, sizes, w, wt, grad, m, v, step, batch, valid, work):
    """One training step of every network ``g = b * T + t`` of the batch (``BatchedDQN.train_step`` with
    the minibatches ``batch`` and their ``valid`` flags already drawn), Adam step ``step``, then the
    target sync (``copy_targets``: this is a hard copy's step; soft targets when ``hp[TAU] > 0``)."""
    G, M, cols = batch.shape
    nb = (cols - 3) // 2
    B = G // T
    n_out = sizes[sizes.shape[0] - 1]
    L = sizes.shape[0] - 2
    offs = np.empty(2 * L, np.int64)
    z, h, d, zt, ht = work[1], work[2], work[3], work[4], work[5]
    s, s2 = np.empty((M, nb), np.int64), np.empty((M, nb), np.int64)
    distinct, where = np.empty((M, nb), np.int64), np.empty(M, np.int64)
    a = np.empty(M, np.int64)
    y = np.empty(M, np.float32)
    rows = np.zeros((T, sizes[1]), np.bool_)
    gamma = np.float32(hp[GAMMA])
    for b in range(B):
        count = np.float32(0.0)
        for t in range(T):
            count += np.float32(M if valid[b * T + t] else 0)
        inv = np.float32(1.0) / max(count, np.float32(1.0))
        sq = 0.0
        for t in range(T):
            g = b * T + t
            stacked_offsets(sizes, g, offs)
            for k in range(M):
                for i in range(nb):
                    s[k, i] = int(batch[g, k, i])
                    s2[k, i] = int(batch[g, k, nb + 2 + i])
                a[k] = int(batch[g, k, nb])
            U = _distinct(s2, distinct, where)
            qt = _blocks_forward(wt, sizes, offs, act, distinct, U, n_states, zt, ht)
            for k in range(M):
                best = qt[where[k], 0]
                for j in range(1, n_out):
                    best = max(best, qt[where[k], j])
                term = batch[g, k, 2 * nb + 2]
                y[k] = batch[g, k, nb + 1] + gamma * (np.float32(1.0) - term) * best
            U = _distinct(s, distinct, where)
            q = _blocks_forward(w, sizes, offs, act, distinct, U, n_states, z, h)
            weight = inv * np.float32(1.0 if valid[g] else 0.0)
            dq = _block(d, L - 1, U, n_out)
            for u in range(U):
                for j in range(n_out):
                    dq[u, j] = np.float32(0.0)
            for k in range(M):  # d(weight * sum of losses) / d outputs, summed per distinct input in sample order
                err = q[where[k], a[k]] - y[k]
                if huber:
                    dq[where[k], a[k]] += weight * min(max(err, np.float32(-1.0)), np.float32(1.0))
                else:
                    dq[where[k], a[k]] += weight * err + weight * err
            delta = _upper_backward(w, sizes, offs, act, U, z, h, d, grad)
            _scatter_rows(_layer(grad, sizes, offs, 0)[0], distinct, U, n_states, delta, rows[t])
            sq += _sq_norm(grad, sizes, offs, rows[t])
        coef = np.float32(1.0)
        if hp[GRAD_CLIP] > 0:  # clip_grad_norm_ over the trial's networks together
            coef = np.float32(hp[GRAD_CLIP]) / (np.float32(math.sqrt(sq)) + np.float32(1e-6))
        for t in range(T):  # then Adam on the trial's networks
            stacked_offsets(sizes, b * T + t, offs)
            if coef < 1.0:
                _scale(grad, sizes, offs, rows[t], coef)
            _adam_network(w, m, v, grad, sizes, offs, step, hp[LR], hp[BETA1], hp[BETA2], hp[ADAM_EPS])
            rows[t, :] = False
    if hp[TAU] > 0:
        _lerp(wt, w, hp[TAU])
    elif copy_targets:
        wt[:] = w


class CompiledBaselines(BatchedDQN):
    """:class:`BatchedDQN` whose training step is :func:`train_round` (``backend.engine=compiled``).  Its
    Adam moments are stacked like the networks (``adam_m``/``adam_v``), so dropping trials and
    checkpoints keep them as they keep the networks."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        cfg = self.cfg
        self.adam_m, self.adam_v = (Stacked(self.G, self.net.sizes, cfg.activation, "cpu", requires_grad=False)
                                    for _ in range(2))
        tau = cfg.tau if cfg.target_update == "soft" else 0.0
        self.hp = np.array([cfg.lr, BETAS[0], BETAS[1], ADAM_EPSILON, cfg.grad_clip, tau, self.gamma], np.float64)
        self._pull()

    def _pull(self) -> None:
        super()._pull()
        self.h_tgt = self.tgt.flat.numpy()
        self.h_work = train_scratch(self.net.numba_sizes, 1, self.cfg.batch_size)
        if "adam_m" in vars(self):  # the base constructor's call comes before the moments
            self.h_m, self.h_v = self.adam_m.flat.numpy(), self.adam_v.flat.numpy()
            self.h_grad = np.zeros_like(self.h_m)

    def drop(self, keep: np.ndarray) -> None:
        kg = torch.as_tensor((np.flatnonzero(keep)[:, None] * self.T + np.arange(self.T)).ravel())
        self.adam_m.select(kg)
        self.adam_v.select(kg)
        super().drop(keep)  # ends in _pull

    def train_step(self) -> None:
        cfg = self.cfg
        kernels.sample_rows(self.rng, self.T, max(cfg.warmup, cfg.batch_size), self.rep, self.rep_n, self.batch,
                            self.valid)
        self.train_steps += 1
        self.sync.steps += 1  # the torch engine's TargetSync counts the same steps (checkpoints keep it)
        copy_targets = self.sync.hard and self.sync.steps % cfg.target_period == 0
        train_round(self.T, self.S, self.net.act_code, self.hp, cfg.loss == "huber", copy_targets,
                    self.net.numba_sizes, self.h_w, self.h_tgt, self.h_grad, self.h_m, self.h_v, self.train_steps,
                    self.batch, self.valid, self.h_work)


numba_cache.restore(_previous_cache)
