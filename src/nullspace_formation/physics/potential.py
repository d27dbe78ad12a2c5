"""The fictitious potential field (paper eqs. 1 and 16-20; DESIGN §3).

For a robot at ``p`` and an obstacle (a "source") at ``p_o`` with ``(dx, dy) = p - p_o``::

    phi_io = max(0, r_v * exp(-(dx^2 / l_o + dy^2 / p_o)) * (1 + eps * (dx + dy)) - r_o)

``l_o`` and ``p_o`` are the Gaussian's widths (m^2), not a position. **[fix]** the paper's tilt
``+ eps (x + y)`` is written in world coordinates and grows without bound, so ``phi > 0`` far from every
obstacle once ``x + y > r_o / eps``; here the tilt is relative to the obstacle and localised by the Gaussian,
which keeps a non-zero gradient at the obstacle centre and a bounded region of influence (about 0.9 m at
the defaults). The paper's conditions C1 / C2 are read as "where the expression is positive / elsewhere".

A robot's potential is the sum over its sources, the formation's ``phi`` the sum over its robots;
``J_phi`` stacks the per-robot gradients (eq. 17) and the partial time derivative from the sources' motion
is ``dphi/dt = sum_o -grad_p phi_io . v_o`` (eq. 16).

Source parameters are rows ``[r_v, l_o, p_o, r_o]`` (indices ``SRC_RV .. SRC_RO``); ``eps`` is shared.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit, prange

#: The source row: peak r_v, widths l_o and p_o (m^2), offset r_o.
SRC_RV, SRC_L, SRC_P, SRC_RO = 0, 1, 2, 3
SRC_PARAMS = 4
#: Defaults of DESIGN §3 [choice]: r_v = 1, l_o = p_o = 0.35 m^2 (the paper's Fig. 1), r_o = 0.1, eps = 0.1 1/m.
DEFAULT_SOURCE = (1.0, 0.35, 0.35, 0.1)
DEFAULT_EPS = 0.1
#: An upper bound of exp(-10) = 4.5399929762e-05, with a margin far above rounding (see phi_pair).
_EXP_M10_UP = 4.55e-05


@njit(cache=True, inline="always")
def phi_pair(dx: float, dy: float, r_v: float, l_o: float, p_o: float, r_o: float, eps: float):
    """``(phi_io, d phi_io/dx, d phi_io/dy)`` of one robot-source pair; derivatives w.r.t. the robot."""
    e = -(dx * dx / l_o + dy * dy / p_o)
    if e < -700.0:  # exp underflows: far outside every region
        return 0.0, 0.0, 0.0
    tilt = 1.0 + eps * (dx + dy)
    if e < -10.0 and abs(r_v * tilt) * _EXP_M10_UP <= r_o:
        # far outside the region: exp(e) < exp(-10) < _EXP_M10_UP, so r_v exp(e) tilt - r_o < 0; skip exp
        return 0.0, 0.0, 0.0
    g = r_v * math.exp(e)
    val = g * tilt - r_o
    if val <= 0.0:
        return 0.0, 0.0, 0.0
    gx = g * (-2.0 * dx / l_o * tilt + eps)
    gy = g * (-2.0 * dy / p_o * tilt + eps)
    return val, gx, gy


@njit(cache=True, inline="always")
def robot_potential_1(
    x: float,
    y: float,
    src_pos: np.ndarray,
    src_vel: np.ndarray,
    src_par: np.ndarray,
    src_on: np.ndarray,
    eps: float,
    skip: int,
):
    """Potential at one robot from sources ``(S, 2)`` (``src_on`` (S,) bool, ``skip`` an index to leave out).

    Returns ``(phi_i, d phi_i/dx, d phi_i/dy, dphi_i/dt)``.
    """
    phi = 0.0
    gx = 0.0
    gy = 0.0
    dt = 0.0
    for s in range(src_pos.shape[0]):
        if s == skip or not src_on[s]:
            continue
        v, ax, ay = phi_pair(x - src_pos[s, 0], y - src_pos[s, 1], src_par[s, SRC_RV], src_par[s, SRC_L],
                             src_par[s, SRC_P], src_par[s, SRC_RO], eps)  # fmt: skip
        if v > 0.0:
            phi += v
            gx += ax
            gy += ay
            dt -= ax * src_vel[s, 0] + ay * src_vel[s, 1]
    return phi, gx, gy, dt


@njit(cache=True, parallel=True)
def _potential_batch(robots, src_pos, src_vel, src_par, src_on, eps, phi, grad, dphidt):
    for b in prange(robots.shape[0]):
        for i in range(robots.shape[1]):
            v, gx, gy, dt = robot_potential_1(
                robots[b, i, 0], robots[b, i, 1], src_pos[b], src_vel[b], src_par[b], src_on[b], eps, -1
            )
            phi[b, i] = v
            grad[b, i, 0] = gx
            grad[b, i, 1] = gy
            dphidt[b, i] = dt


def potential(
    robots: np.ndarray,
    src_pos: np.ndarray,
    src_vel: np.ndarray | None = None,
    src_par: np.ndarray | None = None,
    src_on: np.ndarray | None = None,
    eps: float = DEFAULT_EPS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-robot potential, gradient and time derivative for B environments.

    Args:
        robots: (B, N, 2) robot positions (m).
        src_pos: (B, S, 2) source (obstacle) positions (m).
        src_vel: (B, S, 2) source velocities (m/s); zeros if omitted.
        src_par: (B, S, 4) rows ``[r_v, l_o, p_o, r_o]``; DESIGN defaults if omitted.
        src_on: (B, S) bool mask of sources that exist; all if omitted.
        eps: tilt (1/m).

    Returns:
        ``phi`` (B, N), ``grad`` (B, N, 2) (so ``J_phi = grad.reshape(B, 2N)``, eq. 17) and ``dphi/dt``
        (B, N), the partial time derivative from the sources' motion (eq. 16).
    """
    robots = np.ascontiguousarray(robots, dtype=np.float64)
    src_pos = np.ascontiguousarray(src_pos, dtype=np.float64)
    bsz, n, _ = robots.shape
    s = src_pos.shape[1]
    if src_vel is None:
        src_vel = np.zeros_like(src_pos)
    if src_par is None:
        src_par = np.broadcast_to(np.asarray(DEFAULT_SOURCE), (bsz, s, SRC_PARAMS))
    if src_on is None:
        src_on = np.ones((bsz, s), dtype=np.bool_)
    src_vel = np.ascontiguousarray(src_vel, dtype=np.float64)
    src_par = np.ascontiguousarray(src_par, dtype=np.float64)
    src_on = np.ascontiguousarray(src_on, dtype=np.bool_)
    phi = np.empty((bsz, n))
    grad = np.empty((bsz, n, 2))
    dphidt = np.empty((bsz, n))
    _potential_batch(robots, src_pos, src_vel, src_par, src_on, float(eps), phi, grad, dphidt)
    return phi, grad, dphidt


