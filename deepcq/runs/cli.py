"""Command-line checks that turn Hydra's multi-line errors into one clear line, before Hydra
creates or writes anything."""

from __future__ import annotations

import dataclasses
import os
import signal
import sys
from pathlib import Path

from hydra.experimental.callback import Callback


def _variants(overrides: list[str]) -> list[list[str]]:
    """Override lists that together try every value of every sweep once (others at their first value)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    keys, values = [], []
    for text in overrides:
        ov = parser.parse_override(text)
        keys.append(ov.get_key_element())
        values.append(list(ov.sweep_string_iterator()) if ov.is_sweep_override() else [ov.get_value_element_as_str()])
    base = [f"{k}={v[0]}" for k, v in zip(keys, values)]
    variants = [base]
    for i, vals in enumerate(values):
        for v in vals[1:]:
            variants.append(base[:i] + [f"{keys[i]}={v}"] + base[i + 1 :])
    return variants


def sweep_argv(argv: list[str]) -> list[str]:
    """``argv`` as Hydra is to run it: in a sweep (``-m``), a ``hydra.run.dir=X`` the user gave (which a
    sweep would ignore) becomes every job's directory, ``X`` resolved per job (``hydra.sweep.dir=.``,
    ``hydra.sweep.subdir=X``); its jobs must then not collide (:func:`precheck_overrides`)."""
    if not any(a in ("-m", "--multirun") for a in argv):
        return list(argv)
    out = []
    for a in argv:
        if a.startswith("hydra.run.dir="):
            out += ["hydra.sweep.dir=.", "hydra.sweep.subdir=" + a.split("=", 1)[1]]
        else:
            out.append(a)
    return out


@dataclasses.dataclass
class Job:
    """One job of a sweep as the pre-check composed it: the overrides that vary, and its run directory."""

    varying: dict
    run_dir: Path


def precheck_overrides(argv: list[str], config_dir: str | Path) -> list[Job] | None:
    """Compose the config with ``argv``'s overrides and check it, the run directory included; on
    failure print one line and exit 2.  A sweep's jobs (``-m``) are returned, each with its directory
    (no two may share one); None for a single run."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from deepcq.runs.resolvers import run_config

    config_dir = str(Path(config_dir).resolve())
    multirun = any(a in ("-m", "--multirun") for a in argv)
    passed = [a for a in argv if "=" in a and not a.startswith("-")]
    overrides = [a for a in passed if not a.startswith("hydra") and not a.lstrip("+~").startswith("hydra/")]
    hydra_overrides = [a for a in passed if a.startswith("hydra.")]
    try:
        with initialize_config_dir(version_base="1.3", config_dir=config_dir):
            for variant in _variants(overrides):
                check_composed(compose(config_name="config", overrides=variant), variant)
            if not multirun:
                full = compose(config_name="config", overrides=overrides + hydra_overrides, return_hydra_config=True)
                run_dir = Path(full.hydra.run.dir)
                check_run_dir(run_dir)
                _check_held(run_config(full), run_dir)
                return None
            jobs = _sweep_jobs(overrides, hydra_overrides)
    except (HydraException, OmegaConfBaseException, ValueError) as exc:
        print(f"error: {one_line_error(exc, config_dir, overrides)}", file=sys.stderr)
        sys.exit(2)
    return jobs


def check_composed(cfg, overrides: list[str]) -> dict:
    """Check a run config composed from ``overrides`` (without its ``hydra`` node) as a run would: the
    values the command line gave against the schema's types, then everything a run builds; returns the
    resolved config.  One-line errors (ValueError, ConfigError)."""
    from omegaconf import OmegaConf

    from deepcq.runs.run import check_config
    from deepcq.runs.schema import check_types

    check_types(override_values(cfg, overrides), cfg.backend.name)
    plain = OmegaConf.to_container(cfg, resolve=True)
    check_config(plain)
    return plain


def _sweep_jobs(overrides: list[str], hydra_overrides: list[str]) -> list[Job]:
    """Every job of the sweep (the product of the sweeps' values, as Hydra's basic sweeper makes it) with
    its directory; a one-line error when two jobs would share one or one would meet another
    configuration's results (inside a compose context)."""
    from hydra import compose
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf, open_dict

    from deepcq.runs.resolvers import run_config

    [batch] = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(overrides), None)
    jobs, seen = [], {}
    for num, job in enumerate(batch):
        full = compose(config_name="config", overrides=job + hydra_overrides, return_hydra_config=True)
        with open_dict(full):
            OmegaConf.update(full, "hydra.job.num", num, force_add=True)
        run_dir = Path(str(full.hydra.sweep.dir)) / str(full.hydra.sweep.subdir)
        key = str(Path(os.path.abspath(run_dir)))
        if key in seen:
            raise ValueError(f"jobs {' '.join(seen[key])} and {' '.join(job)} of this sweep would share the run "
                             f"directory {run_dir}; put ${{...}} of what differs in hydra.run.dir or hydra.sweep.subdir")
        seen[key] = job
        check_run_dir(run_dir)
        _check_held(run_config(full), run_dir)
        jobs.append(Job(dict(o.split("=", 1) for o in job), run_dir))
    varying = {k for k in (jobs[0].varying if jobs else {}) if len({j.varying.get(k) for j in jobs}) > 1}
    for j in jobs:
        j.varying = {k: v for k, v in j.varying.items() if k in varying}
    return jobs


