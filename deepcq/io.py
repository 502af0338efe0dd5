"""Atomic file writes: a result file is either the old one or the complete new one, never half
(and has the permissions of any file the user writes, not the temporary file's 0600)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path next to ``path``; rename it over ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 would survive the rename: a result file is a normal file
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: str | Path, obj) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_jsonable) + "\n")


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def savez(path: str | Path, **arrays) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


def torch_save(path: str | Path, obj) -> None:
    import torch

    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def tracked(path: Path) -> bool:
    """Whether ``path`` is a file that the git repository around it tracks (False outside one, or where
    git is not installed)."""
    path = Path(os.path.abspath(path))
    top = next((p for p in path.parents if (p / ".git").exists()), None)
    if top is None or shutil.which("git") is None:
        return False
    try:
        proc = subprocess.run(["git", "-C", str(top), "ls-files", "--error-unmatch", "--",
                               str(path.relative_to(top))], capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    return proc.returncode == 0


def refuse_tracked(path: Path, flag: str = "--overwrite") -> str | None:
    """One line refusing to overwrite ``path`` when the repository tracks it (None when it may be written)."""
    if tracked(path):
        return (f"{path} is a file the repository tracks; write elsewhere (e.g. outputs/{Path(path).name}) "
                f"or pass {flag} to replace it")
    return None
