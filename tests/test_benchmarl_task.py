"""The BenchMARL task class (deepcq/benchmarl_task.py). BenchMARL pins torchrl < 0.12, so it is not in
this project's environment: the test runs where it is installed (``make benchmarl``'s environment:
``.venv-benchmarl/bin/python -m pytest tests/test_benchmarl_task.py``) and skips here."""

from __future__ import annotations

import pytest

pytest.importorskip("benchmarl")


def test_the_task_builds_every_game_with_benchmarl_s_spec_layout():
    from deepcq.benchmarl_task import GridTask

    for task in GridTask:
        t = task.get_task({"max_steps": 50})
        env = t.get_env_fun(num_envs=3, continuous_actions=False, seed=0, device="cpu")()
        n = env.n_agents
        assert t.group_map(env) == {"agents": [f"agent_{i}" for i in range(n)]}
        assert t.observation_spec(env)["agents", "observation"].shape == (n, env.n_states)
        assert t.action_spec(env)["agents", "action"].shape == (n,)
        assert t.max_steps(env) == 50
        rollout = t.get_reward_sum_transform(env)
        assert ("agents", "episode_reward") in rollout.out_keys


def test_a_short_iql_experiment_runs(tmp_path):
    from deepcq.benchmarl_task import main

    assert main(["--frames", "1000", "--max-steps", "20", "--out", str(tmp_path)]) == 0
    assert any(tmp_path.rglob("*.csv"))
