# The thesis's pursuit pattern 7 = pattern id 6 of the original code (docs/behaviour.md 3)
name: pursuit7
kind: pursuit
pattern: 6
size: 7
n_agents: null
