"""Prelearning ``Q_k`` across maps, and its zero-shot test on maps never seen (issue 31, items 2-3).

The tabular ``Q_k`` and the mlp backend's one-hot copy of it know one maze and one goal.  Here one
network, shared by every agent and every map, reads the egocentric window of
:func:`deepcq.envs.mapf.observe` and is prelearned once, by DQN, on single-agent episodes over the
TRAINING map seeds (:func:`deepcq.envs.mapf.map_seeds`), a new map, start and goal every episode;
it is then run greedily, without any further learning, on HELD-OUT maps.

Features (:data:`DEFAULT_CHANNELS`).  Of ``mapf.observe``'s four 11 x 11 channels the network reads
obstacles, own goal and cost-to-go, and not the agents channel: alone on the map that channel is
the constant centre cell, so its input weights off the centre never receive a gradient during
prelearning and would, next to other agents, only pass their random initial values on.  Other
agents belong to the augmented head (issue 31 item 4), not to ``Q_k``.  Without cost-to-go the
window shows the walls within 5 cells and the goal's direction (POGEMA's observation), which in a
corridor maze does not tell which way round a wall leads home; with it the network reads which
neighbours lie closer to the goal, the same on every map.  That channel is relative, though: the
windows of a cell and of its better neighbour look alike, so the values DQN bootstraps from cannot
tell them apart (the value of a state, about ``-(1 - gamma^d) / (1 - gamma)``, depends on the
distance ``d``, which no relative channel shows).  Hence a fourth channel of ours, ``distance``
(``d / 128`` per window cell): the lone agent's value is then a function of its input.  The
ablation in docs/generalisation.md measures the three sets at one budget.

Learner: double DQN (the online network picks the next action, the target network values it,
hard-synced every ``target_every`` updates) with a Huber loss and Adam, on 4-step returns, gamma 0.9.
Double DQN because the max over four noisy estimates otherwise overestimates, and every wall bump
looks alike from inside.  n-step and the short horizon because 1-step targets carry the goal's value
back one cell per target sync: with gamma 0.95 and 8-step returns, 10,000 steps gave greedy success 0.06
on 32 held-out mazes, with gamma 0.9 and 4-step returns 0.42 (the exploration detours n-step carries
into the targets cost less than the slow propagation).  Episodes are batched: ``envs`` environments, each on its own
training map, stepped together with numpy (:class:`MapBank`), so torch sees one forward of ``envs``
rows per step and one minibatch update per step.  The replay buffer stores (map, cell, goal,
action, reward, next cell, terminal) as integers and the windows are rebuilt from them on sampling,
so a million transitions cost 25 MB.

Move rules: the project's own for a single agent (docs/behaviour.md 2): a move into an obstacle or
the edge is a bump and leaves the agent in place, every move or bump gives -1, reaching the goal
gives 0 and ends the episode, the cap is 128 steps (POGEMA's).  :meth:`MapBank.step` is checked
against :func:`deepcq.envs.dynamics.joint_step_into` in the tests.  Hitting the cap truncates the
episode but is not a terminal state (the target still bootstraps).

Same seed, same network: torch's CPU kernels on one thread (``train`` sets it for its duration),
``torch.manual_seed``, and one numpy Generator for maps, starts, goals, exploration and sampling.

Measured (``python -m deepcq.neural.transfer``; numbers and commands in docs/generalisation.md):

=================================================  ========  ===============  ========
run (maze 20 x 20, 512 training maps, 1 thread)     train s   single: success  8 agents
                                                              train / held-out CSR / agent
=================================================  ========  ===============  ========
default channels, ``--steps 60000``                  385      0.905 / 0.919    0.023 / 0.541
default channels, ``--steps 15000``                  106      0.782 / 0.764    0.008 / 0.461
no distance channel, ``--steps 15000``                97      0.645 / 0.649    0.016 / 0.421
obstacles and goal only, ``--steps 15000``           124      0.141 / 0.142    0.000 / 0.116
prioritised planner on the same 8-agent episodes       -            -          0.992 / 0.999
=================================================  ========  ===============  ========

Successful single-agent paths are shortest paths (1.000-1.010 x).

``python -m deepcq.neural.transfer --maps 512 --steps N --eval-maps 128 --json PATH`` trains, runs
the evaluations of :func:`evaluate_single` and :func:`evaluate_multi` and prints the table.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import sys
import time

import numpy as np
import torch
from torch import nn

from deepcq import io as dio
from deepcq.envs import mapf
from deepcq.params import check_int, check_number
from deepcq.envs.dynamics import joint_step_into

#: mapf.observe's channels ("obstacles", "agents", "goal", "cost_to_go") and "distance": the own goal's
#: shortest-path distance from each window cell over the cap, clipped to [0, 1] (1 on obstacles and outside)
CHANNELS = mapf.CHANNELS + ("distance",)
DEFAULT_CHANNELS = ("obstacles", "goal", "cost_to_go", "distance")
NETS = ("mlp", "conv")
N_ACTIONS = 4
DEFAULT_JSON = "outputs/transfer/transfer.json"


# ---------------------------------------------------------------- checks


_int = functools.partial(check_int, "transfer: ")
_float = functools.partial(check_number, "transfer: ")


def check_channels(channels) -> tuple[str, ...]:
    """The channels as a tuple of names of :data:`CHANNELS` (one-line ValueError otherwise)."""
    if isinstance(channels, str):
        channels = tuple(c.strip() for c in channels.split(",") if c.strip())
    channels = tuple(channels)
    bad = [c for c in channels if c not in CHANNELS]
    if bad or not channels or len(set(channels)) != len(channels):
        what = f"unknown channel {bad[0]!r}" if bad else ("no channel" if not channels else "a channel twice")
        raise ValueError(f"transfer: {what}; allowed: distinct names of {', '.join(CHANNELS)}")
    return channels


@dataclasses.dataclass(frozen=True)
class TransferConfig:
    """Everything a prelearning run depends on (with the seed, the network it gives)."""

    kind: str = "maze"  # map kind of the training maps
    size: int = 20  # cells a side
    maps: int = 512  # training maps: seeds 0 .. maps-1 of mapf.map_seeds("train")
    steps: int = 60_000  # training iterations: every env steps once, then one minibatch update
    envs: int = 64  # environments stepped together
    batch: int = 128  # minibatch of each update
    buffer: int = 200_000  # replay capacity in transitions
    warmup: int = 2_000  # transitions before the first update
    lr: float = 1e-3
    gamma: float = 0.9
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_frac: float = 0.3  # share of the steps over which epsilon falls linearly
    target_every: int = 100  # updates between target-network syncs
    nstep: int = 4  # n-step returns (1: plain double DQN)
    hidden: int = 128
    net: str = "mlp"
    channels: tuple = DEFAULT_CHANNELS
    radius: int = mapf.DEFAULT_RADIUS
    max_steps: int = mapf.DEFAULT_MAX_STEPS
    density: float = mapf.DEFAULT_DENSITY  # random maps only
    seed: int = 0

    def __post_init__(self):
        if self.kind not in mapf.KINDS:
            raise ValueError(f"transfer: unknown map kind {self.kind!r}; allowed: {', '.join(mapf.KINDS)}")
        _int("size", self.size, mapf.MIN_SIZE, mapf.MAX_SIZE)
        _int("maps", self.maps, 1, mapf.HELD_OUT_START)
        for name in ("steps", "envs", "batch", "buffer", "target_every", "hidden", "max_steps", "nstep"):
            _int(name, getattr(self, name), 1)
        _int("warmup", self.warmup, 0)
        _int("radius", self.radius, 1, 16)
        _int("seed", self.seed, 0)
        _float("lr", self.lr, 0.0, 1.0, lo_open=True)
        _float("gamma", self.gamma, 0.0, 1.0)
        for name in ("eps_start", "eps_end", "eps_frac"):
            _float(name, getattr(self, name), 0.0, 1.0)
        if self.net not in NETS:
            raise ValueError(f"transfer: unknown net {self.net!r}; allowed: {', '.join(NETS)}")
        object.__setattr__(self, "channels", check_channels(self.channels))
        if self.batch > self.buffer:
            raise ValueError(f"transfer: batch={self.batch} exceeds the buffer ({self.buffer}); allowed: batch <= buffer")
        if self.nstep > self.max_steps:
            raise ValueError(f"transfer: nstep={self.nstep} exceeds max_steps={self.max_steps}; allowed: nstep <= max_steps")

    def train_seeds(self) -> np.ndarray:
        return mapf.map_seeds("train", self.maps)


# ---------------------------------------------------------------- many maps as flat arrays


class MapBank:
    """Many maps as flat arrays, so single-agent episodes on different maps step and observe together.

    Cells are local to their map (``0 .. n_free-1``, the map's game's numbering); ``map_id`` indexes
    ``maps``.  :meth:`features` gives, for a batch of (map, cell, goal), the channels of
    :func:`mapf.observe` for an agent alone on its map; :meth:`step` the single-agent move.
    """

    def __init__(self, maps, radius: int = mapf.DEFAULT_RADIUS, cap: int = mapf.DEFAULT_MAX_STEPS):
        self.maps = list(maps)
        self.cap = float(_int("cap", cap, 1))
        if not self.maps:
            raise ValueError("transfer: a map bank needs at least one map")
        self.radius = _int("radius", radius, 1, 16)
        n_free = np.array([m.n_free for m in self.maps], dtype=np.int64)
        self.n_free = n_free
        self.offset = np.concatenate([[0], np.cumsum(n_free)[:-1]]).astype(np.int64)
        self.dist_offset = np.concatenate([[0], np.cumsum(n_free * n_free)[:-1]]).astype(np.int64)
        self.nbr = np.concatenate([m.game.nbr for m in self.maps]).astype(np.int32)  # local cells
        self.rc = np.concatenate([m.game.cell_rc for m in self.maps]).astype(np.int16)
        wins = [m.windows(self.radius) for m in self.maps]
        self.win_index = np.concatenate([w[0] for w in wins]).astype(np.int16)
        self.win_obst = np.concatenate([w[1] for w in wins])
        self.dist = np.concatenate([m.distances.ravel() for m in self.maps])
        for m in self.maps:  # the per-map caches are copied into the bank; free them
            m.__dict__.pop("_window_cache", None)
            m.__dict__.pop("distances", None)

    def __len__(self) -> int:
        return len(self.maps)

    def distance(self, map_id, a, b) -> np.ndarray:
        """Shortest-path move distances between local cells ``a`` and ``b`` of ``map_id``."""
        map_id = np.asarray(map_id)
        return self.dist[self.dist_offset[map_id] + np.asarray(a) * self.n_free[map_id] + np.asarray(b)]

    def step(self, map_id, cell, action) -> np.ndarray:
        """The cell after ``action`` (a bump into an obstacle or the edge stays)."""
        return self.nbr[self.offset[map_id] + cell, action].astype(np.int64)

    def random_pairs(self, map_id, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """A start and a distinct goal per entry of ``map_id``, uniform over the map's free cells."""
        f = self.n_free[map_id]
        start = (rng.random(len(f)) * f).astype(np.int64)
        goal = (rng.random(len(f)) * (f - 1)).astype(np.int64)
        goal += goal >= start
        return start, goal

    def features(self, map_id, cell, goal, channels=DEFAULT_CHANNELS) -> np.ndarray:
        """``float32 [B, C, 2r+1, 2r+1]``: :func:`mapf.observe`'s ``channels`` of a lone agent."""
        channels = check_channels(channels)
        map_id, cell, goal = (np.asarray(x, dtype=np.int64) for x in (map_id, cell, goal))
        r, w = self.radius, 2 * self.radius + 1
        g = self.offset[map_id] + cell
        out = np.zeros((len(g), len(channels), w, w), dtype=np.float32)
        need_idx = "cost_to_go" in channels or "distance" in channels
        for c, name in enumerate(channels):
            if name == "obstacles":
                out[:, c] = self.win_obst[g]
            elif name == "agents":
                out[:, c, r, r] = 1.0
            elif name == "goal":
                off = np.clip(self.rc[self.offset[map_id] + goal].astype(np.int64) - self.rc[g], -r, r) + r
                out[np.arange(len(g)), c, off[:, 0], off[:, 1]] = 1.0
        if need_idx:
            idx = self.win_index[g].astype(np.int64)
            inside = idx >= 0
            base = self.dist_offset[map_id] + goal * self.n_free[map_id]
            d_cell = self.dist[base[:, None, None] + np.where(inside, idx, 0)].astype(np.float32)
            d_own = self.dist[base + cell].astype(np.float32)[:, None, None]
            if "cost_to_go" in channels:
                ctg = np.clip((d_own - d_cell) / (2 * r), -1.0, 1.0)
                out[:, channels.index("cost_to_go")] = np.where(inside, ctg, -1.0)
            if "distance" in channels:
                far = np.minimum(d_cell / self.cap, 1.0)
                out[:, channels.index("distance")] = np.where(inside, far, 1.0)
        return out


