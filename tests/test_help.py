"""--help of every command: keys, defaults, what it writes and how long it takes, exit 0; train.py's help
generated from the settings dataclasses' field comments (deepcq/runs/help.py); the studies' pages default
under outputs/, and the Makefile's targets ask for the committed ones."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import pytest

from deepcq.runs import help as run_help

ROOT = Path(__file__).resolve().parents[1]


def _in_process(main, argv) -> int:
    """``main(argv)``'s exit status: its return value, or the code of the SystemExit argparse raises."""
    try:
        return main(argv) or 0
    except SystemExit as exc:
        return exc.code


def _commands():
    from deepcq.envs import docs as envs_docs
    from deepcq.studies import bench, compare, deep_baselines, extensions, report, reproduce
    from deepcq.viewers import evaluate, plot
    from deepcq import warmup

    return {"compare": compare.main, "reproduce": reproduce.main, "report": report.main, "extensions": extensions.main,
            "deep_baselines": deep_baselines.main, "bench": bench.main, "plot": plot.main, "evaluate": evaluate.main,
            "warmup": warmup.main, "envs.docs": envs_docs.main,
            "bench scaling": lambda a: bench.main(["scaling", *a]), "bench learning": lambda a: bench.main(["learning", *a]),
            "bench torchrl_env": lambda a: bench.main(["torchrl_env", *a]),
            "bench tables": lambda a: bench.main(["tables", *a])}


@pytest.mark.parametrize("name", list(_commands()))
@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_every_command_answers_help_with_what_it_writes_and_takes(name, flag, capsys):
    assert _in_process(_commands()[name], [flag]) == 0
    out = capsys.readouterr().out
    assert "usage:" in out and "writes" in out and ("takes" in out or "second" in out), out
    if name in ("compare", "reproduce", "extensions", "deep_baselines"):  # key=value commands: every key, its default
        from deepcq.studies import compare, deep_baselines, extensions, reproduce

        keys = {"compare": compare.KEYS, "reproduce": reproduce.KEYS, "deep_baselines": deep_baselines.KEYS,
                "extensions": extensions.keys()}[name]
        for key, spec in keys.items():
            assert re.search(rf"^  {key} .*\[{re.escape(spec.default or 'none')}\]$", out, re.M), key


def test_train_py_benchmarl_task_and_a_thin_command_answer_help_in_their_own_process():
    procs = [subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for cmd in ([sys.executable, "train.py", "--help"], [sys.executable, "-m", "deepcq.benchmarl_task", "-h"],
                         [sys.executable, "-m", "deepcq.compare", "--help"])]
    outs = [p.communicate(timeout=120) for p in procs]
    for proc, (out, err) in zip(procs, outs):
        assert proc.returncode == 0, err
    assert outs[0][0] == run_help.help_text(ROOT / "configs")
    assert "--frames" in outs[1][0] and "writes" in outs[1][0]  # without BenchMARL installed too
    assert "key=value" in outs[2][0]


def _settings():
    from deepcq.neural.config import DeepConfig, MLPConfig
    from deepcq.params import Params, Prelearn, RunSettings

    return ((RunSettings, ""), (Params, ""), (Prelearn, "prelearn."), (MLPConfig, "backend."), (DeepConfig, "backend.deep."))


def test_every_settings_field_has_a_meaning_and_appears_in_train_py_help():
    text = run_help.help_text()
    for cls, prefix in _settings():
        meanings = run_help.field_meanings(cls)
        for f in dataclasses.fields(cls):
            assert meanings.get(f.name), f"{cls.__name__}.{f.name} has no comment saying what it means"
            if dataclasses.is_dataclass(f.default_factory() if f.default is dataclasses.MISSING else f.default) or (
                    cls.__name__ == "Prelearn" and f.name == "window"):  # a group, or set from the run's window
                continue
            entry = re.search(rf"^  {re.escape(prefix + f.name)} \((.+), default (.+?)[;)].*\n((?:      .*\n)+)", text, re.M)
            assert entry, prefix + f.name
            assert " ".join(entry.group(3).split()) == meanings[f.name]
    from deepcq.envs.game import DEFAULT_REWARDS

    for key, value in DEFAULT_REWARDS.items():
        assert run_help.REWARD_MEANINGS.get(key) and f"  rewards.{key} (float, default {value})" in text


def test_a_field_without_a_comment_has_no_meaning_and_a_comment_above_counts():
    @dataclasses.dataclass
    class Example:
        a: int = 1  # the first
        # the second, said
        # over two lines
        b: int = 2
        c: int = 3

    assert run_help.field_meanings(Example) == {"a": "the first", "b": "the second, said over two lines", "c": ""}


def test_train_py_help_lists_the_config_groups_and_hides_the_schema_entries():
    groups = {g: (opts, default) for g, opts, default in run_help.groups()}
    assert set(groups) == {"method", "backend", "env", "logger", "experiment"}
    assert groups["backend"] == (["mlp", "tabular"], "tabular") and groups["experiment"][1] == "thesis"
    assert "_schema" not in run_help.help_text()
    assert "partner (str, default random; one of random, nearest, significant, experienced)" in run_help.help_text()


def test_studies_write_their_pages_under_outputs_by_default(tmp_path, monkeypatch):
    from deepcq.studies import compare, deep_baselines, extensions, scaling

    monkeypatch.chdir(tmp_path)
    for study, args in (("compare", compare.parse_args([])), ("deep_baselines", deep_baselines.parse_args([])),
                        ("extensions", extensions.parse_args(["stop"]))):
        assert args["docs"] == tmp_path / "outputs" / study / "docs"
    assert scaling.FIGURE.startswith("outputs/")
    from deepcq.envs import docs as envs_docs

    monkeypatch.setattr(envs_docs, "build", lambda: "page")  # the page's content is test_envs's; here, where it goes
    assert envs_docs.main([]) == 0 and (tmp_path / "outputs" / "envs" / "docs" / "envs.md").read_text() == "page"
    assert envs_docs.main(["docs=here"]) == 0 and (tmp_path / "here" / "envs.md").exists()


def test_the_makefile_targets_that_regenerate_committed_pages_ask_for_them():
    text = (ROOT / "Makefile").read_text()
    recipes = {m.group(1): m.group(2) for m in re.finditer(r"^([a-z-]+):.*\n((?:\t.*\n)+)", text, re.M)}
    assert recipes["report"].count("deepcq.report --docs docs") == 1
    assert "deepcq.report --docs docs" in recipes["reproduce"]
    assert recipes["extensions"].count("docs=docs") == 4
    assert "deepcq.envs.docs docs=docs" in recipes["docs"]


def test_evaluate_refuses_to_overwrite_a_tracked_file_unless_told(tmp_path, capsys):
    import shutil

    from deepcq.viewers import evaluate

    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    (tmp_path / "docs").mkdir()
    gif = tmp_path / "docs" / "rollout.gif"
    gif.write_bytes(b"committed")
    for cmd in (["init", "-q"], ["add", "docs/rollout.gif"]):
        subprocess.run(["git", "-C", str(tmp_path), *cmd], check=True, capture_output=True)
    assert evaluate.main([str(tmp_path / "no_run"), "--gif", str(gif)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "tracks" in err and "--overwrite" in err
    assert evaluate.main([str(tmp_path / "no_run"), "--gif", str(gif), "--overwrite"]) == 2  # now: no run there
    assert "not a run directory" in capsys.readouterr().err
