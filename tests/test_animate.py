"""Rollouts as animations: python -m deepcq.evaluate RUN --gif FILE (one frame per position)."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib import animation
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    proc = subprocess.run([sys.executable, "train.py", f"hydra.run.dir={d}", f"cache_dir={d / 'cache'}", "method=gpcq",
                           "env=tunnel_to_goal", "experiment=quick", "trials=1", "episodes=1500",
                           "prelearn.episodes=3000", "progress=false"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return d


def evaluate(*args: str) -> subprocess.CompletedProcess:
    """``python -m deepcq.evaluate ARGS``, run in this process (its entry point as a subprocess is
    tested in tests/test_cli.py): saves a python start-up and torch import per call."""
    from deepcq.viewers.evaluate import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exc:  # argparse
            code = exc.code
    return subprocess.CompletedProcess(["deepcq.viewers.evaluate", *args], code, out.getvalue(), err.getvalue())


def test_the_gif_has_one_frame_per_position_of_the_rollout(run_dir, tmp_path):
    gif = tmp_path / "rollout.gif"
    proc = evaluate(str(run_dir), "--quiet", "--gif", str(gif))
    assert proc.returncode == 0, proc.stderr
    steps = int(proc.stdout.split("steps: ")[1].split()[0])
    assert f"({steps + 1} frames)" in proc.stdout
    with Image.open(gif) as im:
        assert im.n_frames == steps + 1


def test_a_writer_that_is_missing_or_a_wrong_suffix_is_one_line(run_dir, tmp_path):
    cases = [("--gif", tmp_path / "rollout.png", "must be a .gif or an .mp4")]
    if not animation.writers.is_available("ffmpeg"):
        cases.append(("--mp4", tmp_path / "rollout.mp4", "ffmpeg writer is not available"))
    for flag, path, expected in cases:
        proc = evaluate(str(run_dir), "--quiet", flag, str(path))
        err = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(err) == 1 and expected in err[0], proc.stderr


def test_walls_are_drawn_on_the_side_they_block():
    """A wall is a stroke along its cell's side: vertical for left and right, horizontal for up and down."""
    import matplotlib.pyplot as plt

    from deepcq.envs.game import maze_game
    from deepcq.viewers.figures import draw_maze

    game = maze_game("tunnel_to_goal")
    fig, ax = plt.subplots()
    draw_maze(ax, game)
    strokes = {(tuple(np.round(ln.get_xdata(), 2)), tuple(np.round(ln.get_ydata(), 2))) for ln in ax.get_lines()}
    plt.close(fig)
    for c, (r, col) in enumerate(game.cell_rc):
        if game.nbr[c, 2] == c:  # blocked to the right
            assert ((col + 0.5, col + 0.5), (r - 0.5, r + 0.5)) in strokes
        if game.nbr[c, 1] == c:  # blocked below
            assert ((col - 0.5, col + 0.5), (r + 0.5, r + 0.5)) in strokes


# -- learning episodes (--episode): the trial replayed from its seed, one episode traced ----------------


def _records(run_dir, trial=0):
    from deepcq.runs.run import load_records

    return load_records(Path(run_dir), trial)


@pytest.mark.parametrize("episode", [0, 7, 1499])
def test_a_learning_episode_replays_the_recorded_one(run_dir, episode):
    import yaml

    from deepcq.envs.game import maze_game
    from deepcq.viewers.evaluate import learning_episode, make_env

    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    game = maze_game("tunnel_to_goal")
    roll = learning_episode(cfg, run_dir, 0, episode, make_env(cfg, game))
    rec = _records(run_dir)
    assert roll.steps == rec["steps"][episode] and len(roll.positions) == roll.steps + 1
    assert roll.done == (not rec["truncated"][episode])
    # agents move one cell at most per step, on free cells, and start where the game starts them
    assert np.abs(np.diff(roll.positions, axis=0)).sum(axis=2).max() <= 1
    assert game.free[roll.positions[..., 0], roll.positions[..., 1]].all()
    assert (roll.positions[0] == game.cell_rc[game.starts]).all()
    assert (roll.positions[-1] == game.cell_rc[game.goals]).all() == roll.done
    assert len(roll.frames) == roll.steps + 1


