"""The project's generalising policies inside POGEMA's own environment, on its benchmark maze maps.

Issue 31 item 5.  :mod:`deepcq.neural.transfer` prelearns one ``Q_k`` for every agent and map, and
:mod:`deepcq.neural.transfer_cq` adds a signature-keyed CQ phase; both act under the project's move
rules (:mod:`deepcq.envs.mapf`).  Here they act in ``pogema_v0`` itself, with the setting of the
POGEMA benchmark's MAPF "02-mazes" experiment (Cognitive-AI-Systems/pogema-benchmark,
``raw_data_MAPF/02-mazes/02-mazes.yaml``): its 128 validation mazes (17 to 21 cells a side, stored in
``deepcq/data/pogema/mazes_validation.yaml``, Apache-2.0), ``on_target="nothing"`` (an agent on its
goal stays on the map and may move on; success is all agents on their goals at once),
``collision_system="soft"`` (all move at once; swaps, moves into one cell and moves into an obstacle
are undone, without penalty), ``max_episode_steps=128``, ``obs_radius=5`` (POGEMA's default, the
benchmark sets none), ``observation_type="MAPF"``, ``seed=0`` (POGEMA draws starts and goals from it).

Why a second interpreter.  pogema 1.4.0 pins gymnasium 0.28.1, numpy <= 1.26.4 and pydantic <= 1.9.1;
this project needs gymnasium >= 1.0 and runs numpy 2 and pydantic 2 (pogema's validators do not load
under pydantic 2).  pip cannot resolve the two together, so there is no ``.[pogema]`` extra: POGEMA
runs in an environment of its own (``make pogema`` creates ``.venv-pogema``), as the script
:mod:`deepcq.neural.pogema_worker`, and this module drives it over a pipe (:class:`PogemaProcess`).
The policies stay here, with torch.

Observations.  From what POGEMA gives each agent (the MAPF observation): the obstacle window is
POGEMA's own ``obstacles`` (a one-cell obstacle frame around the map, empty beyond, as
:func:`deepcq.envs.mapf.observe`); the goal channel is the own goal's cell, projected onto the
window's border, from ``global_xy`` and ``global_target_xy`` (POGEMA's ``get_square_target``); the
``cost_to_go`` and ``distance`` channels need shortest-path distances to the goal over the whole
map, computed here from ``global_obstacles`` (scipy's breadth-first search).  That is global map
knowledge: POGEMA's MAPF observation hands it to every agent, and the benchmark's code for DCC,
Follower and MAMBA reads it (``global_obstacles``), but a learner reading only the 11 x 11 window
does not get it (what the benchmark's IQL, VDN, QMIX and QPLEX read was not checked: their code is
not in its repository).  The tests check every channel against ``mapf.observe`` on a
hand-made map.

Actions.  The project's four moves (left, down, right, up: :data:`deepcq.envs.layout.MOVES`) map to
POGEMA's by their displacement (POGEMA: 0 stay, 1 up, 2 down, 3 left, 4 right; checked against the
env's ``GridConfig.MOVES`` at every reset).  The policies never choose stay; an agent standing on
its goal is sent stay, which is the project's rule 7 (an agent on its goal holds it) enacted by the
adapter: ``Q_k`` never learnt to act on its goal (its episodes end there), and under ``soft`` a
staying agent keeps its cell, so an agent once home stays home and POGEMA's ISR equals per-agent
success.  A move into a wall is a bump in both rule sets; a conflict costs -10 and stops the movers
in the project's rules, in POGEMA only undoes the moves.

Policies (:data:`POLICIES`): ``qk``, independent greedy ``Q_k`` for every agent; ``cq`` and
``cq_eps``, the frozen CQ phase of :func:`deepcq.neural.transfer_cq.load_cq` (greedy; epsilon-random
on matched steps), whose head reads, for a matched pair, the other agent's ``Q_k`` values and its
distance to its goal: knowledge of another agent's goal, which POGEMA's observation does not give.

Metrics: POGEMA's own wrappers' (``infos[0]["metrics"]``: CSR, ISR, SoC, makespan) per episode, and
the published numbers read from the benchmark's ``raw_data_MAPF/02-mazes/*.json``
(:func:`summarise_published`, stored in ``deepcq/data/pogema/published_02_mazes_mapf.json``).  With
seed 0, pogema 1.4.0 places the benchmark's starts and goals: LaCAM's published SoC is at or above
the lower bound computed here on all 384 episodes of 8, 16 and 32 agents, and equal to it on 39 of
the 128 at 8 agents.

Measured (``python -m deepcq.neural.pogema_bridge --qk outputs/transfer/main.pt --cq PATH --agents 8 16
32``; 128 maps, one episode each; CSR / ISR; details in docs/generalisation.md, "Inside POGEMA"):

===============================================  =============  =============  =============
policy                                           8 agents       16 agents      32 agents
===============================================  =============  =============  =============
independent greedy ``Q_k``                       0.102 / 0.615  0.000 / 0.397  0.000 / 0.219
CQ frozen, greedy                                0.141 / 0.687  0.008 / 0.572  0.000 / 0.484
CQ frozen, epsilon 0.1 on matched steps          0.258 / 0.792  0.039 / 0.716  0.000 / 0.583
published IQL                                    0.062 / 0.452  0.000 / 0.439  0.000 / 0.335
published QMIX                                   0.203 / 0.600  0.000 / 0.495  0.000 / 0.350
published QPLEX                                  0.492 / 0.781  0.000 / 0.600  0.000 / 0.471
published MAMBA                                  0.516 / 0.908  0.070 / 0.781  0.000 / 0.405
published DCC                                    0.961 / 0.995  0.766 / 0.977  0.359 / 0.894
===============================================  =============  =============  =============
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).resolve().parents[1] / "data" / "pogema"
MAPS_FILE = DATA / "mazes_validation.yaml"
PUBLISHED_FILE = DATA / "published_02_mazes_mapf.json"
WORKER = Path(__file__).with_name("pogema_worker.py")
VENV = ROOT / ".venv-pogema"
POGEMA_VERSION = "1.4.0"
INSTALL = ("make pogema (or: python -m venv .venv-pogema && .venv-pogema/bin/pip install pogema==1.4.0; "
           "pogema's pins cannot share this project's environment)")
#: the MAPF 02-mazes setting of the POGEMA benchmark (its 02-mazes.yaml; obs_radius is POGEMA's default)
BENCHMARK_ENV = {"on_target": "nothing", "collision_system": "soft", "max_episode_steps": 128, "obs_radius": 5,
                 "seed": 0, "observation_type": "MAPF"}
BENCHMARK_AGENTS = (8, 16, 24, 32, 48, 64)
POLICIES = ("qk", "cq", "cq_eps")
POLICY_NAMES = {"qk": "independent greedy Q_k", "cq": "CQ frozen, greedy", "cq_eps": "CQ frozen, eps on matched"}
STAY = 0
DEFAULT_JSON = "outputs/pogema/eval.json"


class BridgeError(ValueError):
    """Bad input or a POGEMA that cannot run: one line."""


def _err(message: str) -> BridgeError:
    return BridgeError(f"pogema_bridge: {message}")


# ---------------------------------------------------------------- the POGEMA process


def find_python(explicit: str | None = None) -> str:
    """The interpreter that runs POGEMA: ``explicit``, else ``$DEEPCQ_POGEMA_PYTHON``, else
    ``.venv-pogema/bin/python`` of this checkout; a one-line error naming the install otherwise."""
    given = explicit or os.environ.get("DEEPCQ_POGEMA_PYTHON")
    if given:
        if not Path(given).is_file():
            raise _err(f"no interpreter at {given!r} to run pogema; create one with {INSTALL}")
        return str(given)
    candidate = VENV / "bin" / "python"
    if candidate.is_file():
        return str(candidate)
    raise _err(f"pogema is not installed ({candidate} is missing); install it with {INSTALL}")


class PogemaProcess:
    """:mod:`deepcq.neural.pogema_worker` in its own interpreter (isolated, ``-I``: the script's folder,
    which holds this package's modules, stays off its path): :meth:`request` sends one request and
    returns the answer (a one-line :class:`BridgeError` if POGEMA refused it)."""

    def __init__(self, python: str | None = None):
        self.python = find_python(python)
        self.proc = subprocess.Popen([self.python, "-I", str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, bufsize=1)

    def request(self, req: dict) -> dict:
        try:
            self.proc.stdin.write(json.dumps(req) + "\n")
            self.proc.stdin.flush()
            line = self.proc.stdout.readline()
        except BrokenPipeError:
            line = ""
        if not line:
            tail = (self.proc.stderr.read() or "").strip().splitlines()
            raise _err(f"the pogema process ({self.python}) ended: {tail[-1] if tail else 'no message'}")
        out = json.loads(line)
        if "error" in out:
            if "does not import" in out["error"]:
                raise _err(f"{out['error']}; install it with {INSTALL}")
            raise _err(f"POGEMA refused the request: {out['error']}")
        return out

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write(json.dumps({"cmd": "close"}) + "\n")
                self.proc.stdin.flush()
            except BrokenPipeError:
                pass
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:  # a worker that does not answer: end it (it is ours)
                self.proc.kill()
                self.proc.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------- maps and published numbers


def load_maps(path: str | Path = MAPS_FILE) -> dict[str, str]:
    """The benchmark's maps (name -> POGEMA map string, ``.`` free, ``#`` obstacle), in file order."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise _err(f"--maps-file {str(path)!r} is not a file; the benchmark's maps.yaml is stored at {MAPS_FILE}")
    maps = yaml.safe_load(p.read_text())
    if not isinstance(maps, dict) or not maps or not all(isinstance(v, str) for v in maps.values()):
        raise _err(f"--maps-file {str(path)!r} is not a POGEMA maps.yaml (name: map string)")
    return maps


def summarise_published(raw_dir: str | Path, agents=BENCHMARK_AGENTS) -> dict:
    """Per algorithm and agent count, the means over maps of CSR, ISR, SoC and makespan in the
    benchmark's raw results (``raw_data_MAPF/02-mazes/*.json``: one record per map and agent count)."""
    out = {}
    files = sorted(Path(raw_dir).glob("*.json"))
    if not files:
        raise _err(f"no raw result files (*.json) in {str(raw_dir)!r}")
    for f in files:
        rows = json.loads(f.read_text())
        for n in agents:
            sel = [r["metrics"] for r in rows if r["env_grid_search"]["num_agents"] == n]
            if sel:
                out.setdefault(f.stem, {})[str(n)] = {
                    "maps": len(sel), **{k: float(np.mean([m[k] for m in sel])) for k in ("CSR", "ISR", "SoC", "makespan")}}
    return out


def load_published(path: str | Path = PUBLISHED_FILE) -> dict:
    return json.loads(Path(path).read_text())


# ---------------------------------------------------------------- observations


def action_table(moves) -> np.ndarray:
    """POGEMA's action index of each project action (matched on the displacement)."""
    from deepcq.envs.layout import MOVES

    index = {tuple(int(v) for v in m): i for i, m in enumerate(moves)}
    if index.get((0, 0)) != STAY:
        raise _err(f"POGEMA's action {STAY} is not stay in {moves}")
    try:
        return np.array([index[(int(dr), int(dc))] for dr, dc in MOVES], dtype=np.int64)
    except KeyError as exc:
        raise _err(f"POGEMA's moves {moves} lack the project's move {exc.args[0]}") from None


def goal_distances(global_obstacles: np.ndarray, targets) -> np.ndarray:
    """``float [n, H, W]``: each goal's shortest-path move distance from every cell of the padded grid
    (inf on obstacles and unreachable cells), by breadth-first search (scipy) over the free cells."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import shortest_path

    free = np.asarray(global_obstacles) == 0
    h, w = free.shape
    idx = np.arange(h * w).reshape(h, w)
    rows, cols = [], []
    for a, b in ((free[:, :-1] & free[:, 1:], (slice(None), slice(None, -1), slice(None), slice(1, None))),
                 (free[:-1, :] & free[1:, :], (slice(None, -1), slice(None), slice(1, None), slice(None)))):
        s0, s1, t0, t1 = b
        rows.append(idx[s0, s1][a])
        cols.append(idx[t0, t1][a])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r)), (r, c)), shape=(h * w, h * w)).tocsr()
    goals = np.array([int(x) * w + int(y) for x, y in targets])
    d = shortest_path(graph, directed=False, unweighted=True, indices=goals)
    return d.reshape(len(goals), h, w)


def features(state: dict, dist: np.ndarray, channels, radius: int, cap: float = 128.0) -> np.ndarray:
    """``float32 [n, C, 2r+1, 2r+1]``: the channels of :data:`deepcq.neural.transfer.CHANNELS` that
    ``channels`` names, built from POGEMA's state (its obstacle and agent windows, ``xy``,
    ``target_xy``) and the goals' distances ``dist`` (:func:`goal_distances`)."""
    xy = np.asarray(state["xy"], dtype=np.int64)
    txy = np.asarray(state["target_xy"], dtype=np.int64)
    n, r, w = len(xy), radius, 2 * radius + 1
    out = np.zeros((n, len(channels), w, w), dtype=np.float32)
    win = np.arange(-r, r + 1)
    rr = xy[:, 0, None, None] + win[None, :, None]
    cc = xy[:, 1, None, None] + win[None, None, :]
    d_cell = dist[np.arange(n)[:, None, None], rr, cc]
    d_own = dist[np.arange(n), xy[:, 0], xy[:, 1]][:, None, None]
    inside = np.isfinite(d_cell)
    for c, name in enumerate(channels):
        if name == "obstacles":
            out[:, c] = np.asarray(state["obstacles"], dtype=np.float32)
        elif name == "agents":
            out[:, c] = np.asarray(state["agents"], dtype=np.float32)
        elif name == "goal":
            off = np.clip(txy - xy, -r, r) + r
            out[np.arange(n), c, off[:, 0], off[:, 1]] = 1.0
        elif name == "cost_to_go":
            ctg = np.clip((d_own - np.where(inside, d_cell, 0.0)) / (2 * r), -1.0, 1.0)
            out[:, c] = np.where(inside, ctg, -1.0)
        elif name == "distance":
            out[:, c] = np.where(inside, np.minimum(np.where(inside, d_cell, 0.0) / cap, 1.0), 1.0)
        else:
            raise _err(f"unknown channel {name!r}")
    return out


