"""The thesis's evaluation as one command: every method on every game, with the thesis's protocol.

    python -m deepcq.reproduce [trials=50] [games=isr,cmu] [methods=cq,gpcq] [jobs=2] [pursuit_max_steps=1000]

Each (method, game) cell is a normal run directory (the same one ``train.py experiment=thesis``
writes: ``outputs/thesis/<game>/<method>-tabular-seed0``), run through :func:`deepcq.runs.run.run`.
Cells run in parallel over the local cores (joblib processes), heaviest first; a finished cell is
skipped when rerun and an unfinished one resumes from its finished trials.  Every invocation's wall
time is logged in ``outputs/thesis/reproduce.json``; the report states their sum.

Deviation (documented in docs/results.md): the pursuit cells cap episodes at ``pursuit_max_steps``
(default 1,000) instead of docs/behaviour.md's 10,000.  GCQ and GPCQ deadlock on pursuit patterns 5-7,
so every one of their 10,000 episodes runs to the cap: at 10,000 those cells alone take about
2 x 10^10 joint steps (hours on two cores); at 1,000 the whole protocol fits the 30-minute target.
Runs that finish never come near the cap (their truncated share is reported).
``pursuit_max_steps=10000`` runs the exact protocol.

Launchers (``python -m deepcq.compare`` takes the same options): ``launcher=joblib`` (the default)
runs the cells in ``jobs`` local processes; ``launcher=submitit_slurm`` submits every cell as one job
of a Slurm job array through submitit (as ``train.py -m hydra/launcher=submitit_slurm`` does), waits
for them and collects the run directories as above, so the whole grid runs on a cluster with

    python -m deepcq.reproduce launcher=submitit_slurm launcher.partition=NAME [launcher.timeout_min=120]

``launcher=submitit_local`` runs the same job array as local processes, all at once (for testing).
Their ``launcher.KEY=VALUE`` options (passed to ``submitit.AutoExecutor.update_parameters``):
``folder`` (the jobs' logs and pickles; default ``out/.submitit/%j``), ``timeout_min`` (default 60),
``cpus_per_task``, ``mem_gb``, ``gpus_per_node``, ``name`` (the job name), the Slurm ones
``partition``, ``qos``, ``account``, ``constraint``, ``array_parallelism`` (the most jobs of the
array running at once), and ``poll_s`` (seconds between checks of the jobs; default 1 local, 10
Slurm).  A failed job is reported as one line naming its cell and the job's stderr file; the others
are collected and the command exits 1.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

from deepcq import io as dio
from deepcq.methods import BASELINES, CQ_FAMILY
from deepcq.runs.rundir import run_name
from deepcq.studies.pages import Key, defaults, key_help, print_help, wants_help

#: the repository's Hydra config groups (``configs/`` beside the package, as ``train.py`` reads them)
CONFIGS = Path(__file__).resolve().parents[2] / "configs"
MAZES = ("tunnel_to_goal", "isr", "cit", "cmu", "tunnel_to_goal3")
THESIS_PURSUIT = tuple(f"pursuit{i}" for i in range(1, 8))
EXTRA_PURSUIT = ("pursuit_id3", "pursuit_id5", "pursuit_id9")  # the original's patterns the thesis did not use
GAMES = MAZES + THESIS_PURSUIT + EXTRA_PURSUIT
GRID_METHODS = BASELINES + CQ_FAMILY  # the reproduce grid, baselines first (methods.METHODS is the registry)
#: Rough relative cost of a cell (for scheduling the heaviest first).
_HEAVY = {("jsaq", "cmu"): 40, ("jsaq", "tunnel_to_goal3"): 30, ("jsq", "tunnel_to_goal3"): 15, ("jsq", "cmu"): 12}


def env_overrides(game: str) -> list[str]:
    if game.startswith("pursuit_id"):
        return ["env=pursuit", f"env.pattern={int(game[len('pursuit_id'):])}", f"env.name={game}"]
    return [f"env={game}"]


PURSUIT_MAX_STEPS = 1_000


def cell_config(method: str, game: str, trials: int, extra: list[str], pursuit_max_steps: int = PURSUIT_MAX_STEPS) -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    cap = [f"max_steps={pursuit_max_steps}"] if game.startswith("pursuit") else []
    overrides = [f"method={method}", *env_overrides(game), "experiment=thesis", f"trials={trials}", *cap,
                 "progress=false", "resume=true", "save_tables=first", "episodes_csv=false",
                 f"cache_dir={Path.cwd() / '.cache' / 'prelearn'}", *extra]
    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIGS)):
        cfg = compose(config_name="config", overrides=overrides)
    return OmegaConf.to_container(cfg, resolve=True)


def cell_dir(out: Path, method: str, game: str, seed: int = 0, tag: str = "") -> Path:
    return out / game / tagged(run_name(method, "tabular", seed), tag)


def seed_of(extra: list[str]) -> int:
    """The seed an override list sets (the last ``seed=N``), else the configs' 0: the ``seed<N>`` of a
    cell's directory name."""
    seeds = [o.partition("=")[2] for o in extra if o.lstrip("+~").partition("=")[0] == "seed"]
    return int(seeds[-1]) if seeds and seeds[-1].isdigit() else 0


