"""Compiled training loops: prelearning, the CQ family, and the three baselines.

Each loop is one readable function over plain arrays (numba cannot take objects), calling the one
implementation of the rules in :mod:`deepcq.envs.dynamics`.  Random numbers come from numba's
generator (``np.random.random`` only), seeded by :func:`seed_rng`, so a seed gives bit-identical
results.  The multi-agent loops keep their whole episode state in arrays so that they can return
mid-episode when a sparse table needs to grow and be called again to continue.

Speed: every loop is a thin wrapper that allocates its work arrays and calls the loop proper,
compiled with ``_nrt=False`` (no reference counting) and with the helpers inlined
(``inline="always"``).  With numba's reference counting each array view and each call paid atomic
increments and decrements, which took about two thirds of the time of a joint step; without them
the loops run several times faster with bit-identical results (figures in docs/learners.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from deepcq import numba_cache
from deepcq.detector import push, significant, t_statistic
from deepcq.envs.dynamics import joint_step_into, local_state
from deepcq.streams import no_stream, uniform
from deepcq.tabular import sparse


_previous_cache = numba_cache.key_on(__name__, "deepcq.detector", "deepcq.envs.dynamics", "deepcq.tabular.sparse",
                                     "deepcq.streams")

# status codes of the multi-agent loops
FINISHED, NEED_AUG_ROWS, NEED_W2_ROWS = 0, 1, 2
# episode-state slots
EP_INDEX, EP_T, EP_RUNNING, EP_TARGET, EP_COLLISIONS, EP_HAS_PREV = range(6)
EP_SIZE = 6
# how an augmented pair came about (for the thesis's Fig. 4.7)
BY_COLLISION, BY_WAITING, BY_DEADLOCK = 1, 2, 3
# which matched pair an agent acts on (``partner``, docs/behaviour.md 5 step 2): codes of deepcq.params.PARTNERS
RANDOM, NEAREST, SIGNIFICANT, EXPERIENCED = range(4)


@njit(cache=True)
def seed_rng(seed):
    np.random.seed(seed)


@njit(cache=True, inline="always")
def greedy(q):
    """Lowest action index among the maxima (numpy argmax semantics)."""
    best = 0
    for a in range(1, q.shape[0]):
        if q[a] > q[best]:
            best = a
    return best


@njit(cache=True, inline="always")
def greedy_within(q, tol):
    """Lowest action index among those within ``tol`` of the maximum (``tol`` 0: :func:`greedy`)."""
    if tol <= 0.0:
        return greedy(q)
    top = q[greedy(q)]
    for a in range(q.shape[0]):
        if q[a] >= top - tol:
            return a
    return 0


@njit(cache=True, inline="always")
def row_max(q):
    """The largest action value (``np.max`` needs reference counting in some layouts)."""
    best = q[0]
    for a in range(1, q.shape[0]):
        if q[a] > best:
            best = q[a]
    return best


@njit(cache=True, inline="always")
def rand_int(n, rng):
    return min(int(uniform(rng) * n), n - 1)


@njit(cache=True)
def loop_scratch(n):
    """Work arrays of one joint step of ``n`` agents, allocated outside the no-refcount loops:
    ``s, s_new, actions, acted, was_greedy, new_pos, reward, collided, scratch_i, scratch_b, n_match,
    match_agent, match_row, codes``."""
    return (np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.bool_),
            np.empty(n, np.bool_), np.empty(n, np.int64), np.empty(n, np.float64), np.empty(n, np.bool_),
            np.empty(n, np.int64), np.empty((4, n), np.bool_), np.zeros(n, np.int64), np.empty((n, n), np.int64),
            np.empty((n, n), np.int64), np.empty(n, np.int64))


@njit(cache=True, inline="always")
def place_random(n_cells, pos, rng):
    """Agents and target on distinct random cells; returns the target cell."""
    n = pos.shape[0]
    k = 0
    while k <= n:
        c = rand_int(n_cells, rng)
        clash = False
        for j in range(k):
            if pos[j] == c:
                clash = True
        if k < n and not clash:
            pos[k] = c
            k += 1
        elif k == n and not clash:
            return c
    return -1


@njit(cache=True, inline="always")
def start_episode(nbr, starts, target, random_placement, pos, active, rng):
    """Reset positions; returns the episode's target cell."""
    for i in range(pos.shape[0]):
        active[i] = True
    if random_placement:
        return place_random(nbr.shape[0], pos, rng)
    for i in range(pos.shape[0]):
        pos[i] = starts[i]
    return target


