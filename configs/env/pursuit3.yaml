# The thesis's pursuit pattern 3 = pattern id 7 of the original code (docs/behaviour.md 3)
name: pursuit3
kind: pursuit
pattern: 7
size: 7
n_agents: null
