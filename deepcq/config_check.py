"""The run settings' types and ranges, checked before anything runs or is written: every message
is one line naming the key, the allowed values and the bad value (Hydra reads ``p_th=abc`` as a
string and ``seed=true`` as a bool, which must not reach numba or a comparison deep inside)."""

from __future__ import annotations

import math

from deepcq.params import DETECTORS, ESCAPES, PARTNERS, PRELEARN_STOPS


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _int_at_least(lo: int):
    return (lambda v: _is_int(v) and v >= lo), ("a positive integer" if lo == 1 else f"an integer >= {lo}")


def _unit(lo_open: bool = False, hi_open: bool = False):
    ok = lambda v: _is_number(v) and (v > 0 if lo_open else v >= 0) and (v < 1 if hi_open else v <= 1)  # noqa: E731
    return ok, f"in {'(' if lo_open else '['}0, 1{')' if hi_open else ']'}"


_FLAG = (lambda v: isinstance(v, bool)), "true or false"
_NUMBER = _is_number, "a finite number"
_OPTIONAL_EPISODES = (lambda v: v is None or (_is_int(v) and v >= 1)), "a positive integer or null"
_OPTIONAL_PATH = (lambda v: v is None or (isinstance(v, str) and v != "")), "a directory path or null"

#: key -> (test, what is allowed); nested groups as "group.key"
RULES = {
    "seed": _int_at_least(0),
    "trials": _int_at_least(1),
    "episodes": _OPTIONAL_EPISODES,
    "max_steps": _int_at_least(1),
    "epsilon": _unit(),
    "alpha": _unit(),
    "gamma": _unit(),
    "window": _int_at_least(2),
    "p_th": _unit(lo_open=True, hi_open=True),
    "partner": ((lambda v: isinstance(v, str) and v in PARTNERS), f"one of {', '.join(PARTNERS)}"),
    "escape": ((lambda v: isinstance(v, str) and v in ESCAPES), f"one of {', '.join(ESCAPES)}"),
    "escape_after": _int_at_least(1),
    "escape_probe": _int_at_least(1),
    "escape_window": _int_at_least(2),
    "detector": ((lambda v: isinstance(v, str) and v in DETECTORS), f"one of {', '.join(DETECTORS)}"),
    "detector_effect": ((lambda v: _is_number(v) and v >= 0), "a finite number >= 0"),
    "memory_limit": _int_at_least(1),
    "resume": _FLAG,
    "progress": _FLAG,
    "episodes_csv": _FLAG,
    "save_tables": ((lambda v: v in ("all", "first", "none")), "all, first or none"),
    "cache_dir": _OPTIONAL_PATH,
    "prelearn.episodes": _int_at_least(1),
    "prelearn.epsilon": _unit(),
    "prelearn.alpha": _unit(),
    "prelearn.gamma": _unit(),
    "prelearn.per_trial": _FLAG,
    "prelearn.stop": ((lambda v: isinstance(v, str) and v in PRELEARN_STOPS), f"one of {', '.join(PRELEARN_STOPS)}"),
    "prelearn.check_every": _int_at_least(1),
    "prelearn.stable_checks": _int_at_least(1),
    "rewards.move": _NUMBER,
    "rewards.wall": _NUMBER,
    "rewards.collision": _NUMBER,
    "rewards.goal": _NUMBER,
}


def check_values(cfg: dict) -> None:
    """Raise ``ValueError`` (one line) for the first setting of ``cfg`` outside its rule."""
    for key, (ok, allowed) in RULES.items():
        group, _, name = key.rpartition(".")
        section = cfg.get(group, {}) if group else cfg
        if not isinstance(section, dict) or name not in section:
            continue
        value = section[name]
        if not ok(value):
            raise ValueError(f"{key} must be {allowed}, got {value!r}")


def flatten(cfg: dict, prefix: str = "") -> dict:
    """``{"backend.lr": 0.001, ...}``: a nested config as dotted keys (plot labels, logger hyper-parameters)."""
    out = {}
    for k, v in cfg.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