@njit(cache=True)
def prelearn(nbr, cell_rc, height, width, start, goal, target, random_placement, rewards, max_steps,
             episodes, epsilon, alpha, gamma, q, er_buf, er_n, steps_out):
    """Single-agent Q-learning (docs/behaviour.md 4), recording the last rewards of every (s, a)."""
    _prelearn_loop(nbr, cell_rc, height, width, np.full(1, start, np.int64), np.full(1, goal, np.int64), target,
                   random_placement, rewards, max_steps, episodes, epsilon, alpha, gamma, q, er_buf, er_n, steps_out,
                   np.empty(1, np.int64), np.empty(1, np.bool_), loop_scratch(np.int64(1)), no_stream())


@njit(cache=True, _nrt=False)
def _prelearn_loop(nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
                   episodes, epsilon, alpha, gamma, q, er_buf, er_n, steps_out, pos, active, scratch, rng):
    actions, new_pos, reward, collided, scratch_i, scratch_b = scratch[2], scratch[5], scratch[6], scratch[7], scratch[8], scratch[9]
    n_actions = q.shape[1]
    for ep in range(episodes):
        tgt = start_episode(nbr, starts, target, random_placement, pos, active, rng)
        t = 0
        while True:
            s = local_state(cell_rc, height, width, pos[0], tgt)
            if uniform(rng) < epsilon:
                a = rand_int(n_actions, rng)
            else:
                a = greedy(q[s])
            actions[0] = a
            done = joint_step_into(nbr, cell_rc, goals, tgt, rewards, pos, active, actions, new_pos, reward, collided,
                                   scratch_i, scratch_b)
            t += 1
            r = reward[0]
            row = s * n_actions + a
            push(er_buf, er_n, row, r)
            s2 = local_state(cell_rc, height, width, pos[0], tgt)
            target_value = r if done else r + gamma * row_max(q[s2])
            q[s, a] += alpha * (target_value - q[s, a])
            if done or t >= max_steps:
                break
        steps_out[ep] = t


@njit(cache=True, inline="always")
def aug_key(k, sk, sl, n_states):
    return (k * n_states + sk) * n_states + sl


@njit(cache=True, inline="always")
def w2_key(k, sk, a, sl, n_states, n_actions):
    """Key of agent ``k``'s stage-2 window of action ``a`` at ``(s_k, s_l)``."""
    return ((k * n_states + sk) * n_actions + a) * n_states + sl


@njit(cache=True, inline="always")
def augment(k, sk, sl, n_states, q, aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n, cause, t_episode):
    """Open the pair ``(s_k, s_l)`` of agent ``k``: its Q-values start as a copy of ``Q_k(s_k)``."""
    row = aug_used[0]
    aug_used[0] += 1
    sparse.insert(aug_keys, aug_rows, aug_key(k, sk, sl, n_states), row)
    for a in range(q.shape[2]):
        aug_q[row, a] = q[k, sk, a]
    aug_meta[row, 0] = k
    aug_meta[row, 1] = sk
    aug_meta[row, 2] = sl
    aug_meta[row, 3] = cause
    aug_meta[row, 4] = t_episode
    aug_state_n[k, sk] += 1


@njit(cache=True, inline="always")
def table_room(n, aug_used, aug_q, aug_keys, w2_used, w2_buf, w2_keys):
    """FINISHED if one more step fits the sparse tables, else which one must grow first.

    The most rows one step can open: a stage-2 window and a pair per (k, l), plus BD."""
    if aug_used[0] + n * n + n > aug_q.shape[0] or 2 * (aug_used[0] + n * n + n) > aug_keys.shape[0]:
        return NEED_AUG_ROWS
    if w2_used[0] + n * n > w2_buf.shape[0] or 2 * (w2_used[0] + n * n) > w2_keys.shape[0]:
        return NEED_W2_ROWS
    return FINISHED


@njit(cache=True, inline="always")
def begin_episode(nbr, starts, target, random_placement, ep, pos, active, ret, rng):
    """Start a new episode in the episode state ``ep`` unless one is running."""
    if ep[EP_RUNNING] == 0:
        ep[EP_TARGET] = start_episode(nbr, starts, target, random_placement, pos, active, rng)
        ep[EP_T] = 0
        ep[EP_COLLISIONS] = 0
        ep[EP_HAS_PREV] = 0
        ep[EP_RUNNING] = 1
        for i in range(ret.shape[0]):
            ret[i] = 0.0


@njit(cache=True, inline="always")
def finish_episode(done, max_steps, ep, ret, out_steps, out_truncated, out_collisions, out_returns):
    """Record the episode if it ended (or hit the cap); returns its index, or -1 while it goes on."""
    if not done and ep[EP_T] < max_steps:
        return -1
    e = ep[EP_INDEX]
    out_steps[e] = ep[EP_T]
    out_truncated[e] = not done
    out_collisions[e] = ep[EP_COLLISIONS]
    for i in range(ret.shape[0]):
        out_returns[e, i] = ret[i]
    ep[EP_RUNNING] = 0
    ep[EP_INDEX] += 1
    return e


