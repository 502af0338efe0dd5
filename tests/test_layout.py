"""Layout parsing: the built-in mazes, user layouts, and one-line errors for malformed drawings."""

import numpy as np
import pytest

from deepcq.envs import maze_v0
from deepcq.envs.layout import BUILTIN_LAYOUTS, LayoutError, load_layout, parse_layout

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
