"""Both backends take the same CQ steps from the same ``Q_k`` (issue 12, item 1): given the tabular
prelearned ``Q_k`` and ``ER_k``, the tabular loop and the neural (mlp) batched learner open the same
pairs, at the same episode and step, for the same cause.

Why a prefix of the openings must agree, and which one (docs/behaviour.md 5).  With GPCQ (G on) on a
maze (fixed starts, deterministic dynamics, docs/behaviour.md 2) and no wU (``Q_k`` never changes), a
step at which no playing agent has a match (step 1) takes every action greedily on ``Q_k`` (step 2)
and draws no random number; the joint step is then a function of the joint state, and the detector
(steps 3-4, no BD) a function of the rewards, ``ER_k`` and its windows.  So, by induction, up to the
first step at which some playing agent has a match, both backends play the same greedy trajectory
(every episode the same one, restarted from the starts) and open the same pairs at the same steps,
in the same order.  At the first matched step the matched agent draws its epsilon test from its
backend's generator (numba's global one in the tabular loop, the trial's xoshiro stream in the
neural one, :mod:`deepcq.streams`), and acts on ``Q_aug``, a float64 table there and trunk + offset
here, trained differently afterwards (docs/neural.md); from there on the runs may differ.  The
compared prefix is therefore *every opening strictly before the first matched step*; that step is
computed here from the rules: the greedy trajectory on ``Q_k`` replayed with the shared dynamics,
and the first step where an agent's ``(s_k, s_l)`` is among the pairs opened before it.

Recording the step of an opening: ``aug_meta`` holds the episode only.  The tabular loop returns
whenever its pair table cannot take one more step; sizing that table to exactly one step's room
makes it return right after every step that opened a pair, with the step in ``ep[EP_T]`` (growing a
table does not change a run: checked against a plain run).  The neural learner runs with
``train_every = 1``, one joint step per segment, its step likewise read after each segment;
training between steps only changes the augmented networks, which no step before the first match
reads (checked: its default ``train_every`` opens the same prefix).

The game cases: ISR (two agents deadlocked in episode 0), TunnelToGoal3 (three agents: all six
pairs open at one step), TunnelToGoal capped at 8 steps (the windows fill over 13 truncated
episodes, the pairs open at the last step of a truncated one), CIT capped at 15 (one pair after 38
episodes) and a small maze where one agent finishes first and the other plays on alone (39 whole
episodes before the first match, the agents' rewards differing).  Every compared opening is caused by
a reward below ``ER`` (cause 1): greedy agents never wait.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from deepcq.envs.dynamics import joint_step
from deepcq.envs.game import maze_game
from deepcq.methods import get_method
from deepcq.neural import MLPConfig, build_cq
from deepcq.neural import kernels as nk
from deepcq.params import Params, Prelearn
from deepcq.tabular import kernels as tk
from deepcq.tabular import sparse
from deepcq.tabular.learner import CQLearner, prelearn

torch.set_num_threads(1)
SEED = 0
EPISODES = 60  # tabular episodes run: enough for every case's first matched step
# the neural nets only carry the augmented trunks here (acting Q_k is overwritten): untrained and small
NET = dict(prelearn_episodes=0, hidden=(8,), batch_size=4, warmup=4)
# agent 0 (the drawing's 1) reaches its goal after 2 steps, agent 1 after 4, without meeting: agent 0's
# last move costs -1 where prelearning ended there (ER 0), and agent 1 plays on alone
AHEAD = """@name ahead
@goal 1 0,2
@goal 2 2,4
1..#.
###..
2....
"""
CASES = {  # name: (layout, max_steps, at least this many openings in the compared prefix)
    "isr": ("isr", 10_000, 2),
    "tunnel3": ("tunnel_to_goal3", 10_000, 6),
    "tunnel-truncated": ("tunnel_to_goal", 8, 2),
    "cit-truncated": ("cit", 15, 1),
    "one-finishes-first": (AHEAD, 10_000, 1),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    layout, max_steps, min_k = CASES[request.param]
    game = maze_game(layout, max_steps=max_steps)
    params = Params(prelearn=Prelearn(episodes=2000))
    return game, params, prelearn(game, params.prelearn, SEED), min_k


# -- the two backends, recording (episode, step, agent, s_k, s_l, cause) of every opening -----------

def tabular_openings(game, method, params, pre, episodes):
    """The tabular learner's own loop (``CQLearner.train``) with its pair table sized to one step's
    room, so that it returns after every step that opened a pair."""
    learner = CQLearner(game, method, params, pre, SEED)
    st = learner.state
    spare = game.n_agents ** 2 + game.n_agents  # what ``table_room`` keeps free for one step
    found = []

    def fit_rows():
        rows = int(st.aug_used[0]) + spare
        for name in ("aug_q", "aug_meta"):
            old = getattr(st, name)
            new = np.zeros((rows,) + old.shape[1:], old.dtype)
            new[: min(rows, len(old))] = old[:rows]
            setattr(st, name, new)
        while 2 * rows > st.aug_keys.shape[0]:
            st.aug_keys, st.aug_rows = sparse.grown(st.aug_keys, st.aug_rows)

    def record():
        for row in range(len(found), int(st.aug_used[0])):
            k, sk, sl, cause, e = (int(x) for x in st.aug_meta[row])
            found.append((e, int(st.ep[tk.EP_T]), k, sk, sl, cause))

    grow = st.grow

    def recording_grow(status):
        if status == tk.NEED_AUG_ROWS:
            record()
            fit_rows()
        else:
            grow(status)

    fit_rows()
    st.grow = recording_grow
    result = learner.train(episodes)
    record()  # the last step's openings, if any
    return found, result


class _Past(Exception):
    """Raised out of the neural learner's loop once it is past the compared steps."""


