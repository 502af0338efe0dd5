"""When prelearning has converged (``prelearn.stop=auto``, docs/behaviour.md 4).

The CQ family uses two things from prelearning: ``Q_k``'s greedy policy (the G-variants act on it
wherever no augmented pair matches, and every method starts its multi-agent phase from it) and
``ER_k(s, a)``, the detector's expected rewards, each the mean of the last W rewards of ``(s, a)``.
So one agent's prelearning has converged when, at a check,

(a) the greedy actions of ``Q_k`` on the states the multi-agent phase relies on are those of the last
    ``stable_checks`` checks (more episodes stopped changing what the agent would do there) and lead
    to the goal.  In a maze those states are the greedy route from the agent's start, every cell one
    move or bump off it (an exploring move or a collision puts an agent there, and a G-variant agent
    then acts greedily), and the greedy routes back from there.  Cells further off take several
    exploring moves in a row to reach, and the thesis's own 10,000 episodes leave some of them
    without a greedy route to the goal (4 and 3 of ISR's 42 non-goal cells, seed 0), so asking it of
    every cell would never stop there.  In pursuit, where a local state is the offset to the target
    and stands for many placements, they are every visited offset, and the greedy route must reach
    the target from every placement that starts in one;
(b) every one of those greedy state-actions has a full window of W rewards, so the ``ER_k`` the
    detector compares against is a mean over as many rewards as the thesis's would be;
(c) the greedy route, followed with the game's own step, ends the episode within its cap
    (:mod:`deepcq.tabular.routes`, the check run after every prelearning): from the start in a maze,
    from every placement (or a fixed sample of them) in pursuit.  (a) implies it wherever the cap is
    at least the maze's cells (the thesis's games), so there it changes no stopping episode.

A check is a few array operations on the tables (pointer doubling on the greedy successor map), cheap
next to ``check_every`` episodes.
"""

from __future__ import annotations

import numpy as np

from deepcq.envs.game import Game
from deepcq.tabular import routes


def _follow(nxt: np.ndarray, steps: int) -> np.ndarray:
    """Where each entry of the successor map ``nxt`` is after at least ``steps`` steps (pointer doubling)."""
    done = 1
    while done < steps:
        nxt = nxt[nxt]
        done *= 2
    return nxt


def _states(game: Game, cell: np.ndarray, tgt: np.ndarray) -> np.ndarray:
    """Pursuit's local states of agents on ``cell`` with targets ``tgt`` (deepcq.envs.dynamics.local_state)."""
    rc = game.cell_rc
    return ((rc[tgt, 0] - rc[cell, 0] + game.height - 1) * (2 * game.width - 1)
            + rc[tgt, 1] - rc[cell, 1] + game.width - 1)


class Monitor:
    """The convergence test of one single-agent prelearning run, fed the tables at every check."""

    def __init__(self, single: Game, window: int, stable_checks: int):
        self.game, self.window, self.stable_checks = single, window, stable_checks
        self.previous: np.ndarray | None = None
        self.unchanged = 0  # consecutive checks at which the relevant greedy actions equalled the previous check's
        self.route_cells, self.route_targets = routes.placements(single)  # (c)
        if single.kind == "maze":
            self.goal, self.start = int(single.goals[0]), int(single.starts[0])
        else:
            n = single.n_cells
            cell, tgt = np.divmod(np.arange(n * n), n)
            keep = cell != tgt
            self.cell, self.tgt = cell[keep], tgt[keep]
            self.pair_state = _states(single, self.cell, self.tgt)

    def check(self, q: np.ndarray, count: np.ndarray) -> bool:
        """True when (a), (b) and (c) of the module's rule hold; ``q`` is ``[n_states, 4]``, ``count`` the
        rewards recorded per ``s * 4 + a`` (uncapped)."""
        policy = np.argmax(q, axis=1)  # the kernels' greedy: lowest index among the maxima
        states = self.relevant(policy, count.reshape(q.shape))
        same = (states is not None and self.previous is not None
                and np.array_equal(policy[states], self.previous[states]))
        self.unchanged = self.unchanged + 1 if same else 0
        self.previous = policy
        if states is None or self.unchanged < self.stable_checks:
            return False
        if not np.all(count.reshape(q.shape)[states, policy[states]] >= self.window):
            return False
        return bool(np.all(routes.holds(self.game, q, self.route_cells, self.route_targets)))

    def relevant(self, policy: np.ndarray, count: np.ndarray) -> np.ndarray | None:
        """The states whose greedy actions the multi-agent phase relies on, or None if the policy fails
        to lead there to the goal (target)."""
        g = self.game
        if g.kind == "maze":
            nxt = g.nbr[np.arange(g.n_cells), policy]
            nxt[self.goal] = self.goal
            ends = _follow(nxt, g.n_cells)
            route = [self.start]
            while ends[self.start] == self.goal and route[-1] != self.goal:
                route.append(int(nxt[route[-1]]))
            side = np.unique(g.nbr[route])  # one exploring move or bump off the route
            if ends[self.start] != self.goal or np.any(ends[side] != self.goal):
                return None
            on = np.zeros(g.n_cells, dtype=bool)
            cells = side
            while len(cells):  # the greedy routes back from there
                on[cells] = True
                cells = np.unique(nxt[cells[cells != self.goal]])
                cells = cells[~on[cells]]
            on[self.goal] = False
            return np.flatnonzero(on)
        visited = np.zeros(g.n_states, dtype=bool)
        visited[self.pair_state] = True
        visited &= count.sum(axis=1) > 0
        pairs = visited[self.pair_state]
        cell, tgt = self.cell[pairs], self.tgt[pairs]
        for _ in range(g.n_cells):  # pursuit: the target stands still; follow each placement's greedy route
            moving = cell != tgt
            if not moving.any():
                break
            cell = np.where(moving, g.nbr[cell, policy[_states(g, cell, tgt)]], cell)
        return None if np.any(cell != tgt) else np.flatnonzero(visited)
