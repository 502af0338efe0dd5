"""python -m deepcq.plot: curves of any run directories, labelled by what differs, seeds pooled, with a table."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepcq.viewers import plot
from deepcq.runs import run as runmod

ROOT = Path(__file__).resolve().parents[1]


def config(*overrides: str) -> dict:
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        return OmegaConf.to_container(compose(config_name="config", overrides=list(overrides)), resolve=True)


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    common = ("env=isr", "experiment=quick", "trials=3", "episodes=200", "prelearn.episodes=500", "progress=false",
              f"cache_dir={root / 'cache'}")
    for method in ("cq", "gpcq"):
        runmod.run(config(f"method={method}", *common), root / "multirun" / method, log=lambda *_: None)
    return root / "multirun"


def test_two_runs_give_two_labelled_curves_and_a_welch_table(two_runs, tmp_path):
    out = tmp_path / "curves.png"
    proc = subprocess.run([sys.executable, "-m", "deepcq.viewers.plot", str(two_runs), "--out", str(out), "--block", "20"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[1].startswith("method=cq") and lines[2].startswith("method=gpcq")
    runs = plot.find_runs([str(two_runs)])
    curves = plot.group_runs(runs)
    for curve, label in zip(curves, plot.labels(curves)[0]):
        curve.label = label
    rows = plot.summary_rows(curves, "steps", 100)
    from scipy import stats

    means = [np.array([runmod.load_records(r, i)["steps"][-100:].mean() for i in range(3)]) for r in runs]
    assert rows[1]["p"] == pytest.approx(stats.ttest_ind(means[1], means[0], equal_var=False).pvalue)
    assert np.isnan(rows[0]["p"]) and rows[0]["trials"] == 3
    pooled = np.concatenate([runmod.load_records(runs[0], i)["steps"][-100:] for i in range(3)])
    assert rows[0]["mean"] == pytest.approx(pooled.mean())
    assert mpimg.imread(out).shape[2] in (3, 4)
    # the figure holds one line per run (and nothing else but bands)
    captured = drawn(lambda: plot.plot(runs, tmp_path / "again.png", block=20))
    assert captured["lines"] == ["method=cq", "method=gpcq"]
    assert captured["ylabel"] == "mean steps per episode, blocks of 20 episodes"
    assert captured["title"].startswith("backend=tabular env=isr:") and "10th-90th percentile" in captured["title"]


def drawn(make) -> dict:
    """The lines' labels, the y label and the title of the figure ``make()`` saves."""
    import matplotlib.pyplot as plt

    captured = {}
    real = plt.Figure.savefig

    def keep(fig, *args, **kw):
        ax = fig.axes[0]
        captured.update(lines=[ln.get_label() for ln in ax.get_lines()], ylabel=ax.get_ylabel(), title=ax.get_title(),
                        ys=[ln.get_ydata() for ln in ax.get_lines()])
        return real(fig, *args, **kw)

    plt.Figure.savefig = keep
    try:
        make()
    finally:
        plt.Figure.savefig = real
    return captured


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """cq at seeds 0 and 1 and gpcq at seed 0 (two trials each), and a copy of one cq run left unfinished."""
    root = tmp_path_factory.mktemp("seeds")
    common = ("env=tunnel_to_goal", "trials=2", "episodes=60", "prelearn.episodes=200", "progress=false",
              f"cache_dir={root / 'cache'}")
    for name, method, seed in (("a", "cq", 0), ("b", "cq", 1), ("c", "gpcq", 0)):
        runmod.run(config(f"method={method}", f"seed={seed}", *common), root / "runs" / name, log=lambda *_: None)
    import shutil

    shutil.copytree(root / "runs" / "a", root / "runs" / "d")
    (root / "runs" / "d" / "summary.json").unlink()  # as a run still going, or killed, leaves it
    return root / "runs"


