"""Mid-trial checkpoints: a run resumes a trial (or a batch of trials trained together) where it was
interrupted, not from its first episode (docs/reliability.md, "Mid-trial checkpoints").

A backend saves the whole state of a trial, or of a batch, at the boundaries of its loop (a chunk of
compiled episodes, a round of a batch, a collector batch), when :meth:`Checkpoints.due` says the
period has passed, and at the boundary after a Ctrl-C (:meth:`Slot.atomic` holds SIGINT back while a
chunk or round runs, so what is saved is never half updated).  On ``resume=true`` the trial continues
from it, and its records and tables are bit for bit those of an uninterrupted run.  The files are
``<run>/checkpoints/<key>.pt``: pickles of plain numpy, torch and python state (``torch.save`` once
torch is imported), each with the identity of what it holds (method, trials, seeds, budget), so that
a checkpoint of other trials is never used; a damaged one is ignored with one line and its trial
restarts.  They are the run's own files and are loaded as such (``weights_only=False``).
"""

from __future__ import annotations

import contextlib
import hashlib
import pickle
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable

from deepcq import io as dio

FOLDER = "checkpoints"
#: live records (:attr:`Checkpoints.on_records`) go out at most this often per trial (seconds)
RECORDS_EVERY_S = 2.0
#: a tabular chunk is halved while it takes longer (seconds): boundaries, hence checkpoints, Ctrl-C and
#: live records, come at least this often; the chunk length does not change a result
CHUNK_MAX_S = 2.0
_ZIP = b"PK\x03\x04"  # torch.save's format; anything else is a pickle


class Checkpoints:
    """The checkpoints of one run directory.

    ``period_s``: seconds between saves (0: at every boundary, for tests; None: never save; loading
    still works).  ``on_records(trial, records)``: an optional callback the runner sets, called by
    the backends at boundaries (at most every :data:`RECORDS_EVERY_S` per trial) with that trial's
    per-episode records so far (the keys of a finished trial's, arrays cut to the episodes done)."""

    def __init__(self, run_dir: str | Path, period_s: float | None = 60.0, log: Callable[[str], None] = print):
        self.dir = Path(run_dir) / FOLDER
        self.period_s, self.log = period_s, log
        self.on_records: Callable[[int, dict], None] | None = None
        self.interrupted = False  # a Ctrl-C held back by Slot.atomic, not yet raised
        self._last_save = time.monotonic()
        self._pending: dict[str, set[int]] = {}  # key -> trials whose finishing retires it
        self._reached: dict[int, tuple[int, int]] = {}  # trial -> (episodes done, of) at its last save
        self._records_at: dict[int, float] = {}
        for tmp in self.dir.glob(".*"):  # a killed save's temporary file (the runner holds the lock)
            if tmp.is_file():
                tmp.unlink()

    def path(self, key: str) -> Path:
        return self.dir / f"{key}.pt"

    def keys(self, prefix: str = "") -> list[str]:
        """The keys of the checkpoints on disk (``prefix``: those starting with it)."""
        return sorted(p.stem for p in self.dir.glob(f"{prefix}*.pt"))

    def due(self) -> bool:
        """Whether the period has passed since the last save (always, with period 0; never when off)."""
        return self.period_s is not None and time.monotonic() - self._last_save >= self.period_s

    def save(self, key: str, state, identity: dict, reached: dict[int, tuple[int, int]]) -> None:
        """Write ``state`` under ``key`` (atomically), with ``identity`` (what :meth:`load` checks) and
        ``reached``: ``trial -> (episodes done, of)`` for the message of an interrupted run."""
        if self.period_s is None:
            return
        blob = {"identity": identity, "state": state, "reached": reached}
        with dio.atomic_path(self.path(key)) as tmp:
            if "torch" in sys.modules:
                import torch

                torch.save(blob, tmp)
            else:
                with open(tmp, "wb") as f:
                    pickle.dump(blob, f, protocol=pickle.HIGHEST_PROTOCOL)
        self._last_save = time.monotonic()
        self._pending[key] = {int(t) for t in identity.get("trials", ())}
        self._reached.update(reached)

    def load(self, key: str, identity: dict | None = None):
        """The state saved under ``key``, or None: none saved, damaged (one line, the trial restarts) or
        of another identity than ``identity`` (one line; None: any, see :meth:`load_any`)."""
        found = self.load_any(key)
        if found is None:
            return None
        saved_identity, state = found
        if identity is not None and saved_identity != identity:
            self.log(f"{self.path(key)} holds other trials ({_brief(saved_identity)}, not {_brief(identity)}); "
                     "not used")
            return None
        return state

    def load_any(self, key: str) -> tuple[dict, object] | None:
        """``(identity, state)`` saved under ``key``, or None (none, or damaged: one line)."""
        path = self.path(key)
        if not path.exists():
            return None
        try:
            with open(path, "rb") as f:
                head = f.read(4)
            if head == _ZIP:
                import torch

                blob = torch.load(path, weights_only=False)
            else:
                with open(path, "rb") as f:
                    blob = pickle.load(f)
            identity, state = blob["identity"], blob["state"]
        except Exception as exc:  # noqa: BLE001 - a truncated or foreign file: any unpickling error
            detail = str(exc).splitlines()[0] if str(exc) else ""
            self.log(f"{path} is damaged ({type(exc).__name__}{': ' + detail[:120] if detail else ''}); "
                     "its trials restart")
            return None
        self._pending[key] = {int(t) for t in identity.get("trials", ())}
        self._reached.update(blob.get("reached", {}))
        return identity, state

    def discard(self, key: str) -> None:
        """Remove ``key``'s checkpoint (its trials are finished and written)."""
        self.path(key).unlink(missing_ok=True)
        for t in self._pending.pop(key, ()):
            self._reached.pop(t, None)

    def trial_done(self, trial: int) -> None:
        """Trial ``trial`` is finished and written: a checkpoint whose trials are all done goes."""
        self._reached.pop(trial, None)
        for key, trials in list(self._pending.items()):
            trials.discard(trial)
            if not trials:
                self.discard(key)

    def reached(self) -> str:
        """How far the checkpoints of unfinished trials got: ``trial 0 checkpointed at episode 700 of
        1000, trial 1 at 650 of 1000``, or ``no trial checkpointed``."""
        if not self._reached:
            return "no trial checkpointed"
        parts = [f"{t} at {done} of {of}" for t, (done, of) in sorted(self._reached.items())]
        return f"trial {parts[0].replace(' at ', ' checkpointed at episode ', 1)}" + "".join(
            f", trial {p}" for p in parts[1:])

    def slot(self, key: str, identity: dict, state=None) -> "Slot":
        """The place of the trials ``identity["trials"]`` under ``key``; ``state``: what they resume from
        (one line says so)."""
        if state is not None:
            at = [f"{t} at episode {self._reached[t][0]} of {self._reached[t][1]}" for t in identity.get("trials", ())
                  if t in self._reached]
            self.log(f"resuming from {self.path(key).name}: trial {', trial '.join(at) if at else 'state'}")
        return Slot(self, key, identity, state)

    def records_due(self, trial: int) -> bool:
        if self.on_records is None:
            return False
        now = time.monotonic()
        if now - self._records_at.setdefault(trial, now) < RECORDS_EVERY_S:
            return False
        self._records_at[trial] = now
        return True


