"""A POGEMA-like game family: generated maps, new starts and goals every episode, a held-out map set.

Issue 31 asks whether CQ-style coordination transfers to maps and goals never seen in training.
This module gives the family; the learning side (features, networks, detectors) is built on it.

Maps.  Square, ``size`` 16..32 cells a side, fully determined by ``(kind, size, map_seed)`` (and
``density`` for ``random``):

* ``maze``: corridor mazes in the style of POGEMA's maze maps (the PRIMAL2 generator its toolbox
  adapts, written afresh here): wall seeds on the even lattice, each grown into a wall of
  ``wall_components`` two-cell segments that keep their direction with probability ``go_straight``;
  per map the seed draws ``obstacle_density`` in [0, 1), ``wall_components`` in 1..8 and
  ``go_straight`` in [0.75, 0.85), the ranges of POGEMA's maze settings;
* ``random``: every cell an obstacle with probability ``density`` (default 0.3, as POGEMA's
  random maps, whose benchmark draws 0.1..0.3);
* ``rooms``: the project's own room-and-corridor mazes (:mod:`deepcq.envs.generated`).

Only the largest 4-connected component stays free (the rest become obstacles), so every free cell
reaches every other.  :func:`map_from_grid` takes a map drawn by hand or one of POGEMA's map strings.  Seeds ``0 .. HELD_OUT_START - 1`` are training maps, seeds from
``HELD_OUT_START`` (1,000,000) on are held-out maps (:func:`map_seeds`, :func:`check_disjoint`).

Episodes.  :func:`place` draws, from an episode seed, ``n_agents`` starts and goals on ``2 n``
distinct free cells (as POGEMA's generator: no goal on any start), all reachable; the cap is
POGEMA's 128 steps (:data:`DEFAULT_MAX_STEPS`).  :func:`episode_game` makes a
:class:`~deepcq.envs.game.Game`, so the environments, :mod:`deepcq.envs.solve` and the learners run
on it unchanged.

Move rules: the project's own (docs/behaviour.md 2, :func:`deepcq.envs.dynamics.resolve_moves`).
How they differ from POGEMA's:

* actions: POGEMA has five (stay, up, down, left, right); here four and no stay: an agent waits
  only by walking into an obstacle or the edge, so it cannot wait on a cell with four free
  neighbours without a collision;
* conflicts: POGEMA's default ``priority`` system moves agents one after another by index (a move
  into an obstacle or a cell occupied at that moment fails, so following succeeds only behind a
  lower index); its benchmark's ``soft`` system moves all at once and undoes swaps and moves into
  one cell, without penalty.  Here all move at once; swaps, several movers into one cell and moves
  into a cell whose agent stays are stopped with a -10 penalty (rules 4-6); following a moving agent
  succeeds whatever the indices, and rotations of three or more move;
* on the goal: POGEMA's default ``finish`` removes an agent on its goal from the map, and the MAPF
  benchmark's ``nothing`` lets it stay and go on acting (success: all on their goals at once).
  Here an agent on its goal has finished: it stays there for the rest of the episode and blocks
  others (rule 7), so an order of arrival may matter;
* rewards: POGEMA gives +1 on reaching the goal; here -1 a move or bump, -10 a collision, 0 the goal.

Observations (:func:`observe`): POGEMA's egocentric window of radius ``r`` = 5 (11 x 11) with its
channels obstacles (outside the map: POGEMA's one-cell frame of obstacles, empty beyond), agents
(every agent's cell, the observer's own included, finished agents too since they stay), and the
own goal (its cell, or projected onto the window's border by clipping each offset to ``[-r, r]``,
as POGEMA's ``get_square_target``), plus a cost-to-go channel: ``(d(own cell) - d(c)) / (2 r)``
clipped to ``[-1, 1]`` with ``d`` the shortest-path distance to the own goal (positive: closer to
the goal than where the agent stands; -1 on obstacles and outside).  It is relative, so it reads
the same on any map and at any distance from the goal.

Why a table cannot serve it (:func:`table_size`, :func:`table_report`; ``python -m deepcq.envs.mapf``
prints this): one agent's table over (cell, goal) has ``F x F`` states per map, ``F`` the free cells;
two agents' joint table ``F^2 x F^2``; at 4 actions x 8 bytes, ``F`` the mean of 64 training maps,
per map and over POGEMA's 2,048 training maps:

======  ====  ===  =============  ===========  ==============  ===========
kind    side   F   one agent/map  x 2048 maps  two agents/map  x 2048 maps
======  ====  ===  =============  ===========  ==============  ===========
maze     16   168  903 kB         1.85 GB      25.5 GB         52.2 TB
maze     32   673  14.5 MB        29.7 GB      6.56 TB         13.4 PB
random   16   162  840 kB         1.72 GB      22 GB           45.1 TB
random   32   688  15.1 MB        31 GB        7.17 TB         14.7 PB
======  ====  ===  =============  ===========  ==============  ===========

and none of it says anything about a held-out map: every held-out entry is one never visited.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from deepcq.envs.game import Game, maze_game, reward_vector
from deepcq.envs.layout import Layout, blocked_by_cells
from deepcq.envs.solve import distances_from

KINDS = ("maze", "random", "rooms")
MIN_SIZE, MAX_SIZE = 16, 32
MIN_AGENTS, MAX_AGENTS = 2, 64
DEFAULT_DENSITY = 0.3
MAX_DENSITY = 0.5
DEFAULT_MAX_STEPS = 128
DEFAULT_RADIUS = 5
#: Map seeds below this are training maps, from it on held-out maps: the two sets never overlap.
HELD_OUT_START = 1_000_000
SPLITS = ("train", "held_out")
#: Maps kept built (once observed, each holds its all-pairs distances and windows: about 1.4 MB at 32 x 32).
MAP_CACHE = 128
CHANNELS = ("obstacles", "agents", "goal", "cost_to_go")


def _int(name: str, value, lo: int, hi: int | None) -> int:
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not ok or value < lo or (hi is not None and value > hi):
        allowed = f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}"
        raise ValueError(f"mapf: {name} must be {allowed}, got {value!r}")
    return int(value)


def _density(value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not 0.0 <= value <= MAX_DENSITY:
        raise ValueError(f"mapf: density must be a number in [0, {MAX_DENSITY}], got {value!r}")
    return float(value)


def _kind(kind) -> str:
    if kind not in KINDS:
        raise ValueError(f"mapf: unknown map kind {kind!r}; allowed: {', '.join(KINDS)}")
    return kind


# ---------------------------------------------------------------- maps


def _maze_grid(size: int, rng: np.random.Generator) -> np.ndarray:
    """Obstacles of a POGEMA-style corridor maze (True = obstacle), ``size x size``."""
    density = rng.random()
    components = int(rng.integers(1, 9))
    straight = 0.75 + 0.1 * rng.random()
    side = (size // 2) * 2 + 3  # odd, with a border row and column around the cropped map
    wall = np.zeros((side, side), dtype=bool)
    wall[0, :] = wall[-1, :] = wall[:, 0] = wall[:, -1] = True
    n_seeds = int(side * side * density // components)
    ys = rng.integers(0, side // 2, size=n_seeds) * 2
    xs = rng.integers(0, side // 2, size=n_seeds) * 2
    draws = rng.random((n_seeds, components))
    for i in range(n_seeds):
        y, x = int(ys[i]), int(xs[i])
        wall[y, x] = True
        last = (0, 0)
        for j in range(components):
            options = [(dy, dx) for dy, dx in ((0, -2), (0, 2), (-2, 0), (2, 0))
                       if 0 <= y + dy < side and 0 <= x + dx < side]
            weights = np.array([straight if o == last else 1.0 - straight for o in options])
            if np.all(weights == straight):
                weights = np.ones(len(options))
            cum = np.cumsum(weights / weights.sum())
            dy, dx = options[min(int(np.searchsorted(cum, draws[i, j], side="right")), len(options) - 1)]
            ny, nx = y + dy, x + dx
            last = (dy, dx)
            if not wall[ny, nx]:
                wall[ny, nx] = True
                wall[y + dy // 2, x + dx // 2] = True
                y, x = ny, nx
    return wall[1:1 + size, 1:1 + size].copy()


def _largest_component(free: np.ndarray) -> np.ndarray:
    """The largest 4-connected component of ``free`` (ties: the first in row-major order)."""
    from scipy import ndimage

    labels, n = ndimage.label(free)  # default structure: 4-connectivity
    if n == 0:
        return free.copy()
    counts = np.bincount(labels.ravel())[1:]
    return labels == (int(np.argmax(counts)) + 1)


@dataclasses.dataclass(frozen=True, eq=False)
class MapfMap:
    """One map of the family: its free cells and the agent-free :class:`Game` its episodes start from."""

    kind: str
    size: int
    seed: int
    density: float
    free: np.ndarray  # bool [size, size], the largest component
    game: Game  # no agents; episode_game adds starts and goals

    @property
    def name(self) -> str:
        if self.kind == "grid":
            return self.game.name
        extra = f"-d{self.density:g}" if self.kind == "random" else ""
        return f"mapf-{self.kind}{extra}-{self.size}x{self.size}-s{self.seed}"

    @property
    def n_free(self) -> int:
        return self.game.n_cells

    @property
    def split(self) -> str:
        """``"train"`` or ``"held_out"`` (a hand-made ``"grid"`` map: ``"grid"``)."""
        return "grid" if self.kind == "grid" else split_of(self.seed)

    @functools.cached_property
    def distances(self) -> np.ndarray:
        """``int16 [n_free, n_free]``: shortest-path move distances between free cells (all finite)."""
        return np.stack([distances_from(self.game, c) for c in range(self.n_free)]).astype(np.int16)

    def windows(self, radius: int) -> tuple[np.ndarray, np.ndarray]:
        """Per free cell, the window of radius ``radius``: the cell index of each window cell (-1 off
        the free cells) and POGEMA's obstacle channel (``int32 [n_free, w, w]``, ``bool [n_free, w, w]``)."""
        return _windows(self, radius)


