"""Compiled loops of the neural backend: acting, detection, bookkeeping and replay, for many trials.

The CQ step itself (matches, action choice, the detector, episode bookkeeping) is the tabular
backend's, imported from :mod:`deepcq.tabular.kernels`; what differs here is where the values come
from and what the update does.  Values are read from the networks' *current* weights by a small
compiled forward pass (:func:`mlp_value`) only where a step needs them: ``Q_k(s_k)`` of an acting
agent under wU (its weights change at every training step) and ``Q_aug_k(s_k, s_l)`` of a matched
pair.  There is no cache to refresh, so a step costs the same however many pairs are open, and a
deadlocked episode costs per step what a short one does.  The update is a transition written into
the network's own ring buffer; :func:`sample` draws the next minibatch of every network of every
trial from those buffers, with each trial's own random stream (:mod:`deepcq.streams`).

Weights are the flat rows of :class:`deepcq.neural.stacked.Stacked` (network ``g = b * n + k`` is
agent ``k`` of trial ``b``), read in place: on the CPU they are the very tensors Adam updates.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from deepcq import numba_cache
from deepcq.envs.dynamics import joint_step_into, local_state
from deepcq.streams import no_stream, uniform
from deepcq.tabular import sparse
from deepcq.tabular.kernels import (EP_COLLISIONS, EP_INDEX, EP_RUNNING, EP_T, EP_TARGET, FINISHED,
                                    NEED_AUG_ROWS, NEED_W2_ROWS, aug_key, augment, baseline_actions, begin_episode,
                                    close_step, find_matches, finish_episode, greedy, loop_scratch, observe,
                                    open_step, pick_action, playing, rand_int, row_max, seed_rng, take_step)

__all__ = ["seed_rng", "FINISHED", "NEED_AUG_ROWS", "NEED_W2_ROWS", "SEGMENT", "NEED_VALUES", "EP_INDEX", "EP_RUNNING"]

_previous_cache = numba_cache.key_on(__name__, "deepcq.detector", "deepcq.envs.dynamics", "deepcq.tabular.sparse",
                                     "deepcq.tabular.kernels", "deepcq.streams")

SEGMENT, NEED_VALUES = 3, 4  # after the tabular FINISHED, NEED_AUG_ROWS, NEED_W2_ROWS
EP_SEG = 6  # joint steps of the current segment, after the tabular episode slots
EP_SIZE = 7
#: columns of a recorded augmented transition and of a ``Q_k`` transition
AUG_COLS = ("s", "sl", "a", "r", "s2", "sl2", "terminal", "row")
OWN_COLS = ("s", "a", "r", "s2", "terminal")
RELU, TANH, ELU = 0, 1, 2


# ---------------------------------------------------------------------------------------------
# a round's bookkeeping, one call each: as a handful of small numpy operations it cost 30-70 us a
# round, a third of a one-trial round's time


@njit(cache=True)
def begin_round(ep, status, go):
    """Every trial's joint steps of the segment := 0; every unfinished trial's status := ``go``."""
    for b in range(ep.shape[0]):
        ep[b, EP_SEG] = 0
        if status[b] != FINISHED:
            status[b] = go


@njit(cache=True)
def segment_needs(status):
    """1 if a trial's segment stopped for more pair rows (NEED_AUG_ROWS), plus 2 if one stopped for more
    stage-2 rows (NEED_W2_ROWS); 0 when every segment ended."""
    needs = 0
    for b in range(status.shape[0]):
        if status[b] == NEED_AUG_ROWS:
            needs |= 1
        elif status[b] == NEED_W2_ROWS:
            needs |= 2
    return needs


@njit(cache=True)
def episode_counts(ep, episodes):
    """The trials' episodes done, summed, and how many trials have done ``episodes``."""
    total = done = 0
    for b in range(ep.shape[0]):
        total += ep[b, EP_INDEX]
        if ep[b, EP_INDEX] >= episodes:
            done += 1
    return total, done


# ---------------------------------------------------------------------------------------------
# the forward pass of one network at one input


@njit(cache=True, inline="always")
def _activate(x, act):
    if act == RELU:
        return x if x > 0 else np.float32(0.0)
    if act == TANH:
        return np.float32(math.tanh(x))
    return x if x > 0 else np.float32(math.expm1(x))


