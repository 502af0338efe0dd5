"""Layout parsing: the built-in mazes, user layouts, and one-line errors for malformed drawings."""

import dataclasses
import hashlib
import time
from importlib import resources

import numpy as np
import pytest

from deepcq.envs import maze_v0
from deepcq.envs.game import _graph, maze_game
from deepcq.envs.layout import BUILTIN_LAYOUTS, MAX_LAYOUT_CELLS, MOVES, Layout, LayoutError, load_layout, parse_layout

CELLS = {"tunnel_to_goal": 25, "isr": 43, "cit": 69, "cmu": 133, "tunnel_to_goal3": 55}


@pytest.mark.parametrize("name", BUILTIN_LAYOUTS)
def test_builtin_cell_counts(name):
    assert load_layout(name).n_cells == CELLS[name]


def test_builtin_starts_and_goals():
    isr = load_layout("isr")
    assert isr.starts == ((6, 3), (7, 0)) and isr.goals == ((7, 0), (6, 3))
    t3 = load_layout("tunnel_to_goal3")
    assert t3.notation == "thin" and t3.starts == ((0, 0), (4, 0), (2, 10)) and set(t3.goals) == {(2, 0)}
    # the tunnel of TunnelToGoal is entered only from (2, 4)
    t = load_layout("tunnel_to_goal")
    for c in range(4):
        assert t.blocked[2, c, 1] and t.blocked[2, c, 3]
    assert not t.blocked[2, 4, 1] and not t.blocked[2, 4, 3]


