name: tunnel_to_goal
kind: maze
layout: tunnel_to_goal
