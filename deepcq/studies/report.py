"""Write results.md and its figures/ from the outputs of ``make reproduce`` (never typed).

    python -m deepcq.report [--out outputs/thesis] [--docs outputs/report/docs]

The page goes to ``outputs/report/docs/`` unless ``--docs DIR`` is given: ``--docs docs`` (what ``make
report`` and ``make reproduce`` pass) rewrites the committed ``docs/results.md`` and ``docs/figures/``.

Every table puts our figure beside the thesis's (``deepcq/data/thesis_tables.json``, copied from the
project's specification, which took them from the thesis's tables 4.3-5.3), with the difference,
our truncation share and the number of trials.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from deepcq.viewers import figures
from deepcq.studies import report_experiments
from deepcq.studies.claims import CLAIMS, MIN_STEPS, load_results, thesis_tables
from deepcq.studies.pages import DOCS_RULE, repo_page
from deepcq.envs.game import THESIS_PURSUIT_IDS, maze_game
from deepcq.methods import BASELINES, CQ_FAMILY
from deepcq.studies.reproduce import EXTRA_PURSUIT, MAZES, THESIS_PURSUIT, cell_dir

ALL = BASELINES + CQ_FAMILY


def _ms(pair) -> str:
    return "–" if pair is None else f"{pair[0]:.3g} ± {pair[1]:.3g}"


def steps_table(results, games, thesis: dict, label: str) -> list[str]:
    lines = []
    for g in games:
        lines += [f"**{label(g)}** (minimum {MIN_STEPS.get(g, '?')} steps)", "",
                  "| method | ours: steps | thesis: steps | difference of means | ours: truncated share | trials |",
                  "|---|---|---|---|---|---|"]
        for m in ALL:
            s = results.get((m, g))
            t = thesis.get(m, {}).get(g, "absent")
            if s is None:
                continue
            ours = f"{s['steps_mean']:.3g} ± {s['steps_std']:.3g}"
            theirs = "not in thesis" if t == "absent" else _ms(t)
            diff = f"{s['steps_mean'] - t[0]:+.3g}" if isinstance(t, list) else "–"
            lines.append(f"| {m} | {ours} | {theirs} | {diff} | {s['truncated_share']:.3f} | {s['trials_done']} |")
        lines.append("")
    return lines


def augmented_table(results, thesis: dict) -> list[str]:
    lines = ["| method | game | ours: agent 1 | thesis: agent 1 | difference | ours: every agent | trials |",
             "|---|---|---|---|---|---|---|"]
    for g in MAZES:
        for m in CQ_FAMILY:
            s = results.get((m, g))
            if s is None:
                continue
            t = thesis.get(m, {}).get(g)
            per = ", ".join(f"{a['mean']:.3g} ± {a['std']:.3g}" for a in s["augmented_per_agent"])
            diff = f"{s['augmented_mean'] - t[0]:+.3g}" if t else "–"
            lines.append(f"| {m} | {g} | {s['augmented_mean']:.3g} ± {s['augmented_std']:.3g} | "
                         f"{_ms(t) if t else 'not in thesis'} | {diff} | {per} | {s['trials_done']} |")
    return lines


def state_action_table(thesis: dict) -> list[str]:
    lines = ["| game | independent (ours / thesis) | JSQ | JSAQ | CQ family before augmentation |", "|---|---|---|---|---|"]
    for g in MAZES:
        game = maze_game(g)
        n, s = game.n_agents, game.n_states
        ours = {"independent": s * 4 * n, "jsq": s**n * 4 * n, "jsaq": s**n * 4**n, "si": s * 4 * n}
        t = thesis[g]
        lines.append(f"| {g} | " + " | ".join(f"{ours[k]:,} / {t[k]:,}" for k in ("independent", "jsq", "jsaq", "si")) + " |")
    return lines


def pursuit_evidence(results) -> list[str]:
    """Why ids 0, 4, 7, 1, 8, 2, 6 are the thesis's patterns 1-7."""
    from deepcq.studies.report_experiments import pursuit_patterns

    inverse = {pid: tp for tp, pid in THESIS_PURSUIT_IDS.items()}
    thesis = thesis_tables()["table_5_2_pursuit_steps"]
    lines = ["| id | agents | minimum steps | greedy single-agent policies | thesis pattern | thesis minimum | "
             "ours gpcq | thesis gpcq | ours gpcqwu | thesis gpcqwu |", "|---|---|---|---|---|---|---|---|---|---|"]
    for p in pursuit_patterns():
        pid, tp = p["id"], inverse.get(p["id"])
        name = f"pursuit{tp}" if tp else f"pursuit_id{pid}"
        ours = {m: results.get((m, name)) for m in ("gpcq", "gpcqwu")}
        cols = [str(pid), str(p["agents"]), str(p["minimum"]),
                ("collide" if p["collide"] else "do not collide")
                + (f", finish in {p['steps']}" if p["steps"] else ", never finish"),
                f"pattern {tp}" if tp else "not used", str(MIN_STEPS[f'pursuit{tp}']) if tp else "–"]
        for m in ("gpcq", "gpcqwu"):
            s = ours[m]
            cols.append("–" if s is None else (f"{s['steps_mean']:.3g} ± {s['steps_std']:.3g}" +
                                                (f" ({s['finished_share']:.0%} finished)" if s["finished_share"] < 1 else "")))
            cols.append(_ms(thesis[m][f"pursuit{tp}"]) if tp else "–")
        lines.append("| " + " | ".join(cols) + " |")
    return lines