def _windows(m: MapfMap, radius: int) -> tuple[np.ndarray, np.ndarray]:
    cache = m.__dict__.setdefault("_window_cache", {})
    if radius in cache:
        return cache[radius]
    (h, wd), r = m.free.shape, radius
    index = np.full((h + 2 * r, wd + 2 * r), -1, dtype=np.int32)
    index[r:r + h, r:r + wd] = m.game.cell_index
    obst = np.zeros((h + 2 * r, wd + 2 * r), dtype=bool)  # POGEMA: a one-cell obstacle frame, empty beyond
    obst[r - 1, r - 1:r + wd + 1] = obst[r + h, r - 1:r + wd + 1] = True
    obst[r - 1:r + h + 1, r - 1] = obst[r - 1:r + h + 1, r + wd] = True
    obst[r:r + h, r:r + wd] = ~m.free
    w = 2 * r + 1
    rows, cols = m.game.cell_rc[:, 0], m.game.cell_rc[:, 1]
    dr, dc = np.meshgrid(np.arange(w), np.arange(w), indexing="ij")
    win_index = index[rows[:, None, None] + dr, cols[:, None, None] + dc]
    win_obst = obst[rows[:, None, None] + dr, cols[:, None, None] + dc]
    cache[radius] = (win_index, win_obst)
    return cache[radius]


