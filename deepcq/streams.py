"""One random stream per trial for compiled code that steps several trials at once.

numba's ``np.random`` is one global generator, so trials stepped together in one compiled call
would draw from each other's stream and a trial's records would depend on the batch it ran in.
Each trial gets its own xoshiro256** state (four ``uint64``), seeded from its seed through numpy's
``SeedSequence``; a trial's draws then depend only on its seed.  An *empty* state array means
"numba's global generator": the tabular loops pass one and keep their exact draws (and records).
"""

from __future__ import annotations

import numpy as np
from numba import njit



def seeded(seeds) -> np.ndarray:
    """``[len(seeds), 4]`` xoshiro256** states, one per seed (never all zero)."""
    out = np.stack([np.random.SeedSequence(int(s)).generate_state(4, np.uint64) for s in seeds])
    out[~out.any(axis=1), 0] = 1
    return out


@njit(cache=True)
def no_stream():
    """The empty state: draw from numba's global generator (what the tabular loops pass)."""
    return np.empty(0, np.uint64)


@njit(cache=True, inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(cache=True, inline="always")
def next_u64(st):
    """xoshiro256** (Blackman and Vigna): the next 64 random bits of state ``st``."""
    result = _rotl(st[1] * np.uint64(5), 7) * np.uint64(9)
    t = st[1] << np.uint64(17)
    st[2] ^= st[0]
    st[3] ^= st[1]
    st[1] ^= st[2]
    st[0] ^= st[3]
    st[2] ^= t
    st[3] = _rotl(st[3], 45)
    return result


@njit(cache=True, inline="always")
def uniform(st):
    """A uniform float in [0, 1): from stream ``st``, or from numba's generator when ``st`` is empty."""
    if st.shape[0] == 0:
        return np.random.random()
    return float(next_u64(st) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
