"""The CQ family with networks, many trials at once (docs/neural.md, "Batched trials").

Each trial ``b`` of a batch keeps everything of its own: ``Q_k`` and the augmented trunk ``B_k`` of
every agent (network ``g = b * n + k`` of :class:`~deepcq.neural.stacked.Stacked` tensors), their
target copies, the per-pair offsets, its replay rings, its discrete detector state, its random
stream and its records.  A *round* is ``train_every`` joint steps of every trial in one compiled call
(:func:`deepcq.neural.kernels.cq_segments`) and then one training step of every network: one batched
forward and backward pass, one fused Adam step, one row-wise SparseAdam step of the offsets.  The optimisers
step every round for every trial (before a network has data its gradient is 0 and so is its update),
so a trial's step count is its round count and its results do not depend on the other trials of
its batch.
"""

from __future__ import annotations

import numpy as np
import torch

from deepcq.detector import t_threshold
from deepcq.envs.game import Game
from deepcq.methods import Method
from deepcq.neural import kernels
from deepcq.neural.config import MLPConfig
from deepcq.neural.nets import compiled_features
from deepcq.neural.row_adam import RowAdam
from deepcq.neural.stacked import Stacked
from deepcq.neural.trial_batch import GO, TrialBatch, clip_per_trial, select_networks, td_loss
from deepcq.params import Params
from deepcq.results import Prelearned
from deepcq.streams import seeded
from deepcq.tabular import sparse
from deepcq.tabular.learner import detector_inputs

PAIR_ROWS = 1024  # initial rows of every per-pair table of a trial; doubled (for every trial) when one is full