@njit(cache=True, inline="always")
def find_matches(k, s, aug_keys, aug_rows, aug_state_n, n_states, n_match, match_agent, match_row):
    """docs/behaviour.md 5 step 1 for a playing agent ``k``: the other agents whose local state makes an
    augmented pair with ``s_k`` (one per distinct ``s_l``), and the pairs' rows."""
    n = s.shape[0]
    n_match[k] = 0
    if aug_state_n[k, s[k]] > 0:
        for l in range(n):
            if l == k:
                continue
            dup = False
            for m in range(n_match[k]):
                if s[match_agent[k, m]] == s[l]:
                    dup = True
            if dup:
                continue
            row = sparse.lookup(aug_keys, aug_rows, aug_key(k, s[k], s[l], n_states))
            if row >= 0:
                match_agent[k, n_match[k]] = l
                match_row[k, n_match[k]] = row
                n_match[k] += 1


@njit(cache=True, inline="always")
def partner_score(partner, k, m, s, pos, cell_rc, er, match_agent, match_row, aug_n, w2_keys, w2_rows, w2_buf, w2_n):
    """How strongly rule ``partner`` prefers agent ``k``'s match ``m`` (docs/behaviour.md 5 step 2):
    ``(primary, tie-break)``, higher first.  NEAREST: minus the Manhattan distance to the matched agent;
    EXPERIENCED: the pair's updates so far; SIGNIFICANT: the largest ``|t|`` over the actions of the
    pair's full stage-2 windows, then the largest ``|mean - ER|`` (a constant window has ``|t| = inf``),
    ``(-1, -1)`` for a pair with none (opened by BD or by hand)."""
    l = match_agent[k, m]
    if partner == NEAREST:
        a, b = pos[k], pos[l]
        return -float(abs(cell_rc[a, 0] - cell_rc[b, 0]) + abs(cell_rc[a, 1] - cell_rc[b, 1])), 0.0
    if partner == EXPERIENCED:
        return float(aug_n[match_row[k, m]]), 0.0
    n_states, n_actions = er.shape[1], er.shape[2]
    best_t, best_effect = -1.0, -1.0
    for a in range(n_actions):
        row2 = sparse.lookup(w2_keys, w2_rows, w2_key(k, s[k], a, s[l], n_states, n_actions))
        if row2 < 0 or w2_n[row2] < w2_buf.shape[1]:
            continue
        t = t_statistic(w2_buf[row2], er[k, s[k], a])
        t = 0.0 if np.isnan(t) else abs(t)
        mean = 0.0
        for i in range(w2_buf.shape[1]):
            mean += w2_buf[row2, i]
        effect = abs(mean / w2_buf.shape[1] - er[k, s[k], a])
        if t > best_t:
            best_t = t
        if effect > best_effect:
            best_effect = effect
    return best_t, best_effect


@njit(cache=True, inline="always")
def pick_partner(partner, k, s, pos, cell_rc, er, n_match, match_agent, match_row, aug_n, w2_keys, w2_rows, w2_buf,
                 w2_n, rng):
    """Which of agent ``k``'s matches it acts on.  Every rule makes the thesis's draw (Algorithm 4.1
    line 9: one uniform draw, even for a single match), so a run differs from the thesis's only where
    a rule overrides it: RANDOM keeps the drawn match; the others take the best by
    :func:`partner_score`, the drawn one if it is among the best, else the next best after it
    (cyclically), so that when all tie the choice is the thesis's."""
    drawn = rand_int(n_match[k], rng)
    if partner == RANDOM or n_match[k] == 1:
        return drawn
    best0, best1 = -np.inf, -np.inf
    for m in range(n_match[k]):
        p0, p1 = partner_score(partner, k, m, s, pos, cell_rc, er, match_agent, match_row, aug_n, w2_keys, w2_rows,
                               w2_buf, w2_n)
        if p0 > best0 or (p0 == best0 and p1 > best1):
            best0, best1 = p0, p1
    for j in range(n_match[k]):
        m = (drawn + j) % n_match[k]
        p0, p1 = partner_score(partner, k, m, s, pos, cell_rc, er, match_agent, match_row, aug_n, w2_keys, w2_rows,
                               w2_buf, w2_n)
        if p0 == best0 and p1 == best1:
            return m
    return drawn


