"""Maze layouts as text: the two notations of docs/behaviour.md section 7, parsed into a cell graph.

A layout file holds optional comment lines (starting with ``;``), directives (``@name NAME``,
``@goal AGENT ROW,COL``) and one drawing, optionally followed by blank and comment lines:

* cell grid: ``.`` free, ``#`` blocked, digit ``i`` = start of agent ``i`` (1-based);
* thin walls (detected by ``+`` in the drawing): a cell at every odd ``(row, col)``, ``|`` / ``-``
  between two cells are walls, ``+`` corners, ``G`` the shared goal of all agents.

A drawing has no blank or comment line inside it; directives come before it.  The grid may hold
at most :data:`MAX_LAYOUT_CELLS` cells (2000 x 2000; blocked cells count) and a file at most
:data:`MAX_LAYOUT_BYTES`, so that parsing and building stay within seconds.  Parsing works on whole
arrays of characters, never cell by cell.

Every problem is reported as one :class:`LayoutError` line ``SOURCE:LINE:COL: problem``
(``SOURCE: problem`` for a file that cannot be read).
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
#: Largest grid (height x width, blocked cells included) a layout may have: 2000 x 2000.
MAX_LAYOUT_CELLS = 4_000_000
#: Largest layout file read: a 2000 x 2000 thin-wall drawing is 16 MB; the rest leaves room for comments.
MAX_LAYOUT_BYTES = 64 * 2**20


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
    source: str = ""  # where it was read from, for error messages ("" for layouts made in code)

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
    drawing_ended = None  # (line, what) of the first blank or comment line after drawing rows
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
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
                if agent < 1:
                    raise _err(source, lineno, 1, f"agent numbers start at 1, got '@goal {agent}'")
                if agent in goals:
                    raise _err(source, lineno, 1, f"second goal for agent {agent}")
                goals[agent] = ((r, c), lineno)
            else:
                raise _err(source, lineno, 1, f"unknown directive {stripped!r}, allowed: '@name NAME', '@goal AGENT ROW,COL'")
            continue
        if not stripped or stripped.startswith(";"):
            if rows and drawing_ended is None:
                drawing_ended = (lineno, "empty line" if not stripped else "comment line")
            continue
        if drawing_ended is not None:
            where, what = drawing_ended
            raise _err(source, where, 1, f"{what} inside the drawing (blank and comment lines go before or after it)")
        rows.append((lineno, line))
    if not rows:
        raise _err(source, 1, 1, "no drawing found")
    return name, goals, rows


def _check_size(source: str, line: int, height: int, width: int) -> None:
    if height * width > MAX_LAYOUT_CELLS:
        raise _err(source, line, 1, f"grid of {height} x {width} = {height * width:,} cells exceeds the limit of "
                                    f"{MAX_LAYOUT_CELLS:,} (MAX_LAYOUT_CELLS, 2000 x 2000)")


def _char_codes(lines: list[str], width: int) -> np.ndarray:
    """The drawing as ``uint32 [rows, width]`` code points (every line has ``width`` characters)."""
    data = "".join(lines).encode("utf-32-le", "surrogatepass")
    return np.frombuffer(data, dtype=np.uint32).reshape(len(lines), width)


def _is(codes: np.ndarray, chars: str) -> np.ndarray:
    """Where ``codes`` holds one of ``chars``."""
    mask = codes == ord(chars[0])
    for ch in chars[1:]:
        mask |= codes == ord(ch)
    return mask


def _first(mask: np.ndarray) -> int:
    """Flat index of the first True in reading order, or the size of ``mask`` when there is none."""
    flat = mask.reshape(-1)
    i = int(np.argmax(flat)) if flat.size else 0
    return i if flat.size and flat[i] else flat.size


def _second_starts(codes: np.ndarray, digits: np.ndarray) -> tuple[np.ndarray, int]:
    """Flat indices of all start digits and of the first digit seen before (its size when none)."""
    at = np.flatnonzero(digits.reshape(-1))
    _, first_seen = np.unique(codes.reshape(-1)[at], return_index=True)
    repeat = np.ones(len(at), dtype=bool)
    repeat[first_seen] = False
    return at, int(at[repeat][0]) if repeat.any() else codes.size


def blocked_by_cells(free: np.ndarray) -> np.ndarray:
    """``blocked[r, c, a]`` from blocked cells and the grid's edge alone: no move leaves the free cells."""
    height, width = free.shape
    padded = np.zeros((height + 2, width + 2), dtype=bool)
    padded[1:-1, 1:-1] = free
    blocked = np.empty((height, width, 4), dtype=bool)
    for a, (dr, dc) in enumerate(MOVES):
        blocked[:, :, a] = ~(free & padded[1 + dr : 1 + dr + height, 1 + dc : 1 + dc + width])
    return blocked


