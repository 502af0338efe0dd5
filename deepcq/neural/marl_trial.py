"""One trial of a deep method (iql, vdn, qmix): TorchRL's collector over ``B`` copies of the game,
a replay buffer, the method's optimizer steps, and the episode records every method writes.

Budget (docs/deep_baselines_methods.md, "Budget"): episodes are counted over all ``B`` copies and
recorded in the order they finish (copies that finish on the same step in copy order). By
episodes (``backend.deep.frames: null``), the trial stops once ``episodes`` episodes have finished;
the copies' unfinished episodes are dropped. With a frame budget, it stops once ``frames`` joint
steps (summed over the copies) are spent and at least ``episodes`` episodes have finished, and the
records are the last ``episodes`` of them, so every trial has as many records as the runner expects.
"""

from __future__ import annotations

import copy
import time

import numpy as np
import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import RandomSampler

from deepcq.envs.game import Game
from deepcq.envs.torchrl_env import GridTorchEnv
from deepcq.methods import Method
from deepcq.neural.config import MLPConfig
from deepcq.neural.marl import A, build
from deepcq.neural.subnormals import flushing_subnormals
from deepcq.results import RECORD_FIELDS, TrialResult
from deepcq.checkpoint import NO_SLOT, Slot

#: the batch entries the losses read (observations are rebuilt from ``state_index`` by the networks)
REPLAY_KEYS = [(A, "state_index"), (A, "terminated"), (A, "action"), "terminated",
               ("next", A, "state_index"), ("next", A, "terminated"), ("next", A, "done"), ("next", A, "reward"),
               ("next", "reward"), ("next", "done"), ("next", "terminated")]


class EpisodeLog:
    """Per-copy running totals of the episodes under way, and the records of those that finished."""

    def __init__(self, copies: int, n_agents: int):
        self.steps = torch.zeros(copies, dtype=torch.int64)
        self.collisions = torch.zeros(copies, dtype=torch.int64)
        self.returns = torch.zeros(copies, n_agents, dtype=torch.float64)
        self.records: list[tuple] = []  # (steps, truncated, collisions, returns[n])
        self.frames: list[int] = []  # the trial's frames spent when each record's episode finished
        self.spent = 0

    def add(self, batch) -> int:
        """Fold a collector batch ``[B, T]`` in, step by step; returns how many episodes finished in it."""
        before = len(self.records)
        nxt = batch.get("next")
        reward = nxt.get((A, "reward")).squeeze(-1).to(torch.float64)  # [B, T, n]
        collided = nxt.get((A, "collisions")).sum(-1)  # [B, T]
        done = nxt.get("done").squeeze(-1)
        truncated = nxt.get("truncated").squeeze(-1)
        for t in range(batch.shape[1]):
            self.spent += batch.shape[0]
            self.steps += 1
            self.collisions += collided[:, t]
            self.returns += reward[:, t]
            for b in torch.nonzero(done[:, t]).flatten().tolist():
                self.records.append((int(self.steps[b]), bool(truncated[b, t]), int(self.collisions[b]),
                                     self.returns[b].tolist()))
                self.frames.append(self.spent)
                self.steps[b] = 0
                self.collisions[b] = 0
                self.returns[b] = 0.0
        return len(self.records) - before

    def curve(self) -> dict:
        """Every finished episode's steps and the frames spent when it finished (the records keep only
        the budget's last episodes): a learning curve against frames, for the trial's checkpoint."""
        return {"curve_steps": torch.tensor([r[0] for r in self.records], dtype=torch.int32),
                "curve_frames": torch.tensor(self.frames, dtype=torch.int64)}


def trial_result(records: list[tuple], n_agents: int, tables: dict, wall_s: float) -> TrialResult:
    """The records as every method's trial has them; no augmented pairs (the deep family has none)."""
    e = len(records)
    return TrialResult(
        steps=np.array([r[0] for r in records], np.int64), truncated=np.array([r[1] for r in records], np.bool_),
        collisions=np.array([r[2] for r in records], np.int64),
        returns=np.array([r[3] for r in records], np.float64).reshape(e, n_agents),
        augmented=np.zeros((e, n_agents), np.int64), tables=tables, wall_s=wall_s)


def cq_frames(game: Game, params, seed: int) -> int:
    """The fair budget (``backend.deep.frames: cq``): the frames tabular GPCQ spends on ``game`` with
    ``seed`` and the run's protocol, every single-agent prelearning step plus every joint step of its
    multi-agent phase (``params.budget("cq")`` episodes)."""
    from deepcq.methods import get_method
    from deepcq.tabular.learner import prelearn, run_cq

    pre = prelearn(game, params.prelearn, seed)
    return int(pre.steps.sum()) + int(run_cq(game, get_method("gpcq"), params, pre, seed).steps.sum())


