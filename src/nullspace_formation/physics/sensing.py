"""What the controller and the policy sense: delayed, noisy measurements (DESIGN §1, realism options).

The noise is Gaussian and *counter-based*: the value for environment seed ``s``, step ``k`` and channel ``j``
is a pure function of ``(s, k, j)`` (splitmix64 hashing, then Box-Muller), so it is reproducible from the seed,
independent of the batch size and of the order environments are stepped in, and needs no state.

Channels: robot r's ``x, y, psi`` are ``3 r + 0, 1, 2``; obstacle o's ``x, y`` are ``3 R + 2 o + 0, 1``.
With noise on obstacle positions, their velocities are estimated by the finite difference of two successive
sensed positions (so the controller's ``dphi/dt`` is no longer exact); without it, the (delayed) true
velocity is used.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

_GOLDEN = uint64(0x9E3779B97F4A7C15)
_M1 = uint64(0xBF58476D1CE4E5B9)
_M2 = uint64(0x94D049BB133111EB)


@njit(cache=True, inline="always")
def _splitmix(x):
    x = x + _GOLDEN
    x = (x ^ (x >> uint64(30))) * _M1
    x = (x ^ (x >> uint64(27))) * _M2
    return x ^ (x >> uint64(31))


@njit(cache=True, inline="always")
def _uniform(seed, k, j, lane):
    h = _splitmix(uint64(seed) ^ _splitmix(uint64(k) * uint64(4) + uint64(lane)) ^ _splitmix(uint64(j) + _M2))
    # 53 random bits -> (0, 1]
    return (float(h >> uint64(11)) + 1.0) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def gauss(seed: int, k: int, j: int) -> float:
    """Standard normal value for (environment seed, step, channel): Box-Muller of two hashed uniforms."""
    u1 = _uniform(seed, k + 1, j, 0)
    u2 = _uniform(seed, k + 1, j, 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True)
def _gauss_batch(seed, ks, js, out):
    for i in range(out.shape[0]):
        out[i] = gauss(seed, ks[i], js[i])


def gaussian_samples(seed: int, steps: np.ndarray, channels: np.ndarray) -> np.ndarray:
    """The noise values ``gauss(seed, k, j)`` for arrays of steps and channels (for tests and users)."""
    steps = np.ascontiguousarray(steps, dtype=np.int64).ravel()
    channels = np.ascontiguousarray(np.broadcast_to(channels, steps.shape), dtype=np.int64)
    out = np.empty(steps.shape[0])
    _gauss_batch(np.int64(seed), steps, channels, out)
    return out
