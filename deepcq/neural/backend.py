"""The mlp backend's entry points, which :mod:`deepcq.backends` registers as the ``mlp`` backend
(re-exported by :mod:`deepcq.neural`): prelearned ``Q_k`` networks (cached), the CQ family's trials
trained together, and one trial of any method.  See docs/neural.md."""

from __future__ import annotations

import dataclasses
import hashlib
import time
from pathlib import Path

import numpy as np
import torch

from deepcq import io as dio
from deepcq.envs.game import Game
from deepcq.methods import Method
from deepcq.neural.config import MLPConfig
from deepcq.params import Params
from deepcq.prelearning import game_digest, warn_damaged_cache
from deepcq.results import Prelearned, TrialResult
from deepcq.checkpoint import NO_SLOT, Slot
from deepcq.tabular.learner import prelearn

__all__ = ["PrelearnedNets", "run_trial", "run_batch", "run_baseline_batch", "build_baseline_batch", "run_deep_batch",
           "build_cq", "build_batch", "prelearned_nets", "cached_prelearned_nets"]


@dataclasses.dataclass
class PrelearnedNets:
    """Prelearned ``Q_k`` of every agent (state dicts), the steps per prelearning episode and each
    agent's prelearning replay (see :func:`deepcq.neural.learner.prelearn_nets`)."""

    nets: list[dict]
    steps: np.ndarray
    replay: list[torch.Tensor]


def prelearned_nets(game: Game, params: Params, config: MLPConfig, seed: int,
                    pre: Prelearned | None = None) -> PrelearnedNets:
    """Every agent's ``Q_k``: by DQN at the prelearning epsilon (docs/behaviour.md 4; ``prelearn_mode: dqn``,
    compiled or with torch as ``prelearn_engine`` says) or regressed on the tabular prelearned table ``pre.q`` (``fit``; ``pre`` is prelearned with ``seed``
    when not given), whose replay is then the maze's model transitions (:mod:`deepcq.neural.fit`)."""
    from deepcq.neural import kernels
    from deepcq.neural.learner import prelearn_nets, setup_torch
    from deepcq.neural.nets import features

    device = setup_torch(config, seed)
    kernels.seed_rng(seed)
    if config.prelearn_mode == "fit":
        from deepcq.neural.fit import fit_q_nets, model_transitions

        pre = prelearn(game, params.prelearn, seed) if pre is None else pre
        nets, _ = fit_q_nets(game, pre.q, config, config.fit_steps, device)
        return PrelearnedNets(nets, np.asarray(pre.steps), model_transitions(game, pre.er, pre.er_n))
    episodes = params.prelearn.episodes if config.prelearn_episodes is None else config.prelearn_episodes
    if params.prelearn.stop == "auto" and config.prelearn_episodes is None:
        # DQN has no table to test, so it runs as long as the tabular prelearning of the seed took
        # (its longest agent), capped by prelearn.episodes as that was
        pre = prelearn(game, params.prelearn, seed) if pre is None else pre
        episodes = int(pre.episodes_run.max())
    if config.prelearn_engine == "compiled":
        from deepcq.neural.compiled_dqn import prelearn_compiled

        [(nets, steps, replay)] = prelearn_compiled(game, params.prelearn.gamma, params.prelearn.epsilon, config, [seed],
                                                    episodes)
        return PrelearnedNets(nets, steps, replay)
    own, _ = features(game, config.features, device)
    nets, steps, replay = prelearn_nets(game, params, config, device, own, episodes)
    return PrelearnedNets([{k: v.detach().cpu().clone() for k, v in net.state_dict().items()} for net in nets],
                          steps, replay)


def cached_prelearned_nets(game: Game, params: Params, config: MLPConfig, seed: int,
                           cache_dir: Path | None, pre: Prelearned | None = None) -> PrelearnedNets:
    """:func:`prelearned_nets`, cached on disk (``.pt``, loaded with ``weights_only=True``) under a key of
    the game, the prelearning parameters, the mlp settings prelearning uses and the seed; shared by the trials of a run
    and by the methods on a game, as the tabular prelearning is."""
    if cache_dir is None:
        return prelearned_nets(game, params, config, seed, pre)
    h = hashlib.sha256((game_digest(game, params.prelearn, seed) + repr(config.prelearning_fields())).encode())
    path = Path(cache_dir) / f"{game.name}-mlp-{h.hexdigest()[:20]}.pt"
    if path.exists():
        try:
            saved = torch.load(path, weights_only=True)
            return PrelearnedNets(saved["nets"], saved["steps"].numpy(), saved["replay"])
        except Exception as exc:  # noqa: BLE001 - a truncated or foreign file: any unpickling error
            warn_damaged_cache(path, exc)
    result = prelearned_nets(game, params, config, seed, pre)
    dio.torch_save(path, {"nets": result.nets, "steps": torch.from_numpy(np.ascontiguousarray(result.steps)),
                          "replay": result.replay})
    return result


def build_cq(game: Game, method: Method, params: Params, seed: int, config: MLPConfig, pre: Prelearned | None = None,
             nets: PrelearnedNets | None = None):
    """The CQ learner of one trial (a batch of one) and the prelearning steps per episode."""
    learner, nets = build_batch(game, method, params, [seed], config, [pre] if pre is not None else None,
                                [nets] if nets is not None else None)
    return learner, nets[0].steps