@njit(cache=True)  # called, not inlined: each inlined copy cost the loops that use it seconds of compile
def mlp_value(w, sizes, g, act, onehot, i0, i1, f0, f1, h, h2, out):
    """``out[:] = net_g(x)``: network ``g`` of the stacked buffer ``w`` (``sizes`` = ``[G, in, h1, ...,
    out]``, the layer-major layout of :class:`deepcq.neural.stacked.Stacked`), the arithmetic of its
    torch forward.  Input: with ``onehot`` the hot input rows ``i0`` and ``i1`` (``-1``: none);
    otherwise the feature vectors ``f0`` and ``f1`` concatenated (``f1`` may be empty).  ``h``,
    ``h2``: scratch of the widest layer."""
    G = sizes[0]
    n_in, n_out = sizes[1], sizes[2]
    wo = g * n_in * n_out
    bo = G * n_in * n_out + g * n_out
    for j in range(n_out):
        h[j] = w[bo + j]
    if onehot:
        r0 = wo + i0 * n_out
        for j in range(n_out):
            h[j] += w[r0 + j]
        if i1 >= 0:
            r1 = wo + i1 * n_out
            for j in range(n_out):
                h[j] += w[r1 + j]
    else:
        for i in range(f0.shape[0]):
            x = np.float32(f0[i])
            r = wo + i * n_out
            for j in range(n_out):
                h[j] += x * w[r + j]
        for i in range(f1.shape[0]):
            x = np.float32(f1[i])
            r = wo + (f0.shape[0] + i) * n_out
            for j in range(n_out):
                h[j] += x * w[r + j]
    off = G * (n_in * n_out + n_out)
    _upper_layers(w, sizes, g, act, off, h, h2, out)


@njit(cache=True, inline="always")
def _upper_layers(w, sizes, g, act, off, h, h2, out):
    """Layers 2.. of network ``g`` (the first of them at flat offset ``off``) on the first layer's
    pre-activation in ``h``; ``out[:]`` = the last layer's values.  The weight rows and the sums are
    slices: on flat indices LLVM kept the inner loop scalar (it could not rule out ``h2`` aliasing
    ``w``), on slices it is vectorised over the outputs, 5x faster on 64 x 64 (the same sums in the
    same order, so the values are bit for bit those of before)."""
    G = sizes[0]
    for layer in range(1, sizes.shape[0] - 2):
        n_in, n_out = sizes[layer + 1], sizes[layer + 2]
        wo = off + g * n_in * n_out
        bo = off + G * n_in * n_out + g * n_out
        acc = h2[:n_out]
        for j in range(n_out):
            acc[j] = w[bo + j]
        for i in range(n_in):
            x = _activate(h[i], act)
            row = w[wo + i * n_out:wo + (i + 1) * n_out]
            for j in range(n_out):
                acc[j] += x * row[j]
        for j in range(n_out):
            h[j] = acc[j]
        off += G * (n_in * n_out + n_out)
    for j in range(out.shape[0]):
        out[j] = h[j]


@njit(cache=True, inline="always")
def _q_value(q_w, q_sizes, g, act, onehot, own, k, s, h, h2, out):
    """``Q_k(s)`` of network ``g`` of the stacked buffer ``q_w``."""
    mlp_value(q_w, q_sizes, g, act, onehot, s, -1, own[k, s], own[k, s, :0], h, h2, out)


@njit(cache=True, inline="always")
def _trunk_value(t_w, t_sizes, g, act, onehot, own, other, n_states, k, sk, sl, h, h2, out):
    """``B_k(s_k, s_l)`` of network ``g``: one-hot inputs are ``s_k`` then ``n_states + s_l``."""
    mlp_value(t_w, t_sizes, g, act, onehot, sk, n_states + sl, own[k, sk], other[sl], h, h2, out)


@njit(cache=True)
def forward_scratch(sizes_a, sizes_b):
    """Work vectors of :func:`mlp_value` for networks of layer sizes ``sizes_a`` and ``sizes_b``: two of
    the widest layer and one of the four action values."""
    width_max = 0
    for i in range(sizes_a.shape[0]):
        width_max = max(width_max, sizes_a[i])
    for i in range(sizes_b.shape[0]):
        width_max = max(width_max, sizes_b[i])
    return np.empty(width_max, np.float32), np.empty(width_max, np.float32), np.empty(4, np.float32)


# ---------------------------------------------------------------------------------------------
# the CQ family: a segment of every trial


