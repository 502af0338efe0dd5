# The neural backend (deepcq.neural, docs/neural.md): every MLPConfig field with its default.
name: mlp
features: onehot
hidden: [64, 64]
activation: relu
zero_head: true
lr: 0.001
wu_lr: 0.0001              # Q_k under wU
offset_lr: 0.005
aug_offset: learned
loss: mse
grad_clip: 10.0
batch_size: 32             # per network (each agent of each trial)
train_every: 8
updates_per_train: 1
warmup: 128
buffer_size: 50000
replay_flush: 32
target_update: hard
target_period: 100
tau: 0.01
prelearn_episodes: null     # null: prelearn.episodes (the thesis: 10,000)
prelearn_train_every: 16
prelearn_mode: dqn          # dqn: Q_k by DQN at the prelearning epsilon (thesis); fit: regressed on the tabular prelearned Q
prelearn_engine: compiled   # prelearn_mode dqn: compiled (numba: acting, replay, backprop and Adam in one call) or torch (serial)
fit_steps: 20000            # prelearn_mode fit: at most this many Adam steps per Q_k (stops when its greedy actions match the table)
fit_lr: 0.01
wu_prelearned_share: 0.5    # wU: share of each Q_k minibatch from the prelearning transitions
lazy_cache_above: 1024
batch_trials: null          # trials trained together (CQ family); null: all trials of the run
device: cpu
num_threads: 0
deterministic: true
