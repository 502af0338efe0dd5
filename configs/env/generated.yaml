# A generated maze (deepcq/envs/generated.py): rooms joined by narrow corridors.
#   env=generated env.size=64 env.n_agents=8 env.seed=3 env.goal_mode=shared
# size 4..256, n_agents 2..16, goal_mode swap (agent k's goal is agent k+1's start) or shared (one goal).
name: generated-${env.size}x${env.size}-${env.n_agents}a-${env.goal_mode}-s${env.seed}
kind: generated
size: 32
n_agents: 4
seed: 0
goal_mode: swap