def neural_openings(game, method, params, pre, until, budget, q, train_every=1):
    """The neural learner (``BatchedCQ.train``) acting on ``q`` as ``Q_k``, one joint step per segment
    (``train_every = 1``), stopped after the segment that reaches step ``until = (episode, step)`` or
    the ``budget``-th joint step (a run that took as many steps to get there as the compared one has
    diverged from it; a perturbed one may never end an episode); returns its openings and its
    per-episode records up to there."""
    learner, _ = build_cq(game, method, params, SEED, MLPConfig(**NET, train_every=train_every), pre=pre)
    assert learner.q.shape == (1,) + q.shape
    learner.q[0] = q
    found, records, steps = [], {}, [0]
    act = learner.act

    def recording_act(episodes, out):
        before = int(learner.aug_used[0, 0])
        act(episodes, out)
        ep = learner.ep[0]
        for row in range(before, int(learner.aug_used[0, 0])):
            k, sk, sl, cause, e = (int(x) for x in learner.aug_meta[0, row])
            found.append((e, int(ep[nk.EP_T]), k, sk, sl, cause))
        records.update(zip(("steps", "truncated", "collisions", "returns"), (o[0] for o in out)))
        steps[0] += int(ep[nk.EP_SEG])
        if (int(ep[nk.EP_INDEX]), int(ep[nk.EP_T]) if ep[nk.EP_RUNNING] else 0) >= until or steps[0] >= budget:
            raise _Past

    learner.act = recording_act
    with pytest.raises(_Past):
        list(learner.train(until[0] + 1))
    return found, records


# -- the rules: the greedy trajectory and its first matched step --------------------------------

def greedy_episode(game, q):
    """One episode of every playing agent greedy on ``q`` from the starts (docs/behaviour.md 2, 5):
    the local states and playing flags before each step, and whether it ended (else truncated)."""
    n = game.n_agents
    pos, active = game.starts.astype(np.int64).copy(), np.ones(n, np.bool_)
    states, playing = [], []
    while True:
        states.append(pos.copy())  # a maze agent's local state is its cell
        playing.append(active.copy())
        actions = np.array([int(np.argmax(q[k, pos[k]])) if active[k] else 0 for k in range(n)], np.int64)
        done = joint_step(game.nbr, game.cell_rc, game.goals, game.target, game.rewards, pos, active, actions,
                          np.empty(n, np.int64), np.empty(n), np.empty(n, np.bool_))
        if done or len(states) >= game.max_steps:
            return states, playing, done


def first_matched_step(game, trajectory, openings, episodes):
    """``(episode, step)`` of the first step at which a playing agent ``k`` has a match: an other agent
    ``l`` with ``(s_k, s_l)`` opened at an earlier step (steps numbered from 1, as ``ep[EP_T]``)."""
    states, playing, _ = trajectory
    n = game.n_agents
    for e in range(episodes):
        for t, (s, act) in enumerate(zip(states, playing), start=1):
            open_now = {(k, sk, sl) for ee, tt, k, sk, sl, _ in openings if (ee, tt) < (e, t)}
            if any(act[k] and (k, s[k], s[l]) in open_now for k in range(n) for l in range(n) if l != k):
                return e, t
    raise AssertionError(f"no matched step in {episodes} episodes")