@njit(cache=True)
def cq_segments(
    nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
    sw_greedy, sw_pessimistic, sw_break_deadlock, sw_update_unaugmented,
    epsilon, t_crit, end_episode, step_budget, partner, tie_tol, offset_step, gamma, det_q, det_mu, det_effect,
    det_radius, q, er, er_n, w1_buf, w1_n,
    aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n, aug_n,
    w2_keys, w2_rows, w2_buf, w2_n, w2_used,
    ep, pos, active, prev_s, ret, rng, status,
    act, onehot, own, other, q_w, q_sizes, t_w, t_tgt_w, t_sizes, offsets, off_tgt, aug_tgt,
    rep_aug, rep_aug_n, rep_own, rep_own_n,
    out_steps, out_truncated, out_collisions, out_returns, out_aug,
):
    """Up to ``step_budget`` joint steps of every trial ``b`` whose ``status[b]`` is not FINISHED
    (docs/behaviour.md 5 steps 1-5, step 6 recorded into the replays).  ``status[b]`` becomes SEGMENT
    (budget reached), FINISHED (``end_episode`` episodes done) or NEED_AUG_ROWS / NEED_W2_ROWS (a
    table must grow before the trial can go on; call again after growing).  Every array has the
    trial (or network ``b * n + k``) first; ``partner`` is the tabular backend's code of the rule
    choosing among several matched pairs, ``tie_tol`` the ``tie_tolerance`` of ``Q_k``'s greedy action,
    ``offset_step`` the ``offset_td`` step of a matched pair's offset (0: none; :func:`_offset_td`);
    ``det_q`` the prelearned ``Q_k`` of ``detector=return`` (``[B, 0, S, 4]``: the reward detector),
    ``det_mu`` what the windows are tested against (``er``; zeros for ``return``) and ``det_effect`` the
    least effect (``deepcq.tabular.kernels.detector_value``), ``det_radius`` the ``detector_radius``."""
    h, h2, v = forward_scratch(q_sizes, t_sizes)
    v2 = np.empty(4, np.float32)
    n = pos.shape[1]
    scratch = loop_scratch(n)
    fresh = np.zeros((n, q.shape[2]), np.bool_)  # q[b, k, s] is Q_k(s) of this call's weights
    for b in range(pos.shape[0]):
        if status[b] == FINISHED or status[b] == SEGMENT:
            continue
        fresh[:] = False
        status[b] = _cq_segment_loop(
            nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
            sw_greedy, sw_pessimistic, sw_break_deadlock, sw_update_unaugmented, epsilon, t_crit, end_episode,
            step_budget, partner, tie_tol, offset_step, gamma, det_q[b], det_mu[b], det_effect, det_radius, q[b], er[b], er_n[b], w1_buf[b], w1_n[b], aug_keys[b],
            aug_rows[b], aug_q[b], aug_meta[b], aug_used[b], aug_state_n[b], aug_n[b], w2_keys[b], w2_rows[b],
            w2_buf[b], w2_n[b], w2_used[b],
            ep[b], pos[b], active[b], prev_s[b], ret[b], rng[b],
            act, onehot, own, other, b * n, q_w, q_sizes, t_w, t_tgt_w, t_sizes, offsets[b], off_tgt[b], aug_tgt[b],
            rep_aug[b * n: (b + 1) * n], rep_aug_n[b * n: (b + 1) * n], rep_own[b * n: (b + 1) * n],
            rep_own_n[b * n: (b + 1) * n],
            out_steps[b], out_truncated[b], out_collisions[b], out_returns[b], out_aug[b], scratch, h, h2, v, v2,
            fresh,
        )


@njit(cache=True, inline="always")
def _record(rep, rep_n, c0, c1, c2, c3, c4, c5, c6, c7):
    """Append one row to a ring buffer (columns beyond its width are dropped)."""
    i = rep_n[0] % rep.shape[0]
    rep_n[0] += 1
    rep[i, 0] = c0
    rep[i, 1] = c1
    rep[i, 2] = c2
    rep[i, 3] = c3
    rep[i, 4] = c4
    if rep.shape[1] > 5:
        rep[i, 5] = c5
        rep[i, 6] = c6
        rep[i, 7] = c7


