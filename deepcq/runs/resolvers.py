"""OmegaConf resolvers the configs use (registered when ``deepcq`` is imported)."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path


def layout_tag(spec) -> str:
    """The run directory's name for a maze layout: a built-in layout's name, else the file's stem
    plus a digest of its content (a drawing: ``drawing`` plus its digest), so two layouts never
    share a run directory."""
    from deepcq.envs.layout import BUILTIN_LAYOUTS

    spec = str(spec)
    if spec in BUILTIN_LAYOUTS:
        return spec
    if "\n" in spec:
        return f"drawing-{hashlib.sha256(spec.encode()).hexdigest()[:8]}"
    path = Path(spec)
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem) or "layout"
    try:
        return f"{stem}-{hashlib.sha256(path.read_bytes()).hexdigest()[:8]}"
    except OSError:  # not readable: the run refuses it with its own line
        return stem


def generated_prelearn_cap(size) -> int:
    """``env=generated``'s prelearning cap: max(10,000, 2 x size^2) episodes per agent, about 4 per cell
    (docs/scaling.md "Prelearning that reaches every goal")."""
    return max(10_000, 2 * int(size) ** 2)


def default_engine(method, features, device) -> str:
    """``backend.engine`` of a run that does not type it: :func:`deepcq.neural.config.default_engine`."""
    from deepcq.neural.config import default_engine as engine

    return engine(method, features, device)


def run_config(root) -> dict:
    """The resolved run config of a config composed with its ``hydra`` node (that node left out)."""
    from omegaconf import OmegaConf

    return {k: OmegaConf.to_container(root[k], resolve=True) if OmegaConf.is_config(root[k]) else root[k]
            for k in root if k != "hydra"}


def _job(root) -> tuple[dict, list[str]]:
    """The resolved run config and the command line's overrides of the job ``root``."""
    from omegaconf import OmegaConf

    return run_config(root), list(OmegaConf.select(root, "hydra.overrides.task", default=None) or [])


def run_dir(parent, *, _root_) -> str:
    """``hydra.run.dir``: ``parent/<name>`` (:func:`deepcq.runs.rundir.run_dir_name`)."""
    from deepcq.runs.rundir import run_dir_name

    cfg, overrides = _job(_root_)
    return f"{parent}/{run_dir_name(parent, cfg, overrides)}"


def sweep_subdir(parent, *, _root_) -> str:
    """``hydra.sweep.subdir``: ``parent/<name>`` under the sweep's directory (each job its own)."""
    from omegaconf import OmegaConf

    from deepcq.runs.rundir import run_dir_name

    cfg, overrides = _job(_root_)
    sweep_dir = OmegaConf.select(_root_, "hydra.sweep.dir", default=".")
    return f"{parent}/{run_dir_name(Path(str(sweep_dir)) / str(parent), cfg, overrides)}"


def register() -> None:
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("layout_tag"):
        OmegaConf.register_new_resolver("layout_tag", layout_tag)
    if not OmegaConf.has_resolver("run_name"):
        from deepcq.runs.rundir import run_name

        OmegaConf.register_new_resolver("run_name", run_name)
    if not OmegaConf.has_resolver("generated_prelearn_cap"):
        OmegaConf.register_new_resolver("generated_prelearn_cap", generated_prelearn_cap)
    if not OmegaConf.has_resolver("default_engine"):
        OmegaConf.register_new_resolver("default_engine", default_engine)
    if not OmegaConf.has_resolver("run_dir"):
        OmegaConf.register_new_resolver("run_dir", run_dir)
        OmegaConf.register_new_resolver("sweep_subdir", sweep_subdir)
