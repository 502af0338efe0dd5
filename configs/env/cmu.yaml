name: cmu
kind: maze
layout: cmu
