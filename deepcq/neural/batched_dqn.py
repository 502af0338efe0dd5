"""The baselines with networks, many trials at once: independent, JSQ and JSAQ DQN
(docs/neural.md, "Batched trials").

Each trial ``b`` keeps its own networks (table ``t`` of trial ``b`` is network ``g = b * T + t`` of
one :class:`~deepcq.neural.stacked.Stacked`: ``T`` = the agents for independent and JSQ, one joint
network for JSAQ), their targets, its replay rings (one per network, the trial's ``buffer_size``
split over them), its random stream (:mod:`deepcq.streams`) and its records.  Acting reads the
networks' current weights in the compiled loop (:func:`deepcq.neural.kernels.base_segments`), so
there is no value cache to refresh, whatever the size of the joint state space; the training step
is one batched forward and backward pass and one fused Adam step of every network.
"""

from __future__ import annotations

import numpy as np
import torch

from deepcq.envs.game import Game
from deepcq.neural import kernels
from deepcq.neural.config import MLPConfig
from deepcq.neural.learner import TargetSync
from deepcq.neural.nets import compiled_features, make_mlp
from deepcq.neural.stacked import Stacked
from deepcq.neural.trial_batch import GO, TrialBatch, clip_per_trial, select_networks, td_loss
from deepcq.streams import seeded

#: the baselines' ``mode`` in the compiled loop
MODES = {"independent": 0, "jsq": 1, "jsaq": 2}