@lru_cache(maxsize=256)
def influence_radius(r_v: float, l_o: float, p_o: float, r_o: float, eps: float = DEFAULT_EPS,
                     directions: int = 72) -> float:  # fmt: skip
    """Extent of a source's region of influence (m): the farthest distance from the source at which its
    potential is positive, over ``directions`` rays from the source, each found by bisection on
    :func:`phi_pair` itself, so that it follows the potential's shape (the tilt included). 0 when the
    potential is not positive at the source. For ``eps = 0`` and ``l_o = p_o`` the region is the disc of radius
    ``sqrt(l_o ln(r_v / r_o))``."""
    best = 0.0
    for j in range(directions):
        c, s = math.cos(2.0 * math.pi * j / directions), math.sin(2.0 * math.pi * j / directions)
        if phi_pair(0.0, 0.0, r_v, l_o, p_o, r_o, eps)[0] <= 0.0:
            return 0.0
        hi = max(math.sqrt(max(l_o, p_o)), 1e-6)
        while phi_pair(hi * c, hi * s, r_v, l_o, p_o, r_o, eps)[0] > 0.0 and hi < 1e6:
            hi *= 2.0
        lo = 0.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if phi_pair(mid * c, mid * s, r_v, l_o, p_o, r_o, eps)[0] > 0.0:
                lo = mid
            else:
                hi = mid
        best = max(best, lo)
    return best
