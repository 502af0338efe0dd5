"""Settled prelearning (deepcq/tabular/settle.py, ``prelearn.settle``): ``Q_k`` replayed over the moves
it has tried until its values settle, the fixpoint of its own Q-learning update."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deepcq.envs.game import maze_game, thesis_game
from deepcq.envs.generated import generated_game
from deepcq.envs.layout import parse_layout
from deepcq.envs.solve import distances_from
from deepcq.params import Prelearn
from deepcq.prelearning import game_digest
from deepcq.runs.run import ConfigError, check_config
from deepcq.tabular import routes
from deepcq.tabular.learner import prelearn
from deepcq.tabular.settle import check_settles, floor_value, routed, settle, settle_values

ROOT = Path(__file__).resolve().parents[1]


def _every_cell(game):
    n = game.n_states
    return np.arange(n, dtype=np.int64), np.full(n, -1, np.int64)


def _exact_q(game, k):
    """Shortest-path values: arriving 0, every other move or bump -1 plus the next cell's value."""
    d = distances_from(game, int(game.goals[k])).astype(float)
    return np.where(game.nbr == game.goals[k], 0.0, -d[game.nbr])


def test_settled_values_are_the_fixpoint_of_the_update_on_the_tried_moves():
    g = thesis_game("isr")
    raw = prelearn(g, Prelearn(episodes=300), 0)
    done = prelearn(g, Prelearn(episodes=300, settle=True), 0)
    assert np.array_equal(raw.er, done.er) and np.array_equal(raw.er_n, done.er_n)  # ER_k untouched
    assert np.array_equal(raw.steps, done.steps)  # the same walks, the same random stream
    floor = floor_value(g.single_agent(0))
    for k in range(g.n_agents):
        single, q = g.single_agent(k), done.q[k]
        tried, goal = done.er_n[k] > 0, int(g.goals[k])
        on = routed(g.nbr, goal, tried)
        assert on.mean() > 0.9
        useful = tried & on[g.nbr] & (on & (np.arange(g.n_states) != goal))[:, None]
        target = done.er[k] + np.where(g.nbr == goal, 0.0, q[g.nbr].max(axis=2))
        assert np.array_equal(q[useful], target[useful])  # one more update changes nothing
        rest = ~useful & (on & (np.arange(g.n_states) != goal))[:, None]
        assert np.all(q[rest] == floor)  # untried, or into a cell with no tried route: never arriving
        assert np.array_equal(q[~on], raw.q[k][~on])  # no tried route: Q-learning's values kept
        full = tried.all(axis=1) & on
        assert np.array_equal(q[full].max(axis=1), _exact_q(g, k)[full].max(axis=1))  # the shortest paths
        ok = routes.holds(single, q, *_every_cell(single))
        assert ok[on].all() and not routes.holds(single, raw.q[k], *_every_cell(single)).all()


def test_a_corridor_settles_and_untried_moves_never_look_best():
    g = maze_game(parse_layout("1" + "." * 8 + "G\n")).single_agent(0)
    tried = np.ones((g.n_states, 4), bool)
    tried[4, :] = [True, False, False, False]  # cell 4 tried only LEFT: cells 0-4 have no tried route
    reward = np.full((g.n_states, 4), -1.0)
    reward[g.nbr == g.goals[0]] = 0.0
    q = np.zeros((g.n_states, 4))
    sweeps = settle_values(q, g.nbr, int(g.goals[0]), reward, tried, 1.0, -100.0, g.n_states + 1)
    assert 1 <= sweeps <= g.n_states + 1
    assert np.array_equal(q[5], [-100.0, -4.0, -3.0, -4.0])  # LEFT leads off the routes: never arriving; bumps -1
    assert np.array_equal(q[:5], np.zeros((5, 4)))  # no tried route: untouched
    with pytest.raises(ValueError, match=r"rewards.move and rewards.wall < 0\), got 1 and -1"):
        check_settles(maze_game(parse_layout("1.G\n"), rewards={"move": 1.0}))
    # discounted (every move -1, the arriving one too): the geometric tail settles as well
    q = np.zeros((g.n_states, 4))
    assert settle(g, q, np.full((g.n_states * 4, 20), -1.0), np.ones(g.n_states * 4, np.int64), 0.9) > 0
    assert q[0].max() == pytest.approx(-(1 - 0.9 ** 9) / 0.1, rel=1e-9)


