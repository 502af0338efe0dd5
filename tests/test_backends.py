"""The backend registry: its names, its one-line refusals, and a runner that imports torch only for mlp."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepcq import backends
from deepcq.studies import bench, scaling
from deepcq.runs import run as runmod

ROOT = Path(__file__).resolve().parents[1]


def test_registry_names_and_the_unknown_backend_line():
    assert list(backends.BACKENDS) == ["tabular", "mlp"]
    assert all(b.name == name for name, b in backends.BACKENDS.items())
    with pytest.raises(ValueError, match=r"^unknown backend 'jax'; allowed: tabular, mlp$"):
        backends.get_backend("jax")


def test_unknown_backend_is_a_config_error_listing_the_registry():
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = OmegaConf.to_container(compose(config_name="config", overrides=["experiment=quick"]), resolve=True)
    cfg["backend"] = {"name": "jax"}
    with pytest.raises(runmod.ConfigError, match="^unknown backend 'jax'; allowed: tabular, mlp$"):
        runmod.check_config(cfg)


def test_every_backend_has_its_benchmark_and_scaling_measurement():
    assert set(bench.BENCHMARKS) == set(backends.BACKENDS)
    assert set(scaling.MEASUREMENTS) == set(backends.BACKENDS) == set(scaling.MEASURED_FAMILIES)


def test_the_runner_and_the_studies_import_torch_only_when_the_mlp_backend_is_used():
    code = ("import sys, deepcq.runs.run, deepcq.backends, deepcq.prelearning, deepcq.studies.scaling, deepcq.studies.bench, "
            "deepcq.compare; print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


def _unit(module: str) -> str:
    """A top-level module, or a subpackage (deepcq.neural, deepcq.tabular, deepcq.envs) as a whole."""
    return ".".join(module.split(".")[:2])


def _imports() -> dict[str, set[tuple[str, str]]]:
    """unit -> {(imported unit, imported name)} over every import in deepcq, in functions too."""
    import ast

    files = {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): p
             for p in (ROOT / "deepcq").rglob("*.py")}
    out: dict[str, set[tuple[str, str]]] = {}
    for module, path in files.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("deepcq") and not node.level:
                for alias in node.names:
                    target = f"{node.module}.{alias.name}"
                    target = target if target in files else node.module
                    if target != "deepcq" and _unit(target) != _unit(module):
                        out.setdefault(_unit(module), set()).add((_unit(target), alias.name))
    return out


def test_no_two_parts_of_deepcq_import_each_other_and_no_private_name_crosses():
    imports = _imports()
    graph = {u: {v for v, _ in targets} for u, targets in imports.items()}

    def reaches(a: str, b: str, seen=()) -> bool:
        return any(n == b or (n not in seen and reaches(n, b, (*seen, n))) for n in graph.get(a, ()))

    assert [(u, v) for u in graph for v in graph[u] if reaches(v, u)] == []
    assert [(u, v, name) for u, targets in imports.items() for v, name in targets if name.startswith("_")] == []
    assert "deepcq.runs" not in graph["deepcq.neural"] and "deepcq.runs" not in graph["deepcq.tabular"]
    assert "deepcq.neural" not in (ROOT / "deepcq" / "runs" / "run.py").read_text()  # the runner: through the backends


@pytest.mark.parametrize("method", ["jsq", "gpcq"])
def test_the_runner_batches_mlp_trials_and_a_batch_changes_no_trial(tmp_path, method):
    """``backend.batch_trials`` through the runner, for a baseline and a CQ-family method: three trials
    in batches of two end with the episode table of three trained one at a time."""
    common = ["backend=mlp", f"method={method}", "env=tunnel_to_goal", "experiment=quick", "trials=3", "episodes=5",
              "max_steps=60", "prelearn.episodes=20", "backend.prelearn_episodes=10", "backend.warmup=16",
              "backend.batch_size=16", "backend.num_threads=1", "progress=false", f"cache_dir={tmp_path / 'c'}"]
    tables = []
    for size in (2, 1):
        with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
            cfg = OmegaConf.to_container(compose(config_name="config", overrides=[*common, f"backend.batch_trials={size}"]),
                                         resolve=True)
        runmod.run(cfg, tmp_path / str(size), log=lambda *_: None)
        tables.append((tmp_path / str(size) / "episodes.csv").read_bytes())
    assert tables[0] == tables[1] and tables[0].count(b"\n") == 1 + 3 * 5