def bank(kind: str, size: int, seeds, radius: int = mapf.DEFAULT_RADIUS, density: float = mapf.DEFAULT_DENSITY) -> MapBank:
    """The maps ``seeds`` of ``(kind, size)`` as one :class:`MapBank`."""
    return MapBank([mapf.make_map(kind, size, int(s), density) for s in np.asarray(seeds).ravel()], radius)


# ---------------------------------------------------------------- the network


def make_net(n_channels: int, radius: int = mapf.DEFAULT_RADIUS, net: str = "mlp", hidden: int = 256) -> nn.Module:
    """``Q_k`` for every agent and map: window ``[B, C, w, w]`` -> 4 action values.

    ``mlp``: two hidden ReLU layers on the flattened window.  ``conv``: two 3 x 3 convolutions
    (16 channels, then 32 with stride 2) before one hidden layer, the local-pattern prior.
    """
    w = 2 * radius + 1
    if net == "mlp":
        return nn.Sequential(nn.Flatten(), nn.Linear(n_channels * w * w, hidden), nn.ReLU(),
                             nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, N_ACTIONS))
    if net == "conv":
        side = (w - 3) // 2 + 1
        return nn.Sequential(nn.Conv2d(n_channels, 16, 3, padding=1), nn.ReLU(), nn.Conv2d(16, 32, 3, stride=2),
                             nn.ReLU(), nn.Flatten(), nn.Linear(32 * side * side, hidden), nn.ReLU(),
                             nn.Linear(hidden, N_ACTIONS))
    raise ValueError(f"transfer: unknown net {net!r}; allowed: {', '.join(NETS)}")


