"""Prelearning that reaches every goal (deepcq/tabular/routes.py): the greedy route check, its one
warning line, ``prelearn.stop=auto`` waiting for it, and ``env=generated``'s default budget."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from deepcq.envs.game import maze_game, pursuit_game, thesis_game
from deepcq.envs.layout import parse_layout
from deepcq.params import Prelearn
from deepcq.prelearning import cached_prelearn
from deepcq.runs.resolvers import generated_prelearn_cap
from deepcq.tabular import convergence, routes

ROOT = Path(__file__).resolve().parents[1]
LEFT, DOWN, RIGHT, UP = range(4)
W = 20
# agent 1 starts next to the shared goal, agent 2 at the far end of a 30-cell corridor
CORRIDOR = "2" + "." * 27 + "1G\n" + "." * 30 + "\n"


def _open3(max_steps: int = 10_000):
    """3 x 3 open maze, start (0,0), goal (0,2), cells row-major."""
    return maze_game(parse_layout("1.G\n...\n...\n"), max_steps=max_steps).single_agent(0)


def _q(actions: list[int]) -> np.ndarray:
    q = np.zeros((len(actions), 4))
    q[np.arange(len(actions)), actions] = 1.0
    return q


GOOD = [RIGHT, RIGHT, LEFT, UP, UP, UP, DOWN, DOWN, DOWN]
START = (np.array([0]), np.array([-1]))


def test_route_follows_the_greedy_actions_within_the_cap():
    assert routes.holds(_open3(), _q(GOOD), *START).tolist() == [True]
    loop = list(GOOD)
    loop[0], loop[3] = DOWN, UP  # start and the cell below point at each other
    assert routes.holds(_open3(), _q(loop), *START).tolist() == [False]
    # two moves to the goal: a cap of 2 steps holds, a cap of 1 does not
    assert routes.holds(_open3(max_steps=2), _q(GOOD), *START).tolist() == [True]
    assert routes.holds(_open3(max_steps=1), _q(GOOD), *START).tolist() == [False]


def test_ties_go_to_the_lowest_action_as_the_learners_break_them():
    q = np.zeros((9, 4))
    q[:, RIGHT] = q[:, LEFT] = 1.0  # LEFT and RIGHT tie everywhere: LEFT (0) wins, the start bumps the wall
    assert routes.holds(_open3(), q, *START).tolist() == [False]
    q[:, LEFT] = 0.5
    assert routes.holds(_open3(), q, *START).tolist() == [True]


def test_pursuit_placements_pattern_starts_or_a_fixed_sample():
    g = pursuit_game(0)
    cells, targets = routes.placements(g)
    assert cells.tolist() == g.starts.tolist() and set(targets.tolist()) == {g.target}
    small = routes.placements(pursuit_game(None, size=7, n_agents=2))  # 49 x 48 pairs: all of them
    assert len(small[0]) == 49 * 48 and np.all(small[0] != small[1])
    a, b = routes.placements(pursuit_game(None, size=15, n_agents=3)), routes.placements(pursuit_game(None, size=15, n_agents=3))
    assert len(a[0]) == routes.SAMPLE and np.all(a[0] != a[1]) and all(np.array_equal(x, y) for x, y in zip(a, b))


def test_pursuit_route_ends_touching_the_target():
    g = pursuit_game(0).single_agent(0)
    # an agent two cells left of the target on the same row: RIGHT everywhere touches it in one step
    tgt = g.cell((3, 3))
    q = np.zeros((g.n_states, 4))
    q[:, RIGHT] = 1.0
    assert routes.holds(g, q, np.array([g.cell((3, 1))]), np.array([tgt])).tolist() == [True]
    q[:, RIGHT], q[:, LEFT] = 0.0, 1.0
    assert routes.holds(g, q, np.array([g.cell((3, 1))]), np.array([tgt])).tolist() == [False]


def test_too_short_prelearning_warns_in_one_line_naming_the_agent(capsys):
    game = maze_game(parse_layout(CORRIDOR))
    cached_prelearn(game, Prelearn(episodes=20), 0, None)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("warning: prelearning of ") and "agent 2:" in err[0] and "agent 1" not in err[0]
    assert "prelearn.episodes=80" in err[0] and "prelearn.stop=auto" in err[0]
    cached_prelearn(game, Prelearn(episodes=2000), 0, None)  # enough: silent
    assert capsys.readouterr().err == ""


def test_auto_at_its_cap_warns_with_the_cap_to_raise(capsys):
    game = maze_game(parse_layout(CORRIDOR))
    pre = cached_prelearn(game, Prelearn(episodes=20, stop="auto", check_every=10), 0, None)
    assert pre.episodes_run.tolist()[1] == 20  # agent 2 ran to the cap
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "agent 2:" in err[0] and "prelearn.episodes=80" in err[0] and "stop=auto" not in err[0]


def test_a_cap_below_the_shortest_path_asks_for_max_steps(capsys):
    game = maze_game(parse_layout(CORRIDOR), max_steps=20)  # agent 2 is 29 moves from the goal
    cached_prelearn(game, Prelearn(episodes=200), 0, None)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "agent 2:" in err[0] and "raise max_steps to at least 29" in err[0], err


def test_auto_does_not_stop_while_the_route_fails():
    """(a) and (b) hold on GOOD from the third check on; (c) only where the cap admits the route."""
    count = np.full(36, W)
    for cap, expect in ((2, [False] * 3 + [True] * 3), (1, [False] * 6)):
        m = convergence.Monitor(_open3(max_steps=cap), W, 3)
        assert [m.check(_q(GOOD), count) for _ in range(6)] == expect


def test_thesis_games_prelearned_at_the_default_warn_nothing(capsys):
    for name in ("isr", "tunnel_to_goal3", "pursuit1"):
        g = thesis_game(name)
        pre = cached_prelearn(g, Prelearn(), 0, None)
        assert routes.failing(g, pre.q)[0] == []
    assert capsys.readouterr().err == ""


def _compose(*overrides):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose(config_name="config", overrides=list(overrides))
        return OmegaConf.to_container(cfg.prelearn, resolve=True)


def test_generated_group_prelearns_to_a_budget_that_follows_the_maze():
    assert generated_prelearn_cap(32) == 10_000 and generated_prelearn_cap(128) == 32_768
    assert generated_prelearn_cap(256) == 131_072
    pre = _compose("env=generated")
    assert (pre["stop"], pre["episodes"], pre["settle"]) == ("auto", 10_000, True)
    pre = _compose("env=generated", "env.size=128")
    assert (pre["stop"], pre["episodes"]) == ("auto", 32_768)
    pre = _compose("env=generated", "env.size=128", "prelearn.stop=fixed", "prelearn.episodes=10000")
    assert (pre["stop"], pre["episodes"]) == ("fixed", 10_000)
    for env in ("isr", "pursuit1", "tunnel_to_goal"):  # the thesis's games keep the thesis's budget
        pre = _compose(f"env={env}")
        assert (pre["stop"], pre["episodes"], pre["settle"]) == ("fixed", 10_000, False)
    assert _compose("env=generated", "experiment=quick")["episodes"] == 3000
