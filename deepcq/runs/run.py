"""One training run: trials of a method on a game, written to a run directory.

Layout of a run directory::

    config.yaml         the resolved configuration
    trials/trial_000.npz  per-episode records and learned tables of each finished trial
                          (mlp: tables in trial_000.pt)
    episodes.csv        every episode of every finished trial
    summary.json        the thesis's statistics (docs/behaviour.md 6), the seed and the method's switches

Every file is written atomically; a finished trial is never recomputed when ``resume`` is on, so an
interrupted run keeps what it finished and continues from there.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import time
from pathlib import Path

import numpy as np

from deepcq import io as dio
from deepcq import prelearning
from deepcq.runs import phases, rundir
from deepcq.backends import Backend, Starts, get_backend
from deepcq.runs.loggers import TrialLogger, check_logger
from deepcq.envs.configured import make_game
from deepcq.envs.game import Game
from deepcq.methods import Method, get_method
from deepcq.tabular.settle import check_settles
from deepcq.params import AUTO_FIELDS, DEFAULT_CHECKPOINT_EVERY, ESCAPE_KEYS, Params, Prelearn, RunSettings
from deepcq.checkpoint import Checkpoints
from deepcq.results import DAMAGED, RECORD_FIELDS, TrialResult
from deepcq.runs.schema import check as check_schema

#: Keys whose change does not change the results, so ``resume`` may differ in them.
NON_RESULT_KEYS = ("resume", "overwrite", "verbose", "checkpoint_every", "progress", "cache_dir", "hydra", "trials", "save_tables", "episodes_csv",
                   "logger")
LAST = 100  # episodes that make up the thesis's final statistics
#: result keys added after runs were made, with what an earlier run ran (defined beside the digest)
ADDED_KEYS = rundir.ADDED_KEYS


ConfigError = rundir.ConfigError


class DamagedFile(ValueError):
    """A result or cache file that cannot be read; the message is one line naming it."""


def make_params(cfg: dict) -> Params:
    pre = cfg.get("prelearn", {})
    return Params(
        episodes=cfg.get("episodes"), epsilon=cfg["epsilon"], alpha=cfg["alpha"], gamma=cfg["gamma"],
        window=cfg["window"], p_th=cfg["p_th"], partner=cfg.get("partner", "random"),
        **{k: cfg[k] for k in (*ESCAPE_KEYS, "detector", "detector_effect", "detector_radius") if k in cfg},
        prelearn=Prelearn(**{k: pre[k] for k in ("episodes", "epsilon", "alpha", "gamma", "per_trial", "settle", *AUTO_FIELDS)
                             if k in pre}),
    )


def check_config(cfg: dict) -> tuple[Game, Method, Params]:
    """Build and validate everything a run needs; raises ConfigError with one line.  The schema checks
    the types (:mod:`deepcq.runs.schema`), the settings' dataclasses the ranges, the game its layout."""
    try:
        check_schema(cfg)
        RunSettings.of(cfg)
        check_logger(cfg.get("logger"))
        if cfg.get("cache_dir") and (problem := rundir.creatable(Path(cfg["cache_dir"]))):
            raise ValueError(f"cache_dir {cfg['cache_dir']!r} cannot be created: {problem}")
        backend = get_backend(cfg["backend"]["name"])
        method = get_method(cfg["method"]["name"])
        params = make_params(cfg)
        game = make_game(cfg["env"], cfg["max_steps"], cfg.get("rewards"))
        if params.escape != "none" and not method.update_unaugmented:
            raise ValueError(f"escape={params.escape} applies to methods that update Q_k (wU: gpcqwu); "
                             f"{method.name} does not")
        if params.escape != "none" and cfg["backend"]["name"] != "tabular":
            raise ValueError(f"escape={params.escape} is built for backend=tabular only, "
                             f"not backend={cfg['backend']['name']}")
        if params.prelearn.settle:
            check_settles(game)
        if params.detector_radius and game.kind != "maze":
            raise ValueError(f"detector_radius={params.detector_radius} needs a maze game, not {game.kind} "
                             f"{game.name!r} (its states are offsets to the target; detector_radius=0: every agent)")
        if params.detector != "reward" and not method.prelearns:
            raise ValueError(f"detector={params.detector} applies to the CQ family, which detects interference; "
                             f"{method.name} does not")
        # e.g. JSQ/JSAQ refuse here, before anything is allocated or written (one line, exit 2 from the CLI)
        backend.check_fits(game, method, backend.check(cfg))
    except (ValueError, KeyError, TypeError) as exc:
        # a KeyError's str() is its repr, quotes included; other messages keep their own quotes
        raise ConfigError(str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)) from None
    except MemoryError as exc:
        raise ConfigError(str(exc)) from None
    return game, method, params


