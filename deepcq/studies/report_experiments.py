"""The small experiments behind the results page's figures that are not reproduce cells
(:mod:`deepcq.studies.report` renders them): the pursuit patterns' evidence, the RMSE of prelearning against
epsilon (thesis Fig. 4.4) and the time per joint step (Fig. 4.9)."""

from __future__ import annotations

import numpy as np

from deepcq.envs.game import maze_game, pursuit_game
from deepcq.envs.solve import min_joint_steps, optimal_q
from deepcq.methods import get_method


def pursuit_patterns(ids=range(10)) -> list[dict]:
    """Per pursuit id: its agents, the minimum joint steps, and whether the agents collide when each
    follows its prelearned greedy single-agent policy (and in how many steps they finish)."""
    from deepcq.params import Prelearn
    from deepcq.tabular.learner import prelearn

    pre = prelearn(pursuit_game(0).single_agent(0), Prelearn(), 0)
    out = []
    for pid in ids:
        game = pursuit_game(pid)
        collide, steps = greedy_single_policies(game, pre.q[0])
        out.append({"id": pid, "agents": game.n_agents, "minimum": min_joint_steps(game), "collide": collide,
                    "steps": steps})
    return out


def greedy_single_policies(game, q, limit: int = 50):
    """Do the agents collide when each follows its prelearned greedy single-agent policy?"""
    from deepcq.envs.dynamics import joint_step

    pos, active = game.starts.copy(), np.ones(game.n_agents, bool)
    new_pos, rew, coll = np.zeros_like(pos), np.zeros(game.n_agents), np.zeros(game.n_agents, bool)
    collided = False
    for t in range(1, limit + 1):
        acts = np.array([int(np.argmax(q[game.state_of(c)])) for c in pos], dtype=np.int64)
        done = joint_step(game.nbr, game.cell_rc, game.goals, game.target, game.rewards, pos, active, acts, new_pos, rew, coll)
        collided |= bool(coll.any())
        if done:
            return collided, t
    return collided, None


def rmse_by_epsilon(episodes: int = 10_000, block: int = 100, seeds: int = 3):
    """Fig. 4.4: RMSE between prelearned Q and Q* (value iteration) against epsilon, over episodes."""
    from deepcq.tabular import kernels

    single = maze_game("tunnel_to_goal").single_agent(0)
    qstar = optimal_q(single)
    nonterminal = np.array([c != single.goals[0] for c in range(single.n_cells)])
    curves, steps = {}, {}
    for eps in np.round(np.arange(0.1, 1.01, 0.1), 1):
        runs, run_steps = [], []
        for seed in range(seeds):
            q = np.zeros((single.n_states, 4))
            buf, cnt = np.zeros((single.n_states * 4, 20)), np.zeros(single.n_states * 4, np.int64)
            st = np.zeros(block, np.int64)
            kernels.seed_rng(seed)
            curve, total, totals = [], 0, []
            for _ in range(episodes // block):
                kernels.prelearn(single.nbr, single.cell_rc, single.height, single.width, int(single.starts[0]),
                                 int(single.goals[0]), -1, False, single.rewards, single.max_steps, block, float(eps),
                                 0.1, 1.0, q, buf, cnt, st)
                curve.append(np.sqrt(np.mean((q[nonterminal] - qstar[nonterminal]) ** 2)))
                total += int(st.sum())
                totals.append(total)
            runs.append(curve)
            run_steps.append(totals)
        curves[float(eps)] = np.mean(runs, axis=0)
        steps[float(eps)] = np.mean(run_steps, axis=0)
    return curves, steps, block


def time_per_step(methods, game_name: str = "tunnel_to_goal", episodes: int = 3000) -> dict:
    """Fig. 4.9: microseconds per joint step of each method's multi-agent phase, measured here."""
    from deepcq.params import Params, Prelearn
    from deepcq.tabular.learner import prelearn, run_trial

    game = maze_game(game_name)
    params = Params(episodes=episodes)
    pre = prelearn(game, Prelearn(), 0)
    out = {}
    for m in methods:
        method = get_method(m)
        run_trial(game, method, params, 0, pre=pre, episodes=20)  # compile outside the timing
        r = run_trial(game, method, params, 1, pre=pre)
        out[m] = 1e6 * r.wall_s / r.steps.sum()
    return out
