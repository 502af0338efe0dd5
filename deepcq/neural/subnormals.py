"""Subnormal floats flushed to zero while networks train.

Adam's moments of weights whose gradient stays 0 (the one-hot rows of states a network never
sees) decay geometrically into subnormal floats, and x86 arithmetic on subnormals is tens of
times slower than on normal floats: a long run's Adam steps slow down as they appear. Flushing them
(the thread's FTZ/DAZ setting, which torch's kernels and the compiled numba loops share) is what a
GPU does anyway. It changes no record measured (docs/neural.md, "Subnormals"): a subnormal moment is
below float32's resolution of any weight it updates.
"""

from __future__ import annotations

import contextlib

import torch


@contextlib.contextmanager
def flushing_subnormals():
    """Subnormals flushed to zero inside the block, the thread's earlier setting restored after it."""
    flushed = torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if flushed:
            torch.set_flush_denormal(False)
