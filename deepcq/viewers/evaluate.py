"""Roll out learned policies greedily and show them: python -m deepcq.evaluate RUN_DIR [--trial I] [--episode E]

Tabular runs, and mlp runs of the CQ family (their networks' values at every state and open pair,
from the trial's checkpoint).

Each agent acts greedily on an augmented table when its pair with another agent's current state
is augmented (the first such match, for a deterministic rollout), else greedily on ``Q_k``; the
printout marks which agents used an augmented table at each step.  ``--episode E`` shows learning
episode ``E`` of the trial instead: the trial is replayed from its seed (same prelearning, same
random stream) up to that episode, which is traced step by step, and the replay is checked against
the trial's records.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import yaml

from deepcq.envs.game import Game
from deepcq.envs.grid_env import GridParallelEnv
from deepcq.envs.layout import ACTIONS, load_layout
from deepcq.methods import CQ_FAMILY


@dataclasses.dataclass
class Rollout:
    """A greedy episode: positions ``[steps + 1, n]``, actions and augmented-table use ``[steps, n]``."""

    positions: np.ndarray
    actions: np.ndarray
    used_aug: np.ndarray
    matched: np.ndarray  # [steps, n] s_l acted on, -1 where Q_k acted
    done: bool
    frames: list[str]
    partners: np.ndarray | None = None  # [steps, n] the agent whose state was s_l, -1 where Q_k acted
    explored: np.ndarray | None = None  # [steps, n] an exploratory action (learning episodes)
    finished: np.ndarray | None = None  # [steps, n] the agent had reached its goal before this step

    @property
    def steps(self) -> int:
        return len(self.actions)

    def how(self, t: int, k: int) -> str:
        """How agent ``k`` chose its action at step ``t`` (the printout's and the animation's caption)."""
        if self.finished is not None and self.finished[t, k]:
            return "finished"
        if self.used_aug[t, k]:
            whom = f"agent_{self.partners[t, k] + 1}, " if self.partners is not None else ""
            return f"Q_aug({whom}s_l={self.matched[t, k]})"
        if self.explored is not None and self.explored[t, k]:
            return "explored (matched)"
        return "Q_k"

    def move(self, t: int, k: int) -> str:
        """Agent ``k``'s action at step ``t`` and how it chose it, e.g. ``left [Q_k]``."""
        how = self.how(t, k)
        return "at its goal" if how == "finished" else f"{ACTIONS[self.actions[t, k]]} [{how}]"


def greedy_action(q: np.ndarray, k: int, s: np.ndarray, aug_index: dict, aug_q: np.ndarray) -> tuple[int, int, int]:
    """Agent ``k``'s greedy action, the matched ``s_l`` and whose state it is (-1, -1 if it acted on ``Q_k``)."""
    for l in range(len(s)):
        if l != k and (k, int(s[k]), int(s[l])) in aug_index:
            return int(np.argmax(aug_q[aug_index[(k, int(s[k]), int(s[l]))]])), int(s[l]), l
    return int(np.argmax(q[k, s[k]])), -1, -1


def make_env(cfg: dict, game: Game) -> GridParallelEnv:
    env = cfg["env"]
    notation = load_layout(env["layout"]).notation if env.get("kind") == "maze" else "cells"
    return GridParallelEnv(game, render_mode="ansi", notation=notation)


