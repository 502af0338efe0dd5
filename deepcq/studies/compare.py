"""Tabular against neural: one method on one game with both backends, learning curves overlaid.

    python -m deepcq.compare [methods=gpcq,gpcqwu] [games=tunnel_to_goal,isr] [trials=3] [jobs=2]
                             [tabular_from=outputs/thesis] [out=outputs/compare] [docs=docs]
                             [pursuit_max_steps=1000] [any train.py override, e.g. episodes=2000]
                             [backend.* overrides for the mlp runs, e.g. backend.train_every=16]

Each (method, game, backend) is a normal run directory (``out/<game>/<method>-<backend>-seed0``, with
``-<tag>`` at other result settings than the defaults: :func:`deepcq.studies.reproduce.settings_tag`)
run through :func:`deepcq.runs.run.run` with the thesis's protocol (``experiment=thesis``) and
``trials`` trials; a finished one is read, not rerun.  The tabular side is read from
``tabular_from`` (the ``make reproduce`` outputs, 50 trials) when that cell is complete there and has
the same settings.  The mlp networks' prelearning runs first, once per game (cached, shared by the
methods and trials).  Every invocation that ran something is logged in ``out/compare.json``.  Writes
``DOCS/figures/compare_<game>_<method>.png`` (mean steps per 100 episodes, the band the 10th to
90th percentile over trials) and ``DOCS/neural_compare.md``: final mean steps per backend beside
the thesis's tabular figure, for every mlp run found under ``out`` (the invocations on top).
``DOCS`` is ``outputs/compare/docs`` unless ``docs=DIR`` is given (``docs=docs``: the committed page).
``previous=PAGE`` (an earlier page of this command) prints each row's ratio and verdict there beside the
new one, and whether the verdict moved.  Ctrl-C stops it with one line (exit 130): the runs keep their
checkpoints, and the same command resumes them.

``launcher=submitit_slurm launcher.partition=NAME`` (or ``submitit_local``, with the other
``launcher.*`` options of :mod:`deepcq.studies.reproduce`) runs the prelearnings as one Slurm job array,
waits for them, then the runs as a second one; the default ``launcher=joblib`` uses ``jobs`` local
processes.  A failed job is one line naming its run and stderr file (a game whose prelearning failed
skips its mlp runs); the others are collected, the docs written, and the command exits 1.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from deepcq.viewers import figures
from deepcq import io as dio
from deepcq.studies.claims import MIN_STEPS, thesis_tables
from deepcq.runs.rundir import run_name
from deepcq.studies.pages import Key, defaults, key_help, print_help, wants_help
from deepcq.studies.reproduce import (GAMES, MAZES, PURSUIT_MAX_STEPS, TAG_RULE, cell_config, cell_tag, interruptible,
                                      is_done, is_tagged, launch, launcher_keys, make_executor, parse_grid_args, result_view,
                                      seed_of, tagged)

COMPARED = ("tabular", "mlp")  # the backends compared (deepcq.backends.BACKENDS has them all)
#: the neural backend's tolerance: an mlp row matches when |mlp / tabular - 1| <= WITHIN, comparing the
#: final mean steps (last 100 episodes of every trial, docs/behaviour.md 6) with our tabular run's
WITHIN = 0.10
BOOTSTRAP = 2000  # resamples of the trials for the ratio's interval


def run_dir(out: Path, method: str, game: str, backend: str, seed: int = 0, tag: str = "") -> Path:
    return out / game / tagged(run_name(method, backend, seed), tag)


def home(out: Path, method: str, game: str, backend: str, extra: list[str], cap: int,
         base_extra: list[str] = ()) -> Path:
    """The run directory of (method, game, backend) with the overrides ``extra`` and the pursuit cap
    ``cap``: its own (tagged) one at other result settings than the defaults (``base_extra``)."""
    own = [f"backend={backend}", *backend_overrides(list(extra), backend)]
    base = [f"backend={backend}", *backend_overrides(list(base_extra), backend)]
    return run_dir(Path(out), method, game, backend, seed_of(extra), cell_tag(method, game, own, cap, base))


def _read(path: Path) -> dict | None:
    import yaml

    try:
        return yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return None


def same_settings(d: Path, cfg: dict, ignore: str = "") -> bool:
    """Whether the run ``d`` was made with the result settings of ``cfg`` (keys under ``ignore``, e.g.
    ``backend.``, left out)."""
    old = _read(d / "config.yaml")
    if not isinstance(old, dict):
        return False
    view = lambda c: {k: v for k, v in result_view(c).items() if not (ignore and k.startswith(ignore))}  # noqa: E731
    return view(old) == view(cfg)


def complete(d: Path) -> bool:
    return (d / "summary.json").exists() and bool(json.loads((d / "summary.json").read_text()).get("complete"))


def source_dir(args: dict, method: str, game: str, backend: str) -> Path:
    """Where the (method, game, backend) run is read from: the reproduction's complete tabular cell of
    the same settings, if any, else its run directory under ``out``."""
    own = home(args["out"], method, game, backend, args["extra"], args["pursuit_max_steps"])
    if backend == "tabular" and args["tabular_from"] is not None:
        d = run_dir(args["tabular_from"], method, game, backend, seed_of(args["extra"]))
        if complete(d) and same_settings(d, _cell(method, game, backend, args)):
            return d
    return own


def _cell(method: str, game: str, backend: str, args: dict) -> dict:
    return cell_config(method, game, args["trials"], [f"backend={backend}", *backend_overrides(args["extra"], backend)],
                       args["pursuit_max_steps"])


def tabular_counterpart(args: dict, mlp_dir: Path) -> Path | None:
    """The complete tabular run of the mlp run ``mlp_dir``'s settings (those outside ``backend.*``): the
    reproduction's cell, else one under ``out``; None when there is none."""
    cfg = _read(mlp_dir / "config.yaml")
    if not isinstance(cfg, dict):
        return None
    method, game, seed = cfg["method"]["name"], mlp_dir.parent.name, cfg.get("seed", 0)
    roots = [args["tabular_from"]] if args["tabular_from"] is not None else []
    candidates = [run_dir(r, method, game, "tabular", seed) for r in roots]
    plain = run_name(method, "tabular", seed)
    candidates += sorted(d for d in (args["out"] / game).glob(f"{plain}*") if d.name == plain or is_tagged(d.name))
    for d in candidates:
        if complete(d) and same_settings(d, cfg, ignore="backend."):
            return d
    return None


