"""prelearn.stop: the thesis's fixed length unchanged (cache key, tables, records), and ``auto``'s rule
(deepcq/tabular/convergence.py) on hand-made tables, on TunnelToGoal and on games that cannot converge."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from deepcq.envs.game import maze_game, pursuit_game
from deepcq.envs.layout import parse_layout
from deepcq.envs.solve import greedy_route_failures
from deepcq.params import Params, Prelearn
from deepcq.prelearning import game_digest
from deepcq.tabular import convergence, kernels
from deepcq.tabular.learner import _prelearn_episodes, prelearn

LEFT, DOWN, RIGHT, UP = range(4)
W = 20


def _open3():
    """3 x 3 open maze, start (0,0), goal (0,2): cells numbered row-major."""
    return maze_game(parse_layout("1.G\n...\n...\n")).single_agent(0)


def _q(actions: list[int]) -> np.ndarray:
    q = np.zeros((len(actions), 4))
    q[np.arange(len(actions)), actions] = 1.0
    return q


# greedy actions per cell of _open3: the top row right to the goal, the middle row up, the bottom row anything
GOOD = [RIGHT, RIGHT, LEFT, UP, UP, UP, DOWN, DOWN, DOWN]


def _checks(q, count, n=10, stable=3):
    m = convergence.Monitor(_open3(), W, stable)
    return [m.check(q, count) for _ in range(n)]


def test_rule_converges_after_stable_checks_on_a_known_policy():
    count = np.full(9 * 4, W)
    assert _checks(_q(GOOD), count) == [False] * 3 + [True] * 7  # the first check has nothing to compare with


def test_rule_needs_the_cells_one_move_off_the_route_to_lead_to_the_goal():
    bad = list(GOOD)
    bad[4] = DOWN  # the centre, next to the route, leads away into the bottom row, whose cells point down
    assert not any(_checks(_q(bad), np.full(36, W)))
    loop = list(GOOD)
    loop[3], loop[0] = RIGHT, DOWN  # the start itself enters a loop
    assert not any(_checks(_q(loop), np.full(36, W)))


def test_rule_ignores_cells_the_multi_agent_phase_does_not_rely_on():
    # the bottom row is two moves off the route: its (wall-bumping) greedy actions do not block convergence
    assert _checks(_q(GOOD), np.full(36, W))[-1]


def test_rule_needs_full_er_windows_on_the_greedy_steps():
    count = np.full(36, W)
    count[4 * 4 + UP] = W - 1  # the centre's greedy step has 19 rewards
    assert not any(_checks(_q(GOOD), count))
    count = np.full(36, W)
    count[4 * 4 + DOWN] = 0  # a non-greedy action's window does not matter
    assert _checks(_q(GOOD), count)[-1]


def test_rule_restarts_the_count_when_the_policy_changes():
    m = convergence.Monitor(_open3(), W, 2)
    count = np.full(36, W)
    other = list(GOOD)
    other[3] = RIGHT  # (1,0) goes right then up: still a route to the goal, but a change
    seen = [m.check(_q(g), count) for g in (GOOD, GOOD, other, GOOD, GOOD, GOOD)]
    assert seen == [False, False, False, False, False, True]


def test_fixed_keeps_the_cache_key():
    game = maze_game("tunnel_to_goal")
    # computed with the code before prelearn.stop existed (commit d1d19f4): no cache is invalidated
    assert game_digest(game, Prelearn(), 0) == "cff83279f78a226ce9d6"
    assert game_digest(game, Prelearn(check_every=7, stable_checks=2), 0) == "cff83279f78a226ce9d6"
    assert game_digest(game, Prelearn(stop="auto"), 0) != "cff83279f78a226ce9d6"


def test_fixed_keeps_the_tables():
    import hashlib

    h = hashlib.sha256()
    for game in (maze_game("tunnel_to_goal"), pursuit_game(1)):
        for a in dataclasses.astuple(prelearn(game, Prelearn(episodes=500), 3)):
            h.update(np.ascontiguousarray(a).tobytes())
    # computed with the code before prelearn.stop existed (commit d1d19f4)
    assert h.hexdigest()[:20] == "13d19974d291387d8401"


def test_chunked_prelearning_is_the_single_call_bit_for_bit():
    single = maze_game("isr").single_agent(1)
    tables = []
    for chunks in ([1000], [100] * 10, [300, 300, 400]):
        kernels.seed_rng(5)
        q, buf = np.zeros((single.n_states, 4)), np.zeros((single.n_states * 4, W))
        count = np.zeros(single.n_states * 4, np.int64)
        st = np.zeros(1000, np.int64)
        done = 0
        for c in chunks:
            _prelearn_episodes(single, Prelearn(), c, q, buf, count, st[done:])
            done += c
        tables.append((q, buf, count, st))
    for other in tables[1:]:
        for a, b in zip(tables[0], other):
            assert np.array_equal(a, b)


def test_auto_stops_early_on_tunnel_to_goal_with_greedy_routes_from_every_cell():
    game = maze_game("tunnel_to_goal")
    pre = prelearn(game, Prelearn(stop="auto"), 0)
    used = pre.episodes_run
    assert (used < 10_000).all() and (used % 100 == 0).all() and (used >= 600).all()
    assert pre.steps.shape == (2, used.max()) and (pre.steps[np.arange(2), used - 1] > 0).all()
    assert greedy_route_failures(game, pre.q) == 0


def test_auto_at_the_cap_is_fixed():
    # pursuit: a local state is an offset that stands for many placements, so the greedy policy keeps
    # flipping and never settles; auto runs to the cap and its tables are fixed's exactly
    game = pursuit_game(1)
    auto, fixed = prelearn(game, Prelearn(stop="auto", episodes=1500), 0), prelearn(game, Prelearn(episodes=1500), 0)
    assert list(auto.episodes_run) == [1500]
    for a, b in zip(dataclasses.astuple(auto), dataclasses.astuple(fixed)):
        assert np.array_equal(a, b)
    # a maze whose episodes end after 2 steps: the agent never learns a way from its start to the goal
    short = dataclasses.replace(maze_game("tunnel_to_goal"), max_steps=2)
    assert list(prelearn(short, Prelearn(stop="auto", episodes=800), 0).episodes_run) == [800, 800]


@pytest.mark.parametrize("kw, message", [
    ({"stop": "sometimes"}, "prelearn.stop must be one of fixed, auto, got 'sometimes'"),
    ({"check_every": 0}, "prelearn.check_every must be a positive integer, got 0"),
    ({"stable_checks": 2.5}, "prelearn.stable_checks must be a positive integer, got 2.5"),
])
def test_bad_values_name_the_value(kw, message):
    with pytest.raises(ValueError, match="^" + message.replace("(", r"\(").replace(")", r"\)") + "$"):
        Params(prelearn=Prelearn(**kw))


@pytest.mark.parametrize("override, expected", [
    ("prelearn.stop=never", "prelearn.stop must be one of fixed, auto, got 'never'"),
    ("prelearn.check_every=0", "prelearn.check_every must be a positive integer, got 0"),
])
def test_cli_refuses_bad_values_with_exit_2(tmp_path, cli_error, override, expected):
    assert expected in cli_error(f"hydra.run.dir={tmp_path / 'run'}", "experiment=quick", override)
    assert not any(tmp_path.iterdir())


def test_fixed_records_unchanged_and_old_runs_resume(tmp_path):
    """A fixed run's records equal a run made without the new keys (as before they existed), and a run
    directory whose config.yaml lacks them resumes."""
    import yaml

    from deepcq.runs import run as runmod
    from tests.test_cli import config

    tiny = ("experiment=quick", "trials=2", "episodes=30", "prelearn.episodes=200", "max_steps=300",
            f"cache_dir={tmp_path / 'cache'}", "progress=false")
    cfg = config(*tiny)
    old = {**cfg, "prelearn": {k: v for k, v in cfg["prelearn"].items() if k not in ("stop", "check_every",
                                                                                      "stable_checks")}}
    runmod.run(old, tmp_path / "old", log=lambda *_: None)
    runmod.run(cfg, tmp_path / "new", log=lambda *_: None)
    for i in range(2):
        a, b = runmod.load_records(tmp_path / "old", i), runmod.load_records(tmp_path / "new", i)
        assert all(np.array_equal(a[k], b[k]) for k in a if k != "wall_s")
    saved = yaml.safe_load((tmp_path / "old" / "config.yaml").read_text())
    assert "stop" not in saved["prelearn"]
    runmod.run({**cfg, "resume": True}, tmp_path / "old", log=lambda *_: None)  # resumes, does not refuse
    with pytest.raises(runmod.ConfigError, match="prelearn.stop"):
        runmod.run({**cfg, "resume": True, "prelearn": {**cfg["prelearn"], "stop": "auto"}}, tmp_path / "old",
                   log=lambda *_: None)


def test_mlp_dqn_prelearning_runs_the_tabular_auto_length(monkeypatch):
    import torch

    from deepcq.neural import learner, prelearned_nets
    from deepcq.neural.config import MLPConfig

    asked = []

    def fake(game, params, config, device, own, episodes):
        asked.append(episodes)
        return [torch.nn.Linear(1, 4) for _ in range(game.n_agents)], np.zeros((game.n_agents, episodes)), []

    monkeypatch.setattr(learner, "prelearn_nets", fake)
    game, torch_engine = maze_game("tunnel_to_goal"), MLPConfig(prelearn_engine="torch")
    auto = Params(prelearn=Prelearn(stop="auto", episodes=2000))
    prelearned_nets(game, auto, torch_engine, 0)
    prelearned_nets(game, Params(prelearn=Prelearn(episodes=2000)), torch_engine, 0)
    prelearned_nets(game, auto, MLPConfig(prelearn_engine="torch", prelearn_episodes=50), 0)
    assert asked == [int(prelearn(game, auto.prelearn, 0).episodes_run.max()), 2000, 50] and asked[0] < 2000


def test_study_section_on_a_tiny_budget(tmp_path):
    """``python -m deepcq.extensions stop``: a row per method with auto's episodes per agent, the other
    sections kept, and the setting it varies refused as an override."""
    from deepcq.studies import extensions

    page = tmp_path / extensions.PAGE
    page.write_text(extensions.HEADER + "\n<!-- study other -->\n## Other\n\nkept\n<!-- end other -->\n")
    argv = ["stop", "trials=2", "games=tunnel_to_goal", "episodes=30", f"out={tmp_path / 'out'}", f"docs={tmp_path}"]
    assert extensions.main(argv) == 0
    text = page.read_text()
    assert text.count("## Prelearning that stops itself") == 1 and "## Other\n\nkept" in text
    rows = [ln for ln in text.splitlines() if ln.startswith("| tunnel_to_goal |")]
    used = prelearn(maze_game("tunnel_to_goal"), Prelearn(stop="auto"), 0).episodes_run
    assert [r.split(" | ")[4] for r in rows] == ["gpcq", "gpcqwu"]
    assert all(r.split(" | ")[1] == ", ".join(f"{u:,}" for u in used) and r.endswith("| 2 |") for r in rows)
    assert extensions.main(["stop", "prelearn.stop=auto"]) == 2
