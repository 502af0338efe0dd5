"""Hydra entry point: python train.py method=gpcqwu backend=tabular|mlp env=isr seed=3

Sweeps: python train.py -m method=cq,gpcq seed=0,1   (parallel through the joblib launcher;
add hydra/launcher=submitit_slurm for a Slurm cluster).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from deepcq.runs.cli import keep_interrupts, precheck_overrides

CONFIG_DIR = "configs"  # next to this file (Hydra resolves config_path against it, the pre-check too)


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> dict:
    from hydra.core.hydra_config import HydraConfig

    from deepcq.runs.run import ConfigError, run

    run_dir = HydraConfig.get().runtime.output_dir
    plain = OmegaConf.to_container(cfg, resolve=True)
    try:
        summary = run(plain, run_dir, launch_dir=hydra.utils.get_original_cwd())
    except (ConfigError, MemoryError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    shown = {k: v for k, v in summary.items() if k != "curve"}
    print(json.dumps(shown, indent=1, default=str))
    print(f"run directory: {run_dir}")
    return summary


if __name__ == "__main__":
    keep_interrupts()
    try:
        precheck_overrides(sys.argv[1:], Path(__file__).resolve().parent / CONFIG_DIR)
        main()
    except KeyboardInterrupt:  # before the run started (the run itself reports what it kept)
        print("interrupted before the run started", file=sys.stderr)
        sys.exit(130)
