"""The neural (``mlp``) backend: the nine methods with torchrl MLPs, replay and target networks.

Public API for the runner: :class:`MLPConfig` and :func:`run_trial`.  See docs/neural.md.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from deepcq.envs.game import Game
from deepcq.methods import Method
from deepcq.neural.config import MLPConfig
from deepcq.params import Params
from deepcq.tabular.learner import Prelearned, TrialResult, prelearn

__all__ = ["MLPConfig", "run_trial", "build_cq"]


def build_cq(game: Game, method: Method, params: Params, seed: int, config: MLPConfig, pre: Prelearned | None = None):
    """Seed, prelearn ``Q_k`` (DQN, epsilon of ``params.prelearn``) and return the CQ learner and the
    prelearning steps per episode."""
    from deepcq.neural import kernels
    from deepcq.neural.learner import NeuralCQ, prelearn_nets, setup_torch
    from deepcq.neural.nets import features

    device = setup_torch(config, seed)
    kernels.seed_rng(seed)
    if pre is None:
        pre = prelearn(game, params.prelearn, seed)  # the expected-reward tables (discrete)
    own, _ = features(game, config.features, device)
    episodes = params.prelearn.episodes if config.prelearn_episodes is None else config.prelearn_episodes
    nets, steps = prelearn_nets(game, params, config, device, own, episodes)
    return NeuralCQ(game, method, params, config, pre, nets, seed, device), steps


def run_trial(game: Game, method: Method, params: Params, seed: int, config: MLPConfig | None = None,
              pre: Prelearned | None = None, episodes: int | None = None, progress=None) -> TrialResult:
    """One trial of any method with the mlp backend (BEHAVIOUR.md 4-5 with networks)."""
    from deepcq.neural import kernels
    from deepcq.neural.learner import DQN, setup_torch
    from deepcq.neural.nets import features

    config = MLPConfig() if config is None else config
    episodes = params.budget(method.family) if episodes is None else episodes
    t0 = time.perf_counter()
    if method.prelearns:
        learner, steps = build_cq(game, method, params, seed, config, pre)
        result = learner.train(episodes, progress=progress)
        result.tables["prelearn_steps"] = torch.from_numpy(np.ascontiguousarray(steps))
        result.wall_s = time.perf_counter() - t0
        return result
    device = setup_torch(config, seed)
    kernels.seed_rng(seed)
    own, _ = features(game, config.features, device)
    mode = {"independent": 0, "jsq": 1, "jsaq": 2}[method.family]
    dqn = DQN(game, mode, config, params.gamma, params.epsilon, device, own)
    out = dqn.run(episodes, progress=progress)
    n = game.n_agents
    tables = {"nets": [{k: v.detach().cpu().clone() for k, v in m.state_dict().items()} for m in dqn.nets]}
    if not dqn.lazy:
        tables["q"] = torch.from_numpy(dqn.q.copy())
    return TrialResult(*out[:4], np.zeros((episodes, n), np.int64), tables=tables, wall_s=time.perf_counter() - t0)
