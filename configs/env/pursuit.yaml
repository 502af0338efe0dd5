# Pursuit with any of the ten patterns: env=pursuit env.pattern=0..9 (null: random placements)
name: pursuit
kind: pursuit
pattern: 0
size: 7
n_agents: null
