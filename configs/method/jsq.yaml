# Method jsq: switches come from the registry in deepcq/methods.py.
name: jsq
