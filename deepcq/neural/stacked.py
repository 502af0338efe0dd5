"""Many MLPs of one shape as one tensor: the networks of every agent of every trial of a batch.

``Stacked(G, sizes)`` holds ``G`` MLPs ``sizes[0] -> ... -> sizes[-1]`` in one flat parameter
``[G, P]``; layer ``l``'s weight ``[G, in, out]`` (row ``i`` of input ``i`` contiguous, so a one-hot
input is a row gather) and bias ``[G, out]`` are views into it.  One ``baddbmm`` per layer
evaluates every network on its own minibatch, one fused Adam step updates them all, one row of
norms clips their gradients, one copy syncs their targets; and the compiled acting loop reads a
network's row of the same memory (:func:`deepcq.neural.kernels.mlp_value`).  They load from and save
to torchrl ``MLP`` state dicts, so checkpoints keep the layout of :func:`deepcq.neural.nets.make_mlp`.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from deepcq.neural import kernels
from deepcq.neural.nets import linears, make_mlp

ACTIVATIONS = {"relu": (torch.relu, kernels.RELU), "tanh": (torch.tanh, kernels.TANH),
               "elu": (nn.functional.elu, kernels.ELU)}


class Stacked:
    """``G`` MLPs with layer sizes ``sizes`` in one flat buffer ``flat``, layer-major: for each layer
    its weights ``[G, in, out]`` then its biases ``[G, out]``, each block contiguous."""

    def __init__(self, G: int, sizes: list[int], activation: str, device, requires_grad: bool = True):
        self.G, self.sizes, self.activation = G, [int(x) for x in sizes], activation
        self.act, self.act_code = ACTIVATIONS[activation]
        self.spans = []  # (weight offset, bias offset, in, out) per layer
        off = 0
        for n_in, n_out in zip(self.sizes[:-1], self.sizes[1:]):
            self.spans.append((off, off + G * n_in * n_out, n_in, n_out))
            off += G * (n_in * n_out + n_out)
        self.flat = torch.zeros(off, device=device)
        #: layer sizes for :func:`deepcq.neural.kernels.mlp_value`, ``[G, in, h1, ..., out]`` (made once, not per call)
        self.numba_sizes = np.asarray([G, *self.sizes], np.int64)
        # the trained tensors: one leaf per weight and bias block, each a contiguous view of ``flat``
        # (the compiled loops read ``flat``)
        self.params = [t.requires_grad_(requires_grad) for i in range(len(self.spans)) for t in self._views(i, self.flat)]

    def _views(self, i: int, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        w0, b0, n_in, n_out = self.spans[i]
        G = self.G
        return flat[w0:b0].view(G, n_in, n_out), flat[b0:b0 + G * n_out].view(G, n_out)

    def layer(self, i: int, flat: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Weight ``[G, in, out]`` and bias ``[G, out]`` of layer ``i``: the trained leaves, or views of ``flat``."""
        if flat is None:
            return self.params[2 * i], self.params[2 * i + 1]
        return self._views(i, flat)

    def forward(self, first: torch.Tensor, flat: torch.Tensor | None = None) -> torch.Tensor:
        """Layers 2.. on the first layer's pre-activation ``first`` ``[G, M, h1]``."""
        h = first
        for i in range(1, len(self.spans)):
            w, b = self.layer(i, flat)
            h = torch.baddbmm(b.unsqueeze(1), self.act(h), w)
        return h

    def onehot_first(self, rows: list[torch.Tensor], flat: torch.Tensor | None = None) -> torch.Tensor:
        """First-layer pre-activation of one-hot inputs: the sum of the weight rows ``rows[j]`` ``[G, M]``
        (each a one-hot block's hot input, already offset to its block) plus the bias."""
        w, b = self.layer(0, flat)
        G, n_in, width = w.shape
        M = rows[0].shape[1]
        base = torch.arange(G, device=w.device).unsqueeze(1) * n_in
        # one gather for every block: its backward is one index_add into one zeroed [G * in, width]
        # buffer (one per block cost a zero fill of the whole first layer each)
        idx = (base + torch.cat(rows, dim=1)).view(-1)
        hot = w.view(G * n_in, width).index_select(0, idx).view(G, len(rows), M, width)
        return b.unsqueeze(1) + (hot.sum(1) if len(rows) > 1 else hot[:, 0])

    def dense_first(self, x: torch.Tensor, flat: torch.Tensor | None = None) -> torch.Tensor:
        w, b = self.layer(0, flat)
        return torch.baddbmm(b.unsqueeze(1), x, w)

    # -- torchrl MLP state dicts ---------------------------------------------------------------
    @torch.no_grad()
    def select(self, keep: torch.Tensor) -> dict:
        """Keep only the networks ``keep`` (indices, in order); returns ``{old leaf: new leaf}`` so an
        optimiser's parameters and state can follow."""
        old = self.params
        flat = torch.cat([t[keep].reshape(-1) for i in range(len(self.spans)) for t in self._views(i, self.flat)])
        requires_grad = old[0].requires_grad
        self.__init__(len(keep), self.sizes, self.activation, flat.device, requires_grad)
        self.flat.copy_(flat)
        return dict(zip(old, self.params))

    def grads(self) -> list[torch.Tensor]:
        return [p.grad for p in self.params]

    @torch.no_grad()
    def load(self, g: int, state: dict, widen_first: int = 0) -> None:
        """Network ``g`` := the torchrl MLP ``state``; with ``widen_first`` extra zero first-layer inputs
        after its own (the augmented trunk built from ``Q_k``)."""
        net = make_mlp(self.sizes[0] - widen_first, self.sizes[-1], _Shape(self.sizes[1:-1], self.activation))
        net.load_state_dict(state)
        for i, lin in enumerate(linears(net)):
            w, b = self.layer(i)
            w[g].zero_()
            w[g, : lin.weight.shape[1]].copy_(lin.weight.T)
            b[g].copy_(lin.bias)

    @torch.no_grad()
    def state(self, g: int) -> dict:
        """Network ``g`` as a torchrl MLP state dict (on the CPU)."""
        net = make_mlp(self.sizes[0], self.sizes[-1], _Shape(self.sizes[1:-1], self.activation))
        for i, lin in enumerate(linears(net)):
            w, b = self.layer(i)
            lin.weight.copy_(w[g].T)
            lin.bias.copy_(b[g])
        return {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}



class _Shape:
    """The two settings :func:`make_mlp` reads, for building a template net."""

    def __init__(self, hidden, activation):
        self.hidden, self.activation, self.zero_head = list(hidden), activation, False
