"""Maze layouts as text: the two notations of docs/behaviour.md section 7, parsed into a cell graph.

A layout file holds optional comment lines (starting with ``;``), directives (``@name NAME``,
``@goal AGENT ROW,COL``) and one drawing:

* cell grid: ``.`` free, ``#`` blocked, digit ``i`` = start of agent ``i`` (1-based);
* thin walls (detected by ``+`` in the drawing): a cell at every odd ``(row, col)``, ``|`` / ``-``
  between two cells are walls, ``+`` corners, ``G`` the shared goal of all agents.

Every problem is reported as one :class:`LayoutError` line ``SOURCE:LINE:COL: problem``.
"""

from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path

import numpy as np

ACTIONS = ("left", "down", "right", "up")
#: (drow, dcol) per action, in the order that breaks ties (docs/behaviour.md section 1).
MOVES = np.array([(0, -1), (1, 0), (0, 1), (-1, 0)], dtype=np.int64)

BUILTIN_LAYOUTS = ("tunnel_to_goal", "isr", "cit", "cmu", "tunnel_to_goal3")


class LayoutError(ValueError):
    """A malformed layout; the message is one line naming the source, line, column and problem."""


@dataclasses.dataclass(frozen=True)
class Layout:
    """A parsed maze: free cells, the moves between them, starts and goals (as ``(row, col)``)."""

    name: str
    free: np.ndarray  # bool [height, width]
    # blocked[r, c, a]: moving from (r, c) with action a hits a wall (edge, blocked cell or thin wall)
    blocked: np.ndarray
    starts: tuple[tuple[int, int], ...]
    goals: tuple[tuple[int, int], ...]
    notation: str  # "cells" or "thin"

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    @property
    def n_agents(self) -> int:
        return len(self.starts)

    @property
    def n_cells(self) -> int:
        return int(self.free.sum())


def _err(source: str, line: int, col: int, problem: str) -> LayoutError:
    return LayoutError(f"{source}:{line}:{col}: {problem}")


def _split(text: str, source: str):
    """Separate directives from the drawing; keep each drawing row's 1-based file line number."""
    name, goals, rows = None, {}, []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip("\r\n")
        stripped = line.strip()
        if not rows and (not stripped or stripped.startswith(";")):
            continue
        if stripped.startswith("@"):
            if rows:
                raise _err(source, lineno, 1, "directive after the drawing started")
            parts = stripped[1:].split()
            if parts[:1] == ["name"] and len(parts) == 2:
                name = parts[1]
            elif parts[:1] == ["goal"] and len(parts) == 3:
                try:
                    agent = int(parts[1])
                    r, c = (int(v) for v in parts[2].split(","))
                except ValueError:
                    raise _err(source, lineno, 1, f"bad goal directive {stripped!r}, expected '@goal AGENT ROW,COL'") from None
                if agent in goals:
                    raise _err(source, lineno, 1, f"second goal for agent {agent}")
                goals[agent] = ((r, c), lineno)
            else:
                raise _err(source, lineno, 1, f"unknown directive {stripped!r}, allowed: '@name NAME', '@goal AGENT ROW,COL'")
            continue
        if not stripped:
            if rows:
                rows.append((lineno, ""))
            continue
        rows.append((lineno, line))
    while rows and not rows[-1][1]:
        rows.pop()
    if not rows:
        raise _err(source, 1, 1, "no drawing found")
    for lineno, line in rows:
        if not line:
            raise _err(source, lineno, 1, "empty line inside the drawing")
    return name, goals, rows


def _parse_cells(rows, source):
    width = max(len(line) for _, line in rows)
    height = len(rows)
    free = np.zeros((height, width), dtype=bool)
    starts, shared_goal = {}, None
    for r, (lineno, line) in enumerate(rows):
        if len(line) != width:
            raise _err(source, lineno, len(line) + 1, f"row has {len(line)} characters, the first widest row has {width}")
        for c, ch in enumerate(line):
            if ch == "#":
                continue
            if ch == "." or ch == "G" or ch.isdigit():
                free[r, c] = True
                if ch.isdigit():
                    agent = int(ch)
                    if agent == 0:
                        raise _err(source, lineno, c + 1, "agent numbers start at 1, found '0'")
                    if agent in starts:
                        raise _err(source, lineno, c + 1, f"agent {agent} has two starts")
                    starts[agent] = ((r, c), lineno, c + 1)
                elif ch == "G":
                    shared_goal = (r, c)
            else:
                raise _err(source, lineno, c + 1, f"unknown character {ch!r}, allowed: '.', '#', 'G', digits 1-9")
    blocked = np.ones((height, width, 4), dtype=bool)
    for r in range(height):
        for c in range(width):
            if not free[r, c]:
                continue
            for a, (dr, dc) in enumerate(MOVES):
                rr, cc = r + dr, c + dc
                if 0 <= rr < height and 0 <= cc < width and free[rr, cc]:
                    blocked[r, c, a] = False
    return free, blocked, starts, shared_goal


