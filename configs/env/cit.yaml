name: cit
kind: maze
layout: cit