@dataclasses.dataclass
class Prelearned:
    """A prelearned ``Q_k``: the network, the config it came from, and how training went."""

    net: nn.Module
    config: TransferConfig
    info: dict

    def greedy(self, x: np.ndarray) -> np.ndarray:
        """Greedy actions (first maximum) for windows ``x [B, C, w, w]``."""
        with torch.no_grad():
            return self.net(torch.from_numpy(np.ascontiguousarray(x))).argmax(1).numpy()

    def state_dict(self) -> dict:
        return {k: v.clone() for k, v in self.net.state_dict().items()}


@contextlib.contextmanager
def _threads(n: int):
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# ---------------------------------------------------------------- prelearning


def train(cfg: TransferConfig, log_every: int = 0, out=None, maps: MapBank | None = None) -> Prelearned:
    """Prelearn ``Q_k`` by double DQN on single-agent episodes over ``cfg``'s training maps.

    Every iteration steps ``cfg.envs`` episodes (epsilon-greedy) and makes one update on a
    minibatch from the replay buffer.  ``maps`` (a bank of training maps) skips building it.
    ``log_every``: print a progress line every that many iterations to ``out``.
    """
    t_build = time.perf_counter()
    seeds = cfg.train_seeds()
    maps = maps if maps is not None else bank(cfg.kind, cfg.size, seeds, cfg.radius, cfg.density)
    if any(m.split == "held_out" for m in maps.maps):
        raise ValueError("transfer: prelearning takes training maps only (mapf.map_seeds('train', ...) or hand-made)")
    build_s = time.perf_counter() - t_build
    with _threads(1):
        torch.manual_seed(cfg.seed)
        rng = np.random.default_rng([cfg.seed, 31])
        net = make_net(len(cfg.channels), cfg.radius, cfg.net, cfg.hidden)
        target = make_net(len(cfg.channels), cfg.radius, cfg.net, cfg.hidden)
        target.load_state_dict(net.state_dict())
        opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
        E = cfg.envs
        rows = max(cfg.nstep + 1, cfg.buffer // E)  # the buffer: [rows, envs], env e's next transition one row down
        buf = {k: np.zeros((rows, E), dtype=np.int32) for k in ("map", "cell", "goal", "next", "action")}
        buf_r = np.zeros((rows, E), dtype=np.float32)
        buf_term = np.zeros((rows, E), dtype=bool)  # the goal reached: no bootstrap
        buf_end = np.zeros((rows, E), dtype=bool)  # the episode ended here (goal or cap): the n-step sum stops
        env_map = rng.integers(0, len(maps), size=E)
        env_cell, env_goal = maps.random_pairs(env_map, rng)
        env_t = np.zeros(E, dtype=np.int64)
        ep_done = ep_home = 0
        ep_len_sum = 0
        losses, history = [], []
        updates = 0
        ks = np.arange(cfg.nstep)
        discounts = torch.from_numpy(cfg.gamma ** ks.astype(np.float32))
        t0 = time.perf_counter()
        for it in range(cfg.steps):
            frac = min(1.0, it / max(1.0, cfg.eps_frac * cfg.steps))
            eps = cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)
            x = maps.features(env_map, env_cell, env_goal, cfg.channels)
            with torch.no_grad():
                greedy = net(torch.from_numpy(x)).argmax(1).numpy()
            explore = rng.random(E) < eps
            action = np.where(explore, rng.integers(0, N_ACTIONS, size=E), greedy)
            nxt = maps.step(env_map, env_cell, action)
            home = nxt == env_goal
            env_t += 1
            end = home | (env_t >= cfg.max_steps)
            row = it % rows
            for key, val in (("map", env_map), ("cell", env_cell), ("goal", env_goal), ("next", nxt), ("action", action)):
                buf[key][row] = val
            buf_r[row] = np.where(home, 0.0, -1.0)  # rewards: move/wall -1, goal 0 (docs/behaviour.md 2)
            buf_term[row], buf_end[row] = home, end
            env_cell = nxt
            if end.any():
                ep_done += int(end.sum())
                ep_home += int(home.sum())
                ep_len_sum += int(env_t[end].sum())
                k = np.flatnonzero(end)
                env_map[k] = rng.integers(0, len(maps), size=len(k))
                env_cell[k], env_goal[k] = maps.random_pairs(env_map[k], rng)
                env_t[k] = 0
            written = it + 1  # rows written so far; a sample needs its n - 1 successors written
            oldest = max(0, written - rows)
            if written - cfg.nstep + 1 - oldest >= 1 and (written - oldest) * E >= max(cfg.warmup, cfg.batch):
                t_s = rng.integers(oldest, written - cfg.nstep + 1, size=cfg.batch)
                e_s = rng.integers(0, E, size=cfg.batch)
                rr = (t_s[:, None] + ks) % rows  # [B, n]
                ended = buf_end[rr, e_s[:, None]]
                alive = np.ones_like(ended)
                alive[:, 1:] = np.cumprod(~ended[:, :-1], axis=1)  # step k counts while no earlier step ended
                used = alive.sum(1)
                last = rr[np.arange(cfg.batch), used - 1]
                ret = (torch.from_numpy(buf_r[rr, e_s[:, None]] * alive) * discounts).sum(1)
                boot = torch.from_numpy(np.where(buf_term[last, e_s], 0.0, cfg.gamma ** used).astype(np.float32))
                r0 = rr[:, 0]
                bm = np.concatenate([buf["map"][r0, e_s], buf["map"][last, e_s]])
                bc = np.concatenate([buf["cell"][r0, e_s], buf["next"][last, e_s]])
                bg = np.concatenate([buf["goal"][r0, e_s], buf["goal"][last, e_s]])
                xb = torch.from_numpy(maps.features(bm, bc, bg, cfg.channels))
                q_all = net(xb)
                a0 = torch.from_numpy(buf["action"][r0, e_s].astype(np.int64))
                q = q_all[:cfg.batch].gather(1, a0[:, None]).squeeze(1)
                with torch.no_grad():
                    a_star = q_all[cfg.batch:].argmax(1, keepdim=True)
                    q_next = target(xb[cfg.batch:]).gather(1, a_star).squeeze(1)
                    y = ret + boot * q_next
                loss = nn.functional.smooth_l1_loss(q, y)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(net.parameters(), 10.0)
                opt.step()
                updates += 1
                losses.append(float(loss.detach()))
                if updates % cfg.target_every == 0:
                    target.load_state_dict(net.state_dict())
            if log_every and (it + 1) % log_every == 0:
                row = {"step": it + 1, "eps": round(eps, 3), "loss": float(np.mean(losses[-log_every:])) if losses else None,
                       "episodes": ep_done, "home_share": ep_home / max(1, ep_done),
                       "mean_len": ep_len_sum / max(1, ep_done), "wall_s": round(time.perf_counter() - t0, 1)}
                history.append(row)
                ep_done = ep_home = ep_len_sum = 0
                print(f"  step {row['step']:>7}  eps {row['eps']:.2f}  loss {row['loss'] or float('nan'):.4f}  "
                      f"episodes {row['episodes']:>5}  home {row['home_share']:.3f}  len {row['mean_len']:.1f}  "
                      f"{row['wall_s']:.0f} s", file=out or sys.stdout, flush=True)
        train_s = time.perf_counter() - t0
    net.eval()
    info = {"train_s": train_s, "build_s": build_s, "updates": updates, "frames": cfg.steps * cfg.envs,
            "loss_first": float(np.mean(losses[:200])) if losses else None,
            "loss_last": float(np.mean(losses[-200:])) if losses else None, "history": history}
    return Prelearned(net=net, config=cfg, info=info)


