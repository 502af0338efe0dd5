"""Write ``envs.md``: every game drawn and measured by the code itself, so the page cannot go stale.

Run ``make docs`` (``python -m deepcq.envs.docs docs=docs``: the committed ``docs/envs.md``) after changing
a layout or the dynamics; ``python -m deepcq.envs.docs`` alone writes ``outputs/envs/docs/envs.md``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from deepcq.envs import maze_v0, pursuit_v0
from deepcq.envs.game import PURSUIT_PATTERNS, THESIS_PURSUIT_IDS
from deepcq.envs.layout import BUILTIN_LAYOUTS, MAX_LAYOUT_BYTES, MAX_LAYOUT_CELLS
from deepcq.envs.solve import min_joint_steps, single_agent_steps

COMMAND = "python -m deepcq.envs.docs"

RULES = """\
## Rules (docs/behaviour.md 1-3)

- Actions `0 left, 1 down, 2 right, 3 up`; no "stay": an agent waits by bumping into a wall.
  Positions are `(row, col)`, row 0 at the top.
- Local state: mazes, the index of the agent's free cell (row-major over free cells); pursuit, the
  offset to the target `(ty - y + n - 1) * (2n - 1) + (tx - x + n - 1)` (169 states on 7 x 7).
  The joint state is the tuple of all agents' local states.
- Rewards: move `-1`, wall bump `-1` (the agent stays), collision `-10`, goal `0`.
- All agents move at once. Two or more movers into the same cell, or two movers swapping cells, all
  stay and get `-10`. A mover into the cell of an agent that stays (bumped, blocked or finished) stays
  and gets `-10`, and so does the stationary agent if still playing; chains resolve until stable.
  Agents entering their common goal never collide with each other or with those already there.
- An agent on its goal has finished: it stays there and blocks agents whose goal is elsewhere. The
  arriving move gets `-1` unless it ends the episode; when every agent is on its goal, every agent
  that acted in that step gets `0` and the episode ends. Episodes are truncated after `max_steps`
  (default 10,000) joint steps.
- Pursuit: 7 x 7 open field, a stationary target `T` that occupies its cell (stepping onto it is a
  collision, `-10`, and the agent stays). Agents are never frozen. After movement, every agent next
  to `T` (Manhattan distance 1) is touching and gets `0` for the step whatever its penalty; when all
  touch at once the episode ends. Single-agent version: one agent and `T` at random distinct cells
  each episode, ending when the agent touches `T`.

Deviations from the thesis author's original code (deliberate, docs/behaviour.md):

- finished agents take no more actions and get no more rewards (the original kept stepping them with 0);
- a rotation of three or more agents, each moving into the cell the next vacates, moves (the original
  never terminates there);
- the stationary agent that is run into also gets `-10` in three-agent mazes and pursuit (the original
  did so only in two-agent mazes);
- the expected reward `ER` of prelearning averages the rewards actually seen (the original divided by
  20 even for pairs seen fewer than 20 times).

Drawings: `#` blocked, `.` free, digits the agents' starts, `G` a goal shared by all agents, `g` an
individual goal, `T` the pursuit target. Thin-wall mazes are drawn in the thin-wall notation (a cell
at every odd position, `|` and `-` walls, `+` corners). Goals under an agent's start are listed below
the drawing.
"""

LAYOUT_FILES = f"""\
## Layout files

`layout=` takes a built-in name, a file path or a drawing as a string (`deepcq/envs/layout.py`):

- comment lines start with `;`; directives `@name NAME` and `@goal AGENT ROW,COL` (agents 1-based,
  `(row, col)` of the cell grid) come before the drawing; blank and comment lines may come before and
  after it, never inside it;
- cell grids: `.` free, `#` blocked, digits `1`-`9` the agents' starts, `G` a goal shared by all;
  thin-wall drawings (recognised by a `+`): a cell at every odd row and column, `|` and `-` walls
  between cells, `+` corners, a border closed by `+`, `|` and `-`;
