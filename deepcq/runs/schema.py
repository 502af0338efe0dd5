"""The run config's schema: Hydra structured configs (dataclasses in Hydra's ConfigStore, as BenchMARL
does), derived from the dataclasses that define every setting once, with its type and default:
:class:`~deepcq.params.RunSettings`, :class:`~deepcq.params.Params` and
:class:`~deepcq.params.Prelearn` (the top level and ``prelearn.*``), the thesis's rewards
(``rewards.*``, :data:`deepcq.envs.game.DEFAULT_REWARDS`) and each registered backend's group dataclass
(``backend.*``, :class:`deepcq.backends.Backend`'s ``group``: :class:`~deepcq.neural.config.MLPConfig`
for ``mlp``).  The YAML files under ``configs/`` carry only what differs from these defaults
(``python train.py --cfg job`` prints the composed config).

The schema checks types: Hydra refuses ``p_th=abc`` or ``seed=true`` while composing, and
:func:`check` does the same for a config given as a plain dict; both say so in one line
(:func:`one_line`).  Ranges and choices, which a schema cannot express, are the dataclasses' own
checks, run when the run builds them (:func:`deepcq.runs.run.check_config`).
"""

from __future__ import annotations

import dataclasses
import functools
import re
import types
import typing
from typing import Any, List, Optional

from deepcq.backends import BACKENDS
from deepcq.envs.game import DEFAULT_REWARDS
from deepcq.params import Params, Prelearn, RunSettings

#: the config groups composed into a run config (configs/<group>/*.yaml)
GROUPS = ("method", "backend", "env", "logger")
#: the name a backend's group schema is stored under in its group (``configs/backend/<name>.yaml`` lists it
#: first in its defaults): ``mlp_schema``
SCHEMA_SUFFIX = "_schema"


def _hydra_type(tp):
    """The OmegaConf field type for a settings field's annotation: unions of several types are ``Any``
    (``backend.deep.frames``: an integer, ``cq`` or null), tuples lists of integers (layer widths)."""
    if tp in (int, float, str, bool):
        return tp
    if dataclasses.is_dataclass(tp):
        return structured(tp)
    if tp is tuple or typing.get_origin(tp) is tuple:
        return List[int]
    if typing.get_origin(tp) in (types.UnionType, typing.Union):
        args = typing.get_args(tp)
        rest = [a for a in args if a is not type(None)]
        inner = _hydra_type(rest[0]) if len(rest) == 1 else Any
        return Optional[inner] if len(rest) < len(args) else inner
    return Any


def _make(name: str, fields: list) -> type:
    """A dataclass of this module, found here under ``name`` (by a pickled config, as the joblib
    launcher sends one)."""
    schema = dataclasses.make_dataclass(name, fields)
    schema.__module__ = __name__
    globals()[name] = schema
    return schema


@functools.cache
def structured(cls: type, skip: tuple = (), head: tuple = (), name: str | None = None) -> type:
    """A mutable dataclass (``name``, by default ``<cls>Schema``) with ``cls``'s fields but ``skip``,
    after the ``(name, type, default)`` fields ``head``: the same defaults, OmegaConf's types."""
    hints = typing.get_type_hints(cls)
    fields = []
    for key, tp, default in head:
        fields.append((key, tp, dataclasses.field(default=default)))
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        tp = _hydra_type(hints[f.name])
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            fields.append((f.name, tp, dataclasses.field(default_factory=tp)))
        elif isinstance(default, (tuple, list)):
            fields.append((f.name, tp, dataclasses.field(default_factory=functools.partial(list, default))))
        else:
            fields.append((f.name, tp, dataclasses.field(default=default)))
    return _make(name or f"{cls.__name__}Schema", fields)


@functools.cache
def backend_schema(name: str) -> type:
    """The schema of the ``backend`` group for the registered backend ``name``: its ``name`` and its
    group dataclass's fields."""
    group, title = BACKENDS[name].group, f"{name.capitalize()}BackendSchema"
    if group is None:
        return _make(title, [("name", str, dataclasses.field(default=name))])
    return structured(group, head=(("name", str, name),), name=title)


RewardsSchema = _make("RewardsSchema", [(k, float, dataclasses.field(default=v)) for k, v in DEFAULT_REWARDS.items()])


def _copy(f: dataclasses.Field) -> tuple:
    return f.name, f.type, dataclasses.field(default=f.default, default_factory=f.default_factory)


def _run_schema() -> type:
    """The top level: the groups, the run's settings, the learning parameters, ``rewards``, ``prelearn``
    (without ``window``: the run's ``window`` is the detector's and ``ER_k``'s) and ``experiment``
    (the experiment group's name, configs/experiment/*.yaml)."""
    run = [_copy(f) for f in dataclasses.fields(structured(RunSettings))]
    split = next(i for i, f in enumerate(run) if f[0] == "memory_limit")
    prelearn = structured(Prelearn, skip=("window",))
    fields = [(g, Any, dataclasses.field(default=None)) for g in GROUPS]
    fields += run[:split]
    fields += [_copy(f) for f in dataclasses.fields(structured(Params, skip=("prelearn",)))]
    fields += [("rewards", RewardsSchema, dataclasses.field(default_factory=RewardsSchema)),
               ("prelearn", prelearn, dataclasses.field(default_factory=prelearn))]
    fields += run[split:]
    fields.append(("experiment", Any, dataclasses.field(default=None)))
    return _make("RunConfigSchema", fields)