BAD = {
    "unknown character": ("@goal 1 0,2\n1.x\n", "bad.txt:2:3:", "unknown character 'x'"),
    "unclosed wall": ("+-+ +\n|1 G|\n+-+-+\n", "bad.txt:1:4:", "unclosed wall"),
    "start in a wall slot": ("+-+-+\n|.1G|\n+-+-+\n", "bad.txt:2:3:", "'1' sits on a wall position"),
    "goal on a blocked cell": ("@goal 1 0,1\n1#.\n", "bad.txt:1:1:", "goal of agent 1 at (0,1) is on a wall"),
    "no goal": ("1..\n...\n", "bad.txt:1:1:", "no goal for agent 1"),
    "two starts": ("@goal 1 1,1\n1.1\n...\n", "bad.txt:2:3:", "agent 1 has two starts"),
    "ragged rows": ("@goal 1 0,1\n1..\n..\n...\n", "bad.txt:3:3:", "row has 2 characters"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_malformed_layouts_fail_with_one_line(case):
    text, where, problem = BAD[case]
    with pytest.raises(LayoutError) as info:
        parse_layout(text, source="bad.txt")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(where) and problem in message


def test_user_layout_file(tmp_path):
    path = tmp_path / "mine.txt"
    path.write_text("; my maze\n@goal 1 1,2\n@goal 2 0,0\n1.2\n.#.\n")
    layout = load_layout(path)
    assert layout.name == "mine" and layout.n_cells == 5 and layout.starts == ((0, 0), (0, 2))
    env = maze_v0.parallel_env(str(path))
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"agent_1", "agent_2"}


def test_user_layout_file_error_names_the_file(tmp_path):
    path = tmp_path / "broken.txt"
    path.write_text("@goal 1 0,1\n1.?\n")
    with pytest.raises(LayoutError, match=rf"^{path}:2:3: unknown character"):
        load_layout(path)


def test_string_drawing_loads():
    env = maze_v0.parallel_env("+-+-+-+\n|1 . G|\n+-+-+-+\n")
    assert env.game.n_cells == 3 and env.notation == "thin"


def test_unknown_layout_name():
    with pytest.raises(LayoutError, match="no such layout; built-in layouts are tunnel_to_goal"):
        load_layout("nonexistent_maze")


@pytest.mark.parametrize("name", BUILTIN_LAYOUTS)
def test_ansi_render_round_trips(name):
    """The text render at reset parses back to the same maze (goals come from the directives)."""
    layout = load_layout(name)
    env = maze_v0.parallel_env(name, render_mode="ansi")
    env.reset(seed=0)
    goals = "".join(f"@goal {i + 1} {r},{c}\n" for i, (r, c) in enumerate(layout.goals))
    again = parse_layout(goals + env.render())
    assert np.array_equal(again.free, layout.free) and np.array_equal(again.blocked, layout.blocked)
    assert again.starts == layout.starts and again.goals == layout.goals


# -- issue 13 item 14: blank and comment lines after the drawing -------------------------------


def test_blank_and_comment_lines_may_follow_the_drawing():
    for tail in ("\n\n; notes on the maze\n", "; notes\n\n", "\n   \n;a\n;b\n\n"):
        layout = parse_layout("@goal 1 1,2\n1..\n...\n" + tail)
        assert layout.shape == (2, 3) and layout.goals == ((1, 2),)
    thin = parse_layout("+-+-+-+\n|1 . G|\n+-+-+-+\n\n; a thin-wall corridor\n")
    assert thin.n_cells == 3


@pytest.mark.parametrize(("text", "where", "problem"), [
    ("@goal 1 1,2\n1..\n\n...\n", "<string>:3:1:", "empty line inside the drawing"),
    ("@goal 1 1,2\n1..\n; half way\n...\n", "<string>:3:1:", "comment line inside the drawing"),
    ("@goal 1 1,2\n1..\n...\n\n; end\n@name late\n", "<string>:6:1:", "directive after the drawing started"),
])
def test_drawing_rows_after_a_blank_or_comment_line_are_refused(text, where, problem):
    with pytest.raises(LayoutError) as info:
        parse_layout(text)
    assert "\n" not in str(info.value) and str(info.value).startswith(where) and problem in str(info.value)


# -- issue 13 item 12: paths that are not layout files --------------------------------------------


def test_a_directory_is_refused_in_one_line_naming_it(tmp_path):
    with pytest.raises(LayoutError) as info:
        load_layout(tmp_path)
    assert str(info.value) == f"{tmp_path}: is a directory, expected a layout file"


def test_binary_garbage_is_refused_in_one_line_naming_the_file(tmp_path):
    path = tmp_path / "maze.bin"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(LayoutError) as info:
        load_layout(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: not a UTF-8 text file")


def test_a_missing_file_is_refused_in_one_line_naming_it(tmp_path):
    path = tmp_path / "nowhere" / "maze.txt"
    with pytest.raises(LayoutError) as info:
        load_layout(path)
    assert "\n" not in str(info.value) and str(info.value).startswith(f"{path}: no such layout")


def test_a_layout_file_with_a_byte_order_mark_loads(tmp_path):
    path = tmp_path / "bom.txt"
    path.write_bytes("; saved by an editor that writes a BOM\n@goal 1 0,2\n1..\n".encode("utf-8-sig"))
    assert load_layout(path).goals == ((0, 2),)


# -- issue 13 item 11: goals out of reach -----------------------------------------------------------


@pytest.mark.parametrize(("drawing", "agent", "goal", "start"), [
    ("@goal 1 0,2\n1#.\n", 1, "(0,2)", "(0,0)"),
    ("@goal 1 0,1\n@goal 2 0,3\n12#.\n", 2, "(0,3)", "(0,1)"),
    ("+-+-+-+\n|1 .|G|\n+-+-+ +\n|2 . .|\n+-+-+-+\n", 1, "(0,2)", "(0,0)"),  # thin walls; agent 2 gets round
])
def test_unreachable_goal_is_refused_naming_the_agent_and_the_file(tmp_path, drawing, agent, goal, start):
    path = tmp_path / "walled.txt"
    path.write_text(drawing)
    for build in (maze_game, maze_v0.parallel_env):
        with pytest.raises(LayoutError) as info:
            build(str(path))
        assert str(info.value) == f"{path}: agent {agent} cannot reach its goal {goal} from its start {start}, even alone"


def test_every_unreachable_agent_is_named_on_the_one_line():
    with pytest.raises(LayoutError) as info:
        maze_game("@goal 1 0,4\n@goal 2 0,0\n1.#.2\n")
    assert str(info.value) == ("<string>: agent 1 cannot reach its goal (0,4) from its start (0,0), even alone; "
                               "agent 2 cannot reach its goal (0,0) from its start (0,4), even alone")


def test_reachable_goals_behind_other_agents_are_accepted():
    """Reachability is for one agent alone: agents in each other's way are the learners' problem."""
    assert maze_game("@goal 1 0,2\n@goal 2 0,0\n1.2\n").n_cells == 3


def test_hand_made_layouts_are_checked_too():
    layout = load_layout("isr")
    moved = dataclasses.replace(layout, starts=((0, 0), layout.starts[1]))
    with pytest.raises(LayoutError, match=r"^isr\.txt: start of agent 1 at \(0,0\) is not a free cell$"):
        maze_game(moved)
    leaky = dataclasses.replace(layout, blocked=np.zeros_like(layout.blocked))
    with pytest.raises(LayoutError, match=r"^isr\.txt: the move left from \(0,1\) is not blocked but leaves the free cells$"):
        maze_game(leaky)


# -- issue 13 item 13: whole-array parsing and building, the same arrays, a size limit ------------


def reference_layout_arrays(text: str):
    """``free`` and ``blocked`` cell by cell, straight from the notation's definition (slow, obviously right)."""
    lines = [line for line in text.splitlines() if line and not line.startswith(("@", ";"))]
    thin = any("+" in line for line in lines)
    height, width = (len(lines) // 2, len(lines[0]) // 2) if thin else (len(lines), len(lines[0]))
    at = (lambda r, c: lines[2 * r + 1][2 * c + 1]) if thin else (lambda r, c: lines[r][c])
    free = np.array([[at(r, c) != "#" for c in range(width)] for r in range(height)], dtype=bool)
    blocked = np.ones((height, width, 4), dtype=bool)
    for r in range(height):
        for c in range(width):
            for a, (dr, dc) in enumerate(MOVES):
                rr, cc = r + dr, c + dc
                if 0 <= rr < height and 0 <= cc < width and free[r, c] and free[rr, cc]:
                    blocked[r, c, a] = thin and lines[2 * r + 1 + dr][2 * c + 1 + dc] != " "
    return free, blocked


def reference_graph(free, blocked):
    """Cell numbering and ``nbr``, one cell and one action at a time."""
    height, width = free.shape
    cell_index = -np.ones((height, width), dtype=np.int64)
    cells = [(r, c) for r in range(height) for c in range(width) if free[r, c]]
    for i, (r, c) in enumerate(cells):
        cell_index[r, c] = i
    nbr = np.array([[i if blocked[r, c, a] else cell_index[r + dr, c + dc] for a, (dr, dc) in enumerate(MOVES)]
                    for i, (r, c) in enumerate(cells)], dtype=np.int64).reshape(len(cells), 4)
    return cell_index, np.array(cells, dtype=np.int64).reshape(len(cells), 2), nbr


def random_drawing(rng, thin: bool) -> str:
    """A valid random drawing of either notation: 1-3 agents, a shared goal, random walls."""
    h, w = int(rng.integers(1, 9)), int(rng.integers(2, 12))
    cells = np.where(rng.random((h, w)) < 0.25, "#", ".").astype("<U1")
    picks = rng.permutation(h * w)[: min(h * w, int(rng.integers(2, 5)))]
    for k, flat in enumerate(picks[:-1]):
        cells[divmod(int(flat), w)] = str(k + 1)
    cells[divmod(int(picks[-1]), w)] = "G"
    if not thin:
        return "\n".join("".join(row) for row in cells) + "\n"
    out = np.full((2 * h + 1, 2 * w + 1), " ", dtype="<U1")
    out[::2, ::2] = "+"
    out[1::2, 1::2] = cells
    out[0, 1::2] = out[-1, 1::2] = "-"
    out[1::2, 0] = out[1::2, -1] = "|"
    out[1::2, 2:-1:2][rng.random((h, w - 1)) < 0.3] = "|"
    out[2:-1:2, 1::2][rng.random((h - 1, w)) < 0.3] = "-"
    return "\n".join("".join(row) for row in out) + "\n"


def _drawings():
    rng = np.random.default_rng(13)
    builtin = [resources.files("deepcq.envs").joinpath("layouts", f"{n}.txt").read_text() for n in BUILTIN_LAYOUTS]
    return builtin + [random_drawing(rng, thin) for thin in (False, True) for _ in range(150)]


def test_parse_and_build_give_the_arrays_of_the_cell_by_cell_reference():
    checked = 0
    for text in _drawings():
        try:
            layout = parse_layout(text)
        except LayoutError as e:  # random drawings: a single cell row too narrow for 'G' and starts
            assert "no agent start" in str(e) or "no goal" in str(e)
            continue
        free, blocked = reference_layout_arrays(text)
        assert layout.free.dtype == bool and np.array_equal(layout.free, free)
        assert layout.blocked.dtype == bool and np.array_equal(layout.blocked, blocked)
        for mine, ref in zip(_graph(layout.free, layout.blocked), reference_graph(free, blocked)):
            assert mine.dtype == ref.dtype and np.array_equal(mine, ref)
        checked += 1
    assert checked > 250


#: sha256 (first 16 hex digits) of every array of the built-in games, as built before the
#: whole-array rewrite: tabular records depend on each bit of them.
BUILTIN_GAME_DIGESTS = {
    "tunnel_to_goal": "29358975c12cce2c",
    "isr": "cc9b4b1c1138331a",
    "cit": "4049ae359fc831ca",
    "cmu": "c41d734dd502ddfe",
    "tunnel_to_goal3": "687593af2eeef1f9",
}


@pytest.mark.parametrize("name", BUILTIN_LAYOUTS)
def test_builtin_games_are_bit_for_bit_unchanged(name):
    game = maze_game(name)
    digest = hashlib.sha256()
    for a in (game.free, game.cell_index, game.cell_rc, game.nbr, game.starts, game.goals):
        digest.update(f"{a.dtype.str}{a.shape}".encode())
        digest.update(np.ascontiguousarray(a).tobytes())
    assert digest.hexdigest()[:16] == BUILTIN_GAME_DIGESTS[name]


def test_a_2000_by_2000_layout_parses_and_builds_in_seconds():
    rows = ["1" + "." * 1999] + ["." * 2000] * 1998 + ["." * 1999 + "2"]
    text = "@goal 1 1999,1999\n@goal 2 0,0\n" + "\n".join(rows) + "\n"
    t0 = time.perf_counter()
    game = maze_game(parse_layout(text, source="big.txt"))
    elapsed = time.perf_counter() - t0
    assert game.n_cells == MAX_LAYOUT_CELLS and game.nbr[-1].tolist() == [MAX_LAYOUT_CELLS - 2] + [MAX_LAYOUT_CELLS - 1] * 2 + [
        MAX_LAYOUT_CELLS - 2001]
    assert elapsed < 15, f"parse and build took {elapsed:.1f} s (cell-by-cell loops took about 40 s)"


def test_layouts_above_the_size_limit_are_refused_in_one_line():
    text = "@goal 1 0,1\n" + "\n".join(["1" + "." * 1999] + ["." * 2000] * 2000) + "\n"  # 2001 x 2000
    with pytest.raises(LayoutError) as info:
        parse_layout(text, source="huge.txt")
    assert str(info.value) == ("huge.txt:2:1: grid of 2001 x 2000 = 4,002,000 cells exceeds the limit of 4,000,000 "
                               "(MAX_LAYOUT_CELLS, 2000 x 2000)")
    thin = "\n".join(["+" + "-+" * 2001] + ["|" + " |" * 2001, "+" + "-+" * 2001] * 2000)  # 2000 x 2001 cells
    with pytest.raises(LayoutError, match=r"^<string>:1:1: grid of 2000 x 2001 = 4,002,000 cells exceeds the limit"):
        parse_layout(thin)
    free = np.ones((2001, 2000), dtype=bool)
    made = Layout("made", free, np.ones((2001, 2000, 4), dtype=bool), ((0, 0),), ((0, 1),), "cells")
    with pytest.raises(LayoutError, match=r"^made: grid of 2001 x 2000 cells exceeds the limit of 4,000,000"):
        maze_game(made)
