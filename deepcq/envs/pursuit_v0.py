"""The pursuit games (docs/behaviour.md 3) as PettingZoo environments: ``parallel_env()``, and ``env()``
(AEC, the agents acting in turn) as PettingZoo's game modules have them."""

from __future__ import annotations

from pettingzoo import AECEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from deepcq.envs.game import pursuit_game
from deepcq.envs.grid_env import GridParallelEnv, aec_env, episode_cap


def parallel_env(pattern: int | None = 0, size: int = 7, n_agents: int | None = None, rewards: dict | None = None,
                 max_steps: int | None = None, render_mode: str | None = None, obs_type: str = "index",
                 max_cycles: int | None = None) -> GridParallelEnv:
    """Pursuit pattern ``0..9`` (docs/behaviour.md 3), or ``pattern=None``: ``n_agents`` (default 2) and the
    target at random distinct cells of a ``size x size`` field each episode.

    ``max_steps`` (or PettingZoo's ``max_cycles``) truncates episodes, default 10,000 joint steps;
    ``obs_type``: ``"index"`` (``Discrete``) or ``"one_hot"`` (``Box``)."""
    game = pursuit_game(pattern, size=size, n_agents=n_agents, rewards=rewards,
                        max_steps=episode_cap(max_steps, max_cycles))
    return GridParallelEnv(game, render_mode=render_mode, notation="cells", obs_type=obs_type)


def env(*args, **kwargs) -> AECEnv:
    """The pursuit game as an AEC environment (:func:`parallel_env`'s arguments)."""
    return aec_env(parallel_env(*args, **kwargs))


def raw_env(*args, **kwargs) -> AECEnv:
    """:func:`env` without PettingZoo's ``OrderEnforcingWrapper``."""
    return parallel_to_aec_wrapper(parallel_env(*args, **kwargs))
