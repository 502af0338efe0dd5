# Method gpcqbd: switches come from the registry in deepcq/methods.py.
name: gpcqbd
