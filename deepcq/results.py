"""What the learners of every backend produce: the prelearned single-agent tables and one trial's result.

A module of its own so that both backends, the prelearning cache and the runner share these types
without importing one another.
"""

from __future__ import annotations

import dataclasses
import zipfile

import numpy as np

#: what reading a damaged saved result (``.npz``: a trial file or a prelearning cache entry) raises:
#: a truncated zip, an empty file, a missing member
DAMAGED = (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError)


@dataclasses.dataclass
class Prelearned:
    """Per-agent single-agent tables: ``Q_k``, expected rewards ``ER_k`` and how often each was seen."""

    q: np.ndarray  # [n_agents, n_states, 4]
    er: np.ndarray  # [n_agents, n_states, 4]
    er_n: np.ndarray  # [n_agents, n_states, 4] number of rewards averaged (0: never seen)
    steps: np.ndarray  # [n_runs, episodes] steps per prelearning episode (0: past a run that stopped itself)

    @property
    def episodes_run(self) -> np.ndarray:
        """``[n_runs]`` episodes each run took (every episode takes a step, so the 0 padding is not one)."""
        return (self.steps > 0).sum(axis=1)


#: the per-episode records of a trial: the first fields of :class:`TrialResult`, the arrays a run saves
RECORD_FIELDS = ("steps", "truncated", "collisions", "returns", "augmented")


@dataclasses.dataclass
class TrialResult:
    """What one trial produced: per-episode records and the learned tables."""

    steps: np.ndarray  # [episodes]
    truncated: np.ndarray  # [episodes] bool
    collisions: np.ndarray  # [episodes] agent-steps that took the collision penalty
    returns: np.ndarray  # [episodes, n_agents]
    augmented: np.ndarray  # [episodes, n_agents] augmented pairs at the end of each episode
    tables: dict  # arrays to save (.npz)
    wall_s: float

    @property
    def agent_steps(self) -> int:
        return int(self.steps.sum()) * self.returns.shape[1]
