# The thesis's pursuit pattern 6 = pattern id 2 of the original code (docs/behaviour.md 3)
name: pursuit6
kind: pursuit
pattern: 2
size: 7
n_agents: null
