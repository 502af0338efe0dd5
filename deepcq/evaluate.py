"""Roll out learned policies greedily and show them: python -m deepcq.evaluate RUN_DIR [--trial I]

Each agent acts greedily on an augmented table when its pair with another agent's current state
is augmented (the first such match, for a deterministic rollout), else greedily on ``Q_k``; the
printout marks which agents used an augmented table at each step.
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


@dataclasses.dataclass
class Rollout:
    """A greedy episode: positions ``[steps + 1, n]``, actions and augmented-table use ``[steps, n]``."""

    positions: np.ndarray
    actions: np.ndarray
    used_aug: np.ndarray
    matched: np.ndarray  # [steps, n] s_l acted on, -1 where Q_k acted
    done: bool
    frames: list[str]

    @property
    def steps(self) -> int:
        return len(self.actions)


def greedy_action(q: np.ndarray, k: int, s: np.ndarray, aug_index: dict, aug_q: np.ndarray) -> tuple[int, int]:
    """Agent ``k``'s greedy action and the matched ``s_l`` (-1 if it acted on ``Q_k``)."""
    for l in range(len(s)):
        if l != k and (k, int(s[k]), int(s[l])) in aug_index:
            return int(np.argmax(aug_q[aug_index[(k, int(s[k]), int(s[l]))]])), int(s[l])
    return int(np.argmax(q[k, s[k]])), -1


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
    positions, actions, used, matched, frames = [env.positions().copy()], [], [], [], [env.render()]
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
            m = [-1] * n
        else:
            act, m = zip(*(greedy_action(q, k, s, aug_index, aug_q) for k in range(n)))
        live = set(env.agents)
        _, _, term, trunc, _ = env.step({name: act[k] for k, name in enumerate(env.possible_agents) if name in live})
        actions.append(act)
        matched.append(m)
        used.append([mm >= 0 for mm in m])
        positions.append(env.positions().copy())
        frames.append(env.render())
        done = not env.agents and all(term.values()) and not any(trunc.values())
    return Rollout(np.array(positions), np.array(actions), np.array(used, dtype=bool), np.array(matched), bool(done),
                   frames)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m deepcq.evaluate", description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--trial", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=200)
    ap.add_argument("--quiet", action="store_true", help="only print the number of steps")
    ap.add_argument("--gif", type=Path, help="write the rollout as an animated GIF")
    ap.add_argument("--mp4", type=Path, help="write the rollout as an MP4 (needs ffmpeg)")
    ap.add_argument("--fps", type=int, default=3, help="frames per second of --gif / --mp4")
    args = ap.parse_args(argv)
    from deepcq import rundir
    from deepcq.run import ConfigError, DamagedFile, check_config, load_tables, trial_path

    config_path = args.run_dir / "config.yaml"
    if not config_path.exists():
        print(f"error: {args.run_dir} is not a run directory (no config.yaml)", file=sys.stderr)
        return 2
    cfg = yaml.safe_load(config_path.read_text())
    if cfg["backend"]["name"] != "tabular":
        print(f"error: evaluate rolls out tabular runs; {args.run_dir} is a {cfg['backend']['name']} run", file=sys.stderr)
        return 2
    if not trial_path(args.run_dir, args.trial).exists():
        print(f"error: trial {args.trial} not found in {args.run_dir}/trials", file=sys.stderr)
        return 2
    try:
        game, method, _ = check_config(cfg)
        rundir.check_game_stamp(args.run_dir, game, what="evaluate")
        tables = load_tables(args.run_dir, args.trial)
    except (ConfigError, DamagedFile) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    roll = greedy_rollout(game, tables, make_env(cfg, game), max_steps=args.max_steps)
    if not args.quiet:
        print(f"{method.name} on {game.name}, trial {args.trial}: greedy rollout\n")
        print(roll.frames[0])
        for t in range(roll.steps):
            moves = []
            for k in range(game.n_agents):
                tag = f"Q_aug(s_l={roll.matched[t, k]})" if roll.used_aug[t, k] else "Q_k"
                moves.append(f"agent_{k + 1} {ACTIONS[roll.actions[t, k]]} [{tag}]")
            print(f"step {t + 1}: " + ", ".join(moves))
            print(roll.frames[t + 1])
    status = "finished" if roll.done else "did not finish"
    print(f"steps: {roll.steps} ({status}); augmented tables used in {int(roll.used_aug.any(axis=1).sum())} steps")
    for path in filter(None, (args.gif, args.mp4)):
        from deepcq.animate import save_rollout

        try:
            frames = save_rollout(path, game, roll, f"{method.name} on {game.name}, trial {args.trial}", fps=args.fps)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {path} ({frames} frames)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