- at most {MAX_LAYOUT_CELLS:,} grid cells (2000 x 2000, blocked cells included) and a file of at most
  {MAX_LAYOUT_BYTES // 2**20} MiB; parsing and building such a maze takes a few seconds;
- refused, each in one line naming the file (and the line and column where there is one): any
  malformed drawing, a path that is a directory, missing or not UTF-8 text, and a maze in which some
  agent cannot reach its goal even alone (it would train with every episode cut off at `max_steps`).
"""


#: docs/envs.md's SuperSuit recipe, run as written by tests/test_ecosystem.py: ``vec`` is the vector env
SUPERSUIT_RECIPE = """\
import supersuit as ss
from pettingzoo.utils.wrappers import BlackDeathParallelV4

from deepcq.envs import maze_v0

env = maze_v0.parallel_env("isr", obs_type="one_hot", max_cycles=200)  # Box observations
env = BlackDeathParallelV4(env)  # finished agents stay, with zero observation and reward, until all are done
vec = ss.pettingzoo_env_to_vec_env_v1(env)  # one entry per agent
vec = ss.concat_vec_envs_v1(vec, 8, num_cpus=0, base_class="gymnasium")  # 8 copies: 16 entries
obs, infos = vec.reset(seed=0)  # obs: [16, 43] float32; vec.step(actions) takes 16 actions
"""

ECOSYSTEM = f"""\
## PettingZoo, SuperSuit and TorchRL

- The game modules are laid out as PettingZoo's own: `maze_v0.parallel_env(...)` (the `ParallelEnv`),
  `maze_v0.env(...)` (AEC: `parallel_to_aec` under `OrderEnforcingWrapper`; the agents act in turn, one
  joint step per cycle) and `maze_v0.raw_env(...)` (without the wrapper); the same for `pursuit_v0`.
- `max_cycles=N` is PettingZoo's name for `max_steps=N` (joint steps before truncation); both given with
  different values is refused in one line.
- By name: importing `deepcq.envs` registers `deepcq/Maze-v0` and `deepcq/Pursuit-v0` in both of
  PettingZoo's registries (`pettingzoo.make`, modelled on Gymnasium's; it has no plugin hook, so the
  import comes first): `pettingzoo.make("aec", "deepcq/Maze-v0", layout="isr", max_cycles=200)`,
  `pettingzoo.make("parallel", "deepcq/Pursuit-v0", pattern=4)`; the keywords are the modules'.
- `render_mode`: `"human"` prints the `ansi` board to stdout after every reset and step (and on
  `render()`, which returns None), `"ansi"` returns it as text, `"rgb_array"` as an image.
- `obs_type`: `"index"` (default) gives each agent's local state as an integer (`Discrete(S)`);
  `"one_hot"` as its one-hot vector (`Box(0, 1, (S,), float32)`), which black-death wrappers and
  SuperSuit's vector envs need.
- PettingZoo's `api_test`, `parallel_api_test`, `seed_test`, `parallel_seed_test`, `render_test` and
  `max_cycles_test` pass on the twelve thesis games (`tests/test_ecosystem.py`).

### Vectorising with SuperSuit

Maze agents finish at different times and leave `env.agents`, which SuperSuit's
`pettingzoo_env_to_vec_env_v1` refuses; a black-death wrapper keeps them, with zero observations
(`Box` ones: `obs_type="one_hot"`) and rewards, until the episode is over. Pursuit agents never leave
early, but the same recipe serves them:

```python
{SUPERSUIT_RECIPE}```

Use PettingZoo's `BlackDeathParallelV4` (`pettingzoo.utils.wrappers`), not SuperSuit's `black_death_v3`:
SuperSuit 3.11's takes an episode as over only when every agent is terminated *and* truncated, so it
never reports the end and steps the finished env, which refuses (`step() called on a finished episode`).

### TorchRL

`deepcq.envs.torchrl_env.make(game, batch_size=B)` is a native batched TorchRL env (keys and speed in
`docs/torchrl_env.md`). It has one reward key, each agent's `("agents", "reward")`, so the tutorials'
spelling works; `make(..., team_reward=True)` makes the team's `"reward"` (the agents' rewards summed)
the one key instead. `env.done_key` and `env.terminated_key` name the flags at the reward's level
(`TransformedEnv`'s `done_key` is TorchRL's own, which refuses every env with `terminated` and
`truncated` flags beside `done`, so read it from the base env):

