"""Per-episode scalars to CSV, TensorBoard or Weights & Biases through TorchRL's loggers
(``logger=none|csv|tensorboard|wandb``; the run directory's own files stay the record).

One logger run per trial, named ``<run directory>/trial_NNN`` (W&B: grouped by the run directory),
so a dashboard overlays trials as it overlays seeds. A trial's scalars are written when it finishes:
the compiled loops run a trial (or a batch of mlp trials) in one go. Scalars, by episode:
``episode/steps``, ``episode/finished``, ``episode/collisions``, ``episode/return_agent_K``,
``episode/augmented_agent_K``; by trial: ``trial/agent_steps_per_s`` and ``trial/wall_s``; the
resolved configuration as hyper-parameters.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

from deepcq.runs.schema import flatten
from deepcq.runs.rundir import LOGS

#: logger name -> the package it needs (None: TorchRL alone)
LOGGERS = {"none": None, "csv": None, "tensorboard": "tensorboard", "wandb": "wandb"}
EXTRA = 'pip install "deepcq[logging]"'


def check_logger(cfg: dict | None) -> None:
    """One-line ``ValueError`` for an unknown logger or one whose package is missing."""
    name = (cfg or {}).get("name", "none")
    if name not in LOGGERS:
        raise ValueError(f"unknown logger {name!r}; allowed: {', '.join(LOGGERS)}")
    package = LOGGERS[name]
    if package and importlib.util.find_spec(package) is None:
        raise ValueError(f"logger={name} needs the {package} package, which is not installed: {EXTRA}")


class TrialLogger:
    """Writes each finished trial's records as one logger run."""

    def __init__(self, cfg: dict, run_dir: Path):
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.kind = cfg.get("logger", {}).get("name", "none")
        self.options = {k: v for k, v in cfg.get("logger", {}).items() if k != "name"}

    @property
    def active(self) -> bool:
        return self.kind != "none"

    def _logger(self, trial: int):
        from torchrl.record.loggers import CSVLogger, TensorboardLogger, WandbLogger

        name = f"trial_{trial:03d}"
        log_dir = self.run_dir / LOGS / self.kind
        if self.kind == "csv":
            return CSVLogger(exp_name=name, log_dir=str(log_dir))
        if self.kind == "tensorboard":
            return TensorboardLogger(exp_name=name, log_dir=str(log_dir))
        offline = self.options.get("offline")
        offline = os.environ.get("WANDB_MODE", "") in ("offline", "disabled") if offline is None else bool(offline)
        log_dir.mkdir(parents=True, exist_ok=True)
        return WandbLogger(exp_name=f"{self.run_dir.name}/{name}", offline=offline, save_dir=str(log_dir),
                           project=self.options.get("project") or "deepcq", group=str(self.run_dir),
                           entity=self.options.get("entity"), log_env_packages=False)

    def log_trial(self, trial: int, records: dict) -> None:
        if not self.active:
            return
        logger = self._logger(trial)
        try:
            logger.log_hparams({k: _hparam(v) for k, v in flatten(self.cfg).items() if not k.startswith("hydra")})
            steps, truncated = records["steps"], records["truncated"]
            returns, augmented = records["returns"], records["augmented"]
            n = returns.shape[1]
            for e in range(len(steps)):
                metrics = {"episode/steps": int(steps[e]), "episode/finished": float(not truncated[e]),
                           "episode/collisions": int(records["collisions"][e])}
                for k in range(n):
                    metrics[f"episode/return_agent_{k + 1}"] = float(returns[e, k])
                    metrics[f"episode/augmented_agent_{k + 1}"] = int(augmented[e, k])
                logger.log_metrics(metrics, step=e)
            wall = float(records["wall_s"])
            agent_steps = int(steps.sum()) * n
            logger.log_metrics({"trial/wall_s": wall,
                                "trial/agent_steps_per_s": agent_steps / wall if wall > 0 else 0.0}, step=len(steps))
        finally:
            _close(logger)


def _close(logger) -> None:
    experiment = getattr(logger, "experiment", None)
    if hasattr(logger, "flush"):
        logger.flush()
    if experiment is not None and hasattr(experiment, "finish"):  # wandb
        experiment.finish()
    elif experiment is not None and hasattr(experiment, "close"):  # tensorboard's SummaryWriter
        experiment.close()
    elif hasattr(logger, "close"):
        logger.close()


def _hparam(v):
    """A logger's hyper-parameter value: scalars as they are, null and lists as text."""
    return "null" if v is None else v if isinstance(v, (int, float, str, bool)) else str(v)
