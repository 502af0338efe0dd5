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
        f"Generated by `{COMMAND}` from the code (drawings are the environments' `ansi` render at reset,",
        "numbers from `deepcq.envs.solve`); do not edit by hand.",
        "",
        "Environments: `deepcq.envs.maze_v0.parallel_env(layout)` and `deepcq.envs.pursuit_v0.parallel_env(pattern)`",
        "(PettingZoo `ParallelEnv`, also registered as `deepcq/Maze-v0` and `deepcq/Pursuit-v0`), and",
        "`deepcq.envs.single_agent_env(env, k)` (Gymnasium) for agent `k` alone.",
        "",
        RULES,
        LAYOUT_FILES,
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
