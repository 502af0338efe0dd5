"""The learning backends, by the name a run's config gives them (``backend.name``): ``tabular`` and ``mlp``.

The runner (:mod:`deepcq.runs.run`) and the learning study (:mod:`deepcq.studies.scaling`) know a backend only
as its :class:`Backend`: how it reads and checks its settings, what its CQ-family trials start from
on top of the tabular prelearned tables every backend shares (:mod:`deepcq.prelearning`), how it
produces trials (one at a time, or trained together) and how it writes their tables.  A new backend
is one more entry in :data:`BACKENDS`.  Each backend names the dataclass of its config group (``backend.*``),
from which the run config's schema takes the group's keys, types and defaults (:mod:`deepcq.runs.schema`).
A backend imports its machinery in its functions (the tabular loops' numba kernels, the mlp backend's
torch), so that importing this registry, and the schema, stays light.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Iterator

from deepcq import io as dio
from deepcq.envs.game import Game
from deepcq.methods import THESIS_METHODS, Method
from deepcq.neural.config import MLPConfig
from deepcq.params import DEFAULT_MEMORY_LIMIT, Params
from deepcq.results import Prelearned, TrialResult


@dataclasses.dataclass(frozen=True)
class Starts:
    """What a run's CQ-family trials start from (a :attr:`Backend.prelearn` result): one shared by every
    trial (the thesis prelearns once per game), or each trial's own, made from its seed when asked for."""

    shared: Any = None
    of_seed: Callable[[int], Any] | None = None

    def __call__(self, seed: int) -> Any:
        return self.shared if self.shared is not None else self.of_seed(seed)


@dataclasses.dataclass(frozen=True)
class Backend:
    """A backend as the runner uses it; every field is a function of the backend's own."""

    name: str
    #: the dataclass whose fields are the keys of the ``backend`` config group besides ``name`` (their
    #: types and defaults; the schema's), or None when the group has no other key
    group: type | None
    #: ``check(cfg) -> settings``: the backend's settings from a run config (its ``backend`` group and
    #: whatever else it reads); a one-line ValueError if one is bad
    check: Callable[[dict], Any]
    #: ``check_fits(game, method, settings)``: before anything is allocated or written, a one-line
    #: ValueError if the backend does not run the method, a one-line MemoryError if the run cannot fit
    check_fits: Callable[[Game, Method, Any], None]
    #: ``prelearn(game, params, settings, seed, cache_dir, pre) -> start``: what a CQ-family trial of
    #: ``seed`` starts from, given the tabular prelearned tables ``pre`` of that seed (cached in ``cache_dir``)
    prelearn: Callable[[Game, Params, Any, int, Path | None, Prelearned], Any]
    #: ``trials(game, method, params, settings, seeds, starts, progress, checkpoints)``: yields
    #: ``(trial, TrialResult)`` for every ``trial: seed`` of ``seeds`` as it finishes; ``starts`` (None for
    #: the baselines) gives each trial's start; ``progress(n)`` is called as episodes finish;
    #: ``checkpoints`` (a :class:`deepcq.checkpoint.Checkpoints`, or None: none kept) is where a trial
    #: (or a batch trained together) saves its state mid-way and, when one is there, resumes from it with
    #: the records and tables of an uninterrupted run; it also hands live records to its ``on_records``
    trials: Callable[[Game, Method, Params, Any, dict[int, int], Starts | None, Callable | None, Any],
                     Iterator[tuple[int, TrialResult]]]
    #: ``write_trial(path, records, tables)``: a finished trial's files: ``records`` in ``path`` (``.npz``),
    #: written last since that file marks the trial finished, and the learned ``tables`` in it or beside it
    write_trial: Callable[[Path, dict, dict], None]


