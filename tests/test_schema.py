"""The run config's schema (deepcq/runs/schema.py): every default defined once, in the settings dataclasses;
the YAML files carry only what differs; types checked by the schema, for Hydra and for plain dicts."""

from __future__ import annotations

import dataclasses
import pickle
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepcq.runs import schema
from deepcq.envs.game import DEFAULT_REWARDS
from deepcq.neural.config import DeepConfig, MLPConfig
from deepcq.params import Params, Prelearn, RunSettings
from deepcq.runs.run import ConfigError, check_config

ROOT = Path(__file__).resolve().parents[1]


def composed(*overrides: str):
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        return compose(config_name="config", overrides=list(overrides))


def _as_config(obj, skip=()) -> dict:
    """A settings dataclass's defaults as the composed config holds them (tuples as lists)."""
    out = {}
    for f in dataclasses.fields(obj):
        if f.name in skip:
            continue
        v = getattr(obj, f.name)
        out[f.name] = _as_config(v) if dataclasses.is_dataclass(v) else list(v) if isinstance(v, tuple) else v
    return out


def test_composed_defaults_are_the_dataclasses_defaults():
    cfg = OmegaConf.to_container(composed("experiment=thesis"), resolve=True)
    top = {**_as_config(RunSettings()), **_as_config(Params(), skip=("prelearn",))}
    assert {k: cfg[k] for k in top} == top
    assert cfg["prelearn"] == _as_config(Prelearn(), skip=("window",))
    assert cfg["rewards"] == DEFAULT_REWARDS
    mlp = OmegaConf.to_container(composed("backend=mlp").backend, resolve=True)
    assert mlp.pop("name") == "mlp"
    # the one default set by the yaml: the engine, resolved from the method (gpcq: compiled), not the field's torch
    assert mlp.pop("engine") == "compiled" and MLPConfig().engine == "torch"
    assert mlp == {k: v for k, v in _as_config(MLPConfig()).items() if k != "engine"}
    assert mlp["deep"] == _as_config(DeepConfig())
    mlp["engine"] = "torch"
    assert MLPConfig.from_dict(mlp) == MLPConfig()


def test_yaml_files_carry_only_what_differs():
    main = yaml.safe_load((ROOT / "configs/config.yaml").read_text())
    assert set(main) == {"defaults", "hydra"} and main["defaults"][0] == "run_schema"
    for path in (ROOT / "configs/backend").glob("*.yaml"):
        cfg = yaml.safe_load(path.read_text())
        resolved = {"engine": "${default_engine:${method.name},${backend.features},${backend.device}}"} \
            if path.stem == "mlp" else {}  # a default that depends on the method (docs/neural.md, "Compiled ...")
        assert cfg == {"defaults": [f"{path.stem}_schema"], "name": path.stem, **resolved}, path


def test_a_new_default_reaches_the_schema(monkeypatch):
    """The schema is derived, not copied: a field's default in its dataclass is the schema's."""
    fields = {f.name: f for f in dataclasses.fields(MLPConfig)}
    monkeypatch.setattr(fields["warmup"], "default", 777)
    probe = schema.structured.__wrapped__(MLPConfig, name="ProbeSchema")  # uncached: the registered one stays
    assert OmegaConf.structured(probe).warmup == 777


@pytest.mark.parametrize("bad, message", [
    ({"seed": True}, "seed must be an integer, got True"),
    ({"p_th": "abc"}, "p_th must be a number, got 'abc'"),
    ({"prelearn": {"episodes": 1.5}}, "prelearn.episodes must be an integer, got 1.5"),
    ({"backend": {"name": "mlp", "hidden": 3}}, "backend.hidden must be a list of integers, got 3"),
    ({"backend": {"name": "mlp", "deep": {"mixer_width": 8}}},
     "unknown config key 'backend.deep.mixer_width'; allowed keys of backend.deep: activation, adam_eps,"),
    ({"colour": "red"}, "unknown config key 'colour'; allowed top-level keys: alpha, backend,"),
])
def test_plain_dicts_meet_the_schema_in_one_line(bad, message):
    cfg = OmegaConf.to_container(composed("experiment=quick", "backend=mlp" if "backend" in bad else "backend=tabular"),
                                 resolve=True)
    for key, value in bad.items():
        cfg[key] = {**cfg[key], **value} if isinstance(value, dict) and key in cfg else value
    with pytest.raises(ConfigError) as e:
        check_config(cfg)
    assert str(e.value).startswith(message) and "\n" not in str(e.value)


def test_ranges_are_the_dataclasses_checks():
    cfg = OmegaConf.to_container(composed("experiment=quick", "epsilon=1.5"), resolve=True)
    with pytest.raises(ConfigError, match=r"^epsilon must be in \[0, 1\], got 1.5$"):
        check_config(cfg)
    with pytest.raises(ValueError, match="^trials must be a positive integer, got 0$"):
        RunSettings(trials=0)


def test_composed_config_pickles():
    """The joblib launcher sends each job's config pickled: the schema classes are found by name."""
    cfg = composed("backend=mlp")
    back = pickle.loads(pickle.dumps(cfg))
    assert back == cfg and OmegaConf.get_type(back.backend).__name__ == "MlpBackendSchema"
