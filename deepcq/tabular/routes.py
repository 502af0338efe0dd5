"""Whether prelearning is enough: each agent's greedy route, alone, from its start to its goal.

The CQ family starts its multi-agent phase from the prelearned ``Q_k`` and its G-variants act on its
greedy policy wherever no augmented pair matches, so an agent whose greedy route from its start never
reaches the goal (within the episode cap) spends every episode at the cap, and nothing in the
multi-agent phase repairs that quickly on a large maze (issue 30: agent 4 of a 128 x 128 maze after the
thesis's 10,000 episodes).  :func:`failing` finds such agents on the prelearned tables and
:func:`warning` says in one line what to raise; ``prelearn.stop=auto``'s rule
(:mod:`deepcq.tabular.convergence`) asks the same of its tables before it stops.

A route is followed with the game's own step (:func:`deepcq.envs.dynamics.joint_step_into`, one agent)
and the learners' greedy choice (:func:`deepcq.tabular.kernels.greedy`: the lowest index among the
maxima, docs/behaviour.md), so it is the route an agent alone with epsilon 0 would take.  One agent
alone is deterministic and its state is its cell (pursuit: its cell, the target standing still), so a
route that has not ended after ``n_cells`` steps has entered a loop: a walk costs at most
``min(max_steps, n_cells)`` steps, a few milliseconds on a 256 x 256 maze.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from deepcq.envs.dynamics import joint_step_into, local_state
from deepcq.envs.game import Game
from deepcq.tabular.kernels import greedy

#: random-placement games: the placements checked (all of them when there are no more)
SAMPLE = 4096


@njit(cache=True)
def reaches(nbr, cell_rc, height, width, goal, rewards, max_steps, q, cells, targets):
    """For each start ``cells[i]`` (pursuit: with target ``targets[i]``; mazes: -1), whether the greedy
    route of ``q`` (``[n_states, 4]``) ends the episode within ``max_steps`` steps."""
    n = cells.shape[0]
    out = np.zeros(n, np.bool_)
    limit = min(max_steps, nbr.shape[0])  # alone and deterministic: after n_cells steps it loops
    goals = np.full(1, goal, np.int64)
    pos = np.empty(1, np.int64)
    active = np.empty(1, np.bool_)
    actions = np.empty(1, np.int64)
    new_pos = np.empty(1, np.int64)
    reward = np.empty(1)
    collided = np.empty(1, np.bool_)
    scratch_i = np.empty(1, np.int64)
    scratch_b = np.empty((4, 1), np.bool_)
    for i in range(n):
        pos[0] = cells[i]
        active[0] = True
        tgt = targets[i]
        for _ in range(limit):
            actions[0] = greedy(q[local_state(cell_rc, height, width, pos[0], tgt)])
            if joint_step_into(nbr, cell_rc, goals, tgt, rewards, pos, active, actions, new_pos, reward, collided,
                               scratch_i, scratch_b):
                out[i] = True
                break
    return out


def placements(game: Game) -> tuple[np.ndarray, np.ndarray]:
    """The starts (and targets) whose routes must hold for ``game``: each agent's start (a maze, or a
    pursuit pattern with its target); with random placements, :data:`SAMPLE` placements of one agent and
    the target on distinct cells (all of them where there are no more), drawn from a fixed stream so the
    check never touches the learners' random numbers."""
    if not game.random_placement:
        cells = game.starts.astype(np.int64)
        targets = np.full(len(cells), game.target if game.kind == "pursuit" else -1, np.int64)
        return cells, targets
    n = game.n_cells
    if n * (n - 1) <= SAMPLE:
        cell, tgt = np.divmod(np.arange(n * n, dtype=np.int64), n)
        keep = cell != tgt
        return cell[keep], tgt[keep]
    rng = np.random.default_rng(0)
    cell = rng.integers(0, n, SAMPLE)
    tgt = (cell + rng.integers(1, n, SAMPLE)) % n  # a distinct cell, uniformly
    return cell.astype(np.int64), tgt.astype(np.int64)


def holds(single: Game, q: np.ndarray, cells: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """:func:`reaches` on the single-agent game ``single`` (mazes: its one goal)."""
    goal = int(single.goals[0]) if single.kind == "maze" else -1
    return reaches(single.nbr, single.cell_rc, single.height, single.width, goal, single.rewards,
                   single.max_steps, np.ascontiguousarray(q, dtype=np.float64),
                   np.ascontiguousarray(cells, dtype=np.int64), np.ascontiguousarray(targets, dtype=np.int64))


def failing(game: Game, q: np.ndarray) -> tuple[list[int], int, int]:
    """The agents (0-based) whose prelearned greedy route (``q``: ``[n_agents, n_states, 4]``) does not
    reach their goal (target) within the episode cap, and for random placements how many of how many
    sampled placements fail (pursuit shares one table: then every agent or none)."""
    cells, targets = placements(game)
    if game.random_placement:
        ok = holds(game.single_agent(0), q[0], cells, targets)
        bad = int(np.count_nonzero(~ok))
        return (list(range(game.n_agents)) if bad else []), bad, len(ok)
    failed = [k for k in range(game.n_agents)
              if not holds(game.single_agent(k), q[k], cells[k : k + 1], targets[k : k + 1])[0]]
    return failed, len(failed), game.n_agents


def warning(game: Game, q: np.ndarray, episodes: int, stop: str) -> str | None:
    """One line naming the agents (1-based, as the single-agent games name them) whose greedy route
    fails and what to raise, or None when every route holds; ``episodes`` is the prelearning budget
    (under ``stop=auto`` the cap it ran to)."""
    failed, bad, of = failing(game, q)
    if not failed:
        return None
    if game.random_placement:
        who = f"the shared table's greedy route misses the target from {bad} of {of} sampled placements"
    else:
        names = ", ".join(str(k + 1) for k in failed)
        who = f"agent{'s' if len(failed) > 1 else ''} {names}: greedy route from the start misses the goal"
    fix = f"raise prelearn.episodes (e.g. prelearn.episodes={4 * episodes})"
    if stop == "fixed":
        fix += " or set prelearn.stop=auto"
    if game.kind == "maze":  # a cap below the shortest path: no prelearning can help
        from deepcq.envs.solve import single_agent_steps

        shortest = single_agent_steps(game)
        longest = max(shortest[k] for k in failed)
        if longest > game.max_steps:
            fix = f"raise max_steps to at least {longest} (the shortest path)"
    return (f"warning: prelearning of {game.name} is not enough after {episodes} episodes ({who} "
            f"within {game.max_steps} steps); {fix}")
