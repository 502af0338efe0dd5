name: isr
kind: maze
layout: isr