def make_map(kind: str = "maze", size: int = 20, map_seed: int = 0, density: float = DEFAULT_DENSITY) -> MapfMap:
    """The map ``(kind, size, map_seed)`` (``density`` counts for ``random`` only); the same arguments
    give the identical map.  Bad values raise a one-line ValueError."""
    kind = _kind(kind)
    size = _int("size", size, MIN_SIZE, MAX_SIZE)
    map_seed = _int("map_seed", map_seed, 0, None)
    density = _density(density) if kind == "random" else DEFAULT_DENSITY
    return _make_map(kind, size, map_seed, density)


@functools.lru_cache(maxsize=MAP_CACHE)
def _make_map(kind: str, size: int, seed: int, density: float) -> MapfMap:
    rng = np.random.default_rng([seed, size, KINDS.index(kind), int(round(density * 1e6))])
    if kind == "maze":
        free = ~_maze_grid(size, rng)
    elif kind == "random":
        free = rng.random((size, size)) >= density
    else:
        from deepcq.envs.generated import _maze, default_room

        free = _maze(size, default_room(size), 0.15, rng)[0]
    free = _largest_component(free)
    name = f"mapf-{kind}-{size}x{size}-s{seed}"
    layout = Layout(name=name, free=free, blocked=blocked_by_cells(free), starts=(), goals=(), notation="cells")
    game = maze_game(layout, max_steps=DEFAULT_MAX_STEPS)
    return MapfMap(kind=kind, size=size, seed=seed, density=density, free=free, game=game)


