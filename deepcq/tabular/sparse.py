"""An open-addressing hash map from int64 keys to row numbers, for compiled code.

Augmented Q-values and stage-2 windows are keyed by ``(agent, s_k, [a_k,] s_l)``; storing them in
rows allocated on first use keeps memory proportional to the pairs actually opened instead of the
square of the number of cells.  Rows never move when the map grows, so row numbers stay valid.
"""

from __future__ import annotations

import numpy as np
from numba import njit

EMPTY = -1


def new_map(capacity: int) -> tuple[np.ndarray, np.ndarray]:
    """Empty map with ``capacity`` slots (rounded up to a power of two)."""
    cap = 1
    while cap < capacity:
        cap *= 2
    return np.full(cap, EMPTY, dtype=np.int64), np.full(cap, EMPTY, dtype=np.int64)


@njit(cache=True, inline="always")
def _slot(keys, key):
    mask = keys.shape[0] - 1
    h = ((key >> 13) ^ key ^ (key >> 29)) * 40503
    i = h & mask
    while keys[i] != EMPTY and keys[i] != key:
        i = (i + 1) & mask
    return i


@njit(cache=True, inline="always")
def lookup(keys, rows, key):
    """Row stored for ``key``, or -1."""
    i = _slot(keys, key)
    if keys[i] == key:
        return rows[i]
    return -1


@njit(cache=True, inline="always")
def insert(keys, rows, key, row):
    """Store ``key -> row`` (the caller keeps the load factor below one half)."""
    i = _slot(keys, key)
    keys[i] = key
    rows[i] = row


@njit(cache=True)
def rehash(keys, rows, new_keys, new_rows):
    for i in range(keys.shape[0]):
        if keys[i] != EMPTY:
            insert(new_keys, new_rows, keys[i], rows[i])


def grown(keys: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same map with twice the slots."""
    new_keys, new_rows = new_map(2 * keys.shape[0])
    rehash(keys, rows, new_keys, new_rows)
    return new_keys, new_rows


def grow_rows(array: np.ndarray, fill=0) -> np.ndarray:
    """``array`` with twice the rows (new rows set to ``fill``)."""
    out = np.full((2 * array.shape[0],) + array.shape[1:], fill, dtype=array.dtype)
    out[: array.shape[0]] = array
    return out


def items(keys: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All ``(key, row)`` pairs, sorted by row."""
    used = keys != EMPTY
    order = np.argsort(rows[used], kind="stable")
    return keys[used][order], rows[used][order]