def _parse_thin(rows, source):
    lines = [line for _, line in rows]
    height_d, width_d = len(lines), max(len(line) for line in lines)
    if height_d % 2 == 0 or width_d % 2 == 0:
        raise _err(source, rows[0][0], 1, f"thin-wall drawing must have odd height and width, got {height_d} x {width_d}")
    for lineno, line in rows:
        if len(line) != width_d:
            raise _err(source, lineno, len(line) + 1, f"row has {len(line)} characters, expected {width_d}")
    height, width = height_d // 2, width_d // 2
    free = np.ones((height, width), dtype=bool)
    blocked = np.zeros((height, width, 4), dtype=bool)
    starts, shared_goal = {}, None
    for R, (lineno, line) in enumerate(rows):
        for C, ch in enumerate(line):
            odd_r, odd_c = R % 2 == 1, C % 2 == 1
            on_border = R in (0, height_d - 1) or C in (0, width_d - 1)
            where = (lineno, C + 1)
            if odd_r and odd_c:  # a cell
                r, c = R // 2, C // 2
                if ch == "#":
                    free[r, c] = False
                elif ch == "G":
                    shared_goal = (r, c)
                elif ch.isdigit() and ch != "0":
                    if int(ch) in starts:
                        raise _err(source, *where, f"agent {ch} has two starts")
                    starts[int(ch)] = ((r, c), *where)
                elif ch != ".":
                    raise _err(source, *where, f"unknown character {ch!r} in a cell, allowed: '.', '#', 'G', digits 1-9")
            elif not odd_r and not odd_c:  # a corner
                if ch not in "+ ":
                    raise _err(source, *where, f"unknown character {ch!r} at a corner, allowed: '+'")
                if on_border and ch != "+":
                    raise _err(source, *where, "unclosed wall: border corner must be '+'")
            else:  # a wall slot between two cells
                wall_ch = "|" if odd_r else "-"
                if ch not in (wall_ch, " "):
                    if ch.isdigit() or ch in "G.":
                        raise _err(source, *where, f"{ch!r} sits on a wall position, not a cell")
                    raise _err(source, *where, f"unknown character {ch!r} in a wall slot, allowed: {wall_ch!r} or ' '")
                if on_border:
                    if ch != wall_ch:
                        raise _err(source, *where, f"unclosed wall: border needs {wall_ch!r}")
                    continue
                if ch == wall_ch:
                    if odd_r:  # vertical wall between (r, c) and (r, c + 1)
                        r, c = R // 2, C // 2 - 1
                        blocked[r, c, 2] = blocked[r, c + 1, 0] = True
                    else:  # horizontal wall between (r, c) and (r + 1, c)
                        r, c = R // 2 - 1, C // 2
                        blocked[r, c, 1] = blocked[r + 1, c, 3] = True
    for r in range(height):
        for c in range(width):
            for a, (dr, dc) in enumerate(MOVES):
                rr, cc = r + dr, c + dc
                if not (0 <= rr < height and 0 <= cc < width) or not free[rr, cc] or not free[r, c]:
                    blocked[r, c, a] = True
    return free, blocked, starts, shared_goal


def parse_layout(text: str, source: str = "<string>", name: str | None = None) -> Layout:
    """Parse a layout from text; ``source`` names it in error messages."""
    directive_name, goal_dirs, rows = _split(text, source)
    thin = any("+" in line for _, line in rows)
    free, blocked, starts, shared_goal = (_parse_thin if thin else _parse_cells)(rows, source)
    if not starts:
        raise _err(source, rows[0][0], 1, "no agent start (digits 1-9) in the drawing")
    n = max(starts)
    missing = [i for i in range(1, n + 1) if i not in starts]
    if missing:
        raise _err(source, rows[0][0], 1, f"agents must be numbered 1..{n}; missing {missing}")
    height, width = free.shape
    goals = []
    for agent in range(1, n + 1):
        if agent in goal_dirs:
            (r, c), lineno = goal_dirs[agent]
            if not (0 <= r < height and 0 <= c < width):
                raise _err(source, lineno, 1, f"goal of agent {agent} at ({r},{c}) is outside the {height} x {width} grid")
            if not free[r, c]:
                raise _err(source, lineno, 1, f"goal of agent {agent} at ({r},{c}) is on a wall")
            goals.append((r, c))
        elif shared_goal is not None:
            goals.append(shared_goal)
        else:
            raise _err(source, rows[0][0], 1, f"no goal for agent {agent}: add 'G' or '@goal {agent} ROW,COL'")
    for agent in sorted(goal_dirs):
        if agent > n:
            raise _err(source, goal_dirs[agent][1], 1, f"goal given for agent {agent}, but the drawing has {n} agents")
    start_cells = []
    for agent in range(1, n + 1):
        (r, c), lineno, col = starts[agent]
        if not free[r, c]:
            raise _err(source, lineno, col, f"start of agent {agent} is on a wall")
        if (r, c) == goals[agent - 1]:
            raise _err(source, lineno, col, f"agent {agent} starts on its own goal")
        start_cells.append((r, c))
    return Layout(
        name=name or directive_name or Path(source).stem,
        free=free,
        blocked=blocked,
        starts=tuple(start_cells),
        goals=tuple(goals),
        notation="thin" if thin else "cells",
    )


def load_layout(spec: str | Path) -> Layout:
    """A built-in layout by name, a path to a layout file, or a layout drawing given as a string."""
    spec_str = str(spec)
    if spec_str in BUILTIN_LAYOUTS:
        text = resources.files("deepcq.envs").joinpath("layouts", f"{spec_str}.txt").read_text()
        return parse_layout(text, source=f"{spec_str}.txt")
    if "\n" in spec_str:
        return parse_layout(spec_str, source="<string>")
    path = Path(spec_str)
    if not path.exists():
        raise LayoutError(
            f"{spec_str}: no such layout; built-in layouts are {', '.join(BUILTIN_LAYOUTS)}, or give a file path or a drawing"
        )
    return parse_layout(path.read_text(), source=str(path))
