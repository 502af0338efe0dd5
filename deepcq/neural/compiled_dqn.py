"""Neural prelearning in one compiled call: DQN of every ``Q_k`` it serves, each network on its own.

Prelearning trains each agent's ``Q_k`` by DQN in its single-agent game at the prelearning epsilon
(docs/behaviour.md 4).  The networks are small (one-hot input, 64 x 64 hidden, four outputs) and
their minibatches are 32 transitions, so in torch a training step is a few dozen operator calls of
microseconds of arithmetic each: the serial engine (:func:`deepcq.neural.learner.prelearn_nets`)
spends its time in dispatch, not in arithmetic.  Here the whole of DQN runs in numba: acting from
the live weights, the replay ring, uniform sampling with replacement, the forward and backward
pass of the MSE (or Huber) loss, gradient-norm clipping and Adam with torch's defaults and update
rule, and hard (tabulated) or soft targets.

Every network ``g`` (one per agent the prelearning serves, for every seed) learns alone, with its
own xoshiro256** stream (:mod:`deepcq.streams`) and its own torch initialisation, both derived from
its seed and agent: a network's result does not depend on which others are prelearned with it.
``backend.prelearn_engine=torch`` selects the serial torch engine (docs/neural.md, "Prelearning").
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from deepcq import numba_cache
from deepcq.envs.dynamics import joint_step_into, local_state
from deepcq.envs.game import Game
from deepcq.neural.config import MLPConfig
from deepcq.neural.kernels import EP_SIZE, RELU, TANH, _activate
from deepcq.neural.nets import compiled_features, make_mlp
from deepcq.neural.stacked import Stacked
from deepcq.neural.subnormals import flushing_subnormals
from deepcq.tabular.kernels import EP_COLLISIONS, EP_INDEX, EP_T, EP_TARGET, begin_episode, finish_episode, greedy, \
    rand_int, row_max
from deepcq.streams import uniform

_previous_cache = numba_cache.key_on(__name__, "deepcq.neural.kernels", "deepcq.envs.dynamics",
                                     "deepcq.tabular.kernels", "deepcq.streams")

#: float settings of a run (``hp``) and integer ones (``ip``), by position
LR, BETA1, BETA2, ADAM_EPS, GRAD_CLIP, TAU, GAMMA, EPSILON = range(8)
BATCH, TRAIN_EVERY, UPDATES, WARMUP, BUFFER, TARGET_PERIOD, HARD, HUBER = range(8)
BETAS = (0.9, 0.999)  # torch.optim.Adam's defaults, as the serial engine uses them
ADAM_EPSILON = 1e-8


@njit(cache=True, inline="always")
def _slope(z, act):
    """d activation / d pre-activation at ``z`` (torch's backward: relu's is 0 at 0)."""
    if act == RELU:
        return np.float32(1.0) if z > 0 else np.float32(0.0)
    if act == TANH:
        t = np.float32(math.tanh(z))
        return np.float32(1.0) - t * t
    return np.float32(1.0) if z > 0 else np.float32(math.exp(z))


@njit(cache=True, inline="always")
def _layer(w, sizes, offs, layer):
    """Weight ``[in, out]`` and bias of ``layer`` of the flat network ``w`` (views).  ``offs``: each layer's
    weight offset (its bias right after it: one network's layout), or those then each layer's bias
    offset (one network of a :class:`~deepcq.neural.stacked.Stacked` buffer, :func:`stacked_offsets`)."""
    n_in, n_out = sizes[layer + 1], sizes[layer + 2]
    L = sizes.shape[0] - 2
    wo = offs[layer]
    bo = offs[L + layer] if offs.shape[0] > L else wo + n_in * n_out
    return w[wo:wo + n_in * n_out].reshape(n_in, n_out), w[bo:bo + n_out]


@njit(cache=True)
def stacked_offsets(sizes, g, offs):
    """``offs[:L]`` := network ``g``'s weight offsets and ``offs[L:]`` its bias offsets in a stacked buffer of
    layer sizes ``sizes`` (``[G, in, h1, ..., out]``, layer-major as :class:`~deepcq.neural.stacked.Stacked`)."""
    G = sizes[0]
    L = sizes.shape[0] - 2
    base = 0
    for layer in range(L):
        n_in, n_out = sizes[layer + 1], sizes[layer + 2]
        offs[layer] = base + g * n_in * n_out
        offs[L + layer] = base + G * n_in * n_out + g * n_out
        base += G * (n_in * n_out + n_out)


@njit(cache=True, inline="always")
def _block(buf, layer, rows, cols):
    """``[rows, cols]`` C-contiguous view of scratch row ``layer``."""
    return buf[layer, : rows * cols].reshape(rows, cols)


@njit(cache=True)
def _forward(w, sizes, offs, act, onehot, feats, states, x, z, h):
    """Every layer of ``w`` at the local states ``states`` (one minibatch row each): pre-activations
    into ``z`` and activations into ``h`` (a scratch row per layer, see :func:`_block`); ``x``: the
    gathered features of dense inputs.  Returns the output block ``[M, 4]`` of action values."""
    M = states.shape[0]
    n_in, n_out = sizes[1], sizes[2]
    W, b = _layer(w, sizes, offs, 0)
    out = _block(z, 0, M, n_out)
    if onehot:
        for m in range(M):
            row = states[m]
            for j in range(n_out):
                out[m, j] = b[j] + W[row, j]
    else:
        for m in range(M):
            for i in range(n_in):
                x[m, i] = feats[states[m], i]
        np.dot(x[:M], W, out)
        for m in range(M):
            for j in range(n_out):
                out[m, j] += b[j]
    return _upper_forward(w, sizes, offs, act, M, z, h)


@njit(cache=True)
def _upper_forward(w, sizes, offs, act, M, z, h):
    """The layers after the first, whose pre-activation ``z[0]`` holds for ``M`` rows (activations into
    ``h``, pre-activations into ``z``); returns the output block ``[M, 4]``.  Shared with the first
    layers of other inputs (the augmented trunk's two one-hot blocks, :mod:`deepcq.neural.compiled_cq`)."""
    L = sizes.shape[0] - 2
    for layer in range(L):
        n_in, n_out = sizes[layer + 1], sizes[layer + 2]
        out = _block(z, layer, M, n_out)
        if layer > 0:
            W, b = _layer(w, sizes, offs, layer)
            np.dot(_block(h, layer - 1, M, n_in), W, out)
            for m in range(M):
                for j in range(n_out):
                    out[m, j] += b[j]
        if layer < L - 1:
            a = _block(h, layer, M, n_out)
            for m in range(M):
                for j in range(n_out):
                    a[m, j] = _activate(out[m, j], act)
    return _block(z, L - 1, M, sizes[L + 1])


@njit(cache=True)
def _backward(w, sizes, offs, act, onehot, states, x, z, h, d, grad):
    """``grad`` := the gradient of ``sum(d * Q(states))`` (``d[L - 1]``: the output block ``[M, 4]``, zero
    but at the taken actions; ``d`` a scratch row per layer), after :func:`_forward` at ``states``."""
    M = states.shape[0]
    delta = _upper_backward(w, sizes, offs, act, M, z, h, d, grad)
    gW, _ = _layer(grad, sizes, offs, 0)
    if onehot:
        for m in range(M):
            row = states[m]
            for j in range(sizes[2]):
                gW[row, j] += delta[m, j]
    else:
        np.dot(x[:M].T, delta, gW)


@njit(cache=True)
def _upper_backward(w, sizes, offs, act, M, z, h, d, grad):
    """Every gradient of the network's blocks of ``grad`` but the first layer's weights (which depend on
    how the input is encoded; zeroed here for the caller to add to); returns the first layer's delta
    ``[M, h1]``.  The other weights' blocks are written whole by ``np.dot``, so only the biases and the
    first layer are zeroed."""
    L = sizes.shape[0] - 2
    for layer in range(L):
        gW, gb = _layer(grad, sizes, offs, layer)
        if layer == 0:
            for i in range(gW.shape[0]):
                for j in range(gW.shape[1]):
                    gW[i, j] = np.float32(0.0)
        for j in range(gb.shape[0]):
            gb[j] = np.float32(0.0)
    for layer in range(L - 1, -1, -1):
        n_in, n_out = sizes[layer + 1], sizes[layer + 2]
        W, _ = _layer(w, sizes, offs, layer)
        gW, gb = _layer(grad, sizes, offs, layer)
        delta = _block(d, layer, M, n_out)
        for m in range(M):
            for j in range(n_out):
                gb[j] += delta[m, j]
        if layer == 0:
            return delta
        np.dot(_block(h, layer - 1, M, n_in).T, delta, gW)
        back = _block(d, layer - 1, M, n_in)
        np.dot(delta, W.T, back)
        zp = _block(z, layer - 1, M, n_in)
        for m in range(M):
            for i in range(n_in):
                back[m, i] *= _slope(zp[m, i], act)
    return _block(d, 0, M, sizes[2])


@njit(cache=True)
def _tabulate(w, sizes, offs, act, onehot, feats, x, z, h, table):
    """``table[s] = Q(s)`` at every local state (the hard target's values), a block of states at a time."""
    S = table.shape[0]
    M = z.shape[1] // max(sizes[2:].max(), 1)
    states = np.empty(M, np.int64)
    for s0 in range(0, S, M):
        k = min(M, S - s0)
        for i in range(k):
            states[i] = s0 + i
        q = _forward(w, sizes, offs, act, onehot, feats, states[:k], x, z, h)
        for i in range(k):
            for a in range(4):
                table[s0 + i, a] = q[i, a]


@njit(cache=True, error_model="numpy")
def adam(w, m, v, grad, step, lr, b1, b2, eps):
    """Adam's step ``step`` (counted from 1) on every element of ``w``, torch's update rule (bias
    corrections folded into the step size and the denominator, as its single-tensor path).  numpy's
    error model: the divisor is never 0, and without Python's zero-division check the loop is
    vectorised (5x faster on a million weights, the same bits)."""
    step_size = np.float32(lr / (1.0 - b1**step))
    bc2_sqrt = np.float32(math.sqrt(1.0 - b2**step))
    f1, f2, e = np.float32(1.0 - b1), np.float32(1.0 - b2), np.float32(eps)
    g1, g2 = np.float32(b1), np.float32(b2)
    for i in range(w.shape[0]):
        gi = grad[i]
        m[i] = g1 * m[i] + f1 * gi
        v[i] = g2 * v[i] + f2 * gi * gi
        w[i] -= step_size * m[i] / (np.sqrt(v[i]) / bc2_sqrt + e)  # float32 sqrt: vectorised, and the double one rounded


@njit(cache=True)
def _train_step(w, wt, m, v, grad, step, sizes, offs, act, onehot, feats, rep, size, tgt_tab, work, hp, ip, rng):
    """One DQN step on a minibatch drawn with replacement from ``rep[:size]``: the mean loss's gradient,
    clipped to norm ``grad_clip``, then Adam (torch's update rule); returns the new step count."""
    x, z, h, d, zt, ht, s, s2, a, y = work
    M = ip[BATCH]
    L = sizes.shape[0] - 2
    for i in range(M):
        row = rand_int(size, rng)
        s[i], a[i], s2[i] = int(rep[row, 1]), int(rep[row, 2]), int(rep[row, 4])
        y[i] = rep[row, 3]
        y[M + i] = rep[row, 5]
    if not ip[HARD]:
        qt = _forward(wt, sizes, offs, act, onehot, feats, s2, x, zt, ht)
    for i in range(M):
        nxt = row_max(tgt_tab[s2[i]]) if ip[HARD] else row_max(qt[i])
        y[i] = np.float32(y[i] + hp[GAMMA] * (1.0 - y[M + i]) * np.float64(nxt))
    q = _forward(w, sizes, offs, act, onehot, feats, s, x, z, h)
    dq = _block(d, L - 1, M, 4)
    for i in range(M):
        for j in range(4):
            dq[i, j] = np.float32(0.0)
        err = q[i, a[i]] - np.float32(y[i])
        if ip[HUBER]:
            dq[i, a[i]] = min(max(err, np.float32(-1.0)), np.float32(1.0)) / np.float32(M)
        else:
            dq[i, a[i]] = np.float32(2.0) * err / np.float32(M)
    _backward(w, sizes, offs, act, onehot, s, x, z, h, d, grad)
    if hp[GRAD_CLIP] > 0:
        sq = 0.0
        for i in range(grad.shape[0]):
            sq += np.float64(grad[i]) * grad[i]
        coef = hp[GRAD_CLIP] / (math.sqrt(sq) + 1e-6)
        if coef < 1.0:
            c = np.float32(coef)
            for i in range(grad.shape[0]):
                grad[i] *= c
    step += 1
    adam(w, m, v, grad, step, hp[LR], hp[BETA1], hp[BETA2], hp[ADAM_EPS])
    if ip[HARD]:
        if step % ip[TARGET_PERIOD] == 0:
            wt[:] = w
            _tabulate(wt, sizes, offs, act, onehot, feats, x, zt, ht, tgt_tab)
    else:
        tau = np.float32(hp[TAU])
        for i in range(w.shape[0]):
            wt[i] += tau * (w[i] - wt[i])
    return step


@njit(cache=True)
def train_scratch(sizes, n_features, batch):
    """Work arrays of :func:`_train_step`: gathered features, pre-activations, activations and deltas
    (a row per layer, for the online and the target network), the minibatch's states, next states,
    actions and its targets (rewards and terminal flags first)."""
    L = sizes.shape[0] - 2
    width = max(sizes[2:].max(), 1)
    rows = max(batch, 64)
    return (np.zeros((rows, max(n_features, 1)), np.float32), np.zeros((L, rows * width), np.float32),
            np.zeros((L, rows * width), np.float32), np.zeros((L, rows * width), np.float32),
            np.zeros((L, rows * width), np.float32), np.zeros((L, rows * width), np.float32),
            np.zeros(batch, np.int64), np.zeros(batch, np.int64), np.zeros(batch, np.int64),
            np.zeros(2 * batch, np.float64))


@njit(cache=True)
def prelearn_networks(nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
                      episodes, sizes, act, onehot, feats, w, rng, hp, ip, out_steps, rep, rep_n):
    """DQN of every network ``g``: ``episodes`` episodes of its single-agent game (start ``starts[g]``,
    goal ``goals[g]``; ``feats[g]`` its input features), trained in place in ``w[g]`` (the flat layout of
    a one-network :class:`~deepcq.neural.stacked.Stacked`).  Writes its episode lengths ``out_steps[g]``
    and its replay ring ``rep[g]`` (rows ``0, s, a, r, s2, terminal``; ``rep_n[g]`` written in all)."""
    L = sizes.shape[0] - 2
    offs = np.zeros(L, np.int64)
    for layer in range(1, L):
        offs[layer] = offs[layer - 1] + sizes[layer] * sizes[layer + 1] + sizes[layer + 1]
    for g in range(w.shape[0]):
        _prelearn_one(nbr, cell_rc, height, width, starts[g], goals[g], target, random_placement, rewards, max_steps,
                      episodes, sizes, offs, act, onehot, feats[g], w[g], rng[g], hp, ip, out_steps[g], rep[g],
                      rep_n[g:g + 1])


@njit(cache=True)
def _prelearn_one(nbr, cell_rc, height, width, starts, goals, target, random_placement, rewards, max_steps,
                  episodes, sizes, offs, act, onehot, feats, w, rng, hp, ip, out_steps, rep, rep_n):
    P = w.shape[0]
    wt, m, v, grad = w.copy(), np.zeros(P, np.float32), np.zeros(P, np.float32), np.zeros(P, np.float32)
    work = train_scratch(sizes, feats.shape[1], ip[BATCH])
    one = train_scratch(sizes, feats.shape[1], np.int64(1))
    x1, z1, h1 = one[0], one[1], one[2]
    tgt_tab = np.zeros((feats.shape[0], 4), np.float32)
    if ip[HARD]:
        _tabulate(wt, sizes, offs, act, onehot, feats, work[0], work[4], work[5], tgt_tab)
    ep = np.zeros(EP_SIZE, np.int64)
    pos, active, ret = np.zeros(1, np.int64), np.zeros(1, np.bool_), np.zeros(1)
    out_trunc, out_coll, out_ret = np.zeros(episodes, np.bool_), np.zeros(episodes, np.int64), np.zeros((episodes, 1))
    actions, new_pos, reward, collided = np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1), np.zeros(1, np.bool_)
    scratch_i, scratch_b = np.zeros(1, np.int64), np.zeros((4, 1), np.bool_)
    state = np.zeros(1, np.int64)
    buffer, every, need = ip[BUFFER], ip[TRAIN_EVERY], max(ip[WARMUP], ip[BATCH])
    step = np.int64(0)
    seg = 0
    written = 0
    while ep[EP_INDEX] < episodes:
        begin_episode(nbr, starts, target, random_placement, ep, pos, active, ret, rng)
        tgt = ep[EP_TARGET]
        s = local_state(cell_rc, height, width, pos[0], tgt)
        if uniform(rng) < hp[EPSILON]:
            a = rand_int(4, rng)
        else:
            state[0] = s
            a = greedy(_forward(w, sizes, offs, act, onehot, feats, state, x1, z1, h1)[0])
        actions[0] = a
        done = joint_step_into(nbr, cell_rc, goals, tgt, rewards, pos, active, actions, new_pos, reward, collided,
                               scratch_i, scratch_b)
        ep[EP_T] += 1
        if collided[0]:
            ep[EP_COLLISIONS] += 1
        ret[0] += reward[0]
        row = written % buffer
        rep[row, 0] = 0.0
        rep[row, 1] = s
        rep[row, 2] = a
        rep[row, 3] = reward[0]
        rep[row, 4] = local_state(cell_rc, height, width, pos[0], tgt)
        rep[row, 5] = 1.0 if done else 0.0
        written += 1
        finish_episode(done, max_steps, ep, ret, out_steps, out_trunc, out_coll, out_ret)
        seg += 1
        if (seg == every or ep[EP_INDEX] == episodes) and written >= need:
            for _ in range(ip[UPDATES]):
                step = _train_step(w, wt, m, v, grad, step, sizes, offs, act, onehot, feats, rep, min(written, buffer),
                                   tgt_tab, work, hp, ip, rng)
        if seg == every:
            seg = 0
    rep_n[0] = written
    return step


numba_cache.restore(_previous_cache)


# ---------------------------------------------------------------------------------------------


def _network_seeds(seed: int, k: int) -> tuple[np.ndarray, int]:
    """Network (seed, agent k)'s xoshiro256** state and its torch seed, both from one ``SeedSequence``."""
    state = np.random.SeedSequence(int(seed), spawn_key=(1 + k,)).generate_state(4, np.uint64)
    torch_seed = int(state[0] >> np.uint64(1))
    if not state.any():
        state[0] = 1
    return state, torch_seed


def _init_state(torch_seed: int, n_in: int, cfg: MLPConfig) -> dict:
    """A network's initial torchrl MLP, from a torch seed of its own."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(torch_seed)
        net = make_mlp(n_in, 4, cfg)
    return {name: t.detach().clone() for name, t in net.state_dict().items()}


def prelearn_compiled(game: Game, gamma: float, epsilon: float, cfg: MLPConfig, seeds: list[int], episodes: int):
    """``Q_k`` of every agent for every seed of ``seeds``, by compiled DQN; one ``(nets, steps, replays)``
    per seed as :func:`deepcq.neural.learner.prelearn_nets` returns them (pursuit: agent 0's single
    game, copied to every agent, as there)."""
    n, S = game.n_agents, game.n_states
    runs = [0] if game.kind == "pursuit" else list(range(n))
    own, _ = compiled_features(game, cfg.features)
    n_in = S if cfg.features == "onehot" else own.shape[2]
    sizes_list = [n_in, *cfg.hidden, 4]
    template = Stacked(1, sizes_list, cfg.activation, "cpu", requires_grad=False)
    P = template.flat.shape[0]
    jobs = [(seed, k) for seed in seeds for k in runs]
    G = len(jobs)
    w = np.zeros((G, P), np.float32)
    rng = np.zeros((G, 4), np.uint64)
    for g, (seed, k) in enumerate(jobs):
        rng[g], torch_seed = _network_seeds(seed, k)
        template.load(0, _init_state(torch_seed, n_in, cfg))
        w[g] = template.flat.numpy()
    singles = [game.single_agent(k) for k in runs]
    starts = np.zeros((G, 1), np.int64)
    goals = np.zeros((G, 1), np.int64)
    feats = np.zeros((G, S, own.shape[2]), np.float32)
    for g, (_, k) in enumerate(jobs):
        single = singles[runs.index(k)]
        if len(single.starts):
            starts[g] = single.starts
        goals[g] = single.goals
        feats[g] = own[k]
    hp = np.array([cfg.lr, BETAS[0], BETAS[1], ADAM_EPSILON, cfg.grad_clip, cfg.tau, gamma, epsilon], np.float64)
    ip = np.array([cfg.batch_size, cfg.prelearn_train_every, cfg.updates_per_train, cfg.warmup, cfg.buffer_size,
                   cfg.target_period, cfg.target_update == "hard", cfg.loss == "huber"], np.int64)
    out_steps = np.zeros((G, episodes), np.int64)
    rep = np.zeros((G, cfg.buffer_size, 6), np.float64)
    rep_n = np.zeros(G, np.int64)
    single = singles[0]
    if episodes > 0:
        with flushing_subnormals():  # Adam's moments of unvisited one-hot rows (deepcq.neural.subnormals)
            prelearn_networks(single.nbr, single.cell_rc, single.height, single.width, starts, goals, single.target,
                              single.random_placement, single.rewards, single.max_steps, episodes,
                              template.numba_sizes, template.act_code, cfg.features == "onehot", feats, w, rng, hp,
                              ip, out_steps, rep, rep_n)
    results = []
    for i, _ in enumerate(seeds):
        nets, steps, replays = [], [], []
        for k in range(n):  # pursuit: every agent gets its own copy of agent 0's network and replay
            g = i * len(runs) + (0 if game.kind == "pursuit" else k)
            template.flat.copy_(torch.from_numpy(w[g]))
            nets.append(template.state(0))
            steps.append(out_steps[g])
            rows = torch.from_numpy(rep[g, : min(rep_n[g], cfg.buffer_size)].copy())
            rows[:, 0] = k
            replays.append(rows)
        results.append((nets, np.stack(steps), replays))
    return results