RunConfigSchema = _run_schema()


def register() -> None:
    """Store the schemas in Hydra's ConfigStore: ``run_schema`` (configs/config.yaml lists it first) and
    ``backend/<name>_schema`` for every registered backend (its configs/backend/<name>.yaml lists it)."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    store.store(name="run_schema", node=RunConfigSchema)
    for name in BACKENDS:
        store.store(group="backend", name=f"{name}{SCHEMA_SUFFIX}", node=backend_schema(name))


def check(cfg: dict) -> None:
    """Check a run config given as a plain dict against the schema (its keys, as Hydra does when it
    composes one, and its values' types, :func:`check_types`); a one-line ``ValueError`` otherwise."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    backend = cfg.get("backend", {}).get("name") if isinstance(cfg.get("backend"), dict) else None
    check_types(cfg, backend or "tabular")
    base = OmegaConf.structured(RunConfigSchema)
    if backend in BACKENDS:
        base.backend = OmegaConf.structured(backend_schema(backend))
    try:
        OmegaConf.merge(base, cfg)  # what is left: unknown keys
    except OmegaConfBaseException as exc:
        raise ValueError(one_line(exc)) from None


def _exact(tp, value) -> bool:
    """``value`` is of the schema type ``tp`` as it stands: OmegaConf would convert ``2`` or ``"yes"``
    to true and ``123`` to ``"123"``; a run takes neither."""
    if typing.get_origin(tp) is typing.Union:
        rest = [a for a in typing.get_args(tp) if a is not type(None)]
        return value is None or _exact(rest[0], value)
    if isinstance(value, bool) or tp is bool:
        return isinstance(value, bool) and tp in (bool, Any)
    if tp is int:
        return isinstance(value, int)
    if tp is float:
        return isinstance(value, (int, float))
    if tp is str:
        return isinstance(value, str)
    if typing.get_origin(tp) in (list, List):
        return isinstance(value, (list, tuple)) and all(_exact(int, v) for v in value)
    if dataclasses.is_dataclass(tp):
        return isinstance(value, dict)
    return True


def check_types(values: dict, backend: str = "tabular", prefix: str = "") -> None:
    """Every setting of ``values`` (a config, or the command line's overrides as a nested dict) of its
    schema type exactly (:func:`_exact`); keys the schema does not type (the env, the method) pass."""
    for k, v in values.items():
        key = f"{prefix}{k}"
        tp = field_type(key, backend)
        if isinstance(v, dict):  # a group (typed per backend for ``backend``) or a nested schema
            check_types(v, backend, f"{key}.")
        elif tp is not None and not _exact(tp, v):
            raise ValueError(f"{key} must be {_allowed(tp)}, got {v!r}")


def _allowed(tp) -> str:
    """What a schema type admits, in words."""
    if typing.get_origin(tp) is typing.Union:
        rest = [a for a in typing.get_args(tp) if a is not type(None)]
        return (_allowed(rest[0]) if len(rest) == 1 else "any value") + " or null"
    if typing.get_origin(tp) in (list, List):
        return "a list of integers"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(
        tp, "a mapping of its settings")


def field_type(key: str, backend: str = "mlp"):
    """The schema type of the dotted ``key`` (``backend.*``: of the backend ``backend``), or None."""
    node, parts = RunConfigSchema, key.split(".")
    if parts[0] == "backend" and len(parts) > 1 and backend in BACKENDS:
        node, parts = backend_schema(backend), parts[1:]
    for part in parts:
        hints = typing.get_type_hints(node) if dataclasses.is_dataclass(node) else {}
        if part not in hints:
            return None
        node = hints[part]
    return node


def one_line(exc: Exception) -> str:
    """An OmegaConf type or key error (or a Hydra error caused by one) as one line naming the key, what
    it admits and the bad value; any other error's first line."""
    from omegaconf.errors import ConfigKeyError, ValidationError

    cause = exc if isinstance(exc, (ValidationError, ConfigKeyError)) else exc.__cause__
    key = getattr(cause, "full_key", None)
    if isinstance(cause, ValidationError) and key:
        base, index = re.fullmatch(r"(.*?)(\[\d+\])?", key).groups()
        tp = field_type(base)
        what = _allowed(tp) if tp is not None else "of its schema's type"
        if index and what == "a list of integers":  # one element of a list
            what = "an integer"
        return f"{key} must be {what}, got {getattr(cause, 'value', None)!r}"
    if isinstance(cause, ConfigKeyError) and key:
        group, _, _ = key.rpartition(".")
        return f"unknown config key {key!r}; allowed {f'keys of {group}' if group else 'top-level keys'}: " \
               + ", ".join(_keys(group))
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[0] if lines else type(exc).__name__


def _keys(group: str) -> list[str]:
    tp = field_type(group) if group else RunConfigSchema
    return sorted(f.name for f in dataclasses.fields(tp)) if dataclasses.is_dataclass(tp) else []


def flatten(cfg: dict, prefix: str = "") -> dict:
    """``{"backend.lr": 0.001, ...}``: a nested config as dotted keys (resume's comparison, plot labels,
    logger hyper-parameters)."""
    out = {}
    for k, v in cfg.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