@njit(cache=True, inline="always")
def pick_action(k, s, q, aug_q, sw_greedy, epsilon, actions, was_greedy, n_match, match_row, rng,
                partner, pos, cell_rc, er, match_agent, aug_n, w2_keys, w2_rows, w2_buf, w2_n, tie_tol):
    """docs/behaviour.md 5 step 2 for agent ``k`` once its matches are known: epsilon-greedy (or greedy with
    G) on ``Q_k`` without a match, epsilon-greedy on one matched pair's ``Q_aug`` otherwise (which one:
    rule ``partner``, :func:`pick_partner`).  Every matched pair counts one more update (step 6).
    ``tie_tol`` > 0 (the mlp backend's ``tie_tolerance``): ``Q_k``'s greedy action is the lowest one
    within it of the maximum, as the table's exact ties fall (:func:`greedy_within`).
    Returns the match acted on, or -1 (``Q_k``, or an exploratory action)."""
    n_actions = q.shape[2]
    was_greedy[k] = False
    if n_match[k] == 0:
        if sw_greedy or uniform(rng) >= epsilon:
            actions[k] = greedy_within(q[k, s[k]], tie_tol)
            was_greedy[k] = True
        else:
            actions[k] = rand_int(n_actions, rng)
        return -1
    chosen = -1
    if uniform(rng) < epsilon:
        actions[k] = rand_int(n_actions, rng)
    else:
        chosen = pick_partner(partner, k, s, pos, cell_rc, er, n_match, match_agent, match_row, aug_n, w2_keys,
                              w2_rows, w2_buf, w2_n, rng)
        actions[k] = greedy(aug_q[match_row[k, chosen]])
    for m in range(n_match[k]):
        aug_n[match_row[k, m]] += 1
    return chosen


@njit(cache=True, inline="always")
def choose_action(k, s, q, aug_keys, aug_rows, aug_q, aug_state_n, sw_greedy, epsilon, actions, was_greedy,
                  n_match, match_agent, match_row, rng, partner, pos, cell_rc, er, aug_n, w2_keys, w2_rows, w2_buf,
                  w2_n):
    """docs/behaviour.md 5 steps 1-2 for a playing agent ``k``: its matches, then its action (returns
    :func:`pick_action`'s match acted on)."""
    find_matches(k, s, aug_keys, aug_rows, aug_state_n, q.shape[1], n_match, match_agent, match_row)
    return pick_action(k, s, q, aug_q, sw_greedy, epsilon, actions, was_greedy, n_match, match_row, rng,
                partner, pos, cell_rc, er, match_agent, aug_n, w2_keys, w2_rows, w2_buf, w2_n, 0.0)


@njit(cache=True, inline="always")
def differs(buf, mu, t_crit, effect):
    """The detector's decision on a full window: significant (:func:`deepcq.detector.significant`) and,
    when ``effect`` > 0, a mean at least ``effect`` away from ``mu``."""
    if not significant(buf, mu, t_crit):
        return False
    if effect <= 0.0:
        return True
    mean = 0.0
    for i in range(buf.shape[0]):
        mean += buf[i]
    return abs(mean / buf.shape[0] - mu) >= effect


@njit(cache=True)
def near(cell_rc, a, b, radius):
    """Cells ``a`` and ``b`` are within ``radius`` moves on the grid (Manhattan); radius 0: always."""
    return radius <= 0 or abs(cell_rc[a, 0] - cell_rc[b, 0]) + abs(cell_rc[a, 1] - cell_rc[b, 1]) <= radius


