"""The pursuit games (docs/behaviour.md 3) as a PettingZoo parallel environment."""

from __future__ import annotations

from deepcq.envs.game import DEFAULT_MAX_STEPS, pursuit_game
from deepcq.envs.grid_env import GridParallelEnv


def parallel_env(pattern: int | None = 0, size: int = 7, n_agents: int | None = None, rewards: dict | None = None,
                 max_steps: int = DEFAULT_MAX_STEPS, render_mode: str | None = None) -> GridParallelEnv:
    """Pursuit pattern ``0..9`` (docs/behaviour.md 3), or ``pattern=None``: ``n_agents`` (default 2) and the
    target at random distinct cells of a ``size x size`` field each episode."""
    game = pursuit_game(pattern, size=size, n_agents=n_agents, rewards=rewards, max_steps=max_steps)
    return GridParallelEnv(game, render_mode=render_mode, notation="cells")
