"""Compiled acting loops of the neural backend: run a few joint steps on cached network values.

Between two training steps the networks do not change, so acting only needs their values at the
states met; the learner keeps them in plain arrays (``q``, ``aug_q``) refreshed after each training
step, and these loops run the environment, the detector and the bookkeeping of BEHAVIOUR.md 5 in
compiled code, returning after ``step_budget`` joint steps with the transitions to learn from.
They mirror :func:`deepcq.tabular.kernels.cq_run` line by line, with the table updates replaced by
transition records, and call the one implementation of the rules, :func:`deepcq.envs.dynamics.joint_step_into`
(with preallocated scratch, as the tabular loops).  Like those, each loop proper is compiled without
reference counting (``_nrt=False``) behind a wrapper that allocates its work arrays.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from deepcq import numba_cache
from deepcq.detector import push, significant
from deepcq.envs.dynamics import joint_step_into, local_state
from deepcq.tabular import sparse
from deepcq.tabular.kernels import (_augment, begin_episode, choose_action, detect, finish_episode, greedy,
                                    loop_scratch, rand_int, seed_rng, table_room)
from deepcq.tabular.kernels import _aug_key as aug_key

__all__ = ["seed_rng", "_augment"]  # re-exported for the learner

_previous_cache = numba_cache.key_on(__name__, "deepcq.detector", "deepcq.envs.dynamics", "deepcq.tabular.sparse",
                                     "deepcq.tabular.kernels")

FINISHED, NEED_AUG_ROWS, NEED_W2_ROWS, SEGMENT, NEED_VALUES = 0, 1, 2, 3, 4
EP_INDEX, EP_T, EP_RUNNING, EP_TARGET, EP_COLLISIONS, EP_HAS_PREV, EP_SEG = range(7)
EP_SIZE = 7
# columns of the transition records
AUG_COLS = ("agent", "s", "sl", "a", "r", "s2", "sl2", "terminal")
OWN_COLS = ("agent", "s", "a", "r", "s2", "terminal")


@njit(cache=True)
def aug_row(aug_keys, aug_rows, k, sk, sl, n_states):
    """Row of the open pair ``(s_k, s_l)`` of agent ``k``, or -1."""
    return sparse.lookup(aug_keys, aug_rows, aug_key(k, sk, sl, n_states))


@njit(cache=True)
def aug_rows_of(aug_keys, aug_rows, k, sk, sl, n_states, out):
    """``out[i]`` = row of pair ``(sk[i], sl[i])`` of agent ``k[i]``, or -1 (batched lookups for training)."""
    for i in range(sk.shape[0]):
        out[i] = sparse.lookup(aug_keys, aug_rows, aug_key(k[i], sk[i], sl[i], n_states))


@njit(cache=True)
def cq_segment(
    nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
    sw_greedy, sw_pessimistic, sw_break_deadlock, sw_update_unaugmented,
    epsilon, t_crit, end_episode, step_budget,
    q, er, er_n, w1_buf, w1_n,
    aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n,
    w2_keys, w2_rows, w2_buf, w2_n, w2_used,
    ep, pos, active, prev_s, ret,
    tr_aug, n_tr_aug, tr_own, n_tr_own,
    out_steps, out_truncated, out_collisions, out_returns, out_aug,
):
    """CQ-family acting and detection (BEHAVIOUR.md 5, steps 1-5) for ``step_budget`` joint steps;
    step 6 (the update) is recorded as transitions: one per match into ``tr_aug``, and with wU one
    into ``tr_own`` when there was no match."""
    return _cq_segment_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        sw_greedy, sw_pessimistic, sw_break_deadlock, sw_update_unaugmented, epsilon, t_crit, end_episode, step_budget,
        q, er, er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n,
        w2_keys, w2_rows, w2_buf, w2_n, w2_used, ep, pos, active, prev_s, ret,
        tr_aug, n_tr_aug, tr_own, n_tr_own, out_steps, out_truncated, out_collisions, out_returns, out_aug, loop_scratch(pos.shape[0]),
    )


@njit(cache=True, _nrt=False)
def _cq_segment_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        sw_greedy, sw_pessimistic, sw_break_deadlock, sw_update_unaugmented, epsilon, t_crit, end_episode, step_budget,
        q, er, er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n,
        w2_keys, w2_rows, w2_buf, w2_n, w2_used, ep, pos, active, prev_s, ret,
        tr_aug, n_tr_aug, tr_own, n_tr_own, out_steps, out_truncated, out_collisions, out_returns, out_aug, scratch,
):
    n = pos.shape[0]
    s, s_new, actions, acted, was_greedy, new_pos, reward, collided, scratch_i, scratch_b, n_match, match_agent, \
        match_row, codes = scratch
    while ep[EP_INDEX] < end_episode:
        if ep[EP_SEG] >= step_budget:
            return SEGMENT
        room = table_room(n, aug_used, aug_q, aug_keys, w2_used, w2_buf, w2_keys)
        if room != FINISHED:
            return room
        begin_episode(nbr, starts, target, random_placement, ep, pos, active, ret)
        tgt = ep[EP_TARGET]
        for i in range(n):
            s[i] = local_state(cell_rc, height, width, pos[i], tgt)
        # 1-2: matches and actions
        for k in range(n):
            acted[k] = active[k]
            n_match[k] = 0
            if not active[k]:
                actions[k] = 0
                continue
            choose_action(k, s, q, aug_keys, aug_rows, aug_q, aug_state_n, sw_greedy, epsilon, actions, was_greedy,
                          n_match, match_agent, match_row)
        done = joint_step_into(nbr, cell_rc, goals, tgt, rewards, pos, active, actions, new_pos, reward, collided,
                               scratch_i, scratch_b)
        ep[EP_T] += 1
        ep[EP_SEG] += 1
        for i in range(n):
            s_new[i] = local_state(cell_rc, height, width, pos[i], tgt)
            if collided[i]:
                ep[EP_COLLISIONS] += 1
        # 3-6: detection, and the transitions of the update
        for k in range(n):
            if not acted[k]:
                continue
            sk, a, r = s[k], actions[k], reward[k]
            ret[k] += r
            terminal = done or not active[k]
            detect(k, a, r, terminal, s, s_new, prev_s, ep[EP_HAS_PREV] == 1, was_greedy[k], sw_break_deadlock, t_crit,
                   ep[EP_INDEX], q, er, er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q, aug_meta, aug_used,
                   aug_state_n, w2_keys, w2_rows, w2_buf, w2_n, w2_used)
            # 6: the update, as transitions for the replay
            if n_match[k] > 0:
                for m in range(n_match[k]):
                    l = match_agent[k, m]
                    i = n_tr_aug[0]
                    n_tr_aug[0] += 1
                    tr_aug[i, 0] = k
                    tr_aug[i, 1] = sk
                    tr_aug[i, 2] = s[l]
                    tr_aug[i, 3] = a
                    tr_aug[i, 4] = r
                    tr_aug[i, 5] = s_new[k]
                    tr_aug[i, 6] = s_new[l]
                    tr_aug[i, 7] = 1.0 if terminal else 0.0
            elif sw_update_unaugmented:
                i = n_tr_own[0]
                n_tr_own[0] += 1
                tr_own[i, 0] = k
                tr_own[i, 1] = sk
                tr_own[i, 2] = a
                tr_own[i, 3] = r
                tr_own[i, 4] = s_new[k]
                tr_own[i, 5] = 1.0 if terminal else 0.0
        for i in range(n):
            prev_s[i] = s[i]
        ep[EP_HAS_PREV] = 1
        e = finish_episode(done, max_steps, ep, ret, out_steps, out_truncated, out_collisions, out_returns)
        if e >= 0:
            for i in range(n):
                c = 0
                for j in range(aug_state_n.shape[1]):
                    c += aug_state_n[i, j]
                out_aug[e, i] = c
    return FINISHED


@njit(cache=True, inline="always")
def joint_code(s, base):
    c = 0
    for i in range(s.shape[0] - 1, -1, -1):
        c = c * base + s[i]
    return c


@njit(cache=True)
def base_segment(
    nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
    mode, epsilon, end_episode, step_budget, base, q, valid, missing, n_missing,
    ep, pos, active, ret, tr, n_tr,
    out_steps, out_truncated, out_collisions, out_returns,
):
    """Plain DQN acting: independent (mode 0, also prelearning with one agent), JSQ (1), JSAQ (2).

    ``q[t, code]`` caches the values of table ``t`` (agent, or 0 for JSAQ) at input ``code`` (the local
    state, or the joint code of the local states in base ``base``); where ``valid[code]`` is False the
    loop returns NEED_VALUES *before* drawing any random number, with the codes in ``missing``, and is
    called again once the learner has filled them.  Transitions: agent, code, action, reward, next
    code, terminal (JSAQ: joint action, mean reward, terminal = episode end).
    """
    return _base_segment_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        mode, epsilon, end_episode, step_budget, base, q, valid, missing, n_missing,
        ep, pos, active, ret, tr, n_tr, out_steps, out_truncated, out_collisions, out_returns, loop_scratch(pos.shape[0]),
    )


@njit(cache=True, _nrt=False)
def _base_segment_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        mode, epsilon, end_episode, step_budget, base, q, valid, missing, n_missing,
        ep, pos, active, ret, tr, n_tr, out_steps, out_truncated, out_collisions, out_returns, scratch,
):
    n = pos.shape[0]
    s, s_new, actions, acted, was_greedy, new_pos, reward, collided, scratch_i, scratch_b, n_match, match_agent, \
        match_row, codes = scratch
    while ep[EP_INDEX] < end_episode:
        if ep[EP_SEG] >= step_budget:
            return SEGMENT
        begin_episode(nbr, starts, target, random_placement, ep, pos, active, ret)
        tgt = ep[EP_TARGET]
        for i in range(n):
            s[i] = local_state(cell_rc, height, width, pos[i], tgt)
        if mode == 0:
            for i in range(n):
                codes[i] = s[i]
        else:
            j = joint_code(s, base)
            for i in range(n):
                codes[i] = j
        n_missing[0] = 0
        for i in range(n):
            if not valid[codes[i]]:
                dup = False
                for m in range(n_missing[0]):
                    if missing[m] == codes[i]:
                        dup = True
                if not dup:
                    missing[n_missing[0]] = codes[i]
                    n_missing[0] += 1
        if n_missing[0] > 0:
            return NEED_VALUES
        ja = 0
        if mode == 2:
            if np.random.random() < epsilon:
                ja = rand_int(q.shape[2])
            else:
                ja = greedy(q[0, codes[0]])
            rest = ja
            for i in range(n):
                actions[i] = rest % 4
                rest //= 4
        else:
            for k in range(n):
                if np.random.random() < epsilon:
                    actions[k] = rand_int(4)
                else:
                    actions[k] = greedy(q[k, codes[k]])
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
        j2 = joint_code(s, base)
        if mode == 2:
            r = 0.0
            for i in range(n):
                r += reward[i]
            t = n_tr[0]
            n_tr[0] += 1
            tr[t, 0] = 0
            tr[t, 1] = codes[0]
            tr[t, 2] = ja
            tr[t, 3] = r / n
            tr[t, 4] = j2
            tr[t, 5] = 1.0 if done else 0.0
        else:
            for k in range(n):
                if not acted[k]:
                    continue
                t = n_tr[0]
                n_tr[0] += 1
                tr[t, 0] = k
                tr[t, 1] = codes[k]
                tr[t, 2] = actions[k]
                tr[t, 3] = reward[k]
                tr[t, 4] = s[k] if mode == 0 else j2
                tr[t, 5] = 1.0 if (done or not active[k]) else 0.0
        finish_episode(done, max_steps, ep, ret, out_steps, out_truncated, out_collisions, out_returns)
    return FINISHED


numba_cache.restore(_previous_cache)