def _parse_cells(rows, source):
    lines = [line for _, line in rows]
    lengths = np.array([len(line) for line in lines])
    height, width = len(lines), int(lengths.max())
    _check_size(source, rows[0][0], height, width)
    ragged = np.flatnonzero(lengths != width)
    n_full = int(ragged[0]) if len(ragged) else height  # rows before the first short one are checked first
    codes = _char_codes(lines[:n_full], width)
    digits = (codes >= ord("1")) & (codes <= ord("9"))
    unknown = ~(digits | _is(codes, ".#G"))
    start_at, second_start = _second_starts(codes, digits)
    problem = min(_first(unknown), second_start)
    if problem < codes.size:
        r, c = divmod(problem, width)
        lineno, ch = rows[r][0], chr(codes[r, c])
        if ch == "0":
            raise _err(source, lineno, c + 1, "agent numbers start at 1, found '0'")
        if problem == second_start:
            raise _err(source, lineno, c + 1, f"agent {ch} has two starts")
        raise _err(source, lineno, c + 1, f"unknown character {ch!r}, allowed: '.', '#', 'G', digits 1-9")
    if n_full < height:
        lineno, line = rows[n_full]
        raise _err(source, lineno, len(line) + 1, f"row has {len(line)} characters, the first widest row has {width}")
    starts = {}
    for flat in start_at.tolist():
        r, c = divmod(flat, width)
        starts[int(codes[r, c]) - ord("0")] = ((r, c), rows[r][0], c + 1)
    goal_at = np.flatnonzero(codes.reshape(-1) == ord("G"))
    shared_goal = divmod(int(goal_at[-1]), width) if len(goal_at) else None  # the last 'G' counts
    free = codes != ord("#")
    return free, blocked_by_cells(free), starts, shared_goal


def _thin_problem(ch: str, odd_r: bool, odd_c: bool, on_border: bool) -> str:
    """What is wrong with ``ch`` at a drawing position of the thin-wall notation ("" if nothing)."""
    if odd_r and odd_c:  # a cell
        ok = ch in ".#G" or "1" <= ch <= "9"
        return "" if ok else f"unknown character {ch!r} in a cell, allowed: '.', '#', 'G', digits 1-9"
    if not odd_r and not odd_c:  # a corner
        if ch not in "+ ":
            return f"unknown character {ch!r} at a corner, allowed: '+'"
        return "unclosed wall: border corner must be '+'" if on_border and ch != "+" else ""
    wall_ch = "|" if odd_r else "-"  # a wall slot between two cells
    if ch not in (wall_ch, " "):
        if "0" <= ch <= "9" or ch in "G.":
            return f"{ch!r} sits on a wall position, not a cell"
        return f"unknown character {ch!r} in a wall slot, allowed: {wall_ch!r} or ' '"
    return f"unclosed wall: border needs {wall_ch!r}" if on_border and ch != wall_ch else ""


