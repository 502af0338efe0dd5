# The thesis's pursuit pattern 5 = pattern id 8 of the original code (docs/behaviour.md 3)
name: pursuit5
kind: pursuit
pattern: 8
size: 7
n_agents: null