# ---------------------------------------------------------------- zero-shot evaluation


def _episodes(kind, size, seeds, n_agents, episode_seed, density):
    maps = [mapf.make_map(kind, size, int(s), density) for s in seeds]
    return maps, [mapf.place(m, n_agents, episode_seed) for m in maps]


def rollout_single(policy, maps: MapBank, map_id, start, goal, channels, max_steps: int = mapf.DEFAULT_MAX_STEPS,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """Steps to the goal of lone agents (``-1``: not within ``max_steps``), all stepped together.

    ``policy``: a :class:`Prelearned` (greedy) or ``None`` for the uniform random policy (``rng``).
    """
    map_id, cell, goal = (np.array(x, dtype=np.int64) for x in (map_id, start, goal))
    arrival = np.full(len(cell), -1, dtype=np.int64)
    live = np.flatnonzero(cell != goal)
    arrival[cell == goal] = 0
    for t in range(1, max_steps + 1):
        if not len(live):
            break
        if policy is None:
            a = rng.integers(0, N_ACTIONS, size=len(live))
        else:
            a = policy.greedy(maps.features(map_id[live], cell[live], goal[live], channels))
        cell[live] = maps.step(map_id[live], cell[live], a)
        home = cell[live] == goal[live]
        arrival[live[home]] = t
        live = live[~home]
    return arrival


def _one_thread(fn):
    """Run ``fn`` on one torch thread (small forwards on a shared machine: more threads only contend)."""
    import functools

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with _threads(1):
            return fn(*args, **kwargs)
    return wrapped


@_one_thread
def evaluate_single(policy, kind: str, size: int, seeds, n_agents: int = 8, episode_seed: int = 0,
                    density: float = mapf.DEFAULT_DENSITY, channels=DEFAULT_CHANNELS, seed: int = 0) -> dict:
    """Each agent of one ``n_agents`` placement per map, alone on the map: success share within the
    cap, and over the successes the path length against the shortest path (mean ratio, share
    exactly shortest).  ``policy`` ``None``: the uniform random policy."""
    maps, placements = _episodes(kind, size, seeds, n_agents, episode_seed, density)
    mb = MapBank(maps, policy.config.radius if policy is not None else mapf.DEFAULT_RADIUS)
    channels = policy.config.channels if policy is not None else check_channels(channels)
    map_id = np.repeat(np.arange(len(maps)), n_agents)
    start = np.concatenate([p.starts for p in placements])
    goal = np.concatenate([p.goals for p in placements])
    t0 = time.perf_counter()
    arrival = rollout_single(policy, mb, map_id, start, goal, channels, rng=np.random.default_rng(seed))
    shortest = mb.distance(map_id, start, goal).astype(np.int64)
    ok = arrival >= 0
    ratio = arrival[ok] / shortest[ok]
    return {"kind": kind, "size": size, "split": mapf.split_of(int(seeds[0])), "maps": len(maps),
            "episodes": int(len(arrival)), "success": float(ok.mean()),
            "path_ratio": float(ratio.mean()) if ok.any() else float("nan"),
            "shortest_share": float((arrival[ok] == shortest[ok]).mean()) if ok.any() else float("nan"),
            "mean_shortest": float(shortest.mean()), "wall_s": time.perf_counter() - t0}


def run_multi(policy: Prelearned, maps: MapBank, map_id: int, placement: mapf.Placement,
              max_steps: int = mapf.DEFAULT_MAX_STEPS) -> dict:
    """One episode on ``maps.maps[map_id]`` with the same network acting greedily for every agent at
    once (no coordination), through the project's dynamics: each agent's arrival step (-1: never)
    and the collisions.  Each agent reads its window as if alone (Q_k's features), and, if the
    channels hold ``agents``, mapf.observe's agents channel (every agent within view)."""
    m = maps.maps[map_id]
    game = mapf.episode_game(m, placement, max_steps=max_steps)
    cfg = policy.config
    n = game.n_agents
    ids = np.full(n, map_id, dtype=np.int64)
    pos = game.starts.copy()
    active = pos != game.goals
    arrival = np.where(active, -1, 0).astype(np.int64)
    new_pos, reward = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.float64)
    collided = np.zeros(n, dtype=np.bool_)
    scratch_i, scratch_b = np.empty(n, dtype=np.int64), np.empty((4, n), dtype=np.bool_)
    collisions = 0
    for t in range(1, game.max_steps + 1):
        obs = maps.features(ids, pos, game.goals, cfg.channels)
        if "agents" in cfg.channels:
            obs[:, cfg.channels.index("agents")] = mapf.observe(m, pos, game.goals, cfg.radius, cost_to_go=False)[:, 1]
        actions = policy.greedy(obs).astype(np.int64)
        was = active.copy()
        done = joint_step_into(game.nbr, game.cell_rc, game.goals, game.target, game.rewards, pos, active, actions,
                               new_pos, reward, collided, scratch_i, scratch_b)
        collisions += int(collided.sum())
        arrival[was & (pos == game.goals)] = t
        if done:
            break
    return {"arrival": arrival, "collisions": collisions}