def trial_path(run_dir: Path, i: int) -> Path:
    return run_dir / "trials" / f"trial_{i:03d}.npz"


def save_trial(run_dir: Path, i: int, result: TrialResult, backend: Backend, save_tables: str = "all") -> None:
    records = {f: getattr(result, f) for f in RECORD_FIELDS}
    records["wall_s"] = np.array(result.wall_s)
    if save_tables == "none" or (save_tables == "first" and i > 0):
        dio.savez(trial_path(run_dir, i), **records)
    else:
        backend.write_trial(trial_path(run_dir, i), records, result.tables)


def _read_npz(path: Path, read):
    """``read(npz)`` of the file at ``path``; :class:`DamagedFile` (one line naming it) if it is unreadable."""
    try:
        with np.load(path) as z:
            return read(z)
    except DAMAGED as exc:
        detail = str(exc).splitlines()[0] if str(exc) else ""
        raise DamagedFile(f"{path} is damaged ({type(exc).__name__}{': ' + detail if detail else ''})") from None


def load_records(run_dir: Path, i: int) -> dict | None:
    """Trial ``i``'s records, None if it has no file; :class:`DamagedFile` if the file is unreadable."""
    path = trial_path(run_dir, i)
    if not path.exists():
        return None
    return _read_npz(path, lambda z: {k: z[k] for k in (*RECORD_FIELDS, "wall_s")})


def load_tables(run_dir: Path, i: int = 0) -> dict:
    """The learned tables of trial ``i`` (tabular runs); :class:`DamagedFile` if unreadable."""
    return _read_npz(trial_path(run_dir, i),
                     lambda z: {k[len("table_"):]: z[k] for k in z.files if k.startswith("table_")})


def episodes_csv(records: list[dict]) -> str:
    n = records[0]["returns"].shape[1]
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["trial", "episode", "steps", "truncated", "collisions"]
               + [f"return_agent_{k + 1}" for k in range(n)] + [f"augmented_agent_{k + 1}" for k in range(n)])
    for t, rec in enumerate(records):
        for e in range(len(rec["steps"])):
            w.writerow([t, e, int(rec["steps"][e]), int(rec["truncated"][e]), int(rec["collisions"][e])]
                       + [repr(float(x)) for x in rec["returns"][e]] + [int(x) for x in rec["augmented"][e]])
    return out.getvalue()


def summarize(records: list[dict], n_agents: int, last: int = LAST) -> dict:
    """docs/behaviour.md 6: last ``last`` episodes of all trials pooled; augmented pairs at trial end."""
    tail = np.concatenate([r["steps"][-last:] for r in records]).astype(float)
    trunc = np.concatenate([r["truncated"][-last:] for r in records])
    aug = np.array([r["augmented"][-1] for r in records], dtype=float)  # [trials, agents]
    agent_steps = sum(int(r["steps"].sum()) for r in records) * n_agents
    wall = float(sum(float(r["wall_s"]) for r in records))
    std = lambda x: float(np.std(x, ddof=1)) if len(x) > 1 else 0.0  # noqa: E731
    return {
        "steps_mean": float(tail.mean()),
        "steps_std": std(tail),
        "truncated_share": float(trunc.mean()),
        "finished_share": float(1.0 - trunc.mean()),
        "augmented_mean": float(aug[:, 0].mean()),
        "augmented_std": std(aug[:, 0]),
        "augmented_per_agent": [{"mean": float(aug[:, k].mean()), "std": std(aug[:, k])} for k in range(n_agents)],
        "agent_steps": agent_steps,
        "learn_wall_s": wall,
        "agent_steps_per_s": agent_steps / wall if wall > 0 else float("nan"),
        "trials_done": len(records),
        "curve": learning_curve(records).tolist(),
    }


