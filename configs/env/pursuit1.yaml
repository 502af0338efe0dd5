# The thesis's pursuit pattern 1 = pattern id 0 of the original code (docs/behaviour.md 3)
name: pursuit1
kind: pursuit
pattern: 0
size: 7
n_agents: null
