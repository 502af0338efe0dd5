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
import hashlib
import io
import json
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

from deepcq import io as dio
from deepcq import rundir
from deepcq.config_check import check_values
from deepcq.envs.game import Game, maze_game, pursuit_game
from deepcq.methods import Method, get_method
from deepcq.params import Params, Prelearn
from deepcq.tabular.learner import DEFAULT_MEMORY_LIMIT, Prelearned, TrialResult, check_memory, prelearn, run_trial

RECORD_FIELDS = ("steps", "truncated", "collisions", "returns", "augmented")
#: Keys whose change does not change the results, so ``resume`` may differ in them.
NON_RESULT_KEYS = ("resume", "progress", "cache_dir", "hydra", "trials", "save_tables", "episodes_csv")
LAST = 100  # episodes that make up the thesis's final statistics


ConfigError = rundir.ConfigError
#: what reading a damaged ``.npz`` raises (truncated zip, empty file, missing member)
DAMAGED = (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError)


class DamagedFile(ValueError):
    """A result or cache file that cannot be read; the message is one line naming it."""


def make_game(env: dict, max_steps: int = 10_000, rewards: dict | None = None) -> Game:
    """The game an ``env`` config group describes, built once per process (the CLI's pre-check and
    the run share it: a large layout is parsed and built once)."""
    key = json.dumps([env, max_steps, rewards, _layout_content(env)], sort_keys=True, default=str)
    if key not in _GAMES:
        if len(_GAMES) >= 8:
            _GAMES.pop(next(iter(_GAMES)))
        _GAMES[key] = _build_game(env, max_steps, rewards)
    return _GAMES[key]


_GAMES: dict[str, Game] = {}


def _layout_content(env: dict) -> str | None:
    """A digest of a layout file's content, so an edited file is built anew."""
    layout = env.get("layout")
    if env.get("kind") != "maze" or not isinstance(layout, str) or "\n" in layout:
        return None
    try:
        return hashlib.sha256(Path(layout).read_bytes()).hexdigest()
    except OSError:
        return None


def _build_game(env: dict, max_steps: int, rewards: dict | None) -> Game:
    kind = env.get("kind")
    if kind == "maze":
        game = maze_game(env["layout"], rewards=rewards, max_steps=max_steps)
    elif kind == "pursuit":
        game = pursuit_game(env.get("pattern"), size=env.get("size", 7), n_agents=env.get("n_agents"),
                            rewards=rewards, max_steps=max_steps)
    elif kind == "generated":
        from deepcq.envs.generated import generated_game

        game = generated_game(**{k: v for k, v in env.items() if k not in ("kind", "name")}, rewards=rewards,
                              max_steps=max_steps)
    else:
        raise ConfigError(f"unknown env kind {kind!r}; allowed: maze, pursuit, generated")
    if env.get("name") and env["name"] not in ("maze", "pursuit", "generated"):
        game.name = env["name"]
    return game


def make_params(cfg: dict) -> Params:
    pre = cfg.get("prelearn", {})
    return Params(
        episodes=cfg.get("episodes"), epsilon=cfg["epsilon"], alpha=cfg["alpha"], gamma=cfg["gamma"],
        window=cfg["window"], p_th=cfg["p_th"],
        prelearn=Prelearn(**{k: pre[k] for k in ("episodes", "epsilon", "alpha", "gamma", "per_trial") if k in pre}),
    )


def check_config(cfg: dict) -> tuple[Game, Method, Params]:
    """Build and validate everything a run needs; raises ConfigError with one line."""
    try:
        check_values(cfg)
        if cfg.get("cache_dir") and (problem := rundir.creatable(Path(cfg["cache_dir"]))):
            raise ValueError(f"cache_dir {cfg['cache_dir']!r} cannot be created: {problem}")
        backend = cfg["backend"]["name"]
        if backend not in ("tabular", "mlp"):
            raise ValueError(f"unknown backend {backend!r}; allowed: tabular, mlp")
        method = get_method(cfg["method"]["name"])
        params = make_params(cfg)
        game = make_game(cfg["env"], cfg["max_steps"], cfg.get("rewards"))
        if backend == "mlp":
            from deepcq.neural.config import MLPConfig

            MLPConfig.from_dict(cfg["backend"])  # one-line ValueError if bad
        if backend == "tabular" and not method.prelearns:
            # JSQ/JSAQ refuse here, before anything is allocated or written (one line, exit 2 from the CLI)
            check_memory(game, method.family, int(cfg.get("memory_limit", DEFAULT_MEMORY_LIMIT)))
    except (ValueError, KeyError, TypeError) as exc:
        # a KeyError's str() is its repr, quotes included; other messages keep their own quotes
        raise ConfigError(str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)) from None
    except MemoryError as exc:
        raise ConfigError(str(exc)) from None
    return game, method, params


