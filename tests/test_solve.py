"""Exact optima of every game (docs/behaviour.md 3 and 7), by breadth-first search over the dynamics."""

import pytest

from deepcq.envs.game import PURSUIT_PATTERNS, THESIS_PURSUIT_IDS, maze_game, pursuit_game
from deepcq.envs.solve import min_joint_steps, single_agent_steps

MAZES = {  # name: (cells, minimum joint steps, single-agent shortest paths)
    "tunnel_to_goal": (25, 11, [10, 10]),
    "isr": (43, 6, [4, 4]),
    "cit": (69, 13, [10, 10]),
    "cmu": (133, 33, [31, 31]),
    "tunnel_to_goal3": (55, 12, [10, 10, 10]),
}
PURSUIT_MIN = [4, 4, 4, 4, 4, 5, 5, 4, 3, 4]


@pytest.mark.parametrize("name", sorted(MAZES))
def test_maze_optima(name):
    cells, steps, single = MAZES[name]
    game = maze_game(name)
    assert game.n_cells == cells
    assert min_joint_steps(game) == steps
    assert single_agent_steps(game) == single


@pytest.mark.parametrize("pattern", sorted(PURSUIT_PATTERNS))
def test_pursuit_optima(pattern):
    assert min_joint_steps(pursuit_game(pattern)) == PURSUIT_MIN[pattern]


def test_thesis_pursuit_mapping():
    assert [THESIS_PURSUIT_IDS[i] for i in range(1, 8)] == [0, 4, 7, 1, 8, 2, 6]
    assert [min_joint_steps(pursuit_game(THESIS_PURSUIT_IDS[i])) for i in range(1, 8)] == [4, 4, 4, 4, 3, 4, 5]


def test_random_pursuit_has_no_fixed_optimum():
    with pytest.raises(ValueError, match="places agents at random"):
        min_joint_steps(pursuit_game(None))
