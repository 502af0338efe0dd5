"""The torch prelearning engine (``backend.prelearn_engine=torch``): DQN of each agent's ``Q_k`` in its
single-agent game, one network at a time, and the replay and target pieces it is made of.

Acting runs in :func:`deepcq.neural.kernels.base_segment` on cached network values; this module
trains the network from replay between those segments and refreshes the cache.  The default
engine is :mod:`deepcq.neural.compiled_dqn`; the multi-agent phases are :mod:`deepcq.neural.batched`
(the CQ family) and :mod:`deepcq.neural.batched_dqn` (the baselines).
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer

from deepcq.envs.game import Game
from deepcq.neural import kernels
from deepcq.neural.config import MLPConfig
from deepcq.neural.nets import make_mlp
from deepcq.neural.subnormals import flushing_subnormals
from deepcq.params import Params

def setup_torch(cfg: MLPConfig, seed: int) -> torch.device:
    if cfg.num_threads > 0:
        torch.set_num_threads(cfg.num_threads)
    if cfg.deterministic:
        # on a GPU some scatter/index-add backward kernels have no deterministic version: warn, do not fail
        torch.use_deterministic_algorithms(True, warn_only=cfg.device == "cuda")
    torch.manual_seed(seed)
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("backend.device is cuda but torch sees no CUDA device; allowed here: cpu")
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
# DQN of one agent in its single-agent game: the torch prelearning engine


class DQN:
    """DQN of the one agent of a single-agent game, acting through :func:`kernels.base_segment`
    on a cache of its network's values at every local state (filled on demand above ``lazy_cache_above``
    states).  ``own[agent]`` is its feature table (the multi-agent game's agent it prelearns)."""

    def __init__(self, game: Game, cfg: MLPConfig, gamma: float, epsilon: float, device, own: torch.Tensor,
                 agent: int):
        if game.n_agents != 1:
            raise ValueError(f"DQN prelearning is single-agent; {game.name} has {game.n_agents} agents")
        self.game, self.cfg, self.gamma, self.epsilon, self.device = game, cfg, gamma, epsilon, device
        self.own, self.agent = own, agent
        S = game.n_states
        self.n_codes = S
        self.nets = nn.ModuleList([make_mlp(own.shape[2], 4, cfg, device)])
        self.targets = copy.deepcopy(self.nets)
        for p in self.targets.parameters():
            p.requires_grad_(False)
        params = list(self.nets.parameters())
        self.opt = torch.optim.Adam(params, lr=cfg.lr, fused=True)
        self.sync = TargetSync(cfg, params, list(self.targets.parameters()))
        self.replay = Replay(cfg, device)
        self.q = np.zeros((1, S, 4), np.float32)
        self.valid = np.zeros(S, np.bool_)
        self.lazy = S > cfg.lazy_cache_above
        self.missing = np.zeros(1, np.int64)
        self.n_missing = np.zeros(1, np.int64)
        self.ep = np.zeros(kernels.EP_SIZE, np.int64)
        self.pos = np.zeros(1, np.int64)
        self.active = np.zeros(1, np.bool_)
        self.ret = np.zeros(1)
        self.tr = np.zeros((cfg.train_every + 1, 6))
        self.n_tr = np.zeros(1, np.int64)
        self.train_steps = 0
        # with hard updates the target network is constant between copies: its values at every state
        # are tabulated at each copy and TD targets are looked up (same numbers, no forward pass)
        self.target_table = None
        self.refresh(None)
        self.tabulate_targets()

    @torch.no_grad()
    def tabulate_targets(self) -> None:
        if self.sync.hard and not self.lazy:
            ct = torch.arange(self.n_codes, device=self.device)
            self.target_table = self.targets[0](self.feats(ct))

    def feats(self, codes: torch.Tensor) -> torch.Tensor:
        """Input features at the local states ``codes``."""
        return self.own[self.agent][codes]

    @torch.no_grad()
    def refresh(self, codes) -> None:
        """Recompute cached values: every state (small caches) or only ``codes`` (lazy caches)."""
        if codes is None:
            if self.lazy:
                self.valid[:] = False
                return
            codes = np.arange(self.n_codes)
        ct = torch.as_tensor(codes, device=self.device)
        self.q[0, codes] = self.nets[0](self.feats(ct)).cpu().numpy()
        self.valid[codes] = True

    def train_step(self) -> None:
        b = self.replay.sample()
        _, code, a, r, code2, term = b.unbind(1)
        code, code2, a = code.long(), code2.long(), a.long()
        with torch.no_grad():
            if self.target_table is not None:
                nxt = self.target_table[code2].max(dim=1).values
            else:
                nxt = self.targets[0](self.feats(code2)).max(dim=1).values
            y = (r + self.gamma * (1.0 - term) * nxt.double()).float()
        pred = self.nets[0](self.feats(code)).gather(1, a[:, None])[:, 0]
        loss = _loss(self.cfg, pred, y) / len(b)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.nets.parameters(), self.cfg.grad_clip)
        self.opt.step()
        if self.sync.step():
            self.tabulate_targets()
        self.train_steps += 1

    def run(self, episodes: int, progress=None) -> tuple:
        with flushing_subnormals():
            return self._run(episodes, progress)

    def _run(self, episodes: int, progress) -> tuple:
        out = _outputs(episodes, 1)
        game_args = _game_args(self.game)
        self.ep[kernels.EP_INDEX] = 0
        self.ep[kernels.EP_RUNNING] = 0
        reported = 0
        cfg = self.cfg
        while True:
            self.ep[kernels.EP_SEG] = 0
            self.n_tr[0] = 0
            while True:
                status = kernels.base_segment(*game_args, self.epsilon, episodes, cfg.train_every, self.q,
                                              self.valid, self.missing, self.n_missing, self.ep, self.pos, self.active,
                                              self.ret, self.tr, self.n_tr, *out[:4])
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
    """Each agent's ``Q_k`` by DQN in its single-agent game at the prelearning epsilon (docs/behaviour.md 4).

    Returns the networks, the steps per episode and each agent's prelearning replay (transitions
    ``agent, s, a, r, s2, terminal`` with ``agent`` = k), which wU's training of ``Q_k`` starts from."""
    p = params.prelearn
    n = game.n_agents
    runs = [0] if game.kind == "pursuit" else list(range(n))
    nets, steps, replays = [], [], []
    pcfg = dataclasses.replace(cfg, train_every=cfg.prelearn_train_every)
    for k in runs:
        single = game.single_agent(k)
        dqn = DQN(single, pcfg, p.gamma, p.epsilon, device, own, agent=k)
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
