"""The maze games (docs/behaviour.md 2 and 7) as PettingZoo environments: ``parallel_env()``, and ``env()``
(AEC, the agents acting in turn) as PettingZoo's game modules have them."""

from __future__ import annotations

from pathlib import Path

from pettingzoo import AECEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from deepcq.envs.game import maze_game
from deepcq.envs.grid_env import GridParallelEnv, aec_env, episode_cap
from deepcq.envs.layout import Layout, load_layout


def parallel_env(layout: str | Path | Layout = "tunnel_to_goal", rewards: dict | None = None,
                 max_steps: int | None = None, render_mode: str | None = None, obs_type: str = "index",
                 max_cycles: int | None = None) -> GridParallelEnv:
    """A maze: a built-in name (``tunnel_to_goal``, ``isr``, ``cit``, ``cmu``, ``tunnel_to_goal3``),
    a layout file path, a drawing given as a string, or a parsed :class:`Layout`.

    ``max_steps`` (or PettingZoo's ``max_cycles``) truncates episodes, default 10,000 joint steps;
    ``obs_type``: ``"index"`` (``Discrete``) or ``"one_hot"`` (``Box``)."""
    if not isinstance(layout, Layout):
        layout = load_layout(layout)
    game = maze_game(layout, rewards=rewards, max_steps=episode_cap(max_steps, max_cycles))
    return GridParallelEnv(game, render_mode=render_mode, notation=layout.notation, obs_type=obs_type)


def env(*args, **kwargs) -> AECEnv:
    """The maze as an AEC environment (:func:`parallel_env`'s arguments)."""
    return aec_env(parallel_env(*args, **kwargs))


def raw_env(*args, **kwargs) -> AECEnv:
    """:func:`env` without PettingZoo's ``OrderEnforcingWrapper``."""
    return parallel_to_aec_wrapper(parallel_env(*args, **kwargs))