def get_backend(name: str) -> Backend:
    """The registered backend ``name``; a one-line ValueError naming the registered ones otherwise."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; allowed: {', '.join(BACKENDS)}")
    return BACKENDS[name]


# -- tabular: numba-compiled loops over Q-tables and sparse augmented tables -------------------


@dataclasses.dataclass(frozen=True)
class TabularSettings:
    """The tabular backend's one setting, the run config's top-level ``memory_limit``."""

    memory_limit: int = DEFAULT_MEMORY_LIMIT  # bytes; JSQ/JSAQ refuse larger tables before allocating


def _tabular_check(cfg: dict) -> TabularSettings:
    return TabularSettings(int(cfg.get("memory_limit", DEFAULT_MEMORY_LIMIT)))


def _tabular_check_fits(game: Game, method: Method, settings: TabularSettings) -> None:
    from deepcq.tabular import learner as tabular

    if method.name not in THESIS_METHODS:  # the deep family's networks have no tabular form
        raise ValueError(f"method {method.name} runs on backend mlp only (backend=mlp); backend tabular runs: "
                         f"{', '.join(THESIS_METHODS)}")
    if not method.prelearns:  # the CQ family's tables grow on demand; the baselines' are allocated whole
        tabular.check_memory(game, method.family, settings.memory_limit)


def _tabular_prelearn(game, params, settings, seed, cache_dir, pre: Prelearned) -> Prelearned:
    return pre  # the tables are the start


def _tabular_trials(game, method, params, settings: TabularSettings, seeds, starts, progress, checkpoints=None):
    """One trial at a time, each checkpointed under ``trial_NNN``."""
    from deepcq.checkpoint import NO_SLOT
    from deepcq.tabular import learner as tabular

    for i, seed in seeds.items():
        pre = starts(seed) if starts is not None else None
        slot = NO_SLOT
        if checkpoints is not None:
            key, identity = f"trial_{i:03d}", _identity("tabular", method, params, [i], [seed])
            slot = checkpoints.slot(key, identity, checkpoints.load(key, identity))
        yield i, tabular.run_trial(game, method, params, seed, pre=pre, progress=progress,
                                   memory_limit=settings.memory_limit, slot=slot)
        slot.raise_if_interrupted()  # a Ctrl-C held back during the trial's last chunk


def _identity(backend: str, method: Method, params: Params, trials: list[int], seeds: list[int]) -> dict:
    """What a checkpoint holds: it is used only for the same trials, seeds and budget (the runner
    refuses a resume with other settings already)."""
    return {"backend": backend, "method": method.name, "episodes": params.budget(method.family),
            "trials": [int(t) for t in trials], "seeds": [int(s) for s in seeds]}


def _tabular_write_trial(path: Path, records: dict, tables: dict) -> None:
    dio.savez(path, **records, **{f"table_{k}": v for k, v in tables.items()})


# -- mlp: torchrl networks (deepcq.neural), imported on first use ------------------------------


def _mlp_check(cfg: dict):
    return MLPConfig.from_dict(cfg["backend"])


def _mlp_check_fits(game: Game, method: Method, settings) -> None:
    """Networks do not grow with the joint state space: nothing to refuse but a method the compiled
    engine does not train."""
    if settings.engine == "compiled" and method.family == "deep":
        raise ValueError(f"backend.engine=compiled trains the CQ family's and the baselines' networks only, not "
                         f"method {method.name}; allowed with it: the CQ family, independent, jsq, jsaq "
                         f"(or backend.engine=torch)")


def _mlp_prelearn(game, params, settings, seed, cache_dir, pre: Prelearned):
    """The tables (the detector's ``ER_k``) and the prelearned ``Q_k`` networks, cached in ``cache_dir``."""
    from deepcq import neural

    return pre, neural.cached_prelearned_nets(game, params, settings, seed, cache_dir, pre)


def _mlp_trials(game, method, params, settings, seeds, starts, progress, checkpoints=None):
    """Every method in batches of ``batch_trials`` trials trained together (all of them when not set):
    the CQ family, the baselines (independent, JSQ, JSAQ) and the deep family (iql, vdn, qmix).  A batch
    with a checkpoint (of trials of ``seeds``) resumes first, as the batch it was; the other trials are
    batched anew."""
    from deepcq import neural
    from deepcq.checkpoint import NO_SLOT, batch_key

    batches = []  # (the batch's trials, its slot)
    remaining = list(seeds)
    for key in checkpoints.keys("batch_") if checkpoints is not None else ():
        found = checkpoints.load_any(key)
        if found is None:
            continue
        identity, state = found
        members = identity["trials"]
        wanted = [t for t in members if t in remaining]
        if not wanted or identity != _identity("mlp", method, params, members, [seeds.get(t, s) for t, s in
                                                                                 zip(members, identity["seeds"])]):
            continue  # of trials finished since (or of another budget): trial_done retires it
        batches.append((members, checkpoints.slot(key, identity, state)))
        remaining = [t for t in remaining if t not in members]
    size = settings.batch_trials or len(remaining) or 1
    for begin in range(0, len(remaining), size):
        batch = remaining[begin:begin + size]
        slot = NO_SLOT
        if checkpoints is not None:
            identity = _identity("mlp", method, params, batch, [seeds[i] for i in batch])
            slot = checkpoints.slot(batch_key("batch", batch), identity)
        batches.append((batch, slot))
    for batch, slot in batches:
        batch_seeds = slot.identity["seeds"] if slot.active else [seeds[i] for i in batch]
        if method.family == "deep":
            results = neural.run_deep_batch(game, method, params, batch_seeds, settings, progress=progress, slot=slot)
        elif not method.prelearns:
            results = neural.run_baseline_batch(game, method, params, batch_seeds, settings, progress=progress,
                                                slot=slot)
        else:
            if starts.shared is not None:
                pres, nets = [starts.shared[0]], [starts.shared[1]]
            else:
                pres, nets = zip(*(starts(s) for s in batch_seeds))
                pres, nets = list(pres), list(nets)
            results = neural.run_batch(game, method, params, batch_seeds, settings, pres, nets, progress=progress,
                                       slot=slot)
        wanted = {i for i in batch if i in seeds}
        for b, result in results:
            if batch[b] in wanted:  # a resumed batch's trial that finished since its checkpoint: written already
                wanted.discard(batch[b])
                yield batch[b], result
            if not wanted:
                break
        results.close()
        slot.raise_if_interrupted()
        if checkpoints is not None:
            checkpoints.discard(slot.key)


def _mlp_write_trial(path: Path, records: dict, tables: dict) -> None:
    from deepcq.neural.checkpoint import with_architecture

    # tensors, state dicts and what rebuilding the networks needs (docs/api.md)
    dio.torch_save(path.with_suffix(".pt"), with_architecture(tables, path))
    dio.savez(path, **records)


BACKENDS: dict[str, Backend] = {
    "tabular": Backend("tabular", None, _tabular_check, _tabular_check_fits, _tabular_prelearn, _tabular_trials,
                       _tabular_write_trial),
    "mlp": Backend("mlp", MLPConfig, _mlp_check, _mlp_check_fits, _mlp_prelearn, _mlp_trials, _mlp_write_trial),
}
