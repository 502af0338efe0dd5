"""python -m deepcq.warmup: every registered method is warmed on the backends it runs on, bad parts are one line."""

from deepcq import warmup
from deepcq.methods import METHODS


def test_the_parts_cover_every_method_on_each_of_its_backends_once():
    runs = [(part, m) for part in warmup.PARTS for m, o in warmup._runs(part) if "backend.engine=torch" not in o]
    tabular = [m for part, m in runs if part == "tabular"]
    mlp = [m for part, m in runs if part != "tabular"]
    assert sorted(mlp) == sorted(METHODS)  # every method runs with networks, on its default engine
    torch_engine = [[m for m, o in warmup._runs(part) if "backend.engine=torch" in o] for part in ("mlp-cq", "mlp-others")]
    # and the torch engine's training step once where the default is compiled: the CQ family's, the baselines'
    assert [[METHODS[m].family for m in ms] for ms in torch_engine] == [["cq"], ["jsq"]]
    assert sorted(tabular) == sorted(m for m, spec in METHODS.items() if spec.family != "deep")
    halves = [p for half in warmup.HALVES for p in half.split(",")]
    assert sorted(halves) == sorted(warmup.PARTS)


def test_an_unknown_part_is_one_line(capsys):
    assert warmup.main(["tabular,gpu"]) == 2
    assert capsys.readouterr().err == "error: unknown part 'gpu'; allowed: tabular, mlp-cq, mlp-others\n"
