"""``python -m deepcq.compare``: both backends run through the runner, figure and table written, reruns skip."""

from __future__ import annotations

import json

import pytest

from deepcq.studies import compare

TINY = ["episodes=60", "prelearn.episodes=300", "backend.prelearn_episodes=30", "backend.warmup=32",
        "backend.batch_size=32", "max_steps=200", "progress=false"]


def test_compare_runs_both_backends_and_writes_figure_and_table(tmp_path, capsys):
    argv = ["methods=gpcq", "games=tunnel_to_goal", "trials=2", "jobs=1", "tabular_from=none",
            f"out={tmp_path / 'runs'}", f"docs={tmp_path / 'docs'}", f"cache_dir={tmp_path / 'cache'}", *TINY]
    assert compare.main(argv) == 0
    extra = compare.parse_args(argv)["extra"]
    for backend in ("tabular", "mlp"):
        d = compare.home(tmp_path / "runs", "gpcq", "tunnel_to_goal", backend, extra, 1000)
        # TINY's settings are not the defaults: the runs have directories of their own, <name>-<tag>
        assert d.parent == tmp_path / "runs" / "tunnel_to_goal" and d.name.startswith(f"gpcq-{backend}-seed0-")
        s = json.loads((d / "summary.json").read_text())
        assert s["backend"] == backend and s["complete"] and s["trials_done"] == 2 and s["episodes"] == 60
    assert (tmp_path / "docs" / "figures" / "compare_tunnel_to_goal_gpcq.png").stat().st_size > 1000
    page = (tmp_path / "docs" / "neural_compare.md").read_text()
    row = next(line for line in page.splitlines() if line.startswith("| tunnel_to_goal | gpcq |"))
    assert row.split("|")[3].strip() == "11.3 ± 0.616"  # the thesis's Table 5.3 figure for gpcq
    assert "python -m deepcq.compare" in page
    header = next(line for line in page.splitlines() if line.startswith("| game | method |")).split("|")
    assert row.split("|")[header.index(" engine ")].strip() == "compiled"  # the default engine, for gpcq
    capsys.readouterr()
    assert compare.main(argv) == 0  # finished runs are read, not rerun
    assert "0 runs to do" in capsys.readouterr().out
    # an earlier page's verdicts beside: the same page (no move), then one whose verdict was the other
    cells = row.split("|")
    verdict = cells[header.index(" within 10 % ")].strip().strip("*")
    earlier = tmp_path / "earlier.md"
    earlier.write_text(page)
    assert compare.main([*argv, f"previous={earlier}"]) == 0
    again = (tmp_path / "docs" / "neural_compare.md").read_text().splitlines()
    new_row = next(line for line in again if line.startswith("| tunnel_to_goal | gpcq |")).split("|")
    assert new_row[-3].strip() == f"{cells[header.index(' mlp / tabular ')].strip()} ({verdict})" and new_row[-2].strip() == "no"
    cells[header.index(" within 10 % ")] = " yes " if verdict == "no" else " **no** "
    earlier.write_text(page.replace(row, "|".join(cells)))
    assert compare.main([*argv, f"previous={earlier}"]) == 0
    again = (tmp_path / "docs" / "neural_compare.md").read_text().splitlines()
    moved = next(line for line in again if line.startswith("| tunnel_to_goal | gpcq |")).split("|")[-2].strip()
    assert moved == f"**{'yes' if verdict == 'no' else 'no'} → {verdict}**"