@_one_thread
def evaluate_multi(policy: Prelearned, kind: str, size: int, seeds, n_agents: int = 8, episode_seed: int = 0,
                   density: float = mapf.DEFAULT_DENSITY, planner_too: bool = True) -> dict:
    """Independent greedy ``Q_k`` for all ``n_agents`` at once, one episode per map: CSR, per-agent
    success, sum of costs (the cap for an agent never home) against the lower bound (sum of
    single-agent shortest paths), collisions; with ``planner_too``, :func:`deepcq.envs.planner.evaluate`
    on the same episodes."""
    from deepcq.envs import planner

    maps, placements = _episodes(kind, size, seeds, n_agents, episode_seed, density)
    mb = MapBank(maps, policy.config.radius)
    rows, plans = [], []
    t0 = time.perf_counter()
    for i, pl in enumerate(placements):
        r = run_multi(policy, mb, i, pl)
        home = r["arrival"] >= 0
        lower = int(mb.distance(i, pl.starts, pl.goals).sum())
        soc = int(np.where(home, r["arrival"], mapf.DEFAULT_MAX_STEPS).sum())
        rows.append({"csr": float(home.all()), "agent_success": float(home.mean()), "soc_ratio": soc / lower,
                     "collisions": r["collisions"]})
    net_s = time.perf_counter() - t0
    out = {"kind": kind, "size": size, "n_agents": n_agents, "split": mapf.split_of(int(seeds[0])), "maps": len(maps),
           "episode_seed": episode_seed, "net": _summary(rows), "net_s": net_s}
    out["net"]["collisions"] = float(np.mean([r["collisions"] for r in rows]))
    if planner_too:
        t0 = time.perf_counter()
        for m, pl in zip(maps, placements):
            plans.append(planner.evaluate(mapf.episode_game(m, pl), seed=episode_seed))
        out["planner"] = _summary(plans)
        out["planner_s"] = time.perf_counter() - t0
    return out