def test_auto_with_settle_stops_sooner_with_routes_from_every_routed_cell():
    g = generated_game(32, 4, 0, "swap")
    plain = prelearn(g, Prelearn(stop="auto", episodes=10_000), 0)
    done = prelearn(g, Prelearn(stop="auto", episodes=10_000, settle=True), 0)
    assert done.episodes_run.sum() < plain.episodes_run.sum()
    for k in range(g.n_agents):
        single = g.single_agent(k)
        on = routed(g.nbr, int(g.goals[k]), done.er_n[k] > 0)
        assert on.mean() > 0.8  # the walks of a few hundred episodes try most of the maze
        assert routes.holds(single, done.q[k], *_every_cell(single))[on].all()  # by construction
        assert routes.holds(single, plain.q[k], *_every_cell(single)).mean() < 0.5


def test_cache_key_and_run_digest_unchanged_when_off():
    g = thesis_game("tunnel_to_goal")
    assert game_digest(g, Prelearn(), 0) == game_digest(g, Prelearn(settle=False), 0)
    assert game_digest(g, Prelearn(), 0) != game_digest(g, Prelearn(settle=True), 0)
    from deepcq.runs.rundir import config_digest

    on, off = _compose("prelearn.settle=true"), _compose()
    assert config_digest(on) != config_digest(off)
    before = {**off, "prelearn": {k: v for k, v in off["prelearn"].items() if k != "settle"}}
    assert config_digest(before) == config_digest(off)  # a run config from before the key: the same digest


def _compose(*overrides) -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        return OmegaConf.to_container(compose(config_name="config", overrides=list(overrides)), resolve=True)


def test_pursuit_refuses_settle_in_one_line():
    cfg = _compose("env=pursuit1", "prelearn.settle=true")
    with pytest.raises(ConfigError, match=r"prelearn.settle=true needs a maze game, not pursuit") as exc:
        check_config(cfg)
    assert "\n" not in str(exc.value)


def test_coordination_study_traces_tables_and_refuses_bad_input(tmp_path, capsys):
    from deepcq.studies.coordination import coordination_main

    out = tmp_path / "c.json"
    r = coordination_main(["--size", "16", "--agents", "2", "--trials", "1", "--episodes", "30", "--quiet",
                           "--json", str(out)])
    tables = r["tables"]
    assert set(tables) == {"plain", "settled", "exact"} and out.exists()
    assert min(tables["exact"]["sound"]) == 1.0 and set(tables["exact"]["radius"]) == {0, 2}
    assert np.mean(tables["settled"]["sound"]) >= np.mean(tables["plain"]["sound"])
    assert r["planner"]["makespan"] >= r["lower_bound"]
    assert "| settled |" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        coordination_main(["--trials", "0"])
    assert exc.value.code == 2 and "--trials must be >= 1, got 0" in capsys.readouterr().err


def test_detector_radius_opens_pairs_only_between_near_cells_and_refuses_pursuit():
    from deepcq.methods import METHODS
    from deepcq.params import Params
    from deepcq.studies.scaling import exact_prelearned
    from deepcq.tabular.learner import run_cq

    g = generated_game(32, 8, 0, "swap")
    pre = exact_prelearned(g)
    rc = g.cell_rc

    def spans(radius):
        pairs = run_cq(g, METHODS["gpcqbd"], Params(detector_radius=radius), pre, 0, episodes=60).tables["aug_pairs"]
        return np.abs(rc[pairs[:, 1]] - rc[pairs[:, 2]]).sum(axis=1)

    assert spans(2).max() <= 2  # stage 2 and BD alike
    assert spans(0).max() > 2  # the thesis's detector: pairs with agents anywhere
    with pytest.raises(ConfigError, match=r"detector_radius=2 needs a maze game, not pursuit"):
        check_config(_compose("env=pursuit1", "detector_radius=2"))
    with pytest.raises(ConfigError, match=r"detector_radius must be an integer >= 0 \(0: every agent\), got -1"):
        check_config(_compose("detector_radius=-1"))
    assert _compose("env=generated")["detector_radius"] == 2 and _compose("env=isr")["detector_radius"] == 0
