"""One PettingZoo ``ParallelEnv`` for every game: mazes and pursuit differ only in their ``Game`` data.

The environment holds no rules of its own: every step is one call of
:func:`deepcq.envs.dynamics.joint_step` on the game's arrays, so it cannot drift from the solver
or the learners.  It adds only the PettingZoo bookkeeping (agent names, finished agents leaving
``self.agents``, truncation), seeding, rendering, and the observation's form (``obs_type``).

PettingZoo's conventions around it: :func:`aec_env` is the AEC version (``env()`` of the game modules),
``max_cycles`` is accepted for ``max_steps`` (:func:`episode_cap`), and ``obs_type="one_hot"`` gives the
``Box`` observations that black-death wrappers and SuperSuit's vector envs need (docs/envs.md).
"""

from __future__ import annotations

import functools

import gymnasium
import numpy as np
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from deepcq.envs.dynamics import joint_step
from deepcq.envs.game import DEFAULT_MAX_STEPS, Game

#: ``human`` prints the ``ansi`` board to stdout after each reset and step (grid worlds have no window)
RENDER_MODES = ("human", "ansi", "rgb_array")
#: ``index``: the local state as an integer (``Discrete``); ``one_hot``: its one-hot vector (``Box``, float32)
OBS_TYPES = ("index", "one_hot")
#: Pixels per cell side in ``rgb_array`` renders.
CELL_PX = 16
_COLOURS = np.array(
    [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75),
     (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)], dtype=np.uint8,
)


#: One character per agent in ``ansi`` renders: digits 1-9, then letters (never G, g or T, which mark goals and target).
AGENT_LABELS = "123456789" + "".join(ch for ch in "ABCDEFHIJKLMNOPQRSUVWXYZ")


def agent_label(i: int) -> str:
    """The render character of agent ``i`` (0-based): '1'..'9', then 'A', 'B', ... ('?' past the end)."""
    return AGENT_LABELS[i] if i < len(AGENT_LABELS) else "?"


def agent_names(n: int) -> list[str]:
    """PettingZoo names of ``n`` agents: ``agent_1`` .. ``agent_n`` (1-based, like the layouts' digits)."""
    return [f"agent_{i + 1}" for i in range(n)]


def episode_cap(max_steps: int | None, max_cycles: int | None) -> int:
    """The episode cap from ``max_steps`` (the project's name) or ``max_cycles`` (PettingZoo's, same meaning:
    joint steps before truncation); default :data:`~deepcq.envs.game.DEFAULT_MAX_STEPS`."""
    if max_steps is not None and max_cycles is not None and max_steps != max_cycles:
        raise ValueError(f"max_steps={max_steps!r} and max_cycles={max_cycles!r} differ; they are one setting "
                         "(max_cycles is PettingZoo's name for it): give one")
    cap = max_steps if max_steps is not None else max_cycles
    return DEFAULT_MAX_STEPS if cap is None else cap


def aec_env(par_env: "GridParallelEnv") -> AECEnv:
    """The AEC version of a parallel env, as PettingZoo's own parallel-first games build theirs:
    ``parallel_to_aec`` under ``OrderEnforcingWrapper``; the agents act in turn, one joint step per cycle."""
    return OrderEnforcingWrapper(parallel_to_aec_wrapper(par_env))


def action_index(agent: str, action) -> int:
    """``action`` as 0..3, refusing anything else: ``int()`` would take 1.7, "2" or True as moves."""
    value = action[()] if isinstance(action, np.ndarray) and action.ndim == 0 else action
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and 0 <= value < 4:
        return int(value)
    shown = " ".join(repr(action).split())  # one line, whatever the value
    shown = shown if len(shown) <= 60 else shown[:57] + "..."
    raise ValueError(f"action for {agent} must be an integer in 0..3 (0 left, 1 down, 2 right, 3 up), got {shown}")


