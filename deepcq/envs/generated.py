"""Generated maze games of any size: rooms joined by narrow corridors, for 2 to 64 agents.

``generated_game(size, n_agents, seed, goal_mode)`` builds a :class:`~deepcq.envs.layout.Layout`
and goes through :func:`~deepcq.envs.game.maze_game`, so the environments, the solver and every
learner run on it unchanged.

Structure (sparse interaction with bottlenecks, like the thesis's ISR/CIT/CMU mazes):

* the ``size x size`` grid is cut into a lattice of blocks of side ``room`` (default: 4 for grids
  under 16, 5 under 24, 8 from 24 on); each block holds one rectangular room of random size that
  always covers the block's centre row and column, with at least one wall cell between rooms;
* neighbouring rooms are joined by 1-cell-wide straight corridors (length 1 to about ``room``
  cells: a door or a corridor), along a random spanning tree of the room lattice (so every free cell
  is reachable) plus each remaining neighbour pair with probability ``loops`` (alternative routes);
* starts and goals lie inside rooms, never in a corridor nor next to a corridor's mouth, the agents
  in different rooms while there are rooms enough;
* ``goal_mode="swap"``: agent ``k``'s goal is agent ``k+1``'s start (a cyclic permutation; two agents
  swap, as in ISR/CIT/CMU); the free cells minus all starts stay connected and every start keeps a
  free neighbour outside the starts, so a finished agent never walls others off;
* ``goal_mode="shared"``: one goal for all agents, in a dead-end room (one corridor, a bottleneck
  every agent passes, as in the tunnel games) when the lattice has one; the free cells minus the
  starts stay connected.

The maze depends on ``(seed, size, room, loops)`` only; the placement of starts and goals also on
``n_agents`` and ``goal_mode``.  The same arguments give an identical game.
"""

from __future__ import annotations

import numpy as np

from deepcq.envs.game import DEFAULT_MAX_STEPS, Game, maze_game
from deepcq.envs.layout import MOVES, Layout, blocked_by_cells

GOAL_MODES = ("swap", "shared")
MIN_SIZE, MAX_SIZE = 4, 256
MIN_AGENTS, MAX_AGENTS = 2, 64
PLACEMENT_TRIES = 200


def default_room(size: int) -> int:
    """Block side (room pitch) used when ``room`` is not given."""
    return 4 if size < 16 else 5 if size < 24 else 8


def _check_int(name: str, value, lo: int, hi: int | None) -> int:
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not ok and isinstance(value, float) and value.is_integer():
        ok, value = True, int(value)
    if not ok or value < lo or (hi is not None and value > hi):
        allowed = f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}"
        raise ValueError(f"generated game: {name} must be {allowed}, got {value!r}")
    return int(value)


