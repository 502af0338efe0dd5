"""A first mlp-vs-tabular comparison: final mean steps (last 100 episodes) per (game, method, backend).

    python -m deepcq.neural.compare_quick --games tunnel_to_goal isr --methods gpcq gpcqwu \
        --episodes 1000 --prelearn-episodes 1000 --seeds 1

One thread (torch.set_num_threads(1)); the multi-agent speed is agent-steps / wall seconds of the
multi-agent phase only.  The full protocol (50 trials, thesis budgets) is left to the runner.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from deepcq.envs.game import maze_game
from deepcq.methods import get_method
from deepcq.neural import MLPConfig, build_cq
from deepcq.params import Params
from deepcq.tabular.learner import prelearn, run_trial as tab_trial


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--games", nargs="+", default=["tunnel_to_goal", "isr"])
    ap.add_argument("--methods", nargs="+", default=["gpcq", "gpcqwu"])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--prelearn-episodes", type=int, default=1000, help="neural prelearning episodes")
    ap.add_argument("--seeds", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    params = Params(episodes=args.episodes)
    cfg = MLPConfig(prelearn_episodes=args.prelearn_episodes)
    print("| game | method | tabular steps | mlp steps | mlp truncated | mlp aug pairs (agent 1) | "
          "mlp prelearn s | mlp multi-agent agent-steps/s |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.games:
        game = maze_game(name)
        pre = prelearn(game, params.prelearn, 0)
        for m in args.methods:
            method = get_method(m)
            tab, mlp, trunc, aug, pre_s, speed = [], [], [], [], [], []
            for seed in range(args.seeds):
                tab.append(tab_trial(game, method, params, seed, pre=pre).steps[-100:])
                t0 = time.perf_counter()
                learner, _ = build_cq(game, method, params, seed, cfg, pre=pre)
                pre_s.append(time.perf_counter() - t0)
                r = learner.train(args.episodes)
                mlp.append(r.steps[-100:])
                trunc.append(r.truncated[-100:].mean())
                aug.append(r.augmented[-1, 0])
                speed.append(r.agent_steps / r.wall_s)
            print(f"| {name} | {m} | {np.mean(tab):.2f} | {np.mean(mlp):.2f} | {np.mean(trunc):.2f} | "
                  f"{np.mean(aug):.1f} | {np.mean(pre_s):.1f} | {np.mean(speed):.0f} |", flush=True)


if __name__ == "__main__":
    main()
