name: tunnel_to_goal3
kind: maze
layout: tunnel_to_goal3
