"""IQL, VDN and QMIX on the mapf generalisation family, with ``Q_k``'s observations and network (issue 31, item 5).

The deep MARL baselines that POGEMA's paper reports, run here under the project's rules and inputs, so
that they stand beside the CQ-family rows of docs/generalisation.md on the same held-out episodes:

- **IQL**: independent double DQN.  One network, shared by all agents (parameter sharing, as POGEMA's
  baselines do); each agent learns from its own reward, its own terminal (reaching its goal).
- **VDN**: ``Q_tot = sum_k Q(o_k, a_k)`` over the agents still playing, regressed on the TEAM reward
  (the sum of the agents' rewards) with the team terminal (every agent home).
- **QMIX**: ``Q_tot = mixer(Q(o_1, a_1) .. Q(o_n, a_n); s)``, a hypernetwork mixer whose weights are
  absolute values, so ``dQ_tot / dQ_k >= 0`` (monotonic).  The global state ``s`` is small on purpose:
  per agent its cell and goal (row, column over the side), its shortest-path distance to the goal over
  the cap, and whether it still plays (``6 n`` numbers).  That is what a centralised critic needs
  to weigh agents (who is far, who is done, who is near whom) and it is independent of the map's size
  in cells; a coarse global map would add the walls, which every agent already sees in its window.
  The concatenated observations (``n x 605`` inputs into each hypernetwork) were ruled out as too large
  for a mixer meant to stay small.

Everything else is ``Q_k``'s (``deepcq.neural.transfer``): the MLP (5 channels x 11 x 11 -> 128 -> 128
-> 4), the channels obstacles, goal, cost_to_go, distance of :meth:`MapBank.features`, plus
``mapf.observe``'s ``agents`` channel (every agent's cell in the window, the own at the centre) so that
agents see each other (the channel :func:`transfer.run_multi` feeds when a policy's channels hold it);
double DQN on 4-step returns, gamma 0.9, Huber loss, Adam 1e-3, gradient clip 10, target sync every 100
updates, epsilon 1 -> 0.05 over the first 30 % of the budget.  Episodes: ``envs`` environments of
``n_agents`` agents, each episode a new training map (of ``maps``), new starts and goals
(``mapf.place`` with a fresh episode seed), the project's joint dynamics
(:func:`deepcq.envs.dynamics.joint_step_into`: collisions -10, agents on their goal hold it), the cap
128.  One update of ``batch`` joint transitions (``batch x n_agents`` agent rows) per iteration, i.e.
with the defaults (8 envs x 8 agents, batch 16) the same 128 agent rows per 64 agent-steps as
``Q_k``'s prelearning.

The budget counts **agent-steps** (an agent that acts once is one frame; finished agents do not act),
the unit of ``Q_k``'s frames and of the CQ phase's acted steps.  ``--init-qk`` starts the shared
network from a prelearned ``Q_k``: its weights are copied and the agents channel's input weights start
at 0, so the untrained network is ``Q_k`` exactly (tested).

Measured (maze 20 x 20, 8 agents, the 128 held-out episodes of the independent ``Q_k`` row; CSR /
per-agent success, greedy; docs/generalisation.md has the commands, the epsilon rows and the rest):

=============================================  ===============  =============
run                                             agent-steps      CSR / agent
=============================================  ===============  =============
IQL from scratch                                4,864,000        0.070 / 0.600
VDN from scratch                                4,864,000        0.008 / 0.414
IQL, VDN, QMIX from scratch                     1,000,000        0.000 / 0.281, 0.017, 0.018
IQL, VDN from ``Q_k`` (``--init-qk``)           3.84 M + 1 M     0.000 / 0.134, 0.062
independent greedy ``Q_k`` (transfer.py)        3.84 M           0.023 / 0.541
CQ frozen, greedy (transfer_cq.py)              3.84 M + <=1 M   0.125 / 0.661
=============================================  ===============  =============

QMIX's mixer saturates under these all-negative team returns (about -80 at gamma 0.9): in a
diagnostic run every ELU input of the mixer was below -3 and ``dQ_tot / dQ_k`` about 1e-5, so the
agents' network learns almost nothing.

Evaluation: greedy, no learning, through :func:`transfer.evaluate_multi` itself, so the episodes
(``mapf.place`` with episode seed 0 on the held-out maps) and the stepping are those of the
independent ``Q_k`` row.  Same seed, same network (one torch thread, one numpy Generator).
Measured figures and commands: docs/generalisation.md, "Deep baselines on the family".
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

from deepcq.envs import mapf
from deepcq.params import check_int, check_number
from deepcq.envs.dynamics import joint_step_into
from deepcq.neural import transfer

METHODS = ("iql", "vdn", "qmix")
#: Q_k's channels first (so a Q_k's input weights map onto the first columns), then the agents channel
CHANNELS = transfer.DEFAULT_CHANNELS + ("agents",)
STATE_PER_AGENT = 6  # QMIX's state: row, col, goal row, goal col (over the side), distance / cap, playing
DEFAULT_JSON = "outputs/transfer/deep.json"


def _err(message: str) -> ValueError:
    return ValueError(f"transfer_deep: {message}")


_int = functools.partial(check_int, "transfer_deep: ")
_float = functools.partial(check_number, "transfer_deep: ")


@dataclasses.dataclass(frozen=True)
class DeepConfig:
    """Everything a run depends on (with the seed and ``init_qk``, the network it gives)."""

    method: str = "iql"
    kind: str = "maze"
    size: int = 20
    maps: int = 512  # training maps: mapf.map_seeds("train", maps)
    n_agents: int = 8
    frames: int = 1_000_000  # budget in agent-steps
    envs: int = 8  # multi-agent episodes stepped together
    batch: int = 16  # joint transitions per update
    buffer: int = 25_000  # joint transitions (x n_agents agent transitions: Q_k's 200,000 at 8 agents)
    warmup: int = 250  # joint transitions before the first update
    lr: float = 1e-3
    gamma: float = 0.9
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_frac: float = 0.3  # share of the budget over which epsilon falls linearly
    target_every: int = 100
    nstep: int = 4
    hidden: int = 128
    embed: int = 32  # QMIX mixer width
    radius: int = mapf.DEFAULT_RADIUS
    max_steps: int = mapf.DEFAULT_MAX_STEPS
    init_qk: str | None = None  # a Q_k checkpoint (python -m deepcq.neural.transfer --save)
    seed: int = 0

    def __post_init__(self):
        if self.method not in METHODS:
            raise _err(f"unknown method {self.method!r}; allowed: {', '.join(METHODS)}")
        if self.kind not in mapf.KINDS:
            raise _err(f"unknown map kind {self.kind!r}; allowed: {', '.join(mapf.KINDS)}")
        _int("size", self.size, mapf.MIN_SIZE, mapf.MAX_SIZE)
        _int("maps", self.maps, 1, mapf.HELD_OUT_START)
        _int("n_agents", self.n_agents, mapf.MIN_AGENTS, mapf.MAX_AGENTS)
        _int("frames", self.frames, 1)
        for name in ("envs", "batch", "buffer", "target_every", "nstep", "hidden", "embed", "max_steps"):
            _int(name, getattr(self, name), 1)
        _int("warmup", self.warmup, 0)
        _int("radius", self.radius, 1, 16)
        _int("seed", self.seed, 0)
        _float("lr", self.lr, 0.0, 1.0, lo_open=True)
        for name in ("gamma", "eps_start", "eps_end", "eps_frac"):
            _float(name, getattr(self, name), 0.0, 1.0)
        if self.batch > self.buffer:
            raise _err(f"batch={self.batch} exceeds the buffer ({self.buffer}); allowed: batch <= buffer")
        if self.init_qk is not None and not Path(self.init_qk).is_file():
            raise _err(f"--init-qk {self.init_qk!r} is not a file; write one with "
                       "python -m deepcq.neural.transfer --save PATH")


# ---------------------------------------------------------------- observations and state


def agents_channel(maps: transfer.MapBank, map_id, me, everyone, radius: int) -> np.ndarray:
    """``float32 [N, w, w]``: ``mapf.observe``'s agents channel for agent cell ``me [N]`` among the
    joint position ``everyone [N, n]`` (its own cell included, so the centre is always 1)."""
    map_id = np.asarray(map_id, dtype=np.int64)
    base = maps.offset[map_id]
    rc_me = maps.rc[base + me].astype(np.int64)  # [N, 2]
    rc_all = maps.rc[base[:, None] + everyone].astype(np.int64)  # [N, n, 2]
    d = rc_all - rc_me[:, None, :] + radius
    inside = ((d >= 0) & (d <= 2 * radius)).all(-1)
    w = 2 * radius + 1
    out = np.zeros((len(me), w, w), dtype=np.float32)
    rows, cols = np.nonzero(inside)
    out[rows, d[rows, cols, 0], d[rows, cols, 1]] = 1.0
    return out


def observe(maps: transfer.MapBank, map_id, pos, goals, radius: int) -> np.ndarray:
    """``float32 [B, n, C, w, w]``: every agent's :data:`CHANNELS` at joint positions ``pos [B, n]``."""
    B, n = pos.shape
    ids = np.repeat(np.asarray(map_id, dtype=np.int64), n)
    x = maps.features(ids, pos.ravel(), goals.ravel(), CHANNELS)
    x[:, -1] = agents_channel(maps, ids, pos.ravel(), np.repeat(pos, n, axis=0), radius)
    return x.reshape(B, n, *x.shape[1:])