def run_deep_batch(game: Game, method: Method, seeds: list[int], config: MLPConfig, episodes: int,
                   budgets: list[int | None], progress=None, slot: Slot = NO_SLOT, extra: dict | None = None):
    """The trials ``seeds`` of ``method`` (family ``deep``) on ``game``, trained together with the settings
    ``config.deep``; yields ``(i, TrialResult)`` as trial ``seeds[i]`` meets its budget.

    Each trial has its own networks (initialised from its seed), its own ``envs`` copies of the game
    (seeded from its seed), its own replay (sampled with a generator seeded from it) and its own frame
    budget (``budgets[i]`` frames, or None: ``episodes`` alone), epsilon schedule and exploration stream
    (:class:`deepcq.neural.marl.PerTrialGreedy`).  The copies of every trial are one env and one
    collector, and one loss trains all the networks (:mod:`deepcq.neural.seed_stack`).  A trial that has
    met its budget goes on learning with the others until the last one has (its results are those of
    when it met it).

    ``slot``: checkpoints after every collector batch (:func:`capture`, with ``extra`` beside it);
    resumed from ``slot.state`` when it has one, on a collector built anew whose env and carried
    observation are put back."""
    from deepcq.neural.learner import setup_torch

    deep, S, E = config.deep, len(seeds), config.deep.envs
    t0 = time.perf_counter()
    threads = torch.get_num_threads()
    # small networks: one thread is faster than several contending ones (docs/deep_baselines_methods.md)
    torch.set_num_threads(config.num_threads or 1)
    try:
        device = setup_torch(config, seeds[0])
        env = GridTorchEnv(game, batch_size=S * E, device=device, seed=seeds)
        by_frames = budgets[0] is not None
        # epsilon anneals in frames, or (budget by episodes, no anneal length given) in the episodes the
        # trial finishes; over the first third of the trial's budget
        anneal = [deep.anneal or max(1, (b if by_frames else episodes) // 3) for b in budgets]
        in_frames = by_frames or deep.anneal is not None
        parts = build(method.name, game.n_agents, game.n_states, env.full_action_spec[A, "action"], deep, anneal,
                      device, seeds=seeds)
        collector = Collector(env, parts.explore, frames_per_batch=S * E * deep.steps_per_batch, total_frames=-1,
                              auto_register_policy_transforms=False)
        replays = [ReplayBuffer(storage=LazyTensorStorage(deep.buffer_size, device=device), sampler=RandomSampler(),
                                batch_size=deep.batch_size, generator=torch.Generator().manual_seed(seed))
                   for seed in seeds]
        logs = [EpisodeLog(E, game.n_agents) for _ in seeds]
        loop = {"frames": 0, "updates": 0, "reported": [0] * S, "done": set(), "spent": 0.0}
        if slot.state is not None:
            loop = restore(slot.state["deep"], env, collector, parts, replays, logs)
        t0 = time.perf_counter() - loop["spent"]
        reported, done = loop["reported"], loop["done"]
        batches = iter(collector)
        with flushing_subnormals():
            try:
                while len(done) < S:
                    if slot.active:  # a consistent point: the last batch collected, learned from, reported
                        loop["spent"] = time.perf_counter() - t0
                        for s in range(S):
                            slot.records(s, lambda: _records(logs[s].records[:episodes], game.n_agents))
                        slot.boundary(lambda: {"deep": capture(loop, env, collector, parts, replays, logs),
                                               **(extra or {})},
                                      lambda: {s: reported[s] for s in range(S) if s not in done}, episodes)
                    met = []
                    with slot.atomic():
                        batch = next(batches)
                        # the team reward VDN and QMIX train on: the agents' rewards summed, in float64 as
                        # the env sums them (the env's one reward key is each agent's own)
                        team = batch.get(("next", A, "reward")).to(torch.float64).sum(-2).to(torch.float32)
                        batch.set(("next", "reward"), team)
                        loop["frames"] += batch.numel() // S  # each trial's
                        frames = loop["frames"]
                        finished = [logs[s].add(batch[s * E:(s + 1) * E]) for s in range(S)]
                        for s in range(S):
                            replays[s].extend(batch[s * E:(s + 1) * E].reshape(-1).select(*REPLAY_KEYS))
                        if len(replays[0]) >= deep.batch_size:
                            for _ in range(deep.updates_per_batch):
                                parts.train_step(torch.cat([r.sample() for r in replays]), deep.grad_clip)
                                loop["updates"] += 1
                        parts.greedy.step([batch.numel() // S] * S if in_frames else finished)
                        for s in range(S):
                            got = min(len(logs[s].records), episodes)
                            if progress is not None and got > reported[s]:
                                progress(got - reported[s])
                            reported[s] = got
                            if s not in done and got >= episodes and (not by_frames or frames >= budgets[s]):
                                done.add(s)
                                records = logs[s].records[-episodes:] if by_frames else logs[s].records[:episodes]
                                tables = {**parts.tables(s), "frames": torch.tensor(frames),
                                          "budget": torch.tensor(budgets[s] or 0),
                                          "updates": torch.tensor(loop["updates"]), **logs[s].curve()}
                                met.append((s, trial_result(records, game.n_agents, tables, time.perf_counter() - t0)))
                    yield from met
                slot.raise_if_interrupted()
            finally:
                collector.shutdown()
    finally:
        torch.set_num_threads(threads)


def _records(records: list[tuple], n_agents: int) -> dict:
    r = trial_result(records, n_agents, {}, 0.0)
    return {f: getattr(r, f) for f in RECORD_FIELDS}


#: the arrays of :class:`~deepcq.envs.torchrl_env.GridTorchEnv` that hold its copies' state
ENV_STATE = ("pos", "active", "target", "t", "status", "term_agent", "collided", "_start_pos", "_start_target")


def capture(loop: dict, env, collector, parts, replays, logs) -> dict:
    """A deep batch's state between collector batches (references: saved at once): the env's copies and
    placement streams, the observation the collector carries into its next batch and its counters, every
    network, target, optimiser, exploration module and stream, the replays with their generators, the
    episode logs, the loop's counters and torch's generator."""
    return {
        "loop": loop, "torch_rng": torch.get_rng_state(),
        "env": {k: getattr(env, k) for k in ENV_STATE}, "env_rngs": [g.bit_generator.state for g in env._rngs],
        "carrier": collector._carrier, "frames": collector._frames, "iter": collector._iter,
        "traj_pool": collector._traj_pool.state_dict() if collector.track_traj_ids else None,
        "loss": parts.loss.state_dict(), "explore": parts.explore.state_dict(),
        "optimizer": parts.optimizer.state_dict(), "greedy_streams": list(parts.greedy.states),
        "updater": {k: v for k, v in vars(parts.updater).items() if isinstance(v, (bool, int, float))},
        "replays": [r.state_dict() for r in replays], "logs": [dict(vars(log)) for log in logs],
    }


def restore(saved: dict, env, collector, parts, replays, logs) -> dict:
    """Put :func:`capture`'s ``saved`` back into a batch built anew with the same settings; returns the
    loop's counters."""
    for k in ENV_STATE:
        np.copyto(getattr(env, k), saved["env"][k])
    for g, state in zip(env._rngs, saved["env_rngs"]):
        g.bit_generator.state = state
    collector._carrier = saved["carrier"].clone()
    collector._frames, collector._iter = saved["frames"], saved["iter"]
    if saved["traj_pool"] is not None:
        collector._traj_pool.load_state_dict(saved["traj_pool"])
    parts.loss.load_state_dict(saved["loss"])
    parts.explore.load_state_dict(saved["explore"])
    parts.optimizer.load_state_dict(saved["optimizer"])
    parts.greedy.states[:] = [s.clone() for s in saved["greedy_streams"]]
    vars(parts.updater).update(saved["updater"])
    for r, state in zip(replays, saved["replays"]):
        r.load_state_dict(state)
    for log, state in zip(logs, saved["logs"]):
        vars(log).update({k: (v.clone() if isinstance(v, torch.Tensor) else copy.deepcopy(v)) for k, v in state.items()})
    torch.set_rng_state(saved["torch_rng"])
    loop = dict(saved["loop"])
    loop["reported"], loop["done"] = list(loop["reported"]), set(loop["done"])
    return loop


def run_deep_trial(game: Game, method: Method, seed: int, config: MLPConfig, episodes: int,
                   progress=None) -> TrialResult:
    """One trial of ``method`` (family ``deep``): a batch of one (:func:`run_deep_batch`), with the frame
    budget ``config.deep.frames`` (a number or None; ``cq`` is resolved by
    :func:`deepcq.neural.backend.run_deep_batch`)."""
    [(_, result)] = run_deep_batch(game, method, [seed], config, episodes, [config.deep.frames], progress)
    return result
