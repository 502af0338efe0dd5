"""The deep MARL baselines (iql, vdn, qmix) on the thesis's games at the fair budget, beside the CQ family.

    python -m deepcq.deep_baselines [methods=iql,vdn,qmix] [games=tunnel_to_goal,...,pursuit7] [trials=10]
                                    [jobs=2] [episodes=100] [tabular_from=outputs/thesis]
                                    [out=outputs/deep_baselines] [docs=docs] [pursuit_max_steps=1000]
                                    [any train.py override, e.g. backend.deep.hidden=[64,64]]

Each (method, game) is a normal mlp run directory (``out/<game>/<method>-mlp-seed0``) of ``trials``
trials trained together, with the thesis's protocol (``experiment=thesis``) and the deep family's
default budget, ``backend.deep.frames: cq``: each trial gets the frames tabular GPCQ spends on the
game with its seed, prelearning included.  Pursuit episodes are capped at ``pursuit_max_steps`` as
``make reproduce`` caps them, so on pursuit the fair budget is the CQ family's at that cap.  A trial's
records are the last ``episodes`` episodes of its budget (the final statistics); its checkpoint keeps
every finished episode's steps against the frames spent (``curve_steps``, ``curve_frames``), the
learning curve.  A finished run is read, not rerun; every invocation that ran something is logged in
``out/deep_baselines.json``.

Writes ``DOCS/deep_baselines.md`` (the final steps, finished share, frames and wall time of every run
of these settings under ``out``, beside the tabular CQ family's figures of ``tabular_from``, the ``make
reproduce`` outputs, and the game's minimum) and ``DOCS/figures/deep_<game>.png`` (mean steps against
frames); ``DOCS`` is ``outputs/deep_baselines/docs`` unless ``docs=DIR`` is given (``docs=docs``: the
committed page).  A run at other result settings than the defaults (``episodes=200``, a
``backend.deep.*`` override) has a directory of its own (``...-seed0-<tag>``,
:func:`deepcq.studies.reproduce.settings_tag`).
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from deepcq.viewers import figures
from deepcq import io as dio
from deepcq.methods import CQ_FAMILY, DEEP
from deepcq.studies.claims import MIN_STEPS
from deepcq.studies import compare
from deepcq.studies.compare import run_dir, run_one
from deepcq.studies.pages import Key, defaults, key_help, print_help, repo_page, wants_help
from deepcq.studies.reproduce import (MAZES, PURSUIT_MAX_STEPS, TAG_RULE, THESIS_PURSUIT, is_done, is_tagged,
                                      launch, parse_grid_args)

GAMES = MAZES + THESIS_PURSUIT
BINS = 20  # points of a learning curve: frames in equal bins up to the smallest trial's budget


#: ``python -m deepcq.deep_baselines``'s keys: the parser's defaults and ``--help`` (any other key=value is a
#: train.py override)
KEYS = {
    "methods": Key(",".join(DEEP), "deep methods, a comma list"),
    "games": Key(",".join(GAMES), "games, a comma list"),
    "trials": Key("10", "trials per run (trained together)"),
    "jobs": Key("2", "local processes"),
    "episodes": Key("100", "the last episodes of a trial's budget that make its records (the final statistics)"),
    "tabular_from": Key("outputs/thesis", "the tabular CQ family's runs shown beside (make reproduce's outputs)",
                        path=True),
    "out": Key("outputs/deep_baselines", "the run directories: OUT/<game>/<method>-mlp-seed0, and "
                                         "OUT/deep_baselines.json", path=True),
    "docs": Key("outputs/deep_baselines/docs", "where the page and its figures go (docs=docs: the committed page)",
                path=True),
    "pursuit_max_steps": Key(str(PURSUIT_MAX_STEPS), "episode cap of the pursuit runs"),
}


def help_text() -> str:
    return key_help("python -m deepcq.deep_baselines [key=value ...] [any train.py override, e.g. "
                    "backend.deep.frames_cap=300000]", __doc__.splitlines()[0], KEYS,
                    writes="run directories under OUT; DOCS/deep_baselines.md and DOCS/figures/deep_<game>.png",
                    takes="hours with the defaults: docs/deep_baselines.md records about 4 hours on 2 cores for "
                          "trials=5 with backend.deep.frames_cap=300000 (36 runs); the defaults (10 trials, the full "
                          "fair budget) take longer",
                    more=TAG_RULE)


def parse_args(argv: list[str]) -> dict:
    args = parse_grid_args(argv, defaults(KEYS), allowed_methods=DEEP)
    if not args["episodes"].isdigit() or int(args["episodes"]) < 1:
        raise ValueError(f"episodes must be a positive integer, got {args['episodes']!r}")
    #: the study's own overrides at its defaults: a run is tagged by how its settings differ from these
    args["base_extra"] = [f"episodes={KEYS['episodes'].default}", "save_tables=all"]
    args["extra"] = [f"episodes={args['episodes']}", "save_tables=all", *args["extra"]]
    args["out"], args["tabular_from"] = Path(args["out"]), Path(args["tabular_from"])
    args["docs"] = Path(args["docs"])
    return args


def tabular_cell(root: Path, method: str, game: str) -> Path:
    """The tabular cell of (method, game) under ``root`` shown beside the deep runs: the one at reproduce's
    default settings, else (a reproduction made with overrides) its cell of other settings, the first by
    name; the plain name when there is neither."""
    plain = run_dir(root, method, game, "tabular")
    if (plain / "summary.json").exists():
        return plain
    others = sorted(d for d in (root / game).glob(f"{plain.name}-*") if is_tagged(d.name) and (d / "summary.json").exists())
    return others[0] if others else plain


def deep_dir(args: dict, method: str, game: str) -> Path:
    """The run directory of (method, game) at this invocation's settings."""
    return compare.home(args["out"], method, game, "mlp", args["extra"], args["pursuit_max_steps"], args["base_extra"])