class Slot:
    """One trial's or batch's place in a :class:`Checkpoints`: ``key``, the ``identity`` its file
    carries (``trials``: the run's trial numbers, in the batch's order) and the ``state`` to resume
    from (None: start afresh).  The learners call :meth:`boundary` at every consistent point."""

    def __init__(self, store: Checkpoints | None, key: str = "", identity: dict | None = None, state=None):
        self.store, self.key, self.identity, self.state = store, key, identity or {}, state
        self.trials = list(self.identity.get("trials", ()))

    def boundary(self, capture: Callable[[], object], reached: Callable[[], dict[int, int]], of: int) -> None:
        """A consistent point: save ``capture()`` when due or after a held-back Ctrl-C, and raise
        KeyboardInterrupt after the latter.  ``reached()``: batch index -> episodes done (of ``of``)."""
        store = self.store
        if store is None or not (store.interrupted or store.due()):
            return
        if store.period_s is not None:
            done = {self.trials[b]: (int(e), of) for b, e in reached().items()}
            store.save(self.key, capture(), self.identity, done)
        self.raise_if_interrupted()

    def raise_if_interrupted(self) -> None:
        if self.store is not None and self.store.interrupted:
            self.store.interrupted = False
            raise KeyboardInterrupt

    def records(self, b: int, records: Callable[[], dict]) -> None:
        """Hand batch member ``b``'s records so far (``records()``, arrays cut to the episodes done) to
        the store's callback, when one is set and its interval has passed."""
        store = self.store
        if store is not None and store.records_due(self.trials[b]):
            store.on_records(self.trials[b], {k: v.copy() for k, v in records().items()})

    @property
    def active(self) -> bool:
        return self.store is not None

    @contextlib.contextmanager
    def atomic(self):
        """Hold a Ctrl-C (SIGINT) back while the block runs; it is raised at the next :meth:`boundary`
        (after a save), or by :meth:`raise_if_interrupted`.  Outside the main thread: nothing held."""
        store = self.store
        if store is None or threading.current_thread() is not threading.main_thread():
            yield
            return

        def hold(signum, frame):
            store.interrupted = True

        previous = signal.signal(signal.SIGINT, hold)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)


#: what a learner gets when the run keeps no checkpoints
NO_SLOT = Slot(None)


def batch_key(kind: str, trials: list[int]) -> str:
    """The key of a batch of ``trials``: readable ends and a digest of the whole list."""
    digest = hashlib.sha256(repr(list(trials)).encode()).hexdigest()[:8]
    return f"{kind}_{trials[0]:03d}-{trials[-1]:03d}_{digest}"


def _brief(identity: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in identity.items() if k in ("trials", "seeds"))