@njit(cache=True, _nrt=False)
def _cq_segment_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        sw_greedy, sw_pessimistic, sw_break_deadlock, sw_update_unaugmented, epsilon, t_crit, end_episode, step_budget,
        partner, tie_tol, offset_step, gamma, det_q, det_mu, det_effect, det_radius, q, er, er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q,
        aug_meta, aug_used, aug_state_n, aug_n,
        w2_keys, w2_rows, w2_buf, w2_n, w2_used, ep, pos, active, prev_s, ret, rng,
        act, onehot, own, other, g0, q_w, q_sizes, t_w, t_tgt_w, t_sizes, offsets, off_tgt, aug_tgt,
        rep_aug, rep_aug_n, rep_own, rep_own_n,
        out_steps, out_truncated, out_collisions, out_returns, out_aug, scratch, h, h2, v, v2, fresh,
):
    n = pos.shape[0]
    n_states = q.shape[1]
    s, s_new, actions, acted, was_greedy, new_pos, reward, collided, scratch_i, scratch_b, n_match, match_agent, \
        match_row, codes = scratch
    det = (det_mu, det_q, det_effect, gamma, det_radius, cell_rc)
    while ep[EP_INDEX] < end_episode:
        if ep[EP_SEG] >= step_budget:
            return SEGMENT
        room, tgt = open_step(nbr, cell_rc, height, width, starts, target, random_placement, ep, pos, active, ret, rng,
                              s, aug_used, aug_q, aug_keys, w2_used, w2_buf, w2_keys)
        if room != FINISHED:
            return room
        # 1-2: matches, the values they need from the networks, actions
        for k in range(n):
            if not playing(k, active, acted, n_match, actions):
                continue
            find_matches(k, s, aug_keys, aug_rows, aug_state_n, n_states, n_match, match_agent, match_row)
            if sw_update_unaugmented and not fresh[k, s[k]]:  # Q_k is trained: its value now (also what a new
                # pair copies), once a call per state (the weights change only between calls)
                _q_value(q_w, q_sizes, g0 + k, act, onehot, own, k, s[k], h, h2, q[k, s[k]])
                fresh[k, s[k]] = True
            for m in range(n_match[k]):
                row = match_row[k, m]
                _trunk_value(t_w, t_sizes, g0 + k, act, onehot, own, other, n_states, k, s[k], s[match_agent[k, m]],
                             h, h2, v)
                for a in range(4):
                    aug_q[row, a] = v[a] + offsets[row, a]
            pick_action(k, s, q, aug_q, sw_greedy, epsilon, actions, was_greedy, n_match, match_row, rng,
                        partner, pos, cell_rc, det_mu, match_agent, aug_n, w2_keys, w2_rows, w2_buf, w2_n, tie_tol)
        done = take_step(nbr, cell_rc, height, width, goals, tgt, rewards, pos, active, actions, new_pos, reward,
                         collided, scratch_i, scratch_b, ep, s_new)
        ep[EP_SEG] += 1
        # 3-6: detection (opening pairs as copies of Q_k), and the transitions of the update
        for k in range(n):
            if not acted[k]:
                continue
            sk, a, r = s[k], actions[k], reward[k]
            opened = aug_used[0]
            terminal = observe(k, done, s, s_new, prev_s, actions, reward, active, was_greedy, ret, ep,
                               sw_break_deadlock, t_crit, q, det, er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q,
                               aug_meta, aug_used, aug_state_n, w2_keys, w2_rows, w2_buf, w2_n, w2_used)
            for row in range(opened, aug_used[0]):
                _set_offsets(row, aug_meta, aug_q, g0, t_w, t_tgt_w, t_sizes, act, onehot, own, other, n_states,
                             offsets, off_tgt, aug_tgt, h, h2, v)
            term = 1.0 if terminal else 0.0
            if n_match[k] > 0:
                for m in range(n_match[k]):
                    l = match_agent[k, m]
                    _record(rep_aug[k], rep_aug_n[k:k + 1], sk, s[l], a, r, s_new[k], s_new[l], term,
                            match_row[k, m])
                    if offset_step > 0.0:
                        _offset_td(match_row[k, m], a, r, terminal, k, s_new[k], s_new[l], offset_step, gamma,
                                   sw_pessimistic, sw_update_unaugmented, q, aug_q, aug_keys, aug_rows, offsets,
                                   g0, act, onehot, own, other, q_w, q_sizes, t_w, t_sizes, h, h2, v2)
            elif sw_update_unaugmented:
                _record(rep_own[k], rep_own_n[k:k + 1], sk, a, r, s_new[k], term, 0, 0, 0)
        e = close_step(done, max_steps, s, prev_s, ep, ret, out_steps, out_truncated, out_collisions, out_returns)
        if e >= 0:
            for i in range(n):
                c = 0
                for j in range(aug_state_n.shape[1]):
                    c += aug_state_n[i, j]
                out_aug[e, i] = c
    return FINISHED