def game_digest(game: Game, pre: Prelearn, seed: int) -> str:
    """The prelearning cache's key: the game, the prelearning parameters and the seed."""
    h = hashlib.sha256()
    rundir.hash_game(h, game)
    h.update(json.dumps([game.kind, game.target, game.max_steps, game.random_placement, game.n_agents,
                         dataclasses.asdict(pre), seed]).encode())
    return h.hexdigest()[:20]


def cached_prelearn(game: Game, pre: Prelearn, seed: int, cache_dir: Path | None) -> Prelearned:
    """Prelearned tables, cached by every parameter that affects them (never reused across others)."""
    if cache_dir is None:
        return prelearn(game, pre, seed)
    path = Path(cache_dir) / f"{game.name}-{game_digest(game, pre, seed)}.npz"
    if path.exists():
        try:
            with np.load(path) as z:
                return Prelearned(z["q"], z["er"], z["er_n"], z["steps"])
        except DAMAGED as exc:
            warn_damaged_cache(path, exc)
    result = prelearn(game, pre, seed)
    dio.savez(path, **dataclasses.asdict(result))
    return result


def warn_damaged_cache(path: Path, exc: Exception) -> None:
    """One warning line; the caller recomputes the entry and writes it anew (atomically)."""
    print(f"warning: damaged prelearning cache {path} ({type(exc).__name__}); recomputing it", file=sys.stderr)


def trial_path(run_dir: Path, i: int) -> Path:
    return run_dir / "trials" / f"trial_{i:03d}.npz"


def save_trial(run_dir: Path, i: int, result: TrialResult, backend: str, save_tables: str = "all") -> None:
    records = {f: getattr(result, f) for f in RECORD_FIELDS}
    records["wall_s"] = np.array(result.wall_s)
    if save_tables == "none" or (save_tables == "first" and i > 0):
        dio.savez(trial_path(run_dir, i), **records)
    elif backend == "tabular":
        dio.savez(trial_path(run_dir, i), **records, **{f"table_{k}": v for k, v in result.tables.items()})
    else:
        dio.torch_save(trial_path(run_dir, i).with_suffix(".pt"), result.tables)
        dio.savez(trial_path(run_dir, i), **records)


def load_records(run_dir: Path, i: int) -> dict | None:
    """Trial ``i``'s records, None if it has no file; :class:`DamagedFile` if the file is unreadable."""
    path = trial_path(run_dir, i)
    if not path.exists():
        return None
    try:
        with np.load(path) as z:
            return {k: z[k] for k in (*RECORD_FIELDS, "wall_s")}
    except DAMAGED as exc:
        raise DamagedFile(f"{path} is damaged ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
                          ) from None


def load_tables(run_dir: Path, i: int = 0) -> dict:
    """The learned tables of trial ``i`` (tabular runs); :class:`DamagedFile` if unreadable."""
    path = trial_path(run_dir, i)
    try:
        with np.load(path) as z:
            return {k[len("table_"):]: z[k] for k in z.files if k.startswith("table_")}
    except DAMAGED as exc:
        raise DamagedFile(f"{path} is damaged ({type(exc).__name__})") from None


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


