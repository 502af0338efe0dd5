# Pursuit beyond 7 x 7: agents and target at random distinct cells of a size x size open field.
#   env=pursuit_large env.size=15 env.n_agents=3
#   (the same game as env=pursuit env.pattern=null env.size=15 env.n_agents=3, named pursuit-15x15-3a)
# An episode ends only when every agent touches the target at once, and the target has at most 4
# neighbours (3 on a border, 2 in a corner): with more than 4 agents no episode can end, and an
# episode whose target is drawn on a border (corner) cannot end with 4 (3) agents.
name: pursuit-${env.size}x${env.size}-${env.n_agents}a
kind: pursuit
pattern: null
size: 15
n_agents: 3
