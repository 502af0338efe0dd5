# @package _global_
# A generated maze (deepcq/envs/generated.py): rooms joined by narrow corridors.
#   env=generated env.size=64 env.n_agents=8 env.seed=3 env.goal_mode=shared
# size 4..256, n_agents 2..64, goal_mode swap (agent k's goal is agent k+1's start) or shared (one goal).
env:
  name: generated-${env.size}x${env.size}-${env.n_agents}a-${env.goal_mode}-s${env.seed}
  kind: generated
  size: 32
  n_agents: 4
  seed: 0
  goal_mode: swap
# Prelearning that follows the maze (docs/scaling.md "Prelearning that reaches every goal"): stop once
# converged and every agent's greedy route reaches its goal, at most max(10,000, 2 x size^2) episodes
# per agent (the thesis's fixed 10,000 leave a route unsound on a 128 x 128 maze with 8 agents), with
# Q_k settled on the moves it tried (deepcq/tabular/settle.py), so an agent pushed off its route still
# has a greedy route home (docs/scaling.md "Coordination with many agents").
# prelearn.stop=fixed prelearn.episodes=10000 prelearn.settle=false restores the thesis's prelearning.
# Only agents within 2 moves (those a collision can involve) take part in the detector's stage 2 and BD:
# with 16 agents every other agent's cell would otherwise open pairs (docs/scaling.md "Coordination with
# many agents"); detector_radius=0 restores the thesis's detector.
detector_radius: 2
prelearn:
  stop: auto
  episodes: ${generated_prelearn_cap:${env.size}}
  settle: true