@njit(cache=True, inline="always")
def detect(k, a, x, mu, det, terminal, s, s_new, prev_s, has_prev, was_greedy, sw_break_deadlock, t_crit,
           episode, q, er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n,
           w2_keys, w2_rows, w2_buf, w2_n, w2_used):
    """docs/behaviour.md 5 steps 3-5 for agent ``k``: the stage-1 and stage-2 tests of the detector's value
    ``x`` against its single-agent prediction ``mu`` (:func:`detector_value`), and BD, opening pairs;
    ``det`` is :func:`detector_value`'s with the radius and the cells' rows and columns after it: a radius
    > 0 (``detector_radius``, mazes: states are cells) lets only agents that near take part (a call
    keeps under 31 arguments, which numba inlines)."""
    effect, radius, rc = det[2], det[4], det[5]
    n, n_states, n_actions = s.shape[0], q.shape[1], q.shape[2]
    sk = s[k]
    row1 = sk * n_actions + a
    full = push(w1_buf[k], w1_n[k], row1, x)
    if full and er_n[k, sk, a] > 0 and differs(w1_buf[k, row1], mu, t_crit, effect):
        for l in range(n):
            if l == k or not near(rc, sk, s[l], radius):
                continue
            dup = False
            for j in range(l):
                if j != k and s[j] == s[l]:
                    dup = True
            if dup:
                continue
            key2 = w2_key(k, sk, a, s[l], n_states, n_actions)
            row2 = sparse.lookup(w2_keys, w2_rows, key2)
            if row2 < 0:
                row2 = w2_used[0]
                w2_used[0] += 1
                sparse.insert(w2_keys, w2_rows, key2, row2)
            full2 = push(w2_buf, w2_n, row2, x)
            if full2 and sparse.lookup(aug_keys, aug_rows, aug_key(k, sk, s[l], n_states)) < 0:
                if differs(w2_buf[row2], mu, t_crit, effect):
                    mean = 0.0
                    for i in range(w2_buf.shape[1]):
                        mean += w2_buf[row2, i]
                    cause = BY_WAITING if mean / w2_buf.shape[1] > mu else BY_COLLISION
                    augment(k, sk, s[l], n_states, q, aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n,
                             cause, episode)
    elif sw_break_deadlock and was_greedy and has_prev and not terminal and s_new[k] == prev_s[k]:
        # a two-step oscillation between an augmented pair and this unaugmented state
        for l in range(n):
            if l == k:
                continue
            sl = s_new[l]
            if not near(rc, sk, sl, radius) or sparse.lookup(aug_keys, aug_rows, aug_key(k, s_new[k], sl, n_states)) < 0:
                continue
            before = False
            for j in range(n):
                if j != k and prev_s[j] == sl:
                    before = True
            if before and sparse.lookup(aug_keys, aug_rows, aug_key(k, sk, sl, n_states)) < 0:
                augment(k, sk, sl, n_states, q, aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n,
                         BY_DEADLOCK, episode)


@njit(cache=True, inline="always")
def detector_value(k, a, r, terminal, s, s_new, det):
    """What the detector's windows hold for agent ``k``'s step, and the single-agent value it is tested
    against (docs/behaviour.md 5, "Detector"): ``detector=reward`` (the thesis; ``det_q`` empty) the
    reward against ``ER_k(s_k, a)``; ``detector=return`` the one-step return bootstrapped from the
    prelearned values, ``r + gamma max Q0_k(s'_k)`` (0 after the agent's last step), less what those
    values predict for the step, ``Q0_k(s_k, a)``: 0 in the single-agent game, whatever the rewards.
    ``det`` is ``(mu table, Q0_k, least effect, gamma)``: the mu table is ``ER_k`` for the reward detector
    and zeros for the return detector (the partner rule ``significant`` ranks windows against it too)."""
    mu_table, det_q, gamma = det[0], det[1], det[3]
    mu = mu_table[k, s[k], a]
    if det_q.shape[0] == 0:
        return r, mu
    nxt = 0.0 if terminal else row_max(det_q[k, s_new[k]])
    return r + gamma * nxt - det_q[k, s[k], a], mu


@njit(cache=True, inline="always")
def observe(k, done, s, s_new, prev_s, actions, reward, active, was_greedy, ret, ep, sw_break_deadlock, t_crit, q, det,
            er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n, w2_keys, w2_rows, w2_buf,
            w2_n, w2_used):
    """docs/behaviour.md 5 steps 3-5 for an agent ``k`` that acted, in either backend's loop: its reward
    joins its return, then the detector (and BD) sees the step; returns whether the step ended the
    agent's episode."""
    r = reward[k]
    ret[k] += r
    terminal = done or not active[k]
    x, mu = detector_value(k, actions[k], r, terminal, s, s_new, det)
    detect(k, actions[k], x, mu, det, terminal, s, s_new, prev_s, ep[EP_HAS_PREV] == 1, was_greedy[k],
           sw_break_deadlock, t_crit, ep[EP_INDEX], q, er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q, aug_meta,
           aug_used, aug_state_n, w2_keys, w2_rows, w2_buf, w2_n, w2_used)
    return terminal


@njit(cache=True, inline="always")
def open_step(nbr, cell_rc, height, width, starts, target, random_placement, ep, pos, active, ret, rng, s,
              aug_used, aug_q, aug_keys, w2_used, w2_buf, w2_keys):
    """The start of a joint step in either backend's loop: room for one more step's pairs (else the
    status to grow the tables), a new episode where the last one ended, every agent's local state.
    Returns ``(status, target cell)``."""
    n = pos.shape[0]
    room = table_room(n, aug_used, aug_q, aug_keys, w2_used, w2_buf, w2_keys)
    if room != FINISHED:
        return room, -1
    begin_episode(nbr, starts, target, random_placement, ep, pos, active, ret, rng)
    tgt = ep[EP_TARGET]
    for i in range(n):
        s[i] = local_state(cell_rc, height, width, pos[i], tgt)
    return FINISHED, tgt


