"""The project's games as a BenchMARL task, over the native TorchRL environment (docs/torchrl_env.md).

BenchMARL 1.5 pins ``torchrl < 0.12``, so it lives in an environment of its own (docs/deep_baselines_methods.md's
"BenchMARL" recipe: ``make benchmarl``).  The task names are the twelve thesis games; the config takes
``max_steps`` (episode cap, default the game's) and ``game`` (any name :func:`deepcq.envs.torchrl_env.make`
takes, e.g. ``generated``, overriding the task's).  Rewards are the game's per agent; a finished agent
keeps its cell and gets 0 (docs/behaviour.md 2), and the episode is done when every agent is.

    from benchmarl.algorithms import IqlConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from deepcq.benchmarl_task import GridTask

    Experiment(task=GridTask.TUNNEL_TO_GOAL.get_task({"max_steps": 100}), algorithm_config=IqlConfig.get_from_yaml(),
               model_config=MlpConfig.get_from_yaml(), seed=0, config=ExperimentConfig.get_from_yaml()).run()
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: the task names (GridTask's members), the thesis games
TASKS = ("tunnel_to_goal", "isr", "cit", "cmu", "tunnel_to_goal3", *(f"pursuit{i}" for i in range(1, 8)))
ALGORITHMS = ("iql", "qmix", "vdn")


def parser() -> argparse.ArgumentParser:
    """The command line of :func:`main`; it needs no BenchMARL, so ``--help`` answers without it."""
    ap = argparse.ArgumentParser(
        prog="python -m deepcq.benchmarl_task",
        description="one short BenchMARL experiment on a thesis game, with BenchMARL's default settings except the "
                    "frame budget, 1,000 frames per collection from 10 copies, no evaluation and CSV logs under --out",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog="writes: BenchMARL's CSV logs and its experiment folder under --out. takes: about 2-4 minutes with "
               "the defaults (12,000 frames on TunnelToGoal ran in 142-230 s on 2 shared cores, docs/performance.md). Needs "
               "BenchMARL, in its own environment (make benchmarl)")
    ap.add_argument("--algorithm", choices=ALGORITHMS, default="iql", help="BenchMARL's algorithm")
    ap.add_argument("--task", choices=TASKS, default="tunnel_to_goal", help="a thesis game")
    ap.add_argument("--frames", type=int, default=12_000, help="the frame budget (at least 1,000: one collection)")
    ap.add_argument("--max-steps", type=int, default=100, help="episode cap")
    ap.add_argument("--seed", type=int, default=0, help="the experiment's seed")
    ap.add_argument("--out", type=Path, default=Path("outputs/benchmarl"), help="where BenchMARL's logs go")
    return ap


if __name__ == "__main__":  # --help (and a bad argument) answer before BenchMARL is imported
    parser().parse_args()

try:
    from benchmarl.environments.common import Task, TaskClass
    from torchrl.data import Composite
except ImportError as exc:
    if __name__ == "__main__":
        sys.exit(f"error: {exc}; BenchMARL has an environment of its own: make benchmarl ARGS=\"...\"")
    raise

from deepcq.envs import torchrl_env  # noqa: E402


class GridTaskClass(TaskClass):
    """A thesis game (the task's name) or ``config["game"]`` as B copies in one native environment."""

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        game = self.config.get("game", self.name.lower())
        max_steps = self.config.get("max_steps")
        return lambda: torchrl_env.make(game, batch_size=num_envs, max_steps=max_steps, device=device, seed=seed)

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def max_steps(self, env) -> int:
        return int(env.max_steps)

    def has_render(self, env) -> bool:
        return False

    def group_map(self, env) -> dict:
        return {torchrl_env.GROUP: [f"agent_{i}" for i in range(env.n_agents)]}

    def observation_spec(self, env) -> Composite:
        """Only the one-hot local state (BenchMARL feeds every entry of the group to the model), without
        the copies' batch dimension, as BenchMARL's own vectorised (VMAS) task gives it."""
        spec = env.full_observation_spec_unbatched[torchrl_env.GROUP]
        return Composite({torchrl_env.GROUP: Composite({"observation": spec["observation"].clone()},
                                                       shape=spec.shape)})

    def info_spec(self, env):
        return None

    def state_spec(self, env):
        return None

    def action_spec(self, env) -> Composite:
        return env.full_action_spec_unbatched.clone()

    def action_mask_spec(self, env):
        return None

    def get_reward_sum_transform(self, env):
        """Each agent's episode return (``agents.episode_reward``), as BenchMARL logs it; the team reward
        the environment also gives (the agents' sum) is not summed a second time."""
        from torchrl.envs import RewardSum

        group = torchrl_env.GROUP
        return RewardSum(in_keys=[(group, "reward")], out_keys=[(group, "episode_reward")], reset_keys=["_reset"])

    @staticmethod
    def env_name() -> str:
        return "deepcq"


class GridTask(Task):
    """The twelve thesis games (config: ``max_steps``, ``game``)."""

    TUNNEL_TO_GOAL = None
    ISR = None
    CIT = None
    CMU = None
    TUNNEL_TO_GOAL3 = None
    PURSUIT1 = None
    PURSUIT2 = None
    PURSUIT3 = None
    PURSUIT4 = None
    PURSUIT5 = None
    PURSUIT6 = None
    PURSUIT7 = None

    @staticmethod
    def associated_class():
        return GridTaskClass


assert tuple(t.name.lower() for t in GridTask) == TASKS, "GridTask's members are the command line's TASKS"


def main(argv: list[str] | None = None) -> int:
    """``python -m deepcq.benchmarl_task [--algorithm iql|vdn|qmix] [--task NAME] [--frames N] [--max-steps N]``:
    one short BenchMARL experiment (:func:`parser`)."""
    import time

    from benchmarl.algorithms import IqlConfig, QmixConfig, VdnConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    algorithms = {"iql": IqlConfig, "vdn": VdnConfig, "qmix": QmixConfig}
    ap = parser()
    args = ap.parse_args(argv)
    if args.frames < 1000 or args.max_steps < 1:
        ap.error(f"--frames must be >= 1000 (one collection) and --max-steps >= 1, got {args.frames}, {args.max_steps}")
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames = args.frames
    cfg.off_policy_collected_frames_per_batch = cfg.on_policy_collected_frames_per_batch = 1000
    cfg.off_policy_n_envs_per_worker = cfg.on_policy_n_envs_per_worker = 10
    cfg.evaluation, cfg.render, cfg.checkpoint_interval = False, False, 0
    cfg.train_device = cfg.sampling_device = cfg.buffer_device = "cpu"
    cfg.loggers = ["csv"]
    args.out.mkdir(parents=True, exist_ok=True)
    cfg.save_folder = str(args.out)
    task = GridTask[args.task.upper()].get_task({"max_steps": args.max_steps})
    t0 = time.perf_counter()
    exp = Experiment(task=task, algorithm_config=algorithms[args.algorithm].get_from_yaml(),
                     model_config=MlpConfig.get_from_yaml(), seed=args.seed, config=cfg)
    exp.run()
    print(f"{args.algorithm} on {args.task}: {exp.total_frames:,} frames, {exp.n_iters_performed} iterations, "
          f"{time.perf_counter() - t0:.1f} s; logs in {exp.folder_name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
