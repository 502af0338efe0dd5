# deepcq training run: python train.py method=gpcqwu backend=tabular env=isr seed=3
defaults:
  - method: gpcq
  - backend: tabular
  - env: tunnel_to_goal
  - logger: none         # csv, tensorboard, wandb: per-episode scalars through TorchRL's loggers
  - _self_
  - experiment: thesis   # after _self_: the experiment's budget wins over the defaults below
  - override hydra/launcher: joblib

seed: 0                # trial i uses seed + i
trials: 50
episodes: null         # null: the thesis budget (baselines 20,000, CQ family 10,000)
max_steps: 10000       # episode cap; capped episodes count as unfinished
epsilon: 0.1
alpha: 0.1
gamma: 1.0
window: 20             # detector window W
p_th: 0.01             # detector p-value threshold
partner: random        # which matched pair an agent acts on: random (thesis), nearest, significant, experienced
escape: none           # GPCQwU's local minima: none (thesis) or probe (deepcq/tabular/escape.py; wU methods)
escape_after: 500      # probe: episode of the first probe (the gaps then double)
escape_probe: 300      # probe: episodes without wU from the prelearned Q_k
escape_window: 100     # probe: episodes compared before and after (Welch, one-sided p < 0.05)
detector: reward       # what the detector tests: reward (thesis) or return (one-step return against the prelearned Q_k)
detector_effect: 0.5   # return: the least mean difference from the prediction a window must show (half a move)
rewards:
  move: -1.0
  wall: -1.0
  collision: -10.0
  goal: 0.0
prelearn:
  episodes: 10000
  epsilon: 0.8
  alpha: 0.1
  gamma: 1.0
  per_trial: false     # the thesis prelearns once per game and shares it over trials
  stop: fixed          # fixed: all episodes (thesis); auto: stop once converged, episodes the cap (docs/behaviour.md 4)
  check_every: 100     # auto: episodes between convergence checks
  stable_checks: 5     # auto: checks over which every greedy policy must stay unchanged
memory_limit: 4294967296  # bytes; JSQ/JSAQ refuse larger tables before allocating
resume: false          # continue a run in the same directory, keeping finished trials
progress: true         # progress bar
save_tables: all       # learned tables in trials/*.npz: all trials, first (trial 0 only) or none
episodes_csv: true     # write episodes.csv (per-episode records are in trials/*.npz either way)
cache_dir: null        # prelearned tables cache; null: .cache/prelearn under the launch directory

hydra:
  run:
    dir: outputs/${experiment.name}/${env.name}/${run_name:${method.name},${backend.name},${seed}}
  sweep:
    dir: outputs/${experiment.name}
    subdir: ${env.name}/${run_name:${method.name},${backend.name},${seed}}
  job:
    chdir: false