@njit(cache=True, inline="always")
def _offset_td(row, a, r, terminal, k, sk2, sl2, step, gamma, sw_pessimistic, sw_update_unaugmented, q, aug_q,
               aug_keys, aug_rows, offsets, g0, act, onehot, own, other, q_w, q_sizes, t_w, t_sizes, h, h2, v):
    """``backend.offset_td``: the tabular update of docs/behaviour.md 5 step 6 applied at once to the
    matched pair's offset (``Q_aug = trunk + offset``), by ``step`` towards ``r + gamma max`` of the next
    pair's ``Q_aug`` (P, when open) or of ``Q_k(s'_k)``; the trunk goes on learning from replay."""
    target = r
    if not terminal:
        n_states = q.shape[1]
        nxt = sparse.lookup(aug_keys, aug_rows, aug_key(k, sk2, sl2, n_states)) if sw_pessimistic else -1
        if nxt >= 0:
            _trunk_value(t_w, t_sizes, g0 + k, act, onehot, own, other, n_states, k, sk2, sl2, h, h2, v)
            for b in range(4):
                v[b] += offsets[nxt, b]
        elif sw_update_unaugmented:  # Q_k is trained: its value now
            _q_value(q_w, q_sizes, g0 + k, act, onehot, own, k, sk2, h, h2, v)
        else:
            for b in range(4):
                v[b] = q[k, sk2, b]
        target = r + gamma * row_max(v)
    delta = step * (target - aug_q[row, a])
    offsets[row, a] += delta
    aug_q[row, a] += delta


@njit(cache=True, inline="always")
def _set_offsets(row, aug_meta, aug_q, g0, t_w, t_tgt_w, t_sizes, act, onehot, own, other, n_states,
                 offsets, off_tgt, aug_tgt, h, h2, v):
    """A pair just opened with ``aug_q[row] = Q_k(s_k)``: its offsets make the online and the target
    network output exactly that copy (docs/behaviour.md 5: a new pair starts as a copy of ``Q_k``)."""
    k, sk, sl = aug_meta[row, 0], aug_meta[row, 1], aug_meta[row, 2]
    _trunk_value(t_w, t_sizes, g0 + k, act, onehot, own, other, n_states, k, sk, sl, h, h2, v)
    for a in range(4):
        offsets[row, a] = aug_q[row, a] - v[a]
    _trunk_value(t_tgt_w, t_sizes, g0 + k, act, onehot, own, other, n_states, k, sk, sl, h, h2, v)
    for a in range(4):
        off_tgt[row, a] = aug_q[row, a] - v[a]
        aug_tgt[row, a] = aug_q[row, a]


@njit(cache=True)
def open_pair(k, sk, sl, q, aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n,
              act, onehot, own, other, g0, t_w, t_tgt_w, t_sizes, offsets, off_tgt, aug_tgt):
    """Open ``(s_k, s_l)`` of agent ``k`` of one trial by hand, as the detector would (``q[k, sk]`` must
    hold the current ``Q_k(s_k)``); the caller makes room first."""
    h, h2, v = forward_scratch(t_sizes, t_sizes)
    n_states = q.shape[1]
    row = aug_used[0]
    augment(k, sk, sl, n_states, q, aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n, 0, -1)
    _set_offsets(row, aug_meta, aug_q, g0, t_w, t_tgt_w, t_sizes, act, onehot, own, other, n_states,
                 offsets, off_tgt, aug_tgt, h, h2, v)


@njit(cache=True)
def aug_row(aug_keys, aug_rows, k, sk, sl, n_states):
    """Row of the open pair ``(s_k, s_l)`` of agent ``k``, or -1."""
    return sparse.lookup(aug_keys, aug_rows, aug_key(k, sk, sl, n_states))


@njit(cache=True)
def q_values(w, sizes, g, act, onehot, own, k, states, out):
    """``out[i] = Q(states[i])`` of network ``g`` (agent ``k``'s features)."""
    h, h2, _ = forward_scratch(sizes, sizes)
    for i in range(states.shape[0]):
        _q_value(w, sizes, g, act, onehot, own, k, states[i], h, h2, out[i])


@njit(cache=True)
def tabulate_pairs(n, t_w, t_sizes, b0, act, onehot, own, other, n_states, offsets, aug_meta, aug_used, out):
    """``out[b, row] = B_k(s_k, s_l) + offsets[b, row]`` at every open pair of every trial ``b`` (the
    hard target copy of ``Q_aug``, or its current values); trial ``b`` of these arrays is trial ``b0 + b``
    of the stacked networks."""
    h, h2, v = forward_scratch(t_sizes, t_sizes)
    for b in range(aug_used.shape[0]):
        for row in range(aug_used[b, 0]):
            k, sk, sl = aug_meta[b, row, 0], aug_meta[b, row, 1], aug_meta[b, row, 2]
            _trunk_value(t_w, t_sizes, (b0 + b) * n + k, act, onehot, own, other, n_states, k, sk, sl, h, h2, v)
            for a in range(4):
                out[b, row, a] = v[a] + offsets[b, row, a]


# ---------------------------------------------------------------------------------------------
# minibatches