def run_one(method: str, game: str, backend: str, trials: int, out: str, extra: list[str], cap: int,
            base_extra: list[str] = ()) -> float:
    """Run one (method, game, backend) in this process; returns its wall seconds."""
    from deepcq.runs.run import run

    cfg = cell_config(method, game, trials, [f"backend={backend}", *backend_overrides(extra, backend)], cap)
    t0 = time.perf_counter()
    run(cfg, home(Path(out), method, game, backend, extra, cap, base_extra), log=lambda *_: None)
    return time.perf_counter() - t0


def backend_overrides(extra: list[str], backend: str) -> list[str]:
    """The overrides for one backend: ``backend.*`` keys (the mlp settings) go to the mlp runs only."""
    return [o for o in extra if backend == "mlp" or not o.lstrip("+~").startswith("backend.")]


def final_steps(d: Path, last: int = 100) -> np.ndarray:
    """``[trials, last]``: the steps of the last ``last`` episodes of every finished trial."""
    rows = []
    for path in sorted((d / "trials").glob("trial_*.npz")):
        with np.load(path) as z:
            rows.append(z["steps"][-last:].astype(float))
    return np.array(rows)


def statistics(tab: np.ndarray, mlp: np.ndarray, seed: int = 0) -> tuple[float, tuple[float, float]]:
    """Welch's t-test p-value of the trials' final means (mlp against tabular; the trial is the
    independent unit) and a bootstrap 95 % interval of the ratio of the pooled means, resampling
    trials within each backend."""
    from deepcq.significance import welch_p

    a, b = tab.mean(axis=1), mlp.mean(axis=1)
    p = welch_p(a, b)
    rng = np.random.default_rng(seed)
    ia = rng.integers(len(a), size=(BOOTSTRAP, len(a)))
    ib = rng.integers(len(b), size=(BOOTSTRAP, len(b)))
    ratios = b[ib].mean(axis=1) / a[ia].mean(axis=1)
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    return p, (float(lo), float(hi))


