# Any maze layout file or drawing: env=maze env.layout=path/to/file.txt
name: maze
kind: maze
layout: tunnel_to_goal
