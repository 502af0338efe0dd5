"""``launcher=submitit_local|submitit_slurm`` of ``python -m deepcq.reproduce`` and ``deepcq.compare``:
the cells as a submitit job array give the same run directories as the default joblib launcher."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deepcq.studies import compare, reproduce

ROOT = Path(__file__).resolve().parents[1]
REPRO = ["methods=cq,gpcq", "games=isr", "trials=2", "episodes=30", "prelearn.episodes=200"]
COMPARE = ["methods=gpcq", "games=isr", "trials=2", "tabular_from=none", "backend.prelearn_mode=fit",
           "backend.fit_steps=100", "backend.warmup=32", "backend.num_threads=1", "episodes=20",
           "prelearn.episodes=100", "max_steps=200"]
TIMING = ("wall_s", "learn_wall_s", "agent_steps_per_s")


def repro_cell(method: str, argv: list[str]) -> str:
    """``<game>/<name>`` of reproduce's isr cell of ``method`` under these arguments (its own name at their
    settings, :func:`deepcq.studies.reproduce.settings_tag`)."""
    tag = reproduce.cell_tag(method, "isr", reproduce.parse_args(argv)["extra"])
    return str(reproduce.cell_dir(Path(), method, "isr", tag=tag))


def compare_run(backend: str) -> str:
    return str(compare.home(Path(), "gpcq", "isr", backend, compare.parse_args(COMPARE)["extra"], 1000))


def module(name: str, *argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", name, *argv], cwd=ROOT, capture_output=True, text=True, timeout=240)


def assert_same_runs(a: Path, b: Path, names: list[str]) -> None:
    """The run directories ``names`` under ``a`` and ``b``: complete, with equal records and summaries."""
    for name in names:
        sa, sb = (json.loads((root / name / "summary.json").read_text()) for root in (a, b))
        assert sa["complete"] and sa["trials_done"] == 2
        assert {k: v for k, v in sa.items() if k not in TIMING} == {k: v for k, v in sb.items() if k not in TIMING}
        trials = sorted(p.name for p in (a / name / "trials").glob("trial_*.npz"))
        assert trials == ["trial_000.npz", "trial_001.npz"]
        assert trials == sorted(p.name for p in (b / name / "trials").glob("trial_*.npz"))
        for t in trials:
            with np.load(a / name / "trials" / t) as za, np.load(b / name / "trials" / t) as zb:
                assert za.files == zb.files and "steps" in za.files
                for k in za.files:
                    if k != "wall_s":
                        np.testing.assert_array_equal(za[k], zb[k], err_msg=f"{name}/{t}: {k}")


@pytest.mark.slow  # 14 s: the launcher itself runs by default in test_failed_job_one_line_the_others_collected and test_cli's sweep
def test_reproduce_submitit_local_equals_joblib(tmp_path):
    assert reproduce.main([*REPRO, "jobs=2", f"out={tmp_path / 'joblib'}", f"cache_dir={tmp_path / 'cj'}"]) == 0
    proc = module("deepcq.reproduce", *REPRO, f"out={tmp_path / 'submitit'}", f"cache_dir={tmp_path / 'cs'}",
                  "launcher=submitit_local", f"launcher.folder={tmp_path / 'jobs'}", "launcher.poll_s=0.1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "to run on submitit_local" in proc.stdout
    assert_same_runs(tmp_path / "joblib", tmp_path / "submitit", [repro_cell("cq", REPRO), repro_cell("gpcq", REPRO)])
    assert len(list((tmp_path / "jobs").glob("*_0_result.pkl"))) == 2  # one job per cell
    log = json.loads((tmp_path / "submitit" / "reproduce.json").read_text())["runs"]
    assert [(r["cells_run"], r["launcher"]) for r in log] == [(2, "submitit_local")]
    assert "launcher" not in json.loads((tmp_path / "joblib" / "reproduce.json").read_text())["runs"][0]


@pytest.mark.slow  # 40 s: a prelearning job and two runs, each a process of its own
def test_compare_submitit_local_equals_joblib(tmp_path):
    runs = [compare_run("tabular"), compare_run("mlp")]
    assert compare.main([*COMPARE, "jobs=1", f"out={tmp_path / 'joblib'}", f"docs={tmp_path / 'dj'}",
                         f"cache_dir={tmp_path / 'cj'}"]) == 0
    proc = module("deepcq.compare", *COMPARE, f"out={tmp_path / 'submitit'}", f"docs={tmp_path / 'ds'}",
                  f"cache_dir={tmp_path / 'cs'}", "launcher=submitit_local", "launcher.poll_s=0.1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert out.index("prelearned isr") < out.index("gpcq     isr              mlp")  # prelearning first
    assert_same_runs(tmp_path / "joblib", tmp_path / "submitit", runs)
    jobs = tmp_path / "submitit" / ".submitit"  # the default folder: 1 prelearning job, then 2 runs
    assert len(list(jobs.glob("*/*_0_result.pkl"))) == 3
    log = json.loads((tmp_path / "submitit" / "compare.json").read_text())["runs"]
    assert len(log) == 1 and "launcher=submitit_local" in log[0]["command"]
    assert "| isr | gpcq |" in (tmp_path / "ds" / "neural_compare.md").read_text()


def test_failed_job_one_line_the_others_collected(tmp_path, capsys):
    # jsq's table on cmu is over memory_limit (refused inside the job), on isr it is not
    argv = ["methods=jsq", "games=isr,cmu", "trials=1", "episodes=30", "memory_limit=200000",
            f"out={tmp_path / 'runs'}", f"cache_dir={tmp_path / 'c'}", "launcher=submitit_local", "launcher.poll_s=0.1"]
    assert reproduce.main(argv) == 1
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and err[0].startswith("error: cell jsq cmu failed (job ")
    assert "_log.err" in err[0] and "memory_limit" in err[0]
    stderr = Path(err[0].split("stderr ")[1].split(")")[0])
    assert stderr.exists() and "memory_limit" in stderr.read_text()
    assert json.loads((tmp_path / "runs" / repro_cell("jsq", argv) / "summary.json").read_text())["complete"]
    assert json.loads((tmp_path / "runs" / "reproduce.json").read_text())["runs"][0]["cells_run"] == 1


def test_slurm_options_reach_sbatch(tmp_path, monkeypatch):
    from submitit.slurm import slurm

    monkeypatch.setattr(slurm.SlurmExecutor, "affinity", classmethod(lambda cls: 2))  # as if srun were there
    args = reproduce.parse_args(["launcher=submitit_slurm", "launcher.partition=gpu", "launcher.timeout_min=120",
                                 "launcher.cpus_per_task=1", "launcher.mem_gb=4", "launcher.array_parallelism=8",
                                 f"out={tmp_path}"])
    text = reproduce.make_executor(args, "deepcq-reproduce")._executor._make_submission_file_text("CMD", "uid")
    for line in ("--partition=gpu", "--time=120", "--cpus-per-task=1", "--mem=4GB", "--job-name=deepcq-reproduce",
                 f"--error={tmp_path}/.submitit/%j/%j_0_log.err"):
        assert f"#SBATCH {line}\n" in text


@pytest.mark.parametrize("main", [reproduce.main, compare.main])
@pytest.mark.parametrize("args, words", [
    (["launcher=pbs"], ["pbs", "joblib, submitit_local, submitit_slurm"]),
    (["launcher=submitit_slurm", "launcher.partitoin=gpu"], ["launcher.partitoin", "launcher.partition"]),
    (["launcher.partition=gpu"], ["launcher.partition", "submitit_slurm"]),
    (["launcher=submitit_local", "launcher.timeout_min=soon"], ["timeout_min", "integer"]),
])
def test_bad_launcher_one_line(main, args, words, tmp_path, capsys):
    where = [f"out={tmp_path}", f"docs={tmp_path}"] if main is compare.main else [f"out={tmp_path}"]
    assert main([*args, *where]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and all(w in err for w in words)