def trial_curves(d: Path, block: int = 100) -> np.ndarray:
    """``[trials, blocks]`` mean steps per block of episodes, one row per finished trial."""
    rows = []
    for path in sorted((d / "trials").glob("trial_*.npz")):
        with np.load(path) as z:
            steps = z["steps"].astype(float)
        n = len(steps) // block
        rows.append(steps[: n * block].reshape(n, block).mean(axis=1))
    return np.array(rows)


def backend_setting(d: Path, key: str):
    """Setting ``backend.<key>`` of the mlp run ``d``, from its ``config.yaml``; for a run made before the
    key existed, what it ran (``run.ADDED_KEYS``: e.g. the torch prelearning engine, exact ties)."""
    from omegaconf import OmegaConf

    from deepcq.runs.run import ADDED_KEYS

    backend = OmegaConf.to_container(OmegaConf.load(d / "config.yaml")).get("backend", {})
    return backend.get(key, ADDED_KEYS[f"backend.{key}"])


def thesis_steps(thesis: dict, method: str, game: str):
    table = thesis["table_5_2_pursuit_steps"] if game.startswith("pursuit") else thesis["table_5_3_maze_steps"]
    return table.get(method, {}).get(game)


def write_docs(args: dict) -> Path:
    """``docs/neural_compare.md`` and its figures, from every mlp run under ``out`` whose tabular
    counterpart exists, with every logged invocation that produced them."""
    docs, out = args["docs"], args["out"]
    (docs / "figures").mkdir(parents=True, exist_ok=True)
    log_path = out / "compare.json"
    runs = json.loads(log_path.read_text())["runs"] if log_path.exists() else []
    lines = ["# Tabular and neural backends compared", "",
             f"Generated by `python -m deepcq.compare ... docs={docs}` from its run directories (never typed). Invocations "
             "that produced the runs below (wall time, date):", ""]
    lines += [f"- `{r['command']}` ({r['wall_s'] / 60:.1f} min, {r['finished']}" + (f"; {r['note']}" if r.get("note") else "")
              + ")" for r in runs]
    lines += ["", "Each row's run directories hold their exact configuration (`config.yaml`); "
              "`python -m deepcq.compare methods=M games=G trials=N` reruns a row (the tabular side is read from "
              "the `make reproduce` outputs when complete there)."]
    lines += ["", "Final mean steps = mean and standard deviation of the steps of the last 100 episodes of every trial "
              "(docs/behaviour.md 6); the thesis's figure is the tabular one of its Table 5.3 (mazes) or 5.2 (pursuit; "
              "'–': the thesis printed '-', the agents rarely finished). 'within 10 %' compares the mlp mean with "
              f"our tabular mean (|mlp / tabular - 1| <= {WITHIN:.2f}). Budgets are trials x episodes. p: Welch's "
              "t-test of the trials' final means (mlp against tabular); 95 % interval: of the ratio, bootstrapping "
              f"the trials of each backend ({BOOTSTRAP:,} resamples). Truncated: share of the last 100 episodes "
              "capped, tabular / mlp. Median trial: the median over trials of a trial's final mean, tabular / mlp (a row "
              "mean far above it: a few trials settled on long routes). Pairs per agent: augmented pairs at the end of a "
              "trial, mean over trials, agent by agent (a/b), tabular; mlp. mlp wall: the mlp run's learning time (its "
              "prelearning cached). Prelearning: the mlp run's `backend.prelearn_engine` (runs made before the "
              "setting existed used the torch engine, the only one then: rerun them with "
              "`backend.prelearn_engine=torch`). Engine: its `backend.engine` (the multi-agent training step; runs made "
              "before the setting existed used torch). Ties: its `backend.tie_tolerance` (0: `Q_k`'s exact argmax; "
              "docs/neural.md, \"Ties\")."]
    previous = args.get("previous_rows")
    if previous is not None:
        lines += [f"Previous: the row's mlp / tabular ratio and verdict on `{args['previous']}` (an earlier page of "
                  "this command), and whether the verdict ('within 10 %') moved; '–': not on that page."]
    lines += ["", "| game | method | thesis (tabular) | ours: tabular | budget | ours: mlp | budget | mlp / tabular | "
              "95 % interval | p | within 10 % | truncated | median trial | pairs per agent | mlp agent-steps/s | mlp wall | "
              "prelearning | engine | ties |" + (" previous | verdict moved |" if previous is not None else ""),
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if previous is not None else "")]
    order = {g: i for i, g in enumerate(GAMES)}
    found = sorted((p for p in out.glob(f"*/{run_name('*', 'mlp', 0)}*/summary.json") if p.parent.parent.name in order
                    and (p.parent.name.endswith("-mlp-seed0") or is_tagged(p.parent.name))),
                   key=lambda p: (order[p.parent.parent.name], p.parent.name))
    figs, thesis = [], thesis_tables()
    per_cell = {}  # (game, method) -> its runs: a second run of other settings gets its tag in the figure's name
    for path in found:
        per_cell.setdefault((path.parent.parent.name, path.parent.name.split("-mlp-")[0]), []).append(path)
    for path in found:
        game, method = path.parent.parent.name, path.parent.name.split("-mlp-")[0]
        tab_dir = tabular_counterpart(args, path.parent)
        if tab_dir is None:
            continue
        tag = path.parent.name.rsplit("-", 1)[1] if is_tagged(path.parent.name) else ""
        label = method + (f" ({tag})" if tag and len(per_cell[(game, method)]) > 1 else "")
        tab, mlp = json.loads((tab_dir / "summary.json").read_text()), json.loads(path.read_text())
        t = thesis_steps(thesis, method, game)
        ratio = mlp["steps_mean"] / tab["steps_mean"]
        within = "yes" if abs(ratio - 1.0) <= WITHIN else "**no**"
        tab_steps, mlp_steps = final_steps(tab_dir), final_steps(path.parent)
        p, (lo, hi) = statistics(tab_steps, mlp_steps)
        lines.append(
            f"| {game} | {label} | {'–' if t is None else f'{t[0]:.3g} ± {t[1]:.3g}'} | "
            f"{tab['steps_mean']:.3g} ± {tab['steps_std']:.3g} | {tab['trials_done']} x {tab['episodes']:,} | "
            f"{mlp['steps_mean']:.3g} ± {mlp['steps_std']:.3g} | {mlp['trials_done']} x {mlp['episodes']:,} | "
            f"{ratio:.2f} | {lo:.2f}-{hi:.2f} | {p:.2g} | {within} | {tab['truncated_share']:.3f} / "
            f"{mlp['truncated_share']:.3f} | {_median_trial(tab_steps):.3g} / {_median_trial(mlp_steps):.3g} | "
            f"{_pairs(tab)}; {_pairs(mlp)} | {mlp['agent_steps_per_s']:,.0f} | {_learn_minutes(mlp)} | "
            f"{backend_setting(path.parent, 'prelearn_engine')} | {backend_setting(path.parent, 'engine')} | "
            f"{backend_setting(path.parent, 'tie_tolerance'):g} |" + ("" if previous is None else
                                                                    _previous_cells(previous.get((game, label)), within)))
        name = f"compare_{game}_{method}" + (f"_{tag}" if label != method else "") + ".png"
        curves = {f"{b} ({len(c)} trials)": c for b, c in (("tabular", trial_curves(tab_dir)),
                                                            ("mlp", trial_curves(path.parent)))}
        figures.learning_curves(docs / "figures" / name, curves, f"{method} on {game}: tabular and mlp",
                                MIN_STEPS.get(game))
        figs.append((game, label, name))
    if any(" (" in label for _, label, _ in figs):
        lines += ["", "A method with a tag in brackets has several mlp runs of other settings under the command's "
                  "`out`; each run's `config.yaml` holds its settings."]
    lines += ["", "## Learning curves", ""]
    for game, method, name in figs:
        lines += [f"![{method} on {game}](figures/{name})", ""]
    path = docs / "neural_compare.md"
    dio.write_text(path, "\n".join(lines) + "\n")
    return path


