"""The benchmark runs end to end on a tiny budget and writes records of the documented schema."""

import json

import pytest

from deepcq.studies import bench
from deepcq.methods import THESIS_METHODS


def test_bench_writes_one_record_per_measurement(tmp_path):
    out = tmp_path / "bench.jsonl"
    recs = bench.main(["--json", str(out), "--envs", "tunnel_to_goal", "isr", "--episodes", "5",
                       "--prelearn-episodes", "20", "--python-steps", "50", "--repeat", "1", "--no-pin"])
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert lines == recs
    for r in lines:
        assert set(r) == set(bench.RECORD_KEYS)
        assert r["phase"] in bench.PHASES and r["backend"] in ("tabular", "tabular-python")
        assert isinstance(r["agent_steps"], int) and r["agent_steps"] > 0
        assert r["seconds"] > 0 and r["agent_steps_per_s"] == pytest.approx(r["agent_steps"] / r["seconds"])
    compiled = [(r["method"], r["env"], r["phase"]) for r in lines if r["backend"] == "tabular"]
    python = [(r["method"], r["env"], r["phase"]) for r in lines if r["backend"] == "tabular-python"]
    expect = [(bench.PRELEARN_METHOD, e, "prelearn") for e in ("tunnel_to_goal", "isr")]
    expect += [(m, e, "multi") for e in ("tunnel_to_goal", "isr") for m in THESIS_METHODS]
    assert sorted(compiled) == sorted(expect) and sorted(python) == sorted(expect)


def test_bench_without_python_and_baselines_only(tmp_path):
    recs = bench.main(["--envs", "tunnel_to_goal", "--methods", "jsq", "independent", "--episodes", "3",
                       "--no-python", "--repeat", "1", "--no-pin"])
    assert [(r["method"], r["phase"], r["backend"]) for r in recs] == [("jsq", "multi", "tabular"),
                                                                       ("independent", "multi", "tabular")]


def test_target_check_flags_slow_cq_methods_on_isr_and_cmu():
    fast = bench.record("gpcq", "isr", "tabular", "multi", 2_000_000, 1.0)
    slow = bench.record("cq", "cmu", "tabular", "multi", 900_000, 1.0)
    other = bench.record("jsaq", "cmu", "tabular", "multi", 10, 1.0)  # baselines are not targeted
    assert bench.target_check([fast, other]) == (True, [])
    ok, msgs = bench.target_check([fast, slow])
    assert not ok and len(msgs) == 1 and "cq on cmu" in msgs[0]


@pytest.mark.parametrize("args, problem", [(["--envs", "nowhere"], "unknown env"), (["--methods", "xq"], "unknown method"),
                                           (["--episodes", "0"], "--episodes"),
                                           (["--methods", "qmix"], "times the thesis's methods")])
def test_bench_rejects_bad_arguments_in_one_line(args, problem, capsys):
    with pytest.raises(SystemExit) as info:
        bench.main(args)
    assert info.value.code == 2 and problem in capsys.readouterr().err.strip().splitlines()[-1]