def _check_held(cfg: dict, run_dir: Path) -> None:
    """Before Hydra writes its ``.hydra`` folder into ``run_dir``: refuse (one line) a directory that holds
    another configuration's results or an unfinished run of this one, as the run itself would."""
    from deepcq.envs.configured import make_game
    from deepcq.runs import run as runmod

    if cfg.get("overwrite") or cfg.get("resume") or not run_dir.is_dir():
        return
    game = make_game(cfg["env"], cfg["max_steps"], cfg.get("rewards"))  # checked, and built once, above
    runmod.existing_run(cfg, run_dir, game).refuse()


def override_values(cfg, overrides: list[str]) -> dict:
    """The values the command line gives, as Hydra parsed them (``2``, ``true``, ``abc``) before the
    schema converted them, nested by key (group choices such as ``env=isr`` are not values)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    out: dict = {}
    for ov in OverridesParser.create().parse_overrides(overrides):
        key = ov.get_key_element().lstrip("+~")
        value = ov.value()
        if isinstance(OmegaConf.select(cfg, key, default=None), (int, float, bool, str, type(None))):
            section = out
            *parents, last = key.split(".")
            for p in parents:
                section = section.setdefault(p, {})
            section[last] = value
    return out


def check_run_dir(run_dir: Path) -> None:
    """The run directory can be made and is not held by another run (before Hydra writes into it)."""
    from deepcq.runs import rundir

    problem = rundir.creatable(run_dir)
    if problem:
        raise rundir.ConfigError(f"cannot create the run directory {run_dir}: {problem}")
    if rundir.held_by_another(run_dir):
        raise rundir.ConfigError(f"run directory {run_dir} is in use by another run; wait for it to end or "
                                 "choose another hydra.run.dir")


def one_line_error(exc: Exception, config_dir: str, overrides: list[str]) -> str:
    from omegaconf.errors import ValidationError

    from deepcq.runs.schema import SCHEMA_SUFFIX, one_line

    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    msg = lines[0] if lines else type(exc).__name__
    if isinstance(exc, ValidationError) or isinstance(exc.__cause__, ValidationError):
        return one_line(exc)  # a value of the wrong type for the schema (seed=true, p_th=abc)
    if "Could not find" in msg:
        options = []
        for ln in lines[2:]:
            if ln.startswith("Config search path"):
                break
            if not ln.endswith(SCHEMA_SUFFIX):  # the group's schema, not an option to choose
                options.append(ln)
        msg = msg.removeprefix("In 'config': ")
        return f"{msg}; allowed: {', '.join(options)}"
    if msg.startswith("Could not override"):
        key = msg.split("'")[1] if "'" in msg else msg
        group, _, _ = key.rpartition(".")
        rest = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") != key]
        allowed = _keys(config_dir, group, rest)
        where = f"keys of {group}" if group else "top-level keys"
        return f"unknown config key {key!r}; allowed {where}: {', '.join(allowed)}"
    return msg


def _keys(config_dir: str, group: str, overrides: list[str]) -> list[str]:
    """The keys of ``group`` (the top level when empty) in the config the other overrides select."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(version_base="1.3", config_dir=config_dir):
        try:
            cfg = compose(config_name="config", overrides=overrides)
        except Exception:  # noqa: BLE001 - another bad override: list the defaults' keys
            cfg = compose(config_name="config")
    for part in filter(None, group.split(".")):
        cfg = cfg.get(part) if hasattr(cfg, "get") else None
    return sorted(cfg.keys()) if hasattr(cfg, "keys") else []


def _redeliver_interrupt(unraisable) -> None:
    """``sys.unraisablehook``: a Ctrl-C that arrives while a C callback runs (llvmlite's object-cache
    callback while numba compiles) is swallowed there, printed as "Exception ignored ... Traceback",
    and the run goes on as if nothing was asked; deliver it again to the main thread, quietly, so the
    run stops as Ctrl-C anywhere else stops it. Other unraisable errors go to the default hook.

    The interrupt is re-raised from a helper thread a moment later, after this hook has returned:
    raised at once, it could fire inside the hook itself and be swallowed there in turn (seen as
    "Exception ignored in sys.unraisablehook"). If it lands in a C callback again, this hook runs again."""
    if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
        import threading

        threading.Thread(target=_interrupt_main_soon, daemon=True).start()
        return
    sys.__unraisablehook__(unraisable)


def _interrupt_main_soon() -> None:
    import _thread
    import time

    time.sleep(0.01)
    _thread.interrupt_main()


class HeldInterrupt:
    """``train.py``'s SIGINT handler while Hydra composes the configuration: Ctrl-C is held, and
    delivered as KeyboardInterrupt once the configuration is whole (:class:`ReleaseInterrupt`).

    Raised inside OmegaConf, a KeyboardInterrupt can leave a node half-updated; OmegaConf's clean-up
    then fails with an AttributeError that replaces the interrupt, and the user sees a traceback instead
    of one line (seen in CI: a resumed run stopped within its first second)."""

    pending = False

    def __call__(self, signum, frame) -> None:
        self.pending = True

    def hold(self) -> None:
        signal.signal(signal.SIGINT, self)

    def release(self) -> None:
        """From here on Ctrl-C is KeyboardInterrupt; one held meanwhile is raised now."""
        if signal.getsignal(signal.SIGINT) is self:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt


HELD_INTERRUPT = HeldInterrupt()


class ReleaseInterrupt(Callback):
    """Hydra callback (``hydra.callbacks`` in configs/config.yaml): the configuration is composed, a
    single run or a sweep's launcher may start, so Ctrl-C acts again."""

    def on_run_start(self, config, **kwargs) -> None:
        HELD_INTERRUPT.release()

    def on_multirun_start(self, config, **kwargs) -> None:
        HELD_INTERRUPT.release()


def keep_interrupts() -> None:
    """Install :func:`_redeliver_interrupt` (the command-line entry points call this first)."""
    sys.unraisablehook = _redeliver_interrupt
