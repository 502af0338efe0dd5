"""Networks of the mlp backend: state features and torchrl's MLP for ``Q_k`` (the batched learner
stacks them, :mod:`deepcq.neural.stacked`)."""

from __future__ import annotations

import operator

import numpy as np
import torch
from torch import nn
from torchrl.modules import MLP

from deepcq.envs.game import Game

#: the torch module of each ``activation`` setting (the mlp backend's networks and the deep methods')
ACTIVATION_CLASSES = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


#: up to this many states the identity matrix is kept and rows are gathered from it (one indexing op
#: instead of one_hot + a float conversion); above it, rows are built on indexing
EYE_MAX_STATES = 2048


class OneHot:
    """One-hot features: ``OneHot(S)[idx] == torch.eye(S)[idx]``, memory linear in the states for
    large ``S`` (no ``S x S`` matrix above :data:`EYE_MAX_STATES`).  With ``n_agents``, ``[k]`` gives
    agent k's table, shaped like ``eye.expand(n, S, S)`` (every agent shares one table)."""

    def __init__(self, n_states: int, device="cpu", n_agents: int | None = None):
        self.n_states, self.device, self.n_agents = n_states, torch.device(device), n_agents
        self.shape = (n_states, n_states) if n_agents is None else (n_agents, n_states, n_states)
        self.eye = torch.eye(n_states, device=self.device) if n_states <= EYE_MAX_STATES else None
        self.table = None if n_agents is None else OneHot(n_states, device)

    def __getitem__(self, idx):
        if self.n_agents is not None and isinstance(idx, tuple):  # [agents, states]: the shared table's rows
            return self.table[idx[1]]
        if self.n_agents is not None:
            if not -self.n_agents <= operator.index(idx) < self.n_agents:
                raise IndexError(f"agent index {idx!r} out of range for {self.n_agents} agents")
            return self.table
        idx = torch.as_tensor(idx, device=self.device)
        if self.eye is not None:
            return self.eye[idx]
        return nn.functional.one_hot(idx.long(), self.n_states).to(torch.float32)


def features(game: Game, kind: str, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """``own [n_agents, n_states, F]``: agent k's features of its own local state; ``other [n_states, F2]``:
    features of another agent's local state (the ``s_l`` of a pair, whoever's it is).

    onehot: the local state index (:class:`OneHot`: rows made on indexing, no ``S x S`` matrix).  coords (mazes): normalised row/col of the agent's cell and of its
    goal (own) or of the cell (other).  coords (pursuit): the local state *is* the offset to the target,
    so both are the normalised offset (row, col) in [-1, 1]; absolute positions are not in the state.
    """
    n, S = game.n_agents, game.n_states
    if kind == "onehot":
        return OneHot(S, device, n), OneHot(S, device)
    h, w = max(game.height - 1, 1), max(game.width - 1, 1)
    if game.kind == "maze":
        rc = torch.as_tensor(game.cell_rc, dtype=torch.float32) / torch.tensor([h, w], dtype=torch.float32)
        goal = rc[torch.as_tensor(game.goals)]  # [n, 2]
        own = torch.cat([rc.expand(n, S, 2), goal[:, None, :].expand(n, S, 2)], dim=2)
        return own.contiguous().to(device), rc.to(device)
    side = 2 * game.width - 1
    idx = torch.arange(S)
    off = torch.stack([idx // side - (game.height - 1), idx % side - (game.width - 1)], dim=1).float()
    off = off / torch.tensor([h, w], dtype=torch.float32)
    return off.expand(n, S, 2).contiguous().to(device), off.to(device)


def compiled_features(game: Game, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`features` as the compiled loops take them (float32 arrays): one-hot inputs need none
    (their first layer is a row gather), so they are empty ``[n, S, 0]`` and ``[S, 0]``."""
    n, S = game.n_agents, game.n_states
    if kind == "onehot":
        return np.zeros((n, S, 0), np.float32), np.zeros((S, 0), np.float32)
    own, other = features(game, kind)
    return np.ascontiguousarray(own.numpy(), np.float32), np.ascontiguousarray(other.numpy(), np.float32)


STATE_BLOCK = 1024  # states per forward pass when a network is evaluated at every local state


def at_all_states(net: nn.Module, feats, n_states: int, device) -> torch.Tensor:
    """``net`` at every local state, its inputs ``feats[states]`` in blocks of :data:`STATE_BLOCK`
    states (one-hot inputs of all states at once would be an ``S x S`` matrix)."""
    return torch.cat([net(feats[torch.arange(i, min(i + STATE_BLOCK, n_states), device=device)])
                      for i in range(0, n_states, STATE_BLOCK)])


def make_mlp(in_features: int, out_features: int, cfg, device="cpu") -> MLP:
    """torchrl's MLP; with ``zero_head`` its last layer is 0 so every Q-value starts at 0."""
    net = MLP(in_features=in_features, out_features=out_features, num_cells=list(cfg.hidden),
              activation_class=ACTIVATION_CLASSES[cfg.activation], device=device)
    if cfg.zero_head:
        last = [m for m in net.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            last.weight.zero_()
            last.bias.zero_()
    return net


def linears(net: nn.Module) -> list[nn.Linear]:
    return [m for m in net.modules() if isinstance(m, nn.Linear)]