def map_from_grid(grid, name: str = "grid") -> MapfMap:
    """A map drawn by hand or read from elsewhere (POGEMA's map strings: ``.`` free, ``#`` obstacle;
    or a bool array, True free), kind ``"grid"``; its largest component is kept, as for every map."""
    if isinstance(grid, str):
        rows = [line.strip() for line in grid.strip().splitlines() if line.strip()]
        bad = sorted({ch for row in rows for ch in row} - {".", "#"})
        if bad or not rows or len({len(row) for row in rows}) != 1:
            raise ValueError(f"mapf: a map string needs equal rows of '.' (free) and '#' (obstacle)"
                             f"{f', got {bad[0]!r}' if bad else ', got rows of unequal length'}")
        free = np.array([[ch == "." for ch in row] for row in rows], dtype=bool)
    else:
        free = np.asarray(grid)
        if free.ndim != 2 or free.dtype != bool or free.size == 0:
            raise ValueError(f"mapf: a map array must be 2-D bool (True free), got {free.dtype} {free.shape}")
    free = _largest_component(free)
    if free.sum() < 2:
        raise ValueError(f"mapf: map {name!r} has {int(free.sum())} connected free cells; at least 2 are needed")
    layout = Layout(name=name, free=free, blocked=blocked_by_cells(free), starts=(), goals=(), notation="cells")
    return MapfMap(kind="grid", size=max(free.shape), seed=0, density=float(1.0 - free.mean()), free=free,
                   game=maze_game(layout, max_steps=DEFAULT_MAX_STEPS))


# ---------------------------------------------------------------- train / held-out split


def split_of(map_seed: int) -> str:
    """``"train"`` for seeds below :data:`HELD_OUT_START`, else ``"held_out"``."""
    return "train" if _int("map_seed", map_seed, 0, None) < HELD_OUT_START else "held_out"


def map_seeds(split: str, n_maps: int, start: int = 0) -> np.ndarray:
    """``n_maps`` map seeds of ``split``: training ``start ..``, held-out ``HELD_OUT_START + start ..``."""
    if split not in SPLITS:
        raise ValueError(f"mapf: unknown split {split!r}; allowed: {', '.join(SPLITS)}")
    n_maps = _int("n_maps", n_maps, 1, HELD_OUT_START)
    start = _int("start", start, 0, None)
    if split == "train" and start + n_maps > HELD_OUT_START:
        raise ValueError(f"mapf: training seeds {start}..{start + n_maps - 1} reach the held-out range "
                         f"(from {HELD_OUT_START}); allowed: start + n_maps <= {HELD_OUT_START}")
    base = 0 if split == "train" else HELD_OUT_START
    return np.arange(base + start, base + start + n_maps, dtype=np.int64)


def check_disjoint(train_seeds, held_out_seeds) -> None:
    """Refuse (one-line ValueError) a training set that shares a map with the held-out set, or seeds
    on the wrong side of :data:`HELD_OUT_START`."""
    train = {int(s) for s in np.asarray(train_seeds).ravel()}
    held = {int(s) for s in np.asarray(held_out_seeds).ravel()}
    shared = sorted(train & held)
    if shared:
        raise ValueError(f"mapf: {len(shared)} map seed(s) in both the training and the held-out set "
                         f"(first {shared[0]}); the two sets must be disjoint")
    wrong = sorted(s for s in train if split_of(s) != "train")
    if wrong:
        raise ValueError(f"mapf: training seed {wrong[0]} is a held-out map; allowed: 0..{HELD_OUT_START - 1}")
    wrong = sorted(s for s in held if split_of(s) != "held_out")
    if wrong:
        raise ValueError(f"mapf: held-out seed {wrong[0]} is a training map; allowed: >= {HELD_OUT_START}")


# ---------------------------------------------------------------- episodes


