# TorchRL's WandbLogger: one W&B run per trial, grouped by the run directory; files under RUN_DIR/logs/wandb
# needs: pip install "deepcq[logging]"; offline: null follows WANDB_MODE (offline when WANDB_MODE=offline)
name: wandb
project: deepcq
entity: null
offline: null
