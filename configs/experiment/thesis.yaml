# @package _global_
# The thesis's protocol (docs/behaviour.md 6): 50 trials, the methods' own budgets, 10,000 prelearning episodes.
experiment:
  name: thesis
trials: 50
episodes: null
prelearn:
  episodes: 10000
