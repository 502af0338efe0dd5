# Method pcq: switches come from the registry in deepcq/methods.py.
name: pcq
