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
offset_td: 0.0              # step of the tabular update applied at once to a matched pair's offset (0: none)
tie_tolerance: 0.0          # Q_k's greedy action: the lowest within this of the maximum (0: exact argmax)
batch_trials: null          # trials trained together (CQ family); null: all trials of the run
device: cpu
num_threads: 0
deterministic: true
deep:                       # methods iql, vdn, qmix (deepcq/neural/marl.py, docs/deep_baselines_methods.md); BenchMARL's default where one is named
  envs: 32                  # copies of the game stepped together (native TorchRL env); BenchMARL off_policy_n_envs_per_worker: 10
  frames: cq                # frame budget (joint steps over all copies): cq = what tabular GPCQ spends on this game with the trial's seed, prelearning included (the fair budget); an integer; null: the run's episodes
  steps_per_batch: 4        # joint steps of every copy per collection (collector frames_per_batch = envs * this)
  updates_per_batch: 4      # optimizer steps per collection: 1 per 32 frames (BenchMARL: 1000 per 6000 frames)
  batch_size: 128           # BenchMARL off_policy_train_batch_size
  buffer_size: 100000       # BenchMARL off_policy_memory_size: 1,000,000
  hidden: [256, 256]        # BenchMARL mlp num_cells
  activation: tanh          # BenchMARL mlp activation_class: torch.nn.Tanh
  share_params: true        # BenchMARL share_params / share_policy_params (plus the agent's index as input)
  mixer_embed_dim: 32       # qmix; BenchMARL qmix.yaml mixing_embed_dim
  lr: 0.001                 # BenchMARL lr: 0.00005 (did not learn TunnelToGoal in 400 episodes)
  adam_eps: 0.000001        # BenchMARL adam_eps
  grad_clip: 5.0            # BenchMARL clip_grad_val (clip_grad_norm: true); 0: none
  gamma: 0.99               # BenchMARL gamma (the run's gamma is the tabular learners')
  eps_init: 0.8             # BenchMARL exploration_eps_init
  eps_end: 0.01             # BenchMARL exploration_eps_end
  anneal: null              # frames; null: the first third of the budget (BenchMARL exploration_anneal_frames: null)
  target_update: hard       # hard or soft (BenchMARL soft_target_update: true, which lagged at 1 update per 32 frames)
  tau: 0.005                # soft; BenchMARL polyak_tau
  target_period: 5          # hard: optimizer steps between copies; BenchMARL hard_target_update_frequency
  loss: l2                  # l2, smooth_l1 or l1; BenchMARL loss_function