def greedy_rollout(game: Game, tables: dict, env: GridParallelEnv | None = None, max_steps: int | None = None,
                   seed: int = 0) -> Rollout:
    """One greedy episode of the learned tables (CQ family: ``q``, ``aug_pairs``, ``aug_q``; baselines: ``q``)."""
    env = env or GridParallelEnv(game, render_mode="ansi")
    q = tables["q"]
    pairs = tables.get("aug_pairs", np.zeros((0, 5), np.int64))
    aug_q = tables.get("aug_q", np.zeros((0, 4)))
    aug_index = {(int(a), int(sk), int(sl)): row for row, (a, sk, sl, *_) in enumerate(pairs)}
    n = game.n_agents
    joint = q.shape[1] != game.n_states or q.shape[0] != n  # JSQ / JSAQ tables
    env.reset(seed=seed)
    positions, actions, used, matched, partners, frames = [env.positions().copy()], [], [], [], [], [env.render()]
    limit = max_steps or game.max_steps
    done = False
    while env.agents and len(actions) < limit:
        s = env.local_states()
        if joint:
            from deepcq.tabular.kernels import joint_code

            codes = np.array([game.cell(rc) for rc in env.positions()], dtype=np.int64)
            j = int(joint_code(codes, game.n_cells))
            if q.shape[0] == 1 and n > 1:  # JSAQ: one joint action
                ja = int(np.argmax(q[0, j]))
                act = [(ja // 4**i) % 4 for i in range(n)]
            else:
                act = [int(np.argmax(q[k, j])) for k in range(n)]
            m = with_l = [-1] * n
        else:
            act, m, with_l = zip(*(greedy_action(q, k, s, aug_index, aug_q) for k in range(n)))
        live = set(env.agents)
        _, _, term, trunc, _ = env.step({name: act[k] for k, name in enumerate(env.possible_agents) if name in live})
        actions.append(act)
        matched.append(m)
        partners.append(with_l)
        used.append([mm >= 0 for mm in m])
        positions.append(env.positions().copy())
        frames.append(env.render())
        done = not env.agents and all(term.values()) and not any(trunc.values())
    return Rollout(np.array(positions), np.array(actions), np.array(used, dtype=bool), np.array(matched), bool(done),
                   frames, partners=np.array(partners))


def network_values(run_dir: Path, trial: int) -> dict:
    """An mlp CQ-family trial's networks as the greedy rollout reads tables: ``Q_k`` at every local
    state and ``Q_aug`` at every open pair, as the trial's checkpoint holds them (computed from its
    networks when it was saved)."""
    import torch

    from deepcq.runs.run import DamagedFile, trial_path

    path = trial_path(run_dir, trial).with_suffix(".pt")
    if not path.exists():
        return {}
    try:
        saved = torch.load(path, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable checkpoint is one line
        raise DamagedFile(f"{path} is damaged or missing ({type(exc).__name__})") from None
    return {k: saved[k].numpy() for k in ("q", "aug_pairs", "aug_q")}


class ReplayError(ValueError):
    """A learning episode cannot be shown (out of range, not a CQ-family run, or the replay disagrees)."""


def learning_episode(cfg: dict, run_dir: Path, trial: int, episode: int, env: GridParallelEnv) -> Rollout:
    """Learning episode ``episode`` of a tabular CQ-family trial, replayed from the trial's seed and
    checked against its records (every episode up to it: steps, returns, collisions, truncation)."""
    from deepcq import prelearning
    from deepcq.runs.run import check_config, load_records, make_params
    from deepcq.tabular.learner import CQLearner

    game, method, _ = check_config(cfg)
    if not method.prelearns:
        raise ReplayError(f"--episode replays CQ-family runs; {method.name} is a baseline (use the greedy rollout)")
    records = load_records(run_dir, trial)
    have = len(records["steps"])
    if not 0 <= episode < have:
        raise ReplayError(f"--episode {episode} is outside trial {trial}'s episodes 0..{have - 1}")
    params = make_params(cfg)
    if params.escape != "none":
        raise ReplayError(f"--episode does not replay escape={params.escape} runs (their probes are not traced)")
    seed = cfg["seed"] + trial
    pre_seed = seed if params.prelearn.per_trial else cfg["seed"]
    cache = Path(cfg["cache_dir"]) if cfg.get("cache_dir") else None
    pre = prelearning.cached_prelearn(game, params.prelearn, pre_seed, cache if cache and cache.is_dir() else None)
    learner = CQLearner(game, method, params, pre, seed)
    parts = [learner.train(episode)] if episode else []
    parts.append(learner.train(1, trace_episode=0))
    for field in ("steps", "truncated", "collisions", "returns"):
        got = np.concatenate([getattr(p, field) for p in parts])
        want = records[field][: episode + 1]
        if not np.array_equal(got, want):
            first = int(np.flatnonzero(np.any((got != want).reshape(len(got), -1), axis=1))[0])
            raise ReplayError(f"replaying trial {trial} of {run_dir} does not reproduce its records ({field} of "
                              f"episode {first}: {got[first]} against {want[first]}); was it made by another version?")
    tr = learner.trace
    n = game.n_agents
    cells, target = tr.cells[:, :n], tr.cells[:, n]
    frames = []
    for t in range(len(cells)):
        env.pos[:], env.target = cells[t], int(target[t])
        frames.append(env.render())
    acted = tr.info[:, :, 0]
    return Rollout(game.cell_rc[cells], np.maximum(acted, 0), tr.info[:, :, 2] >= 0, tr.info[:, :, 3],
                   not bool(records["truncated"][episode]), frames, partners=tr.info[:, :, 2],
                   explored=(acted >= 0) & (tr.info[:, :, 2] < 0) & (tr.info[:, :, 1] > 0), finished=acted < 0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m deepcq.evaluate", description=__doc__.splitlines()[0].split(":")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog="writes: the rollout on stdout, and only the files --gif / --mp4 name (a file the repository tracks, "
               "such as docs/figures/*.gif, only with --overwrite). takes: a second or two (a replayed --episode: "
               "the trial's learning up to it, seconds on the thesis's games)")
    ap.add_argument("run_dir", type=Path, help="a run directory (train.py's or a study's)")
    ap.add_argument("--trial", type=int, default=0, help="the trial whose tables (or episode) are shown")
    ap.add_argument("--episode", type=int, help="show this learning episode of the trial (replayed) instead of a "
                                                "greedy rollout of its final tables")
    ap.add_argument("--max-steps", type=int, default=200, help="cap of the greedy rollout")
    ap.add_argument("--quiet", action="store_true", help="only print the number of steps")
    ap.add_argument("--gif", type=Path, help="write the rollout as an animated GIF")
    ap.add_argument("--mp4", type=Path, help="write the rollout as an MP4 (needs ffmpeg)")
    ap.add_argument("--fps", type=int, default=3, help="frames per second of --gif / --mp4")
    ap.add_argument("--overwrite", action="store_true",
                    help="let --gif / --mp4 replace a file the repository tracks (e.g. the committed docs/figures/*.gif)")
    args = ap.parse_args(argv)
    from deepcq.io import refuse_tracked

    for path in filter(None, (args.gif, args.mp4)):
        if not args.overwrite and (why := refuse_tracked(path)):
            print(f"error: {why}", file=sys.stderr)
            return 2
    from deepcq.runs import rundir
    from deepcq.runs.run import ConfigError, DamagedFile, check_config, load_tables, trial_path

    config_path = args.run_dir / "config.yaml"
    if not config_path.exists():
        print(f"error: {args.run_dir} is not a run directory (no config.yaml)", file=sys.stderr)
        return 2
    cfg = yaml.safe_load(config_path.read_text())
    backend = cfg["backend"]["name"]
    if backend not in ("tabular", "mlp") or (backend == "mlp" and cfg["method"]["name"] not in CQ_FAMILY):
        print(f"error: evaluate rolls out tabular runs and mlp runs of the CQ family; {args.run_dir} is a "
              f"{backend} run of {cfg['method']['name']}", file=sys.stderr)
        return 2
    if backend == "mlp" and args.episode is not None:
        print("error: --episode replays tabular runs only (the mlp loop has no trace)", file=sys.stderr)
        return 2
    if not trial_path(args.run_dir, args.trial).exists():
        print(f"error: trial {args.trial} not found in {args.run_dir}/trials", file=sys.stderr)
        return 2
    try:
        game, method, _ = check_config(cfg)
        rundir.check_game_stamp(args.run_dir, game, what="evaluate")
        if args.episode is None:
            tables = load_tables(args.run_dir, args.trial) if backend == "tabular" else network_values(
                args.run_dir, args.trial)
            if "q" not in tables:
                raise ReplayError(f"trial {args.trial} of {args.run_dir} kept no learned values (the run's "
                                  f"save_tables is {cfg.get('save_tables', 'all')}); choose a trial that did")
            roll = greedy_rollout(game, tables, make_env(cfg, game), max_steps=args.max_steps)
        else:
            roll = learning_episode(cfg, args.run_dir, args.trial, args.episode, make_env(cfg, game))
    except (ConfigError, DamagedFile, ReplayError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    what = "greedy rollout" if args.episode is None else f"learning episode {args.episode}"
    title = f"{method.name} on {game.name}, trial {args.trial}" + ("" if args.episode is None else f", episode {args.episode}")
    if not args.quiet:
        print(f"{method.name} on {game.name}, trial {args.trial}: {what}\n")
        print(roll.frames[0])
        for t in range(roll.steps):
            moves = [f"agent_{k + 1} {roll.move(t, k)}" for k in range(game.n_agents)]
            print(f"step {t + 1}: " + ", ".join(moves))
            print(roll.frames[t + 1])
    status = "finished" if roll.done else "did not finish"
    print(f"steps: {roll.steps} ({status}); augmented tables used in {int(roll.used_aug.any(axis=1).sum())} steps")
    for path in filter(None, (args.gif, args.mp4)):
        from deepcq.viewers.animate import save_rollout

        try:
            frames = save_rollout(path, game, roll, title, fps=args.fps)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {path} ({frames} frames)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