# ---------------------------------------------------------------- policies


class QkPolicy:
    """Independent greedy ``Q_k`` (:class:`deepcq.neural.transfer.Prelearned`) for every agent."""

    def __init__(self, qk):
        self.qk = qk

    def reset(self, n_agents: int, rng: np.random.Generator) -> None:
        self.rng = rng

    def act(self, x: np.ndarray, state: dict, dist: np.ndarray, home: np.ndarray) -> np.ndarray:
        return self.qk.greedy(x).astype(np.int64)


class CQPolicy:
    """The frozen CQ phase of :mod:`deepcq.neural.transfer_cq` (no detection, no learning): the
    action rule of its ``run_episode``, fed from POGEMA's state.  ``epsilon``: random on matched steps."""

    def __init__(self, cq, epsilon: float = 0.0):
        self.cq, self.epsilon = cq, float(epsilon)
        self.matched = self.acted = 0

    def reset(self, n_agents: int, rng: np.random.Generator) -> None:
        self.rng = rng

    def act(self, x: np.ndarray, state: dict, dist: np.ndarray, home: np.ndarray) -> np.ndarray:
        import torch

        from deepcq.neural import transfer_cq as tcq

        cq, r = self.cq, self.cq.qk.config.radius
        with torch.no_grad():
            q = cq.qk.net(torch.from_numpy(np.ascontiguousarray(x))).numpy()
        obst = np.asarray(state["obstacles"], dtype=bool)
        xy = np.asarray(state["xy"], dtype=np.int64)
        n = len(xy)
        pat = tcq.pattern_ids(SimpleNamespace(radius=r, win_obst=obst))  # the two fields it reads
        off = tcq.offset_ids(xy)
        crop = obst[:, r - tcq.CROP:r + tcq.CROP + 1, r - tcq.CROP:r + tcq.CROP + 1]
        d_goal = dist[np.arange(n), xy[:, 0], xy[:, 1]].astype(np.float32)
        active = ~home
        sig_mat = np.where(off >= 0, pat[:, None] * tcq.N_OFFSETS + off, -1)
        match = (sig_mat >= 0) & cq.opened[np.maximum(sig_mat, 0)] & active[:, None]
        pairs = np.argwhere(match)
        actions = q.argmax(1)
        if len(pairs):
            f = tcq.pair_features(q, d_goal, home.astype(np.float32), xy, crop, cq.cfg.max_steps, pairs)
            sig = sig_mat[pairs[:, 0], pairs[:, 1]]
            with torch.no_grad():
                qa = cq.head(torch.from_numpy(q[pairs[:, 0]]), torch.from_numpy(f), torch.from_numpy(sig)).numpy()
            for k in np.unique(pairs[:, 0]):
                rows = np.flatnonzero(pairs[:, 0] == k)
                if self.epsilon > 0 and self.rng.random() < self.epsilon:
                    actions[k] = self.rng.integers(tcq.N_ACTIONS)
                else:
                    actions[k] = qa[rows[self.rng.integers(len(rows)) if len(rows) > 1 else 0]].argmax()
        self.matched += int(match.any(1).sum())
        self.acted += int(active.sum())
        return actions.astype(np.int64)