def read_previous(path: Path) -> dict[tuple[str, str], tuple[str, str]]:
    """``(game, method) -> (mlp / tabular ratio, within 10 %)`` of the rows of an earlier page of this
    command (the columns found by their headers, so pages of any version read alike)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ValueError(f"previous={path} cannot be read: {exc.strerror}") from None
    rows, header = {}, None
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[:2] == ["game", "method"]:
            header = cells
        elif header is not None and len(cells) == len(header) and not set(cells[0]) <= set("-"):
            row = dict(zip(header, cells))
            rows[(row["game"], row["method"])] = (row["mlp / tabular"], row["within 10 %"].strip("*"))
    if header is None:
        raise ValueError(f"previous={path} holds no comparison table (a page of python -m deepcq.compare)")
    return rows


def _median_trial(steps: np.ndarray) -> float:
    """The median over trials of a trial's final mean (``steps``: :func:`final_steps`)."""
    return float(np.median(steps.mean(axis=1))) if steps.size else float("nan")


def _learn_minutes(summary: dict) -> str:
    """The run's learning wall time (its prelearning cached) in minutes; '–' where not recorded."""
    seconds = summary.get("learn_wall_s", summary.get("wall_s"))
    return "–" if seconds is None else f"{seconds / 60:.1f} min"