@njit(cache=True)
def sample(rng, n, need, rep, rep_n, pre, pre_n, n_pre, sink, out_i, out_f, valid):
    """Draw ``out_i.shape[1]`` rows for every network ``g`` (agent ``g % n`` of trial ``g // n``) with the
    trial's stream: the first ``n_pre`` from the agent's kept prelearning rows ``pre[k, :pre_n[k]]``,
    the rest from the network's ring buffer, once it holds ``need`` rows (``valid[g]``; otherwise
    the rows are left pointing at state 0 and pair row ``sink``, and the caller weights them 0).
    ``out_i``: the integer columns (every column but reward and terminal), ``out_f``: r, terminal."""
    G, M = out_i.shape[0], out_i.shape[1]
    cols = rep.shape[2]
    for g in range(G):
        b, k = g // n, g % n
        size = min(rep_n[g], rep.shape[1])
        valid[g] = rep_n[g] >= need
        for m in range(M):
            if not valid[g]:
                for c in range(out_i.shape[2]):
                    out_i[g, m, c] = 0
                out_f[g, m, 0] = 0.0
                out_f[g, m, 1] = 1.0
                if cols > 5:
                    out_i[g, m, 5] = sink
                continue
            if m < n_pre:
                src = pre[k, rand_int(pre_n[k], rng[b])]
            else:
                src = rep[g, rand_int(size, rng[b])]
            if cols > 5:  # s, sl, a, r, s2, sl2, terminal, row
                out_i[g, m, 0] = int(src[0])
                out_i[g, m, 1] = int(src[1])
                out_i[g, m, 2] = int(src[2])
                out_i[g, m, 3] = int(src[4])
                out_i[g, m, 4] = int(src[5])
                out_i[g, m, 5] = int(src[7])
                out_f[g, m, 0] = src[3]
                out_f[g, m, 1] = src[6]
            else:  # s, a, r, s2, terminal
                out_i[g, m, 0] = int(src[0])
                out_i[g, m, 1] = int(src[1])
                out_i[g, m, 2] = int(src[3])
                out_f[g, m, 0] = src[2]
                out_f[g, m, 1] = src[4]


@njit(cache=True)
def next_rows(n, aug_keys, aug_rows, n_states, next_pairs, terminal, sink, out):
    """Pessimistic targets: the row of the pair ``next_pairs[g, m] = (s'_k, s'_l)`` of each sampled
    augmented transition, looked up when it is replayed (``sink`` where it is not open or the
    transition is terminal)."""
    for g in range(next_pairs.shape[0]):
        b, k = g // n, g % n
        for m in range(next_pairs.shape[1]):
            row = -1
            if not terminal[g, m]:
                row = sparse.lookup(aug_keys[b], aug_rows[b], aug_key(k, next_pairs[g, m, 0], next_pairs[g, m, 1],
                                                                    n_states))
            out[g, m] = sink if row < 0 else row


# ---------------------------------------------------------------------------------------------
# DQN acting of the torch prelearning engine (one agent), and the joint step the baselines' loops share


@njit(cache=True, inline="always")
def _baseline_step(nbr, cell_rc, height, width, goals, tgt, rewards, ep, pos, active, ret, actions, s, acted, new_pos,
                   reward, collided, scratch_i, scratch_b):
    """One joint step of the baselines' loops: who acted, the move, the step counts, the new local
    states ``s``, collisions and returns.  Returns whether the episode ended."""
    n = pos.shape[0]
    for i in range(n):
        acted[i] = active[i]
    done = joint_step_into(nbr, cell_rc, goals, tgt, rewards, pos, active, actions, new_pos, reward, collided,
                           scratch_i, scratch_b)
    ep[EP_T] += 1
    ep[EP_SEG] += 1
    for i in range(n):
        s[i] = local_state(cell_rc, height, width, pos[i], tgt)
        if collided[i]:
            ep[EP_COLLISIONS] += 1
        ret[i] += reward[i]
    return done


@njit(cache=True)
def base_segment(
    nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
    epsilon, end_episode, step_budget, q, valid, missing, n_missing,
    ep, pos, active, ret, tr, n_tr,
    out_steps, out_truncated, out_collisions, out_returns,
):
    """DQN acting of the torch prelearning engine: the agent of a single-agent game, epsilon-greedy
    on ``q[0, s]``, its network's cached values at local state ``s``.  Where ``valid[s]`` is False the
    loop returns NEED_VALUES *before* drawing any random number, with the state in ``missing``, and is
    called again once the learner has filled it.  Transitions: agent (0), state, action, reward, next
    state, terminal.
    """
    return _base_segment_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        epsilon, end_episode, step_budget, q, valid, missing, n_missing,
        ep, pos, active, ret, tr, n_tr, out_steps, out_truncated, out_collisions, out_returns, loop_scratch(pos.shape[0]),
        no_stream(),
    )


