# Method cq: switches come from the registry in deepcq/methods.py.
name: cq
