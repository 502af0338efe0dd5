"""A game as plain arrays: the one description shared by environments, solver and learners.

Mazes and pursuit differ only in data (goals vs. a target, how local states are numbered), so the
same :func:`deepcq.envs.dynamics.joint_step` runs both, and the single-agent version of any game is
derived here rather than written per game.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from deepcq.envs.dynamics import local_state
from deepcq.envs.layout import ACTIONS, BUILTIN_LAYOUTS, MAX_LAYOUT_CELLS, MOVES, Layout, LayoutError, load_layout
from deepcq.envs.solve import single_agent_steps

#: The thesis's rewards: move, wall bump, collision, goal (docs/behaviour.md 2).
DEFAULT_REWARDS = {"move": -1.0, "wall": -1.0, "collision": -10.0, "goal": 0.0}
DEFAULT_MAX_STEPS = 10_000

#: Pursuit evaluation patterns (docs/behaviour.md 3): agent cells then target, as (row, col).
PURSUIT_PATTERNS = {
    0: ([(0, 2), (0, 4)], (4, 3)),
    1: ([(1, 3), (2, 3)], (5, 3)),
    2: ([(4, 1), (5, 2)], (2, 4)),
    3: ([(0, 5), (6, 5)], (3, 3)),
    4: ([(3, 0), (4, 0)], (3, 4)),
    5: ([(0, 3), (1, 3), (2, 3)], (5, 3)),
    6: ([(4, 1), (5, 2), (2, 0)], (2, 4)),
    7: ([(0, 5), (6, 5), (3, 0)], (3, 3)),
    8: ([(2, 0), (4, 0)], (6, 0)),
    9: ([(1, 3), (2, 3), (3, 3)], (5, 3)),
}
#: The thesis's pursuit patterns 1-7 are these ids of the original code (docs/behaviour.md 3).
THESIS_PURSUIT_IDS = {1: 0, 2: 4, 3: 7, 4: 1, 5: 8, 6: 2, 7: 6}


def reward_vector(rewards: dict | None) -> np.ndarray:
    """Rewards as the ``(move, wall, collision, goal)`` array the dynamics take."""
    merged = dict(DEFAULT_REWARDS)
    for key, value in (rewards or {}).items():
        if key not in merged:
            raise ValueError(f"unknown reward {key!r}; allowed: {', '.join(DEFAULT_REWARDS)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise ValueError(f"rewards.{key} must be a finite number, got {value!r}")
        merged[key] = float(value)
    return np.array([merged["move"], merged["wall"], merged["collision"], merged["goal"]], dtype=np.float64)


@dataclasses.dataclass
class Game:
    """Everything the dynamics need, as arrays, plus how episodes start."""

    name: str
    kind: str  # "maze" or "pursuit"
    free: np.ndarray  # bool [height, width]
    cell_index: np.ndarray  # int64 [height, width], -1 where blocked
    cell_rc: np.ndarray  # int64 [n_cells, 2]
    nbr: np.ndarray  # int64 [n_cells, 4]
    starts: np.ndarray  # int64 [n_agents]; pursuit with random placement: unused
    goals: np.ndarray  # int64 [n_agents], -1 for pursuit
    target: int  # pursuit target cell, -1 for mazes
    rewards: np.ndarray  # float64 [4]
    max_steps: int = DEFAULT_MAX_STEPS
    random_placement: bool = False  # pursuit: agents and target at random distinct cells each episode
    n_random_agents: int = 0

    @property
    def height(self) -> int:
        return self.free.shape[0]

    @property
    def width(self) -> int:
        return self.free.shape[1]

    @property
    def n_agents(self) -> int:
        return self.n_random_agents if self.random_placement else len(self.starts)

    @property
    def n_cells(self) -> int:
        return len(self.cell_rc)

    @property
    def n_states(self) -> int:
        """Number of local states of one agent (docs/behaviour.md 1)."""
        if self.kind == "maze":
            return self.n_cells
        return (2 * self.height - 1) * (2 * self.width - 1)

    def state_of(self, cell: int, target: int | None = None) -> int:
        """Local state of an agent on ``cell`` (pursuit: relative to ``target``, default the game's)."""
        t = self.target if target is None else target
        return int(local_state(self.cell_rc, self.height, self.width, int(cell), int(t)))

    def cell(self, rc) -> int:
        r, c = rc
        return int(self.cell_index[r, c])

    def single_agent(self, k: int) -> "Game":
        """The single-agent version: agent ``k`` alone (pursuit: one agent, random placements)."""
        if not 0 <= k < self.n_agents:
            raise ValueError(f"agent {k} out of range 0..{self.n_agents - 1}")
        if self.kind == "pursuit":
            return dataclasses.replace(
                self, name=f"{self.name}-single", starts=np.zeros(0, np.int64), goals=np.full(1, -1, np.int64),
                random_placement=True, n_random_agents=1,
            )
        return dataclasses.replace(
            self, name=f"{self.name}-agent{k + 1}", starts=self.starts[k : k + 1].copy(), goals=self.goals[k : k + 1].copy()
        )

    def initial(self, rng: np.random.Generator | None = None) -> tuple[np.ndarray, int]:
        """Start cells of all agents and the target cell for a new episode."""
        if not self.random_placement:
            return self.starts.copy(), self.target
        if rng is None:
            raise ValueError(f"game {self.name!r} places agents at random: pass an rng")
        cells = rng.choice(self.n_cells, size=self.n_agents + 1, replace=False)
        return cells[:-1].astype(np.int64), int(cells[-1])


def _graph(free: np.ndarray, blocked: np.ndarray):
    """Cell numbering (row-major over free cells) and ``nbr``, whole arrays at a time (4 million cells in a second)."""
    height, width = free.shape
    rcs = np.argwhere(free)  # row-major
    own = np.arange(len(rcs), dtype=np.int64)
    padded = np.full((height + 2, width + 2), -1, dtype=np.int64)  # a -1 frame: moves off the grid read -1
    padded[rcs[:, 0] + 1, rcs[:, 1] + 1] = own
    nbr = np.empty((len(rcs), 4), dtype=np.int64)
    for a, (dr, dc) in enumerate(MOVES):
        nbr[:, a] = np.where(blocked[rcs[:, 0], rcs[:, 1], a], own, padded[rcs[:, 0] + 1 + dr, rcs[:, 1] + 1 + dc])
    return padded[1:-1, 1:-1].copy(), rcs.astype(np.int64), nbr


def _layout_problem(layout: Layout) -> str:
    """Why a layout cannot be built ("" if it can): too large, or a start or goal off the free cells."""
    height, width = layout.free.shape
    if height * width > MAX_LAYOUT_CELLS:
        return f"grid of {height} x {width} cells exceeds the limit of {MAX_LAYOUT_CELLS:,} (MAX_LAYOUT_CELLS, 2000 x 2000)"
    for what, cells in (("start", layout.starts), ("goal", layout.goals)):
        for k, (r, c) in enumerate(cells):
            if not (0 <= r < height and 0 <= c < width and layout.free[r, c]):
                return f"{what} of agent {k + 1} at {_at((r, c))} is not a free cell"
    return ""


def _game_problem(layout: Layout, game: Game) -> str:
    """Why a built maze cannot be played ("" if it can): a move off the free cells, or a goal out of reach."""
    leaks = np.argwhere(game.nbr < 0)
    if len(leaks):
        cell, a = leaks[0]
        return f"the move {ACTIONS[a]} from {_at(game.cell_rc[cell])} is not blocked but leaves the free cells"
    unreachable = [k for k, steps in enumerate(single_agent_steps(game)) if steps < 0]
    return "; ".join(f"agent {k + 1} cannot reach its goal {_at(layout.goals[k])} from its start {_at(layout.starts[k])}, "
                     "even alone" for k in unreachable)


def _at(rc) -> str:
    """A cell as layouts write it: ``(row,col)``."""
    return f"({rc[0]},{rc[1]})"


def maze_game(layout: Layout | str = "tunnel_to_goal", rewards: dict | None = None, max_steps: int = DEFAULT_MAX_STEPS) -> Game:
    """A maze game from a :class:`Layout` or anything :func:`load_layout` takes.

    Refused with one :class:`LayoutError` line when a goal cannot be reached: such a game would
    train without complaint, every episode cut off at ``max_steps``.
    """
    if not isinstance(layout, Layout):
        layout = load_layout(layout)
    source = layout.source or layout.name
    problem = _layout_problem(layout)
    if problem:
        raise LayoutError(f"{source}: {problem}")
    cell_index, cell_rc, nbr = _graph(layout.free, layout.blocked)
    game = Game(
        name=layout.name, kind="maze", free=layout.free, cell_index=cell_index, cell_rc=cell_rc, nbr=nbr,
        starts=np.array([cell_index[r, c] for r, c in layout.starts], dtype=np.int64),
        goals=np.array([cell_index[r, c] for r, c in layout.goals], dtype=np.int64),
        target=-1, rewards=reward_vector(rewards), max_steps=_check_max_steps(max_steps),
    )
    problem = _game_problem(layout, game)
    if problem:
        raise LayoutError(f"{source}: {problem}")
    return game


def _check_max_steps(max_steps) -> int:
    if int(max_steps) != max_steps or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
    return int(max_steps)


def pursuit_game(pattern: int | None = 0, size: int = 7, n_agents: int | None = None, rewards: dict | None = None,
                 max_steps: int = DEFAULT_MAX_STEPS) -> Game:
    """A pursuit game on a ``size x size`` open field; ``pattern=None`` places everything at random."""
    if int(size) != size or size < 2:
        raise ValueError(f"pursuit size must be an integer >= 2, got {size!r}")
    free = np.ones((size, size), dtype=bool)
    blocked = np.zeros((size, size, 4), dtype=bool)
    blocked[:, 0, 0] = blocked[-1, :, 1] = blocked[:, -1, 2] = blocked[0, :, 3] = True
    cell_index, cell_rc, nbr = _graph(free, blocked)
    base = dict(kind="pursuit", free=free, cell_index=cell_index, cell_rc=cell_rc, nbr=nbr,
                rewards=reward_vector(rewards), max_steps=_check_max_steps(max_steps))
    if pattern is None:
        n = 2 if n_agents is None else int(n_agents)
        if not 1 <= n < size * size:
            raise ValueError(f"n_agents must be in 1..{size * size - 1}, got {n_agents!r}")
        return Game(name=f"pursuit-random-{size}x{size}-{n}", starts=np.zeros(0, np.int64), goals=np.full(n, -1, np.int64),
                    target=-1, random_placement=True, n_random_agents=n, **base)
    if pattern not in PURSUIT_PATTERNS:
        raise ValueError(f"unknown pursuit pattern {pattern!r}; allowed: 0..9 or None (random)")
    if size != 7:
        raise ValueError(f"pursuit patterns are defined on the 7 x 7 field, got size={size}; use pattern=None")
    agents, target = PURSUIT_PATTERNS[pattern]
    if n_agents is not None and n_agents != len(agents):
        raise ValueError(f"pursuit pattern {pattern} has {len(agents)} agents, got n_agents={n_agents}")
    return Game(name=f"pursuit_id{pattern}", starts=np.array([cell_index[r, c] for r, c in agents], dtype=np.int64),
                goals=np.full(len(agents), -1, np.int64), target=int(cell_index[target]), **base)


#: the thesis's twelve games by name: its five mazes (docs/envs.md) and its pursuit patterns 1-7
THESIS_GAMES = BUILTIN_LAYOUTS + tuple(f"pursuit{i}" for i in THESIS_PURSUIT_IDS)


def thesis_game(name: str) -> Game | None:
    """One of :data:`THESIS_GAMES` (a built-in maze, or ``pursuit1`` .. ``pursuit7``), or None for any
    other name (the callers say what else they take)."""
    if name in BUILTIN_LAYOUTS:
        return maze_game(name)
    if name.startswith("pursuit") and name[7:].isdigit() and int(name[7:]) in THESIS_PURSUIT_IDS:
        return pursuit_game(THESIS_PURSUIT_IDS[int(name[7:])])
    return None


def hash_game(h, game) -> None:
    """Feed everything that defines a game's dynamics to the hash ``h``."""
    for arr in (game.nbr, game.cell_rc, game.starts, game.goals, game.rewards):
        h.update(np.ascontiguousarray(arr).tobytes())
