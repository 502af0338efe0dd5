"""Run directories hold one run's results, and every fault ends in one line (docs/reliability.md).

Each test pins one case of that page's matrix; the numbers are the rows'."""

from __future__ import annotations

import json
import os
import random
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepcq import prelearning
from deepcq.runs import rundir
from deepcq.runs import run as runmod

ROOT = Path(__file__).resolve().parents[1]
QUICK = ("experiment=quick", "episodes=40", "prelearn.episodes=200", "max_steps=300", "progress=false")
quiet = lambda *_: None  # noqa: E731


def config(*overrides: str, hydra_dir: bool = False):
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose(config_name="config", overrides=list(overrides), return_hydra_config=hydra_dir)
    return cfg if hydra_dir else OmegaConf.to_container(cfg, resolve=True)


def train(*args: str, cwd: Path = ROOT, script: str = "train.py") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, script, *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "train.py", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for(predicate, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


def one_line_error(proc) -> str:
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    return err[0]


MAZE = """\
; a small maze
.....
1...2
.....
"""


def write_layout(path: Path, text: str = MAZE, goals: str = "@goal 1 1,4\n@goal 2 1,0\n") -> Path:
    path.write_text(goals + text)
    return path


# 1 -----------------------------------------------------------------------------------------------
def test_1_a_second_run_into_a_held_directory_refuses_and_a_killed_run_leaves_no_lock(tmp_path):
    d = tmp_path / "run"
    long = start(f"hydra.run.dir={d}", f"cache_dir={tmp_path / 'c'}", "method=independent", "env=cmu", "trials=50",
                 "episodes=20000", "progress=false")
    try:
        wait_for(lambda: rundir.held_by_another(d) and (d / "config.yaml").exists())
        proc = train(f"hydra.run.dir={d}", f"cache_dir={tmp_path / 'c'}", "method=independent", "env=cmu",
                     "seed=5", *QUICK)
        assert "is in use by another run" in one_line_error(proc)
        with pytest.raises(runmod.ConfigError, match="in use by another run"):
            runmod.run(config("method=independent", "env=cmu", "seed=5", *QUICK), d, log=quiet)
        assert "seed: 0" in (d / "config.yaml").read_text()  # the holder's configuration, untouched
    finally:
        long.send_signal(signal.SIGKILL)
        long.wait()
    assert not rundir.held_by_another(d)
    summary = runmod.run(config("method=independent", "env=cmu", "seed=5", "trials=1", *QUICK, "overwrite=true",
                                f"cache_dir={tmp_path / 'c'}"), d, log=quiet)  # the killed run's checkpoint is another's
    assert summary["seed"] == 5 and summary["complete"]


# 2 -----------------------------------------------------------------------------------------------
def test_2_the_run_directory_names_the_layout_file_and_its_content(tmp_path):
    a = write_layout(tmp_path / "a.txt")
    b = write_layout(tmp_path / "b.txt", MAZE.replace("1...2", "1.#.2"))
    same_stem = tmp_path / "other"
    same_stem.mkdir()
    a2 = write_layout(same_stem / "a.txt", MAZE.replace(".....\n1", "..#..\n1"))
    dirs = {str(config("env=maze", f"env.layout={p}", hydra_dir=True).hydra.run.dir) for p in (a, b, a2)}
    assert len(dirs) == 3
    assert any("/a-" in x for x in dirs) and any("/b-" in x for x in dirs)
    builtin = str(config("env=maze", "env.layout=isr", hydra_dir=True).hydra.run.dir)
    assert builtin == str(config("env=isr", hydra_dir=True).hydra.run.dir)


# 3 -----------------------------------------------------------------------------------------------
def test_3_resume_refuses_a_run_directory_made_for_another_game(tmp_path):
    layout = write_layout(tmp_path / "m.txt")
    cfg = config("method=gpcq", "env=maze", f"env.layout={layout}", "trials=1", *QUICK, f"cache_dir={tmp_path / 'c'}")
    runmod.run(cfg, tmp_path / "run", log=quiet)
    write_layout(layout, MAZE + ".....\n")
    with pytest.raises(runmod.ConfigError, match="made for another game"):
        runmod.run(dict(cfg, resume=True, trials=2), tmp_path / "run", log=quiet)
    proc = subprocess.run([sys.executable, "-m", "deepcq.viewers.evaluate", str(tmp_path / "run")], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert "made for another game" in one_line_error(proc)


# 4 -----------------------------------------------------------------------------------------------
def test_4_a_run_with_other_settings_refuses_and_overwrite_removes_the_old_results_first(tmp_path, monkeypatch):
    cfg = config("method=gpcq", "env=isr", "trials=2", *QUICK, f"cache_dir={tmp_path / 'c'}", "logger=csv")
    d = tmp_path / "run"
    runmod.run(cfg, d, log=quiet)
    assert (d / "summary.json").exists() and (d / "logs" / "csv").is_dir()
    before = sorted(p.name for p in d.rglob("*"))
    with pytest.raises(runmod.ConfigError, match="holds the results of another configuration .*seed: 0 there, 3 here"):
        runmod.run(dict(cfg, seed=3), d, log=quiet)
    assert sorted(p.name for p in d.rglob("*")) == before  # nothing deleted

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(prelearning, "cached_prelearn", interrupted)
    with pytest.raises(SystemExit):
        runmod.run(dict(cfg, seed=3, overwrite=True), d, log=quiet)
    assert not (d / "summary.json").exists() and not (d / "episodes.csv").exists()
    assert not list((d / "trials").glob("trial_*")) and not (d / "logs").exists()
    assert (d / "config.yaml").exists() and "seed: 3" in (d / "config.yaml").read_text()


# 5 -----------------------------------------------------------------------------------------------
def test_5_resume_with_fewer_trials_reports_those_and_keeps_the_others_on_disk(tmp_path):
    cfg = config("method=gpcq", "env=isr", "trials=4", *QUICK, f"cache_dir={tmp_path / 'c'}")
    d = tmp_path / "run"
    four = runmod.run(cfg, d, log=quiet)
    lines = []
    two = runmod.run(dict(cfg, resume=True, trials=2), d, log=lines.append)
    assert two["trials"] == 2 and two["trials_done"] == 2 and two["complete"]
    assert two["trials_kept_beyond"] == [2, 3] and any("keeping trials 2-3" in ln for ln in lines)
    assert len(list((d / "trials").glob("trial_*.npz"))) == 4
    again = runmod.run(dict(cfg, resume=True), d, log=quiet)
    assert again["steps_mean"] == four["steps_mean"] and "trials_kept_beyond" not in again


# 6 -----------------------------------------------------------------------------------------------
def test_6_a_truncated_trial_file_is_named_and_resume_reruns_that_trial(tmp_path):
    cfg = config("method=gpcq", "env=isr", "trials=3", *QUICK, f"cache_dir={tmp_path / 'c'}")
    d = tmp_path / "run"
    runmod.run(cfg, d, log=quiet)
    reference = (d / "episodes.csv").read_bytes()
    damaged = runmod.trial_path(d, 0)
    damaged.write_bytes(damaged.read_bytes()[:100])
    proc = subprocess.run([sys.executable, "-m", "deepcq.viewers.evaluate", str(d)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert str(damaged) in one_line_error(proc)
    lines = []
    summary = runmod.run(dict(cfg, resume=True), d, log=lines.append)
    assert summary["complete"] and any(str(damaged) in ln and "rerunning trial 0" in ln for ln in lines)
    assert (d / "episodes.csv").read_bytes() == reference


# 7 -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("damage", ["truncate", "empty"])
def test_7_a_damaged_prelearning_cache_entry_is_recomputed_with_one_warning(tmp_path, capsys, damage):
    from deepcq.envs.game import maze_game
    from deepcq.params import Prelearn

    game, pre = maze_game("isr"), Prelearn(episodes=100)
    good = prelearning.cached_prelearn(game, pre, 0, tmp_path)
    (entry,) = tmp_path.iterdir()
    entry.write_bytes(entry.read_bytes()[:50] if damage == "truncate" else b"")
    again = prelearning.cached_prelearn(game, pre, 0, tmp_path)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "damaged prelearning cache" in err[0] and str(entry) in err[0]
    assert np.array_equal(good.q, again.q) and np.array_equal(good.er, again.er)
    prelearning.cached_prelearn(game, pre, 0, tmp_path)  # the rewritten entry reads back, silently
    assert capsys.readouterr().err == ""


# 8 -----------------------------------------------------------------------------------------------
def test_8_ctrl_c_during_prelearning_is_one_clean_line(tmp_path, monkeypatch):
    cfg = config("method=gpcq", "env=isr", "trials=2", *QUICK, f"cache_dir={tmp_path / 'c'}")

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(prelearning, "prelearn", interrupted)
    lines = []
    with pytest.raises(SystemExit) as exit_info:
        runmod.run(cfg, tmp_path / "run", log=lines.append)
    assert exit_info.value.code == 130 and lines[0].startswith("gpcq on isr (2 agents), backend tabular: 2 trials")
    assert lines[1:] == ["interrupted: 0 of 2 trials finished and kept (no trial checkpointed); rerun with resume=true to continue"]


def test_8_sigint_while_starting_or_prelearning_gives_no_traceback(tmp_path):
    d = tmp_path / "run"
    proc = start(f"hydra.run.dir={d}", f"cache_dir={tmp_path / 'c'}", "method=gpcq", "env=cmu", "trials=1",
                 "prelearn.episodes=3000000", "progress=false")
    wait_for(lambda: (d / "config.yaml").exists())
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err[-2000:]
    assert "interrupted" in out + err


# 9, 10 -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("override, expected", [
    ("seed=true", "seed must be an integer, got True"),
    ("max_steps=inf", "max_steps must be an integer, got inf"),
    ("memory_limit=abc", "memory_limit must be an integer, got 'abc'"),
    ("cache_dir=123", "cache_dir must be a string or null, got 123"),
    ("p_th=abc", "p_th must be a number, got 'abc'"),
    ("max_steps=abc", "max_steps must be an integer, got 'abc'"),
    ("rewards.move=abc", "rewards.move must be a number, got 'abc'"),
    ("rewards.move=inf", "rewards.move must be a finite number, got inf"),
    ("resume=maybe", "resume must be true or false, got 'maybe'"),
    ("progress=2", "progress must be true or false, got 2"),
    ("prelearn.per_trial=1", "prelearn.per_trial must be true or false, got 1"),
    ("backend=mlp backend.lrr=1", "unknown config key 'backend.lrr'; allowed keys of backend: activation,"),
    ("rewards.foo=1", "unknown config key 'rewards.foo'; allowed keys of rewards: collision, goal, move, wall"),
    ("epsilon=1.5", "epsilon must be in [0, 1], got 1.5"),
    ("trials=0", "trials must be a positive integer, got 0"),
])
def test_9_10_bad_values_name_the_key_and_write_nothing(tmp_path, cli_error, override, expected):
    d = tmp_path / "run"
    assert expected in cli_error(f"hydra.run.dir={d}", f"cache_dir={tmp_path / 'c'}", "method=gpcq",
                                 *override.split(), "experiment=quick")
    assert not d.exists() and not (tmp_path / "c").exists()


def test_9_directories_that_cannot_be_made_are_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    proc = train(f"hydra.run.dir={blocker / 'run'}", f"cache_dir={tmp_path / 'c'}", *QUICK)
    assert "cannot create the run directory" in one_line_error(proc)
    proc = train(f"hydra.run.dir={tmp_path / 'run'}", f"cache_dir={blocker / 'c'}", *QUICK)
    assert "cache_dir" in one_line_error(proc) and "not a directory" in proc.stderr
    assert not (tmp_path / "run").exists()


# 16, 17 ------------------------------------------------------------------------------------------
def test_16_train_py_runs_from_any_working_directory_and_writes_there(tmp_path):
    proc = train("method=cq", "trials=1", *QUICK, cwd=tmp_path, script=str(ROOT / "train.py"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert list(tmp_path.glob("outputs/quick/tunnel_to_goal/cq-tabular-seed0-*/summary.json"))
    assert (tmp_path / ".cache" / "prelearn").is_dir()


def test_17_result_files_have_the_users_permissions(tmp_path):
    runmod.run(config("method=gpcq", "env=isr", "trials=1", *QUICK, f"cache_dir={tmp_path / 'c'}"), tmp_path / "run",
               log=quiet)
    mask = os.umask(0)
    os.umask(mask)
    files = [tmp_path / "run" / n for n in ("config.yaml", "summary.json", "episodes.csv", "game.json")]
    files += list((tmp_path / "run" / "trials").iterdir()) + list((tmp_path / "c").iterdir())
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o666 & ~mask, f


# faults at random points -------------------------------------------------------------------------
def test_runs_killed_at_random_points_resume_to_the_uninterrupted_records(tmp_path):
    """SIGKILL and SIGINT at seeded random moments, several times; each restart with resume=true.
    The run that finally completes has the uninterrupted run's episode table byte for byte."""
    args = ("method=gpcqbd", "env=cit", "trials=8", "experiment=quick", "episodes=4000", "prelearn.episodes=2000",
            "progress=false", "resume=true", f"cache_dir={tmp_path / 'c'}")
    full = tmp_path / "full"
    proc = train(f"hydra.run.dir={full}", *args)
    assert proc.returncode == 0, proc.stderr[-2000:]
    d = tmp_path / "cut"
    rng = random.Random(13)
    kills = 0
    for sig in (signal.SIGKILL, signal.SIGINT, signal.SIGKILL, signal.SIGINT):
        p = start(f"hydra.run.dir={d}", *args)
        wait_for(lambda: (d / "config.yaml").exists() or p.poll() is not None)
        time.sleep(rng.uniform(0.0, 1.5))
        if p.poll() is None:
            p.send_signal(sig)
            kills += 1
        _, err = p.communicate(timeout=120)
        assert "Traceback" not in err, err[-2000:]
    assert kills >= 2
    proc = train(f"hydra.run.dir={d}", *args)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (d / "episodes.csv").read_bytes() == (full / "episodes.csv").read_bytes()
    assert json.loads((d / "summary.json").read_text())["complete"]


def test_resume_reads_a_run_made_before_later_keys_with_what_it_ran(tmp_path):
    """A run directory whose config predates ``partner``, ``backend.prelearn_engine`` and ``backend.deep``
    resumes when asked for what it ran (the torch engine), and the refusal otherwise names the key."""
    import yaml

    cfg = config("method=gpcq", "backend=mlp", "env=tunnel_to_goal", "experiment=quick", "trials=2", "episodes=3",
                 "prelearn.episodes=20", "max_steps=60", "backend.prelearn_engine=torch", f"cache_dir={tmp_path / 'c'}",
                 "progress=false")
    run_dir = tmp_path / "run"
    runmod.run(dict(cfg, trials=1), run_dir, log=lambda *_: None)
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    for key in ("prelearn_engine", "deep"):
        saved["backend"].pop(key)
    saved.pop("partner")
    (run_dir / "config.yaml").write_text(yaml.safe_dump(saved))
    resumed = runmod.run(dict(cfg, resume=True), run_dir, log=lambda *_: None)
    assert resumed["complete"] and resumed["trials_done"] == 2
    (run_dir / "config.yaml").write_text(yaml.safe_dump(saved))
    compiled = dict(cfg, resume=True, backend=dict(cfg["backend"], prelearn_engine="compiled"))
    with pytest.raises(runmod.ConfigError, match=r"different settings \(backend\.prelearn_engine\)$"):
        runmod.run(compiled, run_dir, log=lambda *_: None)


def test_a_ctrl_c_swallowed_by_a_c_callback_is_delivered_again(monkeypatch):
    """Ctrl-C during numba compilation can land in llvmlite's ctypes callback, which swallows it and
    prints a traceback; the CLI's hook re-raises it in the main thread and prints nothing."""
    import types

    from deepcq.runs import cli

    shown = []
    monkeypatch.setattr(sys, "__unraisablehook__", shown.append)
    swallowed = types.SimpleNamespace(exc_type=KeyboardInterrupt, exc_value=KeyboardInterrupt(), exc_traceback=None,
                                      err_msg=None, object=None)
    cli._redeliver_interrupt(swallowed)  # returns first: an interrupt raised inside the hook would be swallowed too
    with pytest.raises(KeyboardInterrupt):
        for _ in range(1000):  # then it arrives in the main thread
            time.sleep(0.001)
    assert shown == []
    other = types.SimpleNamespace(exc_type=ValueError, exc_value=ValueError("x"), exc_traceback=None, err_msg=None,
                                  object=None)
    cli._redeliver_interrupt(other)
    assert shown == [other]


def test_a_ctrl_c_while_hydra_composes_is_held_and_arrives_as_one_interrupt():
    """Raised inside OmegaConf, a KeyboardInterrupt can turn into an AttributeError or UnboundLocalError
    (one try in ten, measured); train.py holds Ctrl-C through the pre-check and Hydra's composition, and
    delivers it when the configuration is whole: always KeyboardInterrupt, never another exception."""
    import _thread
    import signal
    import threading

    from deepcq.runs import cli

    args = ["method=gpcqbd", "env=cit", "trials=8", "experiment=quick", "resume=true"]
    config_dir = Path(__file__).resolve().parents[1] / "configs"
    t0 = time.perf_counter()
    cli.precheck_overrides(args, config_dir)
    took = time.perf_counter() - t0
    before = signal.getsignal(signal.SIGINT)
    try:
        for k in range(12):  # interrupts spread over the pre-check's duration
            cli.HELD_INTERRUPT.hold()
            timer = threading.Timer(took * k / 12, _thread.interrupt_main)
            timer.start()
            cli.precheck_overrides(args, config_dir)
            timer.join()
            assert cli.HELD_INTERRUPT.pending
            with pytest.raises(KeyboardInterrupt):
                cli.ReleaseInterrupt().on_run_start(config=None)
            assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
            assert not cli.HELD_INTERRUPT.pending
    finally:
        signal.signal(signal.SIGINT, before)
