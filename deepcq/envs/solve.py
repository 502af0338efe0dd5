"""Exact optima by breadth-first search, with the very dynamics the environments and learners use."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from deepcq import numba_cache
from deepcq.envs.dynamics import joint_step_into

if TYPE_CHECKING:  # game.py calls this module to check reachability when it builds a maze
    from deepcq.envs.game import Game

_previous_cache = numba_cache.key_on(__name__, "deepcq.envs.dynamics")

#: Joint searches larger than this many joint positions are refused (memory and time).
MAX_JOINT_STATES = 50_000_000


@njit(cache=True)
def _bfs_joint(nbr, cell_rc, goals, target, rewards, starts, n_cells):
    n = starts.shape[0]
    total = n_cells**n
    dist = np.full(total, -1, dtype=np.int32)
    queue = np.empty(total, dtype=np.int64)

    def encode(p):
        code = 0
        for i in range(n - 1, -1, -1):
            code = code * n_cells + p[i]
        return code

    start_code = encode(starts)
    dist[start_code] = 0
    queue[0] = start_code
    head, tail = 0, 1
    pos = np.empty(n, dtype=np.int64)
    active = np.empty(n, dtype=np.bool_)
    actions = np.empty(n, dtype=np.int64)
    new_pos = np.empty(n, dtype=np.int64)
    reward = np.empty(n, dtype=np.float64)
    collided = np.empty(n, dtype=np.bool_)
    scratch_i = np.empty(n, dtype=np.int64)
    scratch_b = np.empty((4, n), dtype=np.bool_)
    n_joint = 4**n
    while head < tail:
        code = queue[head]
        head += 1
        d = dist[code]
        for ja in range(n_joint):
            c = code
            for i in range(n):
                pos[i] = c % n_cells
                c //= n_cells
                active[i] = pos[i] != goals[i]
            a = ja
            for i in range(n):
                actions[i] = a % 4
                a //= 4
            done = joint_step_into(nbr, cell_rc, goals, target, rewards, pos, active, actions, new_pos, reward,
                                   collided, scratch_i, scratch_b)
            if done:
                return d + 1
            nc = encode(pos)
            if dist[nc] < 0:
                dist[nc] = d + 1
                queue[tail] = nc
                tail += 1
    return -1


@njit(cache=True)
def _bfs_single(nbr, cell):
    dist = np.full(nbr.shape[0], -1, dtype=np.int64)
    queue = np.empty(nbr.shape[0], dtype=np.int64)
    dist[cell] = 0
    queue[0] = cell
    head, tail = 0, 1
    while head < tail:
        c = queue[head]
        head += 1
        for a in range(4):
            m = nbr[c, a]
            if dist[m] < 0:
                dist[m] = dist[c] + 1
                queue[tail] = m
                tail += 1
    return dist


numba_cache.restore(_previous_cache)


def min_joint_steps(game: Game) -> int:
    """Fewest joint steps until the episode ends, over all joint action sequences (-1: unreachable)."""
    if game.random_placement:
        raise ValueError(f"game {game.name!r} places agents at random; min_joint_steps needs fixed starts")
    size = game.n_cells ** game.n_agents
    if size > MAX_JOINT_STATES:
        raise ValueError(
            f"joint search over {game.n_cells}^{game.n_agents} = {size:,} positions exceeds {MAX_JOINT_STATES:,}; "
            "use lower_bound_steps"
        )
    return int(_bfs_joint(game.nbr, game.cell_rc, game.goals, game.target, game.rewards, game.starts, game.n_cells))


def distances_from(game: Game, cell: int) -> np.ndarray:
    """Single-agent move distances from ``cell`` to every cell (walls only; -1 unreachable).

    Compiled, since every maze build calls it (the reachability check) on up to 4 million cells.
    """
    if not 0 <= cell < game.n_cells:
        raise ValueError(f"cell {cell} out of range 0..{game.n_cells - 1}")
    return _bfs_single(game.nbr, int(cell))


def single_agent_steps(game: Game) -> list[int]:
    """Each agent's shortest path length when alone (pursuit: steps until it touches the target)."""
    out = []
    for k in range(game.n_agents):
        d = distances_from(game, int(game.starts[k]))
        if game.kind == "maze":
            out.append(int(d[game.goals[k]]))
        else:
            t = game.target
            adj = [int(game.nbr[t, a]) for a in range(4) if game.nbr[t, a] != t]
            reach = [int(d[c]) for c in adj if d[c] >= 0]
            out.append(min(reach) if reach else -1)
    return out


def lower_bound_steps(game: Game) -> int:
    """The largest single-agent shortest path: a lower bound on the joint optimum."""
    return max(single_agent_steps(game))


def greedy_route_failures(game: Game, q: np.ndarray) -> int:
    """Maze cells (summed over agents) from which following ``argmax q[k]`` alone, agent k on its own,
    does not reach agent k's goal within as many moves as there are cells: 0 when every prelearned or
    learned ``Q_k`` (``q[k]`` of shape ``[n_cells, 4]``) has a greedy route to the goal from everywhere."""
    fails = 0
    for k in range(game.n_agents):
        for cell in range(game.n_cells):
            s = cell
            for _ in range(game.n_cells):
                if s == game.goals[k]:
                    break
                s = int(game.nbr[s, int(np.argmax(q[k, s]))])
            fails += int(s != game.goals[k])
    return fails


def optimal_q(single) -> np.ndarray:
    """Exact Q* of a single-agent maze by value iteration through the game's own dynamics."""
    from deepcq.envs.dynamics import joint_step

    n = single.n_cells
    nxt, rew, term = np.zeros((n, 4), np.int64), np.zeros((n, 4)), np.zeros((n, 4), bool)
    for c in range(n):
        for a in range(4):
            pos, active = np.array([c]), np.array([c != single.goals[0]])
            out, r, col = np.zeros(1, np.int64), np.zeros(1), np.zeros(1, bool)
            term[c, a] = joint_step(single.nbr, single.cell_rc, single.goals, -1, single.rewards, pos, active,
                                    np.array([a]), out, r, col)
            nxt[c, a], rew[c, a] = pos[0], r[0]
    q = np.zeros((n, 4))
    for _ in range(10 * n):
        v = q.max(axis=1)
        q_new = rew + np.where(term, 0.0, v[nxt])
        q_new[single.goals[0]] = 0.0
        if np.array_equal(q_new, q):
            break
        q = q_new
    return q