def _pairs(summary: dict) -> str:
    """Augmented pairs per agent at the end of a trial (mean over trials), agent by agent; '–' where the
    run does not record them (a method without pairs)."""
    per_agent = summary.get("augmented_per_agent")
    return "/".join(f"{a['mean']:.3g}" for a in per_agent) if per_agent else "–"


def _previous_cells(before: tuple[str, str] | None, within: str) -> str:
    if before is None:
        return " – | – |"
    ratio, verdict = before
    moved = "no" if verdict == within.strip("*") else f"**{verdict} → {within.strip('*')}**"
    return f" {ratio} ({verdict}) | {moved} |"


def prelearn_game(method: str, game: str, trials: int, extra: list[str], cap: int) -> str:
    """The mlp prelearning of a game (the tabular tables and the networks), computed once into the
    runner's cache, so that the methods' runs on the game share it."""
    from deepcq import prelearning
    from deepcq.backends import get_backend
    from deepcq.runs.run import check_config

    cfg = cell_config(method, game, trials, ["backend=mlp", *backend_overrides(extra, "mlp")], cap)
    g, m, params = check_config(cfg)
    if m.prelearns:
        backend, cache_dir = get_backend("mlp"), Path(cfg["cache_dir"])
        pre = prelearning.cached_prelearn(g, params.prelearn, cfg["seed"], cache_dir)
        backend.prelearn(g, params, backend.check(cfg), cfg["seed"], cache_dir, pre)
    return game


#: ``python -m deepcq.compare``'s keys: the parser's defaults and ``--help`` (any other key=value is a
#: train.py override; ``backend.*`` ones go to the mlp runs only)
KEYS = {
    "methods": Key("gpcq,gpcqwu", "methods compared, a comma list"),
    "games": Key(",".join(MAZES[:2]), "games, a comma list"),
    "trials": Key("3", "trials per run, on both backends"),
    "jobs": Key("2", "local processes (launcher=joblib)"),
    "tabular_from": Key("outputs/thesis", "where complete tabular cells of the same settings are read instead of run "
                                          "(make reproduce's outputs; none: never)", path=True),
    "out": Key("outputs/compare", "the run directories: OUT/<game>/<method>-<backend>-seed0, and OUT/compare.json",
               path=True),
    "docs": Key("outputs/compare/docs", "where the page and its figures go (docs=docs: the committed page)", path=True),
    "pursuit_max_steps": Key(str(PURSUIT_MAX_STEPS), "episode cap of the pursuit runs"),
    "previous": Key("", "an earlier page of this command (e.g. docs/neural_compare_torch.md): each row's ratio and "
                        "verdict there printed beside, and whether the verdict moved (empty: none)"),
    **launcher_keys(),
}


def help_text() -> str:
    return key_help("python -m deepcq.compare [key=value ...] [any train.py override, e.g. episodes=2000 or "
                    "backend.train_every=16]", __doc__.splitlines()[0], KEYS,
                    writes="run directories under OUT; DOCS/neural_compare.md and DOCS/figures/compare_<game>_<method>"
                           ".png",
                    takes="a few minutes with the defaults on 2 cores, estimated: the mlp runs dominate (4 of them, "
                          "3 trials each, after one DQN prelearning per game); at 50 trials an mlp row takes 1-23 "
                          "minutes of a core (docs/neural_compare.md's 'mlp wall' column; the page lists each "
                          "invocation's wall time). The tabular side is read from make reproduce's outputs when there, "
                          "else run (seconds a cell)",
                    more=TAG_RULE)


