"""The Python API (deepcq/api.py, docs/api.md): train, load_run, load_policy, and the mlp checkpoints'
architecture."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

import deepcq
from deepcq import api
from deepcq.runs import run as runmod

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(experiment="quick", trials=1, episodes=50, prelearn={"episodes": 200}, progress=False)


def docs_example() -> str:
    """The code block of docs/api.md's "Example" section."""
    text = (ROOT / "docs" / "api.md").read_text()
    section = text.split("## Example", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1, "docs/api.md's Example has one python block"
    return blocks[0]


def test_the_docs_example_runs_and_its_policy_rolls_out_as_evaluate_does(tmp_path, monkeypatch):
    """docs/api.md's example, as written; its greedy rollout in the PettingZoo env ends before
    max_steps, and takes the same actions as deepcq.viewers.evaluate's greedy rollout of the tables."""
    from deepcq.viewers.evaluate import greedy_rollout, make_env

    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(docs_example(), "docs/api.md", "exec"), scope)
    run = scope["run"]
    assert run.path == Path("runs/gpcq-demo") and run.complete and run.config["episodes"] == 50
    assert np.array_equal(scope["steps"], runmod.load_records(tmp_path / "runs/gpcq-demo", 0)["steps"])
    assert np.allclose(scope["run"].curve(10), scope["steps"].reshape(5, 10).mean(1))
    game = run.game()
    roll = greedy_rollout(game, runmod.load_tables(run.path, 0), make_env(run.config, game))
    assert roll.done and scope["greedy_steps"] == roll.steps < run.config["max_steps"]
    # the same actions step by step, and the same augmented pairs acted on
    policy, env = scope["policy"], run.make_env()
    obs, _ = env.reset(seed=0)
    for t in range(roll.steps):
        actions = policy(obs)
        assert [actions[a] for a in env.agents] == [int(roll.actions[t, i]) for i, a in enumerate(env.possible_agents)
                                                    if a in env.agents]
        for i, a in enumerate(env.possible_agents):
            if a in actions:
                m = policy.matched[a]
                assert (m is not None) == bool(roll.used_aug[t, i]) and (m is None or m[1] == roll.matched[t, i])
        obs, *_ = env.step(actions)