def _parse_thin(rows, source):
    lines = [line for _, line in rows]
    height_d, width_d = len(lines), max(len(line) for line in lines)
    if height_d % 2 == 0 or width_d % 2 == 0:
        raise _err(source, rows[0][0], 1, f"thin-wall drawing must have odd height and width, got {height_d} x {width_d}")
    height, width = height_d // 2, width_d // 2
    _check_size(source, rows[0][0], height, width)
    for lineno, line in rows:
        if len(line) != width_d:
            raise _err(source, lineno, len(line) + 1, f"row has {len(line)} characters, expected {width_d}")
    codes = _char_codes(lines, width_d)
    odd_r = (np.arange(height_d) % 2 == 1)[:, None]
    odd_c = (np.arange(width_d) % 2 == 1)[None, :]
    inner = np.zeros((height_d, width_d), dtype=bool)
    inner[1:-1, 1:-1] = True
    space_between = (codes == ord(" ")) & inner & ~(odd_r & odd_c)  # an open corner or wall slot
    digits = (codes >= ord("1")) & (codes <= ord("9")) & odd_r & odd_c
    allowed = np.where(odd_r & odd_c, digits | _is(codes, ".#G"),
                       np.where(~odd_r & ~odd_c, codes == ord("+"),
                                np.where(odd_r, codes == ord("|"), codes == ord("-"))))
    start_at, second_start = _second_starts(codes, digits)
    problem = min(_first(~(allowed | space_between)), second_start)
    if problem < codes.size:
        R, C = divmod(problem, width_d)
        ch = chr(codes[R, C])
        message = (f"agent {ch} has two starts" if problem == second_start
                   else _thin_problem(ch, bool(R % 2), bool(C % 2), not inner[R, C]))
        raise _err(source, rows[R][0], C + 1, message)
    cells = codes[1::2, 1::2]
    free = cells != ord("#")
    blocked = blocked_by_cells(free)
    vertical = codes[1::2, 2:-1:2] == ord("|")  # wall between (r, c) and (r, c + 1)
    blocked[:, :-1, 2] |= vertical
    blocked[:, 1:, 0] |= vertical
    horizontal = codes[2:-1:2, 1::2] == ord("-")  # wall between (r, c) and (r + 1, c)
    blocked[:-1, :, 1] |= horizontal
    blocked[1:, :, 3] |= horizontal
    starts = {}
    for flat in start_at.tolist():
        R, C = divmod(flat, width_d)
        starts[int(codes[R, C]) - ord("0")] = ((R // 2, C // 2), rows[R][0], C + 1)
    goal_at = np.flatnonzero(cells.reshape(-1) == ord("G"))
    shared_goal = divmod(int(goal_at[-1]), width) if len(goal_at) else None  # the last 'G' counts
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
        source=source,
    )


def load_layout(spec: str | Path) -> Layout:
    """A built-in layout by name, a path to a layout file, or a layout drawing given as a string."""
    spec_str = str(spec)
    if spec_str in BUILTIN_LAYOUTS:
        text = resources.files("deepcq.envs").joinpath("layouts", f"{spec_str}.txt").read_text(encoding="utf-8")
        return parse_layout(text, source=f"{spec_str}.txt")
    if "\n" in spec_str:
        return parse_layout(spec_str, source="<string>")
    return parse_layout(_read_layout_file(spec_str), source=spec_str)


def _read_layout_file(path: str) -> str:
    """The text of a layout file; anything that is not a readable UTF-8 file is one LayoutError line."""
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_LAYOUT_BYTES + 1)  # bounded: a device or a huge file must not hang the reader
    except FileNotFoundError:
        raise LayoutError(
            f"{path}: no such layout; built-in layouts are {', '.join(BUILTIN_LAYOUTS)}, or give a file path or a drawing"
        ) from None
    except IsADirectoryError:
        raise LayoutError(f"{path}: is a directory, expected a layout file") from None
    except OSError as e:
        raise LayoutError(f"{path}: cannot read the layout file: {e.strerror or e}") from None
    if len(data) > MAX_LAYOUT_BYTES:
        raise LayoutError(f"{path}: larger than {MAX_LAYOUT_BYTES // 2**20} MiB (MAX_LAYOUT_BYTES), expected a layout file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise LayoutError(
            f"{path}: not a UTF-8 text file (byte {e.start} is {data[e.start]:#04x}), expected a layout drawing"
        ) from None
