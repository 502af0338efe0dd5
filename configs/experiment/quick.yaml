# @package _global_
# A small budget for smoke runs and `make train`.
experiment:
  name: quick
trials: 3
episodes: 1000
prelearn:
  episodes: 3000
