"""Neural learners of the mlp backend: DQN prelearning, the CQ family and the three baselines.

Acting, the detector and all bookkeeping run in the compiled loops of :mod:`deepcq.neural.kernels`
on cached network values; this module trains the networks from replay between those segments and
refreshes the caches.  What stays discrete: expected rewards, the reward windows, the t-tests and
the set of augmented pairs, all keyed on grid states exactly as in the tabular backend.
"""

from __future__ import annotations

import copy
import dataclasses
import time

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer

from deepcq.detector import t_threshold
from deepcq.envs.game import Game
from deepcq.methods import Method
from deepcq.neural import kernels
from deepcq.neural.config import MLPConfig
from deepcq.neural.nets import at_all_states, aug_from, features, make_mlp
from deepcq.params import Params
from deepcq.tabular import sparse
from deepcq.tabular.learner import Prelearned, TrialResult, prelearn

CACHE_LIMIT_BYTES = 2 * 2**30
PAIR_ROWS = 1024  # initial rows of the per-pair tables (offsets, caches, stage-2 windows); doubled when full


def setup_torch(cfg: MLPConfig, seed: int) -> torch.device:
    if cfg.num_threads > 0:
        torch.set_num_threads(cfg.num_threads)
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True)
    torch.manual_seed(seed)
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("mlp.device is cuda but no CUDA device is available")
    return torch.device(cfg.device)


class Replay:
    """A torchrl ReplayBuffer over a LazyTensorStorage; transitions are rows of one ``tr`` tensor."""

    def __init__(self, cfg: MLPConfig, device):
        self.rb = ReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device))
        self.batch_size = cfg.batch_size
        self.device = device
        self.size = 0
        self.capacity = cfg.buffer_size
        self.flush_rows = cfg.replay_flush
        self.staged: list[np.ndarray] = []
        self.n_staged = 0

    def extend(self, rows: np.ndarray) -> None:
        """Stage ``rows``; they reach the buffer in blocks of ``replay_flush`` rows (fewer torchrl calls)."""
        if len(rows):
            self.staged.append(rows.copy())
            self.n_staged += len(rows)
            if self.n_staged >= self.flush_rows:
                self.flush()

    def flush(self) -> None:
        if self.n_staged:
            rows = np.concatenate(self.staged) if len(self.staged) > 1 else self.staged[0]
            self.rb.extend(TensorDict({"tr": torch.from_numpy(rows)}, batch_size=[len(rows)]))
            self.size = min(self.capacity, self.size + len(rows))
            self.staged, self.n_staged = [], 0

    def sample(self, batch_size: int | None = None) -> torch.Tensor:
        return self.rb.sample(batch_size or self.batch_size)["tr"].to(self.device)

    def contents(self) -> torch.Tensor:
        """Every stored transition (in storage order), ``[len, columns]`` on the CPU."""
        self.flush()
        if self.size == 0:
            return torch.zeros((0, 6), dtype=torch.float64)
        return self.rb[: self.size]["tr"].cpu()

    def __len__(self):
        return self.size


class TargetSync:
    """Target copies of a parameter set: hard copy every ``target_period`` steps or soft (Polyak) updates.

    torchrl's SoftUpdate/HardUpdate work on a LossModule's registered target parameters; the
    learners here have none, so this is the same arithmetic on plain tensor lists.
    """

    def __init__(self, cfg: MLPConfig, online: list[torch.Tensor], target: list[torch.Tensor]):
        self.cfg, self.online, self.target, self.steps = cfg, online, target, 0

    @property
    def hard(self) -> bool:
        return self.cfg.target_update == "hard"

    def step(self) -> bool:
        """One training step done; True when the targets were hard-copied now."""
        self.steps += 1
        if not self.online:
            return False
        with torch.no_grad():
            if not self.hard:
                torch._foreach_lerp_(self.target, self.online, self.cfg.tau)
            elif self.steps % self.cfg.target_period == 0:
                torch._foreach_copy_(self.target, self.online)
                return True
        return False


def _loss(cfg, pred, y):
    if cfg.loss == "huber":
        return nn.functional.smooth_l1_loss(pred, y, reduction="sum")
    return nn.functional.mse_loss(pred, y, reduction="sum")


