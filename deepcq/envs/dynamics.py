"""The joint move resolution of docs/behaviour.md sections 2 and 3, written once over plain arrays.

These functions are compiled by numba and called both by the environments (one step at a time,
from Python) and from inside the tabular training kernels, so every consumer sees the same rules.

Conventions: cells are indexed ``0..n_cells-1``; ``nbr[c, a]`` is the cell reached from ``c`` with
action ``a`` (``c`` itself when a wall is in the way); ``goals[i]`` is agent ``i``'s goal cell or
``-1`` (pursuit); ``target`` is the pursuit target's cell or ``-1`` (mazes).  ``rewards`` holds
``(move, wall, collision, goal)``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

R_MOVE, R_WALL, R_COLLISION, R_GOAL = 0, 1, 2, 3


@njit(cache=True, inline="always")
def _shares_goal(goals, i, j, cell):
    """Agents ``i`` and ``j`` may both stand on ``cell``: it is the goal of both."""
    return goals[i] == cell and goals[j] == cell


@njit(cache=True, inline="always")
def resolve_moves(nbr, goals, target, pos, active, actions, new_pos, collided, bumped, prop, moving, stopped):
    """Resolve one simultaneous move of all agents (docs/behaviour.md 2, rules 1-6).

    Writes the resulting cells into ``new_pos``; ``collided[i]`` is set for every agent that takes
    the collision penalty (movers that were stopped and playing agents they ran into), ``bumped[i]``
    for playing agents that hit a wall.  Agents with ``active[i] == False`` (finished) stay put and
    block others unless they stand on a goal the mover shares.
    """
    n = pos.shape[0]
    for i in range(n):
        moving[i] = False
        stopped[i] = False
        collided[i] = False
        bumped[i] = False
        new_pos[i] = pos[i]
        if active[i]:
            p = nbr[pos[i], actions[i]]
            prop[i] = p
            if p == pos[i]:
                bumped[i] = True  # rule 1/3: a wall bump keeps the agent on its cell
                stopped[i] = True
            else:
                moving[i] = True
        else:
            prop[i] = pos[i]
            stopped[i] = True
    # rule 4 (same target cell) and rule 5 (swap); the target of pursuit counts as a stayer.
    for i in range(n):
        if not moving[i]:
            continue
        if prop[i] == target:
            collided[i] = True
        for j in range(i + 1, n):
            if not moving[j]:
                continue
            if prop[i] == prop[j] and not _shares_goal(goals, i, j, prop[i]):
                collided[i] = True
                collided[j] = True
            elif prop[i] == pos[j] and prop[j] == pos[i]:
                collided[i] = True
                collided[j] = True
    for i in range(n):
        if collided[i]:
            stopped[i] = True
    # rule 6: movers into the cell of an agent that stays, resolved until stable (chains).
    changed = True
    while changed:
        changed = False
        for i in range(n):
            if not moving[i] or stopped[i]:
                continue
            for j in range(n):
                if j != i and stopped[j] and pos[j] == prop[i] and not _shares_goal(goals, i, j, prop[i]):
                    stopped[i] = True
                    collided[i] = True
                    if active[j]:
                        collided[j] = True
                    changed = True
                    break
    for i in range(n):
        if moving[i] and not stopped[i]:
            new_pos[i] = prop[i]


@njit(cache=True, inline="always")
def touching(cell_rc, cell, target):
    """Pursuit: the agent on ``cell`` is adjacent (Manhattan distance 1) to the target."""
    d = abs(cell_rc[cell, 0] - cell_rc[target, 0]) + abs(cell_rc[cell, 1] - cell_rc[target, 1])
    return d == 1


@njit(cache=True)
def joint_step(nbr, cell_rc, goals, target, rewards, pos, active, actions, new_pos, step_reward, collided):
    """One joint step with rewards and termination (docs/behaviour.md 2 rules 7-8, and 3).

    ``pos`` and ``active`` are updated in place (agents reaching their goal stop playing);
    ``step_reward[i]`` gets agent ``i``'s reward (0 for agents that did not act); returns True when
    the episode ended (every agent on its goal; pursuit: every agent touching the target).
    """
    n = pos.shape[0]
    return joint_step_into(nbr, cell_rc, goals, target, rewards, pos, active, actions, new_pos, step_reward, collided,
                           np.empty(n, dtype=np.int64), np.empty((4, n), dtype=np.bool_))


@njit(cache=True, inline="always")
def joint_step_into(nbr, cell_rc, goals, target, rewards, pos, active, actions, new_pos, step_reward, collided,
                    scratch_int, scratch_bool):
    """:func:`joint_step` with caller-provided scratch (``int64[n]``, ``bool[4, n]``) for hot loops."""
    n = pos.shape[0]
    bumped = scratch_bool[0]
    acted = scratch_bool[3]
    resolve_moves(nbr, goals, target, pos, active, actions, new_pos, collided, bumped, scratch_int,
                  scratch_bool[1], scratch_bool[2])
    for i in range(n):
        acted[i] = active[i]
    for i in range(n):
        if not acted[i]:
            step_reward[i] = 0.0
        elif collided[i]:
            step_reward[i] = rewards[R_COLLISION]
        elif bumped[i]:
            step_reward[i] = rewards[R_WALL]
        else:
            step_reward[i] = rewards[R_MOVE]
    done = True
    if target >= 0:  # pursuit
        for i in range(n):
            if touching(cell_rc, new_pos[i], target):
                step_reward[i] = rewards[R_GOAL]
            else:
                done = False
    else:
        for i in range(n):
            if new_pos[i] != goals[i]:
                done = False
        if done:
            for i in range(n):
                if acted[i]:
                    step_reward[i] = rewards[R_GOAL]
        else:
            for i in range(n):
                if acted[i] and new_pos[i] == goals[i]:
                    active[i] = False
    if done:
        for i in range(n):
            active[i] = False
    for i in range(n):
        pos[i] = new_pos[i]
    return done


@njit(cache=True, inline="always")
def local_state(cell_rc, height, width, cell, target):
    """The agent's local state: its cell (mazes) or its offset to the target (pursuit)."""
    if target < 0:
        return cell
    dy = cell_rc[target, 0] - cell_rc[cell, 0] + height - 1
    dx = cell_rc[target, 1] - cell_rc[cell, 1] + width - 1
    return dy * (2 * width - 1) + dx
