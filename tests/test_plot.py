"""python -m deepcq.plot: curves of any run directories, labelled by what differs, with a table."""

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
    rows = plot.summary_rows(runs, plot.labels(runs), "steps", 100)
    from scipy import stats

    means = [np.array([runmod.load_records(r, i)["steps"][-100:].mean() for i in range(3)]) for r in runs]
    assert rows[1]["p"] == pytest.approx(stats.ttest_ind(means[1], means[0], equal_var=False).pvalue)
    assert np.isnan(rows[0]["p"]) and rows[0]["trials"] == 3
    pooled = np.concatenate([runmod.load_records(runs[0], i)["steps"][-100:] for i in range(3)])
    assert rows[0]["mean"] == pytest.approx(pooled.mean())
    assert mpimg.imread(out).shape[2] in (3, 4)
    # the figure holds one line per run (and nothing else but bands)
    import matplotlib.pyplot as plt

    captured = {}
    real = plt.Figure.savefig

    def keep(fig, *args, **kw):
        captured["lines"] = [ln.get_label() for ln in fig.axes[0].get_lines()]
        return real(fig, *args, **kw)

    plt.Figure.savefig = keep
    try:
        plot.plot(runs, tmp_path / "again.png", block=20)
    finally:
        plt.Figure.savefig = real
    assert captured["lines"] == ["method=cq", "method=gpcq"]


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
