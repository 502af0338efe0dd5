"""Tabular against neural: one method on one game with both backends, learning curves overlaid.

    python -m deepcq.compare [methods=gpcq,gpcqwu] [games=tunnel_to_goal,isr] [trials=3] [jobs=2]
                             [tabular_from=outputs/thesis] [out=outputs/compare] [docs=docs]
                             [pursuit_max_steps=1000] [any train.py override, e.g. episodes=2000]
                             [backend.* overrides for the mlp runs, e.g. backend.train_every=16]

Each (method, game, backend) is a normal run directory (``out/<game>/<method>-<backend>-seed0``)
run through :func:`deepcq.run.run` with the thesis's protocol (``experiment=thesis``) and
``trials`` trials; a finished one is read, not rerun.  The tabular side is read from
``tabular_from`` (the ``make reproduce`` outputs, 50 trials) when that cell is complete there.
The mlp networks' prelearning runs first, once per game (cached, shared by the methods and trials).
Every invocation that ran something is logged in ``out/compare.json``.  Writes
``docs/figures/compare_<game>_<method>.png`` (mean steps per 100 episodes, the band the 10th to
90th percentile over trials) and ``docs/neural_compare.md``: final mean steps per backend beside
the thesis's tabular figure, for every mlp run found under ``out`` (the invocations on top).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from deepcq import io as dio
from deepcq.claims import MIN_STEPS, thesis_tables
from deepcq.reproduce import GAMES, MAZES, PURSUIT_MAX_STEPS, cell_config, is_done

ROOT = Path(__file__).resolve().parents[1]
BACKENDS = ("tabular", "mlp")
WITHIN = 0.10  # the tolerance: mlp final mean steps within 10 % of tabular


def run_dir(out: Path, method: str, game: str, backend: str, seed: int = 0) -> Path:
    return out / game / f"{method}-{backend}-seed{seed}"


def source_dir(args: dict, method: str, game: str, backend: str) -> Path:
    """Where the (method, game, backend) run is read from: the reproduction's complete tabular cell, if any."""
    if backend == "tabular" and args["tabular_from"] is not None:
        d = run_dir(args["tabular_from"], method, game, backend)
        if (d / "summary.json").exists() and json.loads((d / "summary.json").read_text()).get("complete"):
            return d
    return run_dir(args["out"], method, game, backend)


def run_one(method: str, game: str, backend: str, trials: int, out: str, extra: list[str], cap: int) -> float:
    """Run one (method, game, backend) in this process; returns its wall seconds."""
    from deepcq.run import run

    cfg = cell_config(method, game, trials, [f"backend={backend}", *backend_overrides(extra, backend)], cap)
    t0 = time.perf_counter()
    run(cfg, run_dir(Path(out), method, game, backend, cfg["seed"]), log=lambda *_: None)
    return time.perf_counter() - t0


def backend_overrides(extra: list[str], backend: str) -> list[str]:
    """The overrides for one backend: ``backend.*`` keys (the mlp settings) go to the mlp runs only."""
    return [o for o in extra if backend == "mlp" or not o.lstrip("+~").startswith("backend.")]


def trial_curves(d: Path, block: int = 100) -> np.ndarray:
    """``[trials, blocks]`` mean steps per block of episodes, one row per finished trial."""
    rows = []
    for path in sorted((d / "trials").glob("trial_*.npz")):
        with np.load(path) as z:
            steps = z["steps"].astype(float)
        n = len(steps) // block
        rows.append(steps[: n * block].reshape(n, block).mean(axis=1))
    return np.array(rows)


def figure(path: Path, curves: dict, title: str, min_steps: float | None, block: int = 100) -> None:
    """Both backends' learning curves: the mean over trials and a 10-90 percentile band."""
    from deepcq.figures import plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for (label, c), colour in zip(curves.items(), ("tab:blue", "tab:orange")):
        x = (np.arange(c.shape[1]) + 1) * block
        ax.plot(x, c.mean(axis=0), color=colour, lw=1.3, label=f"{label} ({len(c)} trials)")
        if len(c) > 1:
            ax.fill_between(x, np.percentile(c, 10, axis=0), np.percentile(c, 90, axis=0), color=colour, alpha=0.2)
    if min_steps:
        ax.axhline(min_steps, color="black", ls=":", lw=1, label=f"minimum {min_steps}")
    ax.set_yscale("log")
    ax.set_xlabel("episode")
    ax.set_ylabel(f"mean steps per {block} episodes")
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def thesis_steps(method: str, game: str):
    t = thesis_tables()
    table = t["table_5_2_pursuit_steps"] if game.startswith("pursuit") else t["table_5_3_maze_steps"]
    return table.get(method, {}).get(game)