@njit(cache=True, _nrt=False)
def _base_segment_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        epsilon, end_episode, step_budget, q, valid, missing, n_missing,
        ep, pos, active, ret, tr, n_tr, out_steps, out_truncated, out_collisions, out_returns, scratch, rng,
):
    s, s_old, actions, acted, _, new_pos, reward, collided, scratch_i, scratch_b, _, _, _, _ = scratch
    while ep[EP_INDEX] < end_episode:
        if ep[EP_SEG] >= step_budget:
            return SEGMENT
        begin_episode(nbr, starts, target, random_placement, ep, pos, active, ret, rng)
        tgt = ep[EP_TARGET]
        s_old[0] = local_state(cell_rc, height, width, pos[0], tgt)
        n_missing[0] = 0
        if not valid[s_old[0]]:
            missing[0] = s_old[0]
            n_missing[0] = 1
            return NEED_VALUES
        baseline_actions(0, q, s_old, epsilon, actions, rng)
        done = _baseline_step(nbr, cell_rc, height, width, goals, tgt, rewards, ep, pos, active, ret, actions, s,
                              acted, new_pos, reward, collided, scratch_i, scratch_b)
        if acted[0]:
            t = n_tr[0]
            n_tr[0] += 1
            tr[t, 0] = 0
            tr[t, 1] = s_old[0]
            tr[t, 2] = actions[0]
            tr[t, 3] = reward[0]
            tr[t, 4] = s[0]
            tr[t, 5] = 1.0 if (done or not active[0]) else 0.0
        finish_episode(done, max_steps, ep, ret, out_steps, out_truncated, out_collisions, out_returns)
    return FINISHED


# ---------------------------------------------------------------------------------------------
# the baselines with networks: a segment of every trial of a batch


@njit(cache=True)  # called, not inlined: each inlined copy cost the loops that use it seconds of compile
def _blocks_value(w, sizes, g, act, onehot, own, agent, states, n_states, h, h2, out):
    """``out[:] = net_g(x)`` for an input of one block per local state ``states[i]``: one-hot at row
    ``i * n_states + states[i]``, or the features ``own[agent, states[0]]`` (``agent`` >= 0, one block)
    or ``own[i, states[i]]`` (``agent`` -1) concatenated.  The arithmetic of the torch forward."""
    G = sizes[0]
    n_in, n_out = sizes[1], sizes[2]
    wo = g * n_in * n_out
    for j in range(n_out):
        h[j] = w[G * n_in * n_out + g * n_out + j]
    F = own.shape[2]
    for blk in range(states.shape[0]):
        if onehot:
            r = wo + (blk * n_states + states[blk]) * n_out
            for j in range(n_out):
                h[j] += w[r + j]
            continue
        f = own[agent if agent >= 0 else blk, states[blk]]
        for i in range(F):
            x = np.float32(f[i])
            r = wo + (blk * F + i) * n_out
            for j in range(n_out):
                h[j] += x * w[r + j]
    _upper_layers(w, sizes, g, act, G * (n_in * n_out + n_out), h, h2, out)


@njit(cache=True)
def base_segments(
    nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
    mode, epsilon, end_episode, step_budget, act, onehot, own, w, sizes,
    rep, rep_n, ep, pos, active, ret, rng, status,
    out_steps, out_truncated, out_collisions, out_returns,
):
    """Up to ``step_budget`` joint steps of every trial ``b`` of independent (``mode`` 0), JSQ (1) or
    JSAQ (2) DQN whose ``status[b]`` is not FINISHED; ``status[b]`` becomes SEGMENT or FINISHED.
    Greedy actions come from the networks' current weights ``w`` (network ``b * T + t``: table ``t``
    of trial ``b``, ``T`` the agents, or 1 for JSAQ), evaluated only where a greedy choice needs them;
    each trial draws from its own stream ``rng[b]``.  Transitions go to the networks' ring buffers
    ``rep``: the local states of the network's input blocks (its agent's, or every agent's), the
    action (JSAQ: joint), the reward (JSAQ: the agents' mean), the next states, terminal
    (:func:`_base_record`)."""
    h, h2, _ = forward_scratch(sizes, sizes)
    v = np.empty(sizes[sizes.shape[0] - 1], np.float32)
    n = pos.shape[1]
    T = 1 if mode == 2 else n
    scratch = loop_scratch(n)
    for b in range(pos.shape[0]):
        if status[b] == FINISHED or status[b] == SEGMENT:
            continue
        status[b] = _base_batch_loop(
            nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
            mode, epsilon, end_episode, step_budget, act, onehot, own, w, sizes, b * T,
            rep[b * T: (b + 1) * T], rep_n[b * T: (b + 1) * T], ep[b], pos[b], active[b], ret[b], rng[b],
            out_steps[b], out_truncated[b], out_collisions[b], out_returns[b], scratch, h, h2, v,
        )