def _summary(rows) -> dict:
    solved = [r["soc_ratio"] for r in rows if r["csr"] == 1.0]
    return {"csr": float(np.mean([r["csr"] for r in rows])),
            "agent_success": float(np.mean([r["agent_success"] for r in rows])),
            "soc_ratio": float(np.mean([r["soc_ratio"] for r in rows])),
            "soc_ratio_solved": float(np.mean(solved)) if solved else float("nan")}


# ---------------------------------------------------------------- the command


def study(cfg: TransferConfig, eval_maps: int = 128, eval_kinds=("maze",), n_agents: int = 8, episode_seed: int = 0,
          log_every: int = 0, out=None) -> dict:
    """Train on ``cfg``'s training maps, then evaluate zero-shot on ``eval_maps`` held-out maps of each
    of ``eval_kinds`` (same size) and, for the generalisation gap, on the first ``eval_maps`` training
    maps of the training kind."""
    eval_maps = _int("eval_maps", eval_maps, 1, mapf.HELD_OUT_START)
    n_agents = _int("n_agents", n_agents, mapf.MIN_AGENTS, mapf.MAX_AGENTS)
    for k in eval_kinds:
        if k not in mapf.KINDS:
            raise ValueError(f"transfer: unknown eval kind {k!r}; allowed: {', '.join(mapf.KINDS)}")
    held = mapf.map_seeds("held_out", eval_maps)
    train_eval = cfg.train_seeds()[:eval_maps]
    mapf.check_disjoint(cfg.train_seeds(), held)
    pre = train(cfg, log_every=log_every, out=out)
    single, multi = [], []
    single.append(evaluate_single(pre, cfg.kind, cfg.size, train_eval, n_agents, episode_seed, cfg.density))
    for k in eval_kinds:
        single.append(evaluate_single(pre, k, cfg.size, held, n_agents, episode_seed, cfg.density))
    single.append(dict(evaluate_single(None, cfg.kind, cfg.size, held, n_agents, episode_seed, cfg.density,
                                       cfg.channels, cfg.seed), policy="random"))
    for k in eval_kinds:
        multi.append(evaluate_multi(pre, k, cfg.size, held, n_agents, episode_seed, cfg.density))
    return {"config": {**dataclasses.asdict(cfg), "channels": list(cfg.channels)}, "train": pre.info,
            "train_maps": [int(cfg.train_seeds()[0]), int(cfg.train_seeds()[-1])],
            "held_out_maps": [int(held[0]), int(held[-1])], "single": single, "multi": multi,
            "torch_threads": 1, "prelearned": pre}