def test_an_earlier_page_that_is_not_one_is_refused_in_one_line(tmp_path, capsys):
    (tmp_path / "page.md").write_text("# not a comparison\n")
    for path in (tmp_path / "page.md", tmp_path / "missing.md"):
        assert compare.main([f"previous={path}", f"out={tmp_path}", f"docs={tmp_path}"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: previous=") and "\n" not in err


@pytest.mark.parametrize("command", ["compare", "reproduce"])
def test_ctrl_c_is_one_line_and_exit_130(command, tmp_path, capsys, monkeypatch):
    """Ctrl-C while the runs go (joblib would print its traceback): one line, exit 130; the runs keep
    their checkpoints (docs/reliability.md) and the same command resumes them."""
    from deepcq.studies import reproduce

    def interrupt(*_args, **_kw):
        raise KeyboardInterrupt

    module = compare if command == "compare" else reproduce
    monkeypatch.setattr(module, "launch", interrupt)
    argv = ["methods=gpcq", "games=tunnel_to_goal", "trials=1", "jobs=1", f"out={tmp_path / 'runs'}",
            f"cache_dir={tmp_path / 'cache'}", *(o for o in TINY if command == "compare" or not o.startswith("backend."))]
    if command == "compare":
        argv += ["tabular_from=none", f"docs={tmp_path / 'docs'}"]
    assert module.main(argv) == 130
    err = capsys.readouterr().err.strip()
    assert err.startswith("interrupted:") and "rerun the same command" in err and "\n" not in err


def test_tabular_side_read_from_a_complete_reproduction_cell_of_the_same_settings(tmp_path):
    import yaml

    from deepcq.studies.reproduce import cell_config

    repro = tmp_path / "thesis" / "isr" / "gpcq-tabular-seed0"
    repro.mkdir(parents=True)
    (repro / "summary.json").write_text(json.dumps({"complete": True, "trials": 50}))
    (repro / "config.yaml").write_text(yaml.safe_dump(cell_config("gpcq", "isr", 50, [])))
    args = compare.parse_args([f"tabular_from={tmp_path / 'thesis'}", f"out={tmp_path / 'runs'}"])
    assert compare.source_dir(args, "gpcq", "isr", "tabular") == repro
    assert compare.source_dir(args, "gpcq", "isr", "mlp") == tmp_path / "runs" / "isr" / "gpcq-mlp-seed0"
    assert compare.source_dir(args, "gpcq", "cmu", "tabular") == tmp_path / "runs" / "cmu" / "gpcq-tabular-seed0"
    # an mlp-only override leaves the tabular side as it is; one that changes both does not read the reproduction
    args = compare.parse_args([f"tabular_from={tmp_path / 'thesis'}", f"out={tmp_path / 'runs'}", "backend.lr=0.0003"])
    assert compare.source_dir(args, "gpcq", "isr", "tabular") == repro
    assert compare.source_dir(args, "gpcq", "isr", "mlp").name.startswith("gpcq-mlp-seed0-")
    args = compare.parse_args([f"tabular_from={tmp_path / 'thesis'}", f"out={tmp_path / 'runs'}", "episodes=2000"])
    own = compare.source_dir(args, "gpcq", "isr", "tabular")
    assert own.parent == tmp_path / "runs" / "isr" and own.name.startswith("gpcq-tabular-seed0-")
    assert compare.tabular_counterpart(args, repro) == repro  # a run is its own counterpart outside backend.*


def test_pages_default_under_outputs_never_the_committed_docs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert compare.parse_args([])["docs"] == tmp_path / "outputs" / "compare" / "docs"
    assert compare.parse_args(["docs=docs"])["docs"].resolve() == tmp_path / "docs"


@pytest.mark.parametrize("arg, word", [("games=nope", "nope"), ("methods=dqn", "dqn"), ("trials=0", "trials"),
                                       ("jobs", "key=value"), ("backend.lr=-1", "lr")])
def test_bad_arguments_one_line(arg, word, capsys, tmp_path):
    assert compare.main([arg, f"out={tmp_path}", f"docs={tmp_path}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and word in err and "\n" not in err


def test_welch_p_value_and_bootstrap_interval_of_the_ratio():
    import numpy as np

    rng = np.random.default_rng(1)
    tab = 10 + rng.normal(0, 1, (50, 100))
    same = 10 + rng.normal(0, 1, (50, 100))
    p, (lo, hi) = compare.statistics(tab, same)
    assert p > 0.01 and lo < 1.0 < hi
    slower = 12 + rng.normal(0, 1, (20, 100))
    p, (lo, hi) = compare.statistics(tab, slower)
    assert p < 1e-6 and 1.15 < lo < 1.2 < hi < 1.25


def test_two_invocations_of_other_settings_never_share_a_cell_and_the_same_settings_resume(tmp_path):
    """reproduce (tabular, quick) stands for every study: episodes=30 and episodes=40 get directories of their
    own; trials=3 at episodes=30 resumes the first, its two trials kept byte for byte; no override: the plain name."""
    from deepcq.studies import reproduce

    base = ["methods=gpcq", "games=tunnel_to_goal", "jobs=1", f"out={tmp_path}", "prelearn.episodes=100",
            "progress=false", f"cache_dir={tmp_path / 'cache'}"]
    cells = {}
    for episodes in (30, 40):
        assert reproduce.main([*base, "trials=2", f"episodes={episodes}"]) == 0
        extra = reproduce.parse_args([*base, f"episodes={episodes}"])["extra"]
        cells[episodes] = reproduce.cell_dir(tmp_path, "gpcq", "tunnel_to_goal",
                                             tag=reproduce.cell_tag("gpcq", "tunnel_to_goal", extra))
    assert cells[30] != cells[40] and all(reproduce.is_tagged(d.name) for d in cells.values())
    first = {p.name: p.read_bytes() for p in (cells[30] / "trials").glob("trial_*.npz")}
    assert reproduce.main([*base, "trials=3", "episodes=30"]) == 0
    after = {p.name: p.read_bytes() for p in (cells[30] / "trials").glob("trial_*.npz")}
    assert sorted(after) == ["trial_000.npz", "trial_001.npz", "trial_002.npz"]
    assert all(after[name] == data for name, data in first.items())
    s = json.loads((cells[30] / "summary.json").read_text())
    assert s["trials_done"] == 3 and s["episodes"] == 30
    assert json.loads((cells[40] / "summary.json").read_text())["episodes"] == 40
    assert reproduce.cell_tag("gpcq", "tunnel_to_goal", ["progress=false", "trials=7", "cache_dir=x"]) == ""
    assert reproduce.cell_tag("gpcq", "pursuit1", [], cap=500) != ""  # another pursuit cap is another setting


def test_the_page_shows_every_mlp_run_and_pairs_each_with_the_tabular_run_of_its_settings(tmp_path):
    """Made-up run directories (the page reads only summary.json, config.yaml and trials/*.npz): two mlp runs
    of gpcq, at the defaults and at backend.lr=0.0003 (its own directory), both beside the one tabular run;
    one at episodes=200 has no tabular run of its settings and no row."""
    import numpy as np
    import yaml

    from deepcq.studies.reproduce import cell_config

    def made(backend: str, extra: list[str], steps: float) -> None:
        cfg = cell_config("gpcq", "tunnel_to_goal", 2, [f"backend={backend}", *extra])
        d = compare.home(tmp_path / "runs", "gpcq", "tunnel_to_goal", backend, extra, 1000)
        (d / "trials").mkdir(parents=True)
        (d / "config.yaml").write_text(yaml.safe_dump(cfg))
        for i in range(2):
            np.savez(d / "trials" / f"trial_{i:03d}.npz", steps=np.full(200, steps + i))
        (d / "summary.json").write_text(json.dumps({
            "complete": True, "steps_mean": steps + 0.5, "steps_std": 0.5, "trials_done": 2, "episodes": 200,
            "truncated_share": 0.0, "agent_steps_per_s": 1000.0}))

    made("tabular", [], 12.0)
    made("mlp", [], 13.0)
    made("mlp", ["backend.lr=0.0003"], 14.0)
    made("mlp", ["episodes=200"], 15.0)
    args = compare.parse_args([f"out={tmp_path / 'runs'}", f"docs={tmp_path / 'docs'}", "tabular_from=none"])
    page = compare.write_docs(args).read_text()
    rows = [line.split(" | ")[1:6] for line in page.splitlines() if line.startswith("| tunnel_to_goal |")]
    tag = compare.home(tmp_path, "gpcq", "tunnel_to_goal", "mlp", ["backend.lr=0.0003"], 1000).name.rsplit("-", 1)[1]
    assert rows == [["gpcq", "11.3 ± 0.616", "12.5 ± 0.5", "2 x 200", "13.5 ± 0.5"],
                    [f"gpcq ({tag})", "11.3 ± 0.616", "12.5 ± 0.5", "2 x 200", "14.5 ± 0.5"]]
    for name in ("compare_tunnel_to_goal_gpcq.png", f"compare_tunnel_to_goal_gpcq_{tag}.png"):
        assert (tmp_path / "docs" / "figures" / name).stat().st_size > 1000