@dataclasses.dataclass(frozen=True, eq=False)
class Placement:
    """One episode's starts and goals as cell indices of the map's game (``2 n`` distinct cells)."""

    starts: np.ndarray  # int64 [n]
    goals: np.ndarray  # int64 [n]
    episode_seed: int

    @property
    def n_agents(self) -> int:
        return len(self.starts)


def place(m: MapfMap, n_agents: int, episode_seed: int) -> Placement:
    """Starts and goals of an episode, drawn from ``episode_seed`` (and the map): ``2 n_agents``
    distinct free cells, every goal reachable from its start (one component)."""
    n = _int("n_agents", n_agents, MIN_AGENTS, MAX_AGENTS)
    episode_seed = _int("episode_seed", episode_seed, 0, None)
    if 2 * n > m.n_free:
        raise ValueError(f"mapf: n_agents={n} needs {2 * n} distinct free cells for starts and goals; "
                         f"map {m.name} has {m.n_free}; allowed: n_agents <= {m.n_free // 2}")
    rng = np.random.default_rng([episode_seed, m.seed, *m.free.shape, (KINDS + ("grid",)).index(m.kind), n])
    cells = rng.choice(m.n_free, size=2 * n, replace=False).astype(np.int64)
    return Placement(starts=cells[:n].copy(), goals=cells[n:].copy(), episode_seed=episode_seed)


def episode_layout(m: MapfMap, placement: Placement) -> Layout:
    """The episode as a :class:`Layout` (for :func:`~deepcq.envs.game.maze_game` and drawings)."""
    rc = m.game.cell_rc
    return Layout(name=f"{m.name}-e{placement.episode_seed}", free=m.free, blocked=blocked_by_cells(m.free),
                  starts=tuple((int(rc[c, 0]), int(rc[c, 1])) for c in placement.starts),
                  goals=tuple((int(rc[c, 0]), int(rc[c, 1])) for c in placement.goals), notation="cells")


def episode_game(m: MapfMap, placement: Placement, max_steps: int = DEFAULT_MAX_STEPS,
                 rewards: dict | None = None) -> Game:
    """The episode as a :class:`Game`: the map's game with these starts and goals (the same game as
    ``maze_game(episode_layout(m, placement))``, without rebuilding the graph)."""
    max_steps = _int("max_steps", max_steps, 1, None)
    return dataclasses.replace(m.game, name=f"{m.name}-e{placement.episode_seed}", starts=placement.starts.copy(),
                               goals=placement.goals.copy(), rewards=reward_vector(rewards), max_steps=max_steps)


def episodes(kind: str, size: int, n_agents: int, n_maps: int = 128, split: str = "held_out", episode_seed: int = 0,
             density: float = DEFAULT_DENSITY, start: int = 0) -> list[tuple[MapfMap, Placement]]:
    """One episode on each of ``n_maps`` maps of ``split`` (a benchmark setting, as POGEMA's 128
    validation maps per setting)."""
    out = []
    for seed in map_seeds(split, n_maps, start):
        m = make_map(kind, size, int(seed), density)
        out.append((m, place(m, n_agents, episode_seed)))
    return out


# ---------------------------------------------------------------- observations