@njit(cache=True, inline="always")
def playing(k, active, acted, n_match, actions):
    """Whether agent ``k`` chooses this step (a finished agent stays put and learns nothing)."""
    acted[k] = active[k]
    n_match[k] = 0
    if not active[k]:
        actions[k] = 0
        return False
    return True


@njit(cache=True, inline="always")
def take_step(nbr, cell_rc, height, width, goals, tgt, rewards, pos, active, actions, new_pos, reward, collided,
              scratch_i, scratch_b, ep, s_new):
    """The joint step, its count and collisions, and the new local states; returns whether it ended the episode."""
    done = joint_step_into(nbr, cell_rc, goals, tgt, rewards, pos, active, actions, new_pos, reward, collided,
                           scratch_i, scratch_b)
    ep[EP_T] += 1
    for i in range(pos.shape[0]):
        s_new[i] = local_state(cell_rc, height, width, pos[i], tgt)
        if collided[i]:
            ep[EP_COLLISIONS] += 1
    return done


@njit(cache=True, inline="always")
def close_step(done, max_steps, s, prev_s, ep, ret, out_steps, out_truncated, out_collisions, out_returns):
    """The end of a joint step: the states it started from become the previous ones (BD), and a
    finished or capped episode is recorded; returns its index, or -1."""
    for i in range(s.shape[0]):
        prev_s[i] = s[i]
    ep[EP_HAS_PREV] = 1
    return finish_episode(done, max_steps, ep, ret, out_steps, out_truncated, out_collisions, out_returns)


@njit(cache=True, inline="always")
def trace_positions(trace_cells, t, pos, tgt):
    """Row ``t`` of a trace: the agents' cells and the target (``cq_run``'s ``trace_cells``)."""
    for i in range(pos.shape[0]):
        trace_cells[t, i] = pos[i]
    trace_cells[t, pos.shape[0]] = tgt


@njit(cache=True, inline="always")
def trace_action(trace_info, t, k, action, n_match, with_agent, s_l):
    trace_info[t, k, 0] = action
    trace_info[t, k, 1] = n_match
    trace_info[t, k, 2] = with_agent
    trace_info[t, k, 3] = s_l


@njit(cache=True)
def cq_run(
    # game
    nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
    # method switches and parameters
    sw_greedy, sw_pessimistic, sw_break_deadlock, sw_update_unaugmented,
    epsilon, alpha, gamma, t_crit, end_episode, partner,
    # the detector (docs/behaviour.md 5): prelearned Q_k for detector=return (empty: the reward detector), what
    # the windows are tested against per (agent, state, action) (ER_k; zeros for detector=return), least effect,
    # and the radius within which other agents take part (detector_radius; 0: all)
    det_q, det_mu, det_effect, det_radius,
    # learner state: Q_k, expected rewards, stage-1 windows
    q, er, er_n, w1_buf, w1_n,
    # augmented pairs (sparse): key map, Q rows, metadata, used rows, per-state counts, updates per row
    aug_keys, aug_rows, aug_q, aug_meta, aug_used, aug_state_n, aug_n,
    # stage-2 windows (sparse)
    w2_keys, w2_rows, w2_buf, w2_n, w2_used,
    # episode state (kept across calls)
    ep, pos, active, prev_s, ret,
    # per-episode outputs
    out_steps, out_truncated, out_collisions, out_returns, out_aug,
    # step-by-step trace of one episode (trace_ep: its index in this call; -1 and empty arrays: no trace)
    trace_ep, trace_cells, trace_info, trace_reward,
):
    """The CQ family's multi-agent phase (docs/behaviour.md 5), until ``end_episode`` or a table is full;
    ``partner`` is the code of the rule choosing among several matched pairs (RANDOM: the thesis).

    Episode ``trace_ep`` is traced without touching the random stream: ``trace_cells[t]`` the agents'
    cells (and the target, last column) before step ``t``; ``trace_info[t, k]`` agent ``k``'s action (-1
    once finished), its number of matches, the agent and ``s_l`` of the pair it acted on (-1, -1 for
    ``Q_k`` or an exploratory action); ``trace_reward[t, k]`` its reward."""
    return _cq_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        sw_greedy, sw_pessimistic, sw_break_deadlock, sw_update_unaugmented, epsilon, alpha, gamma, t_crit, end_episode,
        partner, det_q, det_mu, det_effect, det_radius, q, er, er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q, aug_meta, aug_used,
        aug_state_n, aug_n,
        w2_keys, w2_rows, w2_buf, w2_n, w2_used, ep, pos, active, prev_s, ret,
        out_steps, out_truncated, out_collisions, out_returns, out_aug, trace_ep, trace_cells, trace_info,
        trace_reward, loop_scratch(pos.shape[0]), no_stream(),
    )


