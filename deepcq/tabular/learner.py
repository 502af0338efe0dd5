"""Tabular learners: prelearning, the CQ family and the baselines, driving the compiled loops.

One function per phase; a method is only a set of switches (:mod:`deepcq.methods`).  The compiled
loops return when a sparse table needs more rows; the driver grows it and lets them continue.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time

import numpy as np

from deepcq.detector import t_threshold
from deepcq.envs.game import Game
from deepcq.methods import Method
from deepcq.params import DEFAULT_MEMORY_LIMIT, Params, Prelearn
from deepcq.results import RECORD_FIELDS, Prelearned, TrialResult
from deepcq.checkpoint import CHUNK_MAX_S, NO_SLOT, Slot
from deepcq.tabular import convergence, kernels, sparse
from deepcq.tabular.settle import settle


#: prelearning episodes per compiled call under ``stop=fixed`` (Ctrl-C is seen between calls)
PRELEARN_CHUNK = 2_000


def prelearn(game: Game, params: Prelearn, seed: int, progress=None) -> Prelearned:
    """Each agent alone in its single-agent game (pursuit: one shared run, random placements).

    ``stop=fixed`` (the thesis) runs ``params.episodes`` in calls of :data:`PRELEARN_CHUNK`; ``auto`` runs chunks of
    ``check_every`` episodes on the same tables and random stream until :mod:`deepcq.tabular.convergence`
    says they have converged, at most ``episodes``.  Agents are prelearned one after the other, each
    stopping on its own tables; ``steps`` is padded with 0 past an agent's last episode
    (:attr:`Prelearned.episodes_run`).  ``progress(n)`` is called as episodes finish."""
    window = params.window
    runs = [game.single_agent(0)] if game.kind == "pursuit" else [game.single_agent(k) for k in range(game.n_agents)]
    kernels.seed_rng(seed)
    qs, ers, ns, steps = [], [], [], []
    for single in runs:
        q = np.zeros((game.n_states, 4))
        buf = np.zeros((game.n_states * 4, window))
        count = np.zeros(game.n_states * 4, dtype=np.int64)
        st = np.zeros(params.episodes, dtype=np.int64)
        if params.stop == "fixed":
            # in chunks: a compiled call cannot be interrupted, and Ctrl-C must not wait for millions of
            # episodes (the chunks continue the same tables and random stream: the same result)
            for at in range(0, params.episodes, PRELEARN_CHUNK):
                _prelearn_episodes(single, params, min(PRELEARN_CHUNK, params.episodes - at), q, buf, count, st[at:])
                if progress is not None:
                    progress(min(PRELEARN_CHUNK, params.episodes - at))
            if params.settle:
                settle(single, q, buf, count, params.gamma)
        else:
            monitor = convergence.Monitor(single, window, params.stable_checks)
            done = 0
            while done < params.episodes:
                chunk = min(params.check_every, params.episodes - done)
                _prelearn_episodes(single, params, chunk, q, buf, count, st[done:])
                done += chunk
                if progress is not None:
                    progress(chunk)
                if params.settle:  # the rule then reads the settled values (the walks go on from them)
                    settle(single, q, buf, count, params.gamma)
                if monitor.check(q, count):
                    break
            st = st[:done]
        seen = np.minimum(count, window)
        er = np.where(seen > 0, buf.sum(axis=1) / np.maximum(seen, 1), 0.0)  # unseen slots of buf are 0
        # a constant window's ER is exactly its value (the detector compares constant windows with ER
        # by equality; summing e.g. 0.1 twenty times leaves a rounding residue)
        filled = np.arange(window) < seen[:, None]
        constant = (seen > 0) & np.all(~filled | (buf == buf[:, :1]), axis=1)
        er = np.where(constant, buf[:, 0], er)
        qs.append(q)
        ers.append(er.reshape(game.n_states, 4))
        ns.append(seen.reshape(game.n_states, 4))
        steps.append(st)
    if game.kind == "pursuit":
        qs, ers, ns = qs * game.n_agents, ers * game.n_agents, ns * game.n_agents
    longest = max(len(st) for st in steps)
    steps = [np.pad(st, (0, longest - len(st))) for st in steps]
    return Prelearned(np.stack(qs), np.stack(ers), np.stack(ns), np.stack(steps))


def rng_state():
    """numba's global random stream (the compiled loops' ``np.random``), as a picklable value."""
    from numba import _helperlib

    return _helperlib.rnd_get_state(_helperlib.rnd_get_np_state_ptr())


def set_rng_state(state) -> None:
    from numba import _helperlib

    _helperlib.rnd_set_state(_helperlib.rnd_get_np_state_ptr(), state)


def _prelearn_episodes(single: Game, params: Prelearn, episodes: int, q, buf, count, steps_out) -> None:
    """``episodes`` more prelearning episodes on the tables (the random stream goes on where it was)."""
    start = int(single.starts[0]) if len(single.starts) else -1
    kernels.prelearn(single.nbr, single.cell_rc, single.height, single.width, start, int(single.goals[0]),
                     single.target, single.random_placement, single.rewards, single.max_steps,
                     episodes, params.epsilon, params.alpha, params.gamma, q, buf, count, steps_out)


def detector_inputs(params: Params, q0: np.ndarray, er: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """What the compiled loops' detector takes (docs/behaviour.md 5, "Detector"), for tables whose last
    three axes are agent, state and action: the prelearned ``Q0_k`` (a copy, since wU moves ``Q_k``; empty
    under the reward detector), the table the windows are tested against (``ER_k``, or zeros under the
    return detector) and the least effect (0 for the reward detector: the thesis's test alone)."""
    if params.detector == "reward":
        return np.zeros(q0.shape[:-3] + (0,) + q0.shape[-2:], q0.dtype), er, 0.0
    return q0.copy(), np.zeros_like(er), params.detector_effect


def _outputs(episodes: int, n: int):
    return (np.zeros(episodes, np.int64), np.zeros(episodes, np.bool_), np.zeros(episodes, np.int64),
            np.zeros((episodes, n)), np.zeros((episodes, n), np.int64))


class CQState:
    """The growing state of a CQ-family learner (rows of sparse tables allocated on demand)."""

    def __init__(self, game: Game, pre: Prelearned, window: int, capacity: int = 1024):
        n, S = game.n_agents, game.n_states
        self.q = pre.q.copy()
        self.er, self.er_n = pre.er, pre.er_n
        self.w1_buf = np.zeros((n, S * 4, window))
        self.w1_n = np.zeros((n, S * 4), dtype=np.int64)
        self.aug_keys, self.aug_rows = sparse.new_map(2 * capacity)
        self.aug_q = np.zeros((capacity, 4))
        self.aug_meta = np.zeros((capacity, 5), dtype=np.int64)  # agent, s_k, s_l, cause, episode
        self.aug_used = np.zeros(1, dtype=np.int64)
        self.aug_state_n = np.zeros((n, S), dtype=np.int64)
        self.aug_n = np.zeros(capacity, dtype=np.int64)  # updates per pair (partner=experienced); not a record
        self.w2_keys, self.w2_rows = sparse.new_map(2 * capacity)
        self.w2_buf = np.zeros((capacity, window))
        self.w2_n = np.zeros(capacity, dtype=np.int64)
        self.w2_used = np.zeros(1, dtype=np.int64)
        self.ep = np.zeros(kernels.EP_SIZE, dtype=np.int64)
        self.pos = np.zeros(n, dtype=np.int64)
        self.active = np.zeros(n, dtype=np.bool_)
        self.prev_s = np.zeros(n, dtype=np.int64)
        self.ret = np.zeros(n)

    def grow(self, status: int) -> None:
        """Double the rows of the table the loop reported full, and its key map with them."""
        if status == kernels.NEED_AUG_ROWS:
            self.aug_q = sparse.grow_rows(self.aug_q)
            self.aug_meta = sparse.grow_rows(self.aug_meta)
            self.aug_n = sparse.grow_rows(self.aug_n)
            while 2 * self.aug_q.shape[0] > self.aug_keys.shape[0]:
                self.aug_keys, self.aug_rows = sparse.grown(self.aug_keys, self.aug_rows)
        else:
            self.w2_buf = sparse.grow_rows(self.w2_buf)
            self.w2_n = sparse.grow_rows(self.w2_n)
            while 2 * self.w2_buf.shape[0] > self.w2_keys.shape[0]:
                self.w2_keys, self.w2_rows = sparse.grown(self.w2_keys, self.w2_rows)

    def augmented_pairs(self) -> np.ndarray:
        """``[rows, 5]``: agent, s_k, s_l, cause (1 collision, 2 waiting, 3 deadlock), episode opened."""
        return self.aug_meta[: self.aug_used[0]].copy()

    def tables(self) -> dict:
        used = self.aug_used[0]
        return {"q": self.q, "aug_pairs": self.augmented_pairs(), "aug_q": self.aug_q[:used].copy(),
                "er": self.er, "er_n": self.er_n}


@dataclasses.dataclass
class EpisodeTrace:
    """One multi-agent episode step by step (``kernels.cq_run``'s trace): ``cells[t]`` the agents' cells
    and the target (last column) before step ``t`` (``steps + 1`` rows); ``info[t, k]`` agent ``k``'s
    action (-1 once finished), its matches, and the agent and ``s_l`` of the pair it acted on (-1, -1:
    ``Q_k`` or exploration); ``reward[t, k]``."""

    cells: np.ndarray
    info: np.ndarray
    reward: np.ndarray

    @classmethod
    def empty(cls, n: int, max_steps: int) -> EpisodeTrace:
        return cls(np.full((max_steps + 1, n + 1), -1, np.int64), np.full((max_steps, n, 4), -1, np.int64),
                   np.zeros((max_steps, n)))

    def cut(self, steps: int) -> EpisodeTrace:
        return EpisodeTrace(self.cells[: steps + 1].copy(), self.info[:steps].copy(), self.reward[:steps].copy())


class CQLearner:
    """A CQ-family learner (docs/behaviour.md 5) on one game: its state and the compiled loop driving it."""

    def __init__(self, game: Game, method: Method, params: Params, pre: Prelearned, seed: int):
        if not method.prelearns:
            raise ValueError(f"{method.name} is not a CQ-family method")
        self.game, self.method, self.params = game, method, params
        self.state = CQState(game, pre, params.window)
        self.prelearned_q = pre.q  # escape=probe starts its probes from these
        self.det_q, self.det_mu, self.det_effect = detector_inputs(params, pre.q, self.state.er)
        self.t_crit = t_threshold(params.window, params.p_th)
        self.seed = seed
        self._seeded = False
        self.trace: EpisodeTrace | None = None  # set by train(trace_episode=...)

    def augment(self, k: int, s_k: int, s_l: int) -> None:
        """Open the pair ``(s_k, s_l)`` of agent ``k`` by hand (a copy of ``Q_k(s_k)``), as the detector would."""
        st = self.state
        if self.q_aug(k, s_k, s_l) is None:
            if st.aug_used[0] + 1 > st.aug_q.shape[0] or 2 * (st.aug_used[0] + 1) > st.aug_keys.shape[0]:
                st.grow(kernels.NEED_AUG_ROWS)
            kernels.augment(k, s_k, s_l, self.game.n_states, st.q, st.aug_keys, st.aug_rows, st.aug_q, st.aug_meta,
                             st.aug_used, st.aug_state_n, 0, -1)

    def q_aug(self, k: int, s_k: int, s_l: int) -> np.ndarray | None:
        """A view of ``Q_aug(s_k, s_l)`` of agent ``k``, or None if the pair is not augmented."""
        st = self.state
        row = sparse.lookup(st.aug_keys, st.aug_rows, kernels.aug_key(k, s_k, s_l, self.game.n_states))
        return None if row < 0 else st.aug_q[row]

    def capture(self) -> dict:
        """The learner's state for a checkpoint (references; saved at once): its tables and windows and
        numba's random stream."""
        return {"state": dict(vars(self.state)), "rng": rng_state(), "seeded": self._seeded}

    def restore(self, saved: dict) -> None:
        """Continue from :meth:`capture`'s ``saved`` (restored just before the loop goes on)."""
        self.state.__dict__.update(saved["state"])
        self._seeded = saved["seeded"]
        set_rng_state(saved["rng"])

    def train(self, episodes: int, chunk: int = 500, progress=None, trace_episode: int = -1, boundary=None,
              resume: dict | None = None, hold=contextlib.nullcontext) -> TrialResult:
        """Run ``episodes`` more episodes; returns their records.  With ``trace_episode`` (counted from
        the first of these), that episode is traced step by step into :attr:`trace`, with no change to
        the random draws or the records.  ``boundary(inner)``: called between chunks with this call's
        progress (``inner``, references; with the learner's :meth:`capture` it is a checkpoint), which
        ``resume`` continues from (the learner restored first); the chunk is halved while one takes
        over :data:`~deepcq.checkpoint.CHUNK_MAX_S` (chunks do not change a result).  ``hold()``:
        the context each chunk runs in (:meth:`~deepcq.checkpoint.Slot.atomic` holds Ctrl-C back)."""
        game, st = self.game, self.state
        trace = EpisodeTrace.empty(game.n_agents, game.max_steps if trace_episode >= 0 else 0)  # untraced: no rows
        if not self._seeded:
            kernels.seed_rng(self.seed)
            self._seeded = True
        n = game.n_agents
        if resume is None:
            out = _outputs(episodes, n)
            base = int(st.ep[kernels.EP_INDEX])
            st.ep[kernels.EP_INDEX] = 0
            used_before, done, spent = int(st.aug_used[0]), 0, 0.0
        else:
            out, base, used_before, done, spent = (resume[k] for k in ("out", "base", "used_before", "done", "spent"))
        start_cells = game.starts if len(game.starts) else np.zeros(n, np.int64)
        t0 = time.perf_counter() - spent
        while done < episodes:
            end = min(episodes, done + chunk)
            t_chunk = time.perf_counter()
            with hold():
                self._chunk(end, start_cells, out, trace_episode, trace)
            if progress is not None:
                progress(end - done)
            done = end
            if boundary is not None and done < episodes:
                if time.perf_counter() - t_chunk > CHUNK_MAX_S:
                    chunk = max(1, chunk // 2)
                boundary({"out": out, "base": base, "used_before": used_before, "done": done,
                          "spent": time.perf_counter() - t0})
        st.ep[kernels.EP_INDEX] = base + episodes
        # the loop numbers episodes from 0 within this call: make "episode opened" absolute
        st.aug_meta[used_before : st.aug_used[0], 4] += base
        if trace_episode >= 0:
            self.trace = trace.cut(int(out[0][trace_episode]))
        return TrialResult(*out, tables=st.tables(), wall_s=time.perf_counter() - t0)

    def _chunk(self, end: int, start_cells, out, trace_episode: int, trace: EpisodeTrace) -> None:
        """Episodes up to ``end`` (of this train call) in the compiled loop, growing tables as it asks."""
        game, method, params, st = self.game, self.method, self.params, self.state
        while True:
            status = kernels.cq_run(
                game.nbr, game.cell_rc, game.height, game.width, start_cells, game.goals, game.target,
                game.random_placement, game.rewards, game.max_steps,
                method.greedy, method.pessimistic, method.break_deadlock, method.update_unaugmented,
                params.epsilon, params.alpha, params.gamma, self.t_crit, end, params.partner_code,
                self.det_q, self.det_mu, self.det_effect, params.detector_radius,
                st.q, st.er, st.er_n, st.w1_buf, st.w1_n,
                st.aug_keys, st.aug_rows, st.aug_q, st.aug_meta, st.aug_used, st.aug_state_n, st.aug_n,
                st.w2_keys, st.w2_rows, st.w2_buf, st.w2_n, st.w2_used,
                st.ep, st.pos, st.active, st.prev_s, st.ret, *out,
                trace_episode, trace.cells, trace.info, trace.reward,
            )
            if status == kernels.FINISHED:
                break
            st.grow(status)


def run_cq(game: Game, method: Method, params: Params, pre: Prelearned, seed: int, episodes: int | None = None,
           chunk: int = 500, progress=None, slot: Slot = NO_SLOT) -> TrialResult:
    """The multi-agent phase of a CQ-family method (docs/behaviour.md 5); ``slot``: its checkpoints
    (:mod:`deepcq.checkpoint`; resumed from ``slot.state`` when it has one)."""
    episodes = params.budget("cq") if episodes is None else episodes
    learner = CQLearner(game, method, params, pre, seed)
    if params.escape == "probe":
        from deepcq.tabular.escape import train_with_probes

        return train_with_probes(learner, episodes, chunk=chunk, progress=progress, slot=slot)[0]
    saved = slot.state
    if saved is not None:
        learner.restore(saved["learner"])

    def boundary(inner: dict) -> None:
        slot.records(0, lambda: {f: o[: inner["done"]] for f, o in zip(RECORD_FIELDS, inner["out"])})
        slot.boundary(lambda: {"learner": learner.capture(), "train": inner}, lambda: {0: inner["done"]}, episodes)

    return learner.train(episodes, chunk=chunk, progress=progress, boundary=boundary if slot.active else None,
                         resume=saved["train"] if saved is not None else None, hold=slot.atomic)


def joint_table_shape(game: Game, family: str) -> tuple[int, ...]:
    """Table shape of a baseline: local states (independent) or joint states (JSQ, JSAQ)."""
    n = game.n_agents
    if family == "independent":
        return (n, game.n_states, 4)
    base = game.n_states if game.random_placement else game.n_cells
    if family == "jsq":
        return (n, base**n, 4)
    return (1, base**n, 4**n)


def check_memory(game: Game, family: str, memory_limit: int = DEFAULT_MEMORY_LIMIT) -> tuple[int, ...]:
    """Refuse, before allocating, a table larger than ``memory_limit`` bytes."""
    shape = joint_table_shape(game, family)
    need = table_bytes(game, family)
    if need > memory_limit:
        dims = [str(d) if d < 10**12 else f"{d:.3g}" for d in shape]
        raise MemoryError(
            f"{family} on {game.name} needs a {' x '.join(dims)} table = {_gib(need)} GiB, "
            f"over memory_limit {_gib(memory_limit)} GiB"
        )
    return shape


def table_bytes(game: Game, family: str) -> int:
    """Bytes of a baseline's float64 table (exact, however large)."""
    return 8 * int(np.prod(np.array(joint_table_shape(game, family), dtype=object)))


def _gib(n: int) -> str:
    x = n / 2**30
    return f"{x:.2f}" if x < 1e6 else f"{x:.3g}"


def run_baseline(game: Game, method: Method, params: Params, seed: int, episodes: int | None = None,
                 chunk: int = 500, progress=None, memory_limit: int = DEFAULT_MEMORY_LIMIT,
                 slot: Slot = NO_SLOT) -> TrialResult:
    """Independent, JSQ or JSAQ Q-learning from zero tables; ``slot``: its checkpoints (as :func:`run_cq`)."""
    episodes = params.budget(method.family) if episodes is None else episodes
    shape = check_memory(game, method.family, memory_limit)
    n = game.n_agents
    mode = {"independent": 0, "jsq": 1, "jsaq": 2}[method.family]
    start_cells = game.starts if len(game.starts) else np.zeros(n, np.int64)
    if slot.state is None:
        q, out, begin, spent = np.zeros(shape), _outputs(episodes, n), 0, 0.0
        kernels.seed_rng(seed)
    else:
        q, out, begin, spent = (slot.state[k] for k in ("q", "out", "begin", "spent"))
        set_rng_state(slot.state["rng"])
    t0 = time.perf_counter() - spent
    while begin < episodes:
        end = min(episodes, begin + chunk)
        t_chunk = time.perf_counter()
        with slot.atomic():
            kernels.baseline_run(game.nbr, game.cell_rc, game.height, game.width, start_cells, game.goals,
                                 game.target, game.random_placement, game.rewards, game.max_steps, mode, params.epsilon,
                                 params.alpha, params.gamma, begin, end, q, *out[:4])
        if progress is not None:
            progress(end - begin)
        begin = end
        if slot.active and begin < episodes:
            if time.perf_counter() - t_chunk > CHUNK_MAX_S:  # boundaries at least that often; same records
                chunk = max(1, chunk // 2)
            slot.records(0, lambda: {f: o[:begin] for f, o in zip(RECORD_FIELDS, out)})
            slot.boundary(lambda: {"q": q, "out": out, "begin": begin, "rng": rng_state(),
                                   "spent": time.perf_counter() - t0}, lambda: {0: begin}, episodes)
    wall = time.perf_counter() - t0
    return TrialResult(*out, tables={"q": q}, wall_s=wall)


def run_trial(game: Game, method: Method, params: Params, seed: int, pre: Prelearned | None = None, **kw) -> TrialResult:
    """One trial of any method; CQ-family methods need the prelearned tables ``pre``."""
    if method.prelearns:
        if pre is None:
            pre = prelearn(game, params.prelearn, seed)
        kw.pop("memory_limit", None)
        return run_cq(game, method, params, pre, seed, **kw)
    return run_baseline(game, method, params, seed, **kw)
