# TorchRL's CSVLogger: RUN_DIR/logs/csv/trial_NNN/scalars/*.csv
name: csv
