"""Properties over random layouts (issue 13): valid ones parse, build, solve and step; invalid ones fail in one line.

Valid layouts are drawn as arrays (free cells, thin walls, starts, goals) and written out in either
notation, with the reachable cells worked out here, independently of the parser and the solver.
"""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deepcq.envs.game import maze_game
from deepcq.envs.grid_env import GridParallelEnv
from deepcq.envs.layout import LayoutError, parse_layout
from deepcq.envs.solve import min_joint_steps, single_agent_steps

SETTINGS = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
STEPS = ((0, -1), (1, 0), (0, 1), (-1, 0))  # left, down, right, up


def distances(free, right_wall, down_wall, start):
    """Moves from ``start`` to every cell it can reach, by breadth-first search over the drawn arrays."""
    h, w = free.shape

    def open_move(r, c, dr, dc):
        rr, cc = r + dr, c + dc
        if not (0 <= rr < h and 0 <= cc < w and free[rr, cc]):
            return False
        if dc:
            return not right_wall[r, min(c, cc)]
        return not down_wall[min(r, rr), c]

    dist, frontier = {start: 0}, [start]
    while frontier:
        nxt = []
        for r, c in frontier:
            for dr, dc in STEPS:
                rc = (r + dr, c + dc)
                if rc not in dist and open_move(r, c, dr, dc):
                    dist[rc] = dist[(r, c)] + 1
                    nxt.append(rc)
        frontier = nxt
    return dist


def draw_text(free, right_wall, down_wall, starts, goals, shared, thin, head, tail):
    """The layout as a file: comments, ``@goal`` lines, the drawing (either notation), trailing lines."""
    cells = np.where(free, ".", "#").astype("<U1")
    for k, rc in enumerate(starts):
        cells[rc] = str(k + 1)
    if shared:
        cells[goals[0]] = "G"
    if thin:
        h, w = free.shape
        out = np.full((2 * h + 1, 2 * w + 1), " ", dtype="<U1")
        out[::2, ::2] = "+"
        out[1::2, 1::2] = cells
        out[0, 1::2] = out[-1, 1::2] = "-"
        out[1::2, 0] = out[1::2, -1] = "|"
        out[1::2, 2:-1:2][right_wall] = "|"
        out[2:-1:2, 1::2][down_wall] = "-"
        cells = out
    directives = [] if shared else [f"@goal {k + 1} {r},{c}" for k, (r, c) in enumerate(goals)]
    lines = head + directives + ["".join(row) for row in cells] + tail
    return "\n".join(lines) + "\n"


@st.composite
def valid_layouts(draw, thin=None):
    thin = draw(st.booleans()) if thin is None else thin
    h, w = draw(st.integers(1, 6)), draw(st.integers(2, 8))
    mostly_true = st.sampled_from([True, True, True, False])
    free = np.array(draw(st.lists(mostly_true, min_size=h * w, max_size=h * w)), dtype=bool).reshape(h, w)
    if thin:
        right_wall = ~np.array(draw(st.lists(mostly_true, min_size=h * (w - 1), max_size=h * (w - 1))), bool).reshape(h, w - 1)
        down_wall = ~np.array(draw(st.lists(mostly_true, min_size=(h - 1) * w, max_size=(h - 1) * w)), bool).reshape(h - 1, w)
    else:
        right_wall, down_wall = np.zeros((h, w - 1), bool), np.zeros((h - 1, w), bool)
    cells = [(r, c) for r in range(h) for c in range(w) if free[r, c]]
    movable = [rc for rc in cells if len(distances(free, right_wall, down_wall, rc)) > 1]
    if not movable:  # open a two-cell corridor so there is something to play
        free[0, :2] = True
        right_wall[0, 0] = False
        movable = [(0, 0), (0, 1)]
    order = draw(st.permutations(movable))
    starts = order[: draw(st.integers(1, min(4, len(order))))]
    reach = [distances(free, right_wall, down_wall, s) for s in starts]
    common = [rc for rc in reach[0] if rc not in starts and all(rc in d for d in reach)]
    shared = bool(common) and draw(st.booleans())
    if shared:
        goals = [draw(st.sampled_from(sorted(common)))] * len(starts)
    else:
        goals = [draw(st.sampled_from(sorted(set(d) - {s}))) for s, d in zip(starts, reach)]
    head = draw(st.lists(st.sampled_from(["; a maze", "", ";", "@name drawn"]), max_size=2, unique=True))
    tail = draw(st.lists(st.sampled_from(["", "; the end", "   ", ";;"]), max_size=3))
    text = draw_text(free, right_wall, down_wall, starts, goals, shared, thin, head, tail)
    expected = [d[g] for d, g in zip(reach, goals)]
    return text, free, starts, goals, expected, thin