def _blocks(size: int, pitch: int) -> list[tuple[int, int]]:
    m = max(1, size // pitch)
    edges = [round(i * size / m) for i in range(m + 1)]
    return list(zip(edges[:-1], edges[1:]))


def _span(rng: np.random.Generator, lo: int, hi: int, last: bool) -> tuple[int, int]:
    """A room's extent ``[a, b)`` in the block ``[lo, hi)``: the last cell stays wall unless the block is last."""
    avail = hi - lo - (0 if last else 1)
    centre = lo + avail // 2
    length = int(rng.integers(max(2, (avail + 1) // 2), avail + 1))
    first = max(lo, centre - length + 1)
    final = min(centre, lo + avail - length)
    a = int(rng.integers(first, final + 1))
    return a, a + length


def _maze(size: int, pitch: int, loops: float, rng: np.random.Generator):
    """Free cells, room id per cell (-1 corridor or wall), rooms' cell lists, the room graph."""
    rows, cols = _blocks(size, pitch), _blocks(size, pitch)
    nr, nc = len(rows), len(cols)
    free = np.zeros((size, size), dtype=bool)
    room_of = np.full((size, size), -1, dtype=np.int64)
    spans = {}
    for i, (r0, r1) in enumerate(rows):
        for j, (c0, c1) in enumerate(cols):
            ra, rb = _span(rng, r0, r1, i == nr - 1)
            ca, cb = _span(rng, c0, c1, j == nc - 1)
            spans[i, j] = (ra, rb, ca, cb)
            free[ra:rb, ca:cb] = True
            room_of[ra:rb, ca:cb] = i * nc + j
    # neighbour pairs of the room lattice; a random spanning tree (Kruskal on shuffled edges) plus loops
    pairs = [((i, j), (i, j + 1)) for i in range(nr) for j in range(nc - 1)]
    pairs += [((i, j), (i + 1, j)) for i in range(nr - 1) for j in range(nc)]
    order = rng.permutation(len(pairs))
    parent = list(range(nr * nc))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    degree = np.zeros(nr * nc, dtype=np.int64)
    corridor = np.zeros((size, size), dtype=bool)
    for idx in order:
        (i, j), (i2, j2) = pairs[idx]
        a, b = i * nc + j, i2 * nc + j2
        in_tree = find(a) != find(b)
        extra = rng.random() < loops  # drawn for every pair, so the tree does not shift the draws
        if not (in_tree or extra):
            continue
        if in_tree:
            parent[find(a)] = find(b)
        degree[a] += 1
        degree[b] += 1
        ra, rb, ca, cb = spans[i, j]
        qa, qb, da, db = spans[i2, j2]
        if i2 == i:  # horizontal neighbours: a row both rooms cover, carved across the gap
            r = int(rng.integers(max(ra, qa), min(rb, qb)))
            free[r, cb:da] = corridor[r, cb:da] = True
        else:  # vertical neighbours
            c = int(rng.integers(max(ca, da), min(cb, db)))
            free[rb:qa, c] = corridor[rb:qa, c] = True
    rooms = [np.flatnonzero(room_of.reshape(-1) == k) for k in range(nr * nc)]
    return free, room_of, corridor, rooms, degree


def _connected(free: np.ndarray, removed: set[int]) -> tuple[bool, np.ndarray]:
    """Whether the free cells minus ``removed`` (flat indices) form one component; its mask."""
    h, w = free.shape
    mask = free.reshape(-1).copy()
    for c in removed:
        mask[c] = False
    cells = np.flatnonzero(mask)
    seen = np.zeros(h * w, dtype=bool)
    if len(cells) == 0:
        return False, seen
    stack = [int(cells[0])]
    seen[cells[0]] = True
    while stack:
        c = stack.pop()
        r, cc = divmod(c, w)
        for dr, dc in MOVES:
            rr, c2 = r + dr, cc + dc
            if 0 <= rr < h and 0 <= c2 < w:
                m = rr * w + c2
                if mask[m] and not seen[m]:
                    seen[m] = True
                    stack.append(m)
    return int(seen.sum()) == len(cells), seen


def _neighbours(c: int, w: int, h: int):
    r, cc = divmod(c, w)
    for dr, dc in MOVES:
        rr, c2 = r + dr, cc + dc
        if 0 <= rr < h and 0 <= c2 < w:
            yield rr * w + c2


def _place(free, corridor, rooms, degree, n, goal_mode, rng, size, seed):
    h, w = free.shape
    flat_corr = corridor.reshape(-1)
    # candidate cells: room cells not next to a corridor's mouth
    cand = [np.array([c for c in room if not any(flat_corr[m] for m in _neighbours(int(c), w, h))], dtype=np.int64)
            for room in rooms]
    n_cand = sum(len(c) for c in cand)
    need = n + (1 if goal_mode == "shared" else 0)
    if n_cand < need + n:  # leave room to move
        raise ValueError(f"generated game: size {size} is too small for {n} agents ({n_cand} room cells away from "
                         f"corridors, need at least {need + n}); use a larger size or fewer agents")
    leaves = [k for k in range(len(rooms)) if degree[k] == 1 and len(cand[k])]
    for _ in range(PLACEMENT_TRIES):
        goal_room = -1
        if goal_mode == "shared":
            goal_room = int(rng.choice(leaves)) if leaves else int(rng.choice([k for k in range(len(rooms)) if len(cand[k])]))
            goal = int(rng.choice(cand[goal_room]))
        order = [k for k in rng.permutation(len(rooms)) if len(cand[k]) and k != goal_room]
        if not order:
            order = [goal_room]
        used = set() if goal_mode == "swap" else {goal}
        starts = []
        for a in range(n):
            pool = [int(c) for c in cand[order[a % len(order)]] if int(c) not in used]
            if not pool:
                pool = [int(c) for k in order for c in cand[k] if int(c) not in used]
            if not pool:
                break
            c = int(rng.choice(pool))
            starts.append(c)
            used.add(c)
        if len(starts) < n:
            continue
        ok, seen = _connected(free, set(starts))
        if not ok:
            continue
        if goal_mode == "swap":
            # every start (a goal) keeps a neighbour outside the starts, in the connected rest
            if not all(any(seen[m] for m in _neighbours(c, w, h)) for c in starts):
                continue
            goals = starts[1:] + starts[:1]
        else:
            goals = [goal] * n
        return starts, goals
    raise ValueError(f"generated game: could not place {n} agents on the {size} x {size} maze of seed {seed} "
                     f"in {PLACEMENT_TRIES} tries; use a larger size or fewer agents")


def generated_layout(size: int = 32, n_agents: int = 4, seed: int = 0, goal_mode: str = "swap", room: int | None = None,
                     loops: float = 0.15, name: str | None = None) -> Layout:
    """The :class:`Layout` of a generated game (see the module docstring)."""
    size = _check_int("size", size, MIN_SIZE, MAX_SIZE)
    n = _check_int("n_agents", n_agents, MIN_AGENTS, MAX_AGENTS)
    seed = _check_int("seed", seed, 0, None)
    if goal_mode not in GOAL_MODES:
        raise ValueError(f"generated game: unknown goal_mode {goal_mode!r}; allowed: {', '.join(GOAL_MODES)}")
    pitch = default_room(size) if room is None else _check_int("room", room, 3, size)
    if isinstance(loops, bool) or not isinstance(loops, (int, float)) or not 0.0 <= loops <= 1.0:
        raise ValueError(f"generated game: loops must be in [0, 1], got {loops!r}")
    maze_rng = np.random.default_rng([seed, size, pitch, int(round(loops * 1e6))])
    free, _, corridor, rooms, degree = _maze(size, pitch, float(loops), maze_rng)
    place_rng = np.random.default_rng([seed, size, pitch, int(round(loops * 1e6)), n, GOAL_MODES.index(goal_mode)])
    starts, goals = _place(free, corridor, rooms, degree, n, goal_mode, place_rng, size, seed)
    rc = lambda c: divmod(int(c), size)  # noqa: E731
    return Layout(
        name=name or f"generated-{size}x{size}-{n}a-{goal_mode}-s{seed}", free=free, blocked=blocked_by_cells(free),
        starts=tuple(rc(c) for c in starts), goals=tuple(rc(c) for c in goals), notation="cells",
    )


def generated_game(size: int = 32, n_agents: int = 4, seed: int = 0, goal_mode: str = "swap", rewards: dict | None = None,
                   max_steps: int = DEFAULT_MAX_STEPS, room: int | None = None, loops: float = 0.15,
                   name: str | None = None) -> Game:
    """A generated maze game (rooms and narrow corridors), ``size x size``, ``n_agents`` agents.

    ``size`` 4..256, ``n_agents`` 2..64, ``seed`` >= 0, ``goal_mode`` ``"swap"`` (agent k's goal is
    agent k+1's start) or ``"shared"`` (one goal for all).  Bad values raise a one-line ValueError.
    """
    layout = generated_layout(size, n_agents, seed, goal_mode, room=room, loops=loops, name=name)
    return maze_game(layout, rewards=rewards, max_steps=max_steps)


def parallel_env(size: int = 32, n_agents: int = 4, seed: int = 0, goal_mode: str = "swap", rewards: dict | None = None,
                 max_steps: int = DEFAULT_MAX_STEPS, render_mode: str | None = None, **kw):
    """A generated game as a PettingZoo :class:`~deepcq.envs.grid_env.GridParallelEnv`."""
    from deepcq.envs.grid_env import GridParallelEnv

    game = generated_game(size, n_agents, seed, goal_mode, rewards=rewards, max_steps=max_steps, **kw)
    return GridParallelEnv(game, render_mode=render_mode)
