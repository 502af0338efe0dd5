"""The scaling study: JSQ/JSAQ refuse before allocating (CLI), the scaling and learning benches' schema."""

from __future__ import annotations

import json

import numpy as np
import pytest

from deepcq.studies import bench, scaling
from deepcq.envs.generated import generated_game
from deepcq.methods import get_method
from deepcq.params import Params, Prelearn
from deepcq.tabular.learner import check_memory, prelearn, run_cq


@pytest.mark.parametrize("method, shape", [("jsq", "8 x 4e+26 x 4"), ("jsaq", "1 x 4e+26 x 65536")])
def test_jsq_and_jsaq_refuse_from_the_cli_in_one_line(tmp_path, cli_error, method, shape):
    line = cli_error(f"hydra.run.dir={tmp_path / 'run'}", "env=generated", "env.size=64", "env.n_agents=8",
                     f"method={method}", "experiment=quick")
    assert line.startswith(f"error: {method} on generated-64x64-8a-swap-s0 needs a {shape} table = ")
    assert "GiB, over memory_limit 4.00 GiB" in line
    assert not (tmp_path / "run").exists()  # refused before anything was written


def test_memory_limit_override_refuses_a_small_table_too(tmp_path, cli_error):
    line = cli_error(f"hydra.run.dir={tmp_path}", "env=isr", "method=jsaq", "memory_limit=1000", "experiment=quick")
    assert line == "error: jsaq on isr needs a 1 x 1849 x 16 table = 0.00 GiB, over memory_limit 0.00 GiB"


def test_check_memory_states_the_needed_size():
    game = generated_game(128, 2, 0)
    with pytest.raises(MemoryError, match=r"jsq on generated-128x128-2a-swap-s0 needs a 2 x 69605649 x 4 table = 4\.15 GiB"):
        check_memory(game, "jsq")


def test_exact_prelearned_matches_converged_prelearning():
    game = generated_game(16, 2, 0)
    exact = scaling.exact_prelearned(game)
    learned = prelearn(game, Prelearn(episodes=3000), 0)
    for k in range(2):  # same greedy path length from the start
        for q in (exact.q, learned.q):
            pos, t = int(game.starts[k]), 0
            while pos != game.goals[k] and t < 500:
                pos, t = int(game.nbr[pos, int(np.argmax(q[k, pos]))]), t + 1
            assert t == -int(exact.q[k, game.starts[k]].max()) + 1
    seen = learned.er_n > 0
    assert np.array_equal(exact.er[seen], learned.er[seen])
    run_cq(game, get_method("gpcq"), Params(), exact, 0, episodes=3)


def test_scaling_bench_schema(tmp_path):
    out, fig = tmp_path / "s.json", tmp_path / "s.png"
    recs = bench.main(["scaling", "--json", str(out), "--figure", str(fig), "--sizes", "8", "16", "--agents", "2", "8",
                       "--budget", "2000", "--baseline-episodes", "2", "--max-steps", "200", "--repeat", "1",
                       "--methods", "independent", "jsq", "jsaq", "gpcq", "--quiet"])
    data = json.loads(out.read_text())
    assert fig.stat().st_size > 0 and data["records"] == recs
    assert {"command", "config", "records", "fits", "gpcq_speed_ratio", "wall_s"} <= set(data)
    for r in recs:
        assert set(r) == set(scaling.RECORD_KEYS)
    status = {(r["size"], r["n_agents"], r["method"]): r["status"] for r in recs}
    assert status[(8, 8, "gpcq")] == "infeasible"  # 8 agents do not fit an 8 x 8 maze
    assert status[(16, 8, "jsq")] == "refused" and status[(16, 2, "jsq")] == "ok"
    for r in recs:
        if r["status"] == "ok":
            assert r["agent_steps"] > 0 and r["agent_steps_per_s"] > 0 and r["table_bytes"] > 0
        if r["status"] == "refused":
            assert r["need_bytes"] > 4 * 2**30
        if r["method"] == "gpcq" and r["status"] == "ok":
            assert r["dense_bytes"] == scaling.DENSE_BYTES_PER_AGENT_STATE * r["cells"] * r["n_agents"]
            assert r["dense_bytes"] + r["sparse_bytes"] <= r["table_bytes"] and r["augmented_pairs"] >= 0


def test_learning_bench_schema(tmp_path):
    out = tmp_path / "l.json"
    recs = bench.main(["learning", "--json", str(out), "--sizes", "8", "--agents", "2", "--trials", "1",
                       "--cq-episodes", "100", "--baseline-episodes", "100", "--prelearn", "8:300", "--quiet"])
    assert json.loads(out.read_text())["records"] == recs
    assert [r["method"] for r in recs] == ["independent", "gpcq", "gpcqwu"]
    for r in recs:
        assert r["optimum_kind"] == "exact" and r["optimum"] > 0 and r["steps_mean"] >= r["optimum"]


def test_learning_bench_mlp_fit_and_options(tmp_path, capsys):
    recs = bench.main(["learning", "--sizes", "8", "--agents", "2", "--trials", "1", "--methods", "gpcq-mlp",
                       "--mlp-sizes", "8", "--mlp-prelearn", "fit", "--mlp-option", "fit_steps=500",
                       "--cq-episodes", "5", "--prelearn", "8:2000", "--max-steps", "300", "--quiet"])
    assert [(r["method"], r["backend"]) for r in recs] == [("gpcq", "mlp-fit")]
    assert recs[0]["optimum"] <= recs[0]["steps_mean"] <= 300
    with pytest.raises(SystemExit) as e:
        bench.main(["learning", "--mlp-option", "colour=red"])
    assert e.value.code == 2 and "unknown backend option 'colour'" in capsys.readouterr().err


def test_plain_bench_is_unchanged_by_the_subcommands():
    recs = bench.main(["--envs", "tunnel_to_goal", "--methods", "independent", "--episodes", "3", "--no-python",
                       "--repeat", "1", "--no-pin"])
    assert [(r["method"], r["backend"]) for r in recs] == [("independent", "tabular")]


def test_rows_name_a_method_and_a_registered_backend(capsys):
    assert scaling.parse_row("gpcq") == ("gpcq", "tabular") and scaling.parse_row("gpcq-mlp") == ("gpcq", "mlp")
    assert [scaling.parse_row(scaling.row_name(r)) for r in scaling.SCALING_ROWS] == list(scaling.SCALING_ROWS)
    with pytest.raises(ValueError, match="^unknown backend 'jax'; allowed: tabular, mlp$"):
        scaling.parse_row("gpcq-jax")
    with pytest.raises(ValueError, match="^unknown method 'xq'"):
        scaling.parse_row("xq-mlp")
    for argv, problem in ((["--methods", "gpcq-jax"], "unknown backend 'jax'"),
                          (["--methods", "jsq-mlp"], "measures cq on the mlp backend")):
        with pytest.raises(SystemExit) as e:
            bench.main(["scaling", *argv])
        assert e.value.code == 2 and problem in capsys.readouterr().err.strip().splitlines()[-1]
