"""Generated maze games: structure, determinism, goal modes, limits, PettingZoo contract, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from deepcq.envs.generated import MAX_AGENTS, MAX_SIZE, generated_game, generated_layout, parallel_env
from deepcq.envs.grid_env import GridParallelEnv
from deepcq.envs.solve import distances_from, lower_bound_steps, min_joint_steps
from deepcq.runs.run import make_game

ROOT = Path(__file__).resolve().parents[1]
CASES = [(8, 2, "swap", 0), (8, 3, "shared", 1), (16, 4, "swap", 2), (32, 8, "shared", 3), (32, 16, "swap", 4),
         (64, 8, "swap", 0), (128, 2, "shared", 5)]


@pytest.mark.parametrize("size, n, mode, seed", CASES)
def test_generated_games_are_connected_with_distinct_starts_and_valid_goals(size, n, mode, seed):
    g = generated_game(size, n, seed, mode)
    assert g.free.shape == (size, size) and g.n_agents == n and g.kind == "maze"
    assert (distances_from(g, 0) >= 0).all()  # every free cell reachable from every other
    starts, goals = g.starts.tolist(), g.goals.tolist()
    assert len(set(starts)) == n and all(s != t for s, t in zip(starts, goals))
    if mode == "swap":
        assert goals == starts[1:] + starts[:1]  # agent k's goal is agent k+1's start
    else:
        assert len(set(goals)) == 1 and goals[0] not in starts
    assert lower_bound_steps(g) > 0
    # bottlenecks: some free cells have exactly two free neighbours in a line (corridor cells)
    deg = (g.nbr != np.arange(g.n_cells)[:, None]).sum(axis=1)
    assert (deg <= 2).any() and g.n_cells < size * size


@pytest.mark.parametrize("size, n, mode, seed", [(8, 2, "swap", s) for s in range(4)] + [(8, 2, "shared", 0), (8, 3, "swap", 1)])
def test_small_generated_games_are_solvable(size, n, mode, seed):
    g = generated_game(size, n, seed, mode)
    assert min_joint_steps(g) >= lower_bound_steps(g) > 0


def test_same_seed_same_game_different_seeds_differ():
    a, b = generated_game(32, 4, 7, "swap"), generated_game(32, 4, 7, "swap")
    for f in ("free", "nbr", "starts", "goals", "rewards"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    c = generated_game(32, 4, 8, "swap")
    assert not np.array_equal(a.free, c.free)
    # the maze depends on (seed, size) only: more agents, same walls
    assert np.array_equal(generated_game(32, 8, 7, "shared").free, a.free)


def test_sizes_and_agent_limits():
    assert generated_game(MAX_SIZE // 2, MAX_AGENTS, 0).n_agents == MAX_AGENTS  # 128 x 128, 64 agents
    assert generated_game(4, 2, 0).free.shape == (4, 4)


@pytest.mark.parametrize("kw, text", [
    (dict(size=3), "size must be an integer in 4..256, got 3"),
    (dict(size=300), "size must be an integer in 4..256, got 300"),
    (dict(size=16.5), "size must be an integer in 4..256, got 16.5"),
    (dict(n_agents=0), "n_agents must be an integer in 2..64, got 0"),
    (dict(n_agents=65), "n_agents must be an integer in 2..64, got 65"),
    (dict(goal_mode="ring"), "unknown goal_mode 'ring'; allowed: swap, shared"),
    (dict(seed=-1), "seed must be an integer >= 0, got -1"),
    (dict(size=4, n_agents=16), "size 4 is too small for 16 agents"),
    (dict(loops=2.0), "loops must be in [0, 1], got 2.0"),
])
def test_bad_values_raise_one_line(kw, text):
    with pytest.raises(ValueError) as info:
        generated_game(**kw)
    msg = str(info.value)
    assert text in msg and "\n" not in msg


def test_parallel_api_and_ansi_render():
    parallel_api_test(parallel_env(12, 3, 0, "swap", max_steps=200), num_cycles=300)
    env = GridParallelEnv(generated_game(32, 16, 0, "swap"), render_mode="ansi")
    env.reset(seed=0)
    text = env.render()
    rows = text.splitlines()
    assert len(rows) == 32 and all(len(r) == 32 for r in rows)
    labels = "123456789ABCDEFH"  # agents 10.. are letters (never G/g/T, the goal and target marks)
    assert all(text.count(ch) == 1 for ch in labels)
    env = parallel_env(16, 2, 0, "shared", render_mode="ansi")
    env.reset()
    assert env.render().count("G") == 1


def test_make_game_dispatches_and_layout_names():
    g = make_game({"name": "generated", "kind": "generated", "size": 16, "n_agents": 3, "seed": 2, "goal_mode": "shared"})
    assert g.name == "generated-16x16-3a-shared-s2" == generated_layout(16, 3, 2, "shared").name
    with pytest.raises(TypeError, match="unexpected keyword"):
        make_game({"kind": "generated", "sise": 16})


def _train(tmp_path, *overrides):
    cmd = [sys.executable, "train.py", f"hydra.run.dir={tmp_path}", f"cache_dir={tmp_path / 'cache'}", "progress=false",
           "experiment=quick", "trials=1", *overrides]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_cli_trains_on_a_generated_game_and_names_the_run(tmp_path):
    proc = _train(tmp_path, "env=generated", "env.size=16", "env.n_agents=3", "env.seed=1", "method=gpcq",
                  "episodes=20", "prelearn.episodes=300", "max_steps=500")
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["env"] == "generated-16x16-3a-swap-s1" and summary["n_agents"] == 3
    assert len((tmp_path / "episodes.csv").read_text().splitlines()) == 21


def test_cli_rejects_bad_generated_values_in_one_line(tmp_path):
    proc = _train(tmp_path, "env=generated", "env.size=3")
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: generated game: size must be an integer in 4..256, got 3"


def test_default_run_dir_names_size_agents_and_seed():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose(config_name="config", overrides=["env=generated", "env.size=64", "env.n_agents=8", "env.seed=3"],
                      return_hydra_config=True)
        assert OmegaConf.to_container(cfg.env, resolve=True)["name"] == "generated-64x64-8a-swap-s3"
        cfg = compose(config_name="config", overrides=["env=pursuit_large", "env.size=15"])
        assert OmegaConf.to_container(cfg.env, resolve=True)["name"] == "pursuit-15x15-3a"