@njit(cache=True, _nrt=False)
def _cq_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        sw_greedy, sw_pessimistic, sw_break_deadlock, sw_update_unaugmented, epsilon, alpha, gamma, t_crit, end_episode,
        partner, det_q, det_mu, det_effect, det_radius, q, er, er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q, aug_meta, aug_used,
        aug_state_n, aug_n,
        w2_keys, w2_rows, w2_buf, w2_n, w2_used, ep, pos, active, prev_s, ret,
        out_steps, out_truncated, out_collisions, out_returns, out_aug, trace_ep, trace_cells, trace_info,
        trace_reward, scratch, rng,
):
    n = pos.shape[0]
    n_states = q.shape[1]
    s, s_new, actions, acted, was_greedy, new_pos, reward, collided, scratch_i, scratch_b, n_match, match_agent, \
        match_row, codes = scratch
    det = (det_mu, det_q, det_effect, gamma, det_radius, cell_rc)
    while ep[EP_INDEX] < end_episode:
        room, tgt = open_step(nbr, cell_rc, height, width, starts, target, random_placement, ep, pos, active, ret, rng,
                              s, aug_used, aug_q, aug_keys, w2_used, w2_buf, w2_keys)
        if room != FINISHED:
            return room
        t = ep[EP_T]
        # (untraced calls pass trace_ep -1 and empty arrays: one compiled loop serves both, which halves
        # its compile time; the test per step is one integer comparison)
        if ep[EP_INDEX] == trace_ep:
            trace_positions(trace_cells, t, pos, tgt)
        # 1-2: matches and actions
        for k in range(n):
            if not playing(k, active, acted, n_match, actions):
                if ep[EP_INDEX] == trace_ep:
                    trace_action(trace_info, t, k, -1, 0, -1, -1)
                continue
            m = choose_action(k, s, q, aug_keys, aug_rows, aug_q, aug_state_n, sw_greedy, epsilon, actions, was_greedy,
                              n_match, match_agent, match_row, rng, partner, pos, cell_rc, det_mu, aug_n, w2_keys,
                              w2_rows, w2_buf, w2_n)
            if ep[EP_INDEX] == trace_ep:
                with_l = match_agent[k, m] if m >= 0 else -1
                trace_action(trace_info, t, k, actions[k], n_match[k], with_l, s[with_l] if m >= 0 else -1)
        done = take_step(nbr, cell_rc, height, width, goals, tgt, rewards, pos, active, actions, new_pos, reward,
                         collided, scratch_i, scratch_b, ep, s_new)
        if ep[EP_INDEX] == trace_ep:
            trace_positions(trace_cells, t + 1, pos, tgt)
            for k in range(n):
                trace_reward[t, k] = reward[k] if acted[k] else 0.0
        # 3-6: detection and learning, per agent
        for k in range(n):
            if not acted[k]:
                continue
            sk, a, r = s[k], actions[k], reward[k]
            terminal = observe(k, done, s, s_new, prev_s, actions, reward, active, was_greedy, ret, ep,
                               sw_break_deadlock, t_crit, q, det, er_n, w1_buf, w1_n, aug_keys, aug_rows, aug_q,
                               aug_meta, aug_used, aug_state_n, w2_keys, w2_rows, w2_buf, w2_n, w2_used)
            # 6: update
            if n_match[k] > 0:
                for m in range(n_match[k]):
                    row = match_row[k, m]
                    if terminal:
                        target_value = r
                    else:
                        nxt = -1
                        if sw_pessimistic:
                            nxt = sparse.lookup(aug_keys, aug_rows, aug_key(k, s_new[k], s_new[match_agent[k, m]], n_states))
                        if nxt >= 0:
                            target_value = r + gamma * row_max(aug_q[nxt])
                        else:
                            target_value = r + gamma * row_max(q[k, s_new[k]])
                    aug_q[row, a] += alpha * (target_value - aug_q[row, a])
            elif sw_update_unaugmented:
                target_value = r if terminal else r + gamma * row_max(q[k, s_new[k]])
                q[k, sk, a] += alpha * (target_value - q[k, sk, a])
        e = close_step(done, max_steps, s, prev_s, ep, ret, out_steps, out_truncated, out_collisions, out_returns)
        if e >= 0:
            for i in range(n):
                out_aug[e, i] = 0
            for row in range(aug_used[0]):
                out_aug[e, aug_meta[row, 0]] += 1
    return FINISHED