def tagged(name: str, tag: str) -> str:
    """A cell's directory name: ``name`` at the study's default settings, ``name-<tag>`` at others."""
    return f"{name}-{tag}" if tag else name


#: a cell directory's name at other settings than the study's defaults ends in ``-seed<N>-<8 hex>``
TAGGED = re.compile(r".+-seed\d+-[0-9a-f]{8}")


def is_tagged(name: str) -> bool:
    return TAGGED.fullmatch(name) is not None


def result_view(cfg: dict) -> dict:
    """The dotted settings of ``cfg`` a resumed run must share (``run.resume_settings`` but the seed,
    which the directory's name holds), with the value of every ``run.ADDED_KEYS`` key it lacks."""
    from deepcq.runs.run import ADDED_KEYS, resume_settings

    flat = {k: v for k, v in resume_settings(cfg).items() if k != "seed"}
    for key, then in ADDED_KEYS.items():
        if then is not None and not any(k == key or k.startswith(key + ".") for k in flat):
            flat[key] = then
    return flat


def settings_tag(cfg: dict, base: dict) -> str:
    """'' when the cell ``cfg`` has the result settings of ``base`` (the same cell at the study's
    defaults), else 8 hex digits of the settings in which they differ: a cell of other settings gets a
    directory of its own (``<name>-<tag>``), so it neither refuses to resume the default cell nor
    mixes with it, and the same settings find their directory again."""
    a, b = result_view(cfg), result_view(base)
    diff = {k: a.get(k) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}
    if not diff:
        return ""
    return hashlib.sha256(json.dumps(diff, sort_keys=True, default=str).encode()).hexdigest()[:8]


@functools.lru_cache(maxsize=512)
def _cell_config(method: str, game: str, trials: int, extra: tuple, cap: int) -> str:
    return json.dumps(cell_config(method, game, trials, list(extra), cap))


def cell_tag(method: str, game: str, extra: list[str], cap: int = PURSUIT_MAX_STEPS, base_extra: list[str] = ()) -> str:
    """:func:`settings_tag` of the cell ``(method, game)`` with the overrides ``extra`` and the pursuit cap
    ``cap``, against the study's defaults (``base_extra``, the default cap)."""
    if list(extra) == list(base_extra) and (cap == PURSUIT_MAX_STEPS or not game.startswith("pursuit")):
        return ""
    # the method group holds only its name, so the difference is every method's unless an override sets the
    # method's keys: one method's configs stand for all (a compose is a quarter of a second)
    if not any(o.lstrip("+~").startswith("method") for o in (*extra, *base_extra)):
        method = "gpcq"
    cfg = json.loads(_cell_config(method, game, 1, tuple(extra), cap))
    base = json.loads(_cell_config(method, game, 1, tuple(base_extra), PURSUIT_MAX_STEPS))
    return settings_tag(cfg, base)


def is_done(run_dir: Path, trials: int) -> bool:
    path = run_dir / "summary.json"
    if not path.exists():
        return False
    s = json.loads(path.read_text())
    return bool(s.get("complete")) and s.get("trials") == trials


def run_cell(method: str, game: str, trials: int, out: str, extra: list[str], pursuit_max_steps: int) -> tuple[str, str, float]:
    """Run one cell in this process (numba single-threaded)."""
    from deepcq.runs.run import run

    cfg = cell_config(method, game, trials, extra, pursuit_max_steps)
    t0 = time.perf_counter()
    run(cfg, cell_dir(Path(out), method, game, cfg["seed"], cell_tag(method, game, extra, pursuit_max_steps)),
        log=lambda *_: None)
    return method, game, time.perf_counter() - t0


