"""The reference planner of issue 31: prioritised planning with a space-time search, under the family's rules.

Why not a package.  The PIBT/LaCAM packages on the index (``pymapf`` 0.9.0 installs and runs,
``lacam-v0`` holds no solver, ``cuplan`` needs CUDA, ``cbs-mapf`` is CBS from 2020) all plan
classical MAPF: a "stay" action on every cell and agents that may leave their goal and come back.
Under the project's move rules (docs/behaviour.md 2; :mod:`deepcq.envs.mapf` lists how they differ
from POGEMA's) neither holds: an agent waits only by walking into an obstacle or the edge, and an
agent that steps on its goal has finished and stays there, blocking others.  Their plans do not
execute here (``pymapf``'s LaCAM and PIBT on a 16-agent held-out 20 x 20 maze episode: 11 steps off a
goal already reached and one wait on an open cell), so the reference is written for these rules.
Under them a random placement can be unsolvable (an agent whose only way out of a dead end crosses
its own goal, behind another's goal), which no planner can mend: one of 128 episodes at 8 agents.

The planner.  Agents are planned one after another in a priority order, each by a breadth-first
search in space and time (cell, t) against a reservation table of everyone planned before it:

* a vertex conflict (a reserved agent on the cell at t+1) and an edge conflict (a swap: the reserved
  agent on the target cell at t moves to our cell at t+1) are forbidden; following a moving agent is
  allowed, as the rules let it through;
* waiting is a wall bump, allowed only on a cell with an obstacle or the edge beside it;
* the own goal is terminal: it is entered once, at the end, and only at a time after every reserved
  agent's last visit of it; from then on it is reserved up to the cap (goals held after arrival,
  the family's rule 7, not POGEMA's disappearance);
* the search expands time layer by layer and prunes a state ``(c, t)`` with ``t + d(c) > cap``
  (``d`` the exact single-agent distance to the goal, the A* bound), so the first layer that reaches
  the goal gives the earliest arrival the reservations allow: the result of space-time A*.

An agent that cannot reach its goal within the cap is given a conflict-free path that avoids its
goal up to the cap (it still occupies cells).  The first order is by decreasing single-agent
distance; each next one moves the agents left away from their goals to the front (an agent with no
conflict-free path at all first of all), an order met before being shuffled (seeded), up to
``restarts`` more orders; the search stops at the first order that brings every agent home.

Per episode (:func:`evaluate`): CSR (every agent on its goal within the cap), per-agent success
share, sum of costs (each agent's arrival step; the cap for one that never arrives) and its lower
bound (the sum of single-agent shortest paths), after executing the plan through the project's own
dynamics (:func:`deepcq.envs.dynamics.joint_step_into`), which must reproduce it step for step.
``python -m deepcq.envs.planner --kind maze --size 20 --agents 8 16 32 --maps 128`` prints the
benchmark of POGEMA's maze setting on the family's held-out maps.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from numba import njit

from deepcq.envs.dynamics import joint_step_into
from deepcq.envs.game import Game
from deepcq.envs.solve import distances_from

DEFAULT_RESTARTS = 16


@njit(cache=True)
def _search(nbr, wait_ok, dist, start, goal, occ, last_use, horizon, to_goal, reach, parent, path_out):
    """One agent's space-time search against ``occ`` (agent id per [t, cell], -1 free).

    ``to_goal``: find the earliest arrival at ``goal`` (returns its step, -1 if none within the
    horizon); otherwise find any path up to the horizon that never enters ``goal`` (returns the
    horizon, -1 if none).  Writes the cells of steps ``0..end`` into ``path_out``.
    """
    n_cells = nbr.shape[0]
    for t in range(horizon + 1):
        for c in range(n_cells):
            reach[t, c] = False
    reach[0, start] = True
    end = -1
    for t in range(horizon):
        t1 = t + 1
        for c in range(n_cells):
            if not reach[t, c]:
                continue
            for a in range(5):
                if a < 4:
                    v = nbr[c, a]
                    if v == c:
                        continue
                else:
                    if not wait_ok[c]:
                        continue
                    v = c
                if reach[t1, v] or occ[t1, v] >= 0:
                    continue
                if v != c:
                    j = occ[t, v]
                    if j >= 0 and occ[t1, c] == j:
                        continue  # a swap with a reserved agent
                if v == goal:
                    if not to_goal or t1 <= last_use[goal]:
                        continue
                elif to_goal and t1 + dist[v] > horizon:
                    continue
                reach[t1, v] = True
                parent[t1, v] = c
        if to_goal and reach[t1, goal]:
            end = t1
            break
    if not to_goal:
        for c in range(n_cells):
            if reach[horizon, c]:
                end = horizon
                path_out[horizon] = c
                break
    else:
        if end >= 0:
            path_out[end] = goal
    if end < 0:
        return -1
    for t in range(end, 0, -1):
        path_out[t - 1] = parent[t, path_out[t]]
    return end


@njit(cache=True)
def _plan_order(nbr, wait_ok, dists, starts, goals, order, horizon, paths, arrival):
    """Plan every agent in ``order``; fills ``paths [n, horizon+1]`` and ``arrival`` (-1: not home).
    Returns -1, or the index in ``order`` of the first agent without any conflict-free path (the
    agents after it are left unplanned)."""
    n = starts.shape[0]
    n_cells = nbr.shape[0]
    occ = np.full((horizon + 1, n_cells), -1, dtype=np.int32)
    last_use = np.full(n_cells, -1, dtype=np.int64)
    reach = np.zeros((horizon + 1, n_cells), dtype=np.bool_)
    parent = np.zeros((horizon + 1, n_cells), dtype=np.int64)
    path = np.zeros(horizon + 1, dtype=np.int64)
    for i in range(n):
        k = order[i]
        end = _search(nbr, wait_ok, dists[k], starts[k], goals[k], occ, last_use, horizon, True, reach, parent, path)
        arrival[k] = end
        if end < 0:
            end = _search(nbr, wait_ok, dists[k], starts[k], goals[k], occ, last_use, horizon, False, reach, parent, path)
            if end < 0:
                return i
        for t in range(horizon + 1):
            c = path[t] if t <= end else goals[k]
            paths[k, t] = c
            occ[t, c] = k
            if t > last_use[c]:
                last_use[c] = t
    return -1


@dataclasses.dataclass
class Plan:
    """A joint plan: ``paths[k, t]`` the cell of agent ``k`` at step ``t`` (``0..horizon``; after
    arrival its goal), ``arrival[k]`` its arrival step or -1."""

    paths: np.ndarray
    arrival: np.ndarray
    order: np.ndarray
    orders_tried: int
    complete: bool  # every agent has a conflict-free path (home or not)

    @property
    def n_home(self) -> int:
        return int((self.arrival >= 0).sum())


def _check_game(game: Game) -> None:
    if game.kind != "maze" or game.random_placement:
        raise ValueError(f"planner: game {game.name!r} is not a maze with fixed starts and goals; the planner takes "
                         "mapf.episode_game(...) or any maze game")
    if len(set(game.goals.tolist())) != len(game.goals):
        raise ValueError(f"planner: game {game.name!r} has shared goals; the planner needs one goal per agent")
    if np.any(game.starts == game.goals):
        raise ValueError(f"planner: game {game.name!r} has an agent starting on its goal")


def wait_cells(game: Game) -> np.ndarray:
    """``bool [n_cells]``: cells where an agent can wait (an obstacle or the edge beside it)."""
    return (game.nbr == np.arange(game.n_cells)[:, None]).any(axis=1)


def plan(game: Game, max_steps: int | None = None, restarts: int = DEFAULT_RESTARTS, seed: int = 0,
         order=None) -> Plan:
    """Prioritised planning of ``game`` within ``max_steps`` (default: the game's cap).

    The first order is ``order`` (a permutation of the agents), by default by decreasing
    single-agent distance.  After an order that leaves agents
    away from their goals, the next one moves them to the front (an agent with no conflict-free
    path at all goes first of all), keeping the others' order; an order met before is shuffled
    instead (seeded by ``seed``).  At most ``1 + restarts`` orders; the best plan is kept (most
    agents home, then the lowest sum of costs).  When no order gives every agent a conflict-free
    path, the plan keeps every agent on its start (``Plan.complete`` False) and executing it
    collides.
    """
    _check_game(game)
    horizon = game.max_steps if max_steps is None else max_steps
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"planner: max_steps must be a positive integer, got {max_steps!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 0:
        raise ValueError(f"planner: restarts must be an integer >= 0, got {restarts!r}")
    horizon = int(horizon)
    n = game.n_agents
    dists = np.stack([distances_from(game, int(g)) for g in game.goals]).astype(np.int64)
    alone = dists[np.arange(n), game.starts]
    wait_ok = wait_cells(game)
    rng = np.random.default_rng([seed, n, int(game.starts.sum()), int(game.goals.sum())])
    if order is None:
        order = np.argsort(-alone, kind="stable")
    elif sorted(np.asarray(order).tolist()) != list(range(n)):
        raise ValueError(f"planner: order must be a permutation of 0..{n - 1}, got {order!r}")
    order = np.asarray(order, dtype=np.int64).copy()
    seen = set()
    best = None
    tried = 0
    for tried in range(1, restarts + 2):
        seen.add(order.tobytes())
        paths = np.zeros((n, horizon + 1), dtype=np.int64)
        arrival = np.full(n, -1, dtype=np.int64)
        stuck = _plan_order(game.nbr, wait_ok, dists, game.starts, game.goals, order, horizon, paths, arrival)
        if stuck < 0:
            home = int((arrival >= 0).sum())
            soc = int(np.where(arrival >= 0, arrival, horizon).sum())
            if best is None or (home, -soc) > (best[0], -best[1]):
                best = (home, soc, Plan(paths, arrival, order.copy(), tried, True))
            if home == n:
                break
            late = np.isin(order, np.flatnonzero(arrival < 0))
            order = np.concatenate([order[late], order[~late]])
        else:
            order = np.concatenate([order[stuck:stuck + 1], order[:stuck], order[stuck + 1:]])
        if order.tobytes() in seen:
            order = rng.permutation(order)
    if best is None:
        paths = np.repeat(game.starts[:, None], horizon + 1, axis=1)
        return Plan(paths, np.full(n, -1, dtype=np.int64), order, tried, False)
    best[2].orders_tried = tried
    return best[2]


def plan_problems(game: Game, paths: np.ndarray) -> list[str]:
    """Everything that makes ``paths`` invalid under the family's rules ([] when valid): a vertex or
    edge conflict, a step that is not a move nor a wall-bump wait, an agent leaving its goal or
    passing over it."""
    problems = []
    n, steps = paths.shape
    wait_ok = wait_cells(game)
    if not np.array_equal(paths[:, 0], game.starts):
        problems.append("paths do not begin at the starts")
    for t in range(steps):
        cells, counts = np.unique(paths[:, t], return_counts=True)
        for c in cells[counts > 1]:
            problems.append(f"vertex conflict at step {t} on cell {int(c)}: agents {np.flatnonzero(paths[:, t] == c).tolist()}")
    for t in range(steps - 1):
        u, v = paths[:, t], paths[:, t + 1]
        for k in range(n):
            if u[k] == game.goals[k]:
                if v[k] != u[k]:
                    problems.append(f"agent {k} leaves its goal at step {t}")
                continue
            if v[k] == u[k]:
                if not wait_ok[u[k]]:
                    problems.append(f"agent {k} waits at step {t} on cell {int(u[k])}, which has no wall to bump into")
            elif v[k] not in game.nbr[u[k]]:
                problems.append(f"agent {k} jumps from cell {int(u[k])} to {int(v[k])} at step {t}")
        moved = u != v
        for i in np.flatnonzero(moved):
            for j in np.flatnonzero(moved & (u == v[i]) & (v == u[i])):
                if i < j:
                    problems.append(f"edge conflict (swap) of agents {i} and {j} at step {t}")
    return problems


def plan_actions(game: Game, paths: np.ndarray) -> np.ndarray:
    """``int64 [steps, n]``: the actions that follow ``paths`` (a wait is the first wall bump)."""
    n, steps = paths.shape
    actions = np.zeros((steps - 1, n), dtype=np.int64)
    for t in range(steps - 1):
        for k in range(n):
            u, v = paths[k, t], paths[k, t + 1]
            hits = np.flatnonzero(game.nbr[u] == v)
            actions[t, k] = hits[0] if len(hits) else 0
    return actions


def execute(game: Game, paths: np.ndarray) -> dict:
    """Play ``paths`` through the project's dynamics: the arrival step of each agent (-1: never), the
    steps played, whether every step went as planned, and the collisions met."""
    n, steps = paths.shape
    actions = plan_actions(game, paths)
    pos = game.starts.copy()
    active = pos != game.goals
    arrival = np.where(active, -1, 0).astype(np.int64)
    new_pos = np.empty(n, dtype=np.int64)
    reward = np.empty(n, dtype=np.float64)
    collided = np.zeros(n, dtype=np.bool_)
    scratch_i = np.empty(n, dtype=np.int64)
    scratch_b = np.empty((4, n), dtype=np.bool_)
    as_planned, collisions, played = True, 0, 0
    for t in range(min(steps - 1, game.max_steps)):
        was_active = active.copy()
        done = joint_step_into(game.nbr, game.cell_rc, game.goals, game.target, game.rewards, pos, active,
                               actions[t], new_pos, reward, collided, scratch_i, scratch_b)
        played = t + 1
        collisions += int(collided.sum())
        arrival[was_active & (pos == game.goals)] = t + 1
        if not np.array_equal(pos, paths[:, t + 1]):
            as_planned = False
        if done:
            break
    return {"arrival": arrival, "steps": played, "as_planned": as_planned, "collisions": collisions}


def evaluate(game: Game, restarts: int = DEFAULT_RESTARTS, seed: int = 0) -> dict:
    """Plan and execute one episode: CSR, per-agent success, sum of costs, its lower bound, wall time."""
    t0 = time.perf_counter()
    p = plan(game, restarts=restarts, seed=seed)
    wall = time.perf_counter() - t0
    if p.complete:
        run = execute(game, p.paths)
    else:  # no order gave every agent a conflict-free path: nothing valid to execute, nobody home
        run = {"arrival": np.full(game.n_agents, -1, dtype=np.int64), "as_planned": True, "collisions": 0}
    arrival = run["arrival"]
    home = arrival >= 0
    lower = int(sum(int(distances_from(game, int(s))[g]) for s, g in zip(game.starts, game.goals)))
    soc = int(np.where(home, arrival, game.max_steps).sum())
    return {"csr": float(home.all()), "agent_success": float(home.mean()), "soc": soc, "lower_bound": lower,
            "soc_ratio": soc / lower, "makespan": int(arrival.max()) if home.all() else -1,
            "complete": p.complete, "as_planned": run["as_planned"], "collisions": run["collisions"],
            "orders_tried": p.orders_tried,
            "wall_s": wall}


def benchmark(kind: str = "maze", size: int = 20, n_agents: int = 8, n_maps: int = 128, split: str = "held_out",
              episode_seed: int = 0, max_steps: int = 128, restarts: int = DEFAULT_RESTARTS) -> dict:
    """The planner on one episode of each of ``n_maps`` maps of a setting: means of :func:`evaluate`
    (the SoC ratio also over the solved episodes alone)."""
    from deepcq.envs import mapf

    rows = [evaluate(mapf.episode_game(m, pl, max_steps=max_steps), restarts=restarts, seed=episode_seed)
            for m, pl in mapf.episodes(kind, size, n_agents, n_maps, split, episode_seed)]
    solved = [r for r in rows if r["csr"] == 1.0]
    return {"kind": kind, "size": size, "n_agents": n_agents, "maps": len(rows),
            "csr": float(np.mean([r["csr"] for r in rows])),
            "agent_success": float(np.mean([r["agent_success"] for r in rows])),
            "soc_ratio": float(np.mean([r["soc_ratio"] for r in rows])),
            "soc_ratio_solved": float(np.mean([r["soc_ratio"] for r in solved])) if solved else float("nan"),
            "incomplete": sum(not r["complete"] for r in rows),
            "as_planned": all(r["as_planned"] for r in rows), "collisions": sum(r["collisions"] for r in rows),
            "plan_s": float(sum(r["wall_s"] for r in rows))}


def main(argv=None) -> None:
    from deepcq.envs import mapf

    ap = argparse.ArgumentParser(prog="python -m deepcq.envs.planner", description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="maze", choices=mapf.KINDS)
    ap.add_argument("--size", type=int, default=20)
    ap.add_argument("--agents", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--maps", type=int, default=128)
    ap.add_argument("--split", default="held_out", choices=mapf.SPLITS)
    ap.add_argument("--episode-seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=mapf.DEFAULT_MAX_STEPS)
    ap.add_argument("--restarts", type=int, default=DEFAULT_RESTARTS)
    args = ap.parse_args(argv)
    try:
        print(f"{'setting':26} {'CSR':>6} {'agent':>6} {'SoC/LB':>7} {'solved':>7} {'plan s':>7} {'incomplete':>10}  "
              "executed as planned")
        for n in args.agents:
            r = benchmark(args.kind, args.size, n, args.maps, args.split, args.episode_seed, args.max_steps, args.restarts)
            print(f"{args.kind} {args.size}x{args.size} {n:>2} agents x{r['maps']:<4} {r['csr']:>6.3f} "
                  f"{r['agent_success']:>6.3f} {r['soc_ratio']:>7.3f} {r['soc_ratio_solved']:>7.3f} {r['plan_s']:>7.1f} "
                  f"{r['incomplete']:>10}  "
                  f"{r['as_planned']} ({r['collisions']} collisions)")
    except ValueError as exc:
        ap.exit(2, f"error: {exc}\n")


if __name__ == "__main__":
    main()