# ---------------------------------------------------------------- episodes


def run_episode(proc: PogemaProcess, map_str: str, n_agents: int, policy, channels, radius: int = 5,
                seed: int = 0, max_steps: int = 128, rng: np.random.Generator | None = None,
                env: dict | None = None) -> dict:
    """One POGEMA episode of ``policy`` on ``map_str``: POGEMA's own metrics (CSR, ISR, SoC,
    makespan, ep_length), each agent's first arrival step (-1: never), the steps run, and the lower
    bound of the sum of costs (each agent's shortest path)."""
    cfg = dict(BENCHMARK_ENV, **(env or {}))
    cfg.update(map=map_str, num_agents=int(n_agents), seed=int(seed), max_episode_steps=int(max_steps),
               obs_radius=int(radius))
    st = proc.request({"cmd": "reset", "config": cfg})
    table = action_table(st["moves"])
    dist = goal_distances(np.asarray(st["global_obstacles"]), st["target_xy"])
    start = np.asarray(st["xy"], dtype=np.int64)
    n = len(start)
    lower = float(dist[np.arange(n), start[:, 0], start[:, 1]].sum())
    arrival = np.full(n, -1, dtype=np.int64)
    policy.reset(n, rng if rng is not None else np.random.default_rng(0))
    t = 0
    while True:
        home = np.all(np.asarray(st["xy"]) == np.asarray(st["target_xy"]), axis=1)
        arrival[home & (arrival < 0)] = t
        x = features(st, dist, channels, radius)
        acts = np.where(home, STAY, table[policy.act(x, st, dist, home)])
        st = proc.request({"cmd": "step", "actions": acts.tolist()})
        t += 1
        if all(st["terminated"]) or all(st["truncated"]):
            break
    home = np.all(np.asarray(st["xy"]) == np.asarray(st["target_xy"]), axis=1)
    arrival[home & (arrival < 0)] = t
    return {"metrics": st["metrics"], "arrival": arrival.tolist(), "home": home.tolist(), "steps": t,
            "lower_bound": lower}


