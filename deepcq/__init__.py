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
