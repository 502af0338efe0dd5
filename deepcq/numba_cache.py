"""numba's on-disk cache, keyed on the source of every module a compiled loop calls into.

numba invalidates a cached function only when its own file changes, yet a compiled loop embeds the
compiled functions it calls: after an edit of the detector or the dynamics it would keep running
the old code.  Decorating a module's loops under a folder named after the callees' source makes
any such edit compile afresh.  Usage, around a module's ``@njit(cache=True)`` definitions::

    _previous = numba_cache.key_on(__name__, "deepcq.envs.dynamics")
    ...  # definitions
    numba_cache.restore(_previous)
"""

from __future__ import annotations

import hashlib
import os
import sys

from numba.core import config as numba_config


def _source(module_name: str) -> bytes:
    with open(sys.modules[module_name].__file__, "rb") as f:
        return f.read()


def key_on(*module_names: str) -> str | None:
    """Point numba's cache at a folder keyed on the modules' source; returns the previous setting."""
    previous = numba_config.CACHE_DIR
    digest = hashlib.sha256(b"".join(_source(m) for m in module_names)).hexdigest()[:16]
    base = previous or os.path.join(os.path.dirname(os.path.abspath(sys.modules[module_names[0]].__file__)), "__pycache__")
    numba_config.CACHE_DIR = os.path.join(base, f"deps-{digest}")
    return previous


def restore(previous: str | None) -> None:
    numba_config.CACHE_DIR = previous