@njit(cache=True, inline="always")
def _base_record(rep, rep_n, first, nb, s, a, r, s2, terminal):
    """Append ``s[first:first + nb], a, r, s2[first:first + nb], terminal`` to a ring buffer (``2 nb + 3``
    columns)."""
    i = rep_n[0] % rep.shape[0]
    rep_n[0] += 1
    for j in range(nb):
        rep[i, j] = s[first + j]
        rep[i, nb + 2 + j] = s2[first + j]
    rep[i, nb] = a
    rep[i, nb + 1] = r
    rep[i, 2 * nb + 2] = terminal


@njit(cache=True, _nrt=False)
def _base_batch_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        mode, epsilon, end_episode, step_budget, act, onehot, own, w, sizes, g0,
        rep, rep_n, ep, pos, active, ret, rng, out_steps, out_truncated, out_collisions, out_returns, scratch,
        h, h2, v,
):
    n = pos.shape[0]
    n_states = own.shape[1]
    s, s_old, actions, acted, _, new_pos, reward, collided, scratch_i, scratch_b, _, _, _, _ = scratch
    v4 = v[:4]
    while ep[EP_INDEX] < end_episode:
        if ep[EP_SEG] >= step_budget:
            return SEGMENT
        begin_episode(nbr, starts, target, random_placement, ep, pos, active, ret, rng)
        tgt = ep[EP_TARGET]
        for i in range(n):
            s_old[i] = local_state(cell_rc, height, width, pos[i], tgt)
        ja = -1
        if mode == 2:  # one joint action of the joint state, as baseline_actions draws it
            if uniform(rng) < epsilon:
                ja = rand_int(v.shape[0], rng)
            else:
                _blocks_value(w, sizes, g0, act, onehot, own, -1, s_old, n_states, h, h2, v)
                ja = greedy(v)
            rest = ja
            for i in range(n):
                actions[i] = rest % 4
                rest //= 4
        else:
            for k in range(n):
                if uniform(rng) < epsilon:
                    actions[k] = rand_int(4, rng)
                    continue
                if mode == 0:
                    _blocks_value(w, sizes, g0 + k, act, onehot, own, k, s_old[k:k + 1], n_states, h, h2, v4)
                else:
                    _blocks_value(w, sizes, g0 + k, act, onehot, own, -1, s_old, n_states, h, h2, v4)
                actions[k] = greedy(v4)
        done = _baseline_step(nbr, cell_rc, height, width, goals, tgt, rewards, ep, pos, active, ret, actions, s,
                              acted, new_pos, reward, collided, scratch_i, scratch_b)
        if mode == 2:
            r = 0.0
            for i in range(n):
                r += reward[i]
            _base_record(rep[0], rep_n[0:1], 0, n, s_old, ja, r / n, s, 1.0 if done else 0.0)
        else:
            for k in range(n):
                if acted[k]:
                    _base_record(rep[k], rep_n[k:k + 1], k if mode == 0 else 0, 1 if mode == 0 else n, s_old,
                                 actions[k], reward[k], s, 1.0 if (done or not active[k]) else 0.0)
        finish_episode(done, max_steps, ep, ret, out_steps, out_truncated, out_collisions, out_returns)
    return FINISHED


@njit(cache=True)
def sample_rows(rng, per_trial, need, rep, rep_n, out, valid):
    """``out[g]``: ``out.shape[1]`` rows drawn uniformly, with replacement, from network ``g``'s ring
    buffer with the stream of its trial ``g // per_trial``, once the buffer holds ``need`` rows
    (``valid[g]``; otherwise zeros, which the caller weights 0)."""
    G, M, C = out.shape
    for g in range(G):
        size = min(rep_n[g], rep.shape[1])
        valid[g] = rep_n[g] >= need
        for m in range(M):
            if valid[g]:
                src = rep[g, rand_int(size, rng[g // per_trial])]
                for c in range(C):
                    out[g, m, c] = src[c]
            else:
                for c in range(C):
                    out[g, m, c] = 0.0

numba_cache.restore(_previous_cache)