def evaluate(proc: PogemaProcess, policy, maps: dict, n_agents: int, n_maps: int, channels, radius: int = 5,
             seed: int = 0) -> dict:
    """``policy`` on the first ``n_maps`` of ``maps``, one POGEMA episode each (seed ``seed``): the
    means of POGEMA's metrics, SoC over the lower bound, and each map's metrics."""
    names = list(maps)[:n_maps]
    rows = []
    rng = np.random.default_rng([seed, 271])
    t0 = time.perf_counter()
    for name in names:
        ep = run_episode(proc, maps[name], n_agents, policy, channels, radius, seed, rng=rng)
        rows.append({"map": name, **ep["metrics"], "soc_ratio": ep["metrics"]["SoC"] / ep["lower_bound"],
                     "steps": ep["steps"]})
    out = {k: float(np.mean([r[k] for r in rows])) for k in ("CSR", "ISR", "SoC", "makespan", "soc_ratio")}
    out.update(maps=len(rows), wall_s=time.perf_counter() - t0, per_map=rows)
    if isinstance(policy, CQPolicy):
        out["matched_share"] = policy.matched / max(1, policy.acted)
    return out


# ---------------------------------------------------------------- the command


def table(result: dict) -> list[str]:
    """The measured rows beside the published ones, per agent count."""
    pub = result["published"]
    lines = [f"POGEMA {result['pogema_version']} (pogema_v0, on_target=nothing, collision_system=soft, 128 steps, "
             f"obs_radius 5, seed 0) on the benchmark's validation mazes; published: raw_data_MAPF/02-mazes "
             f"(128 maps each)",
             f"{'agents':>6} {'who':34} {'maps':>5} {'CSR':>6} {'ISR':>6} {'SoC':>7} {'makespan':>9} {'SoC/LB':>7} {'wall s':>7}"]
    for n in result["agents"]:
        for key in result["policies"]:
            s = result["measured"][str(n)][key]
            lines.append(f"{n:>6} {'deepcq: ' + POLICY_NAMES[key]:34} {s['maps']:>5} {s['CSR']:>6.3f} {s['ISR']:>6.3f} "
                         f"{s['SoC']:>7.1f} {s['makespan']:>9.1f} {s['soc_ratio']:>7.3f} {s['wall_s']:>7.1f}")
        for alg in sorted(pub):
            s = pub[alg].get(str(n))
            if s:
                lines.append(f"{n:>6} {'published: ' + alg:34} {s['maps']:>5} {s['CSR']:>6.3f} {s['ISR']:>6.3f} "
                             f"{s['SoC']:>7.1f} {s['makespan']:>9.1f} {'-':>7} {'-':>7}")
    return lines