def _cost(method: str, game: str) -> float:
    if (method, game) in _HEAVY:
        return _HEAVY[(method, game)]
    if method in ("gcq", "gpcq") and game in ("pursuit5", "pursuit6", "pursuit7", "pursuit_id5", "pursuit_id9"):
        return 35  # deadlocked episodes run to the cap
    return 1


LAUNCHERS = ("joblib", "submitit_local", "submitit_slurm")
#: ``launcher.KEY`` options of the submitit launchers: KEY -> (the AutoExecutor parameter or None, type).
LAUNCHER_OPTIONS = {
    "folder": (None, str), "poll_s": (None, float),
    "timeout_min": ("timeout_min", int), "cpus_per_task": ("cpus_per_task", int), "mem_gb": ("mem_gb", float),
    "gpus_per_node": ("gpus_per_node", int), "name": ("name", str),
    "partition": ("slurm_partition", str), "qos": ("slurm_qos", str), "account": ("slurm_account", str),
    "constraint": ("slurm_constraint", str), "array_parallelism": ("slurm_array_parallelism", int),
}
LAUNCHER_TIMEOUT_MIN = 60  # submitit's own defaults (2 min local, 5 min Slurm) would kill most cells


def parse_launcher_option(key: str, value: str) -> tuple[str, object]:
    """``launcher.KEY=VALUE`` -> ``(KEY, typed value)``, checked against :data:`LAUNCHER_OPTIONS`."""
    name = key[len("launcher."):]
    if name not in LAUNCHER_OPTIONS:
        raise ValueError(f"unknown launcher option {key!r}; allowed: "
                         + ", ".join(f"launcher.{k}" for k in LAUNCHER_OPTIONS))
    kind = LAUNCHER_OPTIONS[name][1]
    try:
        typed = kind(value)
    except ValueError:
        raise ValueError(f"{key} must be {'an integer' if kind is int else 'a number'}, got {value!r}") from None
    if kind is not str and typed <= 0:
        raise ValueError(f"{key} must be > 0, got {value!r}")
    return name, typed


def split_key_values(argv: list[str], opts: dict, also: str = "") -> list[str]:
    """Set ``opts[key]`` from every ``key=value`` of ``argv`` whose key is one of ``opts``'s; returns the
    others (train.py overrides, in order); a one-line error for an argument that is not ``key=value``
    (``also``: other keys the command takes, for that message)."""
    extra = []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep:
            raise ValueError(f"argument {arg!r} is not key=value; allowed keys: {', '.join(opts)}{also}, "
                             "or any train.py override")
        if key in opts:
            opts[key] = value
        else:
            extra.append(arg)
    return extra


def parse_grid_args(argv: list[str], defaults: dict, allowed_methods: tuple = GRID_METHODS) -> dict:
    """``key=value`` arguments of the grid commands (reproduce, compare): the keys of ``defaults``
    (``trials``, ``jobs``, ``pursuit_max_steps`` integers >= 1; ``games``, ``methods`` comma lists,
    checked), ``launcher`` (one of :data:`LAUNCHERS`) and its ``launcher.*`` options
    (``launcher_options``, checked), every other ``key=value`` passed on as a train.py override (``extra``)."""
    opts, launcher_options = {"launcher": "joblib", **defaults}, {}
    extra = []
    for arg in split_key_values(argv, opts, ", launcher.*"):
        key, _, value = arg.partition("=")
        if key.startswith("launcher."):
            name, typed = parse_launcher_option(key, value)
            launcher_options[name] = typed
        else:
            extra.append(arg)
    if opts["launcher"] not in LAUNCHERS:
        raise ValueError(f"unknown launcher {opts['launcher']!r}; allowed: {', '.join(LAUNCHERS)}")
    if opts["launcher"] == "joblib" and launcher_options:
        raise ValueError(f"launcher.{next(iter(launcher_options))} needs launcher=submitit_local or "
                         "launcher=submitit_slurm (launcher=joblib takes jobs=N)")
    try:
        trials, jobs, cap = int(opts["trials"]), int(opts["jobs"]), int(opts["pursuit_max_steps"])
    except ValueError:
        raise ValueError(f"trials, jobs and pursuit_max_steps must be integers, got trials={opts['trials']!r} "
                         f"jobs={opts['jobs']!r} pursuit_max_steps={opts['pursuit_max_steps']!r}") from None
    if trials < 1 or jobs < 1 or cap < 1:
        raise ValueError(f"trials, jobs and pursuit_max_steps must be >= 1, got {trials}, {jobs}, {cap}")
    games = [g for g in opts["games"].split(",") if g]
    methods = [m for m in opts["methods"].split(",") if m]
    for g in games:
        if g not in GAMES:
            raise ValueError(f"unknown game {g!r}; allowed: {', '.join(GAMES)}")
    for m in methods:
        if m not in allowed_methods:
            raise ValueError(f"unknown method {m!r}; allowed: {', '.join(allowed_methods)}")
    return {**opts, "trials": trials, "jobs": jobs, "games": games, "methods": methods, "extra": extra,
            "pursuit_max_steps": cap, "launcher_options": launcher_options}


