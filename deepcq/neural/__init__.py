"""The neural (``mlp``) backend: the nine methods with torchrl MLPs, replay and target networks, and
the deep family (iql, vdn, qmix) from TorchRL's multi-agent parts.

Public API: :class:`MLPConfig` (its settings, :mod:`deepcq.neural.config`) and, from
:mod:`deepcq.neural.backend`, :func:`cached_prelearned_nets`, :func:`run_batch`, :func:`run_trial` and
the rest of its ``__all__``.  Those are imported on first use, so that reading the settings (the run
config's schema does, :mod:`deepcq.runs.schema`) does not import torch.  See docs/neural.md.
"""

from __future__ import annotations

from deepcq.neural.config import MLPConfig

_BACKEND = ("PrelearnedNets", "run_trial", "run_batch", "run_baseline_batch", "build_baseline_batch", "run_deep_batch",
            "build_cq", "build_batch", "prelearned_nets", "cached_prelearned_nets")
__all__ = ["MLPConfig", *_BACKEND]


def __getattr__(name: str):
    if name in _BACKEND:
        from deepcq.neural import backend

        return getattr(backend, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