def table(result: dict) -> list[str]:
    """The printed table of :func:`study`."""
    cfg, tr = result["config"], result["train"]
    lines = [f"Q_k prelearned on {cfg['maps']} training {cfg['kind']} {cfg['size']}x{cfg['size']} maps "
             f"(seeds {result['train_maps'][0]}..{result['train_maps'][1]}), channels {','.join(cfg['channels'])}, "
             f"{cfg['net']} {cfg['hidden']}, {cfg['steps']} steps x {cfg['envs']} envs = {tr['frames']:,} frames, "
             f"{tr['updates']:,} updates of {cfg['batch']}: {tr['train_s']:.0f} s on 1 thread (maps built in {tr['build_s']:.0f} s)",
             "", "single agent (each of the 8 agents of the episode alone), greedy, cap 128:",
             f"{'policy':8} {'maps':20} {'episodes':>8} {'success':>8} {'path/shortest':>14} {'shortest':>9} {'mean d':>7}"]
    for r in result["single"]:
        where = f"{r['kind']} {r['split']} x{r['maps']}"
        lines.append(f"{r.get('policy', 'Q_k'):8} {where:20} {r['episodes']:>8} {r['success']:>8.3f} "
                     f"{r['path_ratio']:>14.3f} {r['shortest_share']:>9.3f} {r['mean_shortest']:>7.1f}")
    lines += ["", "all agents at once, independent greedy Q_k (no coordination) beside the prioritised planner:",
              f"{'setting':30} {'who':8} {'CSR':>6} {'agent':>6} {'SoC/LB':>7} {'solved':>7} {'wall s':>7}"]
    for r in result["multi"]:
        where = f"{r['kind']} {r['split']} {r['n_agents']} agents x{r['maps']}"
        for who, key, wall in (("Q_k", "net", r["net_s"]), ("planner", "planner", r.get("planner_s"))):
            if key in r:
                s = r[key]
                lines.append(f"{where:30} {who:8} {s['csr']:>6.3f} {s['agent_success']:>6.3f} {s['soc_ratio']:>7.3f} "
                             f"{s['soc_ratio_solved']:>7.3f} {wall:>7.1f}")
    return lines


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage block
        self.exit(2, f"{self.prog}: error: {message}\n")


def _positive(name, lo=1):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {lo}, got {text!r}") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {lo}, got {text!r}")
        return value
    return parse


def _number(name):
    def parse(text):
        try:
            return float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
    return parse