def _outputs(episodes: int, n: int):
    return (np.zeros(episodes, np.int64), np.zeros(episodes, np.bool_), np.zeros(episodes, np.int64),
            np.zeros((episodes, n)), np.zeros((episodes, n), np.int64))


def _game_args(game: Game):
    starts = game.starts if len(game.starts) else np.zeros(game.n_agents, np.int64)
    return (game.nbr, game.cell_rc, game.height, game.width, starts, game.goals, game.target,
            game.random_placement, game.rewards, game.max_steps)


# ---------------------------------------------------------------------------------------------
# DQN: prelearning (one agent), independent, JSQ, JSAQ


class DQN:
    """DQN acting through :func:`kernels.base_segment`; ``mode`` 0 independent, 1 JSQ, 2 JSAQ."""

    def __init__(self, game: Game, mode: int, cfg: MLPConfig, gamma: float, epsilon: float, device,
                 own: torch.Tensor, agents: list[int] | None = None, nets: list[nn.Module] | None = None):
        self.game, self.mode, self.cfg, self.gamma, self.epsilon, self.device = game, mode, cfg, gamma, epsilon, device
        n = game.n_agents
        self.n = n
        self.own = own  # [n_feature_agents, S, F]: agents[i] picks agent i's feature table
        self.agents = list(range(n)) if agents is None else agents
        S = game.n_states
        self.base = S
        self.n_codes = S if mode == 0 else S**n
        n_tables = 1 if mode == 2 else n
        n_out = 4**n if mode == 2 else 4
        f = own.shape[2] * (1 if mode == 0 else n)
        need = n_tables * self.n_codes * n_out * 4
        if need > CACHE_LIMIT_BYTES:
            raise MemoryError(f"mlp value cache of {game.name} (mode {mode}) needs {need / 2**30:.2f} GiB, over "
                              f"{CACHE_LIMIT_BYTES / 2**30:.0f} GiB")
        self.nets = nn.ModuleList(nets if nets is not None else [make_mlp(f, n_out, cfg, device) for _ in range(n_tables)])
        self.targets = copy.deepcopy(self.nets)
        for p in self.targets.parameters():
            p.requires_grad_(False)
        params = list(self.nets.parameters())
        self.opt = torch.optim.Adam(params, lr=cfg.lr, fused=True)
        self.sync = TargetSync(cfg, params, list(self.targets.parameters()))
        self.replay = Replay(cfg, device)
        self.q = np.zeros((n_tables, self.n_codes, n_out), np.float32)
        self.valid = np.zeros(self.n_codes, np.bool_)
        self.lazy = self.n_codes > cfg.lazy_cache_above
        self.missing = np.zeros(n, np.int64)
        self.n_missing = np.zeros(1, np.int64)
        self.ep = np.zeros(kernels.EP_SIZE, np.int64)
        self.pos = np.zeros(n, np.int64)
        self.active = np.zeros(n, np.bool_)
        self.ret = np.zeros(n)
        self.tr = np.zeros((cfg.train_every * n + n, 6))
        self.n_tr = np.zeros(1, np.int64)
        self.train_steps = 0
        # with hard updates the target networks are constant between copies: their values at every
        # code are tabulated at each copy and TD targets are looked up (same numbers, no forward pass)
        self.target_table = None
        self.refresh(None)
        self.tabulate_targets()

    @torch.no_grad()
    def tabulate_targets(self) -> None:
        if self.sync.hard and not self.lazy:
            ct = torch.arange(self.n_codes, device=self.device)
            self.target_table = torch.stack([net(self.feats(t, ct)) for t, net in enumerate(self.targets)])

    def feats(self, t: int, codes: torch.Tensor) -> torch.Tensor:
        """Input features of table ``t`` at integer ``codes``."""
        if self.mode == 0:
            return self.own[self.agents[t]][codes]
        parts = []
        for i in range(self.n):
            parts.append(self.own[self.agents[i]][(codes // self.base**i) % self.base])
        return torch.cat(parts, dim=-1)

    @torch.no_grad()
    def refresh(self, codes) -> None:
        """Recompute cached values: every code (small caches) or only ``codes`` (lazy caches)."""
        if codes is None:
            if self.lazy:
                self.valid[:] = False
                return
            codes = np.arange(self.n_codes)
        ct = torch.as_tensor(codes, device=self.device)
        for t, net in enumerate(self.nets):
            self.q[t, codes] = net(self.feats(t, ct)).cpu().numpy()
        self.valid[codes] = True

    def train_step(self) -> None:
        b = self.replay.sample()
        agent, code, a, r, code2, term = b.unbind(1)
        code, code2, a = code.long(), code2.long(), a.long()
        loss = 0.0
        for t in range(len(self.nets)):
            m = agent == t if len(self.nets) > 1 else slice(None)
            with torch.no_grad():
                if self.target_table is not None:
                    nxt = self.target_table[t, code2[m]].max(dim=1).values
                else:
                    nxt = self.targets[t](self.feats(t, code2[m])).max(dim=1).values
                y = (r[m] + self.gamma * (1.0 - term[m]) * nxt.double()).float()
            pred = self.nets[t](self.feats(t, code[m])).gather(1, a[m, None])[:, 0]
            loss = loss + _loss(self.cfg, pred, y)
        loss = loss / len(b)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.nets.parameters(), self.cfg.grad_clip)
        self.opt.step()
        if self.sync.step():
            self.tabulate_targets()
        self.train_steps += 1

    def run(self, episodes: int, progress=None) -> tuple:
        out = _outputs(episodes, self.n)
        game_args = _game_args(self.game)
        self.ep[kernels.EP_INDEX] = 0
        self.ep[kernels.EP_RUNNING] = 0
        reported = 0
        cfg = self.cfg
        while True:
            self.ep[kernels.EP_SEG] = 0
            self.n_tr[0] = 0
            while True:
                status = kernels.base_segment(*game_args, self.mode, self.epsilon, episodes, cfg.train_every,
                                              self.base, self.q, self.valid, self.missing, self.n_missing, self.ep,
                                              self.pos, self.active, self.ret, self.tr, self.n_tr, *out[:4])
                if status != kernels.NEED_VALUES:
                    break
                self.refresh(self.missing[: self.n_missing[0]].copy())
            self.replay.extend(self.tr[: self.n_tr[0]])
            if len(self.replay) >= max(cfg.warmup, cfg.batch_size):
                for _ in range(cfg.updates_per_train):
                    self.train_step()
                self.refresh(None)
            done = int(self.ep[kernels.EP_INDEX])
            if progress is not None and done > reported:
                progress(done - reported)
                reported = done
            if status == kernels.FINISHED:
                return out


def prelearn_nets(game: Game, params: Params, cfg: MLPConfig, device, own: torch.Tensor, episodes: int):
    """Each agent's ``Q_k`` by DQN in its single-agent game at the prelearning epsilon (BEHAVIOUR.md 4).

    Returns the networks, the steps per episode and each agent's prelearning replay (transitions
    ``agent, s, a, r, s2, terminal`` with ``agent`` = k), which wU's training of ``Q_k`` starts from."""
    p = params.prelearn
    n = game.n_agents
    runs = [0] if game.kind == "pursuit" else list(range(n))
    nets, steps, replays = [], [], []
    pcfg = dataclasses.replace(cfg, train_every=cfg.prelearn_train_every)
    for k in runs:
        single = game.single_agent(k)
        dqn = DQN(single, 0, pcfg, p.gamma, p.epsilon, device, own, agents=[k])
        out = dqn.run(episodes) if episodes > 0 else _outputs(0, 1)
        nets.append(dqn.nets[0])
        steps.append(out[0])
        replays.append(dqn.replay.contents())
    if game.kind == "pursuit":
        nets = [nets[0]] + [copy.deepcopy(nets[0]) for _ in range(n - 1)]
        steps = steps * n
        replays = replays * n
    for k, rows in enumerate(replays):
        rows = rows.clone()
        rows[:, 0] = k
        replays[k] = rows
    return nets, np.stack(steps), replays


# ---------------------------------------------------------------------------------------------
# The CQ family


@dataclasses.dataclass
class Pairs:
    """Open pairs sorted by agent: agent, s_k, s_l and table row of each (tensors; rows also as numpy)
    and the number of pairs of each agent."""

    agent: torch.Tensor
    sk: torch.Tensor
    sl: torch.Tensor
    rows: torch.Tensor
    rows_np: np.ndarray
    counts: list[int]


class NeuralCQ:
    """A CQ-family learner with networks: ``Q_k`` per agent and the augmented network

        Q_aug_k(s_k, s_l) = B_k(phi(s_k), phi(s_l)) + o_k[s_k, s_l]

    with ``B_k`` built from ``Q_k`` (:func:`deepcq.neural.nets.aug_from`) and ``o`` a per-pair offset
    set, when the pair opens, to ``Q_k(s_k) - B_k(s_k, s_l)``: the new pair starts exactly as a copy
    of ``Q_k(s_k)`` however much ``B_k`` has been trained, and opening it changes no other pair.

    Every per-pair table (offsets and their target copy and optimiser state, the value caches, the
    stage-2 windows) is indexed by the pair's row, allocated when the pair opens behind a hash map
    (:mod:`deepcq.tabular.sparse`) and doubled when full: memory grows with the pairs opened, not
    with the square of the number of states.
    """

    def __init__(self, game: Game, method: Method, params: Params, cfg: MLPConfig, pre: Prelearned,
                 q_nets: list[nn.Module], seed: int, device, prelearn_replay: list[torch.Tensor] | None = None):
        if not method.prelearns:
            raise ValueError(f"{method.name} is not a CQ-family method")
        self.game, self.method, self.params, self.cfg, self.device = game, method, params, cfg, device
        n, S = game.n_agents, game.n_states
        self.n, self.S = n, S
        self.own, self.other = features(game, cfg.features, device)
        f_own, f_other = self.own.shape[2], self.other.shape[1]
        self.q_nets = nn.ModuleList(q_nets)
        self.aug_nets = nn.ModuleList([aug_from(q, f_own, f_other, cfg, device) for q in q_nets])
        cap = PAIR_ROWS
        # zeros given directly: no random initialisation drawn (the torch generator does not depend on cap)
        self.offsets = nn.Embedding(cap, 4, sparse=True, _weight=torch.zeros((cap, 4), device=device))
        self.offsets.weight.requires_grad_(cfg.aug_offset == "learned")
        wu = method.update_unaugmented
        self.q_targets = copy.deepcopy(self.q_nets) if wu else self.q_nets  # Q_k only changes with wU
        self.aug_targets_net = copy.deepcopy(self.aug_nets)
        self.off_target = self.offsets.weight.detach().clone()
        for p in list(self.aug_targets_net.parameters()) + (list(self.q_targets.parameters()) if wu else []):
            p.requires_grad_(False)
        if not wu:
            for p in self.q_nets.parameters():
                p.requires_grad_(False)
        dense = list(self.aug_nets.parameters()) + (list(self.q_nets.parameters()) if wu else [])
        self.dense_params = dense
        self.opt = torch.optim.Adam(dense, lr=cfg.lr, fused=True)
        self.sparse_opt = (torch.optim.SparseAdam([self.offsets.weight], lr=cfg.offset_lr)
                           if cfg.aug_offset == "learned" else None)
        online = list(self.aug_nets.parameters()) + (list(self.q_nets.parameters()) if wu else [])
        target = list(self.aug_targets_net.parameters()) + (list(self.q_targets.parameters()) if wu else [])
        self.sync = TargetSync(cfg, online + [self.offsets.weight.data], target + [self.off_target])
        self.replay_aug = Replay(cfg, device)
        self.replay_own = Replay(cfg, device)
        # wU keeps training Q_k by DQN on the states met now; its shared hidden layers would then move
        # Q_k everywhere else (forgetting the prelearned greedy paths). Q_k's replay starts with the
        # prelearning transitions (an equal share per agent), which new ones replace first in first out,
        # and a fixed share of every Q_k minibatch is drawn from a kept copy of them all run.
        self.replay_pre = Replay(cfg, device)
        if wu and cfg.wu_prelearned_share > 0 and prelearn_replay:
            share = cfg.buffer_size // n
            rows = torch.cat([r[:share] for r in prelearn_replay]).numpy()
            for replay in (self.replay_own, self.replay_pre):
                replay.extend(rows)
                replay.flush()
        n_pre = int(round(cfg.batch_size * cfg.wu_prelearned_share)) if len(self.replay_pre) else 0
        self.own_split = (n_pre, cfg.batch_size - n_pre)
        # discrete state, as the tabular CQState (per-pair rows allocated on first use behind hash maps)
        self.q = np.zeros((n, S, 4), np.float32)
        self.er = np.ascontiguousarray(pre.er, dtype=np.float64)
        self.er_n = np.ascontiguousarray(pre.er_n, dtype=np.int64)
        W = params.window
        self.w1_buf = np.zeros((n, S * 4, W))
        self.w1_n = np.zeros((n, S * 4), np.int64)
        self.aug_keys, self.aug_rows = sparse.new_map(2 * cap)
        self.aug_q = np.zeros((cap, 4), np.float32)
        self.aug_meta = np.zeros((cap, 5), np.int64)
        self.aug_used = np.zeros(1, np.int64)
        self.aug_state_n = np.zeros((n, S), np.int64)
        self.w2_keys, self.w2_rows = sparse.new_map(2 * PAIR_ROWS)
        self.w2_buf = np.zeros((PAIR_ROWS, W))
        self.w2_n = np.zeros(PAIR_ROWS, np.int64)
        self.w2_used = np.zeros(1, np.int64)
        self.ep = np.zeros(kernels.EP_SIZE, np.int64)
        self.pos = np.zeros(n, np.int64)
        self.active = np.zeros(n, np.bool_)
        self.prev_s = np.zeros(n, np.int64)
        self.ret = np.zeros(n)
        self.tr_aug = np.zeros((cfg.train_every * n * n + n * n, 8))
        self.n_tr_aug = np.zeros(1, np.int64)
        self.tr_own = np.zeros((cfg.train_every * n + n, 6))
        self.n_tr_own = np.zeros(1, np.int64)
        self.t_crit = t_threshold(params.window, params.p_th)
        self.synced = 0  # aug rows whose offsets are set
        self.open_pairs = self.sorted_pairs(np.zeros(0, np.int64))  # every open pair, sorted by agent
        self.train_steps = 0
        self.seed = seed
        self.q_stale = False
        self.refresh_q()
        # hard target updates: target values tabulated at each copy (Q_k at every state, Q_aug at every
        # open pair; pairs opened later get their copy value, which is what the target network outputs)
        self.q_tgt_tab = torch.from_numpy(self.q.copy()).to(device)
        self.aug_tgt_tab = torch.zeros((cap, 4), device=device)

    @torch.no_grad()
    def grow_pairs(self) -> None:
        """Double the rows of every per-pair table (and the key map); rows keep their numbers."""
        self.aug_q = sparse.grow_rows(self.aug_q)
        self.aug_meta = sparse.grow_rows(self.aug_meta)
        while 2 * self.aug_q.shape[0] > self.aug_keys.shape[0]:
            self.aug_keys, self.aug_rows = sparse.grown(self.aug_keys, self.aug_rows)
        cap = self.aug_q.shape[0]
        pad = lambda x: torch.cat([x, torch.zeros_like(x)])
        w = self.offsets.weight
        w.grad = None
        w.data = pad(w.data)  # same Parameter object: the optimiser keeps it
        self.offsets.num_embeddings = cap
        if self.sparse_opt is not None:
            for st in self.sparse_opt.state.values():
                for name in ("exp_avg", "exp_avg_sq"):
                    if name in st:
                        st[name] = pad(st[name])
        self.off_target = pad(self.off_target)
        self.aug_tgt_tab = pad(self.aug_tgt_tab)
        self.sync.online[-1], self.sync.target[-1] = w.data, self.off_target

    def grow_w2(self) -> None:
        self.w2_buf = sparse.grow_rows(self.w2_buf)
        self.w2_n = sparse.grow_rows(self.w2_n)
        while 2 * self.w2_buf.shape[0] > self.w2_keys.shape[0]:
            self.w2_keys, self.w2_rows = sparse.grown(self.w2_keys, self.w2_rows)

    def aug_row(self, k: int, s_k: int, s_l: int) -> int:
        """Row of the open pair ``(s_k, s_l)`` of agent ``k``, or -1."""
        return int(kernels.aug_row(self.aug_keys, self.aug_rows, k, s_k, s_l, self.S))

    def rows_of(self, agent: torch.Tensor, sk: torch.Tensor, sl: torch.Tensor) -> torch.Tensor:
        """Rows of the pairs ``(sk[i], sl[i])`` of agents ``agent[i]`` (-1 where not open), on the learner's device."""
        out = np.empty(len(sk), np.int64)
        host = lambda t: t.cpu().numpy().astype(np.int64)
        kernels.aug_rows_of(self.aug_keys, self.aug_rows, host(agent), host(sk), host(sl), self.S, out)
        return torch.from_numpy(out).to(self.device)

    def by_agent(self, b: torch.Tensor) -> tuple[torch.Tensor, list[int]]:
        """Transitions ``b`` (agent in column 0) sorted by agent, stably, and each agent's row count: every
        network then runs once on its agent's contiguous block (:meth:`per_agent`)."""
        agent = b[:, 0].long()
        return b[torch.argsort(agent, stable=True)], torch.bincount(agent, minlength=self.n).tolist()

    @staticmethod
    def per_agent(nets: nn.ModuleList, x: torch.Tensor, counts: list[int]) -> torch.Tensor:
        """``nets[k]`` on agent k's block of ``x`` (rows sorted by agent, ``counts`` rows each)."""
        return torch.cat([nets[k](xk) for k, xk in enumerate(x.split(counts)) if counts[k]])

    @torch.no_grad()
    def tabulate_targets(self) -> None:
        for k in range(self.n):
            self.q_tgt_tab[k] = at_all_states(self.q_targets[k], self.own[k], self.S, self.device)
        p = self.open_pairs
        if len(p.rows):
            self.aug_tgt_tab[p.rows] = self.pair_values(p.agent, p.sk, p.sl, p.rows, p.counts, target=True)

    # -- values -------------------------------------------------------------------------------
    def sorted_pairs(self, rows: np.ndarray) -> "Pairs":
        """The pairs at table ``rows`` sorted by agent (stably), as tensors, with each agent's count."""
        rows = rows[np.argsort(self.aug_meta[rows, 0], kind="stable")]
        meta = self.aug_meta[rows]
        t = lambda v: torch.as_tensor(v, device=self.device)
        return Pairs(t(meta[:, 0]), t(meta[:, 1]), t(meta[:, 2]), t(rows), rows,
                     np.bincount(meta[:, 0], minlength=self.n).tolist())

    def trunk_values(self, agent, sk, sl, counts: list[int], target: bool = False) -> torch.Tensor:
        """``B_k(s_k, s_l, .)`` of the pairs ``(agent, sk, sl)`` (sorted by agent, ``counts`` per agent)."""
        x = torch.cat([self.own[agent, sk], self.other[sl]], dim=-1)
        return self.per_agent(self.aug_targets_net if target else self.aug_nets, x, counts)

    def pair_values(self, agent, sk, sl, rows, counts: list[int], target: bool = False) -> torch.Tensor:
        """``Q_aug_k(s_k, s_l, .)`` = trunk + offset, for pairs with offset ``rows`` (sorted by agent)."""
        off = self.off_target[rows] if target else self.offsets(rows)
        return self.trunk_values(agent, sk, sl, counts, target) + off

    @torch.no_grad()
    def refresh_q(self) -> None:
        for k in range(self.n):
            self.q[k] = at_all_states(self.q_nets[k], self.own[k], self.S, self.device).cpu().numpy()
        self.q_stale = False

    @torch.no_grad()
    def refresh_aug(self) -> None:
        p = self.open_pairs
        if len(p.rows):
            self.aug_q[p.rows_np] = self.pair_values(p.agent, p.sk, p.sl, p.rows, p.counts).cpu().numpy()

    @torch.no_grad()
    def sync_opened(self) -> None:
        """Set the offsets of pairs the loop opened: online and target outputs = the copy of ``Q_k(s_k)``."""
        used = int(self.aug_used[0])
        if used == self.synced:
            return
        new = self.sorted_pairs(np.arange(self.synced, used))
        want = torch.as_tensor(self.aug_q[new.rows_np], device=self.device)
        self.offsets.weight[new.rows] = want - self.trunk_values(new.agent, new.sk, new.sl, new.counts)
        self.off_target[new.rows] = want - self.trunk_values(new.agent, new.sk, new.sl, new.counts, target=True)
        self.aug_tgt_tab[new.rows] = want
        self.synced = used
        self.open_pairs = self.sorted_pairs(np.arange(used))

    def open_pair(self, k: int, s_k: int, s_l: int) -> None:
        """Open ``(s_k, s_l)`` of agent ``k`` by hand, as the detector would (for tests and tools)."""
        if self.q_stale:  # Q_k trained since its values were cached: the copy must be of the current Q_k
            self.refresh_q()
        if self.aug_row(k, s_k, s_l) < 0:
            if self.aug_used[0] + 1 > self.aug_q.shape[0] or 2 * (self.aug_used[0] + 1) > self.aug_keys.shape[0]:
                self.grow_pairs()
            kernels._augment(k, s_k, s_l, self.q.shape[1], self.q, self.aug_keys, self.aug_rows, self.aug_q,
                             self.aug_meta, self.aug_used, self.aug_state_n, 0, -1)
            self.sync_opened()

    @torch.no_grad()
    def q_aug(self, k: int, s_k: int, s_l: int) -> torch.Tensor | None:
        """The network's ``Q_aug_k(s_k, s_l, .)``, or None when the pair is not augmented."""
        row = self.aug_row(k, s_k, s_l)
        if row < 0:
            return None
        t = lambda v: torch.tensor([v], device=self.device)
        return self.pair_values(t(k), t(s_k), t(s_l), t(row), [int(i == k) for i in range(self.n)])[0]

    # -- targets and training -----------------------------------------------------------------
    @torch.no_grad()
    def aug_targets(self, b: torch.Tensor, counts: list[int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """TD targets of augmented transitions ``b`` (columns :data:`kernels.AUG_COLS`, rows sorted by
        agent, ``counts`` per agent) and the mask of those bootstrapped from ``Q_aug`` (P on, next pair
        augmented, not terminal)."""
        agent, _, _, _, r, s2, sl2, term = b.unbind(1)
        agent, s2, sl2 = agent.long(), s2.long(), sl2.long()
        counts = torch.bincount(agent, minlength=self.n).tolist() if counts is None else counts
        nxt_rows = self.rows_of(agent, s2, sl2)
        hard = self.sync.hard
        if hard:
            own_next = self.q_tgt_tab[agent, s2].max(dim=1).values
        else:
            own_next = self.per_agent(self.q_targets, self.own[agent, s2], counts).max(dim=1).values
        use_aug = (nxt_rows >= 0) & (term == 0) if self.method.pessimistic else torch.zeros_like(term, dtype=torch.bool)
        nxt = own_next
        if bool(use_aug.any()):
            rows = nxt_rows.clamp(min=0)
            if hard:
                aug_next = self.aug_tgt_tab[rows].max(dim=1).values
            else:
                aug_next = self.pair_values(agent, s2, sl2, rows, counts, target=True).max(dim=1).values
            nxt = torch.where(use_aug, aug_next, own_next)
        g = self.params.gamma
        return (r + g * (1.0 - term) * nxt.double()).float(), use_aug

    def own_batch(self) -> torch.Tensor | None:
        """wU: a minibatch of ``Q_k`` transitions, ``own_split`` rows from the kept prelearning transitions
        and from ``replay_own``; None until the latter holds ``warmup`` rows."""
        n_pre, n_new = self.own_split
        if len(self.replay_own) < max(self.cfg.warmup, n_new):
            return None
        parts = ([self.replay_pre.sample(n_pre)] if n_pre else []) + ([self.replay_own.sample(n_new)] if n_new else [])
        return torch.cat(parts)

    def train_step(self) -> bool:
        cfg = self.cfg
        loss, count = 0.0, 0
        if len(self.replay_aug) >= max(cfg.warmup, cfg.batch_size):
            b, counts = self.by_agent(self.replay_aug.sample())
            count += len(b)
            y, _ = self.aug_targets(b, counts)
            agent, sk, sl, a = (b[:, i].long() for i in range(4))
            q = self.pair_values(agent, sk, sl, self.rows_of(agent, sk, sl), counts)
            loss = loss + _loss(cfg, q.gather(1, a[:, None])[:, 0], y)
        b = self.own_batch() if self.method.update_unaugmented else None
        if b is not None:
            b, counts = self.by_agent(b)
            count += len(b)
            agent, s, a, r, s2, term = b.unbind(1)
            agent, s, a, s2 = agent.long(), s.long(), a.long(), s2.long()
            with torch.no_grad():
                if self.sync.hard:
                    nxt = self.q_tgt_tab[agent, s2].max(dim=1).values
                else:
                    nxt = self.per_agent(self.q_targets, self.own[agent, s2], counts).max(dim=1).values
                y = (r + self.params.gamma * (1.0 - term) * nxt.double()).float()
            pred = self.per_agent(self.q_nets, self.own[agent, s], counts).gather(1, a[:, None])[:, 0]
            loss = loss + _loss(cfg, pred, y)
            self.q_stale = True  # the acting cache of Q_k is refreshed after this step
        if count == 0:
            return False
        loss = loss / count
        self.opt.zero_grad(set_to_none=True)
        if self.sparse_opt is not None:
            self.sparse_opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.dense_params, cfg.grad_clip, foreach=True)
        self.opt.step()
        if self.sparse_opt is not None and self.offsets.weight.grad is not None:
            self.sparse_opt.step()
        if self.sync.step():
            self.tabulate_targets()
        self.train_steps += 1
        return True

    def train(self, episodes: int, progress=None) -> TrialResult:
        game, method, params, cfg = self.game, self.method, self.params, self.cfg
        out = _outputs(episodes, self.n)
        game_args = _game_args(game)
        self.ep[kernels.EP_INDEX] = 0
        self.ep[kernels.EP_RUNNING] = 0
        reported = 0
        t0 = time.perf_counter()
        while True:
            self.ep[kernels.EP_SEG] = 0
            self.n_tr_aug[0] = 0
            self.n_tr_own[0] = 0
            while True:
                status = kernels.cq_segment(
                    *game_args, method.greedy, method.pessimistic, method.break_deadlock,
                    method.update_unaugmented, params.epsilon, self.t_crit, episodes, cfg.train_every,
                    self.q, self.er, self.er_n, self.w1_buf, self.w1_n,
                    self.aug_keys, self.aug_rows, self.aug_q, self.aug_meta, self.aug_used, self.aug_state_n,
                    self.w2_keys, self.w2_rows, self.w2_buf, self.w2_n, self.w2_used,
                    self.ep, self.pos, self.active, self.prev_s, self.ret,
                    self.tr_aug, self.n_tr_aug, self.tr_own, self.n_tr_own, *out)
                if status == kernels.NEED_AUG_ROWS:
                    self.grow_pairs()
                elif status == kernels.NEED_W2_ROWS:
                    self.grow_w2()
                else:
                    break
            self.sync_opened()
            self.replay_aug.extend(self.tr_aug[: self.n_tr_aug[0]])
            self.replay_own.extend(self.tr_own[: self.n_tr_own[0]])
            trained = False
            for _ in range(cfg.updates_per_train):
                trained = self.train_step() or trained
            if trained:
                self.refresh_aug()
                if method.update_unaugmented:
                    self.refresh_q()
            done = int(self.ep[kernels.EP_INDEX])
            if progress is not None and done > reported:
                progress(done - reported)
                reported = done
            if status == kernels.FINISHED:
                break
        return TrialResult(*out, tables=self.tables(), wall_s=time.perf_counter() - t0)

    def tables(self) -> dict:
        used = int(self.aug_used[0])
        sd = lambda m: {k: v.detach().cpu().clone() for k, v in m.state_dict().items()}
        return {
            "q": torch.from_numpy(self.q.copy()),
            "aug_pairs": torch.from_numpy(self.aug_meta[:used].copy()),
            "aug_q": torch.from_numpy(self.aug_q[:used].copy()),
            "er": torch.from_numpy(self.er.copy()),
            "er_n": torch.from_numpy(self.er_n.copy()),
            "q_nets": [sd(m) for m in self.q_nets],
            "aug_nets": [sd(m) for m in self.aug_nets],
            "aug_offsets": self.offsets.weight.detach()[:used].cpu().clone(),
        }
