# @package _global_
# The thesis's protocol (docs/behaviour.md 6): 50 trials, the methods' own budgets, 10,000 prelearning episodes
# (prelearn.episodes' default; left unset here so that env=generated can set its own, configs/env/generated.yaml).
experiment:
  name: thesis
trials: 50
episodes: null