def make_executor(args: dict, name: str):
    """The submitit executor of ``args``'s launcher (None for joblib), its options applied; the jobs'
    folder defaults to ``out/.submitit/%j``."""
    if args["launcher"] == "joblib":
        return None
    import submitit

    opts = args["launcher_options"]
    folder = opts.get("folder", str(Path(args["out"]) / ".submitit" / "%j"))
    executor = submitit.AutoExecutor(folder=folder, cluster=args["launcher"].removeprefix("submitit_"))
    params = {"timeout_min": LAUNCHER_TIMEOUT_MIN, "name": name}
    params.update({LAUNCHER_OPTIONS[k][0]: v for k, v in opts.items() if LAUNCHER_OPTIONS[k][0] is not None})
    executor.update_parameters(**params)
    return executor


def launch(args: dict, executor, fn: Callable, calls: list[tuple], failed: list[str],
           describe: Callable[[tuple], str]) -> Iterable:
    """``fn(*call)`` for every call, yielded in the order they finish: with joblib in ``jobs`` local
    processes (an exception propagates); with submitit one job of a job array per call, waited for,
    a failed job appending one line to ``failed`` (its ``describe(call)`` and stderr file) instead."""
    if executor is None:
        from joblib import Parallel, delayed

        return Parallel(n_jobs=args["jobs"], return_as="generator_unordered")(delayed(fn)(*call) for call in calls)
    poll_s = args["launcher_options"].get("poll_s", 1.0 if args["launcher"] == "submitit_local" else 10.0)
    return _submitit_results(executor, fn, calls, failed, describe, poll_s)


def _job_error(exc: Exception) -> str:
    """One line of a failed job's exception: the last line of its traceback (submitit puts it between
    dashed rules), else the first line of the message (a job timed out, cancelled or never started)."""
    parts = str(exc).split("----------------------\n")
    lines = [ln.strip() for ln in (parts[1] if len(parts) >= 3 else str(exc)).strip().splitlines() if ln.strip()]
    if not lines:
        return type(exc).__name__
    return (lines[-1] if len(parts) >= 3 else lines[0])[:300]


def _submitit_results(executor, fn, calls, failed, describe, poll_s):
    if not calls:
        return
    spec = getattr(sys.modules["__main__"], "__spec__", None)
    if fn.__module__ == "__main__" and spec is not None:  # python -m deepcq.X: the jobs import it by its name
        fn = getattr(importlib.import_module(spec.name), fn.__name__)
    try:
        jobs = executor.map_array(fn, *zip(*calls))
    except Exception as exc:  # sbatch refused the array: every call fails, one line each
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:300]
        failed += [f"error: {describe(call)} not submitted: {first}" for call in calls]
        return
    pending = list(zip(jobs, calls))
    while pending:
        waiting = []
        for job, call in pending:
            if not job.done():
                waiting.append((job, call))
                continue
            try:
                result = job.result()
            except Exception as exc:  # the job failed, timed out or was cancelled
                failed.append(f"error: {describe(call)} failed (job {job.job_id}, stderr {job.paths.stderr}): "
                              f"{_job_error(exc)}")
                continue
            yield result
        pending = waiting
        if pending:
            time.sleep(poll_s)


def launcher_keys() -> dict[str, Key]:
    """The ``launcher`` key of the grid commands (reproduce, compare), for their key tables."""
    return {"launcher": Key("joblib", f"how the runs are launched: {', '.join(LAUNCHERS)}; launcher.KEY=VALUE "
                                      f"sets a submitit option (KEY: {', '.join(LAUNCHER_OPTIONS)})")}