class GridParallelEnv(ParallelEnv):
    """A game as a PettingZoo parallel environment.

    Observations are the agents' local states (docs/behaviour.md 1), as integers (``obs_type="index"``) or
    one-hot float32 vectors (``"one_hot"``); ``state()`` is the joint state (the agents' local state indices).
    ``infos[agent]`` holds ``positions`` (``[n_agents, 2]`` array of every agent's ``(row, col)``,
    in ``possible_agents`` order; arrays rather than dicts so torchrl can stack them),
    ``collided`` (this agent took the collision penalty this step) and, for pursuit, ``target``.
    Maze agents that reach their goal are terminated and leave ``self.agents``; the episode ends
    when all are done, or is truncated for all remaining agents after ``game.max_steps`` steps.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 4, "name": "deepcq_grid_v0",
                "is_parallelizable": True}

    def __init__(self, game: Game, render_mode: str | None = None, notation: str = "cells", obs_type: str = "index"):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, {', '.join(map(repr, RENDER_MODES))}")
        if notation not in ("cells", "thin"):
            raise ValueError(f"unknown notation {notation!r}; allowed: 'cells', 'thin'")
        if obs_type not in OBS_TYPES:
            raise ValueError(f"unknown obs_type {obs_type!r}; allowed: {', '.join(map(repr, OBS_TYPES))}")
        self.game = game
        self.render_mode = render_mode
        self.notation = notation
        self.obs_type = obs_type
        self.metadata = dict(self.metadata, name=game.name)
        self.possible_agents = agent_names(game.n_agents)
        self.agents = []
        if obs_type == "index":
            self._obs_space = gymnasium.spaces.Discrete(game.n_states)
        else:
            self._obs_space = gymnasium.spaces.Box(0.0, 1.0, (game.n_states,), dtype=np.float32)
        self._act_space = gymnasium.spaces.Discrete(4)
        self.state_space = gymnasium.spaces.MultiDiscrete(np.full(game.n_agents, game.n_states, dtype=np.int64))
        self._rng = None
        self.pos = np.zeros(game.n_agents, dtype=np.int64)
        self.active = np.zeros(game.n_agents, dtype=np.bool_)
        self.target = game.target
        self.collided = np.zeros(game.n_agents, dtype=np.bool_)
        self.num_steps = 0
        # scratch arrays for joint_step
        self._new_pos = np.zeros(game.n_agents, dtype=np.int64)
        self._reward = np.zeros(game.n_agents, dtype=np.float64)
        self._actions = np.zeros(game.n_agents, dtype=np.int64)

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return self._act_space

    # -- episode -------------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``seed`` re-seeds the generator behind random pursuit placements."""
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
            for i, name in enumerate(self.possible_agents):
                self.action_space(name).seed(None if seed is None else seed + i)
        self.start(self._rng)
        if self.render_mode == "human":
            self.render()
        return self._observations(self.agents), self._infos(self.agents)

    def start(self, rng: np.random.Generator) -> None:
        """Place agents (and target) for a new episode, drawing random placements from ``rng``."""
        starts, self.target = self.game.initial(rng)
        self.pos[:] = starts
        self.active[:] = True
        self.collided[:] = False
        self.num_steps = 0
        self.agents = list(self.possible_agents)

    def step(self, actions: dict):
        """One joint step; actions of agents no longer playing are ignored (torchrl sends them)."""
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        unknown = set(actions) - set(self.possible_agents)
        if unknown:
            raise ValueError(f"unknown agents {sorted(unknown)}; allowed: {self.possible_agents}")
        live = list(self.agents)
        for i, name in enumerate(self.possible_agents):
            if name in live:
                if name not in actions:
                    raise ValueError(f"no action for live agent {name!r}; live agents: {live}")
                self._actions[i] = action_index(name, actions[name])
            else:
                self._actions[i] = 0
        g = self.game
        done = joint_step(g.nbr, g.cell_rc, g.goals, self.target, g.rewards, self.pos, self.active, self._actions,
                          self._new_pos, self._reward, self.collided)
        self.num_steps += 1
        truncated = not done and self.num_steps >= g.max_steps
        index = {name: i for i, name in enumerate(self.possible_agents)}
        rewards = {n: float(self._reward[index[n]]) for n in live}
        terminations = {n: bool(done or not self.active[index[n]]) for n in live}
        truncations = {n: bool(truncated and not terminations[n]) for n in live}
        observations, infos = self._observations(live), self._infos(live)
        self.agents = [n for n in live if not (terminations[n] or truncations[n])]
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    # -- views ---------------------------------------------------------------------------------

    def local_states(self) -> np.ndarray:
        """Every agent's local state (docs/behaviour.md 1), in ``possible_agents`` order."""
        return np.array([self.game.state_of(c, self.target) for c in self.pos], dtype=np.int64)

    def state(self) -> np.ndarray:
        """The joint state: all agents' local states."""
        return self.local_states()

    def positions(self) -> np.ndarray:
        """Every agent's ``(row, col)``, shape ``[n_agents, 2]``."""
        return self.game.cell_rc[self.pos].copy()

    def _observations(self, names):
        states = self.local_states()
        if self.obs_type == "one_hot":
            out = {}
            for i, n in enumerate(self.possible_agents):
                if n in names:
                    out[n] = np.zeros(self.game.n_states, dtype=np.float32)
                    out[n][states[i]] = 1.0
            return out
        return {n: np.int64(states[i]) for i, n in enumerate(self.possible_agents) if n in names}

    def _infos(self, names):
        positions = self.positions()
        extra = {} if self.target < 0 else {"target": self.game.cell_rc[self.target].copy()}
        return {n: {"positions": positions.copy(), "collided": bool(self.collided[i]), **extra}
                for i, n in enumerate(self.possible_agents) if n in names}

    # -- rendering -----------------------------------------------------------------------------

    def render(self):
        """``ansi``: the board as text; ``rgb_array``: as an image; ``human``: the text printed, None returned."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='human', 'ansi' or "
                                  "'rgb_array'")
            return None
        if self.render_mode == "human":
            print(self.render_text(), end="\n\n")
            return None
        return self.render_text() if self.render_mode == "ansi" else self.render_rgb()

    def _cell_chars(self) -> np.ndarray:
        """One character per grid cell: '#' blocked, '.' free, goals, target, agents on top."""
        g = self.game
        chars = np.where(g.free, ".", "#").astype("<U1")
        goals = [int(c) for c in g.goals if c >= 0]
        for c in set(goals):
            r, cc = g.cell_rc[c]
            chars[r, cc] = "G" if goals.count(c) == len(g.goals) else "g"
        if self.target >= 0:
            r, cc = g.cell_rc[self.target]
            chars[r, cc] = "T"
        taken = set()
        for i, c in enumerate(self.pos):
            r, cc = g.cell_rc[c]
            chars[r, cc] = "*" if (r, cc) in taken else agent_label(i)
            taken.add((r, cc))
        return chars

    def render_text(self) -> str:
        """The board as text, in the game's notation (agents 1-9, then A, B, ...; '*': several agents on one cell)."""
        chars = self._cell_chars()
        if self.notation == "cells":
            return "\n".join("".join(row) for row in chars)
        g = self.game
        h, w = g.free.shape
        out = np.full((2 * h + 1, 2 * w + 1), " ", dtype="<U1")
        out[::2, ::2] = "+"
        out[1::2, 1::2] = chars
        for r in range(h):
            for c in range(w):
                right = c == w - 1 or self._wall(r, c, 2, r, c + 1)
                down = r == h - 1 or self._wall(r, c, 1, r + 1, c)
                if right:
                    out[2 * r + 1, 2 * c + 2] = "|"
                if down:
                    out[2 * r + 2, 2 * c + 1] = "-"
            out[2 * r + 1, 0] = "|"
        out[0, 1::2] = "-"
        return "\n".join("".join(row) for row in out)

    def _wall(self, r, c, action, rr, cc) -> bool:
        """A thin wall between two free neighbours (walls next to blocked cells are implied by '#')."""
        g = self.game
        if not (g.free[r, c] and g.free[rr, cc]):
            return False
        cell = g.cell_index[r, c]
        return g.nbr[cell, action] == cell

    def render_rgb(self) -> np.ndarray:
        """The board as an ``H x W x 3`` uint8 image: agents coloured squares, goals green, target red."""
        g = self.game
        h, w = g.free.shape
        img = np.full((h * CELL_PX, w * CELL_PX, 3), 255, dtype=np.uint8)
        s = CELL_PX

        def fill(r, c, colour, margin=0):
            img[r * s + margin:(r + 1) * s - margin, c * s + margin:(c + 1) * s - margin] = colour

        for r, c in np.argwhere(~g.free):
            fill(r, c, (60, 60, 60))
        for cell in {int(c) for c in g.goals if c >= 0}:
            fill(*g.cell_rc[cell], (170, 230, 170))
        if self.target >= 0:
            fill(*g.cell_rc[self.target], (214, 39, 40), 2)
        for r in range(h):
            for c in range(w):
                cell = g.cell_index[r, c]
                if cell < 0:
                    continue
                if g.nbr[cell, 2] == cell:
                    img[r * s:(r + 1) * s, (c + 1) * s - 1] = 0
                if g.nbr[cell, 1] == cell:
                    img[(r + 1) * s - 1, c * s:(c + 1) * s] = 0
                if g.nbr[cell, 0] == cell:
                    img[r * s:(r + 1) * s, c * s] = 0
                if g.nbr[cell, 3] == cell:
                    img[r * s, c * s:(c + 1) * s] = 0
        for i, cell in enumerate(self.pos):
            fill(*g.cell_rc[cell], _COLOURS[i % len(_COLOURS)], 4)
        return img

    def close(self):
        pass