def write(out: Path, docs: Path) -> Path:
    results = load_results(out)
    if not results:
        raise SystemExit(f"error: no results under {out}; run `make reproduce` first")
    thesis = thesis_tables()
    fig_dir = docs / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    meta_path = out / "reproduce.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else None
    trials = sorted({s["trials_done"] for s in results.values()})
    lines = ["# Results: the thesis's tables and figures, side by side with ours", "",
             "Generated by `python -m deepcq.report --docs docs` (`make report`) from the outputs of `make reproduce` "
             f"(`python -m deepcq.reproduce`) on {time.strftime('%Y-%m-%d')}; do not edit by hand.", ""]
    compute = sum(s.get("wall_s", 0.0) for s in results.values())
    pursuit_caps = sorted({r["pursuit_max_steps"] for r in meta["runs"]}) if meta else []
    if meta:
        wall = sum(r["wall_s"] for r in meta["runs"])
        lines += [f"Measured: the `make reproduce` invocations that produced these cells took **{wall / 60:.1f} minutes** "
                  f"of wall time in all ({len(meta['runs'])} invocations, {meta['runs'][-1]['jobs']} jobs on "
                  f"{meta['runs'][-1]['cpus']} cores, last finished {meta['runs'][-1]['finished']}); the cells' own "
                  f"run times sum to {compute / 60:.1f} CPU-minutes, i.e. {compute / 120:.1f} minutes on two cores.", ""]
    lines += ["**Deviation from docs/behaviour.md (protocol):** the pursuit cells cap episodes at "
              f"{', '.join(map(str, pursuit_caps)) or 'the reproduce default'} steps instead of 10,000 "
              "(`python -m deepcq.reproduce pursuit_max_steps=10000` runs the exact cap). GCQ and GPCQ deadlock on "
              "pursuit patterns 5-7, so each of their 10,000 episodes runs to the cap: at 10,000 those cells alone are "
              "about 2 x 10^10 joint steps, hours on two cores. Runs that finish are not affected (see their truncated "
              "share); a deadlocked cell's mean is then the cap instead of 10,000 and its finished share is what counts. "
              "The mazes use the full 10,000 cap.", ""]
    lines += [f"Trials per cell found: {', '.join(map(str, trials))}. Steps = mean ± std (ddof 1) over the last 100 "
              "episodes of all trials pooled; truncated share = share of those episodes that hit `max_steps` "
              "(10,000 on the mazes; the pursuit cap above): a truncated episode counts as many steps as the cap, so a "
              "mean near the cap means the agents rarely finish (the thesis printed '–').", "",
              "Thesis figures: `deepcq/data/thesis_tables.json`, copied from the project's specification "
              "(`shared/spec/thesis_tables.json`), which transcribes the thesis's tables 4.3-5.3.", ""]

    lines += ["## Claims", "", "| claim | holds | measured |", "|---|---|---|"]
    for c in CLAIMS:
        ok, measured = c.evaluate(results)
        mark = "not run" if ok is None else ("holds" if ok else "**does not hold**")
        lines.append(f"| {c.text} | {mark} | {measured} |")
    lines += ["", "Reasons for the claims that do not hold are investigated in "
              "[Claims that do not hold](#claims-that-do-not-hold).", ""]

    lines += ["## Table 4.3: state-action pairs (computed from the games)", "",
              "Ours are computed from the games' local-state counts (independent and the CQ family before "
              "augmentation: cells x 4 actions x agents; JSQ: cells^N x 4 x N; JSAQ: cells^N x 4^N).", ""]
    lines += state_action_table(thesis["table_4_3_state_action_pairs"]) + [""]
    maze_thesis = {**thesis["table_4_4_maze_steps"], **thesis["table_5_3_maze_steps"]}
    lines += ["## Tables 4.4 and 5.3: steps to goal on the mazes", "",
              "Baselines: 20,000 episodes from zero tables; the CQ family: 10,000 episodes after 10,000 prelearning "
              "episodes (epsilon 0.8) shared by all trials.", ""]
    lines += steps_table(results, MAZES, maze_thesis, lambda g: g)
    lines += ["## Table 4.5: augmented pairs at the end of a trial", "",
              "Agent 1 (the thesis's count) and every agent, mean ± std over trials.", ""]
    lines += augmented_table(results, thesis["table_4_5_augmented_states"]) + [""]
    lines += ["## Table 5.2: steps to capture on the pursuit games", ""]
    lines += steps_table(results, THESIS_PURSUIT, thesis["table_5_2_pursuit_steps"],
                         lambda g: f"{g} (pattern id {THESIS_PURSUIT_IDS[int(g[-1])]})")
    lines += ["### The three patterns of the original code the thesis did not use", ""]
    lines += steps_table(results, EXTRA_PURSUIT, {}, lambda g: g)
    lines += ["## Which of the ten patterns are the thesis's patterns 1-7", "",
              "Evidence for the mapping 1-7 = ids 0, 4, 7, 1, 8, 2, 6 (docs/behaviour.md 3): agent counts, minimum joint "
              "steps (breadth-first search), whether the agents collide when each follows its greedy prelearned "
              "single-agent policy, and our results beside the thesis's for that pattern. Deadlocks of GPCQ appear "
              "on the patterns whose greedy single-agent policies collide.", ""]
    lines += pursuit_evidence(results) + [""]

    cap_dir = out.parent / "thesis_cap10000"
    capped = load_results(cap_dir, tagged=True) if cap_dir.exists() else {}  # pursuit_max_steps=10000: tagged cells
    if capped:
        lines += ["## Check of the pursuit-cap deviation: deadlock cells at the full 10,000 cap", "",
                  "Produced by `python -m deepcq.reproduce trials=3 games=pursuit5,pursuit6,pursuit7 methods=gcq,gpcq "
                  "pursuit_max_steps=10000 out=outputs/thesis_cap10000` (3 trials each, as time allowed), beside the "
                  "same cells of the main run (50 trials, cap 1,000).", "",
                  "| method | game | cap 10,000: finished share | steps | trials | cap 1,000: finished share | steps |",
                  "|---|---|---|---|---|---|---|"]
        for (m, g), c in sorted(capped.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            main_cell = results.get((m, g))
            tail = (f"{main_cell['finished_share']:.2f} | {main_cell['steps_mean']:.4g}" if main_cell else "– | –")
            lines.append(f"| {m} | {g} | {c['finished_share']:.2f} | {c['steps_mean']:.4g} | {c['trials_done']} | {tail} |")
        lines += [""]

    lines += ["## Figures", ""]
    for g in MAZES + THESIS_PURSUIT + EXTRA_PURSUIT:
        curves = {m: np.array(results[(m, g)]["curve"]) for m in ALL if (m, g) in results}
        if curves:
            path = fig_dir / f"curves_{g}.png"
            figures.learning_curves(path, curves, f"{g}: learning curves (mean over trials)", MIN_STEPS.get(g))
    lines += ["### Learning curves (thesis Fig. 3.2, 4.6, 5.4, 5.6)", "",
              "Mean steps per block of 100 episodes, averaged over trials; one line per method.", ""]
    lines += [f"![{g}](figures/curves_{g}.png)" for g in MAZES + THESIS_PURSUIT if (fig_dir / f"curves_{g}.png").exists()]
    lines += [""]

    ttg = maze_game("tunnel_to_goal")
    panels, rollouts = {}, {}
    from deepcq.viewers.evaluate import greedy_rollout
    from deepcq.runs.run import load_tables

    for m in CQ_FAMILY:
        d = cell_dir(out, m, "tunnel_to_goal")
        if (d / "trials" / "trial_000.npz").exists():
            tables = load_tables(d, 0)
            if "aug_pairs" in tables:
                if m in ("cq", "gpcq"):
                    panels[m] = tables["aug_pairs"]
                rollouts[m] = greedy_rollout(ttg, tables, max_steps=60)
    if panels:
        figures.augmented_pairs(fig_dir / "augmented_tunnel_to_goal.png", ttg, panels)
        lines += ["### Augmented pairs of agent 1 on TunnelToGoal, trial 0 (thesis Fig. 4.7)", "",
                  "A marker at agent 1's cell `s_k` of each augmented pair (red x: the stage-2 window was below the "
                  "expected reward, i.e. augmented by collision; blue o: above it, augmented by waiting, the goal "
                  "reward of a final step where the other agent arrives), a line to the other agent's cell `s_l`.",
                  "", "![augmented](figures/augmented_tunnel_to_goal.png)", ""]
    if rollouts:
        figures.greedy_paths(fig_dir / "paths_tunnel_to_goal.png", ttg, rollouts)
        lines += ["### Greedy paths on TunnelToGoal, trial 0 (thesis Fig. 4.8)", "",
                  "Thin arrows where `Q_k` acted, thick where an augmented table did; dots are waits "
                  "(`python -m deepcq.evaluate outputs/thesis/tunnel_to_goal/gpcq-tabular-seed0` prints the same "
                  "rollout step by step).", "", "![paths](figures/paths_tunnel_to_goal.png)", ""]
        lines += ["| method | greedy steps | finished | steps using an augmented table |", "|---|---|---|---|"]
        lines += [f"| {m} | {r.steps} | {r.done} | {int(r.used_aug.any(axis=1).sum())} |" for m, r in rollouts.items()]
        lines += [""]

    timing = report_experiments.time_per_step(ALL)
    ref = {m: 1e3 * v for m, v in thesis["timing_ms_per_step_tunnel_to_goal"].items()}
    figures.bars(fig_dir / "time_per_step.png", timing, "microseconds per joint step",
                 "Time per step on TunnelToGoal (thesis Fig. 4.9)", ref)
    lines += ["### Time per step (thesis Fig. 4.9)", "",
              "Microseconds per joint step of the multi-agent phase on TunnelToGoal, 3,000 episodes, one core, measured "
              "by the report itself; red: the thesis's 0.346 ms (CQ) and 0.330 ms (GPCQ).", "",
              "![time](figures/time_per_step.png)", "",
              "| method | ours (µs/step) | thesis (µs/step) | speed-up |", "|---|---|---|---|"]
    lines += [f"| {m} | {v:.3f} | " + (f"{ref[m]:.0f} | {ref[m] / v:.0f}x |" if m in ref else "not in thesis | – |")
              for m, v in timing.items()] + [""]

    curves, cum_steps, block = report_experiments.rmse_by_epsilon()
    figures.rmse_curves(fig_dir / "rmse_prelearning.png", curves, cum_steps, block)
    lines += ["### Prelearning: RMSE between Q and Q* by epsilon (thesis Fig. 4.4)", "",
              "Agent 1 of TunnelToGoal alone; Q* by value iteration over the same dynamics; mean of 3 seeds; left "
              "against episodes (the thesis's axis), right against steps taken (the cost).", "",
              "![rmse](figures/rmse_prelearning.png)", "",
              "| epsilon | RMSE after 1,000 episodes | after 10,000 | steps taken in 10,000 episodes |",
              "|---|---|---|---|"]
    lines += [f"| {e:.1f} | {c[1000 // block - 1]:.3g} | {c[-1]:.3g} | {cum_steps[e][-1]:,.0f} |"
              for e, c in curves.items()] + [""]

    notes = repo_page(docs, "results_notes.md")
    if notes.exists():
        lines += [notes.read_text().strip(), ""]
    page = docs / "results.md"
    from deepcq import io as dio

    dio.write_text(page, "\n".join(lines) + "\n")
    return page


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m deepcq.report", description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog="writes: DOCS/results.md and DOCS/figures/ (curves_<game>.png, augmented_tunnel_to_goal.png, "
               "paths_tunnel_to_goal.png, time_per_step.png, rmse_prelearning.png). " + DOCS_RULE.replace(
                   "docs=DIR", "--docs DIR").replace("docs=docs", "--docs docs")
               + ". takes: about a minute, estimated: the page's own experiments (time per step of every method, "
                 "3,000 episodes each; prelearning RMSE at 10 epsilons x 3 seeds x 10,000 episodes) on one core; "
                 "the cells are read from OUT, never run")
    ap.add_argument("--out", type=Path, default=Path("outputs") / "thesis",
                    help="the reproduce outputs the page is made from (make reproduce)")
    ap.add_argument("--docs", type=Path, default=Path("outputs") / "report" / "docs",
                    help="where results.md and figures/ go (--docs docs: the committed page)")
    args = ap.parse_args(argv)
    page = write(args.out, args.docs)
    print(f"wrote {page}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