def write_docs(args: dict) -> Path:
    """``docs/neural_compare.md`` and its figures, from every mlp run under ``out`` whose tabular
    counterpart exists, with every logged invocation that produced them."""
    docs, out = args["docs"], args["out"]
    (docs / "figures").mkdir(parents=True, exist_ok=True)
    log_path = out / "compare.json"
    runs = json.loads(log_path.read_text())["runs"] if log_path.exists() else []
    lines = ["# Tabular and neural backends compared", "",
             "Generated by `python -m deepcq.compare` from its run directories (never typed). Invocations "
             "that produced the runs below (wall time, date):", ""]
    lines += [f"- `{r['command']}` ({r['wall_s'] / 60:.1f} min, {r['finished']})" for r in runs]
    lines += ["", "Final mean steps = mean and standard deviation of the steps of the last 100 episodes of every trial "
              "(BEHAVIOUR.md 6); the thesis's figure is the tabular one of its Table 5.3 (mazes) or 5.2 (pursuit; "
              "'–': the thesis printed '-', the agents rarely finished). 'within 10 %' compares the mlp mean with "
              f"our tabular mean (|mlp / tabular - 1| <= {WITHIN:.2f}). Budgets are trials x episodes.", "",
              "| game | method | thesis (tabular) | ours: tabular | budget | ours: mlp | budget | mlp / tabular | "
              "within 10 % | mlp truncated share | mlp agent-steps/s |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    order = {g: i for i, g in enumerate(GAMES)}
    found = sorted((p for p in out.glob("*/*-mlp-seed0/summary.json") if p.parent.parent.name in order),
                   key=lambda p: (order[p.parent.parent.name], p.parent.name))
    figs = []
    for path in found:
        game, method = path.parent.parent.name, path.parent.name.split("-mlp-")[0]
        tab_dir = source_dir(args, method, game, "tabular")
        if not (tab_dir / "summary.json").exists():
            continue
        tab, mlp = json.loads((tab_dir / "summary.json").read_text()), json.loads(path.read_text())
        t = thesis_steps(method, game)
        ratio = mlp["steps_mean"] / tab["steps_mean"]
        within = "yes" if abs(ratio - 1.0) <= WITHIN else "**no**"
        lines.append(
            f"| {game} | {method} | {'–' if t is None else f'{t[0]:.3g} ± {t[1]:.3g}'} | "
            f"{tab['steps_mean']:.3g} ± {tab['steps_std']:.3g} | {tab['trials_done']} x {tab['episodes']:,} | "
            f"{mlp['steps_mean']:.3g} ± {mlp['steps_std']:.3g} | {mlp['trials_done']} x {mlp['episodes']:,} | "
            f"{ratio:.2f} | {within} | {mlp['truncated_share']:.3f} | {mlp['agent_steps_per_s']:,.0f} |")
        name = f"compare_{game}_{method}.png"
        figure(docs / "figures" / name, {"tabular": trial_curves(tab_dir), "mlp": trial_curves(path.parent)},
               f"{method} on {game}: tabular and mlp", MIN_STEPS.get(game))
        figs.append((game, method, name))
    lines += ["", "## Learning curves", ""]
    for game, method, name in figs:
        lines += [f"![{method} on {game}](figures/{name})", ""]
    path = docs / "neural_compare.md"
    dio.write_text(path, "\n".join(lines) + "\n")
    return path


def prelearn_game(method: str, game: str, trials: int, extra: list[str], cap: int) -> str:
    """The mlp prelearned networks of a game, computed once into the runner's cache (shared by the methods)."""
    from deepcq import neural
    from deepcq.run import check_config

    cfg = cell_config(method, game, trials, ["backend=mlp", *backend_overrides(extra, "mlp")], cap)
    g, m, params = check_config(cfg)
    if m.prelearns:
        config = neural.MLPConfig(**{k: v for k, v in cfg["backend"].items() if k != "name"})
        neural.cached_prelearned_nets(g, params, config, cfg["seed"], Path(cfg["cache_dir"]))
    return game


def parse_args(argv: list[str]) -> dict:
    opts = {"methods": "gpcq,gpcqwu", "games": ",".join(MAZES[:2]), "trials": "3", "jobs": "2",
            "tabular_from": str(ROOT / "outputs" / "thesis"), "out": str(ROOT / "outputs" / "compare"),
            "docs": str(ROOT / "docs"), "pursuit_max_steps": str(PURSUIT_MAX_STEPS)}
    extra = []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep:
            raise ValueError(f"argument {arg!r} is not key=value; allowed keys: {', '.join(opts)}, or any train.py override")
        if key in opts:
            opts[key] = value
        else:
            extra.append(arg)
    try:
        trials, jobs, cap = int(opts["trials"]), int(opts["jobs"]), int(opts["pursuit_max_steps"])
    except ValueError:
        raise ValueError(f"trials, jobs and pursuit_max_steps must be integers, got trials={opts['trials']!r} "
                         f"jobs={opts['jobs']!r} pursuit_max_steps={opts['pursuit_max_steps']!r}") from None
    if trials < 1 or jobs < 1 or cap < 1:
        raise ValueError(f"trials, jobs and pursuit_max_steps must be >= 1, got {trials}, {jobs}, {cap}")
    from deepcq.methods import METHODS

    games = [g for g in opts["games"].split(",") if g]
    methods = [m for m in opts["methods"].split(",") if m]
    for g in games:
        if g not in GAMES:
            raise ValueError(f"unknown game {g!r}; allowed: {', '.join(GAMES)}")
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; allowed: {', '.join(METHODS)}")
    return {"methods": methods, "games": games, "trials": trials, "jobs": jobs, "extra": extra,
            "pursuit_max_steps": cap, "out": Path(opts["out"]), "docs": Path(opts["docs"]),
            "tabular_from": Path(opts["tabular_from"]) if opts["tabular_from"] not in ("", "none") else None}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = parse_args(argv)
        from deepcq.run import check_config

        for backend in BACKENDS:  # fail early, with one line
            check_config(cell_config(args["methods"][0], args["games"][0], args["trials"],
                                     [f"backend={backend}", *backend_overrides(args["extra"], backend)]))
    except Exception as exc:
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    from joblib import Parallel, delayed

    todo = []
    for game in args["games"]:
        for method in args["methods"]:
            for backend in BACKENDS:
                d = source_dir(args, method, game, backend)
                read_only = d != run_dir(args["out"], method, game, backend)  # a complete reproduction cell
                if not read_only and not is_done(d, args["trials"]):
                    todo.append((method, game, backend))
    print(f"{len(todo)} runs to do on {args['jobs']} jobs")
    t0 = time.perf_counter()
    pre = sorted({(m, g) for m, g, b in todo if b == "mlp"}, key=lambda c: c[1])
    first = {g: m for m, g in reversed(pre)}  # one prelearning per game, before the runs that share it
    for game in Parallel(n_jobs=args["jobs"], return_as="generator_unordered")(
            delayed(prelearn_game)(m, g, args["trials"], args["extra"], args["pursuit_max_steps"])
            for g, m in first.items()):
        print(f"prelearned {game}", flush=True)
    todo.sort(key=lambda c: (c[2] != "mlp", c[1] not in ("cmu", "tunnel_to_goal3")))  # the longest first
    results = Parallel(n_jobs=args["jobs"], return_as="generator_unordered")(
        delayed(_timed)(m, g, b, args["trials"], str(args["out"]), args["extra"], args["pursuit_max_steps"])
        for m, g, b in todo)
    for method, game, backend, seconds in results:
        print(f"{method:8s} {game:16s} {backend:8s} {seconds:8.1f} s", flush=True)
    if todo:
        log_path = args["out"] / "compare.json"
        log = json.loads(log_path.read_text()) if log_path.exists() else {"runs": []}
        log["runs"].append({"command": "python -m deepcq.compare " + " ".join(argv), "wall_s": time.perf_counter() - t0,
                            "finished": time.strftime("%Y-%m-%d %H:%M")})
        dio.write_json(log_path, log)
    path = write_docs(args)
    print(f"wrote {path}")
    return 0


def _timed(method, game, backend, trials, out, extra, cap):
    return method, game, backend, run_one(method, game, backend, trials, out, extra, cap)


if __name__ == "__main__":
    sys.exit(main())
