"""Games and their environments: layouts, the one dynamics, PettingZoo and Gymnasium views.

Importing this package registers ``deepcq/Maze-v0`` and ``deepcq/Pursuit-v0`` in both of PettingZoo's
registries (``pettingzoo.make("parallel", "deepcq/Maze-v0", layout="isr")``, ``pettingzoo.make("aec", ...)``);
PettingZoo's registry has no plugin hook, so the import must come first.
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

#: PettingZoo ids and the modules that make them (``env`` for "aec", ``parallel_env`` for "parallel")
REGISTERED = {"deepcq/Maze-v0": "deepcq.envs.maze_v0", "deepcq/Pursuit-v0": "deepcq.envs.pursuit_v0"}
for _id, _module in REGISTERED.items():
    for _kind, _registry, _entry in (("aec", pettingzoo.aec_registry, "env"),
                                     ("parallel", pettingzoo.parallel_registry, "parallel_env")):
        if _id not in _registry:
            pettingzoo.register(_kind, _id, entry_point=f"{_module}:{_entry}")
