"""What the batched learners of the mlp backend share (docs/neural.md, "Batched trials").

:class:`TrialBatch` runs the rounds of a batch, ``train_every`` joint steps of every unfinished
trial then one training step of every network, reports each trial as it finishes and drops
finished trials a quarter of the batch at a time.  :func:`clip_per_trial` and
:func:`select_networks` are the two pieces of optimiser bookkeeping that keep a trial's results
independent of the other trials of its batch; :func:`td_loss` is the per-sample TD loss they both
train on.
"""

from __future__ import annotations

import time
from collections import defaultdict

import numpy as np
import torch

from deepcq.neural import kernels
from deepcq.neural.config import MLPConfig
from deepcq.neural.subnormals import flushing_subnormals
from deepcq.results import TrialResult

GO = 5  # status of a trial that is to run its next segment (after the loops' own statuses)
DROP_SHARE = 4  # finished trials leave the batch once they are a quarter of it (copying the rest costs time)


class TrialBatch:
    """A batch of ``B`` trials of ``n`` agents; subclasses give :meth:`act` (one segment of every
    unfinished trial, writing the episode records ``out``), :meth:`train_step`, :meth:`tables` and
    :meth:`drop`, and keep ``ep`` (episode state, one row per trial), ``trial_ids`` and ``cfg``."""

    B: int
    n: int

    def act(self, episodes: int, out) -> None:
        raise NotImplementedError

    def train_step(self) -> None:
        raise NotImplementedError

    def tables(self, b: int) -> dict:
        raise NotImplementedError

    def drop(self, keep: np.ndarray) -> None:
        raise NotImplementedError

    #: names of the arrays with one row per trial, and with one row per network, that :meth:`drop` shrinks
    PER_TRIAL: tuple[str, ...] = ()
    PER_NETWORK: tuple[str, ...] = ()

    def _keep_rows(self, keep: np.ndarray, per_trial: int) -> tuple[np.ndarray, np.ndarray]:
        """Shrink the per-trial and per-network arrays to the trials ``keep`` (a mask; ``per_trial``
        networks each); returns the kept trials' and networks' indices."""
        kb = np.flatnonzero(keep)
        kg = (kb[:, None] * per_trial + np.arange(per_trial)).ravel()
        for name in self.PER_TRIAL:
            setattr(self, name, getattr(self, name)[kb])
        for name in self.PER_NETWORK:
            setattr(self, name, getattr(self, name)[kg])
        return kb, kg

    def train(self, episodes: int, progress=None):
        """Run every trial for ``episodes`` episodes; yields ``(b, TrialResult)`` as each trial finishes
        (its ``wall_s``: the batch's wall time since the previous trial finished, so that the trials of
        a batch add up to its wall time)."""
        B, n = self.B, self.n
        out = (np.zeros((B, episodes), np.int64), np.zeros((B, episodes), np.bool_), np.zeros((B, episodes), np.int64),
               np.zeros((B, episodes, n)), np.zeros((B, episodes, n), np.int64))
        self.ep[:, kernels.EP_INDEX] = 0
        reported = 0
        finished = np.zeros(B, np.bool_)  # reported, still in the batch
        t_last = time.perf_counter()
        while True:
            with flushing_subnormals():  # per round: the caller's code between yields runs unflushed
                self.act(episodes, out)
                for _ in range(self.cfg.updates_per_train):
                    self.train_step()
            idx = self.ep[:, kernels.EP_INDEX]
            if progress is not None and idx.sum() > reported:
                progress(int(idx.sum() - reported))
            reported = int(idx.sum())
            done = idx >= episodes
            for b in np.flatnonzero(done & ~finished):
                now = time.perf_counter()
                yield int(self.trial_ids[b]), TrialResult(*(o[b].copy() for o in out), tables=self.tables(b),
                                                          wall_s=now - t_last)
                t_last = now
            if done.all():  # the learner keeps the last trials' state (for inspection)
                return
            finished |= done & ~finished
            if finished.sum() >= max(1, self.B // DROP_SHARE):  # a quarter of the batch: stop computing them
                out = tuple(o[~finished] for o in out)
                reported -= int(idx[finished].sum())
                self.drop(~finished)
                finished = np.zeros(self.B, np.bool_)


@torch.no_grad()
def clip_per_trial(grads: list[torch.Tensor], B: int, per_trial: int, max_norm: float) -> None:
    """Scale each trial's dense gradients (networks ``b * per_trial ..``, the first dimension of every
    tensor of ``grads``) to norm at most ``max_norm``: ``clip_grad_norm_``'s rule, per trial."""
    G = B * per_trial
    # squared norms as per-network dot products (one gemm per network: the same arithmetic whatever
    # the number of networks, where a row reduction's vectorisation depends on the tensor's shape)
    flat = [g.view(G, 1, -1) for g in grads]
    sq = sum(torch.bmm(v, v.transpose(1, 2)).view(G) for v in flat).view(B, per_trial)
    norm = sum(sq.unbind(1)).sqrt()
    scale = (max_norm / (norm + 1e-6)).clamp(max=1.0).repeat_interleave(per_trial)
    torch._foreach_mul_(grads, [scale.view(-1, *(1,) * (g.dim() - 1)) for g in grads])


@torch.no_grad()
def select_networks(nets: list, opt: torch.optim.Optimizer, keep: torch.Tensor, G: int) -> None:
    """Keep only the networks ``keep`` (indices) of every :class:`~deepcq.neural.stacked.Stacked` of
    ``nets`` (None entries skipped), and the optimiser ``opt``'s parameters and state with them."""
    moved = {}
    for net in nets:
        if net is not None:
            moved.update(net.select(keep))
    for group in opt.param_groups:
        group["params"] = [moved[p] for p in group["params"]]
    opt.state = defaultdict(dict, {moved[p]: {k: (v[keep] if v.dim() and v.shape[0] == G else v)
                                              for k, v in st.items()} for p, st in opt.state.items()})


def td_loss(cfg: MLPConfig, err: torch.Tensor) -> torch.Tensor:
    """Per-sample loss of TD errors ``err``: squared, or Huber (``smooth_l1`` with beta 1)."""
    if cfg.loss == "huber":
        a = err.abs()
        return torch.where(a < 1.0, 0.5 * err * err, a - 0.5)
    return err * err
