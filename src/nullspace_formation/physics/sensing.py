"""What the controller and the policy sense: delayed, noisy measurements (DESIGN §1, realism options).

The noise is Gaussian and *counter-based*: the value for environment seed ``s``, step ``k`` and channel ``j``
is a pure function of ``(s, k, j)`` (splitmix64 hashing, then Box-Muller), so it is reproducible from the seed,
independent of the batch size and of the order environments are stepped in, and needs no state.

Channels: robot r's ``x, y, psi`` are ``3 r + 0, 1, 2``; obstacle o's ``x, y`` are ``3 R + 2 o + 0, 1``.
With noise on obstacle positions, their velocities are estimated by the finite difference of two successive
sensed positions (so the controller's ``dphi/dt`` is no longer exact); without it, the (delayed) true
velocity is used. ``[controller] obstacle_track = T > 2`` estimates both the position and the velocity from
the least-squares line through the last ``T`` sensed positions instead (:func:`obstacle_track_1`): with the
``realistic`` family's 0.03 m of noise at 0.1 s, the finite difference has 0.42 m/s of noise per axis and
the line through 10 positions 0.033 m/s. The noise being counter-based, the past measurements are
recomputed, so the estimate needs no state either.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

from .trajectory import obstacle_1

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


@njit(cache=True, inline="always")
def obstacle_track_1(kind, par, seed, k, delay, dt, std, j, n_points):
    """Position and velocity of obstacle ``(kind, par)`` (:func:`~.trajectory.obstacle_1`) estimated at step
    ``k`` from its last ``n_points`` sensed positions: the measurements of steps ``k, k - 1, ...`` (each the
    true position ``delay`` steps before, clamped at t = 0, plus ``std`` times the noise of channels ``j``,
    ``j + 1``), one control period ``dt`` apart. Returns the least-squares line's value at the newest
    measurement and its slope: ``(x, y, vx, vy)``.

    With ``l`` the age of a measurement in steps and ``p_l`` its value, the line ``p_l = c - v dt l`` has
    ``v = -sum_l (l - lbar) p_l / (dt S)``, ``S = sum_l (l - lbar)^2 = n (n^2 - 1) / 12``, and
    ``c = mean(p) + v dt lbar``."""
    lbar = 0.5 * (n_points - 1)
    sum_x = sum_y = 0.0
    lever_x = lever_y = 0.0
    for age in range(n_points):
        x, y, _, _ = obstacle_1(kind, par, max(k - age - delay, 0) * dt)
        x += std * gauss(seed, k - age, j)
        y += std * gauss(seed, k - age, j + 1)
        sum_x += x
        sum_y += y
        lever_x += (age - lbar) * x
        lever_y += (age - lbar) * y
    spread = n_points * (n_points * n_points - 1) / 12.0
    vx = -lever_x / (dt * spread)
    vy = -lever_y / (dt * spread)
    return sum_x / n_points + vx * dt * lbar, sum_y / n_points + vy * dt * lbar, vx, vy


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
