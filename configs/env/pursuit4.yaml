# The thesis's pursuit pattern 4 = pattern id 1 of the original code (docs/behaviour.md 3)
name: pursuit4
kind: pursuit
pattern: 1
size: 7
n_agents: null
