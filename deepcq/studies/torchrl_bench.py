"""The native TorchRL env against ``PettingZooWrapper``: ``python -m deepcq.bench torchrl_env``.

``torchrl_env [--game NAME] [--batch-size B] [--steps N] [--wrapper-steps N] [--policy P] [--json PATH]``:
uniformly random actions stepped with ``env.step_and_maybe_reset`` (what TorchRL's rollouts and
collectors do, auto-reset included) on one core, in one process, for

* ``native``: :func:`deepcq.envs.torchrl_env.make` with ``batch_size`` copies;
* ``pettingzoo_wrapper``: ``PettingZooWrapper(GridParallelEnv(game), use_mask=True,
  done_on_any=False, categorical_actions=True)``, one copy (the flags it needs, docs/torchrl_env.md).

The actions come from one ``torch.randint`` call per step (``--policy randint``, the default: the
cost of a policy is not the env's) or from TorchRL's generic spec sampler ``env.rand_action``
(``--policy rand_action``).

``agent_steps`` counts the agents playing (``mask`` true) at each joint step, over all copies: the
agents that finished their episode and wait for the others are not counted.  A few untimed steps
come first (numba compile or cache load, torchrl's first calls).  JSON lines (``--json``): one
record per env with ``env, impl, policy, batch_size, joint_steps, agent_steps, seconds, agent_steps_per_s``.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import torch

from deepcq.pinning import pin_one_cpu

RECORD_KEYS = ("env", "impl", "policy", "batch_size", "joint_steps", "agent_steps", "seconds", "agent_steps_per_s")
TARGET_PER_S = 1_000_000  # native env, random actions, B = 256, one core
WARMUP_STEPS = 20
POLICIES = ("randint", "rand_action")


def random_policy(env, policy: str, seed: int):
    """``td -> td`` with uniformly random actions in every agent's ``action`` entry."""
    if policy == "rand_action":
        return env.rand_action
    (key,) = env.action_keys
    shape, gen = env.full_action_spec[key].shape, torch.Generator().manual_seed(seed)
    return lambda td: td.set(key, torch.randint(0, 4, shape, generator=gen))


def _timed_steps(env, act, mask_key, steps: int) -> tuple[int, float]:
    """Random-action steps with auto-reset; (agents playing over all steps, seconds)."""
    td = env.reset()
    for _ in range(WARMUP_STEPS):
        _, td = env.step_and_maybe_reset(act(td))
    played = torch.zeros((), dtype=torch.int64)
    t0 = time.perf_counter()
    for _ in range(steps):
        td = act(td)
        played += td.get(mask_key).sum()
        _, td = env.step_and_maybe_reset(td)
    return int(played), time.perf_counter() - t0


def record(env: str, impl: str, policy: str, batch_size: int, joint_steps: int, agent_steps: int,
           seconds: float) -> dict:
    return {"env": env, "impl": impl, "policy": policy, "batch_size": batch_size, "joint_steps": joint_steps,
            "agent_steps": agent_steps, "seconds": seconds, "agent_steps_per_s": agent_steps / seconds}


def measure(game_name: str, batch_size: int, steps: int, wrapper_steps: int, policy: str = "randint",
            seed: int = 0) -> list[dict]:
    """One record for the native env and one for the wrapper, measured back to back."""
    from torchrl.envs import PettingZooWrapper

    from deepcq.envs.grid_env import GridParallelEnv
    from deepcq.envs.torchrl_env import GROUP, game_by_name, make

    torch.manual_seed(seed)
    native = make(game_name, batch_size=batch_size, seed=seed)
    played, sec = _timed_steps(native, random_policy(native, policy, seed), (GROUP, "mask"), steps)
    out = [record(game_name, "native", policy, batch_size, steps * batch_size, played, sec)]
    with warnings.catch_warnings():  # torchrl names the PettingZoo version it was tested with
        warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
        wrapper = PettingZooWrapper(GridParallelEnv(game_by_name(game_name)), use_mask=True, done_on_any=False,
                                    categorical_actions=True, seed=seed)
    (group,) = wrapper.group_map
    played, sec = _timed_steps(wrapper, random_policy(wrapper, policy, seed), (group, "mask"), wrapper_steps)
    out.append(record(game_name, "pettingzoo_wrapper", policy, 1, wrapper_steps, played, sec))
    return out


def si(x: float) -> str:
    for unit, scale in (("M", 1e6), ("k", 1e3)):
        if x >= scale:
            return f"{x / scale:.2f}{unit}"
    return f"{x:.0f}"


def main(argv: list[str]) -> list[dict]:
    from deepcq.envs.torchrl_env import GAMES

    ap = argparse.ArgumentParser(
        prog="python -m deepcq.bench torchrl_env", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog="writes: the two records on stdout and, with --json PATH, as JSON lines (the committed ones: "
               "docs/bench_torchrl_env.jsonl). takes: about 15 seconds with the defaults (15 s measured on the busy 2-core build "
               "machine, most of it importing torch and torchrl)")
    ap.add_argument("--game", default="isr", choices=GAMES)
    ap.add_argument("--batch-size", type=int, default=256, help="copies of the game in the native env")
    ap.add_argument("--steps", type=int, default=2000, help="timed joint steps of the native env")
    ap.add_argument("--wrapper-steps", type=int, default=1000, help="timed joint steps of the wrapper")
    ap.add_argument("--policy", default="randint", choices=POLICIES, help="how random actions are drawn")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", metavar="PATH", help="write the two records as JSON lines")
    ap.add_argument("--cpu", type=int, default=None, help="the CPU to pin to (default: the last allowed one)")
    ap.add_argument("--no-pin", dest="pin", action="store_false", help="do not pin the process to one CPU")
    opts = ap.parse_args(argv)
    for name in ("batch_size", "steps", "wrapper_steps"):
        if getattr(opts, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be a positive integer, got {getattr(opts, name)}")
    try:
        cpu = pin_one_cpu(opts.cpu) if opts.pin else None
    except ValueError as e:
        ap.error(str(e))
    torch.set_num_threads(1)
    records = measure(opts.game, opts.batch_size, opts.steps, opts.wrapper_steps, opts.policy, opts.seed)
    for r in records:
        print(f"{r['impl']:<19} {r['env']:<15} {r['policy']:<12} B={r['batch_size']:<4} "
              f"{r['joint_steps']:>9,d} joint steps {r['seconds']:>7.3f} s "
              f"{si(r['agent_steps_per_s']):>8} agent-steps/s")
    native, wrapper = records
    print(f"native / PettingZooWrapper: {native['agent_steps_per_s'] / wrapper['agent_steps_per_s']:,.0f} x"
          + (f" (pinned to CPU {cpu})" if cpu is not None else ""))
    if opts.batch_size == 256:
        met = native["agent_steps_per_s"] >= TARGET_PER_S
        print(f"target >= {TARGET_PER_S:,} agent-steps/s (native, B=256, one core): {'met' if met else 'NOT met'}")
    if opts.json:
        with open(opts.json, "w") as f:
            for r in records:
                f.write(json.dumps(r) + "\n")
    return records


__all__ = ["POLICIES", "RECORD_KEYS", "main", "measure", "random_policy"]
