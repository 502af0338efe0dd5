# Method vdn: value decomposition, TorchRL's QMixerLoss with a VDNMixer (the team Q is the sum of the
# agents' chosen Q) on the team reward (deepcq/neural/marl.py; docs/deep_baselines_methods.md). mlp
# backend only; its settings are backend.deep.* (configs/backend/mlp.yaml). BenchMARL's vdn.yaml
# (delay_value: True, loss_function: "l2", share_params: True) is followed.
name: vdn