def build_batch(game: Game, method: Method, params: Params, seeds: list[int], config: MLPConfig,
                pres: list[Prelearned] | None = None, nets: list[PrelearnedNets] | None = None):
    """The batched CQ learner of the trials ``seeds`` (:class:`deepcq.neural.batched.BatchedCQ`).

    ``pres`` / ``nets``: one per trial, or one shared by all; prelearned here with each trial's seed
    when not given.  The multi-agent phase of a trial then depends only on its prelearned networks
    and its seed (its own random stream)."""
    from deepcq.neural.learner import setup_torch

    if pres is None:
        pres = [prelearn(game, params.prelearn, s) for s in seeds]  # the expected-reward tables (discrete)
    if nets is None:
        nets = [prelearned_nets(game, params, config, s, p)
                for s, p in zip(seeds, pres if len(pres) == len(seeds) else pres * len(seeds))]
    device = setup_torch(config, seeds[0])
    if config.engine == "compiled":  # the training step in numba (deepcq.neural.compiled_cq)
        from deepcq.neural.compiled_cq import CompiledCQ as batch_class
    else:
        from deepcq.neural.batched import BatchedCQ as batch_class
    return batch_class(game, method, params, config, pres, nets, seeds, device), nets


def run_batch(game: Game, method: Method, params: Params, seeds: list[int], config: MLPConfig,
              pres: list[Prelearned] | None = None, nets: list[PrelearnedNets] | None = None,
              episodes: int | None = None, progress=None, slot: Slot = NO_SLOT):
    """The trials ``seeds`` of a CQ-family method trained together; yields ``(i, TrialResult)`` as
    trial ``seeds[i]`` finishes (see :meth:`BatchedCQ.train`; ``slot``: its checkpoints)."""
    episodes = params.budget(method.family) if episodes is None else episodes
    learner, nets = build_batch(game, method, params, seeds, config, pres, nets)
    for b, result in learner.train(episodes, progress=progress, slot=slot):
        result.tables["prelearn_steps"] = torch.from_numpy(np.ascontiguousarray(nets[b if len(nets) > 1 else 0].steps))
        yield b, result


def run_baseline_batch(game: Game, method: Method, params: Params, seeds: list[int], config: MLPConfig,
                       episodes: int | None = None, progress=None, slot: Slot = NO_SLOT):
    """The trials ``seeds`` of a baseline (independent, JSQ, JSAQ) trained together; yields
    ``(i, TrialResult)`` as trial ``seeds[i]`` finishes (:class:`deepcq.neural.batched_dqn.BatchedDQN`)."""
    episodes = params.budget(method.family) if episodes is None else episodes
    learner = build_baseline_batch(game, method, params, seeds, config)
    yield from learner.train(episodes, progress=progress, slot=slot)


def build_baseline_batch(game: Game, method: Method, params: Params, seeds: list[int], config: MLPConfig):
    """The batched learner of a baseline's trials ``seeds`` (:class:`deepcq.neural.batched_dqn.BatchedDQN`,
    or its compiled training step under ``backend.engine=compiled``)."""
    from deepcq.neural.batched_dqn import MODES
    from deepcq.neural.learner import setup_torch

    if config.engine == "compiled":  # the training step in numba (deepcq.neural.compiled_baselines)
        from deepcq.neural.compiled_baselines import CompiledBaselines as batch_class
    else:
        from deepcq.neural.batched_dqn import BatchedDQN as batch_class
    device = setup_torch(config, seeds[0])
    return batch_class(game, MODES[method.family], config, params.gamma, params.epsilon, seeds, device)


def run_deep_batch(game: Game, method: Method, params: Params, seeds: list[int], config: MLPConfig,
                   episodes: int | None = None, progress=None, slot: Slot = NO_SLOT):
    """The trials ``seeds`` of a deep method (iql, vdn, qmix) trained together; yields ``(i, TrialResult)``
    as trial ``seeds[i]`` meets its budget (:func:`deepcq.neural.marl_trial.run_deep_batch`).  With
    ``backend.deep.frames: cq`` each trial's budget is the frames tabular GPCQ spends with its seed (kept as
    ``fair_frames``), cut to ``backend.deep.frames_cap`` when that is set."""
    from deepcq.neural.marl_trial import cq_frames, run_deep_batch as run

    episodes = params.budget(method.family) if episodes is None else episodes
    frames = config.deep.frames
    if slot.state is not None and frames == "cq":  # the budgets the checkpointed batch ran to
        fair = slot.state["fair"]
    else:
        fair = [cq_frames(game, params, s) for s in seeds] if frames == "cq" else [frames] * len(seeds)
    cap = config.deep.frames_cap
    budgets = [b if b is None or cap is None else min(b, cap) for b in fair]
    for i, result in run(game, method, seeds, config, episodes, budgets, progress, slot, {"fair": fair}):
        if frames == "cq":
            result.tables["fair_frames"] = torch.tensor(fair[i])  # before the cap, for the page
        yield i, result


def run_trial(game: Game, method: Method, params: Params, seed: int, config: MLPConfig | None = None,
              pre: Prelearned | None = None, episodes: int | None = None, progress=None,
              nets: PrelearnedNets | None = None) -> TrialResult:
    """One trial of any method with the mlp backend (docs/behaviour.md 4-5 with networks); CQ-family
    methods take their prelearned ``Q_k`` from ``nets`` when given (see :func:`build_cq`); the deep
    family trains on the native TorchRL env (:func:`run_deep_batch`, a batch of one)."""
    config = MLPConfig() if config is None else config
    episodes = params.budget(method.family) if episodes is None else episodes
    t0 = time.perf_counter()
    if method.prelearns:
        [(_, result)] = list(run_batch(game, method, params, [seed], config, [pre] if pre is not None else None,
                                       [nets] if nets is not None else None, episodes, progress))
        result.wall_s = time.perf_counter() - t0
        return result
    if method.family == "deep":
        [(_, result)] = run_deep_batch(game, method, params, [seed], config, episodes, progress)
        return result
    [(_, result)] = list(run_baseline_batch(game, method, params, [seed], config, episodes, progress))
    result.wall_s = time.perf_counter() - t0
    return result