def learning_curve(records: list[dict], block: int = 100) -> np.ndarray:
    """Mean steps per block of ``block`` episodes, averaged over trials (docs/behaviour.md 6)."""
    steps = np.stack([r["steps"] for r in records]).astype(float)
    n_blocks = steps.shape[1] // block
    return steps[:, : n_blocks * block].reshape(len(records), n_blocks, block).mean(axis=2).mean(axis=0)


def _starts(backend: Backend, game: Game, params: Params, settings, seed: int, cache_dir: Path,
            show: bool = False) -> Starts:
    """What the CQ-family trials start from: the tabular prelearned tables (cached, shared by every
    backend) and the backend's own prelearning on top; once for all trials unless ``per_trial``."""

    def of_seed(s: int):
        pre = prelearning.cached_prelearn(game, params.prelearn, s, cache_dir, show)
        with phases.elapsed(f"prelearning the {backend.name} networks of {game.name} (seed {s}; cached after)",
                            show and backend.name != "tabular"):
            return backend.prelearn(game, params, settings, s, cache_dir, pre)

    return Starts(of_seed=of_seed) if params.prelearn.per_trial else Starts(shared=of_seed(seed))


def resume_settings(cfg: dict) -> dict:
    """The dotted settings a resumed run must share with the run it continues: every result-affecting one
    (:func:`deepcq.runs.rundir.result_settings`) but :data:`NON_RESULT_KEYS` (``trials``: a resume may
    add or report fewer trials)."""
    return {k: v for k, v in rundir.result_settings(cfg).items() if k.split(".")[0] not in NON_RESULT_KEYS}


def run(cfg: dict, run_dir: str | Path, launch_dir: str | Path | None = None, log=print) -> dict:
    """Run (or resume) all trials of ``cfg`` in ``run_dir``; returns the summary. The directory is
    locked for the whole run (a second run into it refuses) and holds one run's results only."""
    game, method, params = check_config(cfg)
    run_dir = Path(run_dir)
    launch = Path(launch_dir) if launch_dir is not None else Path.cwd()
    cache_dir = Path(cfg["cache_dir"]) if cfg.get("cache_dir") else launch / ".cache" / "prelearn"
    rundir.make_dir(run_dir, "run directory")
    rundir.make_dir(cache_dir, "cache directory")
    with rundir.locked(run_dir):
        return _run_locked(cfg, run_dir, cache_dir, game, method, params, log)


def _check_resumable(cfg: dict, run_dir: Path, game: Game) -> None:
    import yaml

    config_path = run_dir / "config.yaml"
    if not config_path.exists():
        return
    _, _, diff = _settings_diff(resume_settings(yaml.safe_load(config_path.read_text())), resume_settings(cfg))
    if diff:
        raise ConfigError(f"cannot resume {run_dir}: it was made with different settings ({', '.join(diff)})")
    rundir.check_game_stamp(run_dir, game)


@dataclasses.dataclass
class Held:
    """What a run directory holds for the configuration about to run in it (:func:`existing_run`)."""

    run_dir: Path
    state: str  # empty (nothing finished), complete, unfinished (some trials finished), other (another configuration's)
    summary: dict | None = None
    records: list = dataclasses.field(default_factory=list)
    detail: str = ""

    def refuse(self) -> None:
        """One line (ConfigError) unless the directory holds nothing finished of another run."""
        if self.state == "unfinished":
            raise ConfigError(f"run directory {self.run_dir} holds an unfinished run of these settings ({self.detail}); "
                              "resume=true continues it, overwrite=true starts it again")
        if self.state == "other":
            raise ConfigError(f"run directory {self.run_dir} holds the results of another configuration ({self.detail}); "
                              "choose another hydra.run.dir, or overwrite=true to replace them")


