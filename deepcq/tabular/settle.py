"""Settled prelearning (``prelearn.settle=true``): ``Q_k`` as the values of the moves the agent has
tried, replayed until they settle, as Dyna-Q's planning steps replay a learned model (docs/behaviour.md 4,
"Settled prelearning").

Why: the G-variants act greedily on ``Q_k`` wherever no augmented pair matches, so an agent displaced
from its route (yielding to others, exploring inside a pair) relies on ``Q_k``'s greedy route from
wherever it ends up.  Prelearning's epsilon-0.8 walks try nearly every move of a 128 x 128 maze, but with
``alpha`` 0.1 the values of cells far from the start have not converged when the route from the start
has, and moves never tried keep Q-learning's initial 0, above every value that has been learned: on a
128 x 128 maze with 8 agents (prelearning stopped by ``auto``) the greedy route holds from only 3-37 %
of the cells, and an agent pushed a dozen cells off its route bumps into a wall or oscillates between two
cells until the episode cap (docs/scaling.md, "Coordination with many agents").

The single-agent maze is deterministic, so one try of ``(s, a)`` tells its outcome: the cell
``nbr[s, a]`` and the reward it recorded (the first entry of its reward window).  On the cells from
which a route of tried moves reaches the goal, the values are replayed, ``Q(s, a) := r + gamma max_b
Q(s', b)`` (the arriving move: ``r``), until nothing changes: what Q-learning converges to with ever more
episodes on those moves.  A move not tried there, or one into a cell with no such route, gets the
return of an episode that never arrives (``floor``: the costliest of the move and bump rewards for every
step up to the cap), so the greedy route from every such cell follows tried moves to the goal.  Cells
without a tried route keep their values; ``ER_k`` is not touched.  Mazes with costly moves only: in
pursuit a local state (the offset to the target) stands for many cells, so a move has no single outcome.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from deepcq.envs.dynamics import R_MOVE, R_WALL
from deepcq.envs.game import Game


@njit(cache=True)
def routed(nbr, goal, tried):
    """The cells from which a route of ``tried`` moves reaches ``goal`` (the goal itself included)."""
    n_states, n_actions = tried.shape
    on = np.zeros(n_states, np.bool_)
    on[goal] = True
    grew = True
    while grew:  # a few passes: each finds the cells one tried move before those already found, or more
        grew = False
        for s in range(n_states):
            if on[s]:
                continue
            for a in range(n_actions):
                if tried[s, a] and on[nbr[s, a]]:
                    on[s] = True
                    grew = True
                    break
    return on


@njit(cache=True)
def settle_values(q, nbr, goal, reward, tried, gamma, floor, max_sweeps):
    """Settle ``q`` in place on the routed cells (Gauss-Seidel sweeps, from ``floor`` up) until no value
    changes; returns the sweeps it took, or -1 if ``max_sweeps`` did not settle it."""
    n_states, n_actions = q.shape
    on = routed(nbr, goal, tried)
    for s in range(n_states):
        if on[s] and s != goal:
            q[s, :] = floor
    for sweep in range(max_sweeps):
        changed = False
        for s in range(n_states):
            if s == goal or not on[s]:
                continue
            for a in range(n_actions):
                nxt = nbr[s, a]
                if not tried[s, a] or not on[nxt]:
                    continue  # stays at floor
                target = reward[s, a]
                if nxt != goal:
                    best = q[nxt, 0]
                    for b in range(1, n_actions):
                        if q[nxt, b] > best:
                            best = q[nxt, b]
                    target += gamma * best
                if target != q[s, a]:
                    if abs(target - q[s, a]) > 1e-12 * (1.0 + abs(target)):  # discounted values creep
                        changed = True
                    q[s, a] = target
        if not changed:
            return sweep + 1
    return -1


def floor_value(single: Game) -> float:
    """The return of an episode that never arrives: the costliest of a move and a bump, every step to the cap."""
    return float(min(single.rewards[R_MOVE], single.rewards[R_WALL]) * single.max_steps)


def check_settles(game: Game) -> None:
    """One line when ``prelearn.settle`` cannot apply to ``game``."""
    if game.kind != "maze":
        raise ValueError(f"prelearn.settle=true needs a maze game, not {game.kind} {game.name!r} (a pursuit "
                         "state stands for many cells, so a tried move has no single outcome)")
    move, wall = game.rewards[R_MOVE], game.rewards[R_WALL]
    if not (move < 0 and wall < 0):
        raise ValueError(f"prelearn.settle=true needs costly moves (rewards.move and rewards.wall < 0), got "
                         f"{move:g} and {wall:g}")


def settle(single: Game, q: np.ndarray, reward_buf: np.ndarray, count: np.ndarray, gamma: float) -> int:
    """Settle one agent's ``q`` (``[n_states, 4]``, in place) on its single-agent maze ``single``, from the
    prelearning's reward windows (``reward_buf`` ``[n_states * 4, W]``) and counts; returns the sweeps.
    Undiscounted, the values settle within ``n_states + 1`` sweeps (Bellman-Ford from below); discounted
    ones then approach their fixpoint geometrically."""
    check_settles(single)
    tried = (count > 0).reshape(q.shape)
    reward = reward_buf[:, 0].reshape(q.shape)
    tail = 0 if gamma >= 1.0 else int(np.ceil(np.log(1e-13) / np.log(max(gamma, 1e-3))))
    sweeps = settle_values(q, single.nbr, int(single.goals[0]), reward, tried, float(gamma), floor_value(single),
                           single.n_states + 1 + tail)
    if sweeps < 0:  # costly moves rule a gaining cycle out; kept as a guard against a silent table
        raise ValueError(f"prelearn.settle: the values of {single.name!r} do not settle")
    return sweeps
