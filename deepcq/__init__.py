"""deepcq: CQ-learning and its extensions, tabular and neural (see README.md)."""

from deepcq import resolvers as _resolvers

_resolvers.register()