def has_results(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds anything a finished trial or a run's summary left (or a mid-trial checkpoint)."""
    return ((run_dir / "summary.json").exists() or any((run_dir / "trials").glob("trial_*.npz"))
            or any((run_dir / "checkpoints").glob("*")))


def existing_run(cfg: dict, run_dir: Path, game: Game) -> Held:
    """What ``run_dir`` holds for ``cfg``: nothing finished, ``cfg``'s complete run (its summary and
    records), an unfinished run of ``cfg``, or another configuration's results.  Settings that change no
    result (:data:`deepcq.runs.rundir.RESULT_FREE`) may differ."""
    import yaml

    run_dir = Path(run_dir)
    if not has_results(run_dir):
        return Held(run_dir, "empty")
    try:
        old = rundir.result_settings(yaml.safe_load((run_dir / "config.yaml").read_text()))
    except (OSError, yaml.YAMLError, AttributeError):
        return Held(run_dir, "other", detail="its config.yaml is missing or damaged")
    old, new, diff = _settings_diff(old, rundir.result_settings(cfg))
    if diff:
        shown = ", ".join(f"{k}: {old.get(k)!r} there, {new.get(k)!r} here" for k in diff[:3])
        return Held(run_dir, "other", detail=shown + (f" and {len(diff) - 3} more" if len(diff) > 3 else ""))
    try:
        rundir.check_game_stamp(run_dir, game, "reuse")
    except ConfigError as exc:
        return Held(run_dir, "other", detail=str(exc).split(": ", 1)[-1])
    episodes = make_params(cfg).budget(get_method(cfg["method"]["name"]).family)
    finished, todo = _finished_trials(dict(cfg, resume=True), run_dir, episodes, log=lambda *_: None)
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        summary = None
    if not todo and summary is not None and summary.get("complete"):
        return Held(run_dir, "complete", summary=summary, records=[finished[i] for i in sorted(finished)])
    done = sum(1 for i in range(cfg["trials"]) if trial_path(run_dir, i).exists())
    return Held(run_dir, "unfinished", detail=f"{done} of {cfg['trials']} trials finished")


def _settings_diff(old: dict, new: dict) -> tuple[dict, dict, list[str]]:
    """Two runs' dotted settings, each completed with the :data:`ADDED_KEYS` it lacks, and the sorted keys
    in which they differ."""
    old, new = _with_added_keys(old, new), _with_added_keys(new, old)
    return old, new, sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))


def _with_added_keys(flat: dict, other: dict) -> dict:
    """The dotted settings ``flat`` with each :data:`ADDED_KEYS` key it lacks: what a run made before
    the key ran, or (None) ``other``'s value."""
    out = dict(flat)
    for key, then in ADDED_KEYS.items():
        under = lambda c: {k: v for k, v in c.items() if k == key or k.startswith(key + ".")}  # noqa: E731
        if not under(flat):
            out.update(under(other) if then is None else {key: then})
    return out


def _finished_trials(cfg: dict, run_dir: Path, episodes: int, log) -> tuple[dict[int, dict], list[int]]:
    """The trials a resumed run keeps (complete, readable) and the ones it (re)runs."""
    finished, todo = {}, []
    for i in range(cfg["trials"]):
        try:
            rec = load_records(run_dir, i) if cfg.get("resume") else None
        except DamagedFile as exc:
            log(f"{exc}; rerunning trial {i}")
            rec = None
        if rec is not None and len(rec["steps"]) == episodes:
            finished[i] = rec
        else:
            todo.append(i)
    return finished, todo