def main(argv=None) -> int:
    d = TransferConfig()
    ap = _Parser(prog="python -m deepcq.neural.transfer",
                 description="Prelearn one Q_k network across training maps (double DQN, single-agent episodes, "
                             "one torch thread) and evaluate it zero-shot on held-out maps: single-agent success and "
                             "path length against the shortest path, and all agents at once (no coordination) "
                             "beside the prioritised planner. Prints the table; writes only the JSON that --json "
                             f"names (default {DEFAULT_JSON}) and the weights if --save names a file. Takes about "
                             "7 minutes at the defaults (measured: training 385 s on one shared core, evaluation 30 s).")
    ap.add_argument("--kind", default=d.kind, choices=mapf.KINDS, help="training map kind [%(default)s]")
    ap.add_argument("--size", type=_positive("--size", mapf.MIN_SIZE), default=d.size, help="map side [%(default)s]")
    ap.add_argument("--maps", type=_positive("--maps"), default=d.maps, help="training maps [%(default)s]")
    ap.add_argument("--steps", type=_positive("--steps"), default=d.steps,
                    help="training iterations (each: every env steps, one update) [%(default)s]")
    ap.add_argument("--envs", type=_positive("--envs"), default=d.envs, help="environments stepped together [%(default)s]")
    ap.add_argument("--batch", type=_positive("--batch"), default=d.batch, help="minibatch [%(default)s]")
    ap.add_argument("--buffer", type=_positive("--buffer"), default=d.buffer, help="replay capacity [%(default)s]")
    ap.add_argument("--lr", type=_number("--lr"), default=d.lr, help="Adam step size [%(default)s]")
    ap.add_argument("--gamma", type=_number("--gamma"), default=d.gamma, help="discount [%(default)s]")
    ap.add_argument("--hidden", type=_positive("--hidden"), default=d.hidden, help="hidden units [%(default)s]")
    ap.add_argument("--net", default=d.net, choices=NETS, help="network [%(default)s]")
    ap.add_argument("--channels", default=",".join(d.channels),
                    help=f"comma-separated channels of {', '.join(CHANNELS)} [%(default)s]")
    ap.add_argument("--seed", type=_positive("--seed", 0), default=d.seed, help="seed [%(default)s]")
    ap.add_argument("--eval-maps", type=_positive("--eval-maps"), default=128, help="held-out maps per setting [%(default)s]")
    ap.add_argument("--nstep", type=_positive("--nstep"), default=d.nstep, help="n-step returns [%(default)s]")
    ap.add_argument("--target-every", type=_positive("--target-every"), default=d.target_every,
                    help="updates between target syncs [%(default)s]")
    ap.add_argument("--eval-kinds", nargs="+", default=["maze", "random"], choices=mapf.KINDS,
                    help="held-out map kinds (same size) [%(default)s]")
    ap.add_argument("--agents", type=_positive("--agents", mapf.MIN_AGENTS), default=8,
                    help="agents per multi-agent episode [%(default)s]")
    ap.add_argument("--episode-seed", type=_positive("--episode-seed", 0), default=0,
                    help="placement seed of the evaluation episodes [%(default)s]")
    ap.add_argument("--log-every", type=_positive("--log-every", 0), default=5000,
                    help="progress line every N steps, 0 none [%(default)s]")
    ap.add_argument("--json", default=DEFAULT_JSON, help="the JSON written [%(default)s]")
    ap.add_argument("--save", default=None, help="also write the network's weights (torch.save) here [none]")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        cfg = TransferConfig(kind=args.kind, size=args.size, maps=args.maps, steps=args.steps, envs=args.envs,
                             batch=args.batch, buffer=args.buffer, lr=args.lr, gamma=args.gamma, hidden=args.hidden,
                             net=args.net, channels=check_channels(args.channels), seed=args.seed, nstep=args.nstep,
                             target_every=args.target_every)
        t0 = time.perf_counter()
        result = study(cfg, args.eval_maps, tuple(args.eval_kinds), args.agents, args.episode_seed, args.log_every)
        result["wall_s"] = time.perf_counter() - t0
    except ValueError as exc:
        ap.exit(2, f"{ap.prog}: error: {exc}\n")
    pre = result.pop("prelearned")
    report_run(result, "python -m deepcq.neural.transfer", argv, table, args.json)
    if args.save:
        dio.torch_save(args.save, {"config": result["config"], "state_dict": pre.state_dict()})
        print(f"wrote {args.save}")
    return 0


def report_run(result: dict, prog: str, argv, rows, json_path) -> None:
    """The end of a study command: its command line into ``result``, the table ``rows(result)`` and the
    wall time printed, the record written (atomically) to ``json_path``."""
    result["command"] = " ".join([prog, *(sys.argv[1:] if argv is None else argv)])
    print("\n".join(rows(result)))
    print(f"\nwall time {result['wall_s']:.0f} s (training {result['train']['train_s']:.0f} s)")
    dio.write_text(json_path, json.dumps(result, indent=1, default=float) + "\n")
    print(f"wrote {json_path}")


if __name__ == "__main__":
    sys.exit(main())