@njit(cache=True, inline="always")
def baseline_actions(mode, q, rows, epsilon, actions, rng):
    """The baselines' epsilon-greedy step in either backend's loop: JSAQ (``mode`` 2) one joint action
    from ``q[0, rows[0]]``, split into the agents' actions; independent and JSQ each agent's own from
    ``q[k, rows[k]]``.  Returns the joint action (JSAQ), else -1."""
    n = actions.shape[0]
    if mode == 2:
        if uniform(rng) < epsilon:
            ja = rand_int(q.shape[2], rng)
        else:
            ja = greedy(q[0, rows[0]])
        rest = ja
        for i in range(n):
            actions[i] = rest % 4
            rest //= 4
        return ja
    else:
        for k in range(n):
            if uniform(rng) < epsilon:
                actions[k] = rand_int(4, rng)
            else:
                actions[k] = greedy(q[k, rows[k]])
    return -1


@njit(cache=True, inline="always")
def joint_code(codes, base):
    """Index of the joint state ``codes`` (one code per agent, each < ``base``)."""
    c = 0
    for i in range(codes.shape[0] - 1, -1, -1):
        c = c * base + codes[i]
    return c


@njit(cache=True)
def baseline_run(
    nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
    mode, epsilon, alpha, gamma, episode_begin, episode_end, q,
    out_steps, out_truncated, out_collisions, out_returns,
):
    """Independent (mode 0), JSQ (1) and JSAQ (2) Q-learning from zero tables (docs/behaviour.md 5).

    ``q`` is ``[n, n_states, 4]`` (independent), ``[n, n_joint, 4]`` (JSQ) or ``[1, n_joint, 4**n]``
    (JSAQ).  Joint states code each agent by its cell when the target is fixed (a bijection with the
    local state) and by its local state otherwise.
    """
    n = starts.shape[0] if not random_placement else goals.shape[0]
    _baseline_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        mode, epsilon, alpha, gamma, episode_begin, episode_end, q,
        out_steps, out_truncated, out_collisions, out_returns,
        np.empty(n, np.int64), np.empty(n, np.bool_), np.zeros(n, np.float64), loop_scratch(n), no_stream(),
    )


@njit(cache=True, _nrt=False)
def _baseline_loop(
        nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
        mode, epsilon, alpha, gamma, episode_begin, episode_end, q,
        out_steps, out_truncated, out_collisions, out_returns,
        pos, active, ret, scratch, rng,
):
    n = pos.shape[0]
    s, s_new, actions, acted, was_greedy, new_pos, reward, collided, scratch_i, scratch_b, n_match, match_agent, \
        match_row, codes = scratch
    rows = n_match  # each agent's row of q (the baselines match no pairs)
    base = nbr.shape[0] if not random_placement else (2 * height - 1) * (2 * width - 1)
    for e in range(episode_begin, episode_end):
        tgt = start_episode(nbr, starts, target, random_placement, pos, active, rng)
        t = 0
        n_coll = 0
        for i in range(n):
            ret[i] = 0.0
        while True:
            for i in range(n):
                s[i] = local_state(cell_rc, height, width, pos[i], tgt)
                codes[i] = s[i] if random_placement else pos[i]
            j = joint_code(codes, base)
            for k in range(n):
                rows[k] = s[k] if mode == 0 else j
            ja = baseline_actions(mode, q, rows, epsilon, actions, rng)
            for i in range(n):
                acted[i] = active[i]
            done = joint_step_into(nbr, cell_rc, goals, tgt, rewards, pos, active, actions, new_pos, reward, collided,
                                   scratch_i, scratch_b)
            t += 1
            for i in range(n):
                s_new[i] = local_state(cell_rc, height, width, pos[i], tgt)
                codes[i] = s_new[i] if random_placement else pos[i]
                if collided[i]:
                    n_coll += 1
                ret[i] += reward[i]
            j2 = joint_code(codes, base)
            if mode == 2:
                r = 0.0
                for i in range(n):
                    r += reward[i]
                r /= n
                target_value = r if done else r + gamma * row_max(q[0, j2])
                q[0, j, ja] += alpha * (target_value - q[0, j, ja])
            else:
                for k in range(n):
                    if not acted[k]:
                        continue
                    terminal = done or not active[k]
                    sk, sk2 = (s[k], s_new[k]) if mode == 0 else (j, j2)
                    target_value = reward[k] if terminal else reward[k] + gamma * row_max(q[k, sk2])
                    q[k, sk, actions[k]] += alpha * (target_value - q[k, sk, actions[k]])
            if done or t >= max_steps:
                out_steps[e] = t
                out_truncated[e] = not done
                out_collisions[e] = n_coll
                for i in range(n):
                    out_returns[e, i] = ret[i]
                break


numba_cache.restore(_previous_cache)  # only this module's loops are cached under the keyed folder
