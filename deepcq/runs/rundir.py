"""What keeps a run directory to one run: a lock while a run writes it, the game it was made for,
and no result file of an earlier run left beside a fresh one (docs/reliability.md)."""

from __future__ import annotations

import contextlib
import glob
import hashlib
import json
import os
import re
import shutil
from pathlib import Path

from deepcq import io as dio
from deepcq.envs.game import hash_game

LOCK_NAME = ".lock"
GAME_STAMP = "game.json"
LOGS = "logs"  # deepcq.runs.loggers writes under it
#: result files a fresh run removes before it starts (``trials/`` is emptied too)
RESULT_FILES = ("summary.json", "episodes.csv", GAME_STAMP)


#: settings that change no result (dotted prefixes): a run's directory name and digest leave them out, so a
#: rerun that differs only in them finds its earlier run (docs/reliability.md, "Run directories")
RESULT_FREE = ("logger", "progress", "resume", "overwrite", "verbose", "checkpoint_every", "cache_dir", "hydra",
               "experiment", "backend.num_threads", "backend.batch_trials")
#: what the path spells out already (``<experiment>/<env>/<method>-<backend>-seed<seed>``): not repeated
#: in the name's readable part
IN_PATH = ("method", "backend", "env", "seed", "experiment")
DIGEST_LEN = 8
NAME_PART_MAX = 80  # characters of the readable part (the overrides); the digest tells longer ones apart


def _free(key: str, keys: tuple[str, ...]) -> bool:
    return any(key == k or key.startswith(k + ".") for k in keys)


#: Result keys added after runs were made (dotted paths), with what a run directory without one ran:
#: the thesis's partner draw, a fixed prelearning length, the torch prelearning engine (the only one
#: before the key), exact ties, no online offsets, no escape, the reward detector; None: settings that change no run of the
#: methods there were before them (the deep family's), compared as the resumed run's own values
ADDED_KEYS = {"partner": "random", "prelearn.stop": "fixed", "prelearn.check_every": 100,
              "prelearn.stable_checks": 5, "prelearn.settle": False, "backend.prelearn_engine": "torch", "backend.deep": None,
              "backend.tie_tolerance": 0.0, "backend.offset_td": 0.0,
              "escape": "none", "escape_after": 500, "escape_probe": 300, "escape_window": 100,
              "detector": "reward", "detector_effect": 0.5, "detector_radius": 0,
              "backend.engine": "torch"}

#: the keys of :data:`ADDED_KEYS` added after run directories had digests: left out of the digest at
#: the value every earlier run had, so an earlier run keeps its directory
LATER_KEYS = {k: ADDED_KEYS[k] for k in ("prelearn.settle", "detector_radius", "backend.engine")}


def result_settings(cfg: dict) -> dict:
    """The dotted settings of ``cfg`` that can change a result (all but :data:`RESULT_FREE`)."""
    from deepcq.runs.schema import flatten

    return {k: v for k, v in flatten(cfg).items()
            if not _free(k, RESULT_FREE) and not (k in LATER_KEYS and v == LATER_KEYS[k])}


def config_digest(cfg: dict) -> str:
    """A short digest of every result-affecting setting of the resolved config ``cfg``."""
    text = json.dumps(result_settings(cfg), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:DIGEST_LEN]


def overrides_part(overrides: list[str]) -> str:
    """The readable part of a run directory's name: the command line's result-affecting overrides, sorted,
    ``key=value`` joined by commas, each value and the whole shortened when long."""
    parts = []
    for text in overrides:
        key, sep, value = text.lstrip("+~").partition("=")
        key = key.split("@")[0]
        if not sep or _free(key, RESULT_FREE) or _free(key, IN_PATH) or key.startswith("hydra"):
            continue
        value = re.sub(r"[^A-Za-z0-9_.,+=-]", "_", value)
        parts.append(f"{key}={value if len(value) <= 24 else value[:23] + '~'}")
    part = ",".join(sorted(parts))
    return part if len(part) <= NAME_PART_MAX else part[: NAME_PART_MAX - 1] + "~"


def run_dir_name(parent: str | Path, cfg: dict, overrides: list[str]) -> str:
    """``<method>-<backend>-seed<seed>-<digest>[,<overrides>]``: the name of the run directory of ``cfg``
    under ``parent``.  Two configurations that differ in a result never share it (the digest); one that
    differs only in how it was typed (``epsilon=0.1`` given or left at its default, overrides reordered)
    finds the directory an earlier run of it made."""
    head = f"{run_name(cfg['method']['name'], cfg['backend']['name'], cfg['seed'])}-{config_digest(cfg)}"
    try:
        earlier = sorted(p.name for p in Path(parent).glob(f"{glob.escape(head)}*")
                         if p.is_dir() and (p.name == head or p.name.startswith(head + ",")))
    except OSError:
        earlier = []
    if earlier:
        return earlier[0]
    part = overrides_part(overrides)
    return f"{head},{part}" if part else head


