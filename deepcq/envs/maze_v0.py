"""The maze games (docs/behaviour.md 2 and 7) as a PettingZoo parallel environment."""

from __future__ import annotations

from pathlib import Path

from deepcq.envs.game import DEFAULT_MAX_STEPS, maze_game
from deepcq.envs.grid_env import GridParallelEnv
from deepcq.envs.layout import Layout, load_layout


def parallel_env(layout: str | Path | Layout = "tunnel_to_goal", rewards: dict | None = None,
                 max_steps: int = DEFAULT_MAX_STEPS, render_mode: str | None = None) -> GridParallelEnv:
    """A maze: a built-in name (``tunnel_to_goal``, ``isr``, ``cit``, ``cmu``, ``tunnel_to_goal3``),
    a layout file path, a drawing given as a string, or a parsed :class:`Layout`."""
    if not isinstance(layout, Layout):
        layout = load_layout(layout)
    game = maze_game(layout, rewards=rewards, max_steps=max_steps)
    return GridParallelEnv(game, render_mode=render_mode, notation=layout.notation)