def checkpoints(d: Path) -> list[dict]:
    """Every trial checkpoint of the run ``d`` (``trials/trial_NNN.pt``), in trial order."""
    import torch

    return [torch.load(p, weights_only=True) for p in sorted((d / "trials").glob("trial_*.pt"))]


def curve(saved: list[dict], bins: int = BINS) -> tuple[np.ndarray, np.ndarray]:
    """``(frames, [trials, bins])``: each trial's (checkpoint's) mean steps of the episodes that finished
    in each of ``bins`` equal frame bins, up to the smallest budget among the trials (NaN where none
    finished)."""
    top = min(int(s["curve_frames"][-1]) for s in saved)
    edges = np.linspace(0, top, bins + 1)
    rows = []
    for s in saved:
        frames, steps = s["curve_frames"].numpy(), s["curve_steps"].numpy().astype(float)
        which = np.where(frames <= top, np.digitize(frames, edges[1:-1]), -1)
        rows.append([steps[which == b].mean() if (which == b).any() else np.nan for b in range(bins)])
    return (edges[:-1] + edges[1:]) / 2, np.array(rows)


def _summary(d: Path) -> dict | None:
    path = d / "summary.json"
    return json.loads(path.read_text()) if path.exists() else None


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when it lies under it (the page names no machine's paths)."""
    try:
        return str(path.absolute().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _config(d: Path) -> dict:
    import yaml

    path = d / "config.yaml"
    return yaml.safe_load(path.read_text()) if path.exists() else {}


def _cell(s: dict | None) -> str:
    return "not run" if s is None else f"{s['steps_mean']:.1f} ± {s['steps_std']:.1f} ({s['finished_share'] * 100:.0f} %)"


def write_docs(args: dict) -> Path:
    """``docs/deep_baselines.md`` and its figures from every deep run under ``out``."""
    docs, out = args["docs"], args["out"]
    (docs / "figures").mkdir(parents=True, exist_ok=True)
    log_path = out / "deep_baselines.json"
    runs = json.loads(log_path.read_text())["runs"] if log_path.exists() else []
    lines = ["# Deep MARL baselines against the CQ family", "",
             "Generated by `python -m deepcq.deep_baselines ... docs=docs` (deepcq/studies/deep_baselines.py); do not edit by hand.",
             "Invocations that produced the runs below:", ""]
    lines += [f"- `{r['command']}` (" + (f"{r['wall_s'] / 60:.1f} min, finished {r['finished']})" if r.get("finished") else
                                         f"started {r.get('started', '?')}, interrupted after {r.get('runs_done', 0)} "
                                         f"runs, the last of them finished after {r['wall_s'] / 60:.1f} min)")
              for r in runs] or ["- none logged"]
    asked = [(m, g) for g in GAMES for m in DEEP if g in args["games"] and m in args["methods"]]
    done = sum(_summary(deep_dir(args, m, g)) is not None for m, g in asked)
    lines += ["", f"Runs finished: **{done} of the {len(asked)}** asked for"
              + ("." if done == len(asked) else "; the rest show as \"not run\" (the same command resumes the grid).")]
    lines += ["", "Steps: mean ± std over the last 100 episodes of every trial pooled (the thesis's statistic), "
              "finished share in brackets. Deep methods: `trials` trials at the fair budget (each trial the frames "
              "tabular GPCQ spends on the game with its seed, prelearning included, unless a run was given a "
              "`backend.deep.frames_cap`: the table after the figures gives each run's frames beside its fair "
              "budget; pursuit capped at "
              f"{args['pursuit_max_steps']} steps per episode, as `make reproduce` runs it). Tabular: the CQ family's "
              f"runs under `{_shown(args['tabular_from'])}` (`make reproduce`; their trials in brackets).", "",
              "| game | minimum | best tabular CQ method | " + " | ".join(DEEP) + " |",
              "|---|---|---|" + "---|" * len(DEEP)]
    detail = ["", "Frames per trial: the mean over the trials of the frames each had spent when it met its budget; "
              "fair budget: the mean of the CQ family's frames on the game with the trials' seeds, before any "
              "`backend.deep.frames_cap` (the runs below that used one: its value beside the method).", "",
              "| game | method | trials | frames per trial | fair budget | wall time |", "|---|---|---|---|---|---|"]
    for game in GAMES:  # the games asked for, run or not yet (a partial grid shows as one), and any other run
        deep = {m: _summary(deep_dir(args, m, game)) for m in DEEP}
        if not any(deep.values()) and game not in args["games"]:
            continue
        tab = {m: _summary(tabular_cell(args["tabular_from"], m, game)) for m in CQ_FAMILY}
        tab = {m: s for m, s in tab.items() if s is not None}
        best = min(tab, key=lambda m: tab[m]["steps_mean"]) if tab else None
        cells = [_cell(deep[m]) for m in DEEP]
        lines.append(f"| {game} | {MIN_STEPS.get(game, '')} | "
                     + (f"{best} {_cell(tab[best])} [{tab[best]['trials']}]" if best else "not run (make reproduce)")
                     + " | " + " | ".join(cells) + " |")
        if not any(deep.values()):
            continue
        curves, xs = {}, {}
        for m, s in deep.items():
            if s is None:
                continue
            saved = checkpoints(deep_dir(args, m, game))
            frames = np.mean([int(c["frames"]) for c in saved])
            fair = np.mean([int(c["fair_frames"]) for c in saved]) if all("fair_frames" in c for c in saved) else None
            cap = _config(deep_dir(args, m, game)).get("backend", {}).get("deep", {}).get("frames_cap")
            detail.append(f"| {game} | {m}{f' (cap {cap:,})' if cap else ''} | {s['trials']} | {frames:,.0f} | "
                          f"{'' if fair is None else f'{fair:,.0f}'} | {s['wall_s'] / 60:.1f} min |")
            xs[m], curves[m] = curve(saved)
        figures.learning_curves(docs / "figures" / f"deep_{game}.png", curves, f"{game}: deep baselines",
                                min_steps=MIN_STEPS.get(game), xs=xs, xlabel="frames (joint steps of a trial)",
                                ylabel="mean steps of the episodes finished")
        detail.append(f"| | ![{game}](figures/deep_{game}.png) | | | | |")
    path = docs / "deep_baselines.md"
    dio.write_text(path, "\n".join(lines + wins_where(args) + reading(docs) + detail) + "\n")
    return path


def wins_where(args: dict) -> list[str]:
    """Per game, the best deep method against the best tabular CQ-family method (lowest final mean steps):
    their ratio with a bootstrap 95 % interval and Welch's p-value over the trials' final means."""
    from deepcq.studies.compare import final_steps, statistics

    rows = []
    for game in GAMES:
        deep = {m: final_steps(deep_dir(args, m, game)) for m in DEEP}
        tab = {m: final_steps(tabular_cell(args["tabular_from"], m, game)) for m in CQ_FAMILY}
        deep, tab = ({m: a for m, a in d.items() if a.size} for d in (deep, tab))
        if not deep or not tab:
            continue
        d, t = (min(x, key=lambda m: x[m].mean()) for x in (deep, tab))
        with warnings.catch_warnings():  # trials with identical means (every one at the minimum) give no t
            warnings.simplefilter("ignore", RuntimeWarning)
            p, (lo, hi) = statistics(tab[t], deep[d])
        ratio = deep[d].mean() / tab[t].mean()
        exact = np.ptp(deep[d].mean(axis=1)) == np.ptp(tab[t].mean(axis=1)) == 0  # no spread on either side
        verdict = ("tie" if ratio == 1 else "not settled" if not (p < 0.05 or exact)
                   else "deep" if ratio < 1 else "tabular")
        rows.append(f"| {game} | {d} {deep[d].mean():.1f} [{len(deep[d])}] | {t} {tab[t].mean():.1f} [{len(tab[t])}] | "
                    f"{ratio:.2f} ({lo:.2f}-{hi:.2f}) | {p:.2g} | {verdict} |")
    if not rows:
        return []
    return ["", "## What wins where", "",
            "Per game, the best deep method against the best tabular CQ-family method (each by its mean final "
            "steps; trials in brackets). Ratio: deep over tabular, with a bootstrap 95 % interval resampling trials; "
            "p: Welch's t-test of the trials' final means; the winner is the lower one where p < 0.05, \"not settled\" "
            "otherwise (few trials with a wide spread), \"tie\" where the two are equal.", "",
            "| game | best deep | best tabular CQ | ratio (95 % interval) | p | wins |", "|---|---|---|---|---|---|",
            *rows]


def reading(docs: Path) -> list[str]:
    """The hand-written reading of the runs (``docs/deep_baselines_reading.md``), when there is one."""
    path = repo_page(docs, "deep_baselines_reading.md")
    return ["", "## Why", "", f"Hand-written, from the runs on this page (`{path.name}`):", "", path.read_text().strip()] \
        if path.exists() else []


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if wants_help(argv):
        return print_help(help_text())
    try:
        args = parse_args(argv)
        from deepcq.runs.run import check_config
        from deepcq.studies.reproduce import cell_config

        check_config(cell_config(args["methods"][0], args["games"][0], args["trials"], ["backend=mlp", *args["extra"]]))
    except Exception as exc:
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    todo = [(m, g) for g in args["games"] for m in args["methods"] if not is_done(deep_dir(args, m, g), args["trials"])]
    print(f"{len(todo)} runs to do on {args['jobs']} jobs")
    t0, failed = time.perf_counter(), []
    todo.sort(key=lambda c: c[1] not in ("cmu", "tunnel_to_goal3"))  # the longest first
    entry = _log(args, None, {"command": "python -m deepcq.deep_baselines " + " ".join(argv),
                              "started": time.strftime("%Y-%m-%d %H:%M"), "wall_s": 0.0, "finished": None}) if todo else None
    from tqdm import tqdm

    results = launch(args, None, _timed, [(m, g, args["trials"], str(args["out"]), args["extra"],
                                           args["pursuit_max_steps"], args["base_extra"]) for m, g in todo],
                     failed, lambda call: f"run {call[0]} {call[1]}")
    for method, game, seconds in tqdm(results, total=len(todo), desc="runs (ETA from the runs done)", unit="run"):
        tqdm.write(f"{method:6s} {game:16s} {seconds:8.1f} s")
        _log(args, entry, {"wall_s": time.perf_counter() - t0, "runs_done": entry["runs_done"] + 1})
    if todo:
        _log(args, entry, {"wall_s": time.perf_counter() - t0, "finished": time.strftime("%Y-%m-%d %H:%M")})
    print(f"wrote {write_docs(args)}")
    return 0


def _log(args: dict, entry: dict | None, update: dict) -> dict:
    """Add (``entry`` None) or update this invocation's line of ``out/deep_baselines.json``, written as each
    run finishes, so that an interrupted invocation stays on record with the runs it finished."""
    log_path = args["out"] / "deep_baselines.json"
    log = json.loads(log_path.read_text()) if log_path.exists() else {"runs": []}
    if entry is None:
        entry = {**update, "runs_done": 0, "index": len(log["runs"])}
        log["runs"].append(entry)
    else:
        entry.update(update)
        log["runs"][entry["index"]] = entry
    args["out"].mkdir(parents=True, exist_ok=True)
    dio.write_json(log_path, log)
    return entry


def _timed(method, game, trials, out, extra, cap, base_extra):
    return method, game, run_one(method, game, "mlp", trials, out, extra, cap, base_extra)


if __name__ == "__main__":
    sys.exit(main())
