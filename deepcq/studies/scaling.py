"""Speed and memory on generated mazes: ``python -m deepcq.bench scaling``.

``scaling [--json PATH] [--figure PATH] [--sizes ...] [--agents ...]``: for every grid size and agent
count, a generated maze (:func:`deepcq.envs.generated.generated_game`, ``goal_mode="swap"``,
``seed=0``) and every row of :data:`SCALING_ROWS` (a method on a backend), one record with

* ``agent_steps_per_s``: joint steps times agents (:attr:`TrialResult.agent_steps`) per second of
  the multi-agent phase (learner construction excluded, compile excluded by a warm-up);
* ``table_bytes``: the bytes of every array (and tensor) the learner holds after training, counted
  once each: dense tables (``Q_k``, ``ER_k``, stage-1 windows, ...) plus the sparse tables at their
  allocated capacity (augmented rows, stage-2 windows, their key maps); baselines: the Q-table;
* ``tracemalloc_peak_bytes`` (tabular): the peak of numpy allocations during construction and
  training, transient copies when a sparse table doubles included (torch memory is not traced);
* ``augmented_pairs`` and ``w2_rows`` (CQ family): pairs opened (all agents) and stage-2 windows;
* ``status``: ``ok``; ``refused`` (JSQ/JSAQ table over ``--memory-limit``: ``need_bytes`` says how
  much it would take); ``infeasible`` (the maze is too small for that many agents); ``skipped`` (a size
  outside ``--mlp-sizes``).

Prelearning is *not* run by default: the CQ family gets the exact single-agent tables (``Q_k`` of
the shortest paths, ``ER_k`` the deterministic single-agent rewards), which is what prelearning
converges to; real prelearning on 128 x 128 needs more than 3,000 episodes per agent
(``--prelearn-episodes N`` runs it instead).

``learning`` (steps to goal on the same mazes) is :mod:`deepcq.studies.learning`.

In both studies ``--methods`` names rows, a method on a backend: ``NAME`` on the tabular backend,
``NAME-BACKEND`` on another one of :data:`deepcq.backends.BACKENDS` (``gpcq-mlp``: at ``--mlp-sizes``,
and for ``learning`` at ``--mlp-agents``, only); :func:`parse_row` reads them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

from deepcq.backends import get_backend
from deepcq.envs.game import DEFAULT_REWARDS, Game
from deepcq.envs.generated import generated_game
from deepcq.envs.solve import distances_from
from deepcq.methods import get_method
from deepcq.params import DEFAULT_MEMORY_LIMIT, Params, Prelearn
from deepcq.results import Prelearned
from deepcq.tabular.learner import CQLearner, prelearn, run_baseline, run_cq, table_bytes

SIZES = (8, 16, 32, 64, 128)
AGENTS = (2, 4, 8)
#: (method, backend) rows of the scaling study
SCALING_ROWS = (("independent", "tabular"), ("jsq", "tabular"), ("jsaq", "tabular"), ("gpcq", "tabular"),
                ("gpcq", "mlp"))
#: the command behind the committed figure and records (the figure's default is under outputs/)
SCALING_COMMAND = "python -m deepcq.bench scaling --json docs/figures/scaling.json --figure docs/figures/scaling.png"
FIGURE = "outputs/bench/docs/figures/scaling.png"
RECORD_KEYS = ("size", "n_agents", "cells", "method", "backend", "status", "episodes", "agent_steps", "seconds",
               "agent_steps_per_s", "table_bytes", "tracemalloc_peak_bytes", "need_bytes", "augmented_pairs",
               "w2_rows", "dense_bytes", "sparse_bytes", "sparse_rows", "setup_s", "reason")


# -- helpers --------------------------------------------------------------------------------------


def parse_row(text: str) -> tuple[str, str]:
    """``--methods`` syntax: ``NAME`` (the tabular backend) or ``NAME-BACKEND`` (``gpcq-mlp``) ->
    ``(method, backend)``, both checked; a one-line ValueError otherwise."""
    method, _, backend = text.partition("-")
    get_method(method)
    get_backend(backend or "tabular")
    return method, backend or "tabular"


def row_name(row: tuple[str, str]) -> str:
    """The ``--methods`` spelling of a row (the inverse of :func:`parse_row`)."""
    method, backend = row
    return method if backend == "tabular" else f"{method}-{backend}"


def record_label(r: dict) -> str:
    """A record's method as the tables print it: ``gpcq``, or ``gpcq (mlp)`` on another backend."""
    backend = r.get("backend", "tabular")
    return r["method"] + ("" if backend == "tabular" else f" ({backend})")


