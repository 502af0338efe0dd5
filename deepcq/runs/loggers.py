"""Per-episode scalars to CSV, TensorBoard or Weights & Biases through TorchRL's loggers
(``logger=none|csv|tensorboard|wandb``; the run directory's own files stay the record).

One logger run per trial, named ``<run directory>/trial_NNN`` (W&B: grouped by the run directory),
so a dashboard overlays trials as it overlays seeds. Episodes reach the logger while the trial runs,
at the backends' checkpoint boundaries (seconds apart, :mod:`deepcq.checkpoint`). Scalars, by episode:
``episode/steps``, ``episode/finished``, ``episode/collisions``, ``episode/return_agent_K``,
``episode/augmented_agent_K``; by trial: ``trial/agent_steps_per_s``, ``trial/wall_s`` and
``trial/steps_mean_last100``; the resolved configuration as hyper-parameters of the trial's own run.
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
    """Writes each trial's records as one logger run, episodes as they come: :meth:`log_progress` takes a
    running trial's records so far (the backends report them at their checkpoint boundaries, seconds
    apart), :meth:`log_trial` the finished trial's, which logs what is left and closes the trial's run."""

    def __init__(self, cfg: dict, run_dir: Path):
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.kind = cfg.get("logger", {}).get("name", "none")
        self.options = {k: v for k, v in cfg.get("logger", {}).items() if k != "name"}
        self._open: dict[int, tuple] = {}  # trial -> (logger, episodes logged)

    @property
    def active(self) -> bool:
        return self.kind != "none"

    @property
    def log_dir(self) -> Path:
        return self.run_dir / LOGS / self.kind

    def _logger(self, trial: int):
        from torchrl.record.loggers import CSVLogger, TensorboardLogger, WandbLogger

        name = f"trial_{trial:03d}"
        if self.kind == "csv":
            return CSVLogger(exp_name=name, log_dir=str(self.log_dir))
        if self.kind == "tensorboard":
            return TensorboardLogger(exp_name=name, log_dir=str(self.log_dir))
        offline = self.options.get("offline")
        offline = os.environ.get("WANDB_MODE", "") in ("offline", "disabled") if offline is None else bool(offline)
        save_dir = self.run_dir / LOGS  # wandb makes its own ``wandb/`` folder in it: logs/wandb/...
        save_dir.mkdir(parents=True, exist_ok=True)
        return WandbLogger(exp_name=f"{self.run_dir.name}/{name}", offline=offline, save_dir=str(save_dir),
                           project=self.options.get("project") or "deepcq", group=str(self.run_dir),
                           entity=self.options.get("entity"), log_env_packages=False)

    def _start(self, trial: int):
        if trial not in self._open:
            logger = self._logger(trial)
            _log_hparams(logger, {k: _hparam(v) for k, v in flatten(self.cfg).items() if not k.startswith("hydra")})
            self._open[trial] = (logger, 0)
        return self._open[trial]

    def log_progress(self, trial: int, records: dict) -> None:
        """The episodes of ``records`` (a running trial's so far) not logged yet."""
        if not self.active:
            return
        logger, done = self._start(trial)
        steps, truncated = records["steps"], records["truncated"]
        returns, augmented = records["returns"], records["augmented"]
        n = returns.shape[1]
        for e in range(done, len(steps)):
            metrics = {"episode/steps": int(steps[e]), "episode/finished": float(not truncated[e]),
                       "episode/collisions": int(records["collisions"][e])}
            for k in range(n):
                metrics[f"episode/return_agent_{k + 1}"] = float(returns[e, k])
                metrics[f"episode/augmented_agent_{k + 1}"] = int(augmented[e, k])
            logger.log_metrics(metrics, step=e)
        self._open[trial] = (logger, max(done, len(steps)))
        if hasattr(logger, "flush"):
            logger.flush()

    def log_trial(self, trial: int, records: dict) -> None:
        """The finished trial: its remaining episodes and the trial's own scalars; closes its logger run."""
        if not self.active:
            return
        self.log_progress(trial, records)
        logger, _ = self._open.pop(trial)
        try:
            steps, n = records["steps"], records["returns"].shape[1]
            wall = float(records["wall_s"])
            agent_steps = int(steps.sum()) * n
            logger.log_metrics({"trial/wall_s": wall, "trial/steps_mean_last100": float(steps[-100:].mean()),
                                "trial/agent_steps_per_s": agent_steps / wall if wall > 0 else 0.0}, step=len(steps))
        finally:
            _close(logger)

    def close(self) -> None:
        """Close the logger runs of trials that did not finish (an interrupted run)."""
        for logger, _ in self._open.values():
            _close(logger)
        self._open.clear()

    def backfill(self, records: list[dict], log=print) -> None:
        """A complete run asked again with a logger whose files it lacks: log its finished trials."""
        if not self.active or self.log_dir.exists() and any(self.log_dir.iterdir()):
            return
        for i, rec in enumerate(records):
            self.log_trial(i, rec)
        log(f"wrote the {self.kind} logs of its {len(records)} trials under {self.log_dir}")


def _log_hparams(logger, values: dict) -> None:
    """The configuration as hyper-parameters, in the trial's own run: TorchRL's TensorboardLogger would
    write them to a sub-run of their own (``add_hparams``), an empty run per trial in TensorBoard."""
    writer = getattr(logger, "experiment", None)
    if type(logger).__name__ == "TensorboardLogger" and hasattr(writer, "_get_file_writer"):
        from torch.utils.tensorboard.summary import hparams

        for summary in hparams(values, {"trial/steps_mean_last100": float("nan")}):
            writer._get_file_writer().add_summary(summary)
    else:
        logger.log_hparams(values)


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
