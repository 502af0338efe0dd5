"""A researcher's own experiments (docs/reliability.md, "Run directories"): a directory per configuration,
sweeps over any key, nothing finished deleted unasked, one line per run and a table per sweep."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepcq.runs import run as runmod
from deepcq.runs import rundir
from deepcq.runs.cli import precheck_overrides, sweep_argv

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
TINY = ["experiment=quick", "trials=1", "episodes=30", "prelearn.episodes=100", "progress=false"]


def job_dir(*overrides: str) -> Path:
    """The run directory train.py would use for ``overrides`` (Hydra's composed ``hydra.run.dir``)."""
    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIGS)):
        return Path(compose(config_name="config", overrides=list(overrides), return_hydra_config=True).hydra.run.dir)


def plain(*overrides: str) -> dict:
    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIGS)):
        return OmegaConf.to_container(compose(config_name="config", overrides=list(overrides)), resolve=True)


@pytest.mark.parametrize("a, b", [
    (["epsilon=0.05"], ["epsilon=0.2"]),
    (["trials=2"], ["trials=3"]),
    (["backend=mlp", "backend.lr=1e-3"], ["backend=mlp", "backend.lr=3e-4"]),
    (["rewards.collision=-10"], ["rewards.collision=-1"]),
    (["episodes=100"], ["episodes=200"]),
    (["logger=csv", "episodes=100"], ["episodes=200", "logger=csv"]),
])
def test_runs_that_differ_in_a_result_never_share_a_directory(a, b, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    assert job_dir("experiment=quick", *a) != job_dir("experiment=quick", *b)


@pytest.mark.parametrize("extra", [["logger=csv"], ["progress=false"], ["resume=true"], ["overwrite=true"],
                                   ["verbose=true"], ["checkpoint_every=5"], ["backend=mlp", "backend.num_threads=2"],
                                   ["backend=mlp", "backend.batch_trials=1"]])
def test_settings_that_change_no_result_keep_the_directory(extra, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    base = ["backend=mlp"] if "backend=mlp" in extra else []
    assert job_dir("experiment=quick", *base) == job_dir("experiment=quick", *extra)


def test_the_name_is_readable_and_found_again_however_it_is_typed(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    d = job_dir("experiment=quick", "epsilon=0.2", "trials=2")
    assert d.parent == Path("outputs/quick/tunnel_to_goal")
    head, part = d.name.split(",", 1)
    assert head.startswith("gpcq-tabular-seed0-") and len(head.rsplit("-", 1)[1]) == rundir.DIGEST_LEN
    assert part == "epsilon=0.2,trials=2"
    assert job_dir("experiment=quick", "trials=2", "epsilon=0.2") == d  # order
    d.mkdir(parents=True)
    assert job_dir("experiment=quick", "epsilon=0.2", "trials=2", "alpha=0.1") == d  # alpha=0.1 is the default


def test_same_settings_again_is_already_complete_and_a_logger_switch_keeps_the_other_loggers(tmp_path):
    cfg = plain(*TINY, "env=isr", f"cache_dir={tmp_path / 'c'}", "logger=csv")
    d = tmp_path / "run"
    first = runmod.run(cfg, d, log=lambda *_: None)
    stamp = (d / "trials" / "trial_000.npz").stat().st_mtime_ns
    lines = []
    again = runmod.run(dict(cfg, logger={"name": "tensorboard"}), d, log=lines.append)
    assert again["already_complete"] and again["steps_mean"] == first["steps_mean"]
    assert (d / "trials" / "trial_000.npz").stat().st_mtime_ns == stamp  # not recomputed
    assert (d / "logs" / "csv").is_dir() and (d / "logs" / "tensorboard").is_dir()  # both kept; tensorboard's written
    assert any("tensorboard logs" in ln for ln in lines)
    redone = runmod.run(dict(cfg, overwrite=True), d, log=lambda *_: None)
    assert "already_complete" not in redone and redone["steps_mean"] == first["steps_mean"]


def test_an_unfinished_run_refuses_without_resume(tmp_path):
    cfg = plain(*TINY, "trials=2", f"cache_dir={tmp_path / 'c'}")
    d = tmp_path / "run"
    runmod.run(dict(cfg, trials=1), d, log=lambda *_: None)
    with pytest.raises(runmod.ConfigError, match="holds the results of another configuration .*trials: 1 there, 2 here"):
        runmod.run(cfg, d, log=lambda *_: None)
    summary = runmod.run(dict(cfg, resume=True), d, log=lambda *_: None)  # resume keeps its meaning: extends
    assert summary["trials_done"] == 2
    (d / "summary.json").unlink()
    (d / "trials" / "trial_001.npz").unlink()
    with pytest.raises(runmod.ConfigError, match=r"unfinished run of these settings \(1 of 2 trials finished\); "
                                                 "resume=true continues it, overwrite=true starts it again"):
        runmod.run(cfg, d, log=lambda *_: None)


def test_an_explicit_run_dir_with_another_configuration_refuses_before_hydra_writes(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    d = tmp_path / "mine"
    runmod.run(plain(*TINY, f"cache_dir={tmp_path / 'c'}"), d, log=lambda *_: None)
    before = sorted(str(p) for p in d.rglob("*"))
    with pytest.raises(SystemExit) as info:
        precheck_overrides([*TINY, "episodes=40", f"hydra.run.dir={d}"], CONFIGS)
    err = capsys.readouterr().err.strip().splitlines()
    assert info.value.code == 2 and len(err) == 1
    assert "holds the results of another configuration (episodes: 30 there, 40 here)" in err[0]
    assert sorted(str(p) for p in d.rglob("*")) == before
    assert precheck_overrides([*TINY, "episodes=40", f"hydra.run.dir={d}", "overwrite=true"], CONFIGS) is None


@pytest.mark.parametrize("argv, words", [
    (["overwrite=maybe"], "overwrite must be true or false, got 'maybe'"),
    (["-m", "epsilon=0.1,0.3", "hydra.run.dir=fixed"], "would share the run directory fixed"),
    (["-m", "epsilon=0.1,0.3", "hydra.sweep.subdir=same"], "would share the run directory"),
])
def test_bad_sweeps_and_values_are_one_line_and_write_nothing(argv, words, cli_error, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    assert words in cli_error(*sweep_argv([*TINY, *argv]))
    assert not list(tmp_path.iterdir())


def test_a_user_run_dir_with_interpolations_gives_each_sweep_job_its_own(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    jobs = precheck_overrides(sweep_argv(["-m", *TINY, "epsilon=0.1,0.3", "hydra.run.dir=mine/eps${epsilon}"]),
                              CONFIGS)
    assert [str(j.run_dir) for j in jobs] == ["mine/eps0.1", "mine/eps0.3"]
    assert [j.varying for j in jobs] == [{"epsilon": "0.1"}, {"epsilon": "0.3"}]


def test_a_sweep_ends_with_one_table_best_first_and_a_failed_job_in_it(tmp_path, monkeypatch):
    """The table ``train.py -m`` prints at its end (the README's sweep, run by tests/test_readme.py, shows it
    from the command line): a row per job, the overrides that vary, best first, a job with no summary failed."""
    import io

    from deepcq.runs.sweep import print_sweep_table

    monkeypatch.chdir(tmp_path)
    jobs = precheck_overrides(["-m", *TINY, "epsilon=0.05,0.2,0.5", f"cache_dir={tmp_path / 'c'}"], CONFIGS)
    for job in jobs[:2]:
        runmod.run(plain(*TINY, f"epsilon={job.varying['epsilon']}", f"cache_dir={tmp_path / 'c'}"), job.run_dir,
                   log=lambda *_: None)
    out = io.StringIO()
    assert print_sweep_table(jobs, out) == 1  # the third job left no summary
    lines = out.getvalue().strip().splitlines()
    assert lines[0] == "sweep: 3 jobs, best first; 1 failed or unfinished"
    assert lines[1].split()[:3] == ["epsilon", "steps", "(last"]
    rows = [ln.split() for ln in lines[2:]]
    means = [float(r[1]) for r in rows[:2]]
    assert means == sorted(means) and rows[2][:2] == ["0.5", "failed"]
    assert {r[0] for r in rows} == {"0.05", "0.2", "0.5"}


def test_loggers_receive_episodes_while_the_trial_runs(tmp_path, monkeypatch):
    from deepcq import checkpoint
    from deepcq.runs import loggers

    monkeypatch.setattr(checkpoint, "RECORDS_EVERY_S", 0.0)  # every boundary (a real run: every 2 s)
    seen = []
    original = loggers.TrialLogger.log_progress

    def spy(self, trial, records):
        seen.append((trial, len(records["steps"])))
        original(self, trial, records)

    monkeypatch.setattr(loggers.TrialLogger, "log_progress", spy)
    cfg = plain("experiment=quick", "trials=1", "episodes=1200", "prelearn.episodes=100", "progress=false",
                "logger=csv", "checkpoint_every=0", f"cache_dir={tmp_path / 'c'}")
    runmod.run(cfg, tmp_path / "run", log=lambda *_: None)
    partial = [n for _, n in seen if n < 1200]
    assert partial, seen  # some episodes reached the logger before the trial ended
    rows = (tmp_path / "run" / "logs" / "csv" / "trial_000" / "scalars" / "episode" / "steps.csv").read_text().split()
    assert len(rows) == 1200  # each episode logged once