class BatchedCQ(TrialBatch):
    """The multi-agent phase of a CQ-family method for the trials ``seeds`` (one prelearned
    ``Prelearned`` and ``PrelearnedNets`` per trial, or one shared by all)."""

    PER_TRIAL = ("er", "er_n", "w1_buf", "w1_n", "aug_keys", "aug_rows", "aug_q", "aug_meta", "aug_used",
                 "aug_state_n", "aug_n", "w2_keys", "w2_rows", "w2_buf", "w2_n", "w2_used", "ep", "pos", "active",
                 "prev_s", "ret", "rng", "status", "q", "det_q", "det_mu", "trial_ids")
    PER_NETWORK = ("rep_aug", "rep_aug_n", "rep_own", "rep_own_n", "pre", "pre_n", "batch_aug_i", "batch_aug_f",
                   "batch_own_i", "batch_own_f", "valid_aug", "valid_own")

    def __init__(self, game: Game, method: Method, params: Params, cfg: MLPConfig, pres: list[Prelearned],
                 nets: list, seeds: list[int], device):
        if not method.prelearns:
            raise ValueError(f"{method.name} is not a CQ-family method")
        self.game, self.method, self.params, self.cfg, self.device = game, method, params, cfg, device
        B, n, S = len(seeds), game.n_agents, game.n_states
        G = B * n
        self.B, self.n, self.S, self.G, self.seeds = B, n, S, G, list(seeds)
        pres = pres if len(pres) == B else pres * B
        nets = nets if len(nets) == B else nets * B
        self.wu = method.update_unaugmented
        self.onehot = cfg.features == "onehot"
        self.own_np, self.other_np = compiled_features(game, cfg.features)
        f_own = S if self.onehot else self.own_np.shape[2]
        f_other = S if self.onehot else self.other_np.shape[1]
        if not self.onehot:
            self.own_t = torch.as_tensor(self.own_np, device=device)
            self.other_t = torch.as_tensor(self.other_np, device=device)
        hidden = list(cfg.hidden)
        self.qn = Stacked(G, [f_own, *hidden, 4], cfg.activation, device, requires_grad=self.wu)
        self.trunk = Stacked(G, [f_own + f_other, *hidden, 4], cfg.activation, device)
        self.trunk_tgt = Stacked(G, self.trunk.sizes, cfg.activation, device, requires_grad=False)
        for b in range(B):
            for k in range(n):
                self.qn.load(b * n + k, nets[b].nets[k])
                self.trunk.load(b * n + k, nets[b].nets[k], widen_first=f_other)
        with torch.no_grad():
            self.trunk_tgt.flat.copy_(self.trunk.flat)
        self.q_tgt = None
        if self.wu:
            self.q_tgt = Stacked(G, self.qn.sizes, cfg.activation, device, requires_grad=False)
            with torch.no_grad():
                self.q_tgt.flat.copy_(self.qn.flat)
        self.cap = PAIR_ROWS
        # per-pair offsets [B, cap + 1, 4] (row ``cap`` of each trial: a sink for padded samples, never trained)
        self.offsets = torch.zeros((B * (PAIR_ROWS + 1), 4), device=device, requires_grad=cfg.aug_offset == "learned")
        self.off_tgt = torch.zeros_like(self.offsets, requires_grad=False)
        self.aug_tgt = torch.zeros_like(self.offsets, requires_grad=False)
        groups = [{"params": self.trunk.params, "lr": cfg.lr}]
        if self.wu:
            groups.append({"params": self.qn.params, "lr": cfg.wu_lr})
        self.opt = torch.optim.Adam(groups, fused=True)
        self.sparse_opt = RowAdam(self.offsets, lr=cfg.offset_lr) if cfg.aug_offset == "learned" else None
        # discrete state, stacked over trials (as the tabular CQState)
        W = params.window
        self.er = np.ascontiguousarray(np.stack([p.er for p in pres]), np.float64)
        self.er_n = np.ascontiguousarray(np.stack([p.er_n for p in pres]), np.int64)
        self.w1_buf = np.zeros((B, n, S * 4, W))
        self.w1_n = np.zeros((B, n, S * 4), np.int64)
        keys, rows = sparse.new_map(2 * PAIR_ROWS)
        self.aug_keys, self.aug_rows = np.tile(keys, (B, 1)), np.tile(rows, (B, 1))
        self.aug_q = np.zeros((B, PAIR_ROWS, 4), np.float32)
        self.aug_meta = np.zeros((B, PAIR_ROWS, 5), np.int64)
        self.aug_used = np.zeros((B, 1), np.int64)
        self.aug_state_n = np.zeros((B, n, S), np.int64)
        self.aug_n = np.zeros((B, PAIR_ROWS), np.int64)  # transitions per pair (partner=experienced)
        self.w2_keys, self.w2_rows = np.tile(keys, (B, 1)), np.tile(rows, (B, 1))
        self.w2_buf = np.zeros((B, PAIR_ROWS, W))
        self.w2_n = np.zeros((B, PAIR_ROWS), np.int64)
        self.w2_used = np.zeros((B, 1), np.int64)
        self.ep = np.zeros((B, kernels.EP_SIZE), np.int64)
        self.pos = np.zeros((B, n), np.int64)
        self.active = np.zeros((B, n), np.bool_)
        self.prev_s = np.zeros((B, n), np.int64)
        self.ret = np.zeros((B, n))
        self.rng = seeded(seeds)
        self.trial_ids = np.arange(B)  # the trials still in the batch, as indices into ``seeds``
        self.status = np.full(B, GO, np.int64)
        self.t_crit = t_threshold(params.window, params.p_th)
        # replay rings, one per network: a trial's buffer_size split over its agents
        cap_rep = max(cfg.buffer_size // n, cfg.batch_size)
        self.rep_aug = np.zeros((G, cap_rep, len(kernels.AUG_COLS)), np.float32)
        self.rep_aug_n = np.zeros(G, np.int64)
        self.rep_own = np.zeros((G, cap_rep if self.wu else 1, len(kernels.OWN_COLS)), np.float32)
        self.rep_own_n = np.zeros(G, np.int64)
        self._keep_prelearning(nets, cap_rep)
        M = cfg.batch_size
        self.batch_aug_i = np.zeros((G, M, 6), np.int64)
        self.batch_aug_f = np.zeros((G, M, 2), np.float32)
        self.batch_own_i = np.zeros((G, M, 3), np.int64)
        self.batch_own_f = np.zeros((G, M, 2), np.float32)
        self.valid_aug = np.zeros(G, np.bool_)
        self.valid_own = np.zeros(G, np.bool_)
        self.g_index = torch.arange(G, device=device)
        self.trial_of = torch.arange(G, device=device) // n
        self.train_steps = 0
        self.cuda = torch.device(device).type == "cuda"
        self._views()
        # acting values of Q_k (fixed without wU; refreshed where needed with it) and TD target tables
        self.q = np.zeros((B, n, S, 4), np.float32)
        self._fill_q(self.q)
        # the detector's inputs, Q0 the prelearned networks at every state (self.q before any training)
        self.det_q, self.det_mu, self.det_effect = detector_inputs(params, self.q, self.er)
        self.q_tgt_tab = self._q_at_all_states(self.q_tgt if self.wu else self.qn)

    # -- memory shared with the compiled loops ----------------------------------------------------
    def _views(self) -> None:
        """numpy arrays of the tensors the compiled loops read or write (the same memory on the CPU;
        host copies synced by :meth:`_pull` / :meth:`_push` on a GPU)."""
        host = (lambda t: t.detach().cpu().numpy()) if self.cuda else (lambda t: t.detach().numpy())
        shape = (self.B, self.cap + 1, 4)
        self.h_q = host(self.qn.flat)
        self.h_t, self.h_tt = host(self.trunk.flat), host(self.trunk_tgt.flat)
        self.h_off, self.h_off_tgt, self.h_aug_tgt = (host(x).reshape(shape) for x in
                                                      (self.offsets, self.off_tgt, self.aug_tgt))

    def _pull(self) -> None:
        if self.cuda:
            self._views()

    def _restored(self) -> None:
        self._views()

    def _push(self) -> None:
        if self.cuda:
            with torch.no_grad():
                for t, h in ((self.offsets, self.h_off), (self.off_tgt, self.h_off_tgt), (self.aug_tgt, self.h_aug_tgt)):
                    t.copy_(torch.from_numpy(h.reshape(t.shape)))

    def _keep_prelearning(self, nets, cap_rep: int) -> None:
        """wU: ``Q_k``'s ring starts with its prelearning transitions, and ``wu_prelearned_share`` of each
        of its minibatches comes from a kept copy of them (see docs/neural.md)."""
        n, cfg = self.n, self.cfg
        rows = []
        for b in range(self.B):
            for k in range(n):
                r = nets[b].replay[k] if self.wu and nets[b].replay else None
                rows.append(np.zeros((0, 5), np.float32) if r is None else
                            np.asarray(r.numpy()[:, [1, 2, 3, 4, 5]], np.float32))
        longest = max(1, max(len(r) for r in rows))
        self.pre = np.zeros((self.G, longest, 5), np.float32)
        self.pre_n = np.zeros(self.G, np.int64)
        for g, r in enumerate(rows):
            self.pre[g, : len(r)] = r
            self.pre_n[g] = len(r)
            share = r[: min(len(r), cap_rep)]
            if self.wu:
                self.rep_own[g, : len(share)] = share
                self.rep_own_n[g] = len(share)
        n_pre = int(round(cfg.batch_size * cfg.wu_prelearned_share)) if self.wu and self.pre_n.min() > 0 else 0
        self.n_pre = n_pre

    @torch.no_grad()
    def _q_at_all_states(self, net: Stacked) -> torch.Tensor:
        """``[G, S, 4]``: every network of ``net`` at every local state (torch)."""
        S = self.S
        if self.onehot:
            idx = torch.arange(S, device=self.device).expand(self.G, S)
            first = net.onehot_first([idx])
        else:
            agent = self.g_index % self.n
            first = net.dense_first(self.own_t[agent])
        return net.forward(first)

    def _fill_q(self, out: np.ndarray) -> None:
        """``out[b, k] = Q_k`` of trial ``b`` at every state, by the compiled forward pass (acting values)."""
        for b in range(self.B):
            self._fill_q_trial(b, out[b])

    # -- growing the per-pair tables ------------------------------------------------------------
    @torch.no_grad()
    def grow_pairs(self) -> None:
        B, old = self.B, self.cap
        self.cap = cap = 2 * old
        self.aug_q = np.concatenate([self.aug_q, np.zeros_like(self.aug_q)], axis=1)
        self.aug_meta = np.concatenate([self.aug_meta, np.zeros_like(self.aug_meta)], axis=1)
        self.aug_n = np.concatenate([self.aug_n, np.zeros_like(self.aug_n)], axis=1)
        while 2 * cap > self.aug_keys.shape[1]:
            grown = [sparse.grown(self.aug_keys[b], self.aug_rows[b]) for b in range(B)]
            self.aug_keys = np.stack([g[0] for g in grown])
            self.aug_rows = np.stack([g[1] for g in grown])

        def relayout(t: torch.Tensor) -> torch.Tensor:
            new = torch.zeros((B, cap + 1, 4), dtype=t.dtype, device=t.device)
            new[:, :old] = t.view(B, old + 1, 4)[:, :old]
            return new.view(B * (cap + 1), 4)

        self._map_pair_tables(relayout)

    def _map_pair_tables(self, fn) -> None:
        """Replace every per-pair tensor (offsets, their optimiser state, target offsets and values) by
        ``fn`` of it; the offsets stay the same Parameter object, so the optimiser keeps it."""
        self.offsets.grad = None
        self.offsets.data = fn(self.offsets.data)
        if self.sparse_opt is not None:
            self.sparse_opt.map_state(fn)
        self.off_tgt, self.aug_tgt = fn(self.off_tgt), fn(self.aug_tgt)
        self._views()

    def grow_w2(self) -> None:
        self.w2_buf = np.concatenate([self.w2_buf, np.zeros_like(self.w2_buf)], axis=1)
        self.w2_n = np.concatenate([self.w2_n, np.zeros_like(self.w2_n)], axis=1)
        while 2 * self.w2_buf.shape[1] > self.w2_keys.shape[1]:
            grown = [sparse.grown(self.w2_keys[b], self.w2_rows[b]) for b in range(self.B)]
            self.w2_keys = np.stack([g[0] for g in grown])
            self.w2_rows = np.stack([g[1] for g in grown])

    @torch.no_grad()
    def drop(self, keep: np.ndarray) -> None:
        """Keep only the trials ``keep`` (a mask over the batch): finished trials stop costing compute.
        A trial's results do not depend on its batch, so this changes none of theirs."""
        kb, kg = self._keep_rows(keep, self.n)
        kg_t = torch.as_tensor(kg, device=self.device)
        select_networks([self.qn, self.trunk, self.trunk_tgt, self.q_tgt], self.opt, kg_t, self.G)
        self.q_tgt_tab = self.q_tgt_tab[kg_t]
        kb_t = torch.as_tensor(kb, device=self.device)
        old_b = self.B
        self.B, self.G = len(kb), len(kg)
        self.g_index = torch.arange(self.G, device=self.device)
        self.trial_of = self.g_index // self.n
        self._map_pair_tables(lambda t: t.view(old_b, self.cap + 1, 4)[kb_t].reshape(-1, 4))

    # -- acting ---------------------------------------------------------------------------------
    def act(self, episodes: int, out) -> None:
        """One segment of ``train_every`` joint steps of every unfinished trial."""
        g, m, cfg = self.game, self.method, self.cfg
        starts = g.starts if len(g.starts) else np.zeros(self.n, np.int64)
        kernels.begin_round(self.ep, self.status, GO)
        opened = self.aug_used.sum()
        while True:
            kernels.cq_segments(
                g.nbr, g.cell_rc, g.height, g.width, starts, g.goals, g.target, g.random_placement, g.rewards,
                g.max_steps, m.greedy, m.pessimistic, m.break_deadlock, m.update_unaugmented,
                self.params.epsilon, self.t_crit, episodes, cfg.train_every, self.params.partner_code,
                cfg.tie_tolerance, cfg.offset_td, self.params.gamma, self.det_q, self.det_mu, self.det_effect,
                self.params.detector_radius, self.q, self.er, self.er_n, self.w1_buf, self.w1_n,
                self.aug_keys, self.aug_rows, self.aug_q, self.aug_meta, self.aug_used, self.aug_state_n, self.aug_n,
                self.w2_keys, self.w2_rows, self.w2_buf, self.w2_n, self.w2_used,
                self.ep, self.pos, self.active, self.prev_s, self.ret, self.rng, self.status,
                self.qn.act_code, self.onehot, self.own_np, self.other_np, self.h_q, self.qn.numba_sizes,
                self.h_t, self.h_tt, self.trunk.numba_sizes, self.h_off, self.h_off_tgt, self.h_aug_tgt,
                self.rep_aug, self.rep_aug_n, self.rep_own, self.rep_own_n, *out)
            needs = kernels.segment_needs(self.status)
            if not needs:
                break
            if needs & 1:
                self.grow_pairs()
            if needs & 2:
                self.grow_w2()
            need = self.status
            self.status[(need == kernels.NEED_AUG_ROWS) | (need == kernels.NEED_W2_ROWS)] = GO
        if self.aug_used.sum() != opened or self.cfg.offset_td > 0:  # offset_td writes the offsets while acting
            self._push()

    # -- training -------------------------------------------------------------------------------
    def _t(self, a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(a).to(self.device, non_blocking=True)

    def _first(self, net: Stacked, idx: list[torch.Tensor], flat=None) -> torch.Tensor:
        """First-layer pre-activation at the states ``idx`` (own state, then the other's for a trunk)."""
        if self.onehot:
            return net.onehot_first([idx[0]] + [i + self.S for i in idx[1:]], flat)
        agent = (self.g_index % self.n)[:, None]
        parts = [self.own_t[agent, idx[0]]] + [self.other_t[i] for i in idx[1:]]
        return net.dense_first(torch.cat(parts, dim=-1), flat)

    def _trunk(self, sk, sl, target: bool = False) -> torch.Tensor:
        net = self.trunk_tgt if target else self.trunk
        return net.forward(self._first(net, [sk, sl]), None)

    def _rows(self, rows: torch.Tensor) -> torch.Tensor:
        """Flat offset rows of per-trial pair ``rows`` ``[G, M]``."""
        return self.trial_of[:, None] * (self.cap + 1) + rows

    @torch.no_grad()
    def aug_targets(self, s2, sl2, r, term) -> tuple[torch.Tensor, torch.Tensor]:
        """TD targets of augmented transitions ``[G, M]`` (network ``g``'s rows are agent ``g % n``'s of
        trial ``g // n``) and where they bootstrap from ``Q_aug``: P on, the next pair ``(s'_k, s'_l)``
        open when the transition is replayed, not terminal; otherwise from ``Q_k``'s target."""
        if self.wu and not self.hard:
            own_next = self.q_tgt.forward(self._first(self.q_tgt, [s2]))
        else:
            own_next = torch.gather(self.q_tgt_tab, 1, s2.unsqueeze(2).expand(-1, -1, 4))
        nxt = own_next.max(dim=2).values
        use_aug = torch.zeros_like(s2, dtype=torch.bool)
        if self.method.pessimistic:
            sink = self.cap
            keys = torch.stack([s2, sl2], dim=2).cpu().numpy()
            row2 = np.empty(s2.shape, np.int64)
            kernels.next_rows(self.n, self.aug_keys, self.aug_rows, self.S, keys, (term != 0).cpu().numpy(), sink, row2)
            row2 = self._t(row2)
            flat2 = self._rows(row2)
            if self.hard:
                aug_next = self.aug_tgt[flat2]
            else:
                aug_next = self._trunk(s2, sl2, target=True) + self.off_tgt[flat2]
            use_aug = row2 != sink
            nxt = torch.where(use_aug, aug_next.max(dim=2).values, nxt)
        return r + self.params.gamma * (1.0 - term) * nxt, use_aug

    def draw_minibatches(self) -> None:
        """Every network's minibatch of augmented transitions and, under wU, of ``Q_k``'s own (its
        ``n_pre`` prelearning ones first), into ``batch_*``/``valid_*``, from the trials' streams."""
        cfg, n, M = self.cfg, self.n, self.cfg.batch_size
        kernels.sample(self.rng, n, max(cfg.warmup, M), self.rep_aug, self.rep_aug_n, self.pre, self.pre_n, 0, self.cap,
                       self.batch_aug_i, self.batch_aug_f, self.valid_aug)
        if self.wu:
            kernels.sample(self.rng, n, max(cfg.warmup, M - self.n_pre), self.rep_own, self.rep_own_n, self.pre,
                           self.pre_n, self.n_pre, 0, self.batch_own_i, self.batch_own_f, self.valid_own)

    def train_step(self) -> None:
        cfg, gamma, n, B = self.cfg, self.params.gamma, self.n, self.B
        M = cfg.batch_size
        self.draw_minibatches()
        bi, bf = self._t(self.batch_aug_i), self._t(self.batch_aug_f)
        sk, sl, a, s2, sl2, row = bi.unbind(2)
        r, term = bf.unbind(2)
        valid = self._t(self.valid_aug).float()
        y, _ = self.aug_targets(s2, sl2, r, term)
        flat_rows = self._rows(row)
        off = self.offsets.detach()[flat_rows]
        if self.sparse_opt is not None:
            off.requires_grad_(True)
        q = self._trunk(sk, sl) + off
        err = (q.gather(2, a.unsqueeze(2)).squeeze(2) - y)
        sse = td_loss(cfg, err).sum(1) * valid
        count = valid * M
        if self.wu:
            oi, of = self._t(self.batch_own_i), self._t(self.batch_own_f)
            s, a_own, s2o = oi.unbind(2)
            r_own, term_own = of.unbind(2)
            valid_own = self._t(self.valid_own).float()
            with torch.no_grad():
                if self.hard:
                    nxt_own = torch.gather(self.q_tgt_tab, 1, s2o.unsqueeze(2).expand(-1, -1, 4))
                else:
                    nxt_own = self.q_tgt.forward(self._first(self.q_tgt, [s2o]))
                y_own = r_own + gamma * (1.0 - term_own) * nxt_own.max(dim=2).values
            pred = self.qn.forward(self._first(self.qn, [s])).gather(2, a_own.unsqueeze(2)).squeeze(2)
            sse = sse + td_loss(cfg, pred - y_own).sum(1) * valid_own
            count = count + valid_own * M
        per_trial = sse.view(B, n).sum(1) / count.view(B, n).sum(1).clamp(min=1.0)
        self.opt.zero_grad(set_to_none=True)
        per_trial.sum().backward()
        if cfg.grad_clip > 0:
            self._clip(cfg.grad_clip)
        self.opt.step()
        if self.sparse_opt is not None:
            self.sparse_opt.step(*self._row_grads(flat_rows, off.grad))
        self.train_steps += 1
        self._sync_targets()
        self._pull()

    def _row_grads(self, rows: torch.Tensor, per_sample: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The offsets' gradient as (unique rows, their gradients): each sampled row's sample gradients
        summed in sample order (``index_add_``), so a row's sum does not depend on the other trials' rows
        the way ``coalesce()``'s summation order of duplicates does."""
        unique, inverse = torch.unique(rows.view(-1), sorted=True, return_inverse=True)
        summed = torch.zeros((len(unique), 4), dtype=per_sample.dtype, device=per_sample.device)
        summed.index_add_(0, inverse, per_sample.view(-1, 4))
        return unique, summed

    def _clip(self, max_norm: float) -> None:
        clip_per_trial(self.trunk.grads() + (self.qn.grads() if self.wu else []), self.B, self.n, max_norm)

    @property
    def hard(self) -> bool:
        return self.cfg.target_update == "hard"

    @torch.no_grad()
    def _sync_targets(self) -> None:
        pairs = [(self.trunk_tgt.flat, self.trunk.flat), (self.off_tgt, self.offsets.data)]
        if self.wu:
            pairs.append((self.q_tgt.flat, self.qn.flat))
        if not self.hard:
            torch._foreach_lerp_([t for t, _ in pairs], [o for _, o in pairs], self.cfg.tau)
            return
        if self.train_steps % self.cfg.target_period:
            return
        torch._foreach_copy_([t for t, _ in pairs], [o for _, o in pairs])
        if self.wu:
            self.q_tgt_tab = self._q_at_all_states(self.q_tgt)
        self._pull()
        kernels.tabulate_pairs(self.n, self.h_tt, self.trunk.numba_sizes, 0, self.trunk.act_code, self.onehot,
                               self.own_np, self.other_np, self.S, self.h_off_tgt, self.aug_meta, self.aug_used,
                               self.h_aug_tgt)
        self._push()

    # -- one trial's view (tests, tools, checkpoints) --------------------------------------------
    def aug_row(self, k: int, s_k: int, s_l: int, b: int = 0) -> int:
        return int(kernels.aug_row(self.aug_keys[b], self.aug_rows[b], k, s_k, s_l, self.S))

    def q_k(self, k: int, s_k: int, b: int = 0) -> torch.Tensor:
        """The current ``Q_k(s_k)`` of trial ``b`` (torch forward)."""
        return self._q_at_all_states(self.qn)[b * self.n + k, s_k]

    def q_aug(self, k: int, s_k: int, s_l: int, b: int = 0) -> torch.Tensor | None:
        """The network's ``Q_aug_k(s_k, s_l)`` of trial ``b`` (torch forward), or None when not augmented."""
        row = self.aug_row(k, s_k, s_l, b)
        if row < 0:
            return None
        G = self.G
        sk = torch.full((G, 1), s_k, device=self.device)
        sl = torch.full((G, 1), s_l, device=self.device)
        with torch.no_grad():
            trunk = self._trunk(sk, sl)[b * self.n + k, 0]
        return trunk + self.offsets.detach()[b * (self.cap + 1) + row]

    def open_pair(self, k: int, s_k: int, s_l: int, b: int = 0) -> None:
        """Open ``(s_k, s_l)`` of agent ``k`` of trial ``b`` by hand, as the detector would."""
        if self.aug_row(k, s_k, s_l, b) >= 0:
            return
        if self.aug_used[b, 0] + 1 > self.cap or 2 * (self.aug_used[b, 0] + 1) > self.aug_keys.shape[1]:
            self.grow_pairs()
        g = b * self.n + k
        kernels.q_values(self.h_q, self.qn.numba_sizes, g, self.qn.act_code, self.onehot, self.own_np, k,
                         np.array([s_k]), self.q[b, k, s_k:s_k + 1])
        n = self.n
        kernels.open_pair(k, s_k, s_l, self.q[b], self.aug_keys[b], self.aug_rows[b], self.aug_q[b], self.aug_meta[b],
                          self.aug_used[b], self.aug_state_n[b], self.trunk.act_code, self.onehot, self.own_np,
                          self.other_np, b * n, self.h_t, self.h_tt, self.trunk.numba_sizes, self.h_off[b],
                          self.h_off_tgt[b], self.h_aug_tgt[b])
        self._push()

    def tables(self, b: int) -> dict:
        """Trial ``b``'s learned state: the values at every state and open pair, and the networks."""
        n, used = self.n, int(self.aug_used[b, 0])
        q = np.zeros((1, n, self.S, 4), np.float32)
        q[0] = self.q[b]
        if self.wu:
            self._fill_q_trial(b, q[0])
        aug_q = np.zeros((1, used, 4), np.float32)
        kernels.tabulate_pairs(n, self.h_t, self.trunk.numba_sizes, b, self.trunk.act_code,
                               self.onehot, self.own_np, self.other_np, self.S, self.h_off[b:b + 1],
                               self.aug_meta[b:b + 1], self.aug_used[b:b + 1], aug_q)
        g = range(b * n, (b + 1) * n)
        return {
            "q": torch.from_numpy(q[0]),
            "aug_pairs": torch.from_numpy(self.aug_meta[b, :used].copy()),
            "aug_q": torch.from_numpy(aug_q[0]),
            "er": torch.from_numpy(self.er[b].copy()),
            "er_n": torch.from_numpy(self.er_n[b].copy()),
            "q_nets": [self.qn.state(i) for i in g],
            "aug_nets": [self.trunk.state(i) for i in g],
            "aug_offsets": self.offsets.detach().view(self.B, self.cap + 1, 4)[b, :used].cpu().clone(),
        }

    def _fill_q_trial(self, b: int, out: np.ndarray) -> None:
        """``out[k] = Q_k`` of trial ``b`` at every state (compiled forward pass)."""
        states = np.arange(self.S)
        for k in range(self.n):
            kernels.q_values(self.h_q, self.qn.numba_sizes, b * self.n + k, self.qn.act_code, self.onehot,
                             self.own_np, k, states, out[k])
