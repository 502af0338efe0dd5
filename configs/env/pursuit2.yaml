# The thesis's pursuit pattern 2 = pattern id 4 of the original code (docs/behaviour.md 3)
name: pursuit2
kind: pursuit
pattern: 4
size: 7
n_agents: null
