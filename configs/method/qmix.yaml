# Method qmix: TorchRL's QMixerLoss with a QMixer (monotonic mixing by hypernetworks of the joint
# state, here every agent's one-hot local state) on the team reward (deepcq/neural/marl.py;
# docs/deep_baselines_methods.md). mlp backend only; its settings are backend.deep.*
# (configs/backend/mlp.yaml). BenchMARL's qmix.yaml (mixing_embed_dim: 32, delay_value: True,
# loss_function: "l2") is followed: backend.deep.mixer_embed_dim=32.
name: qmix
