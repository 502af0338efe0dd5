# TorchRL's TensorboardLogger: RUN_DIR/logs/tensorboard/trial_NNN (tensorboard --logdir RUN_DIR/logs/tensorboard)
# needs: pip install "deepcq[logging]"
name: tensorboard
