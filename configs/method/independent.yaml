# Method independent: switches come from the registry in deepcq/methods.py.
name: independent
