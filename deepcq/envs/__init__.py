"""Games and their environments: layouts, the one dynamics, PettingZoo and Gymnasium views.

Importing this package registers ``deepcq/Maze-v0`` and ``deepcq/Pursuit-v0`` with PettingZoo's
registry (``pettingzoo.make("parallel", "deepcq/Maze-v0", layout="isr")``).
"""

from __future__ import annotations

import pettingzoo

from deepcq.envs.game import DEFAULT_REWARDS, PURSUIT_PATTERNS, THESIS_PURSUIT_IDS, Game, maze_game, pursuit_game
from deepcq.envs.grid_env import GridParallelEnv, agent_names
from deepcq.envs.layout import BUILTIN_LAYOUTS, Layout, LayoutError, load_layout, parse_layout
from deepcq.envs.single_agent import SingleAgentEnv, single_agent_env

__all__ = [
    "BUILTIN_LAYOUTS", "DEFAULT_REWARDS", "PURSUIT_PATTERNS", "THESIS_PURSUIT_IDS", "Game", "GridParallelEnv",
    "Layout", "LayoutError", "SingleAgentEnv", "agent_names", "load_layout", "maze_game", "parse_layout",
    "pursuit_game", "single_agent_env",
]

_REGISTERED = {"deepcq/Maze-v0": "deepcq.envs.maze_v0:parallel_env", "deepcq/Pursuit-v0": "deepcq.envs.pursuit_v0:parallel_env"}
for _id, _entry in _REGISTERED.items():
    if _id not in pettingzoo.parallel_registry:
        pettingzoo.register("parallel", _id, entry_point=_entry)