def _run_locked(cfg, run_dir: Path, cache_dir: Path, game: Game, method: Method, params: Params, log) -> dict:
    import yaml
    from tqdm import tqdm

    backend = get_backend(cfg["backend"]["name"])
    settings = backend.check(cfg)
    rundir.clear_partial_writes(run_dir)
    if cfg.get("overwrite"):
        rundir.clear_results(run_dir, logs=True)
    elif cfg.get("resume"):
        _check_resumable(cfg, run_dir, game)
    else:
        held = existing_run(cfg, run_dir, game)
        if held.state == "complete":
            TrialLogger(cfg, run_dir).backfill(held.records, log)
            return {**held.summary, "already_complete": True}
        held.refuse()
        rundir.clear_results(run_dir)  # what is left is no finished result: a run killed before its first trial
    dio.write_text(run_dir / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))
    rundir.write_game_stamp(run_dir, game)

    episodes = params.budget(method.family)
    trials = cfg["trials"]
    finished, todo = _finished_trials(cfg, run_dir, episodes, log)
    if finished:
        log(f"resuming {run_dir}: {len(finished)} of {trials} trials already finished")
    beyond = sorted(int(p.stem.split("_")[1]) for p in (run_dir / "trials").glob("trial_*.npz")
                    if int(p.stem.split("_")[1]) >= trials)
    if beyond:
        log(f"keeping trials {beyond[0]}-{beyond[-1]} of an earlier run with more trials on disk; "
            f"this summary reports trials 0-{trials - 1}")
    show = bool(cfg.get("progress", True))
    log(phases.first_line(cfg, method, backend.name, game, params, run_dir, episodes, settings))
    t0 = time.perf_counter()
    interrupted = False
    bar = None
    logger = TrialLogger(cfg, run_dir)
    checkpoints = Checkpoints(run_dir, cfg.get("checkpoint_every", DEFAULT_CHECKPOINT_EVERY), log)  # mid-trial
    if logger.active:
        checkpoints.on_records = logger.log_progress  # the loggers see a running trial's episodes
    try:  # Ctrl-C anywhere from prelearning (and its compilation) on keeps what finished
        if todo:
            phases.compile_once(backend.name, method.family, show, log)
        t0 = time.perf_counter()
        starts = (_starts(backend, game, params, settings, cfg["seed"], cache_dir, show)
                  if method.prelearns and todo else None)
        bar = tqdm(total=len(todo) * episodes, desc=f"{method.name} {backend.name} {game.name}", unit="ep",
                   disable=not show)
        seeds = {i: cfg["seed"] + i for i in todo}
        for i, result in backend.trials(game, method, params, settings, seeds, starts, bar.update, checkpoints):
            save_trial(run_dir, i, result, backend, cfg.get("save_tables", "all"))
            checkpoints.trial_done(i)
            finished[i] = load_records(run_dir, i)
            logger.log_trial(i, finished[i])
        bar.n = bar.total  # every episode ran: the bar ends at 100 %
    except KeyboardInterrupt:
        interrupted = True
        if bar is not None:
            bar.close()
        log(f"interrupted: {len(finished)} of {trials} trials finished and kept ({checkpoints.reached()}); "
            "rerun with resume=true to continue")
    finally:
        if bar is not None:
            bar.close()
        logger.close()
    records = [finished[i] for i in sorted(finished)]
    if not records:
        raise SystemExit(130)
    if cfg.get("episodes_csv", True):
        dio.write_text(run_dir / "episodes.csv", episodes_csv(records))
    summary = summarize(records, game.n_agents)
    summary.update({
        "method": method.name, "switches": method.switches(), "env": game.name, "backend": backend.name,
        "seed": cfg["seed"], "trials": trials, "episodes": episodes, "complete": len(records) == trials,
        "wall_s": time.perf_counter() - t0, "n_agents": game.n_agents,
    })
    if beyond:
        summary["trials_kept_beyond"] = beyond
    dio.write_json(run_dir / "summary.json", summary)
    if interrupted:
        raise SystemExit(130)
    return summary