def exact_prelearned(game: Game) -> Prelearned:
    """The tables prelearning converges to on a maze: shortest-path ``Q_k``, deterministic ``ER_k``."""
    if game.kind != "maze" or not np.allclose(game.rewards, [DEFAULT_REWARDS[k] for k in ("move", "wall", "collision", "goal")]):
        raise ValueError("exact_prelearned needs a maze with the default rewards")
    n, S = game.n_agents, game.n_states
    q = np.zeros((n, S, 4))
    er = np.full((n, S, 4), -1.0)
    for k in range(n):
        goal = int(game.goals[k])
        d = distances_from(game, goal)  # moves are symmetric: distance to the goal
        at_goal = game.nbr == goal
        # the arriving move gets 0 and ends the episode; every other move or bump -1, then V(s') = -(d(s') - 1)
        q[k] = np.where(at_goal, 0.0, -d[game.nbr].astype(float))
        er[k] = np.where(at_goal, 0.0, -1.0)
    return Prelearned(q, er, np.full((n, S, 4), 20, np.int64), np.zeros((n, 0), np.int64))


def nbytes(*objs) -> int:
    """Bytes of the numpy arrays and torch tensors reachable from ``objs`` (dicts, lists, objects,
    modules, optimizers), each buffer counted once."""
    seen, total = set(), 0
    stack, visited = list(objs), set()
    torch = sys.modules.get("torch")  # tensors exist only once torch is imported (the mlp backend)
    while stack:
        o = stack.pop()
        if id(o) in visited:
            continue
        visited.add(id(o))
        if isinstance(o, np.ndarray):
            base = o
            while isinstance(base.base, np.ndarray):
                base = base.base
            key = ("np", base.__array_interface__["data"][0])
            if key not in seen:
                seen.add(key)
                total += base.nbytes
        elif torch is not None and isinstance(o, torch.Tensor):
            if o.is_sparse:
                stack += [o._indices(), o._values()]
                continue
            st = o.untyped_storage()
            key = ("np", st.data_ptr())  # a tensor made by torch.from_numpy shares the array's buffer
            if key not in seen and st.nbytes():
                seen.add(key)
                total += st.nbytes()
        elif torch is not None and isinstance(o, torch.nn.Module):
            stack += list(o.parameters()) + list(o.buffers())
        elif torch is not None and isinstance(o, torch.optim.Optimizer):
            for state in o.state.values():
                stack += list(state.values())
        elif isinstance(o, dict):
            stack += list(o.values())
        elif isinstance(o, (list, tuple)):
            stack += list(o)
        elif hasattr(o, "__dict__") and not isinstance(o, type) and type(o).__module__.startswith(("deepcq", "torch")):
            stack += list(vars(o).values())
    return total


def _record(**kw) -> dict:
    rec = {k: None for k in RECORD_KEYS}
    rec.update(kw)
    if rec.get("agent_steps") and rec.get("seconds"):
        rec["agent_steps_per_s"] = rec["agent_steps"] / rec["seconds"]
    return rec


# -- the scaling benchmark ------------------------------------------------------------------------


def _pre_for(game: Game, opts, seed: int) -> Prelearned:
    if opts.prelearn_episodes:
        return prelearn(game, Prelearn(episodes=opts.prelearn_episodes), seed)
    return exact_prelearned(game)