def _agents(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = None
    if n not in BENCHMARK_AGENTS:
        raise argparse.ArgumentTypeError(
            f"--agents must be one of the benchmark's counts {', '.join(map(str, BENCHMARK_AGENTS))}, got {text!r}")
    return n


def main(argv=None) -> int:
    from deepcq.neural import transfer

    ap = transfer._Parser(
        prog="python -m deepcq.neural.pogema_bridge",
        description="Run the project's prelearned Q_k (and, with --cq, the frozen CQ phase) inside POGEMA's own "
                    "environment on the POGEMA benchmark's 128 validation mazes (MAPF 02-mazes: on_target=nothing, "
                    "soft collisions, 128 steps, obs radius 5, seed 0), one episode per map and agent count, and "
                    "print POGEMA's own metrics (CSR, ISR, SoC, makespan) beside the benchmark's published raw "
                    "results. POGEMA runs in its own interpreter (make pogema creates .venv-pogema). Prints the table; "
                    f"writes only the JSON that --json names (default {DEFAULT_JSON}; keys: measured[agents][policy] "
                    "with the means of CSR, ISR, SoC, makespan, soc_ratio, wall_s and per_map, published, env, "
                    "pogema_version, command, wall_s). One torch thread. Measured on one shared core, 128 maps: "
                    "the qk row 20 s at 8 agents, 40 s at 16, 73 s at 32 (2 min 17 s for 8 16 32); each CQ row "
                    "about 30 s, 65 s and 112 s.")
    ap.add_argument("--qk", default="outputs/transfer/main.pt",
                    help="Q_k checkpoint of python -m deepcq.neural.transfer --save [%(default)s]")
    ap.add_argument("--cq", default=None,
                    help="CQ phase of python -m deepcq.neural.transfer_cq --save (on the same Q_k): adds its rows [none]")
    ap.add_argument("--cq-epsilon", type=transfer._number("--cq-epsilon"), default=0.1,
                    help="exploration on matched steps of the 'eps' CQ row [%(default)s]")
    ap.add_argument("--policies", nargs="+", choices=POLICIES, default=None,
                    help="rows to run: qk (independent greedy Q_k), cq and cq_eps (need --cq) "
                         "[qk, and cq cq_eps with --cq]")
    ap.add_argument("--agents", type=_agents, nargs="+", default=[8, 16, 32],
                    help=f"agent counts, of {', '.join(map(str, BENCHMARK_AGENTS))} [%(default)s]")
    ap.add_argument("--maps", type=transfer._positive("--maps"), nargs="+", default=[128],
                    help="maps per agent count (the first N of the file), one value or one per --agents [%(default)s]")
    ap.add_argument("--maps-file", default=str(MAPS_FILE), help="the benchmark's maps.yaml [the stored copy]")
    ap.add_argument("--published", default=str(PUBLISHED_FILE),
                    help="published means (summarise_published of raw_data_MAPF/02-mazes) [the stored copy]")
    ap.add_argument("--published-from", default=None,
                    help="rebuild --published from this raw_data_MAPF/02-mazes folder first and exit")
    ap.add_argument("--pogema-python", default=None,
                    help="interpreter with pogema 1.4.0 [$DEEPCQ_POGEMA_PYTHON, else .venv-pogema/bin/python]")
    ap.add_argument("--json", default=DEFAULT_JSON, help="the JSON written [%(default)s]")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    try:
        if args.published_from:
            from deepcq import io as dio

            dio.write_text(args.published, json.dumps(summarise_published(args.published_from), indent=1) + "\n")
            print(f"wrote {args.published}")
            return 0
        if len(args.maps) not in (1, len(args.agents)):
            raise _err(f"--maps takes one count or one per --agents ({len(args.agents)}), got {len(args.maps)}")
        n_maps = args.maps * len(args.agents) if len(args.maps) == 1 else args.maps
        maps = load_maps(args.maps_file)
        if max(n_maps) > len(maps):
            raise _err(f"--maps {max(n_maps)} exceeds the {len(maps)} maps of {args.maps_file}")
        if not 0.0 <= args.cq_epsilon <= 1.0:
            raise _err(f"--cq-epsilon must be a number in [0, 1], got {args.cq_epsilon}")
        chosen = args.policies or (["qk", "cq", "cq_eps"] if args.cq else ["qk"])
        if not args.cq and set(chosen) & {"cq", "cq_eps"}:
            raise _err("--policies cq and cq_eps need --cq (a phase saved by python -m deepcq.neural.transfer_cq --save)")
        python = find_python(args.pogema_python)  # before the loading: a missing POGEMA is said first
        from deepcq.neural import transfer_cq

        try:
            qk = transfer_cq.load_qk(args.qk)
            cq = transfer_cq.load_cq(args.cq, qk) if args.cq else None
        except ValueError as exc:
            raise _err(str(exc).removeprefix("transfer_cq: ")) from None
        published = load_published(args.published)
        make = {"qk": lambda: QkPolicy(qk), "cq": lambda: CQPolicy(cq), "cq_eps": lambda: CQPolicy(cq, args.cq_epsilon)}
        policies = {key: make[key]() for key in POLICIES if key in chosen}
        t0 = time.perf_counter()
        measured = {}
        with PogemaProcess(python) as proc:
            version = proc.request({"cmd": "reset", "config": dict(BENCHMARK_ENV, map=next(iter(maps.values())),
                                                                   num_agents=2)})["pogema_version"]
            for n, m in zip(args.agents, n_maps):
                measured[str(n)] = {}
                for key, pol in policies.items():
                    if isinstance(pol, CQPolicy):
                        pol.matched = pol.acted = 0
                    measured[str(n)][key] = evaluate(proc, pol, maps, n, m, qk.config.channels, qk.config.radius,
                                                     BENCHMARK_ENV["seed"])
                    s = measured[str(n)][key]
                    print(f"  {n} agents, {key}: CSR {s['CSR']:.3f} ISR {s['ISR']:.3f} ({s['maps']} maps, "
                          f"{s['wall_s']:.0f} s)", flush=True)
        result = {"pogema_version": version, "env": BENCHMARK_ENV, "agents": args.agents, "maps": n_maps,
                  "policies": list(policies), "qk": args.qk, "cq": args.cq, "cq_epsilon": args.cq_epsilon,
                  "measured": measured, "published": published, "torch_threads": 1,
                  "wall_s": time.perf_counter() - t0,
                  "command": " ".join(["python -m deepcq.neural.pogema_bridge", *(sys.argv[1:] if argv is None else argv)])}
    except BridgeError as exc:
        ap.exit(2, f"{ap.prog}: error: {exc}\n")
    from deepcq import io as dio

    print("\n".join(table(result)))
    print(f"\nwall time {result['wall_s']:.0f} s")
    dio.write_text(args.json, json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
