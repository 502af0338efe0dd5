"""Hydra entry point: python train.py method=gpcqwu backend=tabular|mlp env=isr seed=3

Sweeps: python train.py -m method=cq,gpcq seed=0,1   (parallel through the joblib launcher;
add hydra/launcher=submitit_slurm for a Slurm cluster).  Every job gets a directory of its own; the
sweep ends with one table, a row per job.
"""

from __future__ import annotations

import signal
import sys


def _interrupted_early(signum, frame):
    """Ctrl-C while Python imports the libraries: one line, no traceback (SystemExit is silent)."""
    print("interrupted before the run started", file=sys.stderr)
    sys.exit(130)


if __name__ == "__main__":
    signal.signal(signal.SIGINT, _interrupted_early)

import json  # noqa: E402 - after the handler: Ctrl-C during these imports is one line
from pathlib import Path  # noqa: E402

import hydra  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

from deepcq.runs.cli import HELD_INTERRUPT, keep_interrupts, precheck_overrides, sweep_argv  # noqa: E402
from deepcq.runs.sweep import print_sweep_table, summary_line  # noqa: E402

CONFIG_DIR = "configs"  # next to this file (Hydra resolves config_path against it, the pre-check too)


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> dict | None:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from deepcq.runs.run import ConfigError, run

    hc = HydraConfig.get()
    run_dir = hc.runtime.output_dir
    sweep = hc.mode == RunMode.MULTIRUN
    plain = OmegaConf.to_container(cfg, resolve=True)
    if sweep and OmegaConf.select(hc, "launcher.n_jobs", default=1) != 1:
        plain["progress"] = False  # parallel jobs' bars would overwrite each other: one line per job instead
    try:
        summary = run(plain, run_dir, launch_dir=hydra.utils.get_original_cwd())
    except (ConfigError, MemoryError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        if sweep:  # the other jobs go on; the sweep's table shows this one as failed
            return None
        sys.exit(2)
    shown = {k: v for k, v in summary.items() if k != "curve"}
    if plain.get("verbose"):
        print(json.dumps(shown, indent=1, default=str))
    done = "already complete: " if summary.get("already_complete") else "done: "
    print(done + summary_line(summary, run_dir)
          + (" (overwrite=true redoes it)" if summary.get("already_complete") else ""))
    return summary


if __name__ == "__main__":
    if {"-h", "--help"} & set(sys.argv[1:]):  # every group and key with its meaning (deepcq/runs/help.py)
        from deepcq.runs.help import main as help_main

        sys.exit(help_main(config_dir=Path(__file__).resolve().parent / CONFIG_DIR))
    keep_interrupts()
    try:
        HELD_INTERRUPT.hold()  # until Hydra has composed the configuration (deepcq/runs/cli.py HeldInterrupt)
        argv = sweep_argv(sys.argv[1:])
        jobs = precheck_overrides(argv, Path(__file__).resolve().parent / CONFIG_DIR)
        sys.argv[1:] = argv
        main()
    except KeyboardInterrupt:  # before the run started (the run itself reports what it kept)
        print("interrupted before the run started", file=sys.stderr)
        sys.exit(130)
    if jobs is not None:
        sys.exit(print_sweep_table(jobs))
