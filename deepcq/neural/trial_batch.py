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
from deepcq.neural.learner import TargetSync
from deepcq.neural.row_adam import RowAdam
from deepcq.neural.stacked import Stacked
from deepcq.neural.subnormals import flushing_subnormals
from deepcq.results import RECORD_FIELDS, TrialResult
from deepcq.checkpoint import NO_SLOT, Slot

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

    #: attributes a checkpoint leaves out: what the constructor makes the same from the same settings
    FIXED: tuple[str, ...] = ("game", "method", "params", "cfg", "device", "own_np", "other_np", "own_t", "other_t",
                              "seeds", "onehot", "wu", "cuda", "mode")

    def capture(self) -> dict:
        """Everything training changes, for a checkpoint (references: it is saved at once): arrays,
        tensors, the stacked networks, optimiser and target states and counters; not the host views
        of the tensors (``h_*``), which :meth:`restore` makes anew."""
        out = {}
        for name, v in vars(self).items():
            if name in self.FIXED or name.startswith("h_"):
                continue
            if isinstance(v, np.ndarray):
                out[name] = v
            elif isinstance(v, torch.Tensor):
                out[name] = v.detach()
            elif isinstance(v, Stacked):
                out[name] = ("stacked", v.G, v.flat.detach(), v.params[0].requires_grad)
            elif isinstance(v, torch.optim.Optimizer):
                out[name] = ("optimizer", v.state_dict())
            elif isinstance(v, RowAdam):
                out[name] = ("row_adam", v.exp_avg, v.exp_avg_sq, v.steps)
            elif isinstance(v, TargetSync):
                out[name] = ("sync", v.steps)
            elif v is None or isinstance(v, (bool, int, float, np.integer, np.floating)):
                out[name] = v
        return out

    @torch.no_grad()
    def restore(self, saved: dict) -> None:
        """Continue from :meth:`capture`'s ``saved``, on a batch built with the same settings and seeds."""
        moved, optimizers = {}, []
        for name, v in saved.items():
            kind = v[0] if isinstance(v, tuple) else None
            if kind == "stacked":
                net: Stacked = getattr(self, name)
                old = net.params
                net.__init__(v[1], net.sizes, net.activation, v[2].device, v[3])
                net.flat.copy_(v[2])
                moved.update(zip(old, net.params))
            elif kind == "optimizer":
                optimizers.append((getattr(self, name), v[1]))
            elif kind == "row_adam":
                opt = getattr(self, name)
                opt.exp_avg, opt.exp_avg_sq, opt.steps = v[1].clone(), v[2].clone(), v[3]
            elif kind == "sync":
                getattr(self, name).steps = v[1]
            elif isinstance(v, torch.Tensor):
                current = getattr(self, name)
                if isinstance(current, torch.Tensor) and current.requires_grad:  # a leaf others hold (offsets)
                    current.data = v.clone()
                else:
                    setattr(self, name, v.clone())
            elif isinstance(v, np.ndarray):
                setattr(self, name, v.copy())
            else:
                setattr(self, name, v)
        for opt, state in optimizers:
            for group in opt.param_groups:
                group["params"] = [moved.get(p, p) for p in group["params"]]
            opt.state = defaultdict(dict)
            opt.load_state_dict(state)
        self._restored()

    def _restored(self) -> None:
        """What a subclass rebuilds after :meth:`restore` (views of the restored tensors)."""

    def train(self, episodes: int, progress=None, slot: Slot = NO_SLOT):
        """Run every trial for ``episodes`` episodes; yields ``(b, TrialResult)`` as each trial finishes
        (its ``wall_s``: the batch's wall time since the previous trial finished, so that the trials of
        a batch add up to its wall time).  ``slot``: checkpoints at the start of every round, the state
        of every trial of the batch with its records so far; resumed from ``slot.state`` when it has one
        (:mod:`deepcq.checkpoint`)."""
        B, n = self.B, self.n
        if slot.state is None:
            out = (np.zeros((B, episodes), np.int64), np.zeros((B, episodes), np.bool_),
                   np.zeros((B, episodes), np.int64), np.zeros((B, episodes, n)), np.zeros((B, episodes, n), np.int64))
            self.ep[:, kernels.EP_INDEX] = 0
            reported, spent = 0, 0.0
            finished = np.zeros(B, np.bool_)  # reported, still in the batch
        else:
            self.restore(slot.state["learner"])
            out, reported, finished, spent = (slot.state[k] for k in ("out", "reported", "finished", "spent"))
        t_last = time.perf_counter() - spent
        while True:
            if slot.active:  # a consistent point: the last round done, finished trials reported and dropped
                idx = self.ep[:, kernels.EP_INDEX]
                for b in range(self.B):
                    slot.records(int(self.trial_ids[b]),
                                 lambda: {f: o[b, : idx[b]] for f, o in zip(RECORD_FIELDS, out)})
                slot.boundary(lambda: {"learner": self.capture(), "out": out, "reported": reported,
                                       "finished": finished, "spent": time.perf_counter() - t_last},
                              lambda: {int(self.trial_ids[b]): min(int(idx[b]), episodes) for b in range(self.B)
                                       if not finished[b]}, episodes)
            with slot.atomic(), flushing_subnormals():  # per round: the caller's code between yields runs unflushed
                self.act(episodes, out)
                for _ in range(self.cfg.updates_per_train):
                    self.train_step()
            total, n_done = kernels.episode_counts(self.ep, episodes)
            if progress is not None and total > reported:
                progress(total - reported)
            reported = total
            if n_done == np.count_nonzero(finished):  # no trial finished this round: nothing else changes
                continue
            idx = self.ep[:, kernels.EP_INDEX]
            done = idx >= episodes
            for b in np.flatnonzero(done & ~finished):
                now = time.perf_counter()
                yield int(self.trial_ids[b]), TrialResult(*(o[b].copy() for o in out), tables=self.tables(b),
                                                          wall_s=now - t_last)
                t_last = now
            if done.all():  # the learner keeps the last trials' state (for inspection)
                slot.raise_if_interrupted()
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