def global_state(maps: transfer.MapBank, map_id, pos, goals, active, size: int, cap: int) -> np.ndarray:
    """``float32 [B, 6 n]``: QMIX's state (see the module docstring)."""
    map_id = np.asarray(map_id, dtype=np.int64)
    base = maps.offset[map_id][:, None]
    rc, grc = maps.rc[base + pos] / (size - 1), maps.rc[base + goals] / (size - 1)
    dist = maps.distance(np.broadcast_to(map_id[:, None], pos.shape), pos, goals) / cap
    s = np.concatenate([rc, grc, np.minimum(dist, 1.0)[..., None], active[..., None]], axis=-1)
    return s.reshape(len(map_id), -1).astype(np.float32)


# ---------------------------------------------------------------- networks


class QMixer(nn.Module):
    """QMIX's mixer (Rashid et al. 2018): hypernetworks of the state give the weights of a two-layer
    mixing network; their absolute values keep ``Q_tot`` monotonic in every agent's ``Q``."""

    def __init__(self, n_agents: int, state_dim: int, embed: int = 32):
        super().__init__()
        self.n, self.embed = n_agents, embed
        self.w1, self.b1 = nn.Linear(state_dim, n_agents * embed), nn.Linear(state_dim, embed)
        self.w2 = nn.Linear(state_dim, embed)
        self.v = nn.Sequential(nn.Linear(state_dim, embed), nn.ReLU(), nn.Linear(embed, 1))

    def forward(self, q: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """``q [B, n]``, ``s [B, state]`` -> ``Q_tot [B]``."""
        w1 = self.w1(s).abs().view(-1, self.n, self.embed)
        h = nn.functional.elu(torch.bmm(q.unsqueeze(1), w1).squeeze(1) + self.b1(s))
        return (h * self.w2(s).abs()).sum(1) + self.v(s).squeeze(1)


def agent_net(cfg: DeepConfig) -> nn.Module:
    """The one network every agent shares: ``Q_k``'s MLP on :data:`CHANNELS`; with ``cfg.init_qk``,
    ``Q_k``'s weights and zero weights on the agents channel (the same function as ``Q_k``)."""
    net = transfer.make_net(len(CHANNELS), cfg.radius, "mlp", cfg.hidden)
    if cfg.init_qk is None:
        return net
    from deepcq.neural.transfer_cq import load_qk

    try:
        qk = load_qk(cfg.init_qk)
    except ValueError as exc:
        raise _err(str(exc).replace("--qk", "--init-qk").split(": ", 1)[-1]) from None
    qc = qk.config
    if qc.net != "mlp" or qc.hidden != cfg.hidden or tuple(qc.channels) != transfer.DEFAULT_CHANNELS or qc.radius != cfg.radius:
        raise _err(f"--init-qk {cfg.init_qk!r} is a {qc.net} {qc.hidden} on {','.join(qc.channels)} radius {qc.radius}; "
                   f"allowed: an mlp {cfg.hidden} on {','.join(transfer.DEFAULT_CHANNELS)} radius {cfg.radius}")
    state = {k: v.clone() for k, v in qk.net.state_dict().items()}
    w = cfg.radius * 2 + 1
    first = state["1.weight"]
    state["1.weight"] = torch.cat([first, torch.zeros(first.shape[0], w * w)], dim=1)
    net.load_state_dict(state)
    return net


# ---------------------------------------------------------------- training


@dataclasses.dataclass
class Trained:
    """The trained shared network (as a :class:`transfer.Prelearned`, which evaluate_multi runs), the
    mixer (QMIX), the config and how training went."""

    policy: transfer.Prelearned
    mixer: nn.Module | None
    config: DeepConfig
    info: dict


def _policy(net: nn.Module, cfg: DeepConfig, info: dict) -> transfer.Prelearned:
    tc = transfer.TransferConfig(kind=cfg.kind, size=cfg.size, maps=cfg.maps, hidden=cfg.hidden, net="mlp",
                                 channels=CHANNELS, radius=cfg.radius, max_steps=cfg.max_steps, seed=cfg.seed)
    return transfer.Prelearned(net=net, config=tc, info=info)


def team_loss(q_taken, q_next, active, active_next, ret_team, boot, mixer=None, s=None, s_next=None, mixer_tgt=None):
    """VDN / QMIX's loss on ``B`` joint transitions: ``Q_tot(s, a)`` against ``ret_team + boot *
    Q_tot'(s', a*)`` (Huber).  ``q_taken``, ``q_next``: ``[B, n]`` per-agent values of the taken and of the
    double-DQN next actions; agents not playing count 0.  ``ret_team``: the n-step sum of the team reward
    (the sum of the agents' rewards); ``boot``: ``gamma^n``, or 0 where the team finished."""
    q_taken = q_taken * active
    with torch.no_grad():
        q_next = q_next * active_next
        nxt = q_next.sum(1) if mixer is None else mixer_tgt(q_next, s_next)
        y = ret_team + boot * nxt
    q_tot = q_taken.sum(1) if mixer is None else mixer(q_taken, s)
    return nn.functional.smooth_l1_loss(q_tot, y), y


def team_return(r: np.ndarray, alive: np.ndarray, disc: np.ndarray) -> np.ndarray:
    """The n-step return of the TEAM reward: ``r [B, N, n]`` the agents' rewards over ``N`` steps,
    ``alive [B, N]`` whether step ``k`` is still in the episode, ``disc [N]`` = ``gamma^k``."""
    return (r.sum(-1) * alive * disc).sum(1)


def train(cfg: DeepConfig, maps: transfer.MapBank | None = None, log_every: int = 0, out=None) -> Trained:
    """Train ``cfg.method`` for ``cfg.frames`` agent-steps on ``cfg``'s training maps (or ``maps``)."""
    t_build = time.perf_counter()
    if maps is None:
        maps = transfer.bank(cfg.kind, cfg.size, mapf.map_seeds("train", cfg.maps), cfg.radius)
    if any(m.split == "held_out" for m in maps.maps):
        raise _err("training takes training maps only (mapf.map_seeds('train', ...) or hand-made)")
    if maps.radius != cfg.radius:
        raise _err(f"the map bank's radius {maps.radius} differs from radius {cfg.radius}")
    build_s = time.perf_counter() - t_build
    E, n, B, N = cfg.envs, cfg.n_agents, cfg.batch, cfg.nstep
    team = cfg.method != "iql"
    with transfer._threads(1):
        torch.manual_seed(cfg.seed)
        rng = np.random.default_rng([cfg.seed, 5, METHODS.index(cfg.method)])
        net = agent_net(cfg)
        target = transfer.make_net(len(CHANNELS), cfg.radius, "mlp", cfg.hidden)
        target.load_state_dict(net.state_dict())
        params = list(net.parameters())
        mixer = mixer_tgt = None
        if cfg.method == "qmix":
            mixer = QMixer(n, STATE_PER_AGENT * n, cfg.embed)
            mixer_tgt = QMixer(n, STATE_PER_AGENT * n, cfg.embed)
            mixer_tgt.load_state_dict(mixer.state_dict())
            params += list(mixer.parameters())
        opt = torch.optim.Adam(params, lr=cfg.lr)
        rows = max(N + 1, cfg.buffer // E)  # [rows, envs] of joint transitions, env e's next one row down
        buf = {k: np.zeros((rows, E, n), dtype=np.int32) for k in ("pos", "goal", "next", "action")}
        buf_map = np.zeros((rows, E), dtype=np.int32)
        buf_r = np.zeros((rows, E, n), dtype=np.float32)
        buf_act = np.zeros((rows, E, n), dtype=bool)  # playing before the step
        buf_act2 = np.zeros((rows, E, n), dtype=bool)  # playing after it
        buf_end = np.zeros((rows, E), dtype=bool)  # the episode ended here (all home or the cap)
        buf_done = np.zeros((rows, E), dtype=bool)  # all home: the team's terminal
        games, env_map = [None] * E, np.zeros(E, dtype=np.int64)
        pos = np.zeros((E, n), dtype=np.int64)
        goals = np.zeros((E, n), dtype=np.int64)
        active = np.zeros((E, n), dtype=bool)
        env_t = np.zeros(E, dtype=np.int64)

        def reset(e):
            env_map[e] = rng.integers(len(maps))
            pl = mapf.place(maps.maps[env_map[e]], n, int(rng.integers(2 ** 31)))
            games[e] = mapf.episode_game(maps.maps[env_map[e]], pl, max_steps=cfg.max_steps)
            pos[e], goals[e] = pl.starts, pl.goals
            active[e] = pos[e] != goals[e]
            env_t[e] = 0

        for e in range(E):
            reset(e)
        new_pos, reward = np.empty(n, np.int64), np.empty(n, np.float64)
        collided, s_i, s_b = np.zeros(n, np.bool_), np.empty(n, np.int64), np.empty((4, n), np.bool_)
        ks = np.arange(N)
        disc = (cfg.gamma ** ks).astype(np.float32)
        frames = it = updates = episodes = solved = 0
        home_agents = collisions = 0
        losses, history = [], []
        t0 = time.perf_counter()
        next_log = log_every
        while frames < cfg.frames:
            eps = cfg.eps_start + min(1.0, frames / max(1.0, cfg.eps_frac * cfg.frames)) * (cfg.eps_end - cfg.eps_start)
            x = observe(maps, env_map, pos, goals, cfg.radius)
            with torch.no_grad():
                greedy = net(torch.from_numpy(x.reshape(E * n, *x.shape[2:]))).argmax(1).numpy().reshape(E, n)
            action = np.where(rng.random((E, n)) < eps, rng.integers(0, transfer.N_ACTIONS, size=(E, n)), greedy)
            row = it % rows
            buf_map[row], buf["pos"][row], buf["goal"][row], buf["action"][row] = env_map, pos, goals, action
            buf_act[row] = active
            frames += int(active.sum())
            for e in range(E):
                g = games[e]
                p, a = pos[e].copy(), active[e].copy()
                done = joint_step_into(g.nbr, g.cell_rc, g.goals, g.target, g.rewards, p, a, action[e].astype(np.int64),
                                       new_pos, reward, collided, s_i, s_b)
                collisions += int(collided.sum())
                env_t[e] += 1
                buf["next"][row, e], buf_r[row, e], buf_act2[row, e] = p, reward, a
                buf_done[row, e], buf_end[row, e] = done, done or env_t[e] >= cfg.max_steps
                pos[e], active[e] = p, a
                if buf_end[row, e]:
                    episodes += 1
                    solved += int(done)
                    home_agents += int((p == goals[e]).sum())
                    reset(e)
            it += 1
            written, oldest = it, max(0, it - rows)
            if written - N + 1 - oldest >= 1 and (written - oldest) * E >= max(cfg.warmup, B):
                t_s = rng.integers(oldest, written - N + 1, size=B)
                e_s = rng.integers(0, E, size=B)
                rr = (t_s[:, None] + ks) % rows  # [B, N]
                ended = buf_end[rr, e_s[:, None]]  # [B, N]
                alive = np.ones_like(ended)
                alive[:, 1:] = np.cumprod(~ended[:, :-1], axis=1)
                r0 = rr[:, 0]
                m_s = buf_map[r0, e_s]
                x0 = observe(maps, m_s, buf["pos"][r0, e_s], buf["goal"][r0, e_s], cfg.radius)
                act0 = torch.from_numpy(buf_act[r0, e_s].astype(np.float32))  # [B, n]
                a0 = torch.from_numpy(buf["action"][r0, e_s].astype(np.int64))
                goal_b = buf["goal"][r0, e_s]
                if team:
                    used = alive.sum(1)
                    last = rr[np.arange(B), used - 1]
                    ret = team_return(buf_r[rr, e_s[:, None]], alive, disc)
                    boot = np.where(buf_done[last, e_s], 0.0, cfg.gamma ** used).astype(np.float32)
                    nxt_pos = buf["next"][last, e_s]
                    x1 = observe(maps, m_s, nxt_pos, goal_b, cfg.radius)
                    act1 = buf_act2[last, e_s].astype(np.float32)
                else:
                    # each agent's own n-step return: its steps count until it is home or the episode ends
                    r_ag = buf_r[rr, e_s[:, None]]  # [B, N, n]
                    home_k = buf_act[rr, e_s[:, None]] & ~buf_act2[rr, e_s[:, None]]  # [B, N, n]: it arrived there
                    stop = home_k | ended[..., None]
                    alive_a = np.ones_like(stop)
                    alive_a[:, 1:] = np.cumprod(~stop[:, :-1], axis=1)
                    used = alive_a.sum(1)  # [B, n]
                    last = rr[np.arange(B)[:, None], used - 1]  # [B, n]
                    ret = (r_ag * alive_a * disc[None, :, None]).sum(1)
                    term = home_k[np.arange(B)[:, None], used - 1, np.arange(n)[None, :]]
                    boot = np.where(term, 0.0, cfg.gamma ** used).astype(np.float32)
                    everyone = buf["next"][last, e_s[:, None]]  # [B, n(agent), n(all)]: the joint cell at each agent's last step
                    me = everyone[:, np.arange(n), np.arange(n)]
                    ids = np.repeat(m_s, n)
                    x1 = maps.features(ids, me.ravel(), goal_b.ravel(), CHANNELS)
                    x1[:, -1] = agents_channel(maps, ids, me.ravel(), everyone.reshape(B * n, n), cfg.radius)
                    x1 = x1.reshape(B, n, *x1.shape[1:])
                    act1 = np.ones((B, n), np.float32)
                xb = torch.from_numpy(np.concatenate([x0, x1]).reshape(2 * B * n, *x0.shape[2:]))
                q_all = net(xb).view(2 * B, n, -1)
                q = q_all[:B].gather(2, a0[..., None]).squeeze(2)  # [B, n]
                with torch.no_grad():
                    a_star = q_all[B:].argmax(2, keepdim=True)
                    q_next = target(xb[B * n:]).view(B, n, -1).gather(2, a_star).squeeze(2)
                if team:
                    s0 = s1 = None
                    if mixer is not None:
                        s0 = torch.from_numpy(global_state(maps, m_s, buf["pos"][r0, e_s], goal_b, buf_act[r0, e_s],
                                                           cfg.size, cfg.max_steps))
                        s1 = torch.from_numpy(global_state(maps, m_s, nxt_pos, goal_b, buf_act2[last, e_s],
                                                           cfg.size, cfg.max_steps))
                    loss, _ = team_loss(q, q_next, act0, torch.from_numpy(act1), torch.from_numpy(ret),
                                        torch.from_numpy(boot), mixer, s0, s1, mixer_tgt)
                else:
                    y = torch.from_numpy(ret) + torch.from_numpy(boot) * q_next
                    loss = (nn.functional.smooth_l1_loss(q, y, reduction="none") * act0).sum() / act0.sum().clamp(min=1)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(params, 10.0)
                opt.step()
                updates += 1
                losses.append(float(loss.detach()))
                if updates % cfg.target_every == 0:
                    target.load_state_dict(net.state_dict())
                    if mixer is not None:
                        mixer_tgt.load_state_dict(mixer.state_dict())
            if log_every and frames >= next_log:
                next_log += log_every
                rec = {"frames": frames, "eps": round(eps, 3), "loss": float(np.mean(losses[-500:])) if losses else None,
                       "episodes": episodes, "csr": solved / max(1, episodes),
                       "agent_success": home_agents / max(1, episodes * n),
                       "collisions": collisions / max(1, episodes), "wall_s": round(time.perf_counter() - t0, 1)}
                history.append(rec)
                print(f"  frames {frames:>9,}  eps {eps:.2f}  loss {rec['loss'] or float('nan'):.4f}  episodes {episodes:>5}  "
                      f"CSR {rec['csr']:.3f}  agent {rec['agent_success']:.3f}  collisions {rec['collisions']:.0f}  "
                      f"{rec['wall_s']:.0f} s", file=out or sys.stdout, flush=True)
                episodes = solved = home_agents = collisions = 0
        train_s = time.perf_counter() - t0
    net.eval()
    info = {"train_s": train_s, "build_s": build_s, "frames": frames, "iterations": it, "updates": updates,
            "loss_first": float(np.mean(losses[:200])) if losses else None,
            "loss_last": float(np.mean(losses[-200:])) if losses else None, "history": history}
    return Trained(policy=_policy(net, cfg, info), mixer=mixer, config=cfg, info=info)


class EpsilonPolicy:
    """``policy`` acting epsilon-greedily (a uniform action with probability ``epsilon`` per agent and
    step, from a seeded Generator): the deterministic greedy policy repeats a bump or a step back and
    forth until the cap, and this measures how much of the failure is such a tie."""

    def __init__(self, policy: transfer.Prelearned, epsilon: float, seed: int):
        self.net, self.config, self.info = policy.net, policy.config, policy.info
        self.policy, self.epsilon = policy, _float("eval_epsilon", epsilon, 0.0, 1.0)
        self.rng = np.random.default_rng([seed, 53])

    def greedy(self, x: np.ndarray) -> np.ndarray:
        a = self.policy.greedy(x)
        explore = self.rng.random(len(a)) < self.epsilon
        return np.where(explore, self.rng.integers(0, transfer.N_ACTIONS, size=len(a)), a)


# ---------------------------------------------------------------- the command


def study(cfg: DeepConfig, eval_maps: int = 128, episode_seed: int = 0, log_every: int = 0, out=None,
          eval_epsilon: float = 0.0) -> dict:
    """Train, then evaluate greedily on ``eval_maps`` held-out maps with :func:`transfer.evaluate_multi`
    (the same episodes as the independent ``Q_k`` row); with ``eval_epsilon`` > 0 also epsilon-greedily."""
    eval_maps = _int("eval_maps", eval_maps, 1, mapf.HELD_OUT_START)
    eval_epsilon = _float("eval_epsilon", eval_epsilon, 0.0, 1.0)
    held = mapf.map_seeds("held_out", eval_maps)
    mapf.check_disjoint(mapf.map_seeds("train", cfg.maps), held)
    tr = train(cfg, log_every=log_every, out=out)
    ev = transfer.evaluate_multi(tr.policy, cfg.kind, cfg.size, held, cfg.n_agents, episode_seed, planner_too=False)
    result = {"config": dataclasses.asdict(cfg), "channels": list(CHANNELS), "train": tr.info,
              "held_out_maps": [int(held[0]), int(held[-1])], "eval": ev, "torch_threads": 1, "trained": tr}
    if eval_epsilon > 0:
        result["eval_epsilon"] = {"epsilon": eval_epsilon, **transfer.evaluate_multi(
            EpsilonPolicy(tr.policy, eval_epsilon, cfg.seed), cfg.kind, cfg.size, held, cfg.n_agents, episode_seed,
            planner_too=False)}
    return result


def table(result: dict) -> list[str]:
    cfg, tr, ev = result["config"], result["train"], result["eval"]
    s = ev["net"]
    init = f", from {cfg['init_qk']}" if cfg["init_qk"] else ", from scratch"
    return [f"{cfg['method'].upper()}{init}: {tr['frames']:,} agent-steps ({cfg['envs']} envs x {cfg['n_agents']} agents, "
            f"{tr['updates']:,} updates of {cfg['batch']} joint transitions) on {cfg['maps']} training {cfg['kind']} maps: "
            f"{tr['train_s']:.0f} s on 1 thread",
            f"greedy on {ev['maps']} held-out {cfg['kind']} {cfg['size']}x{cfg['size']} maps, {ev['n_agents']} agents, "
            f"episode seed {ev['episode_seed']}:",
            f"{'CSR':>6} {'agent':>6} {'SoC/LB':>7} {'solved':>7} {'collisions':>10} {'wall s':>7}",
            f"{s['csr']:>6.3f} {s['agent_success']:>6.3f} {s['soc_ratio']:>7.3f} {s['soc_ratio_solved']:>7.3f} "
            f"{s['collisions']:>10.1f} {ev['net_s']:>7.1f}"] + (
        [f"epsilon {result['eval_epsilon']['epsilon']} on every step, the same episodes:",
         "{csr:>6.3f} {agent_success:>6.3f} {soc_ratio:>7.3f} {soc_ratio_solved:>7.3f} {collisions:>10.1f}".format(
             **result["eval_epsilon"]["net"]) + f" {result['eval_epsilon']['net_s']:>7.1f}"]
        if "eval_epsilon" in result else [])


def main(argv=None) -> int:
    d = DeepConfig()
    ap = transfer._Parser(
        prog="python -m deepcq.neural.transfer_deep",
        description="IQL, VDN or QMIX (one network shared by all agents: Q_k's MLP on Q_k's channels plus the agents "
                    "channel) trained on multi-agent episodes of the mapf family's training maps under the project's "
                    "rules, for a budget of agent-steps, then run greedily on held-out maps (the episodes of "
                    "transfer.evaluate_multi). Prints the table; writes only the JSON that --json names "
                    f"(default {DEFAULT_JSON}). One torch thread. Measured on one shared core (load 2 to 4): 2 to 6 "
                    "minutes of training per million agent-steps (VDN fastest, IQL slowest; IQL at 4,864,000: "
                    "20 minutes), plus 5-15 s for the maps and 10-45 s for the evaluations.")
    ap.add_argument("--method", default=d.method, choices=METHODS, help="the learner [%(default)s]")
    ap.add_argument("--frames", type=transfer._positive("--frames"), default=d.frames,
                    help="budget in agent-steps [%(default)s]")
    ap.add_argument("--init-qk", default=None,
                    help="start the shared network from this Q_k (python -m deepcq.neural.transfer --save PATH) [none]")
    ap.add_argument("--maps", type=transfer._positive("--maps"), default=d.maps, help="training maps [%(default)s]")
    ap.add_argument("--agents", type=transfer._positive("--agents", mapf.MIN_AGENTS), default=d.n_agents,
                    help="agents per episode, training and evaluation [%(default)s]")
    ap.add_argument("--envs", type=transfer._positive("--envs"), default=d.envs, help="episodes stepped together [%(default)s]")
    ap.add_argument("--batch", type=transfer._positive("--batch"), default=d.batch,
                    help="joint transitions per update [%(default)s]")
    ap.add_argument("--lr", type=transfer._number("--lr"), default=d.lr, help="Adam step size [%(default)s]")
    ap.add_argument("--eps-start", type=transfer._number("--eps-start"), default=d.eps_start,
                    help="epsilon at the start [%(default)s]")
    ap.add_argument("--eval-epsilon", type=transfer._number("--eval-epsilon"), default=0.05,
                    help="also evaluate with this epsilon on every step (0: greedy only) [%(default)s]")
    ap.add_argument("--seed", type=transfer._positive("--seed", 0), default=d.seed, help="seed [%(default)s]")
    ap.add_argument("--eval-maps", type=transfer._positive("--eval-maps"), default=128, help="held-out maps [%(default)s]")
    ap.add_argument("--episode-seed", type=transfer._positive("--episode-seed", 0), default=0,
                    help="placement seed of the evaluation episodes [%(default)s]")
    ap.add_argument("--log-every", type=transfer._positive("--log-every", 0), default=100_000,
                    help="progress line every N agent-steps, 0 none [%(default)s]")
    ap.add_argument("--json", default=DEFAULT_JSON, help="the JSON written [%(default)s]")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        cfg = DeepConfig(method=args.method, frames=args.frames, init_qk=args.init_qk, maps=args.maps,
                         n_agents=args.agents, envs=args.envs, batch=args.batch, lr=args.lr, eps_start=args.eps_start,
                         seed=args.seed)
        if cfg.init_qk is not None:
            agent_net(cfg)  # a bad checkpoint fails here, before the maps are built
        t0 = time.perf_counter()
        result = study(cfg, args.eval_maps, args.episode_seed, args.log_every, eval_epsilon=args.eval_epsilon)
        result["wall_s"] = time.perf_counter() - t0
    except ValueError as exc:
        ap.exit(2, f"{ap.prog}: error: {exc}\n")
    result.pop("trained")
    transfer.report_run(result, "python -m deepcq.neural.transfer_deep", argv, table, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