def parse_args(argv: list[str]) -> dict:
    args = parse_grid_args(argv, defaults(KEYS))
    args["out"] = Path(args["out"])
    args["docs"] = Path(args["docs"])
    args["tabular_from"] = Path(args["tabular_from"]) if args["tabular_from"] not in ("", "none") else None
    # read here, so that a bad page is refused in one line before anything runs
    args["previous_rows"] = read_previous(args["previous"]) if args["previous"] else None
    return args


@interruptible
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if wants_help(argv):
        return print_help(help_text())
    try:
        args = parse_args(argv)
        from deepcq.runs.run import check_config

        for backend in COMPARED:  # fail early, with one line
            check_config(cell_config(args["methods"][0], args["games"][0], args["trials"],
                                     [f"backend={backend}", *backend_overrides(args["extra"], backend)]))
        executor = make_executor(args, "deepcq-compare")
    except Exception as exc:
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2

    todo = []
    for game in args["games"]:
        for method in args["methods"]:
            for backend in COMPARED:
                d = source_dir(args, method, game, backend)
                read_only = d != home(args["out"], method, game, backend, args["extra"],
                                      args["pursuit_max_steps"])  # a complete reproduction cell
                if not read_only and not is_done(d, args["trials"]):
                    todo.append((method, game, backend))
    where = f"{args['jobs']} jobs" if executor is None else f"{args['launcher']} (one job per run)"
    print(f"{len(todo)} runs to do on {where}")
    t0 = time.perf_counter()
    first = {}  # game -> a method needing its mlp prelearning: once per game, before the runs that share it
    for m, g, b in todo:
        if b == "mlp":
            first.setdefault(g, m)
    failed: list[str] = []
    prelearned = set()
    for game in launch(args, executor, prelearn_game,
                       [(m, g, args["trials"], args["extra"], args["pursuit_max_steps"]) for g, m in first.items()],
                       failed, lambda call: f"prelearning of {call[1]} (with {call[0]})"):
        prelearned.add(game)
        print(f"prelearned {game}", flush=True)
    skipped = [c for c in todo if c[2] == "mlp" and c[1] not in prelearned]  # only where a prelearning job failed
    failed += [f"error: {m} {g} {b} not run: the prelearning of {g} failed" for m, g, b in skipped]
    todo = [c for c in todo if c not in skipped]
    todo.sort(key=_longest_first)
    results = launch(args, executor, _timed,
                     [(m, g, b, args["trials"], str(args["out"]), args["extra"], args["pursuit_max_steps"])
                      for m, g, b in todo],
                     failed, lambda call: f"run {call[0]} {call[1]} {call[2]}")
    from tqdm import tqdm

    done = 0
    for method, game, backend, seconds in tqdm(results, total=len(todo), desc="runs (ETA from the runs done)", unit="run"):
        done += 1
        tqdm.write(f"{method:8s} {game:16s} {backend:8s} {seconds:8.1f} s")
    if done:
        log_path = args["out"] / "compare.json"
        log = json.loads(log_path.read_text()) if log_path.exists() else {"runs": []}
        log["runs"].append({"command": "python -m deepcq.compare " + " ".join(argv), "wall_s": time.perf_counter() - t0,
                            "finished": time.strftime("%Y-%m-%d %H:%M")})
        dio.write_json(log_path, log)
    path = write_docs(args)
    print(f"wrote {path}")
    for line in failed:
        print(line, file=sys.stderr)
    return 1 if failed else 0


def _longest_first(cell: tuple[str, str, str]) -> tuple:
    """Sort key of the runs ``(method, game, backend)``, the longest first so that two jobs end together:
    the mlp runs, of them CQ and GCQ on CIT and ISR (their episodes stay long with networks), then CMU and
    TunnelToGoal3 (the largest mazes)."""
    method, game, backend = cell
    return backend != "mlp", not (method in ("cq", "gcq") and game in ("cit", "isr")), game not in ("cmu", "tunnel_to_goal3")


def _timed(method, game, backend, trials, out, extra, cap):
    return method, game, backend, run_one(method, game, backend, trials, out, extra, cap)


if __name__ == "__main__":
    sys.exit(main())
