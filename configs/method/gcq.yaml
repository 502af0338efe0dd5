# Method gcq: switches come from the registry in deepcq/methods.py.
name: gcq
