"""Rollouts as animations: python -m deepcq.evaluate RUN --gif FILE (one frame per position)."""

from __future__ import annotations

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
    return subprocess.run([sys.executable, "-m", "deepcq.evaluate", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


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
    from deepcq.figures import draw_maze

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