class BatchedDQN(TrialBatch):
    """Independent (``mode`` 0), JSQ (1) or JSAQ (2) DQN for the trials ``seeds``, trained together.

    A trial's networks start as :func:`~deepcq.neural.nets.make_mlp` makes them after
    ``torch.manual_seed(seed)``, one per table in table order."""

    PER_TRIAL = ("ep", "pos", "active", "ret", "rng", "status", "trial_ids")
    PER_NETWORK = ("rep", "rep_n", "batch", "valid")

    def __init__(self, game: Game, mode: int, cfg: MLPConfig, gamma: float, epsilon: float, seeds: list[int], device):
        self.game, self.mode, self.cfg, self.gamma, self.epsilon, self.device = game, mode, cfg, gamma, epsilon, device
        B, n, S = len(seeds), game.n_agents, game.n_states
        T = 1 if mode == 2 else n
        self.B, self.n, self.S, self.T, self.G = B, n, S, T, B * T
        self.blocks = 1 if mode == 0 else n  # input blocks: the agent's own local state, or every agent's
        self.onehot = cfg.features == "onehot"
        self.own_np, _ = compiled_features(game, cfg.features)
        F = S if self.onehot else self.own_np.shape[2]
        if not self.onehot:
            self.own_t = torch.as_tensor(self.own_np, device=device)
        n_out = 4**n if mode == 2 else 4
        self.net = Stacked(self.G, [self.blocks * F, *cfg.hidden, n_out], cfg.activation, device)
        for b, seed in enumerate(seeds):
            torch.manual_seed(seed)
            for t in range(T):
                self.net.load(b * T + t, make_mlp(self.blocks * F, n_out, cfg).state_dict())
        self.tgt = Stacked(self.G, self.net.sizes, cfg.activation, device, requires_grad=False)
        with torch.no_grad():
            self.tgt.flat.copy_(self.net.flat)
        self.opt = torch.optim.Adam(self.net.params, lr=cfg.lr, fused=True)
        self.sync = TargetSync(cfg, [self.net.flat], [self.tgt.flat])
        cols = 2 * self.blocks + 3  # states, action, reward, next states, terminal (kernels._base_record)
        self.rep = np.zeros((self.G, max(cfg.buffer_size // T, cfg.batch_size), cols), np.float32)
        self.rep_n = np.zeros(self.G, np.int64)
        self.batch = np.zeros((self.G, cfg.batch_size, cols), np.float32)
        self.valid = np.zeros(self.G, np.bool_)
        self.ep = np.zeros((B, kernels.EP_SIZE), np.int64)
        self.pos = np.zeros((B, n), np.int64)
        self.active = np.zeros((B, n), np.bool_)
        self.ret = np.zeros((B, n))
        self.rng = seeded(seeds)
        self.status = np.full(B, GO, np.int64)
        self.trial_ids = np.arange(B)
        self.train_steps = 0
        self.cuda = torch.device(device).type == "cuda"
        self._pull()

    def _restored(self) -> None:
        self.sync.online, self.sync.target = [self.net.flat], [self.tgt.flat]
        self._pull()

    def _pull(self) -> None:
        """The weights the compiled loop reads: the trained tensor itself on the CPU, a host copy on a GPU."""
        self.h_w = (self.net.flat.detach().cpu() if self.cuda else self.net.flat.detach()).numpy()

    def act(self, episodes: int, out) -> None:
        g = self.game
        starts = g.starts if len(g.starts) else np.zeros(self.n, np.int64)
        kernels.begin_round(self.ep, self.status, GO)
        kernels.base_segments(g.nbr, g.cell_rc, g.height, g.width, starts, g.goals, g.target, g.random_placement,
                              g.rewards, g.max_steps, self.mode, self.epsilon, episodes, self.cfg.train_every,
                              self.net.act_code, self.onehot, self.own_np, self.h_w, self.net.numba_sizes,
                              self.rep, self.rep_n, self.ep, self.pos, self.active, self.ret, self.rng, self.status,
                              *out[:4])

    def _first(self, net: Stacked, s: torch.Tensor) -> torch.Tensor:
        """First-layer pre-activation at the local states ``s`` ``[G, M, blocks]``."""
        if self.onehot:
            return net.onehot_first([s[..., i] + i * self.S for i in range(self.blocks)])
        if self.mode == 0:
            agent = (torch.arange(self.G, device=self.device) % self.T)[:, None]
            return net.dense_first(self.own_t[agent, s[..., 0]])
        return net.dense_first(torch.cat([self.own_t[i][s[..., i]] for i in range(self.blocks)], dim=-1))

    def train_step(self) -> None:
        cfg, nb, M = self.cfg, self.blocks, self.cfg.batch_size
        kernels.sample_rows(self.rng, self.T, max(cfg.warmup, M), self.rep, self.rep_n, self.batch, self.valid)
        bt = torch.from_numpy(self.batch).to(self.device, non_blocking=True)
        s, a, r = bt[..., :nb].long(), bt[..., nb].long(), bt[..., nb + 1]
        s2, term = bt[..., nb + 2: 2 * nb + 2].long(), bt[..., 2 * nb + 2]
        valid = torch.from_numpy(self.valid).to(self.device).float()
        with torch.no_grad():
            y = r + self.gamma * (1.0 - term) * self.tgt.forward(self._first(self.tgt, s2)).max(dim=2).values
        pred = self.net.forward(self._first(self.net, s)).gather(2, a.unsqueeze(2)).squeeze(2)
        sse = td_loss(cfg, pred - y).sum(1) * valid
        per_trial = sse.view(self.B, self.T).sum(1) / (valid * M).view(self.B, self.T).sum(1).clamp(min=1.0)
        self.opt.zero_grad(set_to_none=True)
        per_trial.sum().backward()
        if cfg.grad_clip > 0:
            clip_per_trial(self.net.grads(), self.B, self.T, cfg.grad_clip)
        self.opt.step()
        self.sync.step()
        self.train_steps += 1
        self._pull()

    @torch.no_grad()
    def drop(self, keep: np.ndarray) -> None:
        """Keep only the trials ``keep`` (a mask over the batch); a trial's results do not depend on its batch."""
        kb, kg = self._keep_rows(keep, self.T)
        select_networks([self.net, self.tgt], self.opt, torch.as_tensor(kg, device=self.device), self.G)
        self.sync.online, self.sync.target = [self.net.flat], [self.tgt.flat]  # select() made new buffers
        self.B, self.G = len(kb), len(kg)
        self._pull()

    @torch.no_grad()
    def tables(self, b: int) -> dict:
        """Trial ``b``'s networks, and their values at every input when there are at most
        ``lazy_cache_above`` of them (``q [T, inputs, outputs]``; JSQ and JSAQ: the joint code of the
        agents' local states in base S, :func:`deepcq.tabular.kernels.joint_code`)."""
        g = range(b * self.T, (b + 1) * self.T)
        tables = {"nets": [self.net.state(i) for i in g]}
        n_codes = self.S ** self.blocks
        if n_codes <= self.cfg.lazy_cache_above:
            codes = torch.arange(n_codes, device=self.device)
            s = torch.stack([(codes // self.S**i) % self.S for i in range(self.blocks)], dim=1)
            values = self.net.forward(self._first(self.net, s.unsqueeze(0).expand(self.G, -1, -1)))
            tables["q"] = values[b * self.T:(b + 1) * self.T].cpu().clone()
        return tables
