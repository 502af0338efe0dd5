"""``Q_k`` regressed on a Q table: neural prelearning without DQN, for grids where DQN on
epsilon-0.8 random walks is too expensive (``prelearn_mode: fit``, docs/neural.md)."""

from __future__ import annotations

import numpy as np
import torch

from deepcq.envs.game import Game
from deepcq.neural.nets import at_all_states, features, make_mlp

FIT_BATCH = 512  # states per regression step
CHECK_EVERY = 500  # regression steps between checks of the greedy agreement


def fit_q_nets(game: Game, q: np.ndarray, cfg, steps: int, device="cpu") -> tuple[list[dict], float]:
    """One ``Q_k`` network per agent regressed (MSE, Adam at ``cfg.fit_lr``) on ``q[k]`` over all local
    states, for at most ``steps`` steps and until its greedy action is a greedy action of the table at
    every state (values one apart must be fitted to better than 0.5: the number of steps that takes
    grows with the states); returns the state dicts and the share of states where they agree.  Uses
    the torch generator as seeded by the caller."""
    own, _ = features(game, cfg.features, device)
    S = game.n_states
    nets, agree = [], []
    for k in range(game.n_agents):
        net = make_mlp(own.shape[2], 4, cfg, device)
        target = torch.as_tensor(q[k], dtype=torch.float32, device=device)
        opt = torch.optim.Adam(net.parameters(), lr=cfg.fit_lr, fused=True)
        share = _agreement(net, own[k], target)
        for step in range(1, steps + 1):
            idx = torch.randint(S, (min(FIT_BATCH, S),), device=device)
            loss = torch.nn.functional.mse_loss(net(own[k][idx]), target[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if step % CHECK_EVERY == 0 or step == steps:
                share = _agreement(net, own[k], target)
                if share == 1.0:
                    break
        agree.append(share)
        nets.append({n: v.detach().cpu().clone() for n, v in net.state_dict().items()})
    return nets, float(np.mean(agree))


@torch.no_grad()
def _agreement(net, own_k, target: torch.Tensor) -> float:
    """Share of states where ``net``'s greedy action is a greedy action of ``target``."""
    out = at_all_states(net, own_k, target.shape[0], target.device)
    best = target.max(dim=1, keepdim=True).values
    return float((target.gather(1, out.argmax(dim=1, keepdim=True)) == best).float().mean())


def model_transitions(game: Game, er: np.ndarray, er_n: np.ndarray) -> list[torch.Tensor]:
    """Each agent's single-agent transitions ``agent, s, a, r, s2, terminal`` read off a maze and the
    prelearned expected rewards: one per state-action seen in prelearning (``er_n > 0``), the move from
    the maze's neighbour table.  They stand in for DQN's prelearning replay as wU's kept share.
    Pursuit states are relative to the target, so their successor is not a function of the state: none."""
    if game.kind != "maze":
        return []
    out = []
    for k in range(game.n_agents):
        s, a = np.nonzero(er_n[k] > 0)
        s2 = game.nbr[s, a]
        term = (s2 == game.goals[k]).astype(float)
        rows = np.stack([np.full(len(s), k), s, a, er[k, s, a], s2, term], axis=1).astype(np.float64)
        out.append(torch.from_numpy(rows))
    return out
