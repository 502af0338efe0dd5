# deepcq training run: python train.py method=gpcqwu backend=tabular env=isr seed=3
#
# Every setting, its type and its default is defined once, in the dataclasses the schema `run_schema`
# is derived from (deepcq/runs/schema.py): the run's own settings (seed, trials, max_steps, resume, ...:
# deepcq.params.RunSettings), the learning parameters (epsilon, alpha, gamma, window, p_th, partner,
# escape*, detector*: deepcq.params.Params), prelearn.* (deepcq.params.Prelearn) and rewards.*
# (deepcq.envs.game.DEFAULT_REWARDS); backend.* in the backend's own (configs/backend/*.yaml).
# `python train.py --cfg job` prints the composed config with every default; override any key on the
# command line (seed=3, prelearn.episodes=2000, backend.lr=0.0003). This file carries only the groups.
defaults:
  - run_schema
  - method: gpcq
  - backend: tabular
  - env: tunnel_to_goal
  - logger: none         # csv, tensorboard, wandb: per-episode scalars through TorchRL's loggers
  - _self_
  - experiment: thesis   # after _self_: the experiment's budget wins over the defaults
  - override hydra/launcher: joblib

hydra:
  run:
    # <method>-<backend>-seed<seed>-<digest of every result-affecting setting>[,<the overrides typed>]:
    # two runs that differ in a result never share a directory (deepcq/runs/rundir.py run_dir_name)
    dir: ${run_dir:outputs/${experiment.name}/${env.name}}
  sweep:
    dir: outputs/${experiment.name}
    subdir: ${sweep_subdir:${env.name}}
  job:
    chdir: false
  callbacks:
    release_interrupt:  # Ctrl-C is held while the configuration is composed (deepcq/runs/cli.py)
      _target_: deepcq.runs.cli.ReleaseInterrupt