```python
base = make("isr", batch_size=32)
env = TransformedEnv(base, RewardSum(in_keys=[base.reward_key], out_keys=[("agents", "episode_reward")]))
loss.set_keys(reward=env.reward_key, action=env.action_key, done=base.done_key, terminated=base.terminated_key)
```

Actions are integer indices `[B, n]`; float and bool actions are refused in one line (a cast would take
1.7 as move 1), and `make(..., categorical_actions=False)` takes one-hot actions `[B, n, 4]` instead.
`tests/test_ecosystem.py -k tutorial` trains a `DQNLoss` so on a collector's batches.
"""


def _section(env, title: str, extra: str = "") -> str:
    env.reset(seed=0)
    g = env.game
    goals = ", ".join(f"agent {i + 1} -> {tuple(int(v) for v in g.cell_rc[c])}" for i, c in enumerate(g.goals) if c >= 0)
    starts = ", ".join(f"agent {i + 1} {tuple(int(v) for v in g.cell_rc[c])}" for i, c in enumerate(g.starts))
    lines = [f"### {title}", "", "```", env.render_text(), "```", "",
             f"- cells: {g.n_cells}; agents: {g.n_agents}; local states per agent: {g.n_states}",
             f"- starts: {starts}"]
    if goals:
        lines.append(f"- goals: {goals}")
    else:
        lines.append(f"- target: {tuple(int(v) for v in g.cell_rc[g.target])}")
    lines += [f"- minimum joint steps: {min_joint_steps(g)}",
              f"- single-agent shortest paths: {'/'.join(map(str, single_agent_steps(g)))}"]
    if extra:
        lines.append(f"- {extra}")
    return "\n".join(lines) + "\n"


def build() -> str:
    thesis = {pid: num for num, pid in THESIS_PURSUIT_IDS.items()}
    parts = [
        "# Environments",
        "",
        f"Generated by `{COMMAND} docs=docs` (`make docs`) from the code (drawings are the environments' `ansi` render at reset,",
        "numbers from `deepcq.envs.solve`); do not edit by hand.",
        "",
        "Environments: `deepcq.envs.maze_v0.parallel_env(layout)` and `deepcq.envs.pursuit_v0.parallel_env(pattern)`",
        "(PettingZoo `ParallelEnv`; `env()` for AEC; registered as `deepcq/Maze-v0` and `deepcq/Pursuit-v0`),",
        "`deepcq.envs.single_agent_env(env, k)` (Gymnasium) for agent `k` alone, and",
        "`deepcq.envs.torchrl_env.make(game, batch_size)` (TorchRL, batched).",
        "",
        RULES,
        LAYOUT_FILES,
        ECOSYSTEM,
        "## Mazes",
        "",
    ]
    for name in BUILTIN_LAYOUTS:
        parts.append(_section(maze_v0.parallel_env(name), name))
    parts += [
        "## Pursuit patterns",
        "",
        "The thesis's pursuit patterns 1-7 are ids 0, 4, 7, 1, 8, 2, 6: "
        + ", ".join(f"pattern {num} = id {pid}" for num, pid in sorted(THESIS_PURSUIT_IDS.items()))
        + ". `pattern=None` places the agents and the target at random distinct cells each episode.",
        "",
    ]
    for pid in PURSUIT_PATTERNS:
        extra = f"thesis pattern {thesis[pid]}" if pid in thesis else "not one of the thesis's patterns"
        parts.append(_section(pursuit_v0.parallel_env(pid), f"pursuit id {pid}", extra))
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog=COMMAND, description=__doc__.splitlines()[0], epilog=(
        "writes: the page only (a few seconds: every game built and solved once). Pages go under "
        "outputs/<study>/docs/ unless docs=DIR is given; docs=docs rewrites the committed docs/envs.md."))
    ap.add_argument("page", nargs="?", default="docs=outputs/envs/docs",
                    help="the page's path, or docs=DIR for DIR/envs.md (default: outputs/envs/docs/envs.md)")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    out = Path(args.page[len("docs="):]) / "envs.md" if args.page.startswith("docs=") else Path(args.page)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(build())
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