def test_tracing_an_episode_changes_no_record():
    from deepcq.envs.game import maze_game
    from deepcq.methods import get_method
    from deepcq.params import Params, Prelearn
    from deepcq.tabular.learner import CQLearner, prelearn

    game = maze_game("isr")
    params = Params(prelearn=Prelearn(episodes=500))
    pre = prelearn(game, params.prelearn, 0)
    plain = CQLearner(game, get_method("gpcq"), params, pre, 3).train(60)
    traced = CQLearner(game, get_method("gpcq"), params, pre, 3)
    out = traced.train(60, chunk=25, trace_episode=40)
    for field in ("steps", "truncated", "collisions", "returns", "augmented"):
        assert np.array_equal(getattr(plain, field), getattr(out, field)), field
    tr = traced.trace
    assert len(tr.info) == out.steps[40] and np.allclose(tr.reward.sum(axis=0), out.returns[40])


def test_the_episode_printout_and_animation(run_dir, tmp_path):
    gif = tmp_path / "episode.gif"
    proc = evaluate(str(run_dir), "--episode", "2", "--gif", str(gif))
    assert proc.returncode == 0, proc.stderr
    steps = _records(run_dir)["steps"][2]
    assert "learning episode 2" in proc.stdout and f"steps: {steps} " in proc.stdout
    assert proc.stdout.count("\nstep ") == steps
    with Image.open(gif) as im:
        assert im.n_frames == steps + 1


def test_an_episode_that_cannot_be_replayed_is_one_line(run_dir, tmp_path):
    import shutil

    changed = tmp_path / "changed"
    shutil.copytree(run_dir, changed)
    cfg = (changed / "config.yaml").read_text()
    (changed / "config.yaml").write_text(cfg.replace("epsilon: 0.1", "epsilon: 0.3", 1))
    cases = [(run_dir, "1500", "outside trial 0's episodes 0..1499"), (run_dir, "-1", "outside"),
             (changed, "900", "does not reproduce its records")]
    for d, episode, expected in cases:
        proc = evaluate(str(d), "--episode", episode, "--quiet")
        err = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(err) == 1 and expected in err[0], proc.stderr


def test_an_mlp_run_rolls_out_from_its_networks_values(tmp_path):
    """The greedy rollout of an mlp CQ-family trial reads Q_k at every state and Q_aug at every open pair
    from its checkpoint (the networks' values when it was saved)."""
    d = tmp_path / "mlp"
    proc = subprocess.run([sys.executable, "train.py", f"hydra.run.dir={d}", f"cache_dir={tmp_path / 'cache'}",
                           "method=gpcq", "backend=mlp", "env=tunnel_to_goal", "trials=1", "episodes=30",
                           "prelearn.episodes=500", "max_steps=200", "progress=false"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    gif = tmp_path / "mlp.gif"
    proc = evaluate(str(d), "--quiet", "--gif", str(gif))
    assert proc.returncode == 0, proc.stderr
    steps = int(proc.stdout.split("steps: ")[1].split()[0])
    with Image.open(gif) as im:
        assert im.n_frames == steps + 1
    import shutil

    baseline = tmp_path / "baseline"
    shutil.copytree(d, baseline)
    cfg = (baseline / "config.yaml").read_text()
    (baseline / "config.yaml").write_text(cfg.replace("name: gpcq", "name: independent", 1))
    for args, expected in (([str(baseline)], "mlp runs of the CQ family"),
                           ([str(d), "--episode", "1"], "--episode replays tabular runs only")):
        proc = evaluate(*args, "--quiet")
        err = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(err) == 1 and expected in err[0], proc.stderr


def test_a_trial_without_saved_tables_is_one_line(tmp_path):
    d = tmp_path / "first"
    proc = subprocess.run([sys.executable, "train.py", f"hydra.run.dir={d}", f"cache_dir={tmp_path / 'cache'}",
                           "method=gpcq", "env=tunnel_to_goal", "experiment=quick", "trials=2", "episodes=50",
                           "save_tables=first", "progress=false"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    proc = evaluate(str(d), "--trial", "1", "--quiet")
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1 and "kept no learned values" in err[0], proc.stderr
