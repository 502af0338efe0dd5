# Any maze layout file or drawing: env=maze env.layout=path/to/file.txt
# (the run directory is named after the layout: its file stem and a digest of its content)
name: ${layout_tag:${.layout}}
kind: maze
layout: tunnel_to_goal