def test_train_uses_the_cli_s_run_directory_and_writes_hydra_s_files(tmp_path, monkeypatch):
    """No run_dir: the directory is the composed config's hydra.run.dir (whatever its naming scheme),
    relative to the current directory; .hydra/ holds what Hydra writes for a CLI run."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    monkeypatch.chdir(tmp_path)
    given = dict(TINY, epsilon=0.2, **{"rewards.collision": -5.0})
    strings = api.overrides(method="gcq", env="tunnel_to_goal", backend="tabular", **given)
    assert strings == ["method=gcq", "env=tunnel_to_goal", "backend=tabular", "experiment=quick", "trials=1",
                       "episodes=50", "prelearn.episodes=200", "progress=false", "epsilon=0.2",
                       "rewards.collision=-5.0"]
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        full = compose(config_name="config", overrides=strings, return_hydra_config=True)
    run = deepcq.train("gcq", **given)
    assert run.path == (tmp_path / str(full.hydra.run.dir)) and run.complete
    assert run.config["epsilon"] == 0.2 and run.config["rewards"]["collision"] == -5.0
    assert yaml.safe_load((run.path / ".hydra" / "overrides.yaml").read_text()) == strings
    hydra_cfg = OmegaConf.load(run.path / ".hydra" / "config.yaml")
    assert OmegaConf.to_container(hydra_cfg, resolve=True) == run.config
    assert OmegaConf.load(run.path / ".hydra" / "hydra.yaml").hydra.runtime.output_dir == str(run.path)


@pytest.mark.parametrize("settings, cli, expected", [
    ({"epsilonn": 0.1}, "epsilonn=0.1", "unknown config key 'epsilonn'"),
    ({"backend.lr": 0.1}, "backend.lr=0.1", "unknown config key 'backend.lr'; allowed keys of backend: name"),
    ({"method": "gpcqq"}, "method=gpcqq", "gpcqq"),
    ({"seed": "abc"}, "seed=abc", "seed"),
    ({"epsilon": 1.5}, "epsilon=1.5", "epsilon"),
])
def test_bad_settings_raise_the_cli_s_one_line(settings, cli, expected, cli_error):
    with pytest.raises(deepcq.ConfigError) as info:
        deepcq.train(**settings)
    message = str(info.value)
    assert expected in message and "\n" not in message
    assert f"error: {message}" == cli_error(cli)


@pytest.mark.parametrize("settings, expected", [
    ({"epsilon": object()}, "a setting's value must be"),
    ({"hydra.run.dir": "x"}, "run_dir="),
    ({"bad key": 1}, "bad setting name 'bad key'"),
])
def test_values_hydra_cannot_take_are_refused_in_one_line(settings, expected):
    with pytest.raises(deepcq.ConfigError, match=re.escape(expected)):
        deepcq.train(**settings)


def test_import_deepcq_stays_light():
    """The API's names are there, but neither deepcq.api nor torch is imported until one is used."""
    import subprocess
    import sys

    code = ("import sys, deepcq; assert callable(deepcq.__dict__.get('__getattr__')) and 'train' in dir(deepcq); "
            "print(sorted(m for m in ('deepcq.api', 'torch') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_python_values_become_overrides_hydra_reads_back_as_given():
    strings = api.overrides(env={"name": "pursuit", "pattern": 3}, backend={"name": "mlp", "hidden": (32, 16)},
                            cache_dir="/tmp/a b", **{"env.name": "it's ${x}", "seed": np.int64(2), "episodes": None})
    assert strings == ["env=pursuit", "env.pattern=3", "backend=mlp", "backend.hidden=[32,16]", "cache_dir='/tmp/a b'",
                       "env.name='it\\'s \\${x}'", "seed=2", "episodes=null"]
    full, plain = api.compose(["env=pursuit", *strings])
    assert plain["env"]["name"] == "it's ${x}" and plain["backend"]["hidden"] == [32, 16] and plain["seed"] == 2


def test_configs_missing_next_to_the_package_is_said_in_one_line(monkeypatch, tmp_path):
    monkeypatch.setattr(deepcq, "__file__", str(tmp_path / "site-packages" / "deepcq" / "__init__.py"))
    with pytest.raises(deepcq.ConfigError, match="no configs/config.yaml next to the deepcq package"):
        deepcq.train()


def test_load_run_refuses_what_is_not_a_run_and_flags_an_unfinished_one(tmp_path):
    with pytest.raises(deepcq.ConfigError, match="is not a run directory"):
        deepcq.load_run(tmp_path)
    run = deepcq.train(run_dir=tmp_path / "r", cache_dir=str(tmp_path / "cache"), **TINY)
    with pytest.raises(deepcq.ConfigError, match="trial 3 of .* has no records; finished trials: 0"):
        run.records(3)
    (run.path / "summary.json").unlink()  # as a run that has not ended
    unfinished = deepcq.load_run(run.path)
    assert not unfinished.complete and unfinished.summary == {} and unfinished.trial_ids == [0]
    assert set(unfinished.records(0)) >= {"steps", "truncated", "collisions", "returns", "augmented"}


def test_a_policy_acts_on_an_augmented_pair_with_a_finished_partner():
    """Hand-made tables: agent 1's pair (s_k=0, s_l=5) is augmented; it acts on it whether agent 2 is
    observed or has finished on state 5 (remembered), and on Q_k otherwise."""
    from deepcq.envs.game import maze_game

    game = maze_game("tunnel_to_goal")
    q = np.zeros((2, game.n_states, 4))
    q[:, :, 1] = 1.0  # Q_k: down
    pairs = np.array([[0, 0, 5, 0, 0]])
    aug_q = np.array([[0.0, 0.0, 0.0, 2.0]])  # Q_aug: up
    policy = api.Policy(None, 0, game, api._cq_chooser(q, pairs, aug_q), "hand-made")
    assert policy({"agent_1": 0, "agent_2": 5}) == {"agent_1": 3, "agent_2": 1}
    assert policy.matched == {"agent_1": ("agent_2", 5), "agent_2": None}
    assert policy({"agent_1": 0}) == {"agent_1": 3}  # agent_2 finished on state 5
    assert policy({"agent_1": 0, "agent_2": 6}) == {"agent_1": 1, "agent_2": 1}
    with pytest.raises(ValueError, match="unknown agent 'agent_3'"):
        policy({"agent_3": 0})
    with pytest.raises(ValueError, match=r"local state in 0\.\.24"):
        policy({"agent_1": 99, "agent_2": 0})
    fresh = api.Policy(None, 0, game, api._cq_chooser(q, pairs, aug_q), "hand-made")
    with pytest.raises(ValueError, match="no observation yet of agent_2"):
        fresh({"agent_1": 0})


MLP_TINY = dict(backend={"name": "mlp", "hidden": [32]}, experiment="quick", trials=1, episodes=10,
                prelearn={"episodes": 100}, max_steps=60, progress=False)


def plain(x) -> bool:
    """Only the types ``torch.load(weights_only=True)`` reads back as themselves."""
    if isinstance(x, dict):
        return all(isinstance(k, str) and plain(v) for k, v in x.items())
    if isinstance(x, list):
        return all(map(plain, x))
    return isinstance(x, (int, float, str, bool, type(None)))


def test_an_mlp_run_s_checkpoint_rebuilds_its_networks_and_its_policy_acts(tmp_path):
    """A JSQ mlp run: the .pt loads with weights_only, its architecture is plain Python, the networks
    rebuilt from it give the values the checkpoint tabulated, and the policy acts on them in the run's env."""
    import torch

    from deepcq.neural.checkpoint import networks

    run = deepcq.train("jsq", run_dir=tmp_path / "jsq", cache_dir=str(tmp_path / "cache"), **MLP_TINY)
    saved = torch.load(run.path / "trials" / "trial_000.pt", weights_only=True)
    arch = saved["architecture"]
    S = run.game().n_states
    assert plain(arch) and arch["method"] == "jsq" and arch["n_agents"] == 2 and arch["n_states"] == S
    assert arch["nets"]["sizes"] == [2 * S, 32, 4] and arch["backend"]["hidden"] == [32]
    nets = networks(saved, arch)["nets"]
    eye, codes = torch.eye(S), torch.arange(S * S)
    with torch.no_grad():  # each agent's network on the joint state (both agents' one-hots), code s_1 + S s_2
        values = torch.stack([net(torch.cat([eye[codes % S], eye[codes // S]], dim=1)) for net in nets])
    assert torch.allclose(values, saved["q"], atol=1e-5)
    policy = deepcq.load_policy(run.path)
    env = policy.env()
    obs, _ = env.reset(seed=0)
    s = env.local_states()
    want = [int(np.argmax(saved["q"][k, s[0] + S * s[1]])) for k in range(2)]
    assert list(policy(obs).values()) == want
    while env.agents:
        obs, *_ = env.step(policy(obs))


def test_cq_networks_rebuilt_from_a_checkpoint_give_its_values(tmp_path):
    """A GPCQwU mlp trial with a pair opened by hand, saved as the backend saves it: the rebuilt Q_k
    networks give its q, the rebuilt augmented trunks plus their offsets its aug_q, and the file loads
    with weights_only."""
    import dataclasses

    import torch

    from deepcq.backends import get_backend
    from deepcq.envs.game import maze_game
    from deepcq.methods import get_method
    from deepcq.neural import MLPConfig, build_cq
    from deepcq.neural.checkpoint import networks
    from deepcq.params import Params, Prelearn
    from deepcq.prelearning import prelearn

    game = maze_game("tunnel_to_goal", max_steps=150)
    params = Params(prelearn=Prelearn(episodes=200))
    config = MLPConfig(prelearn_episodes=20, warmup=32, batch_size=32, hidden=(16, 8))
    learner, _ = build_cq(game, get_method("gpcqwu"), params, 0, config, pre=prelearn(game, params.prelearn, 0))
    learner.open_pair(0, 3, 7)
    [(_, result)] = list(learner.train(20))
    cfg = {"method": {"name": "gpcqwu"}, "backend": {"name": "mlp", **dataclasses.asdict(config)},
           "env": {"name": "tunnel_to_goal", "kind": "maze", "layout": "tunnel_to_goal"}, "max_steps": 150}
    (tmp_path / "trials").mkdir()
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    get_backend("mlp").write_trial(runmod.trial_path(tmp_path, 0), {"steps": result.steps}, result.tables)
    saved = torch.load(tmp_path / "trials" / "trial_000.pt", weights_only=True)
    arch = saved["architecture"]
    assert plain(arch) and arch["aug_nets"]["sizes"] == [2 * game.n_states, 16, 8, 4]
    nets = networks(saved, arch)
    eye = torch.eye(game.n_states)
    with torch.no_grad():
        q = torch.stack([net(eye) for net in nets["q_nets"]])
        pairs = saved["aug_pairs"].tolist()
        aug = torch.stack([nets["aug_nets"][k](torch.cat([eye[sk], eye[sl]])) for k, sk, sl, *_ in pairs])
    assert [0, 3, 7] in [p[:3] for p in pairs]
    assert torch.allclose(q, saved["q"], atol=1e-5)
    assert torch.allclose(aug + saved["aug_offsets"], saved["aug_q"], atol=1e-5)


def test_a_deep_policy_acts_greedily_on_its_rebuilt_q_network(tmp_path):
    """An IQL trial's networks as the deep learner saves them: load_policy rebuilds TorchRL's
    MultiAgentMLP from the checkpoint alone and acts greedily on its values."""
    import torch

    from deepcq.backends import get_backend
    from deepcq.envs.torchrl_env import GROUP, GridTorchEnv
    from deepcq.neural.marl import AgentInput, build

    full, plain_cfg = api.compose(api.overrides(method="iql", backend="mlp", experiment="quick", trials=1))
    game = runmod.make_game(plain_cfg["env"], plain_cfg["max_steps"])
    deep = runmod.get_backend("mlp").check(plain_cfg).deep
    spec = GridTorchEnv(game, batch_size=1, seed=[0]).full_action_spec[GROUP, "action"]
    parts = build("iql", game.n_agents, game.n_states, spec, deep, 10, seeds=[0])
    (tmp_path / "trials").mkdir()
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(plain_cfg))
    records = {"steps": np.array([5]), "truncated": np.array([False]), "collisions": np.array([0]),
               "returns": np.zeros((1, 2)), "augmented": np.zeros((1, 2), np.int64), "wall_s": np.array(0.0)}
    get_backend("mlp").write_trial(runmod.trial_path(tmp_path, 0), records, parts.tables(0))
    policy = deepcq.load_policy(tmp_path)
    encode = AgentInput(game.n_agents, game.n_states, with_index=deep.share_params)
    for states in ([0, 1], [4, 9], [12, 3]):
        with torch.no_grad():
            values = parts.q_net(encode(torch.tensor([states])))[0]
        assert policy({"agent_1": states[0], "agent_2": states[1]}) == \
            {"agent_1": int(values[0].argmax()), "agent_2": int(values[1].argmax())}
