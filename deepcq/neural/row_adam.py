"""``torch.optim.SparseAdam``'s update on the rows a step touched, without sparse tensors.

The per-pair offsets get a gradient on a few rows per training step. SparseAdam builds and coalesces
sparse tensors for that, which at one trial a batch was a fifth of a training step. This class applies
the same elementwise operations, in the same order, to the same rows (``index_select`` and
``index_add_`` of unique rows), so every bit matches SparseAdam's (``tests/test_neural.py -k row_adam``).
"""

from __future__ import annotations

import math

import torch


class RowAdam:
    """Adam on the rows of one dense tensor (SparseAdam's rule and defaults)."""

    def __init__(self, param: torch.Tensor, lr: float, betas=(0.9, 0.999), eps: float = 1e-8):
        self.param, self.lr, self.betas, self.eps = param, lr, betas, eps
        self.exp_avg = torch.zeros_like(param, requires_grad=False)
        self.exp_avg_sq = torch.zeros_like(param, requires_grad=False)
        self.steps = 0

    @torch.no_grad()
    def step(self, rows: torch.Tensor, grad: torch.Tensor) -> None:
        """One update from ``grad[i]``, the gradient of row ``rows[i]`` (unique rows)."""
        if grad.numel() == 0:
            return
        self.steps += 1
        beta1, beta2 = self.betas
        old_m = self.exp_avg.index_select(0, rows)
        update_m = grad.sub(old_m).mul_(1 - beta1)
        self.exp_avg.index_add_(0, rows, update_m)
        old_v = self.exp_avg_sq.index_select(0, rows)
        update_v = grad.pow(2).sub_(old_v).mul_(1 - beta2)
        self.exp_avg_sq.index_add_(0, rows, update_v)
        numer = update_m.add_(old_m)
        update_v.add_(old_v)
        denom = update_v.sqrt_().add_(self.eps)
        step_size = self.lr * math.sqrt(1 - beta2 ** self.steps) / (1 - beta1 ** self.steps)
        self.param.data.index_add_(0, rows, -step_size * numer.div_(denom))

    def map_state(self, fn) -> None:
        """Replace the moments by ``fn`` of them (the per-pair tables grew or lost trials)."""
        self.exp_avg, self.exp_avg_sq = fn(self.exp_avg), fn(self.exp_avg_sq)