@SETTINGS
@given(valid_layouts(), st.lists(st.lists(st.integers(0, 3), min_size=4, max_size=4), max_size=25), st.integers(0, 2**16))
def test_valid_layouts_parse_build_solve_and_step(case, joint_actions, seed):
    text, free, starts, goals, expected, thin = case
    layout = parse_layout(text)
    assert layout.notation == ("thin" if thin else "cells") and np.array_equal(layout.free, free)
    assert layout.starts == tuple(starts) and layout.goals == tuple(goals)
    game = maze_game(layout, max_steps=20)
    assert single_agent_steps(game) == expected and min(expected) >= 1
    if game.n_cells**game.n_agents <= 20_000:
        joint = min_joint_steps(game)
        assert joint == -1 or joint >= max(expected)  # -1: agents can wall each other in for good
    env = GridParallelEnv(game, notation=layout.notation)
    env.reset(seed=seed)
    for actions in joint_actions:
        if not env.agents:
            break
        env.step({name: actions[i] for i, name in enumerate(env.possible_agents) if name in env.agents})
        rcs = [tuple(rc) for rc in env.positions().tolist()]
        assert all(free[rc] for rc in rcs)  # never in a wall
        for i in range(len(rcs)):
            for j in range(i + 1, len(rcs)):
                # never on each other, except on a goal the two share (docs/behaviour.md 2, rule 2)
                assert rcs[i] != rcs[j] or rcs[i] == tuple(goals[i]) == tuple(goals[j])


def _refused_in_one_line(text: str) -> str:
    try:
        maze_game(parse_layout(text, source="random.txt"))
    except LayoutError as e:
        message = str(e)
        assert "\n" not in message and message.startswith("random.txt:")
        assert message.split(": ", 1)[1].strip()  # a problem is named, not just a place
        return message
    return ""


LAYOUT_ALPHABET = st.sampled_from(list("#.G0123456789+-| \n;@x") + ["goal ", "name ", ",", "\t", "\u00b2", "\u0663", "\x00"])


@SETTINGS
@given(st.one_of(st.text(max_size=80), st.lists(LAYOUT_ALPHABET, max_size=60).map("".join)))
def test_any_text_is_a_maze_or_one_layout_error_line(text):
    """Garbage never escapes as another exception (int() of a digit like '²', an index error ...)."""
    _refused_in_one_line(text)


@SETTINGS
@given(valid_layouts(), st.data())
def test_a_bad_character_is_refused_where_it_stands(case, data):
    text, *_ = case
    lines = text.split("\n")
    drawing = [i for i, line in enumerate(lines) if line.strip() and line.strip()[0] not in ";@"]
    i = data.draw(st.sampled_from(drawing))
    col = data.draw(st.integers(0, len(lines[i]) - 1))
    lines[i] = lines[i][:col] + "x" + lines[i][col + 1:]
    message = _refused_in_one_line("\n".join(lines))
    assert message.startswith(f"random.txt:{i + 1}:{col + 1}: unknown character 'x'")


@SETTINGS
@given(valid_layouts())
def test_a_missing_start_is_refused(case):
    text, _, starts, *_ = case
    message = _refused_in_one_line("\n".join(line if line.startswith("@") else line.replace("1", ".")
                                             for line in text.split("\n")))
    assert ("no agent start" in message) if len(starts) == 1 else ("missing [1]" in message)


@SETTINGS
@given(valid_layouts(thin=False), st.data())
def test_a_goal_behind_a_wall_is_refused_naming_the_agent(case, data):
    """The same maze with a walled-off column added on the right and one agent's goal moved into it."""
    text, free, starts, goals, _, _ = case
    k = data.draw(st.integers(0, len(starts) - 1))
    h, w = free.shape
    lines = text.split("\n")
    rows = [i for i, line in enumerate(lines) if line and line[0] not in ";@" and line.strip()]
    for i in rows:
        lines[i] = lines[i].replace("G", ".") + "#."
    moved = [(h - 1, w + 1) if j == k else g for j, g in enumerate(goals)]
    directives = [f"@goal {j + 1} {r},{c}" for j, (r, c) in enumerate(moved)]
    body = [line for line in lines if not line.startswith("@goal")]
    message = _refused_in_one_line("\n".join(directives + body))
    assert f"agent {k + 1} cannot reach its goal ({h - 1},{w + 1})" in message
