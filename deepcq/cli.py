"""Command-line checks that turn Hydra's multi-line errors into one clear line."""

from __future__ import annotations

import sys
from pathlib import Path


def _variants(overrides: list[str]) -> list[list[str]]:
    """Override lists that together try every value of every sweep once (others at their first value)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    keys, values = [], []
    for text in overrides:
        ov = parser.parse_override(text)
        keys.append(ov.get_key_element())
        values.append(list(ov.sweep_string_iterator()) if ov.is_sweep_override() else [ov.get_value_element_as_str()])
    base = [f"{k}={v[0]}" for k, v in zip(keys, values)]
    variants = [base]
    for i, vals in enumerate(values):
        for v in vals[1:]:
            variants.append(base[:i] + [f"{keys[i]}={v}"] + base[i + 1 :])
    return variants


def precheck_overrides(argv: list[str], config_dir: str) -> None:
    """Compose the config with ``argv``'s overrides; on failure print one line and exit 2."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    overrides = [a for a in argv if "=" in a and not a.startswith("-") and not a.startswith("hydra")]
    overrides = [a for a in overrides if not a.lstrip("+~").startswith("hydra/")]
    try:
        with initialize_config_dir(version_base="1.3", config_dir=str(Path(config_dir).resolve())):
            configs = [compose(config_name="config", overrides=v) for v in _variants(overrides)]
        from omegaconf import OmegaConf

        from deepcq.run import check_config

        for cfg in configs:
            check_config(OmegaConf.to_container(cfg, resolve=True))
    except (HydraException, OmegaConfBaseException, ValueError) as exc:
        print(f"error: {_one_line(exc, config_dir)}", file=sys.stderr)
        sys.exit(2)


def _one_line(exc: Exception, config_dir: str) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    msg = lines[0] if lines else type(exc).__name__
    if "Could not find" in msg:
        options = []
        for ln in lines[2:]:
            if ln.startswith("Config search path"):
                break
            options.append(ln)
        msg = msg.removeprefix("In 'config': ")
        return f"{msg}; allowed: {', '.join(options)}"
    if msg.startswith("Could not override"):
        key = msg.split("'")[1] if "'" in msg else msg
        return f"unknown config key {key!r}; allowed top-level keys: {', '.join(_top_keys(config_dir))}"
    return msg


def _top_keys(config_dir: str) -> list[str]:
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(version_base="1.3", config_dir=str(Path(config_dir).resolve())):
        return sorted(compose(config_name="config").keys())
