# Method gpcqwu: switches come from the registry in deepcq/methods.py.
name: gpcqwu