def run_name(method: str, variant: str, seed: int | str) -> str:
    """The one spelling of a run directory's name, ``<method>-<variant>-seed<seed>`` (variant: the
    backend, or a study's setting; configs/config.yaml's ``hydra.run.dir`` through the ``run_name``
    resolver); ``"*"`` parts make the glob that finds such runs."""
    return f"{method}-{variant}-seed{seed}"


class ConfigError(ValueError):
    """A bad configuration value or an unusable run directory; the message is one line."""


@contextlib.contextmanager
def locked(run_dir: Path):
    """Hold ``run_dir`` for this process: a second run into it refuses in one line. The lock is an
    ``flock`` (through ``filelock``), which the system drops when the holder dies, so a killed run
    never leaves it stuck."""
    from filelock import FileLock, Timeout

    lock = FileLock(run_dir / LOCK_NAME, timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise ConfigError(f"run directory {run_dir} is in use by another run; wait for it to end or choose "
                          "another hydra.run.dir") from None
    try:
        yield
    finally:
        lock.release()


def held_by_another(run_dir: Path) -> bool:
    """Whether another process holds ``run_dir`` now (checked without creating anything)."""
    from filelock import FileLock, Timeout

    if not (run_dir / LOCK_NAME).exists():
        return False
    lock = FileLock(run_dir / LOCK_NAME, timeout=0)
    try:
        lock.acquire()
    except Timeout:
        return True
    lock.release()
    return False


def clear_results(run_dir: Path, logs: bool = False) -> None:
    """A fresh run's first act: no summary, episode table, game stamp, trial or mid-trial checkpoint
    of an earlier run is left to be read as this run's.  The loggers' files go only with ``logs`` (``overwrite=true``): a
    logger switch never removes another logger's files."""
    for name in RESULT_FILES:
        (run_dir / name).unlink(missing_ok=True)
    for old in sorted((run_dir / "trials").glob("trial_*")):
        old.unlink()
    shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)  # mid-trial states of the earlier run
    if logs:
        shutil.rmtree(run_dir / LOGS, ignore_errors=True)  # the loggers' files of the run it replaces


def clear_partial_writes(run_dir: Path) -> None:
    """Remove the temporary files of writes a killed run left half done (``io.atomic_path``'s
    ``.NAME.*``); called with the lock held, so no live writer owns them."""
    for folder, names in ((run_dir, ("config.yaml", *RESULT_FILES)), (run_dir / "trials", ("trial_",))):
        for name in names:
            for tmp in folder.glob(f".{name}*"):
                if tmp.is_file():
                    tmp.unlink()


def game_fingerprint(game) -> str:
    """A digest of the built game (cells, moves, starts, goals, rewards, cap): two runs with the
    same one learned on the same game, whatever the config said."""
    h = hashlib.sha256()
    hash_game(h, game)
    h.update(json.dumps([game.kind, game.target, game.max_steps, game.random_placement, game.n_agents]).encode())
    return h.hexdigest()[:20]


def write_game_stamp(run_dir: Path, game) -> None:
    dio.write_json(run_dir / GAME_STAMP, {"fingerprint": game_fingerprint(game), "name": game.name,
                                          "n_agents": game.n_agents, "n_cells": game.n_cells})


def check_game_stamp(run_dir: Path, game, what: str = "resume") -> None:
    """Refuse (one line) when ``run_dir`` was made for another game than ``game``, e.g. a layout file
    edited in place since."""
    path = run_dir / GAME_STAMP
    if not path.exists():
        return
    try:
        old = json.loads(path.read_text())["fingerprint"]
    except (ValueError, KeyError, TypeError):
        raise ConfigError(f"cannot {what} {run_dir}: its {GAME_STAMP} is damaged") from None
    if old != game_fingerprint(game):
        raise ConfigError(f"cannot {what} {run_dir}: it was made for another game than the one this "
                          f"configuration builds (was the layout file edited?)")


def creatable(path: Path) -> str | None:
    """Why the directory ``path`` cannot be created or written (None when it can), found without
    creating anything."""
    path = Path(os.path.abspath(path))
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is not a directory"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{probe} is not writable"
    return None


def make_dir(path: Path, what: str) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the {what} {path}: {exc.strerror or exc}") from None
