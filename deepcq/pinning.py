"""Pinning a benchmark to one CPU, so its figures are those of one core whatever else the machine runs."""

from __future__ import annotations

import os


def pin_one_cpu(cpu: int | None) -> int | None:
    """Restrict this process (and the subprocesses it starts) to one CPU: ``cpu``, or the last allowed
    one; returns it (None where the platform has no affinity call)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = os.sched_getaffinity(0)
    cpu = max(allowed) if cpu is None else cpu
    if cpu not in allowed:
        raise ValueError(f"--cpu {cpu} is not available; allowed: {sorted(allowed)}")
    os.sched_setaffinity(0, {cpu})
    return cpu