def _setup(game, params, pre):
    method = get_method("gpcq")
    assert method.greedy and not method.update_unaugmented and not method.break_deadlock
    assert not game.random_placement
    tab, tab_result = tabular_openings(game, method, params, pre, EPISODES)
    trajectory = greedy_episode(game, pre.q)
    first = first_matched_step(game, trajectory, tab, EPISODES)
    prefix = [o for o in tab if o[:2] < first]
    budget = first[0] * len(trajectory[0]) + first[1]  # joint steps up to the first matched step
    return method, tab, tab_result, trajectory, first, budget, prefix


def _q32(game, pre, trajectory):
    """The neural learner's float32 ``Q_k``: the tabular one cast, which must keep every greedy
    choice of the trajectory (a cast may merge near-ties elsewhere; those states are never visited)."""
    q = pre.q.astype(np.float32)
    states, playing, _ = trajectory
    for s, act in zip(states, playing):
        for k in range(game.n_agents):
            if act[k]:
                assert np.argmax(q[k, s[k]]) == np.argmax(pre.q[k, s[k]]), (k, s[k], pre.q[k, s[k]])
    return q


# -- the tests ----------------------------------------------------------------------------------

def test_both_backends_open_the_same_pairs_at_the_same_steps(case):
    game, params, pre, min_k = case
    method, tab, tab_result, trajectory, (e1, t1), budget, prefix = _setup(game, params, pre)
    assert len(prefix) >= min_k, (prefix, (e1, t1))
    # recording steps changed nothing: a plain tabular run opens the same pairs in the same episodes
    plain = CQLearner(game, method, params, pre, SEED).train(EPISODES).tables["aug_pairs"]
    assert [tuple(int(x) for x in row) for row in plain] == [(k, sk, sl, c, e) for e, _, k, sk, sl, c in tab]

    neu, neu_records = neural_openings(game, method, params, pre, (e1, t1), budget, _q32(game, pre, trajectory))
    assert [o for o in neu if o[:2] < (e1, t1)] == prefix
    # the whole episodes before the first matched one: both backends played the greedy trajectory
    states, _, ended = trajectory
    for f in ("steps", "truncated", "collisions", "returns"):
        assert np.array_equal(getattr(tab_result, f)[:e1], neu_records[f][:e1]), f
    assert (tab_result.steps[:e1] == len(states)).all() and (tab_result.truncated[:e1] == (not ended)).all()
    # the neural learner's default schedule (a training step every 8 joint steps) opens the same pairs
    neu8, _ = neural_openings(game, method, params, pre, (e1, t1), budget, _q32(game, pre, trajectory),
                              train_every=MLPConfig().train_every)
    assert [o[:1] + o[2:] for o in neu8[: len(prefix)]] == [o[:1] + o[2:] for o in prefix]


@pytest.mark.parametrize("perturbation", ["q_k", "window"])
def test_the_comparison_fails_when_the_neural_learner_acts_or_detects_differently(case, perturbation):
    """The same comparison with the neural learner perturbed, its openings differ: ``q_k``, the agent of
    the first compared opening prefers at that opening's ``s_k`` (a state on the trajectory, where it
    kept taking the action whose windows opened the pair) its runner-up action; ``window``, its
    detector's windows are one reward shorter (``p_th`` would not do: the windows of a deadlock are
    constant, significant at p = 0 whatever the threshold, docs/behaviour.md 5 step 3)."""
    game, params, pre, min_k = case
    method, _, _, trajectory, (e1, t1), budget, prefix = _setup(game, params, pre)
    q = _q32(game, pre, trajectory)
    neural_params = params
    if perturbation == "q_k":
        _, _, k, sk, _, _ = prefix[0]
        best = int(np.argmax(q[k, sk]))
        other = next(int(a) for a in np.argsort(-q[k, sk], kind="stable") if a != best)  # the runner-up
        q = q.copy()
        q[k, sk, other] = q[k, sk, best] + 1.0
    else:
        neural_params = dataclasses.replace(params, window=params.window - 1)
    neu, _ = neural_openings(game, method, neural_params, pre, (e1, t1), budget, q)
    assert neu[: len(prefix)] != prefix
