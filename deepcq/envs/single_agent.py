"""The single-agent version of any game (prelearning, docs/behaviour.md 3-4) as a Gymnasium environment.

It is derived, never written per game: :meth:`Game.single_agent` gives the one-agent game (maze:
agent ``k`` alone with its start and goal; pursuit: one agent and the target at random distinct
cells each episode), and a one-agent :class:`GridParallelEnv` steps it with the same dynamics.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from deepcq.envs.game import Game
from deepcq.envs.grid_env import RENDER_MODES, GridParallelEnv


class SingleAgentEnv(gymnasium.Env):
    """One agent alone in a game: observation = its local state, actions 0 left, 1 down, 2 right, 3 up."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 4}

    def __init__(self, game: Game, render_mode: str | None = None, notation: str = "cells"):
        if game.n_agents != 1:
            raise ValueError(f"game {game.name!r} has {game.n_agents} agents; use single_agent_env(game, k) to take one")
        self.game = game
        self.inner = GridParallelEnv(game, render_mode=render_mode, notation=notation)
        self.render_mode = render_mode
        self.observation_space = self.inner.observation_space("agent_1")
        self.action_space = self.inner.action_space("agent_1")

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.inner.start(self.np_random)
        if self.render_mode == "human":  # as the multi-agent env's reset does
            self.inner.render()
        return np.int64(self.inner.local_states()[0]), self._info()

    def step(self, action):
        obs, rew, term, trunc, _ = self.inner.step({"agent_1": action})
        return obs["agent_1"], rew["agent_1"], term["agent_1"], trunc["agent_1"], self._info()

    def _info(self):
        return self.inner._infos(["agent_1"])["agent_1"]

    def render(self):
        return self.inner.render()


def single_agent_env(game_or_env: Game | GridParallelEnv, k: int = 0, render_mode: str | None = None) -> SingleAgentEnv:
    """Agent ``k`` (0-based) of a multi-agent game or environment, alone."""
    if isinstance(game_or_env, GridParallelEnv):
        game, notation = game_or_env.game, game_or_env.notation
        render_mode = render_mode if render_mode is not None else game_or_env.render_mode
    elif isinstance(game_or_env, Game):
        game, notation = game_or_env, "cells"
    else:
        raise ValueError(f"expected a Game or GridParallelEnv, got {type(game_or_env).__name__}")
    return SingleAgentEnv(game.single_agent(k), render_mode=render_mode, notation=notation)
