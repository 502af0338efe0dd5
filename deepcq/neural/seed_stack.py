"""The networks of several trials as one module: the deep methods' seeds trained together.

:class:`SeedStacked` holds ``S`` copies of one TorchRL network (``MultiAgentMLP``, ``QMixer``), each
built with its trial's seed, as parameters stacked ``[S, ...]`` (``TensorDict.from_modules``), and
evaluates copy ``s`` on the ``s``-th block of a seed-major batch: inputs ``[S * B, ...]`` are viewed
as ``[S, B, ...]`` and the network runs under ``torch.vmap`` with each copy's parameters.  A
TorchRL loss built on it (``DQNLoss``, ``QMixerLoss``) then trains every trial's network in one
forward and backward pass, and its target copies, Adam (elementwise) and the env's copies take the
trials whole; what must stay per trial (the loss's mean, the gradient norm) is done per block
(:mod:`deepcq.neural.marl`).
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict
from torch import nn


class SeedStacked(nn.Module):
    """``S`` networks of one structure (``modules``), evaluated block by block on seed-major inputs."""

    def __init__(self, modules: list[nn.Module]):
        super().__init__()
        self.S = len(modules)
        self.params = TensorDict.from_modules(*modules, as_module=True)
        # the structure the parameters are swapped into; not a submodule, so the loss's own parameter
        # swaps (``to_module``) reach ``params`` and never this copy
        object.__setattr__(self, "_base", copy.deepcopy(modules[0]))

    def _call(self, params, *xs):
        with params.to_module(self._base):
            return self._base(*xs)

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        S = self.S
        blocks = [x.reshape(S, x.shape[0] // S, *x.shape[1:]) for x in xs]
        out = torch.vmap(self._call)(self.params, *blocks)
        return out.reshape(-1, *out.shape[2:])

    def state_of(self, s: int) -> dict:
        """Copy ``s`` as the state dict of one network (the layout a trial of one has)."""
        with self.params[s].to_module(self._base):
            return {k: v.detach().cpu().clone() for k, v in self._base.state_dict().items()}


def clip_per_block(grads: list[torch.Tensor], S: int, max_norm: float) -> None:
    """``torch.nn.utils.clip_grad_norm_`` on each block ``s`` (every gradient's ``[s]`` slice) alone:
    its norm is the norm of the slices' norms, each computed on the slice as a trial alone has it, so
    a trial's clipping does not depend on the others of its batch."""
    for s in range(S):
        total = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g[s]) for g in grads]))
        coef = (max_norm / (total + 1e-6)).clamp(max=1.0)
        for g in grads:
            g[s].mul_(coef)