def _median_of(fn, repeat: int) -> dict:
    """Run a measurement ``repeat`` times (each from scratch, deterministic); the record of the median speed."""
    recs = sorted((fn() for _ in range(max(1, repeat))), key=lambda r: r["agent_steps_per_s"] or 0.0)
    rec = recs[len(recs) // 2]
    if len(recs) > 1:
        rec["reason"] = f"median of {len(recs)} runs: " + ", ".join(_si(r["agent_steps_per_s"]) for r in recs)
    return rec


def _bench_cq(game: Game, method: str, params: Params, pre: Prelearned, opts, base: dict) -> dict:
    return _median_of(lambda: _bench_cq_once(game, method, params, pre, opts, base), opts.repeat)


def _bench_cq_once(game: Game, method: str, params: Params, pre: Prelearned, opts, base: dict) -> dict:
    m = get_method(method)
    tracemalloc.start()
    learner = CQLearner(game, m, params, pre, opts.seed)
    steps = seconds = episodes = 0
    chunk = opts.chunk
    while steps < opts.budget and episodes < opts.max_episodes:
        chunk = min(chunk, opts.max_episodes - episodes)
        res = learner.train(chunk)
        steps += res.agent_steps
        seconds += res.wall_s
        episodes += chunk
        # later calls: about a fifth of the budget each, so the per-call overhead stays negligible
        chunk = max(opts.chunk, int(0.2 * opts.budget * episodes / max(steps, 1)))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    st = learner.state
    return _record(**base, method=method, backend="tabular", status="ok", episodes=episodes, agent_steps=steps,
                   seconds=seconds, table_bytes=nbytes(st), tracemalloc_peak_bytes=peak,
                   augmented_pairs=int(st.aug_used[0]), w2_rows=int(st.w2_used[0]),
                   dense_bytes=nbytes(st.q, st.er, st.er_n, st.w1_buf, st.w1_n, st.aug_state_n),
                   sparse_bytes=nbytes(st.aug_keys, st.aug_rows, st.aug_q, st.aug_meta, st.aug_n, st.w2_keys,
                                       st.w2_rows, st.w2_buf, st.w2_n),
                   sparse_rows=int(st.aug_q.shape[0] + st.w2_buf.shape[0]))


def _bench_tabular(game: Game, method: str, params: Params, pre: Prelearned, opts, base: dict) -> dict:
    if get_method(method).prelearns:
        return _bench_cq(game, method, params, pre, opts, base)
    return _bench_baseline(game, method, params, opts, base)


def _bench_baseline(game: Game, method: str, params: Params, opts, base: dict) -> dict:
    m = get_method(method)
    need = table_bytes(game, m.family)
    if need > opts.memory_limit:
        return _record(**base, method=method, backend="tabular", status="refused", need_bytes=need,
                       reason=f"table of {need:.3g} bytes over memory_limit {opts.memory_limit}")
    return _median_of(lambda: _bench_baseline_once(game, m, params, opts, base, need), opts.repeat)


def _bench_baseline_once(game: Game, m, params: Params, opts, base: dict, need: int) -> dict:
    method = m.name
    tracemalloc.start()
    res = run_baseline(game, m, params, opts.seed, episodes=opts.baseline_episodes, memory_limit=opts.memory_limit)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return _record(**base, method=method, backend="tabular", status="ok", episodes=opts.baseline_episodes,
                   agent_steps=res.agent_steps, seconds=res.wall_s, table_bytes=nbytes(res.tables["q"]),
                   tracemalloc_peak_bytes=peak, need_bytes=need)


def _bench_mlp(game: Game, method: str, params: Params, pre: Prelearned, opts, base: dict) -> dict:
    """A CQ-family method with networks (:func:`deepcq.neural.build_cq`), its ``Q_k`` fitted to ``pre``."""
    from deepcq import neural

    if base["size"] not in opts.mlp_sizes:
        return _record(**base, method=method, backend="mlp", status="skipped",
                       reason=f"size not in --mlp-sizes {opts.mlp_sizes} (time budget)")
    import dataclasses

    short = dataclasses.replace(game, max_steps=opts.mlp_max_steps)
    t0 = time.perf_counter()
    cfg = neural.MLPConfig(num_threads=1)
    nets, err = fitted_nets(game, pre, cfg, opts.seed, opts.mlp_fit_steps)
    learner, _ = neural.build_cq(short, get_method(method), params, opts.seed, cfg, pre, nets)
    setup = time.perf_counter() - t0
    [(_, res)] = list(learner.train(opts.mlp_episodes))
    return _record(**base, method=method, backend="mlp", status="ok", episodes=opts.mlp_episodes,
                   agent_steps=res.agent_steps, seconds=res.wall_s, table_bytes=nbytes(learner),
                   augmented_pairs=int(learner.aug_used[0, 0]), w2_rows=int(learner.w2_used[0, 0]), setup_s=setup,
                   reason=f"Q_k nets fitted to the exact single-agent Q ({opts.mlp_fit_steps} Adam steps, greedy "
                          f"action agrees in {err:.0%} of states), max_steps={opts.mlp_max_steps}")


def fitted_nets(game: Game, pre: Prelearned, cfg, seed: int, steps: int):
    """``Q_k`` networks regressed on the tables ``pre.q`` (the mlp counterpart of giving the tabular
    learner the exact single-agent tables); returns them and the share of states where their greedy
    action is a greedy action of the table."""
    import torch

    from deepcq.neural import PrelearnedNets
    from deepcq.neural.fit import fit_q_nets

    torch.manual_seed(seed)
    nets, agree = fit_q_nets(game, pre.q, cfg, steps)
    return PrelearnedNets(nets, np.zeros((game.n_agents, 0), np.int64), []), agree


#: backend -> its scaling measurement: fn(game, method, params, prelearned tables, options, record base) -> record
MEASUREMENTS = {"tabular": _bench_tabular, "mlp": _bench_mlp}
#: the methods each backend's measurement takes (the mlp one builds a CQ-family learner)
MEASURED_FAMILIES = {"tabular": ("independent", "jsq", "jsaq", "cq"), "mlp": ("cq",)}


def _warm_up(opts) -> None:
    g = generated_game(8, 2, 0, "swap", max_steps=50)
    pre = exact_prelearned(g)
    for m in ("gpcq",):
        run_cq(g, get_method(m), Params(), pre, 0, episodes=2)
    for m in ("independent", "jsq", "jsaq"):
        run_baseline(g, get_method(m), Params(), 0, episodes=2)
    mlp_methods = list(dict.fromkeys(m for m, b in opts.rows if b == "mlp"))
    if mlp_methods:
        from deepcq import neural

        cfg = neural.MLPConfig(num_threads=1)
        nets = fitted_nets(g, pre, cfg, 0, 10)[0]
        for m in mlp_methods:
            learner, _ = neural.build_cq(g, get_method(m), Params(), 0, cfg, pre, nets)
            list(learner.train(2))


def scaling(opts) -> list[dict]:
    _warm_up(opts)
    params = Params()
    records = []
    for size in opts.sizes:
        for n in opts.agents:
            base = {"size": size, "n_agents": n}
            try:
                game = generated_game(size, n, opts.seed, "swap", max_steps=opts.max_steps)
            except ValueError as exc:
                for method, backend in opts.rows:
                    records.append(_record(**base, method=method, backend=backend, status="infeasible", reason=str(exc)))
                continue
            base["cells"] = game.n_cells
            pre = _pre_for(game, opts, opts.seed) if any(get_method(m).prelearns for m, _ in opts.rows) else None
            for method, backend in opts.rows:
                rec = MEASUREMENTS[backend](game, method, params, pre, opts, base)
                records.append(rec)
                if opts.verbose:
                    print(_row(rec), flush=True)
    return records


def _si(x) -> str:
    if x is None:
        return "-"
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{unit}"
    return f"{x:.3g}"


def _row(r: dict) -> str:
    name = record_label(r)
    mem = r["table_bytes"] if r["status"] == "ok" else r["need_bytes"]
    return (f"| {r['size']} | {r['n_agents']} | {r['cells'] if r['cells'] is not None else '-'} | {name} | {r['status']} | "
            f"{_si(r['agent_steps_per_s'])} | {_si(mem)}{'' if r['status'] == 'ok' else ' needed' if mem else ''} | "
            f"{_si(r['tracemalloc_peak_bytes'])} | {r['augmented_pairs'] if r['augmented_pairs'] is not None else '-'} | "
            f"{r['w2_rows'] if r['w2_rows'] is not None else '-'} |")


def markdown_table(records: list[dict]) -> str:
    head = ("| size | agents | cells | method | status | agent-steps/s | table bytes | tracemalloc peak | aug. pairs "
            "| stage-2 rows |\n|---|---|---|---|---|---|---|---|---|---|")
    return "\n".join([head] + [_row(r) for r in records])


def compact_table(records: list[dict]) -> str:
    """One row per (size, agents): each method's agent-steps/s and table bytes ('refused: needed bytes')."""
    keys = []
    for r in records:
        k = (r["method"], r["backend"])
        if k not in keys:
            keys.append(k)
    names = [m + ("" if b == "tabular" else f" ({b})") for m, b in keys]
    lines = ["| size | agents | cells | " + " | ".join(names) + " | GPCQ aug. pairs / stage-2 rows |",
             "|---|---|---|" + "---|" * len(keys) + "---|"]
    for size, n in dict.fromkeys((r["size"], r["n_agents"]) for r in records):
        rs = {(r["method"], r["backend"]): r for r in records if (r["size"], r["n_agents"]) == (size, n)}
        cells = next((r["cells"] for r in rs.values() if r["cells"] is not None), None)
        row = [str(size), str(n), str(cells) if cells else "-"]
        for k in keys:
            r = rs.get(k)
            if r is None:
                row.append("")
            elif r["status"] == "ok":
                row.append(f"{_si(r['agent_steps_per_s'])}/s, {_si(r['table_bytes'])}B")
            elif r["status"] == "refused":
                row.append(f"refused ({_si(r['need_bytes'])}B)")
            else:
                row.append(r["status"])
        g = rs.get(("gpcq", "tabular"))
        row.append(f"{g['augmented_pairs']} / {g['w2_rows']}" if g and g["status"] == "ok" else "-")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def fits(records: list[dict]) -> dict:
    """Least-squares slopes on log-log axes, per method (``ok`` records only)."""
    out = {}
    for key in sorted({(r["method"], r["backend"]) for r in records}):
        rs = [r for r in records if (r["method"], r["backend"]) == key and r["status"] == "ok"]
        if len(rs) < 3:
            continue
        x = np.log([r["cells"] * r["n_agents"] for r in rs])
        res = {"points": len(rs),
               "memory_vs_cells_x_agents": float(np.polyfit(x, np.log([r["table_bytes"] for r in rs]), 1)[0]),
               "speed_vs_cells_x_agents": float(np.polyfit(x, np.log([r["agent_steps_per_s"] for r in rs]), 1)[0])}
        by_n = {}
        for n in sorted({r["n_agents"] for r in rs}):
            sub = [r for r in rs if r["n_agents"] == n]
            if len(sub) >= 2:
                xc = np.log([r["cells"] for r in sub])
                by_n[n] = {"memory_vs_cells": float(np.polyfit(xc, np.log([r["table_bytes"] for r in sub]), 1)[0]),
                           "speed_vs_cells": float(np.polyfit(xc, np.log([r["agent_steps_per_s"] for r in sub]), 1)[0])}
        res["at_fixed_agents"] = by_n
        if key == ("gpcq", "tabular"):
            # table bytes = a * cells * agents + b * sparse rows + c, least squares (no cells^2 term needed)
            A = np.array([[r["cells"] * r["n_agents"], r["sparse_rows"], 1.0] for r in rs], dtype=float)
            y = np.array([r["table_bytes"] for r in rs], dtype=float)
            coef, *_ = np.linalg.lstsq(A, y, rcond=None)
            res["linear_model"] = {"bytes_per_cell_agent": float(coef[0]), "bytes_per_sparse_row": float(coef[1]),
                                   "constant": float(coef[2]),
                                   "max_relative_residual": float(np.max(np.abs(A @ coef - y) / y))}
            A2 = np.hstack([A, np.array([[r["cells"] ** 2] for r in rs], dtype=float)])
            coef2, *_ = np.linalg.lstsq(A2, y, rcond=None)
            res["with_cells_squared_term"] = {"bytes_per_cell_squared": float(coef2[3])}
            res["dense_bytes_per_agent_state"] = DENSE_BYTES_PER_AGENT_STATE
            res["dense_is_exactly_linear"] = all(r["dense_bytes"] == DENSE_BYTES_PER_AGENT_STATE * r["cells"] * r["n_agents"]
                                                 for r in rs)
            big = [r for r in rs if r["size"] >= 32]
            if len(big) >= 3:
                xb = np.log([r["cells"] * r["n_agents"] for r in big])
                res["memory_vs_cells_x_agents_from_32"] = float(np.polyfit(xb, np.log([r["table_bytes"] for r in big]), 1)[0])
        out[f"{key[0]}-{key[1]}"] = res
    return out


#: float64 Q, ER, int64 ER counts, 20-reward stage-1 windows and their counts, per (agent, state, action),
#: and the per-(agent, state) count of augmented pairs: the tabular CQ learner's dense part.
DENSE_BYTES_PER_AGENT_STATE = 4 * (8 + 8 + 8 + 20 * 8 + 8) + 8


def speed_ratios(records: list[dict], method="gpcq", backend="tabular") -> dict:
    """Agent-steps/s at the smallest size over that at the largest, per agent count."""
    out = {}
    for n in sorted({r["n_agents"] for r in records}):
        rs = sorted((r for r in records if r["method"] == method and r["backend"] == backend and r["n_agents"] == n
                     and r["status"] == "ok"), key=lambda r: r["size"])
        if len(rs) >= 2:
            out[n] = {"from": rs[0]["size"], "to": rs[-1]["size"],
                      "ratio": rs[0]["agent_steps_per_s"] / rs[-1]["agent_steps_per_s"]}
    return out


def figure(records: list[dict], path: Path, command: str, memory_limit: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.8))
    styles = {("independent", "tabular"): "C0", ("jsq", "tabular"): "C1", ("jsaq", "tabular"): "C2",
              ("gpcq", "tabular"): "C3", ("gpcq", "mlp"): "C4"}
    markers = {2: "o", 4: "s", 8: "^", 16: "D"}
    for key, colour in styles.items():
        label = key[0] + ("" if key[1] == "tabular" else " (mlp)")
        for n, marker in markers.items():
            rs = sorted((r for r in records if (r["method"], r["backend"]) == key and r["n_agents"] == n
                         and r["status"] == "ok"), key=lambda r: r["size"])
            if rs:
                x = [r["cells"] * n for r in rs]
                ax1.plot(x, [r["agent_steps_per_s"] for r in rs], marker=marker, color=colour, ls="-", lw=1,
                         label=f"{label}, {n} agents")
                ax2.plot(x, [r["table_bytes"] for r in rs], marker=marker, color=colour, ls="-", lw=1)
            refused = [r for r in records if (r["method"], r["backend"]) == key and r["n_agents"] == n
                       and r["status"] == "refused" and r["need_bytes"] and r["need_bytes"] < 1e14]
            if refused:
                ax2.scatter([r["cells"] * n for r in refused], [r["need_bytes"] for r in refused], marker=marker,
                            facecolors="none", edgecolors=colour)
    ax2.axhline(memory_limit, color="k", ls="--", lw=0.8)
    ax2.text(0.02, memory_limit * 1.5, f"memory_limit {memory_limit / 2**30:.0f} GiB", fontsize=8,
             transform=ax2.get_yaxis_transform())
    for ax, title in ((ax1, "agent-steps/s (multi-agent phase)"), (ax2, "learner's table bytes (hollow: refused, needed)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("free cells x agents")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="major", lw=0.3)
    ax1.legend(fontsize=6, ncol=2)
    fig.suptitle(f"generated mazes, sizes {sorted({r['size'] for r in records})}: {command}", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def scaling_main(argv: list[str]) -> list[dict]:
    ap = argparse.ArgumentParser(
        prog="python -m deepcq.bench scaling", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog=f"writes: the figure (--figure; under outputs/ unless told: `{SCALING_COMMAND}` rewrites the committed "
               "ones) and, with --json PATH, the records. takes: about 8 minutes with the defaults (docs/figures/"
               "scaling.json records 495 s on the 2-core build machine)")
    ap.add_argument("--json", metavar="PATH", help="write {config, records, fits} as JSON")
    ap.add_argument("--figure", metavar="PATH", default=FIGURE, help="log-log figure ('' : none)")
    ap.add_argument("--sizes", nargs="+", type=int, default=list(SIZES))
    ap.add_argument("--agents", nargs="+", type=int, default=list(AGENTS))
    ap.add_argument("--methods", nargs="+", default=[row_name(r) for r in SCALING_ROWS], metavar="NAME[-BACKEND]",
                    help="rows: a method on the tabular backend, or NAME-BACKEND (e.g. gpcq-mlp)")
    ap.add_argument("--budget", type=int, default=5_000_000, help="agent-steps per CQ-family measurement (at least)")
    ap.add_argument("--chunk", type=int, default=20, help="CQ episodes per training call")
    ap.add_argument("--max-episodes", type=int, default=2000, help="CQ episodes at most")
    ap.add_argument("--baseline-episodes", type=int, default=50)
    ap.add_argument("--max-steps", type=int, default=2000, help="episode cap of the generated games")
    ap.add_argument("--prelearn-episodes", type=int, default=0, help="0: exact single-agent tables (default)")
    ap.add_argument("--mlp-sizes", nargs="+", type=int, default=list(SIZES), help="sizes to run the mlp rows at")
    ap.add_argument("--mlp-episodes", type=int, default=5)
    ap.add_argument("--mlp-max-steps", type=int, default=200)
    ap.add_argument("--mlp-fit-steps", type=int, default=300, help="Adam steps fitting each Q_k net to the exact Q")
    ap.add_argument("--memory-limit", type=int, default=DEFAULT_MEMORY_LIMIT)
    ap.add_argument("--repeat", type=int, default=3, help="tabular measurements: median of this many runs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quiet", dest="verbose", action="store_false")
    opts = ap.parse_args(argv)
    for name in ("budget", "chunk", "max_episodes", "baseline_episodes", "max_steps", "mlp_episodes", "mlp_max_steps"):
        if getattr(opts, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be a positive integer, got {getattr(opts, name)}")
    try:
        opts.rows = [parse_row(m) for m in opts.methods]
    except ValueError as exc:
        ap.error(str(exc))
    for method, backend in opts.rows:
        if get_method(method).family not in MEASURED_FAMILIES.get(backend, ()):
            ap.error(f"--methods {row_name((method, backend))}: the scaling study measures "
                     f"{', '.join(MEASURED_FAMILIES.get(backend, ())) or 'nothing'} on the {backend} backend")
    t0 = time.perf_counter()
    records = scaling(opts)
    wall = time.perf_counter() - t0
    print(markdown_table(records))
    print()
    print(compact_table(records))
    result = {"command": "python -m deepcq.bench scaling " + " ".join(argv), "wall_s": wall,
              "config": {k: v for k, v in vars(opts).items() if k not in ("json", "figure", "verbose", "rows")},
              "records": records, "fits": fits(records), "gpcq_speed_ratio": speed_ratios(records)}
    print(json.dumps({"fits": result["fits"], "gpcq_speed_ratio": result["gpcq_speed_ratio"], "wall_s": wall}, indent=1))
    if opts.json:
        Path(opts.json).parent.mkdir(parents=True, exist_ok=True)
        Path(opts.json).write_text(json.dumps(result, indent=1) + "\n")
    if opts.figure:
        figure(records, Path(opts.figure), result["command"], opts.memory_limit)
    return records
