# Method iql: independent Q-learning with networks, TorchRL's DQNLoss on each agent's own reward
# (deepcq/neural/marl.py; docs/deep_baselines_methods.md). mlp backend only; its settings are
# backend.deep.* (configs/backend/mlp.yaml). BenchMARL's iql.yaml (delay_value: True,
# loss_function: "l2", share_params: True) is followed: target network, backend.deep.loss=l2,
# backend.deep.share_params=true.
name: iql
