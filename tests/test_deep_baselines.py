"""The deep family (iql, vdn, qmix) on the mlp backend: outputs, determinism and resume, the masking of
finished agents, learning on TunnelToGoal, and one-line refusals (docs/deep_baselines_methods.md)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict

from deepcq.runs import run as runmod
from deepcq.methods import DEEP, get_method

ROOT = Path(__file__).resolve().parents[1]
A = "agents"
#: tiny networks and few copies: a trial of a few episodes takes a second or two
TINY = ("backend=mlp", "env=tunnel_to_goal", "experiment=quick", "trials=2", "episodes=6", "max_steps=60",
        "backend.deep.envs=4", "backend.deep.hidden=[16]", "backend.deep.batch_size=16",
        "backend.deep.steps_per_batch=4", "backend.deep.updates_per_batch=1", "backend.deep.mixer_embed_dim=4",
        "backend.deep.frames=null", "progress=false")


def config(*overrides: str) -> dict:
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)


def run(tmp_path: Path, name: str, *overrides: str) -> dict:
    return runmod.run(config(*TINY, *overrides, f"cache_dir={tmp_path / 'cache'}"), tmp_path / name,
                      log=lambda *_: None)


def train(run_dir: Path, *overrides: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "train.py", f"hydra.run.dir={run_dir}", "progress=false", *overrides]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("method", DEEP)
def test_each_deep_method_trains_and_writes_what_every_method_writes(tmp_path, method):
    summary = run(tmp_path, method, f"method={method}")
    out = tmp_path / method
    assert summary["method"] == method and summary["backend"] == "mlp" and summary["complete"]
    assert summary["episodes"] == 6 and summary["trials_done"] == 2 and not any(summary["switches"].values())
    lines = (out / "episodes.csv").read_text().splitlines()
    assert lines[0].startswith("trial,episode,steps,truncated,collisions,return_agent_1,return_agent_2")
    assert len(lines) == 1 + 2 * 6
    rec = runmod.load_records(out, 0)
    assert ((rec["steps"] >= 1) & (rec["steps"] <= 60)).all()
    assert (rec["steps"][rec["truncated"]] == 60).all() and (rec["augmented"] == 0).all()
    # every step costs each playing agent at least the move reward (-1): a return is at most -1
    assert (rec["returns"] <= -1).all() and (rec["returns"] >= -60 * 11).all()
    saved = torch.load(out / "trials" / "trial_001.pt", weights_only=True)
    assert set(saved) >= {"q_net", "frames", "updates", "epsilon"} and ("mixer" in saved) == (method == "qmix")
    assert all(isinstance(v, torch.Tensor) for v in saved["q_net"].values())
    assert int(saved["frames"]) >= int(rec["steps"].sum())  # every recorded step is a frame of one copy


def test_same_seed_same_records_and_resume_keeps_finished_trials(tmp_path):
    run(tmp_path, "a", "method=qmix", "seed=3")
    run(tmp_path, "b", "method=qmix", "seed=3")
    a, b = (tmp_path / "a" / "episodes.csv").read_bytes(), (tmp_path / "b" / "episodes.csv").read_bytes()
    assert a == b
    run(tmp_path, "c", "method=qmix", "seed=4")
    assert (tmp_path / "c" / "episodes.csv").read_bytes() != a
    kept = tmp_path / "a" / "trials" / "trial_000.npz"
    stamp = kept.stat().st_mtime_ns
    for p in (tmp_path / "a" / "trials").glob("trial_001.*"):
        p.unlink()
    run(tmp_path, "a", "method=qmix", "seed=3", "resume=true")
    assert kept.stat().st_mtime_ns == stamp  # trial 0 was kept, not rerun
    assert (tmp_path / "a" / "episodes.csv").read_bytes() == a


def test_a_frame_budget_spends_its_frames_and_keeps_the_last_episodes(tmp_path):
    common = ("method=iql", "trials=1", "backend.deep.anneal=500")  # epsilon in frames in all three runs
    run(tmp_path, "episodes", *common)
    run(tmp_path, "frames", *common, "backend.deep.frames=2000")
    run(tmp_path, "last", *common, "backend.deep.frames=2000", "episodes=1")
    first, last6, last1 = (runmod.load_records(tmp_path / d, 0) for d in ("episodes", "frames", "last"))
    saved = torch.load(tmp_path / "frames" / "trials" / "trial_000.pt", weights_only=True)
    assert len(last6["steps"]) == 6 and int(saved["frames"]) >= 2000
    # one trajectory: the episode budget keeps its first 6 episodes, the frame budget its last ones
    assert last6["steps"][-1] == last1["steps"][-1] and np.array_equal(last6["returns"][-1:], last1["returns"])
    assert not np.array_equal(first["returns"], last6["returns"])


# -- trials trained together (backend.batch_trials) -----------------------------------------------


@pytest.mark.parametrize("method", DEEP)
def test_a_trial_does_not_depend_on_the_batch_it_is_trained_in(tmp_path, method):
    """Seeds 3 and 4 trained together, and each alone, give the same records and networks: each trial
    has its own networks, copies, replay, epsilon schedule and exploration stream, its own loss mean and
    gradient clip (docs/deep_baselines_methods.md, "Trials together")."""
    together = run(tmp_path, "both", f"method={method}", "seed=3", "backend.batch_trials=2")
    alone = run(tmp_path, "alone", f"method={method}", "seed=3", "backend.batch_trials=1")
    assert together["complete"] and alone["complete"]
    assert (tmp_path / "both" / "episodes.csv").read_bytes() == (tmp_path / "alone" / "episodes.csv").read_bytes()
    for i in (0, 1):
        a = torch.load(tmp_path / "both" / "trials" / f"trial_00{i}.pt", weights_only=True)
        b = torch.load(tmp_path / "alone" / "trials" / f"trial_00{i}.pt", weights_only=True)
        assert a.keys() == b.keys() and all(torch.equal(x, b["q_net"][k]) for k, x in a["q_net"].items())
    r0, r1 = (runmod.load_records(tmp_path / "both", i) for i in (0, 1))
    assert not np.array_equal(r0["returns"], r1["returns"])  # two trials, not one twice
    # a batched trial's checkpoint is one network's state dict (TorchRL's MultiAgentMLP)
    from torchrl.modules import MultiAgentMLP

    from deepcq.envs.game import maze_game

    game = maze_game("tunnel_to_goal")
    net = MultiAgentMLP(game.n_states + game.n_agents, 4, game.n_agents, centralized=False, share_params=True,
                        num_cells=[16], activation_class=torch.nn.Tanh)
    net.load_state_dict(a["q_net"])


def test_trials_of_a_batch_keep_their_own_frame_budgets(tmp_path):
    """With ``frames: cq`` each trial's budget is tabular GPCQ's frames with its seed; a trial of a
    batch stops at its own (its records and frames are those of then)."""
    from deepcq.envs.game import maze_game
    from deepcq.neural import MLPConfig, run_deep_batch
    from deepcq.neural.config import DeepConfig
    from deepcq.neural.marl_trial import cq_frames
    from deepcq.params import Params, Prelearn

    game = maze_game("tunnel_to_goal", max_steps=60)
    params = Params(episodes=6, prelearn=Prelearn(episodes=8))
    deep = DeepConfig(envs=4, hidden=(16,), batch_size=16, updates_per_batch=1, mixer_embed_dim=4, frames="cq")
    budgets = [cq_frames(game, params, s) for s in (0, 1)]
    assert budgets[0] != budgets[1]
    got = dict(run_deep_batch(game, get_method("vdn"), params, [0, 1], MLPConfig(deep=deep), episodes=3))
    for s in (0, 1):
        spent = int(got[s].tables["frames"])
        assert budgets[s] <= spent < budgets[s] + 16 and len(got[s].steps) == 3
        assert int(got[s].tables["budget"]) == int(got[s].tables["fair_frames"]) == budgets[s]
    # frames_cap cuts the larger budget only, and each checkpoint keeps the fair one beside it
    cap = min(budgets) + 40
    capped = dict(run_deep_batch(game, get_method("vdn"), params, [0, 1],
                                 MLPConfig(deep=dataclasses.replace(deep, frames_cap=cap)), episodes=3))
    for s in (0, 1):
        assert int(capped[s].tables["budget"]) == min(budgets[s], cap)
        assert int(capped[s].tables["fair_frames"]) == budgets[s]
        assert min(budgets[s], cap) <= int(capped[s].tables["frames"]) < min(budgets[s], cap) + 16
    small = budgets.index(min(budgets))
    assert (capped[small].steps == got[small].steps).all()  # an uncut budget trains as before


def test_episodes_are_recorded_over_the_copies_in_the_order_they_finish():
    from deepcq.neural.marl_trial import EpisodeLog

    B, T, n = 2, 3, 2
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    done[1, 0] = done[0, 2] = done[1, 2] = True
    reward = -torch.ones(B, T, n, 1)
    collisions = torch.zeros(B, T, n, dtype=torch.bool)
    collisions[0, 1, 1] = True
    nxt = TensorDict({A: TensorDict({"reward": reward, "collisions": collisions}, [B, T, n]), "done": done,
                      "truncated": torch.zeros(B, T, 1, dtype=torch.bool)}, [B, T])
    log = EpisodeLog(B, n)
    assert log.add(TensorDict({"next": nxt}, [B, T])) == 3
    # copy 1 after 1 step, then copies 0 and 1 on the third step (3 and 2 steps), in copy order
    assert [(r[0], r[2]) for r in log.records] == [(1, 0), (3, 1), (2, 0)]
    assert log.records[1][3] == [-3.0, -3.0]
    # the frames spent (over both copies) when each finished: after step 1, then after step 3
    assert log.frames == [2, 6, 6] and log.curve()["curve_steps"].tolist() == [1, 3, 2]


# -- finished agents: neither in the mix nor in the target -----------------------------------------


def _parts(method: str):
    from deepcq.envs.game import maze_game
    from deepcq.envs.torchrl_env import GridTorchEnv
    from deepcq.neural.config import DeepConfig
    from deepcq.neural.marl import build

    torch.manual_seed(0)
    game = maze_game("tunnel_to_goal")
    env = GridTorchEnv(game, batch_size=1)
    deep = DeepConfig(hidden=(16,), mixer_embed_dim=4)
    return game, build(method, game.n_agents, game.n_states, env.full_action_spec[A, "action"], deep, 100)


def _batch(game, agent2_done_now: bool, agent2_done_next: bool, N: int = 8) -> TensorDict:
    """``N`` transitions in which agent 1 plays from random cells and agent 2 is on the goal (finished)
    now and/or after the step, or plays from (and to) cells next to it."""
    g = torch.Generator().manual_seed(1)
    S, goal = game.n_states, int(game.goals[1])
    near = [s for s in range(S) if s != goal]
    pick = lambda: torch.tensor(near)[torch.randint(len(near), (N,), generator=g)]  # noqa: E731
    s1, s1n = pick(), pick()
    s2 = torch.full((N,), goal) if agent2_done_now else pick()
    s2n = torch.full((N,), goal) if agent2_done_next else pick()
    term = torch.stack([torch.zeros(N, dtype=torch.bool), torch.full((N,), agent2_done_now)], 1).unsqueeze(-1)
    term_n = torch.stack([torch.zeros(N, dtype=torch.bool), torch.full((N,), agent2_done_next)], 1).unsqueeze(-1)
    reward = torch.stack([torch.full((N,), -1.0), torch.full((N,), 0.0 if agent2_done_now else -1.0)], 1)
    no = torch.zeros(N, 1, dtype=torch.bool)
    return TensorDict({
        A: TensorDict({"state_index": torch.stack([s1, s2], 1), "terminated": term,
                       "action": torch.randint(4, (N, 2), generator=g)}, [N, 2]),
        "terminated": no,
        "next": TensorDict({
            A: TensorDict({"state_index": torch.stack([s1n, s2n], 1), "terminated": term_n, "done": term_n,
                           "reward": reward.unsqueeze(-1)}, [N, 2]),
            "reward": reward.sum(1, keepdim=True), "done": no, "terminated": no}, [N]),
    }, [N])


def _perturbed_on_goal(parts, goal: int, value: float):
    """A hook that adds ``value`` to agent 2's action values wherever it stands on ``goal``, in the
    online and the target network alike (TorchRL's losses run the same module with either weights)."""

    def hook(module, inputs, output):
        on_goal = inputs[0][..., 1, goal] == 1
        out = output.clone()
        out[..., 1, :] = torch.where(on_goal.unsqueeze(-1), out[..., 1, :] + value, out[..., 1, :])
        return out

    return parts.q_net.register_forward_hook(hook)


@pytest.mark.parametrize("method", DEEP)
@pytest.mark.parametrize("now", [True, False], ids=["finished-before", "finishes-on-the-step"])
def test_a_finished_agents_network_output_changes_neither_loss_nor_mixed_value(method, now):
    game, parts = _parts(method)
    goal = int(game.goals[1])
    batch = _batch(game, agent2_done_now=now, agent2_done_next=True)
    with torch.no_grad():
        loss, mixed = parts.loss_value(batch.clone()), parts.team_value(batch.clone())
        for value in (1e3, float("nan")):
            handle = _perturbed_on_goal(parts, goal, value)
            try:
                assert torch.equal(parts.loss_value(batch.clone()), loss)
                assert torch.equal(parts.team_value(batch.clone()), mixed)
            finally:
                handle.remove()
        # the same change where agent 2 stands on the goal cell without having finished changes the loss
        playing = batch.clone()
        for key in ((A, "terminated"), ("next", A, "terminated"), ("next", A, "done")):
            playing[key][:, 1] = False
        base = parts.loss_value(playing.clone())
        handle = _perturbed_on_goal(parts, goal, 1e3)
        try:
            assert not torch.equal(parts.loss_value(playing.clone()), base)
        finally:
            handle.remove()


def test_finished_agents_enter_the_vdn_sum_and_the_mixer_as_zero():
    for method in ("vdn", "qmix"):
        game, parts = _parts(method)
        batch = _batch(game, agent2_done_now=True, agent2_done_next=True)
        with torch.no_grad():
            out = parts.policy(batch.clone())
            team = parts.team_value(batch.clone())
        assert (out[A, "chosen_action_value"][:, 1] == 0).all() and (out[A, "action_value"][:, 1] == 0).all()
        assert (out[A, "chosen_action_value"][:, 0] != 0).all()
        if method == "vdn":  # the sum of the agents' chosen values: agent 1's alone
            assert torch.equal(team, out[A, "chosen_action_value"][:, 0])


# -- learning --------------------------------------------------------------------------------------


#: random actions on TunnelToGoal under a 500-step cap: 411 joint steps per episode on average (5,000
#: episodes, 55 % of them capped; measured with deepcq.envs.torchrl_env and torch.randint actions)
RANDOM_STEPS = 411


def test_iql_learns_tunnel_to_goal(tmp_path):
    """400 IQL episodes end far below a random policy's steps per episode.

    Measured (2-core build machine, 11-13 s): the last 100 episodes averaged 32.1 steps with seed 0 (the
    optimum is 11), 26.1 and 23.2 with seeds 1 and 2; one network per agent here
    (docs/deep_baselines_methods.md, "Measured")."""
    runmod.run(config("method=iql", "backend=mlp", "env=tunnel_to_goal", "trials=1", "episodes=400",
                      "max_steps=500", "backend.deep.share_params=false", "backend.deep.frames=null", "progress=false",
                      f"cache_dir={tmp_path / 'c'}"), tmp_path / "iql", log=lambda *_: None)
    steps = runmod.load_records(tmp_path / "iql", 0)["steps"]
    assert float(steps[:50].mean()) > RANDOM_STEPS / 3  # it starts near a random walk ...
    assert float(steps[-100:].mean()) < RANDOM_STEPS / 3  # ... and ends far below one


# -- refusals --------------------------------------------------------------------------------------


def test_tabular_refuses_the_deep_methods_in_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "run"
    proc = train(out, "method=qmix", "backend=tabular", "experiment=quick")
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    assert err[0] == ("error: method qmix runs on backend mlp only (backend=mlp); backend tabular runs: "
                      "independent, jsq, jsaq, cq, gcq, pcq, gpcq, gpcqbd, gpcqwu")
    assert not out.exists()


@pytest.mark.parametrize("override, expected", [
    ("backend.deep.envs=0", "error: backend.deep.envs must be a positive integer, got 0"),
    ("backend.deep.mixer_width=8", "error: unknown config key 'backend.deep.mixer_width'; allowed keys of "
                                   "backend.deep: activation, adam_eps,"),
])
def test_bad_deep_settings_fail_in_one_line_from_the_cli(tmp_path, cli_error, override, expected):
    out = tmp_path / "run"
    line = cli_error(f"hydra.run.dir={out}", "method=qmix", "backend=mlp", "experiment=quick", override)
    assert line.startswith(expected)
    assert not out.exists()


@pytest.mark.parametrize("deep, expected", [
    ({"envs": 0}, "backend.deep.envs must be a positive integer, got 0"),
    ({"envs": True}, "backend.deep.envs must be an integer, got True"),  # the schema's type
    ({"frames": -5}, "backend.deep.frames must be a positive integer, cq or null, got -5"),
    ({"frames": "gpcq"}, "backend.deep.frames must be a positive integer, cq or null, got 'gpcq'"),
    ({"mixer": "qtran"}, "unknown config key 'backend.deep.mixer'; allowed keys of backend.deep: activation,"),
    ({"mixer_embed_dim": 0}, "backend.deep.mixer_embed_dim must be a positive integer, got 0"),
    ({"loss": "huber"}, "backend.deep.loss must be one of l2, smooth_l1, l1, got 'huber'"),
    ({"eps_init": 1.5}, "backend.deep.eps_init must be a number in [0, 1], got 1.5"),
    ({"hidden": []}, "backend.deep.hidden must be a non-empty list of positive integers, got []"),
    ({"batch_size": 64, "buffer_size": 32}, "backend.deep.buffer_size (32) must be >= backend.deep.batch_size (64)"),
    ("fast", "backend.deep must be a mapping of its settings, got 'fast'"),
])
def test_bad_deep_settings_are_config_errors(deep, expected):
    cfg = config("method=vdn", "backend=mlp", "experiment=quick")
    cfg["backend"]["deep"] = deep if isinstance(deep, str) else {**cfg["backend"]["deep"], **deep}
    with pytest.raises(runmod.ConfigError) as e:
        runmod.check_config(cfg)
    assert str(e.value).startswith(expected) and "\n" not in str(e.value)


def test_the_registry_family_and_budget():
    from deepcq.params import Params

    for name in DEEP:
        m = get_method(name)
        assert m.family == "deep" and not m.prelearns
    assert Params().budget("deep") == 20_000  # as the baselines, until the frame-budget study sets one
    assert json.loads(json.dumps(get_method("qmix").switches())) == {"G": False, "P": False, "BD": False, "wU": False}


def test_the_default_budget_is_the_frames_tabular_gpcq_spends(tmp_path):
    """backend.deep.frames: cq (the default): the trial trains for as many frames as tabular GPCQ spends
    on the game with its seed and the run's protocol, prelearning included (docs/deep_baselines_methods.md,
    "Budget"), to within one collection."""
    from deepcq.neural.marl_trial import cq_frames

    run(tmp_path, "fair", "method=iql", "trials=1", "prelearn.episodes=50", "backend.deep.frames=cq")
    cfg = config(*TINY, "method=iql", "trials=1", "prelearn.episodes=50", "backend.deep.frames=cq")
    game, _, params = runmod.check_config(cfg)
    budget = cq_frames(game, params, 0)
    saved = torch.load(tmp_path / "fair" / "trials" / "trial_000.pt", weights_only=True)
    assert budget > 50 * 2  # the prelearning steps are in it
    assert budget <= int(saved["frames"]) < budget + 4 * 4 + 60 * 4  # one collection, or episodes still to finish


# -- the study: python -m deepcq.deep_baselines ---------------------------------------------------


def test_the_deep_baselines_study_writes_its_page_beside_the_tabular_figures(tmp_path, capsys):
    """A tiny grid: two trials of vdn on pursuit 1 at the fair budget (GPCQ's frames with 10
    prelearning and 8 multi-agent episodes), beside a tabular GPCQ cell; rerun, nothing is redone."""
    from deepcq.studies import deep_baselines as study
    from deepcq.studies.reproduce import main as reproduce

    small = ["prelearn.episodes=10", "episodes=8"]
    assert reproduce(["methods=gpcq", "games=pursuit1", "trials=2", "jobs=1", f"out={tmp_path / 'tab'}", *small]) == 0
    argv = ["methods=vdn", "games=pursuit1", "trials=2", "jobs=1", "episodes=5", f"out={tmp_path / 'out'}",
            f"docs={tmp_path / 'docs'}", f"tabular_from={tmp_path / 'tab'}", *small[:1], "backend.deep.envs=4",
            "backend.deep.hidden=[16]", "backend.deep.batch_size=16", "backend.deep.updates_per_batch=1"]
    assert study.main(argv) == 0
    page = (tmp_path / "docs" / "deep_baselines.md").read_text()
    row = next(line for line in page.splitlines() if line.startswith("| pursuit1 | 4 |"))
    assert "gpcq" in row and "[2]" in row and row.count("not run") == 2  # iql and qmix were not asked for
    assert "python -m deepcq.deep_baselines methods=vdn" in page
    wins = next(line for line in page.splitlines() if line.startswith("| pursuit1 | vdn "))
    assert "[2] | gpcq " in wins and wins.split("|")[-2].strip() in ("deep", "tabular", "tie", "not settled")
    assert (tmp_path / "docs" / "figures" / "deep_pursuit1.png").stat().st_size > 0
    run = study.deep_dir(study.parse_args(argv), "vdn", "pursuit1")  # its own directory: the overrides change results
    assert run.parent == tmp_path / "out" / "pursuit1" and run.name.startswith("vdn-mlp-seed0-")
    saved = torch.load(run / "trials" / "trial_001.pt", weights_only=True)
    assert len(saved["curve_steps"]) == len(saved["curve_frames"]) >= 5
    capsys.readouterr()
    assert study.main(argv) == 0 and "0 runs to do" in capsys.readouterr().out
    assert study.main(["methods=gpcq"]) == 2
    assert "unknown method 'gpcq'; allowed: iql, vdn, qmix" in capsys.readouterr().err


def test_the_page_keeps_an_interrupted_invocation_and_the_games_not_run_yet(tmp_path):
    """An invocation cut off before its end stays on the page's list with the runs it finished, and
    every game asked for has a row even before its runs exist (a partial grid reads as one)."""
    from deepcq.studies import deep_baselines as study

    args = study.parse_args(["games=isr,pursuit2", f"out={tmp_path / 'out'}", f"docs={tmp_path / 'docs'}",
                             f"tabular_from={tmp_path / 'tab'}"])
    entry = study._log(args, None, {"command": "python -m deepcq.deep_baselines games=isr", "started": "2026-12-18 03:38",
                                    "wall_s": 0.0, "finished": None})
    study._log(args, entry, {"wall_s": 600.0, "runs_done": 3})
    page = study.write_docs(args).read_text()
    assert "(started 2026-12-18 03:38, interrupted after 3 runs, the last of them finished after 10.0 min)" in page
    for game in ("isr", "pursuit2"):
        row = next(line for line in page.splitlines() if line.startswith(f"| {game} |"))
        assert row.count("not run") == 4  # the tabular cell and the three deep methods
    assert "| cmu |" not in page  # not asked for, and nothing run


@pytest.mark.parametrize("deep_steps, tab_steps, verdict", [
    ([20, 21, 22, 23, 24], [10, 11, 12, 11, 10], "tabular"),
    ([5, 6, 5, 6, 5], [10, 11, 12, 11, 10], "deep"),
    ([4, 4, 4], [4, 4, 4], "tie"),
    ([5, 5, 5], [4, 4, 4], "tabular"),  # no spread on either side: the lower one wins outright
    ([12, 11, 900, 10, 13], [10, 11, 12, 11, 10], "not settled"),  # one bad trial of five
])
def test_what_wins_where_from_the_trials_final_means(tmp_path, deep_steps, tab_steps, verdict):
    from deepcq.studies import deep_baselines as study
    from deepcq.studies.compare import run_dir

    args = study.parse_args(["games=isr", f"out={tmp_path / 'out'}", f"docs={tmp_path / 'docs'}",
                             f"tabular_from={tmp_path / 'tab'}"])
    for root, method, backend, means in ((args["out"], "iql", "mlp", deep_steps),
                                         (args["tabular_from"], "gpcq", "tabular", tab_steps)):
        trials = run_dir(root, method, "isr", backend) / "trials"
        trials.mkdir(parents=True)
        for i, m in enumerate(means):
            np.savez(trials / f"trial_{i:03d}.npz", steps=np.full(100, m))
    [row] = [line for line in study.wins_where(args) if line.startswith("| isr |")]
    assert row.split("|")[-2].strip() == verdict
    assert f"iql {np.mean(deep_steps):.1f} [{len(deep_steps)}]" in row
