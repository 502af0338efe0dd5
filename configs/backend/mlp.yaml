# The neural backend (deepcq.neural, docs/neural.md). Its settings (backend.*), their types and defaults
# are the fields of deepcq.neural.config.MLPConfig, backend.deep.* those of DeepConfig (the deep
# methods iql, vdn, qmix; docs/deep_baselines_methods.md), through the schema mlp_schema
# (deepcq/runs/schema.py). `python train.py backend=mlp --cfg job` prints them; e.g. backend.lr=0.0003.
defaults:
  - mlp_schema
name: mlp
# the multi-agent engine when not typed: compiled where it covers the run (the CQ family and the
# baselines, one-hot features, on the CPU), torch otherwise (deep family, other features, a GPU)
engine: ${default_engine:${method.name},${backend.features},${backend.device}}