#: ``python -m deepcq.reproduce``'s keys: the parser's defaults and ``--help`` (any other key=value is a
#: train.py override)
KEYS = {
    "trials": Key("50", "trials per cell"),
    "games": Key(",".join(GAMES), "games, a comma list"),
    "methods": Key(",".join(GRID_METHODS), "methods, a comma list"),
    "jobs": Key(str(os.cpu_count() or 1), "local processes (launcher=joblib); default: the CPU count"),
    "out": Key("outputs/thesis", "the cells' run directories: OUT/<game>/<method>-tabular-seed0", path=True),
    "pursuit_max_steps": Key(str(PURSUIT_MAX_STEPS), "episode cap of the pursuit cells (10000: the exact protocol)"),
    **launcher_keys(),
}
#: what the grid commands say of their run directories in ``--help``
TAG_RULE = ("A cell at other result settings than the command's defaults (a train.py override such as episodes=2000, "
            "another pursuit_max_steps) goes to its own directory, <name>-<8 hex digits of those settings>; the "
            "same settings find it again and resume it, so two invocations never clear or refuse each other's "
            "cells. trials=N is no such setting: more trials resume a cell, fewer keep the others on disk.")


def help_text() -> str:
    return key_help("python -m deepcq.reproduce [key=value ...] [any train.py override, e.g. episodes=2000]",
                    __doc__.splitlines()[0], KEYS,
                    writes="run directories under OUT (default outputs/thesis/<game>/<method>-tabular-seed0) and the "
                           "invocation log OUT/reproduce.json; no page (python -m deepcq.report writes docs/results.md)",
                    takes="about 14 minutes with the defaults on 2 cores (docs/results.md records 14.1 min, 2 jobs); "
                          "pursuit_max_steps=10000 takes hours",
                    more=TAG_RULE)


def parse_args(argv: list[str]) -> dict:
    args = parse_grid_args(argv, defaults(KEYS))
    args["out"] = Path(args["out"])
    return args


#: what a grid command (reproduce, compare) says when Ctrl-C stops it
INTERRUPTED = ("interrupted: finished runs are kept, each unfinished one resumes from its last checkpoint; rerun the "
               "same command to continue")


def interruptible(main: Callable) -> Callable:
    """A grid command's ``main`` that answers Ctrl-C with :data:`INTERRUPTED` and exit 130 (the runs'
    own checkpoints keep their work: docs/reliability.md), not with joblib's traceback."""
    @functools.wraps(main)
    def wrapped(argv: list[str] | None = None) -> int:
        try:
            return main(argv)
        except KeyboardInterrupt:
            print(INTERRUPTED, file=sys.stderr)
            return 130
    return wrapped


@interruptible
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if wants_help(argv):
        return print_help(help_text())
    try:
        args = parse_args(argv)
        from deepcq.runs.run import check_config

        check_config(cell_config(args["methods"][0], args["games"][0], args["trials"], args["extra"]))  # fail early
        executor = make_executor(args, "deepcq-reproduce")
    except Exception as exc:  # one line, whatever Hydra, submitit or we raised
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    from tqdm import tqdm

    cells = [(m, g) for g in args["games"] for m in args["methods"]]
    todo = [c for c in cells if not is_done(cell_dir(args["out"], *c, tag=cell_tag(*c, args["extra"], args[
        "pursuit_max_steps"])), args["trials"])]
    todo.sort(key=lambda c: -_cost(*c))
    where = f"{args['jobs']} jobs" if executor is None else f"{args['launcher']} (one job per cell)"
    print(f"{len(cells)} cells, {len(cells) - len(todo)} already finished, {len(todo)} to run on {where}")
    t0 = time.perf_counter()
    failed: list[str] = []
    calls = [(m, g, args["trials"], str(args["out"]), args["extra"], args["pursuit_max_steps"]) for m, g in todo]
    results = launch(args, executor, run_cell, calls, failed, lambda call: f"cell {call[0]} {call[1]}")
    for method, game, seconds in tqdm(results, total=len(todo), desc="cells", unit="cell"):
        tqdm.write(f"{method:12s} {game:16s} {seconds:8.1f} s")
    wall = time.perf_counter() - t0
    print(f"wall time {wall:.0f} s for {len(todo)} cells")
    if len(todo) > len(failed):  # every invocation that ran cells is logged; the report sums them
        log_path = args["out"] / "reproduce.json"
        log = json.loads(log_path.read_text()) if log_path.exists() else {"runs": []}
        entry = {
            "wall_s": wall, "cells_run": len(todo) - len(failed), "trials": args["trials"], "jobs": args["jobs"],
            "cpus": os.cpu_count(), "extra": args["extra"], "pursuit_max_steps": args["pursuit_max_steps"],
            "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
        if executor is not None:
            entry["launcher"] = args["launcher"]
        log["runs"].append(entry)
        dio.write_json(log_path, log)
    for line in failed:
        print(line, file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
