"""CQ-style coordination that transfers: detection keyed on local signatures, an augmented head, held-out maps.

Issue 31 item 4.  :mod:`deepcq.neural.transfer` prelearns one ``Q_k`` network for every agent and
map; with 8 agents acting greedily on it alone, agents meet head-on in corridors and collide until
the cap.  This module adds the CQ family's multi-agent phase (docs/behaviour.md 5) in a form that
carries over to places and maps never seen.

Signature (:func:`signature`).  The thesis's detector keys its windows on enumerable states:
stage 1 on ``(s_k, a)``, stage 2 on ``(s_k, a, s_l)``, pairs on ``(s_k, s_l)``, with ``s`` a cell of
one maze.  On this family those keys never repeat across maps.  The 20 x 20 training mazes have
264 free cells on average and 2,007 ordered pairs of cells within 2 moves (the most a collision
needs) each: 1.03 M pair keys over the 512 training maps (4.1 M stage-2 keys with the action), and
the 250 k of the 128 held-out maps are all new.  Here the state is replaced by what an agent sees
around itself:

* the 3 x 3 obstacle pattern around agent ``k`` (8 neighbour bits; 98 of the 256 patterns occur on
  the 512 training mazes, and the 128 held-out mazes show the same 98 and no other: measured by
  :func:`pattern_ids`, reported by the command);
* the other agent's offset ``(dy, dx)`` within 2 moves (12 offsets);
* for the windows, the action.

So stage 1 keys on ``(pattern, a)`` (1,024 keys), stage 2 on ``(pattern, a, offset)`` (12,288), and
a pair opens on ``(pattern, offset)`` (3,072 signatures, of which at most 98 x 12 = 1,176 occur).  A
head-on meeting in a horizontal corridor has the same signature at every such corridor of every map,
so a signature opened at one corridor is matched at the next one, in a map never seen.

Windows hold ``r - ER(s, a)``, the reward against the lone agent's expectation (the thesis's reward
detector).  The expectation is known exactly under these rules: 0 for a move that lands on the goal,
-1 for any other move or bump.  The windows are tested against 0: a two-sided one-sample t-test at
``p_th`` (:func:`deepcq.detector.significant`, scipy's decision), plus a least effect of
``effect`` (0.5, half a move, as ``detector_effect``).  A collision shows as -9.  The agent's last move
onto its goal while others still play shows as -1 (rule 8).  The windows are shared by all agents,
as ``Q_k`` is: the signature names no agent.  Stage 2 and BD look only at other agents within 2
moves (``detector_radius`` 2, docs/behaviour.md 5).  BD (break deadlock) applies when an agent acted
greedily on ``Q_k`` unmatched, stage 1 was not significant, and it is back on the cell of two steps
before, matched then and now with the same agent.  Then the signature it stood in between is opened.

Augmented head (:class:`AugHead`):
``Q_aug(o_k, f_kl, sig) = Q_k(o_k) + g[sig] * h(f_kl)``.  ``Q_k`` is frozen.  ``h`` is one MLP shared
by every signature.  It reads the pair's relative state ``f_kl`` (:func:`pair_features`): the
offset, both agents' ``Q_k`` advantages (what each would do alone), both distances to their goals
(the tie-breaker between mirror images), whether the other has finished, and agent ``k``'s 5 x 5
window of obstacles and other agents.  ``g`` is a per-signature scalar gate that starts at 0.  Why
the gate and not only a zero-initialised last layer of ``h``: with one shared ``h``, a zero last
layer makes the head equal ``Q_k`` only for the first signature opened.  Every later one would start
from whatever ``h`` learnt since.  With ``g[sig] = 0`` until that signature opens (and no gradient
reaches it before: only matched steps train, and a matched step's signature is open),
``Q_k + 0 * h`` is ``Q_k`` exactly at every opening, bit for bit (tested).  What ``h`` has learnt
then transfers to the new signature as soon as its gate moves.

Multi-agent phase, per step, for each playing agent ``k`` (docs/behaviour.md 5, G and P on):

1. matches: the agents ``l`` within 2 moves whose ``(pattern_k, offset_kl)`` is open (finished
   agents count: they block, rule 7);
2. action: greedy on ``Q_k`` without a match (G); with matches, epsilon-random, else greedy on
   ``Q_aug`` for one matched ``l`` drawn uniformly;
3. to 5. the detector and BD as above;
6. update: every matched pair's transition goes to a replay buffer, and minibatches are regressed
   (Huber, Adam) towards ``r + gamma max Q_aug'(o'_k, f'_kl, sig')`` when the next pair is matched
   (P, the target network's head), else towards ``r + gamma max Q_k(o'_k)``.  The step that ends the
   agent's episode bootstraps from 0.  ``gamma`` is ``Q_k``'s own (0.9).  Without wU, ``Q_k`` is
   never updated.

Training: episodes on the TRAINING maps, each a new map, new starts and new goals.  Evaluation: the
learnt signatures and head, frozen (no detection, no learning, epsilon 0), on HELD-OUT maps.  They
are measured beside independent greedy ``Q_k`` and the prioritised planner on the same episodes.  With
nothing open, the loop acts exactly as independent greedy ``Q_k`` (tested against
:func:`deepcq.neural.transfer.run_multi`).  Same seed, same result: one torch thread,
``torch.manual_seed`` and one numpy Generator.

Measured (``python -m deepcq.neural.transfer_cq --qk outputs/transfer/main.pt --episodes 1000
--eval-agents 8 16 --json PATH``, ``Q_k`` of ``python -m deepcq.neural.transfer``'s main run; 1000
training episodes of 8 agents, 270 s on one shared core; 644 signatures open; 128 held-out 20 x 20
mazes, one episode each, cap 128; CSR / per-agent success / collisions per episode):

=========================================  ====================  ====================
policy                                      8 agents              16 agents
=========================================  ====================  ====================
CQ frozen, greedy                           0.125 / 0.661 / 12    0.016 / 0.560 / 75
CQ frozen, epsilon 0.1 on matched steps     0.289 / 0.794 / 11    0.047 / 0.697 / 44
control: ``Q_k``, same signatures, eps 0.1  0.227 / 0.759 / 192   0.023 / 0.611 / 706
independent greedy ``Q_k``                  0.023 / 0.541 / 376   0.000 / 0.336 / 1176
prioritised planner                         0.992 / 0.999 / -     1.000 / 1.000 / -
=========================================  ====================  ====================

The learnt head cuts the collisions, from 376 to 12 per episode with 8 agents and from 1,176 to 75
with 16.  Most of the CSR gain over the independent baseline comes from the exploration on matched
steps: the control, with the same exploration and no learning, reaches 0.227.  The learnt head adds
6 CSR points over it.  The greedy frozen policy stalls: 96 % of its failing agents end on at most
2 cells.  Without P or without BD, the epsilon row falls to 0.21 and 0.20 CSR.  Details:
docs/generalisation.md, "Coordination that transfers".
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from deepcq.detector import significant, t_threshold
from deepcq.envs import mapf
from deepcq.params import check_int, check_number
from deepcq.envs.dynamics import joint_step_into
from deepcq.neural import transfer

#: other agents' offsets (dy, dx) a signature distinguishes: every cell 1 or 2 moves away
OFFSETS = tuple((dy, dx) for dy in range(-2, 3) for dx in range(-2, 3) if 1 <= abs(dy) + abs(dx) <= 2)
SIG_RADIUS = 2
N_OFFSETS = len(OFFSETS)  # 12
N_PATTERNS = 256  # 8 neighbour obstacle bits
N_SIGNATURES = N_PATTERNS * N_OFFSETS
N_ACTIONS = transfer.N_ACTIONS
_OFFSET_ID = np.full((5, 5), -1, dtype=np.int64)
for _i, (_dy, _dx) in enumerate(OFFSETS):
    _OFFSET_ID[_dy + 2, _dx + 2] = _i
CROP = 2  # the head's obstacle and agent crops: 5 x 5
N_FEATURES = N_OFFSETS + 2 * N_ACTIONS + 3 + 1 + 2 * (2 * CROP + 1) ** 2  # 74
DEFAULT_JSON = "outputs/transfer/transfer_cq.json"
STALL_STEPS = 16
# how a signature was opened
BY_COLLISION, BY_WAITING, BY_DEADLOCK = 1, 2, 3


def _err(message: str) -> ValueError:
    return ValueError(f"transfer_cq: {message}")


_int = functools.partial(check_int, "transfer_cq: ")
_float = functools.partial(check_number, "transfer_cq: ")


@dataclasses.dataclass(frozen=True)
class CQConfig:
    """The multi-agent phase: detector, head and learner (``Q_k`` comes separately)."""

    kind: str = "maze"
    size: int = 20
    maps: int = 512  # training maps, seeds 0 .. maps-1
    n_agents: int = 8
    episodes: int = 1000  # training episodes (each: a new training map, starts and goals)
    window: int = 20  # W, the detector's windows
    p_th: float = 0.01
    effect: float = 0.5  # least |mean| of a significant window (half a move)
    epsilon: float = 0.1  # on matched steps only (G)
    pessimistic: bool = True  # P
    break_deadlock: bool = True  # BD
    hidden: int = 64
    lr: float = 1e-3
    batch: int = 128
    update_every: int = 2  # joint steps between minibatch updates
    buffer: int = 50_000
    warmup: int = 256  # matched transitions before the first update
    target_every: int = 200
    max_steps: int = mapf.DEFAULT_MAX_STEPS
    seed: int = 0

    def __post_init__(self):
        if self.kind not in mapf.KINDS:
            raise _err(f"unknown map kind {self.kind!r}; allowed: {', '.join(mapf.KINDS)}")
        _int("size", self.size, mapf.MIN_SIZE, mapf.MAX_SIZE)
        _int("maps", self.maps, 1, mapf.HELD_OUT_START)
        _int("n_agents", self.n_agents, mapf.MIN_AGENTS, mapf.MAX_AGENTS)
        _int("episodes", self.episodes, 0)
        _int("window", self.window, 2)
        ok = isinstance(self.p_th, (int, float)) and not isinstance(self.p_th, bool) and 0.0 < self.p_th < 1.0
        if not ok:
            raise _err(f"p_th must be a number in (0, 1), got {self.p_th!r}")
        _float("effect", self.effect, 0.0, 10.0)
        _float("epsilon", self.epsilon, 0.0, 1.0)
        _float("lr", self.lr, 0.0, 1.0, lo_open=True)
        for name in ("hidden", "batch", "update_every", "buffer", "target_every", "max_steps"):
            _int(name, getattr(self, name), 1)
        _int("warmup", self.warmup, 0)
        _int("seed", self.seed, 0)
        if self.batch > self.buffer:
            raise _err(f"batch={self.batch} exceeds the buffer ({self.buffer}); allowed: batch <= buffer")


# ---------------------------------------------------------------- the signature


def pattern_ids(maps: transfer.MapBank) -> np.ndarray:
    """Per cell of the bank (global index), its 3 x 3 obstacle pattern as 8 bits (neighbours in
    row-major order, the centre left out; outside the map reads as POGEMA's obstacle frame)."""
    r = maps.radius
    w = maps.win_obst[:, r - 1:r + 2, r - 1:r + 2].reshape(len(maps.win_obst), 9)
    w = np.delete(w, 4, axis=1).astype(np.int64)
    return (w << np.arange(8)).sum(1)


def offset_ids(rc: np.ndarray) -> np.ndarray:
    """``int [n, n]``: the offset index (:data:`OFFSETS`) of agent ``l`` seen from agent ``k`` for
    cells' rows and columns ``rc [n, 2]``; -1 for ``l == k`` or more than 2 moves apart."""
    d = rc[None, :, :].astype(np.int64) - rc[:, None, :].astype(np.int64)  # [k, l, 2]: l - k
    inside = (np.abs(d[..., 0]) + np.abs(d[..., 1]) <= SIG_RADIUS)
    ids = _OFFSET_ID[np.clip(d[..., 0], -2, 2) + 2, np.clip(d[..., 1], -2, 2) + 2]
    return np.where(inside, ids, -1)


def signature(pattern: int, offset_id: int) -> int:
    """The pair key ``(pattern, offset)`` as one integer in ``0 .. N_SIGNATURES - 1``."""
    return int(pattern) * N_OFFSETS + int(offset_id)


# ---------------------------------------------------------------- the augmented head


class AugHead(nn.Module):
    """``Q_aug = Q_k + g[sig] * h(f)``: ``h`` shared by all signatures, ``g`` a per-signature gate
    that is 0 until the signature opens, so the head equals ``Q_k`` exactly at every opening."""

    def __init__(self, hidden: int = 64):
        super().__init__()
        self.h = nn.Sequential(nn.Linear(N_FEATURES, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                               nn.Linear(hidden, N_ACTIONS))
        self.gate = nn.Parameter(torch.zeros(N_SIGNATURES))

    def forward(self, qk: torch.Tensor, f: torch.Tensor, sig: torch.Tensor) -> torch.Tensor:
        return qk + self.gate[sig][:, None] * self.h(f)


def pair_features(qk, dist, finished, rc, obst_crop, cap, pairs) -> np.ndarray:
    """``float32 [P, N_FEATURES]``, the relative state of each pair ``(k, l)`` of ``pairs [P, 2]``:
    the offset (one-hot of 12; none beyond 2 moves), both agents' ``Q_k`` advantages (``Q - max Q``), both distances to
    their goals over the cap and the sign of their difference, whether ``l`` has finished, and
    ``k``'s 5 x 5 crops of obstacles (``obst_crop [n, 5, 5]``) and of the other agents."""
    k, l = pairs[:, 0], pairs[:, 1]
    P, n = len(pairs), len(qk)
    out = np.zeros((P, N_FEATURES), dtype=np.float32)
    d = rc[l].astype(np.int64) - rc[k].astype(np.int64)
    o = np.where(np.abs(d).sum(1) <= SIG_RADIUS, _OFFSET_ID[np.clip(d[:, 0], -2, 2) + 2, np.clip(d[:, 1], -2, 2) + 2], -1)
    out[np.flatnonzero(o >= 0), o[o >= 0]] = 1.0  # none for a pair gone further apart (a next state)
    adv = qk - qk.max(1, keepdims=True)
    c = N_OFFSETS
    out[:, c:c + 4], out[:, c + 4:c + 8] = adv[k], adv[l]
    c += 8
    out[:, c], out[:, c + 1] = dist[k] / cap, dist[l] / cap
    out[:, c + 2] = np.sign(dist[k].astype(np.float32) - dist[l])
    out[:, c + 3] = finished[l]
    c += 4
    s = 2 * CROP + 1
    out[:, c:c + s * s] = obst_crop[k].reshape(P, -1)
    c += s * s
    rel = rc[None, :, :].astype(np.int64) - rc[:, None, :].astype(np.int64)  # [k, j, 2]
    near = (np.abs(rel[..., 0]) <= CROP) & (np.abs(rel[..., 1]) <= CROP) & ~np.eye(n, dtype=bool)
    agents = np.zeros((n, s, s), dtype=np.float32)
    kk, jj = np.nonzero(near)
    agents[kk, rel[kk, jj, 0] + CROP, rel[kk, jj, 1] + CROP] = 1.0
    out[:, c:c + s * s] = agents[k].reshape(P, -1)
    return out


# ---------------------------------------------------------------- the learner's state


class TransferCQ:
    """Detector windows, open signatures, the augmented head and its replay buffer.  One instance
    is trained on the training maps (:func:`train`) and then run frozen on held-out maps."""

    def __init__(self, cfg: CQConfig, qk: transfer.Prelearned):
        self.cfg, self.qk = cfg, qk
        self.gamma = float(qk.config.gamma)
        self.t_crit = t_threshold(cfg.window, cfg.p_th)
        W = cfg.window
        self.w1 = np.zeros((N_PATTERNS * N_ACTIONS, W))
        self.w1_n = np.zeros(N_PATTERNS * N_ACTIONS, dtype=np.int64)
        self.w2 = np.zeros((N_PATTERNS * N_ACTIONS * N_OFFSETS, W))
        self.w2_n = np.zeros(N_PATTERNS * N_ACTIONS * N_OFFSETS, dtype=np.int64)
        self.opened = np.zeros(N_SIGNATURES, dtype=bool)
        self.opened_at = np.full(N_SIGNATURES, -1, dtype=np.int64)  # training episode
        self.cause = np.zeros(N_SIGNATURES, dtype=np.int8)
        self.head = AugHead(cfg.hidden)
        self.target = AugHead(cfg.hidden)
        self.target.load_state_dict(self.head.state_dict())
        self.opt = torch.optim.Adam(self.head.parameters(), lr=cfg.lr, foreach=True)
        B = cfg.buffer
        self.buf = {"qk": np.zeros((B, N_ACTIONS), np.float32), "f": np.zeros((B, N_FEATURES), np.float32),
                    "sig": np.zeros(B, np.int64), "a": np.zeros(B, np.int64), "r": np.zeros(B, np.float32),
                    "qk2": np.zeros((B, N_ACTIONS), np.float32), "f2": np.zeros((B, N_FEATURES), np.float32),
                    "sig2": np.full(B, -1, np.int64), "term": np.zeros(B, bool)}
        self.stored = 0
        self.steps = 0  # joint steps learnt from
        self.updates = 0
        self.losses: list[float] = []

    def open(self, sig: int, cause: int, episode: int) -> None:
        """Augment: from now on the head's value for ``sig`` is ``Q_k``'s (the gate is 0) and learns."""
        if not self.opened[sig]:
            self.opened[sig] = True
            self.opened_at[sig] = episode
            self.cause[sig] = cause
            with torch.no_grad():  # already 0 (no gradient reaches an unopened gate); stated, not assumed
                self.head.gate[sig] = 0.0

    def _differs(self, buf) -> bool:
        return bool(significant(buf, 0.0, self.t_crit)) and abs(float(buf.mean())) >= self.cfg.effect

    def detect(self, pattern_k, a, x, offsets_k, episode) -> bool:
        """Stages 1 and 2 for one agent's step (``x = r - ER``, ``offsets_k``: the offsets of the
        agents within 2 moves at the time of choosing); returns whether stage 1 was significant."""
        W = self.cfg.window
        row1 = pattern_k * N_ACTIONS + a
        self.w1[row1, self.w1_n[row1] % W] = x
        self.w1_n[row1] += 1
        if self.w1_n[row1] < W or not self._differs(self.w1[row1]):
            return False
        for o in offsets_k:
            row2 = row1 * N_OFFSETS + o
            self.w2[row2, self.w2_n[row2] % W] = x
            self.w2_n[row2] += 1
            sig = signature(pattern_k, o)
            if self.w2_n[row2] >= W and not self.opened[sig] and self._differs(self.w2[row2]):
                self.open(sig, BY_WAITING if self.w2[row2].mean() > 0 else BY_COLLISION, episode)
        return True

    def store(self, **batch) -> None:
        """Append matched transitions (arrays of one length) to the ring buffer."""
        n = len(batch["sig"])
        j = (self.stored + np.arange(n)) % self.cfg.buffer
        for key, val in batch.items():
            self.buf[key][j] = val
        self.stored += n

    def update(self, rng: np.random.Generator) -> None:
        """One minibatch of the CQ update with the P bootstrap (target head where the next pair is open)."""
        cfg = self.cfg
        n = min(self.stored, cfg.buffer)
        if n < max(cfg.warmup, cfg.batch):
            return
        idx = rng.integers(0, n, size=cfg.batch)
        b = {k: torch.from_numpy(v[idx]) for k, v in self.buf.items()}
        q = self.head(b["qk"], b["f"], b["sig"]).gather(1, b["a"][:, None]).squeeze(1)
        with torch.no_grad():
            nxt = b["qk2"].max(1).values
            if cfg.pessimistic:
                s2 = b["sig2"]
                open2 = torch.from_numpy(self.opened)[s2.clamp(min=0)] & (s2 >= 0)
                aug = self.target(b["qk2"], b["f2"], s2.clamp(min=0)).max(1).values
                nxt = torch.where(open2, aug, nxt)
            y = b["r"] + self.gamma * torch.where(b["term"], torch.zeros_like(nxt), nxt)
        loss = nn.functional.smooth_l1_loss(q, y)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.updates += 1
        self.losses.append(float(loss.detach()))
        if self.updates % cfg.target_every == 0:
            self.target.load_state_dict(self.head.state_dict())


# ---------------------------------------------------------------- one episode


def run_episode(cq: TransferCQ, maps: transfer.MapBank, patterns: np.ndarray, map_id: int, placement: mapf.Placement,
                rng: np.random.Generator, learn: bool, episode: int = 0, epsilon: float | None = None) -> dict:
    """One episode of the multi-agent phase on ``maps.maps[map_id]``.  ``learn``: detect, open, store
    and update; otherwise the open signatures and the head act frozen.  ``epsilon`` (on matched steps
    only; default ``cfg.epsilon`` when learning, else 0).  Returns each agent's arrival step (-1:
    never), collisions, matched steps, the signatures matched, and for the agents never home whether
    they ended stalled (at most 2 cells over the last :data:`STALL_STEPS` steps: waiting or
    oscillating) and whether a finished agent stood within 2 moves at the end (goals held, rule 7)."""
    cfg, qk_net = cq.cfg, cq.qk.net
    m = maps.maps[map_id]
    game = mapf.episode_game(m, placement, max_steps=cfg.max_steps)
    n, goals, channels = game.n_agents, game.goals, cq.qk.config.channels
    ids = np.full(n, map_id, dtype=np.int64)
    gbase = maps.offset[map_id]
    r = maps.radius
    obst = maps.win_obst[:, r - CROP:r + CROP + 1, r - CROP:r + CROP + 1]
    pos = game.starts.copy()
    active = pos != goals
    arrival = np.where(active, -1, 0).astype(np.int64)
    new_pos, reward = np.empty(n, np.int64), np.empty(n, np.float64)
    collided, s_i, s_b = np.zeros(n, np.bool_), np.empty(n, np.int64), np.empty((4, n), np.bool_)
    epsilon = (cfg.epsilon if learn else 0.0) if epsilon is None else epsilon

    def situation(p):
        """Q_k's values, distances, cells, patterns and the pair offsets at joint position ``p``."""
        with torch.no_grad():
            q = qk_net(torch.from_numpy(maps.features(ids, p, goals, channels))).numpy()
        rc = maps.rc[gbase + p]
        return {"q": q, "dist": maps.distance(ids, p, goals).astype(np.float32), "rc": rc, "pat": patterns[gbase + p],
                "off": offset_ids(rc), "crop": obst[gbase + p], "pos": p.copy()}

    def features(sit, fin, pairs):
        return pair_features(sit["q"], sit["dist"], fin, sit["rc"], sit["crop"], cfg.max_steps, pairs)

    cur = situation(pos)
    prev_pos, prev_match = None, np.zeros((n, n), bool)
    trail = np.tile(pos, (STALL_STEPS, 1))  # the last STALL_STEPS joint positions, for the stall diagnosis
    collisions = matched_steps = acted_steps = 0
    used = set()
    for t in range(1, game.max_steps + 1):
        finished = (~active).astype(np.float32)
        sig_mat = np.where(cur["off"] >= 0, cur["pat"][:, None] * N_OFFSETS + cur["off"], -1)
        match = (sig_mat >= 0) & cq.opened[np.maximum(sig_mat, 0)] & active[:, None]
        pairs = np.argwhere(match)
        actions = cur["q"].argmax(1)
        was_greedy_qk = active & ~match.any(1)
        if len(pairs):
            f = features(cur, finished, pairs)
            sig = sig_mat[pairs[:, 0], pairs[:, 1]]
            with torch.no_grad():
                qa = cq.head(torch.from_numpy(cur["q"][pairs[:, 0]]), torch.from_numpy(f), torch.from_numpy(sig)).numpy()
            for k in np.unique(pairs[:, 0]):
                rows = np.flatnonzero(pairs[:, 0] == k)
                if epsilon > 0 and rng.random() < epsilon:
                    actions[k] = rng.integers(N_ACTIONS)
                else:
                    actions[k] = qa[rows[rng.integers(len(rows)) if len(rows) > 1 else 0]].argmax()
                used.update(int(s) for s in sig[rows])
            matched_steps += int(match.any(1).sum())
        acted_steps += int(active.sum())
        was = active.copy()
        lands = game.nbr[pos, actions] == goals  # the lone agent's expectation: 0 on the goal, -1 else
        done = joint_step_into(game.nbr, game.cell_rc, goals, game.target, game.rewards, pos, active, actions,
                               new_pos, reward, collided, s_i, s_b)
        collisions += int(collided.sum())
        arrival[was & (pos == goals)] = t
        nxt = situation(pos)
        if learn:
            for k in np.flatnonzero(was):
                near = cur["off"][k]
                stage1 = cq.detect(int(cur["pat"][k]), int(actions[k]), float(reward[k]) - (0.0 if lands[k] else -1.0),
                                   [int(o) for o in near[near >= 0]], episode)
                if (cfg.break_deadlock and not stage1 and was_greedy_qk[k] and prev_pos is not None and active[k]
                        and pos[k] == prev_pos[k]):
                    for l in np.flatnonzero(prev_match[k]):
                        o_now, o_then = nxt["off"][k, l], cur["off"][k, l]
                        if o_now >= 0 and o_then >= 0 and cq.opened[nxt["pat"][k] * N_OFFSETS + o_now]:
                            cq.open(signature(cur["pat"][k], o_then), BY_DEADLOCK, episode)
            if len(pairs):
                k, l = pairs[:, 0], pairs[:, 1]
                fin2 = (~active).astype(np.float32)
                sig2 = np.where(nxt["off"][k, l] >= 0, nxt["pat"][k] * N_OFFSETS + nxt["off"][k, l], -1)
                term = ~active[k] | done
                cq.store(qk=cur["q"][k], f=f, sig=sig, a=actions[k], r=reward[k], qk2=nxt["q"][k],
                         f2=features(nxt, fin2, pairs), sig2=sig2, term=term)
            cq.steps += 1
            if cq.steps % cfg.update_every == 0:
                cq.update(rng)
        prev_pos, prev_match = cur["pos"], match
        trail[t % STALL_STEPS] = pos
        cur = nxt
        if done:
            break
    home = arrival >= 0
    stalled = ~home & (np.array([len(np.unique(trail[:, k])) for k in range(n)]) <= 2)
    off = offset_ids(maps.rc[gbase + pos])
    by_finished = ~home & ((off >= 0) & (pos == goals)[None, :]).any(1)
    return {"arrival": arrival, "collisions": collisions, "matched_steps": matched_steps, "acted_steps": acted_steps,
            "signatures": used, "stalled": stalled, "by_finished": by_finished}


# ---------------------------------------------------------------- training and evaluation


def train(cfg: CQConfig, qk: transfer.Prelearned, maps: transfer.MapBank | None = None, log_every: int = 0,
          out=None) -> TransferCQ:
    """The multi-agent phase on the training maps: ``cfg.episodes`` episodes, each a training map
    drawn uniformly with a new placement (episode seed = the episode's number)."""
    maps = maps if maps is not None else transfer.bank(cfg.kind, cfg.size, mapf.map_seeds("train", cfg.maps),
                                                       qk.config.radius)
    if any(m.split == "held_out" for m in maps.maps):
        raise _err("training takes training maps only (mapf.map_seeds('train', ...) or hand-made)")
    if maps.radius != qk.config.radius:
        raise _err(f"the map bank's radius {maps.radius} differs from Q_k's {qk.config.radius}")
    patterns = pattern_ids(maps)
    with transfer._threads(1):
        torch.manual_seed(cfg.seed)
        rng = np.random.default_rng([cfg.seed, 314])
        cq = TransferCQ(cfg, qk)
        t0 = time.perf_counter()
        hist = {"csr": [], "agent": [], "matched": [], "collisions": []}
        for ep in range(cfg.episodes):
            map_id = int(rng.integers(len(maps)))
            pl = mapf.place(maps.maps[map_id], cfg.n_agents, ep)
            res = run_episode(cq, maps, patterns, map_id, pl, rng, learn=True, episode=ep)
            home = res["arrival"] >= 0
            hist["csr"].append(float(home.all()))
            hist["agent"].append(float(home.mean()))
            hist["matched"].append(res["matched_steps"] / max(1, res["acted_steps"]))
            hist["collisions"].append(res["collisions"])
            if log_every and (ep + 1) % log_every == 0:
                sl = slice(-log_every, None)
                print(f"  episode {ep + 1:>6}  CSR {np.mean(hist['csr'][sl]):.3f}  agent {np.mean(hist['agent'][sl]):.3f}  "
                      f"matched {np.mean(hist['matched'][sl]):.3f}  collisions {np.mean(hist['collisions'][sl]):.0f}  "
                      f"open {int(cq.opened.sum())}  updates {cq.updates}  "
                      f"loss {np.mean(cq.losses[-500:]) if cq.losses else float('nan'):.3f}  "
                      f"{time.perf_counter() - t0:.0f} s", file=out or sys.stdout, flush=True)
        cq.info = {"train_s": time.perf_counter() - t0, "episodes": cfg.episodes, "updates": cq.updates,
                   "matched_transitions": cq.stored, "opened": int(cq.opened.sum()),
                   "opened_by": {name: int((cq.cause == c).sum()) for name, c in
                                 (("collision", BY_COLLISION), ("waiting", BY_WAITING), ("deadlock", BY_DEADLOCK))},
                   "loss_last": float(np.mean(cq.losses[-500:])) if cq.losses else None,
                   "last_200": {k: float(np.mean(v[-200:])) if v else None for k, v in hist.items()}}
    cq.head.eval()
    return cq


def evaluate(cq: TransferCQ, kind: str, size: int, seeds, n_agents: int, episode_seed: int = 0,
             density: float = mapf.DEFAULT_DENSITY, epsilon: float = 0.0) -> dict:
    """The frozen phase on one episode per map of ``seeds`` (the placements of
    :func:`deepcq.neural.transfer.evaluate_multi`): CSR, per-agent success, SoC / lower bound,
    collisions, the share of steps acted on a match, the signatures matched and how many of them
    were open from training."""
    maps_l = [mapf.make_map(kind, size, int(s), density) for s in seeds]
    placements = [mapf.place(m, n_agents, episode_seed) for m in maps_l]
    mb = transfer.MapBank(maps_l, cq.qk.config.radius)
    patterns = pattern_ids(mb)
    rng = np.random.default_rng([cq.cfg.seed, 271])
    rows, used = [], set()
    matched = acted = failed = stalled = by_finished = 0
    t0 = time.perf_counter()
    with transfer._threads(1):
        for i, pl in enumerate(placements):
            res = run_episode(cq, mb, patterns, i, pl, rng, learn=False, epsilon=epsilon)
            home = res["arrival"] >= 0
            lower = int(mb.distance(i, pl.starts, pl.goals).sum())
            soc = int(np.where(home, res["arrival"], cq.cfg.max_steps).sum())
            rows.append({"csr": float(home.all()), "agent_success": float(home.mean()), "soc_ratio": soc / lower,
                         "collisions": res["collisions"]})
            failed += int((res["arrival"] < 0).sum())
            stalled += int(res["stalled"].sum())
            by_finished += int(res["by_finished"].sum())
            matched += res["matched_steps"]
            acted += res["acted_steps"]
            used |= res["signatures"]
    out = transfer._summary(rows)
    out.update(collisions=float(np.mean([r["collisions"] for r in rows])), matched_share=matched / max(1, acted),
               signatures_matched=len(used), wall_s=time.perf_counter() - t0,
               held_out_patterns=int(len(np.unique(patterns))), agents_failed=failed,
               failed_stalled=stalled / max(1, failed), failed_by_finished=by_finished / max(1, failed))
    return out


def load_qk(path: str | Path) -> transfer.Prelearned:
    """A ``Q_k`` written by ``python -m deepcq.neural.transfer --save PATH``."""
    p = Path(path)
    if not p.is_file():
        raise _err(f"--qk {str(path)!r} is not a file; write one with python -m deepcq.neural.transfer --save PATH")
    try:
        saved = torch.load(p, weights_only=True)
        c = dict(saved["config"])
        c["channels"] = tuple(c["channels"])
        cfg = transfer.TransferConfig(**c)
        net = transfer.make_net(len(cfg.channels), cfg.radius, cfg.net, cfg.hidden)
        net.load_state_dict(saved["state_dict"])
    except Exception as exc:  # a file that is not one of transfer's checkpoints: say so in one line
        raise _err(f"--qk {str(path)!r} is not a Q_k checkpoint of deepcq.neural.transfer "
                   f"({type(exc).__name__}: {str(exc).splitlines()[0][:120] if str(exc) else ''})") from None
    net.eval()
    return transfer.Prelearned(net=net, config=cfg, info={"loaded_from": str(path)})


def study(cfg: CQConfig, qk: transfer.Prelearned, eval_maps: int = 128, eval_agents=(8,), episode_seed: int = 0,
          log_every: int = 0, out=None) -> dict:
    """Train on the training maps, then on ``eval_maps`` held-out maps per number of agents: the
    frozen CQ phase (greedy, and epsilon-random on matched steps as it learnt), the control (the same
    signatures open with an untrained head, i.e. ``Q_k`` plus epsilon on those steps: what the
    exploration alone does), independent greedy ``Q_k`` and the planner, on the same episodes."""
    eval_maps = _int("eval_maps", eval_maps, 1, mapf.HELD_OUT_START)
    for a in eval_agents:
        _int("eval agents", a, mapf.MIN_AGENTS, mapf.MAX_AGENTS)
    held = mapf.map_seeds("held_out", eval_maps)
    mapf.check_disjoint(mapf.map_seeds("train", cfg.maps), held)
    t0 = time.perf_counter()
    maps = transfer.bank(cfg.kind, cfg.size, mapf.map_seeds("train", cfg.maps), qk.config.radius)
    build_s = time.perf_counter() - t0
    train_patterns = np.unique(pattern_ids(maps))
    cq = train(cfg, qk, maps, log_every, out)
    control = TransferCQ(cfg, qk)  # the same signatures open, the head untrained (= Q_k): the noise alone
    control.opened[:] = cq.opened
    empty = TransferCQ(cfg, qk)  # nothing open: independent greedy Q_k, for its stall diagnosis
    rows = []
    for n in eval_agents:
        row = {"n_agents": n, "cq": evaluate(cq, cfg.kind, cfg.size, held, n, episode_seed),
               "cq_eps": evaluate(cq, cfg.kind, cfg.size, held, n, episode_seed, epsilon=cfg.epsilon),
               "control": evaluate(control, cfg.kind, cfg.size, held, n, episode_seed, epsilon=cfg.epsilon)}
        base = transfer.evaluate_multi(qk, cfg.kind, cfg.size, held, n, episode_seed)
        row["independent"] = dict(base["net"], wall_s=base["net_s"])
        alone = evaluate(empty, cfg.kind, cfg.size, held, n, episode_seed)  # nothing open: the same policy (tested)
        row["independent"].update({k: alone[k] for k in ("agents_failed", "failed_stalled", "failed_by_finished")})
        row["planner"] = dict(base["planner"], wall_s=base["planner_s"])
        rows.append(row)
    return {"config": dataclasses.asdict(cfg), "qk": {**dataclasses.asdict(qk.config), "channels": list(qk.config.channels),
                                                      **{k: v for k, v in qk.info.items() if k == "loaded_from"}},
            "train": cq.info, "build_s": build_s, "train_patterns": int(len(train_patterns)),
            "signature_keys": {"stage1": N_PATTERNS * N_ACTIONS, "stage2": N_PATTERNS * N_ACTIONS * N_OFFSETS,
                               "pairs": N_SIGNATURES, "pairs_possible_on_train": int(len(train_patterns)) * N_OFFSETS},
            "held_out_maps": [int(held[0]), int(held[-1])], "eval": rows, "torch_threads": 1, "learner": cq}


def table(result: dict) -> list[str]:
    """The printed table of :func:`study`."""
    cfg, tr = result["config"], result["train"]
    lines = [f"CQ phase trained on {cfg['maps']} training {cfg['kind']} {cfg['size']}x{cfg['size']} maps, "
             f"{cfg['n_agents']} agents, {tr['episodes']} episodes, {tr['updates']:,} updates, "
             f"{tr['train_s']:.0f} s on 1 thread; signatures opened {tr['opened']} "
             f"(collision {tr['opened_by']['collision']}, waiting {tr['opened_by']['waiting']}, "
             f"deadlock {tr['opened_by']['deadlock']}) of {result['signature_keys']['pairs_possible_on_train']} "
             f"possible ({result['train_patterns']} patterns x {N_OFFSETS} offsets)",
             "", f"held-out {cfg['kind']} maps {result['held_out_maps'][0]}..{result['held_out_maps'][1]}, one episode each, "
             f"cap {cfg['max_steps']}:",
             f"{'agents':>6} {'who':28} {'CSR':>6} {'agent':>6} {'SoC/LB':>7} {'solved':>7} {'coll/ep':>8} "
             f"{'matched':>8} {'sigs':>5} {'stalled':>8} {'by fin.':>8} {'wall s':>7}"]
    legend = ("matched: share of agent steps acted on an open signature; sigs: signatures matched; of the agents "
              f"never home, stalled: on at most 2 cells over the last {STALL_STEPS} steps, by fin.: a finished agent "
              "within 2 moves at the end")
    for row in result["eval"]:
        eps = cfg["epsilon"]
        for who, key in (("CQ frozen, greedy", "cq"), (f"CQ frozen, eps {eps:g} matched", "cq_eps"),
                         (f"control: Q_k, eps {eps:g} matched", "control"), ("independent greedy Q_k", "independent"),
                         ("prioritised planner", "planner")):
            s = row[key]
            coll = f"{s['collisions']:>8.1f}" if "collisions" in s else f"{'-':>8}"
            matched = f"{s['matched_share']:>8.3f}" if "matched_share" in s else f"{'-':>8}"
            sigs = f"{s['signatures_matched']:>5}" if "signatures_matched" in s else f"{'-':>5}"
            stall = (f"{s['failed_stalled']:>8.3f} {s['failed_by_finished']:>8.3f}" if "failed_stalled" in s
                     else f"{'-':>8} {'-':>8}")
            lines.append(f"{row['n_agents']:>6} {who:28} {s['csr']:>6.3f} {s['agent_success']:>6.3f} {s['soc_ratio']:>7.3f} "
                         f"{s['soc_ratio_solved']:>7.3f} {coll} {matched} {sigs} {stall} {s['wall_s']:>7.1f}")
    return lines + [legend]


def main(argv=None) -> int:
    d = CQConfig()
    ap = transfer._Parser(
        prog="python -m deepcq.neural.transfer_cq",
        description="The CQ family's multi-agent phase on the mapf family, keyed on local signatures (3x3 obstacle "
                    "pattern, the other agent's offset within 2 moves, the action) so that what opens at one corridor "
                    "is matched at the next: trained on training maps with new starts and goals every episode, then "
                    "run frozen on held-out maps beside independent greedy Q_k and the prioritised planner on the "
                    "same episodes. Prints the table; writes only the JSON that --json names "
                    f"(default {DEFAULT_JSON}) and, with --save, the trained phase. One torch thread. "
                    "With --qk at the defaults it takes about 6 minutes "
                    "(measured on one shared core: training 250-290 s, evaluation 1 min; 7 min with --eval-agents 8 16); "
                    "without --qk, add the Q_k training (--qk-steps 15000: about 2 minutes).")
    ap.add_argument("--qk", default=None,
                    help="Q_k checkpoint written by python -m deepcq.neural.transfer --save PATH; without it a small "
                         "Q_k is trained first (--qk-steps)")
    ap.add_argument("--qk-steps", type=transfer._positive("--qk-steps"), default=15000,
                    help="steps of the Q_k trained when --qk is not given [%(default)s]")
    ap.add_argument("--maps", type=transfer._positive("--maps"), default=d.maps, help="training maps [%(default)s]")
    ap.add_argument("--size", type=transfer._positive("--size", mapf.MIN_SIZE), default=d.size,
                    help="map side [%(default)s]")
    ap.add_argument("--agents", type=transfer._positive("--agents", mapf.MIN_AGENTS), default=d.n_agents,
                    help="agents per training episode [%(default)s]")
    ap.add_argument("--episodes", type=transfer._positive("--episodes", 0), default=d.episodes,
                    help="training episodes [%(default)s]")
    ap.add_argument("--window", type=transfer._positive("--window", 2), default=d.window,
                    help="detector window W [%(default)s]")
    ap.add_argument("--p-th", type=transfer._number("--p-th"), default=d.p_th, help="t-test threshold [%(default)s]")
    ap.add_argument("--epsilon", type=transfer._number("--epsilon"), default=d.epsilon,
                    help="exploration on matched steps [%(default)s]")
    ap.add_argument("--lr", type=transfer._number("--lr"), default=d.lr, help="Adam step size [%(default)s]")
    ap.add_argument("--hidden", type=transfer._positive("--hidden"), default=d.hidden, help="head hidden units [%(default)s]")
    ap.add_argument("--no-bd", action="store_true", help="without break-deadlock")
    ap.add_argument("--no-p", action="store_true", help="without the pessimistic bootstrap")
    ap.add_argument("--seed", type=transfer._positive("--seed", 0), default=d.seed, help="seed [%(default)s]")
    ap.add_argument("--eval-maps", type=transfer._positive("--eval-maps"), default=128,
                    help="held-out maps [%(default)s]")
    ap.add_argument("--eval-agents", type=transfer._positive("--eval-agents", mapf.MIN_AGENTS), nargs="+", default=[8],
                    help="agents per evaluation episode, one table row group each [%(default)s]")
    ap.add_argument("--episode-seed", type=transfer._positive("--episode-seed", 0), default=0,
                    help="placement seed of the evaluation episodes [%(default)s]")
    ap.add_argument("--log-every", type=transfer._positive("--log-every", 0), default=100,
                    help="progress line every N training episodes, 0 none [%(default)s]")
    ap.add_argument("--json", default=DEFAULT_JSON, help="the JSON written [%(default)s]")
    ap.add_argument("--save", default=None,
                    help="also write the trained phase (open signatures, head, config; load_cq reads it) here [none]")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        cfg = CQConfig(size=args.size, maps=args.maps, n_agents=args.agents, episodes=args.episodes,
                       window=args.window, p_th=args.p_th, epsilon=args.epsilon, lr=args.lr, hidden=args.hidden,
                       break_deadlock=not args.no_bd, pessimistic=not args.no_p, seed=args.seed)
        for a in args.eval_agents:  # before any training
            _int("--eval-agents", a, mapf.MIN_AGENTS, mapf.MAX_AGENTS)
        t0 = time.perf_counter()
        if args.qk:
            qk = load_qk(args.qk)
            if qk.config.size != cfg.size or qk.config.kind != cfg.kind:
                raise _err(f"--qk was trained on {qk.config.kind} {qk.config.size}x{qk.config.size}, "
                           f"not {cfg.kind} {cfg.size}x{cfg.size}; allowed: a Q_k of the same kind and size")
        else:
            qk = transfer.train(transfer.TransferConfig(size=cfg.size, maps=cfg.maps, steps=args.qk_steps, seed=cfg.seed),
                                log_every=0)
        result = study(cfg, qk, args.eval_maps, tuple(args.eval_agents), args.episode_seed, args.log_every)
        result["wall_s"] = time.perf_counter() - t0
    except ValueError as exc:
        ap.exit(2, f"{ap.prog}: error: {exc}\n")
    learner = result.pop("learner")
    transfer.report_run(result, "python -m deepcq.neural.transfer_cq", argv, table, args.json)
    if args.save:
        save_cq(args.save, learner, args.qk)
        print(f"wrote {args.save}")
    return 0


def save_cq(path: str | Path, cq: TransferCQ, qk_path: str | None = None) -> None:
    """The trained phase as :func:`load_cq` reads it: config, open signatures and their causes, the head."""
    from deepcq import io as dio

    dio.torch_save(path, {"config": dataclasses.asdict(cq.cfg), "qk": qk_path, "opened": torch.from_numpy(cq.opened),
                          "cause": torch.from_numpy(cq.cause), "head": cq.head.state_dict(),
                          "info": getattr(cq, "info", {})})


def load_cq(path: str | Path, qk: transfer.Prelearned) -> TransferCQ:
    """The phase written by ``python -m deepcq.neural.transfer_cq --save PATH``, on ``qk`` (the ``Q_k`` it
    was trained on: :func:`load_qk` of its ``--qk``), frozen."""
    p = Path(path)
    if not p.is_file():
        raise _err(f"--cq {str(path)!r} is not a file; write one with python -m deepcq.neural.transfer_cq --save PATH")
    try:
        saved = torch.load(p, weights_only=True)
        cq = TransferCQ(CQConfig(**saved["config"]), qk)
        cq.opened[:] = saved["opened"].numpy()
        cq.cause[:] = saved["cause"].numpy()
        cq.head.load_state_dict(saved["head"])
        cq.info = dict(saved.get("info") or {}, loaded_from=str(path), qk=saved.get("qk"))
    except Exception as exc:  # not one of this module's files: one line
        raise _err(f"--cq {str(path)!r} is not a CQ phase saved by deepcq.neural.transfer_cq "
                   f"({type(exc).__name__}: {str(exc).splitlines()[0][:120] if str(exc) else ''})") from None
    cq.head.eval()
    return cq


if __name__ == "__main__":
    sys.exit(main())