def _results(game, method, params, cfg, backend, todo, shared_pre, shared_nets, cache_dir, neural_cfg, progress):
    """``(trial, TrialResult)`` of every trial in ``todo``, as each finishes: one at a time, or (mlp,
    CQ family) ``backend.batch_trials`` trials trained together."""
    from deepcq import neural

    def pre_of(seed):
        return shared_pre if shared_pre is not None else cached_prelearn(game, params.prelearn, seed, cache_dir)

    if backend == "mlp" and method.prelearns:
        size = neural_cfg.batch_trials or len(todo)
        for start in range(0, len(todo), size):
            batch = todo[start:start + size]
            seeds = [cfg["seed"] + i for i in batch]
            pres = [shared_pre] if shared_pre is not None else [pre_of(s) for s in seeds]
            nets = [shared_nets] if shared_nets is not None else [
                neural.cached_prelearned_nets(game, params, neural_cfg, s, cache_dir, p) for s, p in zip(seeds, pres)]
            for b, result in neural.run_batch(game, method, params, seeds, neural_cfg, pres, nets, progress=progress):
                yield batch[b], result
        return
    for i in todo:
        seed = cfg["seed"] + i
        pre = pre_of(seed) if method.prelearns else None
        if backend == "mlp":
            yield i, neural.run_trial(game, method, params, seed, neural_cfg, pre=pre, progress=progress)
        else:
            yield i, run_trial(game, method, params, seed, pre=pre, progress=progress,
                               memory_limit=int(cfg.get("memory_limit", 4 * 2**30)))


def _config_for_compare(cfg: dict) -> dict:
    return {k: v for k, v in cfg.items() if k not in NON_RESULT_KEYS}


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
    old = yaml.safe_load(config_path.read_text())
    if _config_for_compare(old) != _config_for_compare(cfg):
        diff = sorted(k for k in set(old) | set(cfg) if k not in NON_RESULT_KEYS and old.get(k) != cfg.get(k))
        raise ConfigError(f"cannot resume {run_dir}: it was made with different settings ({', '.join(diff)})")
    rundir.check_game_stamp(run_dir, game)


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

    backend = cfg["backend"]["name"]
    rundir.clear_partial_writes(run_dir)
    if cfg.get("resume"):
        _check_resumable(cfg, run_dir, game)
    else:
        rundir.clear_results(run_dir)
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
    neural = neural_cfg = None
    if backend == "mlp":
        from deepcq import neural

        neural_cfg = neural.MLPConfig.from_dict(cfg["backend"])
    bar = tqdm(total=len(todo) * episodes, desc=f"{method.name} {backend} {game.name}", unit="ep",
               disable=not cfg.get("progress", True), leave=False)
    t0 = time.perf_counter()
    interrupted = False
    try:  # Ctrl-C anywhere from prelearning (and its compilation) on keeps what finished
        shared_pre = shared_nets = None
        if method.prelearns and not params.prelearn.per_trial and todo:
            shared_pre = cached_prelearn(game, params.prelearn, cfg["seed"], cache_dir)
            if backend == "mlp":
                shared_nets = neural.cached_prelearned_nets(game, params, neural_cfg, cfg["seed"], cache_dir,
                                                            shared_pre)
        for i, result in _results(game, method, params, cfg, backend, todo, shared_pre, shared_nets, cache_dir,
                                  neural_cfg, bar.update):
            save_trial(run_dir, i, result, backend, cfg.get("save_tables", "all"))
            finished[i] = load_records(run_dir, i)
    except KeyboardInterrupt:
        interrupted = True
        log(f"interrupted: {len(finished)} of {trials} trials finished and kept; rerun with resume=true to continue")
    finally:
        bar.close()
    records = [finished[i] for i in sorted(finished)]
    if not records:
        raise SystemExit(130)
    if cfg.get("episodes_csv", True):
        dio.write_text(run_dir / "episodes.csv", episodes_csv(records))
    summary = summarize(records, game.n_agents)
    summary.update({
        "method": method.name, "switches": method.switches(), "env": game.name, "backend": backend,
        "seed": cfg["seed"], "trials": trials, "episodes": episodes, "complete": len(records) == trials,
        "wall_s": time.perf_counter() - t0, "n_agents": game.n_agents,
    })
    if beyond:
        summary["trials_kept_beyond"] = beyond
    dio.write_json(run_dir / "summary.json", summary)
    if interrupted:
        raise SystemExit(130)
    return summary
