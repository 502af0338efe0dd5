# Method gpcq: switches come from the registry in deepcq/methods.py.
name: gpcq
