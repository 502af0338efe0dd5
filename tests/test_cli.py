"""The Hydra CLI and the run directory: outputs, determinism, errors, resume, launchers, evaluate."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepcq import prelearning
from deepcq.runs import run as runmod
from deepcq.methods import METHODS, THESIS_METHODS
from deepcq.tabular import learner as tabular

ROOT = Path(__file__).resolve().parents[1]
GAMES = ["tunnel_to_goal", "isr", "cit", "cmu", "tunnel_to_goal3"] + [f"pursuit{i}" for i in range(1, 8)]


def config(*overrides: str) -> dict:
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)


def train(tmp_path: Path, *overrides: str, check=True) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "train.py", f"hydra.run.dir={tmp_path}", f"cache_dir={tmp_path / 'cache'}",
           "progress=false", *overrides]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


TINY = ("experiment=quick", "trials=2", "episodes=30", "prelearn.episodes=200", "max_steps=300")


@pytest.mark.parametrize("method", THESIS_METHODS)
def test_every_method_runs_on_every_game(tmp_path, method):
    for game in GAMES:
        out = tmp_path / game
        summary = runmod.run(config(f"method={method}", f"env={game}", *TINY, "episodes=10", "max_steps=100",
                                    f"cache_dir={tmp_path / 'c'}", "progress=false"), out, log=lambda *_: None)
        assert (out / "episodes.csv").exists() and (out / "summary.json").exists() and (out / "config.yaml").exists()
        assert sorted(p.name for p in (out / "trials").iterdir()) == ["trial_000.npz", "trial_001.npz"]
        for key in ("steps_mean", "steps_std", "finished_share", "augmented_mean", "augmented_std",
                    "augmented_per_agent", "agent_steps_per_s", "wall_s", "seed", "switches"):
            assert key in summary, key
        assert summary["switches"] == METHODS[method].switches()
        lines = (out / "episodes.csv").read_text().splitlines()
        assert len(lines) == 1 + 2 * 10


def test_cli_run_writes_outputs_and_same_seed_is_bit_identical(tmp_path):
    """train.py's run, then the same seed through the runner in this process (its own prelearning
    cache, so nothing is shared): the same bytes; another seed: other records."""
    a, b = tmp_path / "a", tmp_path / "b"
    train(a, "method=gpcqbd", "env=isr", "seed=7", *TINY)

    def again(out, seed):
        cfg = config("method=gpcqbd", "env=isr", f"seed={seed}", *TINY, f"cache_dir={out / 'cache'}", "progress=false")
        runmod.run(cfg, out, log=lambda *_: None)

    again(b, 7)
    assert (a / "episodes.csv").read_bytes() == (b / "episodes.csv").read_bytes()
    summary = json.loads((a / "summary.json").read_text())
    assert summary["seed"] == 7 and summary["method"] == "gpcqbd" and summary["trials"] == 2
    with np.load(a / "trials" / "trial_000.npz") as z:
        assert {"table_q", "table_aug_pairs", "table_aug_q"} <= set(z.files)
    c = tmp_path / "c"
    again(c, 8)
    assert (a / "episodes.csv").read_bytes() != (c / "episodes.csv").read_bytes()


@pytest.mark.parametrize("override, expected", [
    ("method=nope", "Could not find 'method/nope'; allowed: cq,"),
    ("epsilon=1.5", "epsilon must be in [0, 1], got 1.5"),
    ("episodes=-3", "episodes must be a positive integer or null, got -3"),
    ("no_such_key=1", "unknown config key 'no_such_key'"),
    ("env=atlantis", "Could not find 'env/atlantis'"),
    ("max_steps=0", "max_steps must be a positive integer, got 0"),
    ("backend=mlp backend.features=pixels", "backend.features must be one of onehot, coords, got 'pixels'"),
    ("backend=mlp backend.batch_trials=0", "backend.batch_trials must be a positive integer or null"),
    ("backend=mlp backend.batch_trials=-2", "backend.batch_trials must be a positive integer or null"),
    ("seed=true", "seed must be an integer, got True"),  # the schema's types (deepcq/runs/schema.py)
    ("backend=mlp backend.lr=fast", "backend.lr must be a number, got 'fast'"),
    ("backend=tabular backend.lr=0.1", "unknown config key 'backend.lr'; allowed keys of backend: name"),
])
def test_bad_values_fail_with_one_line(tmp_path, cli_error, override, expected):
    line = cli_error(f"hydra.run.dir={tmp_path / 'run'}", f"cache_dir={tmp_path / 'c'}", "experiment=quick",
                     *override.split())
    assert line.startswith("error: ") and expected in line
    assert not any(tmp_path.iterdir())  # nothing written


def test_bad_mlp_settings_write_nothing(tmp_path, cli_error):
    import torch

    bad = ["backend.batch_trials=0"] + ([] if torch.cuda.is_available() else ["backend.device=cuda"])
    for override in bad:
        assert override.split("=")[0] in cli_error(f"hydra.run.dir={tmp_path / 'run'}", "experiment=quick",
                                                   "backend=mlp", override)
        assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("override, expected", [
    ("method=nope", "Could not find 'method/nope'; allowed: cq,"),  # Hydra's own error, made one line
    ("epsilon=1.5", "epsilon must be in [0, 1], got 1.5"),  # the run's check
    ("backend=mlp backend.batch_trials=0", "backend.batch_trials must be a positive integer or null"),
])
def test_train_py_itself_exits_2_with_one_line_and_writes_nothing(tmp_path, override, expected):
    proc = train(tmp_path / "run", "experiment=quick", *override.split(), check=False)
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1 and expected in err[0], proc.stderr
    assert not any(tmp_path.iterdir())


def test_batched_mlp_interrupt_and_resume_give_the_uninterrupted_records(tmp_path, monkeypatch):
    """mlp trials train together; Ctrl-C keeps the trials of the batch that finished, and the resumed
    run (the rest as a smaller batch) ends with the records of the uninterrupted run."""
    from deepcq import neural

    cfg = config("method=gpcqwu", "backend=mlp", "env=tunnel_to_goal", "experiment=quick", "trials=3",
                 "episodes=30", "prelearn.episodes=300", "max_steps=200", "backend.prelearn_mode=fit",
                 "backend.fit_steps=500", f"cache_dir={tmp_path / 'c'}", "progress=false")
    full = runmod.run(cfg, tmp_path / "full", log=lambda *_: None)
    assert full["complete"]
    real = neural.run_batch

    def cut(*args, **kw):
        for n, item in enumerate(real(*args, **kw)):
            if n == 1:
                raise KeyboardInterrupt
            yield item

    monkeypatch.setattr(neural, "run_batch", cut)
    with pytest.raises(SystemExit):
        runmod.run(cfg, tmp_path / "cut", log=lambda *_: None)
    assert json.loads((tmp_path / "cut" / "summary.json").read_text())["trials_done"] == 1
    monkeypatch.setattr(neural, "run_batch", real)
    resumed = runmod.run(dict(cfg, resume=True), tmp_path / "cut", log=lambda *_: None)
    assert resumed["complete"] and resumed["trials_done"] == 3
    assert (tmp_path / "cut" / "episodes.csv").read_bytes() == (tmp_path / "full" / "episodes.csv").read_bytes()


def test_interrupt_keeps_finished_trials_and_resume_continues(tmp_path, monkeypatch):
    cfg = config("method=gpcq", "env=tunnel_to_goal", "experiment=quick", "trials=3", "episodes=40",
                 "prelearn.episodes=200", f"cache_dir={tmp_path / 'c'}", "progress=false")
    runmod.run(cfg, tmp_path / "full", log=lambda *_: None)
    calls = []
    real = tabular.run_trial

    def flaky(*args, **kw):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args, **kw)

    monkeypatch.setattr(tabular, "run_trial", flaky)
    with pytest.raises(SystemExit):
        runmod.run(cfg, tmp_path / "cut", log=lambda *_: None)
    partial = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert partial["trials_done"] == 2 and partial["complete"] is False
    monkeypatch.setattr(tabular, "run_trial", real)
    resumed = runmod.run(dict(cfg, resume=True), tmp_path / "cut", log=lambda *_: None)
    assert resumed["complete"] and resumed["trials_done"] == 3
    assert (tmp_path / "cut" / "episodes.csv").read_bytes() == (tmp_path / "full" / "episodes.csv").read_bytes()
    with pytest.raises(runmod.ConfigError, match="different settings"):
        runmod.run(dict(cfg, resume=True, epsilon=0.2), tmp_path / "cut", log=lambda *_: None)


def test_prelearning_cache_is_keyed_by_parameters(tmp_path):
    from deepcq.envs.game import maze_game
    from deepcq.params import Prelearn

    game = maze_game("isr")
    a = prelearning.cached_prelearn(game, Prelearn(episodes=100), 0, tmp_path)
    b = prelearning.cached_prelearn(game, Prelearn(episodes=100), 0, tmp_path)
    c = prelearning.cached_prelearn(game, Prelearn(episodes=100, epsilon=0.5), 0, tmp_path)
    assert len(list(tmp_path.iterdir())) == 2
    assert np.array_equal(a.q, b.q) and not np.array_equal(a.q, c.q)
    other = maze_game("isr", rewards={"collision": -5})
    prelearning.cached_prelearn(other, Prelearn(episodes=100), 0, tmp_path)
    assert len(list(tmp_path.iterdir())) == 3


def test_submitit_local_launcher_sweep(tmp_path):
    cmd = [sys.executable, "train.py", "-m", "hydra/launcher=submitit_local", f"hydra.sweep.dir={tmp_path}",
           "hydra.sweep.subdir=${method.name}", "method=cq,gpcq", *TINY, f"cache_dir={tmp_path / 'c'}",
           "progress=false"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for m in ("cq", "gpcq"):
        assert json.loads((tmp_path / m / "summary.json").read_text())["method"] == m


def test_evaluate_prints_board_and_steps(tmp_path):
    train(tmp_path, "method=gpcq", "env=tunnel_to_goal", "experiment=quick", "trials=1", "episodes=1500",
          "prelearn.episodes=3000")
    proc = subprocess.run([sys.executable, "-m", "deepcq.viewers.evaluate", str(tmp_path)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "+-+-+-+-+-+" in proc.stdout and "step 1:" in proc.stdout and "[Q_k]" in proc.stdout
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith("steps: ") and "(finished)" in last
    assert int(last.split()[1]) <= 14


def test_trial_seed_rule(tmp_path):
    """Trial i of a run with seed s is the one-trial run with seed s + i (docs/behaviour.md 6)."""
    common = ("method=gpcq", "env=isr", "experiment=quick", "episodes=30", "prelearn.episodes=200",
              "prelearn.per_trial=true", f"cache_dir={tmp_path / 'c'}", "progress=false")
    runmod.run(config(*common, "trials=3", "seed=5"), tmp_path / "three", log=lambda *_: None)
    runmod.run(config(*common, "trials=1", "seed=7"), tmp_path / "one", log=lambda *_: None)
    third, alone = runmod.load_records(tmp_path / "three", 2), runmod.load_records(tmp_path / "one", 0)
    for key in ("steps", "returns", "augmented"):
        assert np.array_equal(third[key], alone[key])
    first = runmod.load_records(tmp_path / "three", 0)
    assert not np.array_equal(first["returns"], third["returns"])
