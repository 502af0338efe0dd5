# Method jsaq: switches come from the registry in deepcq/methods.py.
name: jsaq