def observe(m: MapfMap, positions, goals, radius: int = DEFAULT_RADIUS, cost_to_go: bool = True) -> np.ndarray:
    """Egocentric windows of every agent, for a batch of joint positions.

    ``positions``: cell indices ``int [..., n]`` (one joint position per leading index); ``goals``:
    ``int [n]`` or broadcastable to ``positions``.  Returns ``float32 [..., n, C, 2r+1, 2r+1]`` with
    the channels of :data:`CHANNELS` (``C`` = 4, or 3 without ``cost_to_go``), the agent at the centre.
    """
    radius = _int("radius", radius, 1, 16)
    pos = np.asarray(positions)
    if pos.ndim < 1 or not np.issubdtype(pos.dtype, np.integer):
        raise ValueError(f"mapf: positions must be integer cell indices of shape [..., n_agents], got {pos.dtype} {pos.shape}")
    gl = np.broadcast_to(np.asarray(goals), pos.shape)
    for what, arr in (("positions", pos), ("goals", gl)):
        if arr.size and (arr.min() < 0 or arr.max() >= m.n_free):
            raise ValueError(f"mapf: {what} must be cell indices in 0..{m.n_free - 1}, got {int(arr.min())}..{int(arr.max())}")
    lead, n = pos.shape[:-1], pos.shape[-1]
    pos2 = pos.reshape(-1, n)
    gl2 = gl.reshape(-1, n)
    win_index, win_obst = m.windows(radius)
    w = 2 * radius + 1
    out = np.zeros((pos2.shape[0], n, 4 if cost_to_go else 3, w, w), dtype=np.float32)
    idx = win_index[pos2]  # [B, n, w, w]
    inside = idx >= 0
    out[:, :, 0] = win_obst[pos2]
    occupied = np.zeros((pos2.shape[0], m.n_free + 1), dtype=bool)  # a last column for "off the free cells"
    occupied[np.arange(pos2.shape[0])[:, None], pos2] = True
    b = np.arange(pos2.shape[0])[:, None, None, None]
    out[:, :, 1] = occupied[b, np.where(inside, idx, m.n_free)]
    rc = m.game.cell_rc
    off = np.clip(rc[gl2] - rc[pos2], -radius, radius) + radius  # [B, n, 2]
    bi, ai = np.meshgrid(np.arange(pos2.shape[0]), np.arange(n), indexing="ij")
    out[bi, ai, 2, off[..., 0], off[..., 1]] = 1.0
    if cost_to_go:
        dist = m.distances
        d_cell = dist[gl2[:, :, None, None], np.where(inside, idx, 0)].astype(np.float32)
        d_own = dist[gl2, pos2].astype(np.float32)[:, :, None, None]
        ctg = np.clip((d_own - d_cell) / (2 * radius), -1.0, 1.0)
        out[:, :, 3] = np.where(inside, ctg, -1.0)
    return out.reshape(*lead, n, out.shape[2], w, w)


# ---------------------------------------------------------------- table sizes


def table_size(n_free: int, n_maps: int = 1, n_agents: int = 1, n_actions: int = 4, bytes_per_value: int = 8) -> dict:
    """Entries and bytes of a Q-table over (positions, goals) of ``n_agents`` agents on ``n_maps`` maps
    of ``n_free`` free cells: ``n_free^n`` states x ``n_free^n`` goal tuples x maps x actions."""
    n_free = _int("n_free", n_free, 1, None)
    n_maps = _int("n_maps", n_maps, 1, None)
    n_agents = _int("n_agents", n_agents, 1, None)
    states = n_free ** n_agents
    goals = n_free ** n_agents
    entries = states * goals * n_maps
    return {"states": states, "goals": goals, "maps": n_maps, "entries": entries,
            "bytes": entries * n_actions * bytes_per_value}


def mean_free_cells(kind: str, size: int, n_maps: int = 64, density: float = DEFAULT_DENSITY) -> float:
    """Mean free cells over the first ``n_maps`` training maps of a setting."""
    return float(np.mean([make_map(kind, size, int(s), density).n_free for s in map_seeds("train", n_maps)]))


def _human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB", "EB"):
        if n < 1000:
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} ZB"


def table_report(kinds=("maze", "random"), sizes=(16, 32), n_maps: int = 2048, sample: int = 64) -> list[str]:
    """The lines of "why a table cannot serve it": per kind and side, the mean free cells ``F`` of
    ``sample`` training maps and the bytes of one agent's and two agents' joint tables, per map and
    over ``n_maps`` maps (POGEMA's maze training set has 2,048)."""
    lines = [f"{'kind':8} {'side':>4} {'F':>5} {'one agent/map':>14} {f'x {n_maps} maps':>12} "
             f"{'two agents/map':>15} {f'x {n_maps} maps':>12}"]
    for kind in kinds:
        for size in sizes:
            f = int(round(mean_free_cells(kind, size, sample)))
            cols = [table_size(f, maps, agents)["bytes"] for agents in (1, 2) for maps in (1, n_maps)]
            lines.append(f"{kind:8} {size:>4} {f:>5} {_human_bytes(cols[0]):>14} {_human_bytes(cols[1]):>12} "
                         f"{_human_bytes(cols[2]):>15} {_human_bytes(cols[3]):>12}")
    return lines


if __name__ == "__main__":
    print("\n".join(table_report()))
