"""deepcq: CQ-learning and its extensions, tabular and neural (see README.md)."""

import os

from deepcq.runs import resolvers as _resolvers

# torchrl logs every storage it creates at INFO; its own switch, read once when torchrl is first
# imported, keeps the console quiet unless asked for (RL_LOGGING_LEVEL=INFO).  Set here, where every
# entry point passes before it can import torchrl (the mlp backend, the loggers).
os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

_resolvers.register()

from deepcq.runs import schema as _schema  # noqa: E402 - after the environment above: it imports the settings

_schema.register()

#: the Python API (deepcq/api.py, docs/api.md), imported on first use so that ``import deepcq`` stays light
_API = ("train", "load_run", "load_policy", "Run", "Policy", "ConfigError")


def __getattr__(name: str):
    if name in _API:
        from deepcq import api

        return getattr(api, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_API])
