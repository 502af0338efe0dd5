"""The CQ family's multi-agent training step in one compiled call (``backend.engine=compiled``).

:class:`~deepcq.neural.batched.BatchedCQ` acts in numba but trains in torch: a round's training step
is a few hundred operator calls of microseconds of arithmetic each, for every network of the batch
at once, so at 50 trials a batch spends its time in dispatch.  :func:`train_round` does the whole of
``BatchedCQ.train_step`` on the numpy views of the same tensors, network by network: the TD targets
(hard: the tabulated ``Q_k`` target and ``Q_aug`` target tables; soft: the target networks' forward
pass plus the target offsets; P: the next pair's row looked up when the transition is replayed),
the forward and backward pass of the augmented trunk (its one-hot input is two weight rows) and,
under wU, of ``Q_k`` with its own step size, the offsets' gradient and SparseAdam update row by row,
gradient-norm clipping per trial (``clip_grad_norm_``'s rule), Adam (torch's defaults and update rule,
:func:`deepcq.neural.compiled_dqn.adam`) and the target sync (soft lerp, or a hard copy every
``target_period`` steps with the target tables tabulated anew).

Each network's arithmetic reads only its own trial's arrays (its minibatch, its trial's offsets and
pair table, its trial's sum of losses for the mean and the clipping norm), so a trial's records do
not depend on its batch.  The forward and backward passes are compiled_dqn's (:func:`_upper_forward`,
:func:`_upper_backward`, BLAS through ``np.dot``), run once per distinct input of a minibatch (the
samples' output slopes summed per input: on ISR 32 samples are some 7 distinct pairs for the trunk
and 17 states for ``Q_k``), the same arithmetic as torch to float rounding.  Each trial's networks
take their Adam step right after its backward passes and clipping, while they are in cache.
Covered: one-hot features on the CPU (``MLPConfig`` refuses the rest in one line).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from deepcq import numba_cache
from deepcq.neural import kernels
from deepcq.neural.batched import BatchedCQ
from deepcq.neural.compiled_dqn import (ADAM_EPSILON, BETAS, _block, _forward, _layer, _tabulate,
                                        _upper_backward, _upper_forward, adam, stacked_offsets, train_scratch)
from deepcq.neural.stacked import Stacked
from deepcq.tabular import sparse
from deepcq.tabular.kernels import aug_key

_previous_cache = numba_cache.key_on(__name__, "deepcq.neural.compiled_dqn", "deepcq.neural.kernels",
                                     "deepcq.tabular.sparse", "deepcq.tabular.kernels")

#: float settings (``hp``) and integer ones (``ip``) of :func:`train_round`, by position
LR, WU_LR, OFFSET_LR, BETA1, BETA2, ADAM_EPS, GRAD_CLIP, TAU, GAMMA = range(9)
WU, HARD, HUBER, PESSIMISTIC, LEARNED, RETABULATE = range(6)


@njit(cache=True)
def _distinct(states, distinct, where):
    """The distinct rows of ``states`` ``[M, blocks]`` in order of first appearance into ``distinct``,
    ``where[m]`` := the row of sample ``m``; returns their number (a minibatch is 32 samples: a linear
    search is cheaper than a table over the joint inputs)."""
    M, nb = states.shape
    U = 0
    for m in range(M):
        found = -1
        for u in range(U):
            same = True
            for i in range(nb):
                if distinct[u, i] != states[m, i]:
                    same = False
                    break
            if same:
                found = u
                break
        if found < 0:
            for i in range(nb):
                distinct[U, i] = states[m, i]
            found = U
            U += 1
        where[m] = found
    return U


@njit(cache=True)
def _blocks_forward(w, sizes, offs, act, states, U, n_states, z, h):
    """The network at the inputs ``states[:U]``: block ``i``'s one-hot input is weight row
    ``i * n_states + states[u, i]``, the rows summed before the bias as torch's ``onehot_first`` sums
    them.  Returns the output block ``[U, outputs]``."""
    W, b = _layer(w, sizes, offs, 0)
    out = _block(z, 0, U, sizes[2])
    nb = states.shape[1]
    for u in range(U):
        r0 = states[u, 0]
        for j in range(sizes[2]):
            acc = W[r0, j]
            for i in range(1, nb):
                acc += W[i * n_states + states[u, i], j]
            out[u, j] = b[j] + acc
    return _upper_forward(w, sizes, offs, act, U, z, h)


@njit(cache=True)
def _scatter_rows(gW, distinct, U, n_states, delta, rows):
    """The first layer's weight gradient of one-hot inputs: block ``i`` of input ``u`` adds its delta
    ``delta[u]`` to row ``i * n_states + distinct[u, i]`` (block by block, inputs in order), and marks the
    row in ``rows`` (the only rows not zero, for :func:`_sq_norm` and :func:`_scale`)."""
    for i in range(distinct.shape[1]):
        for u in range(U):
            r = i * n_states + distinct[u, i]
            rows[r] = True
            for j in range(gW.shape[1]):
                gW[r, j] += delta[u, j]


@njit(cache=True)
def _sum_squares(x):
    """``sum(x ** 2)`` in float64 with eight running sums (a fixed order, eight times the throughput of one)."""
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 0.0
    n8 = x.shape[0] // 8 * 8
    for i in range(0, n8, 8):
        v0, v1, v2, v3 = np.float64(x[i]), np.float64(x[i + 1]), np.float64(x[i + 2]), np.float64(x[i + 3])
        v4, v5, v6, v7 = np.float64(x[i + 4]), np.float64(x[i + 5]), np.float64(x[i + 6]), np.float64(x[i + 7])
        a0 += v0 * v0
        a1 += v1 * v1
        a2 += v2 * v2
        a3 += v3 * v3
        a4 += v4 * v4
        a5 += v5 * v5
        a6 += v6 * v6
        a7 += v7 * v7
    for i in range(n8, x.shape[0]):
        v = np.float64(x[i])
        a0 += v * v
    return ((a0 + a1) + (a2 + a3)) + ((a4 + a5) + (a6 + a7))


@njit(cache=True)
def _sum_squares_rows(x, rows, width):
    """:func:`_sum_squares` of ``x`` (``[len(rows), width]`` flat) whose rows not in ``rows`` are zero, reading
    only the rows in ``rows``: with ``width`` a multiple of 8 every row's elements go to the same eight
    sums in the same order (the zeros left out add nothing), so the bits are those of the whole sum."""
    if width % 8 != 0:
        return _sum_squares(x)
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 0.0
    for r in range(rows.shape[0]):
        if not rows[r]:
            continue
        for i in range(r * width, (r + 1) * width, 8):
            v0, v1, v2, v3 = np.float64(x[i]), np.float64(x[i + 1]), np.float64(x[i + 2]), np.float64(x[i + 3])
            v4, v5, v6, v7 = np.float64(x[i + 4]), np.float64(x[i + 5]), np.float64(x[i + 6]), np.float64(x[i + 7])
            a0 += v0 * v0
            a1 += v1 * v1
            a2 += v2 * v2
            a3 += v3 * v3
            a4 += v4 * v4
            a5 += v5 * v5
            a6 += v6 * v6
            a7 += v7 * v7
    return ((a0 + a1) + (a2 + a3)) + ((a4 + a5) + (a6 + a7))


@njit(cache=True)
def _sq_norm(grad, sizes, offs, rows):
    """Squared norm of one network's blocks of the stacked gradient ``grad``, whose first layer is zero but
    at its input rows ``rows`` (a one-hot input's rows in the minibatch)."""
    L = sizes.shape[0] - 2
    sq = 0.0
    for layer in range(L):
        n_in, n_out = sizes[layer + 1], sizes[layer + 2]
        block = grad[offs[layer]:offs[layer] + n_in * n_out]
        sq += _sum_squares_rows(block, rows, n_out) if layer == 0 else _sum_squares(block)
        sq += _sum_squares(grad[offs[L + layer]:offs[L + layer] + n_out])
    return sq


@njit(cache=True)
def _scale(grad, sizes, offs, rows, c):
    """``grad *= c`` on one network's blocks (the first layer's only at ``rows``: elsewhere it is zero)."""
    for layer in range(sizes.shape[0] - 2):
        gW, gb = _layer(grad, sizes, offs, layer)
        for i in range(gW.shape[0]):
            if layer == 0 and not rows[i]:
                continue
            for j in range(gW.shape[1]):
                gW[i, j] *= c
        for j in range(gb.shape[0]):
            gb[j] *= c


@njit(cache=True)
def _adam_network(w, m, v, grad, sizes, offs, step, lr, b1, b2, eps):
    """:func:`~deepcq.neural.compiled_dqn.adam` on one network's blocks of a stacked buffer (each element's
    update is its own, so the bits are those of one pass over the whole buffer); run right after the
    network's backward pass, while its weights and gradient are still in cache."""
    L = sizes.shape[0] - 2
    for layer in range(L):
        for lo, size in ((offs[layer], sizes[layer + 1] * sizes[layer + 2]), (offs[L + layer], sizes[layer + 2])):
            hi = lo + size
            adam(w[lo:hi], m[lo:hi], v[lo:hi], grad[lo:hi], step, lr, b1, b2, eps)


@njit(cache=True)
def _lerp(target, online, tau):
    """``torch.lerp_(target, online, tau)`` for tau < 0.5: ``target + tau * (online - target)``."""
    t = np.float32(tau)
    for i in range(target.shape[0]):
        target[i] += t * (online[i] - target[i])


@njit(cache=True)
def tabulate_networks(w, sizes, act, work, table):
    """``table[g, s] = Q_g(s)`` of every network ``g`` of the stacked one-hot buffer ``w`` at every state."""
    x, z, h = work[0], work[4], work[5]
    offs = np.empty(2 * (sizes.shape[0] - 2), np.int64)
    feats = np.zeros((1, 1), np.float32)
    for g in range(table.shape[0]):
        stacked_offsets(sizes, g, offs)
        _tabulate(w, sizes, offs, act, True, feats, x, z, h, table[g])


@njit(cache=True)
def _targets(g, b, k, n_states, act, hp, ip, t_sizes, toffs, q_sizes, qoffs, t_tgt, q_tgt, off_tgt, aug_tgt,
             q_tgt_tab, aug_keys, aug_rows, s2, sl2, r, term, work, y, pairs):
    """``y[m]``: the TD target of network ``g``'s sample ``m``; an empty ``sl2`` marks ``Q_k``'s own samples
    (wU), which bootstrap from ``Q_k``'s target only, never from a pair.  ``pairs``: ``[M, 2]`` scratch."""
    x, zt, ht = work[0], work[4], work[5]
    M = s2.shape[0]
    nxt = np.empty(M, np.float32)
    feats = np.zeros((1, 1), np.float32)
    if ip[WU] and not ip[HARD]:
        qt = _forward(q_tgt, q_sizes, qoffs, act, True, feats, s2, x, zt, ht)
        for m in range(M):
            nxt[m] = max(max(qt[m, 0], qt[m, 1]), max(qt[m, 2], qt[m, 3]))
    else:
        for m in range(M):
            row = q_tgt_tab[g, s2[m]]
            nxt[m] = max(max(row[0], row[1]), max(row[2], row[3]))
    if ip[PESSIMISTIC] and sl2.shape[0] == M:
        if not ip[HARD]:
            pairs[:, 0], pairs[:, 1] = s2, sl2
            tt = _blocks_forward(t_tgt, t_sizes, toffs, act, pairs, M, n_states, zt, ht)
        for m in range(M):
            if term[m] != 0:
                continue
            row = sparse.lookup(aug_keys[b], aug_rows[b], aug_key(k, s2[m], sl2[m], n_states))
            if row < 0:
                continue
            best = np.float32(-np.inf)
            for a in range(4):
                v = aug_tgt[b, row, a] if ip[HARD] else tt[m, a] + off_tgt[b, row, a]
                best = max(best, v)
            nxt[m] = best
    gamma = np.float32(hp[GAMMA])
    for m in range(M):
        y[m] = r[m] + gamma * (np.float32(1.0) - term[m]) * nxt[m]


@njit(cache=True)
def _loss_slopes(q, where, off_rows, a, y, weight, huber, dq):
    """``dq`` := d(weight * sum of losses) / d outputs (zero but at the taken actions), sample ``m``'s
    outputs being row ``where[m]`` of ``q``; ``off_rows``: the samples' offsets added to the outputs
    first (empty: none)."""
    M = a.shape[0]
    for m in range(M):
        for j in range(4):
            dq[m, j] = np.float32(0.0)
        u = where[m]
        pred = q[u, a[m]] + off_rows[m, a[m]] if off_rows.shape[0] == M else q[u, a[m]]
        err = pred - y[m]
        if huber:
            dq[m, a[m]] = weight * min(max(err, np.float32(-1.0)), np.float32(1.0))
        else:
            dq[m, a[m]] = weight * err + weight * err


@njit(cache=True)
def _row_slopes(dq, where, U, out):
    """``out[u]`` := the sum of the sample slopes ``dq[m]`` of the samples at row ``u`` (``where[m] == u``), in
    sample order: the network is one function of its input, so the samples that share an input share
    its forward pass, and the backward pass is linear in the slopes (one backward row per input)."""
    for u in range(U):
        for j in range(4):
            out[u, j] = np.float32(0.0)
    for m in range(where.shape[0]):
        for j in range(4):
            out[where[m], j] += dq[m, j]


@njit(cache=True)
def train_round(n, act, hp, ip, t_sizes, q_sizes, t_w, t_tgt, t_grad, t_m, t_v, q_w, q_tgt, q_grad, q_m, q_v, step,
                off, off_tgt, aug_tgt, off_m, off_v, off_step, q_tgt_tab, aug_keys, aug_rows, aug_meta, aug_used,
                own, other, bai, baf, valid_aug, boi, bof, valid_own, work):
    """One training step of every network ``g = b * n + k`` of the batch (``BatchedCQ.train_step`` with the
    minibatches ``bai``/``baf`` and, under wU, ``boi``/``bof`` already drawn), Adam step ``step``,
    SparseAdam step ``off_step`` of the offsets, then the target sync (``ip[RETABULATE]``: this is a hard
    copy's step)."""
    B, cap1 = off.shape[0], off.shape[1]
    n_states = q_tgt_tab.shape[1]
    M = bai.shape[1]
    Lt, Lq = t_sizes.shape[0] - 2, q_sizes.shape[0] - 2
    toffs, qoffs = np.empty(2 * Lt, np.int64), np.empty(2 * Lq, np.int64)
    z, h, d = work[1], work[2], work[3]
    sk, sl, a = np.empty(M, np.int64), np.empty(M, np.int64), np.empty(M, np.int64)
    s2, sl2, row = np.empty(M, np.int64), np.empty(M, np.int64), np.empty(M, np.int64)
    r, term, y = np.empty(M, np.float32), np.empty(M, np.float32), np.empty(M, np.float32)
    no_pairs = np.empty(0, np.int64)
    off_rows = np.empty((M, 4), np.float32)
    no_offsets = np.empty((0, 4), np.float32)
    row_grad = np.zeros((cap1, 4), np.float32)
    touched = np.zeros(cap1, np.bool_)
    rows_hit = np.empty(n * M, np.int64)
    pairs, own_s = np.empty((M, 2), np.int64), np.empty((M, 1), np.int64)
    distinct, own_u, where = np.empty((M, 2), np.int64), np.empty((M, 1), np.int64), np.empty(M, np.int64)
    dq = np.empty((M, 4), np.float32)
    t_rows, q_rows = np.zeros((n, t_sizes[1]), np.bool_), np.zeros((n, q_sizes[1]), np.bool_)
    huber = ip[HUBER] != 0
    b1, b2 = hp[BETA1], hp[BETA2]
    for b in range(B):
        count = np.float32(0.0)
        for k in range(n):
            g = b * n + k
            c = np.float32(M if valid_aug[g] else 0)
            if ip[WU]:
                c += np.float32(M if valid_own[g] else 0)
            count += c
        inv = np.float32(1.0) / max(count, np.float32(1.0))
        sq = 0.0
        n_hit = 0
        for k in range(n):
            g = b * n + k
            stacked_offsets(t_sizes, g, toffs)
            stacked_offsets(q_sizes, g, qoffs)
            for m in range(M):
                sk[m], sl[m], a[m] = bai[g, m, 0], bai[g, m, 1], bai[g, m, 2]
                s2[m], sl2[m], row[m] = bai[g, m, 3], bai[g, m, 4], bai[g, m, 5]
                r[m], term[m] = baf[g, m, 0], baf[g, m, 1]
            _targets(g, b, k, n_states, act, hp, ip, t_sizes, toffs, q_sizes, qoffs, t_tgt, q_tgt, off_tgt, aug_tgt,
                     q_tgt_tab, aug_keys, aug_rows, s2, sl2, r, term, work, y, pairs)
            pairs[:, 0], pairs[:, 1] = sk, sl
            U = _distinct(pairs, distinct, where)
            q = _blocks_forward(t_w, t_sizes, toffs, act, distinct, U, n_states, z, h)
            for m in range(M):
                for j in range(4):
                    off_rows[m, j] = off[b, row[m], j]
            _loss_slopes(q, where, off_rows, a, y, inv * np.float32(1.0 if valid_aug[g] else 0.0), huber, dq)
            _row_slopes(dq, where, U, _block(d, Lt - 1, U, 4))
            if ip[LEARNED]:  # the offsets' gradient: each sample's summed into its row, in sample order
                for m in range(M):
                    rw = row[m]
                    if not touched[rw]:
                        touched[rw] = True
                        rows_hit[n_hit] = rw
                        n_hit += 1
                        for j in range(4):
                            row_grad[rw, j] = np.float32(0.0)
                    for j in range(4):
                        row_grad[rw, j] += dq[m, j]
            delta = _upper_backward(t_w, t_sizes, toffs, act, U, z, h, d, t_grad)
            _scatter_rows(_layer(t_grad, t_sizes, toffs, 0)[0], distinct, U, n_states, delta, t_rows[k])
            sq += _sq_norm(t_grad, t_sizes, toffs, t_rows[k])
            if ip[WU]:
                for m in range(M):
                    sk[m], a[m], s2[m] = boi[g, m, 0], boi[g, m, 1], boi[g, m, 2]
                    r[m], term[m] = bof[g, m, 0], bof[g, m, 1]
                _targets(g, b, k, n_states, act, hp, ip, t_sizes, toffs, q_sizes, qoffs, t_tgt, q_tgt, off_tgt,
                         aug_tgt, q_tgt_tab, aug_keys, aug_rows, s2, no_pairs, r, term, work, y, pairs)
                own_s[:, 0] = sk
                U = _distinct(own_s, own_u, where)
                pred = _blocks_forward(q_w, q_sizes, qoffs, act, own_u, U, n_states, z, h)
                _loss_slopes(pred, where, no_offsets, a, y, inv * np.float32(1.0 if valid_own[g] else 0.0), huber,
                             dq)
                _row_slopes(dq, where, U, _block(d, Lq - 1, U, 4))
                delta = _upper_backward(q_w, q_sizes, qoffs, act, U, z, h, d, q_grad)
                _scatter_rows(_layer(q_grad, q_sizes, qoffs, 0)[0], own_u, U, n_states, delta, q_rows[k])
                sq += _sq_norm(q_grad, q_sizes, qoffs, q_rows[k])
        coef = np.float32(1.0)
        if hp[GRAD_CLIP] > 0:  # clip_grad_norm_ over the trial's dense gradients (not the offsets')
            coef = np.float32(hp[GRAD_CLIP]) / (np.float32(math.sqrt(sq)) + np.float32(1e-6))
        for k in range(n):  # then Adam on the trial's networks
            stacked_offsets(t_sizes, b * n + k, toffs)
            if coef < 1.0:
                _scale(t_grad, t_sizes, toffs, t_rows[k], coef)
            _adam_network(t_w, t_m, t_v, t_grad, t_sizes, toffs, step, hp[LR], b1, b2, hp[ADAM_EPS])
            t_rows[k, :] = False
            if ip[WU]:
                stacked_offsets(q_sizes, b * n + k, qoffs)
                if coef < 1.0:
                    _scale(q_grad, q_sizes, qoffs, q_rows[k], coef)
                _adam_network(q_w, q_m, q_v, q_grad, q_sizes, qoffs, step, hp[WU_LR], b1, b2, hp[ADAM_EPS])
                q_rows[k, :] = False
        if ip[LEARNED]:  # SparseAdam on the rows the trial's samples touched (RowAdam's order of operations)
            step_size = hp[OFFSET_LR] * math.sqrt(1.0 - b2**off_step) / (1.0 - b1**off_step)
            neg = np.float32(-step_size)
            f1, f2, eps = np.float32(1.0 - b1), np.float32(1.0 - b2), np.float32(hp[ADAM_EPS])
            for i in range(n_hit):
                rw = rows_hit[i]
                touched[rw] = False
                for j in range(4):
                    gr = row_grad[rw, j]
                    old_m, old_v = off_m[b, rw, j], off_v[b, rw, j]
                    up_m = (gr - old_m) * f1
                    up_v = (gr * gr - old_v) * f2
                    off_m[b, rw, j] = old_m + up_m
                    off_v[b, rw, j] = old_v + up_v
                    off[b, rw, j] += neg * ((up_m + old_m) / (np.float32(math.sqrt(up_v + old_v)) + eps))
    flat_off, flat_off_tgt = off.reshape(-1), off_tgt.reshape(-1)
    if not ip[HARD]:
        _lerp(t_tgt, t_w, hp[TAU])
        _lerp(flat_off_tgt, flat_off, hp[TAU])
        if ip[WU]:
            _lerp(q_tgt, q_w, hp[TAU])
        return
    if not ip[RETABULATE]:
        return
    t_tgt[:] = t_w
    flat_off_tgt[:] = flat_off
    if ip[WU]:
        q_tgt[:] = q_w
        tabulate_networks(q_tgt, q_sizes, act, work, q_tgt_tab)
    kernels.tabulate_pairs(n, t_tgt, t_sizes, 0, act, True, own, other, n_states, off_tgt, aug_meta, aug_used, aug_tgt)


numba_cache.restore(_previous_cache)


class CompiledCQ(BatchedCQ):
    """:class:`BatchedCQ` whose training step is :func:`train_round` (``backend.engine=compiled``).  Its Adam
    moments are stacked like the networks (``t_m``/``t_v``, and ``q_m``/``q_v`` under wU), so dropping
    trials and checkpoints keep them as they keep the networks; the offsets' moments stay the
    :class:`~deepcq.neural.row_adam.RowAdam`'s, which grow and drop with the pair tables."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        cfg = self.cfg
        self.t_m, self.t_v = (Stacked(self.G, self.trunk.sizes, cfg.activation, "cpu", requires_grad=False)
                              for _ in range(2))
        self.q_m = self.q_v = None
        if self.wu:
            self.q_m, self.q_v = (Stacked(self.G, self.qn.sizes, cfg.activation, "cpu", requires_grad=False)
                                  for _ in range(2))
        self.hp = np.array([cfg.lr, cfg.wu_lr, cfg.offset_lr, BETAS[0], BETAS[1], ADAM_EPSILON, cfg.grad_clip, cfg.tau,
                            self.params.gamma], np.float64)
        self._views()
        # the Q_k target table by the compiled forward pass (each network on its own, whatever the batch)
        tabulate_networks(self.h_qt, self.qn.numba_sizes, self.qn.act_code, self.h_work, self.q_tgt_tab.numpy())

    def _views(self) -> None:
        super()._views()
        self.h_qt = (self.q_tgt if self.wu else self.qn).flat.detach().numpy()
        self.h_work = train_scratch(self.trunk.numba_sizes, 1, self.cfg.batch_size)
        shape = (self.B, self.cap + 1, 4)
        if self.sparse_opt is not None:
            self.h_off_m = self.sparse_opt.exp_avg.numpy().reshape(shape)
            self.h_off_v = self.sparse_opt.exp_avg_sq.numpy().reshape(shape)
        else:
            self.h_off_m = self.h_off_v = np.zeros(shape, np.float32)
        if "t_m" not in vars(self):  # the base constructor's call: the moments come after it
            return
        self.h_tm, self.h_tv = self.t_m.flat.numpy(), self.t_v.flat.numpy()
        self.h_tg = np.zeros_like(self.h_tm)
        if self.wu:
            self.h_qm, self.h_qv = self.q_m.flat.numpy(), self.q_v.flat.numpy()
            self.h_qg = np.zeros_like(self.h_qm)
        else:
            self.h_qm = self.h_qv = self.h_qg = np.zeros(1, np.float32)

    def _restored(self) -> None:
        self._views()
        self.q_tgt_tab = self.q_tgt_tab.contiguous()

    @torch.no_grad()
    def drop(self, keep: np.ndarray) -> None:
        kg = torch.as_tensor((np.flatnonzero(keep)[:, None] * self.n + np.arange(self.n)).ravel())
        for moments in (self.t_m, self.t_v, self.q_m, self.q_v):
            if moments is not None:
                moments.select(kg)
        super().drop(keep)  # ends in _views
        self.q_tgt_tab = self.q_tgt_tab.contiguous()

    def train_step(self) -> None:
        cfg, n = self.cfg, self.n
        self.draw_minibatches()
        self.train_steps += 1
        off_step = 0
        if self.sparse_opt is not None:
            self.sparse_opt.steps += 1
            off_step = self.sparse_opt.steps
        retab = self.hard and self.train_steps % cfg.target_period == 0
        if "_ip" not in vars(self):  # the integer settings, with RETABULATE off and on (made once: 2 us a step)
            self._ip = [np.array([self.wu, self.hard, cfg.loss == "huber", self.method.pessimistic,
                                  self.sparse_opt is not None, r], np.int64) for r in (0, 1)]
        ip = self._ip[int(retab)]
        train_round(n, self.trunk.act_code, self.hp, ip, self.trunk.numba_sizes, self.qn.numba_sizes,
                    self.h_t, self.h_tt, self.h_tg, self.h_tm, self.h_tv, self.h_q, self.h_qt, self.h_qg, self.h_qm,
                    self.h_qv, self.train_steps, self.h_off, self.h_off_tgt, self.h_aug_tgt, self.h_off_m, self.h_off_v,
                    off_step, self.q_tgt_tab.numpy(), self.aug_keys, self.aug_rows, self.aug_meta, self.aug_used,
                    self.own_np, self.other_np, self.batch_aug_i, self.batch_aug_f, self.valid_aug, self.batch_own_i,
                    self.batch_own_f, self.valid_own, self.h_work)