def test_runs_that_differ_only_in_seed_pool_into_one_curve_unless_by_seed(seeds, tmp_path):
    notes = []
    runs = plot.find_runs([str(seeds / "*")], note=notes.append)
    assert [r.name for r in runs] == ["a", "b", "c"]
    assert notes == [f"note: skipped {seeds / 'd'}: unfinished (no summary.json; 2 trials on disk)"]
    got = drawn(lambda: plot.plot(runs, tmp_path / "pooled.png", block=20))
    assert got["lines"] == ["method=cq 2 seeds", "method=gpcq"]
    pooled = np.stack([runmod.load_records(seeds / r, i)["steps"] for r in "ab" for i in range(2)]).astype(float)
    assert np.allclose(got["ys"][0], pooled.reshape(4, 3, 20).mean(axis=2).mean(axis=0))  # the mean of all 4 trials
    curves = plot.group_runs(runs)
    assert [len(c.runs) for c in curves] == [2, 1]
    assert plot.summary_rows(plot.plot(runs, tmp_path / "p.png"), "steps", 50)[0]["trials"] == 4
    apart = drawn(lambda: plot.plot(runs, tmp_path / "apart.png", block=20, by_seed=True))
    assert apart["lines"] == ["method=cq seed=0", "method=cq seed=1", "method=gpcq seed=0"]


def test_an_unfinished_run_named_itself_is_drawn_with_a_note_and_a_glob_of_none_is_one_line(seeds, tmp_path):
    notes = []
    assert plot.find_runs([str(seeds / "d")], note=notes.append) == [seeds / "d"]
    assert len(notes) == 1 and "unfinished" in notes[0]
    proc = subprocess.run([sys.executable, "-m", "deepcq.viewers.plot", str(seeds / "d*"), "--out",
                           str(tmp_path / "x.png")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and err[0].startswith("note: skipped") and err[1].startswith("error:"), proc.stderr


def test_tabular_and_mlp_runs_of_one_method_overlay_with_the_backend_in_the_legend(seeds, tmp_path):
    """The mlp run is the tabular run's records under the config an mlp run of the same settings writes (the plot
    reads only config.yaml and the trial records, which every backend writes alike; a real mlp run takes 15 s)."""
    import shutil

    import yaml

    for name, backend in (("x", "tabular"), ("y", "mlp")):
        shutil.copytree(seeds / "c", tmp_path / "runs" / name)
        cfg = yaml.safe_load((seeds / "c" / "config.yaml").read_text())
        cfg["backend"] = config(f"backend={backend}")["backend"]
        (tmp_path / "runs" / name / "config.yaml").write_text(yaml.safe_dump(cfg))
    got = drawn(lambda: plot.plot(plot.find_runs([str(tmp_path / "runs")]), tmp_path / "both.png", block=10))
    assert got["lines"] == ["backend=tabular", "backend=mlp"]  # not backend.lr=... and the like: the group's name
    assert got["title"].startswith("method=gpcq env=tunnel_to_goal:")


def test_out_refuses_a_file_the_repository_tracks(two_runs, tmp_path):
    import shutil

    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    repo = tmp_path / "repo"
    (repo / "docs").mkdir(parents=True)
    (repo / "docs" / "curves.png").write_bytes(b"committed")
    for cmd in (["init", "-q"], ["add", "docs/curves.png"], ["-c", "user.name=t", "-c", "user.email=t@t", "commit",
                                                           "-qm", "a page"]):
        subprocess.run(["git", "-C", str(repo), *cmd], check=True, capture_output=True)
    page = repo / "docs" / "curves.png"
    proc = subprocess.run([sys.executable, "-m", "deepcq.viewers.plot", str(two_runs), "--out", str(page)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1 and "tracks" in err[0] and "--overwrite" in err[0], proc.stderr
    assert page.read_bytes() == b"committed"
    assert plot.main([str(two_runs), "--out", str(page), "--overwrite"]) == 0 and page.read_bytes() != b"committed"
    assert plot.main([str(two_runs), "--out", str(repo / "docs" / "new.png")]) == 0  # an untracked path is written


@pytest.mark.parametrize("metric", ["return", "augmented", "finished"])
def test_every_metric_and_the_joint_step_axis(two_runs, tmp_path, metric):
    runs = plot.find_runs([str(two_runs / "*")])
    assert [r.name for r in runs] == ["cq", "gpcq"]
    plot.plot(runs, tmp_path / f"{metric}.png", metric=metric, block=50, x="frames")
    assert (tmp_path / f"{metric}.png").stat().st_size > 0


def test_a_directory_that_is_not_a_run_is_one_line(tmp_path):
    (tmp_path / "empty").mkdir()
    for target in (tmp_path / "empty", tmp_path / "missing"):
        proc = subprocess.run([sys.executable, "-m", "deepcq.viewers.plot", str(target)], cwd=ROOT, capture_output=True,
                              text=True, timeout=60)
        err = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(err) == 1 and str(target) in err[0], proc.stderr
