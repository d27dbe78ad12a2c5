"""Closed-form motions in time: the formation's reference trajectory and the obstacles' paths.

Everything here is a function of ``t`` only (no state), evaluated inside the batched core.

Reference trajectories (``TRAJ_*`` codes, parameter rows of ``TRAJ_PARAMS`` floats):

=================  ====================================================  ==========================================
kind               parameters                                            reference ``(x_ref(t), y_ref(t))``
=================  ====================================================  ==========================================
``sinusoid``       ``x0, y0, speed, amplitude, omega, phase``            ``x = x0 + speed t``,
                                                                         ``y = y0 + A sin(omega x + phase)``
                                                                         (the paper's: ``x0=-1, speed=0.3, A=1,``
                                                                         ``omega=pi/4``)
``line``           ``x0, y0, vx, vy``                                    ``(x0 + vx t, y0 + vy t)``
``circle``         ``cx, cy, radius, omega, phase``                      ``c + R (cos(omega t + phase), sin(...))``
``lemniscate``     ``cx, cy, amplitude, omega, phase``                   Gerono: ``x = cx + A sin(s)``,
                                                                         ``y = cy + (A/2) sin(2 s)``, ``s=omega t+phase``
``waypoints``      ``speed, loop`` (+ the points)                        piecewise linear at constant speed; stops
                                                                         at the last point, or loops if ``loop``
=================  ====================================================  ==========================================

Obstacle motions (``OBS_*`` codes, rows ``[x0, y0, x1, y1, speed, r_v, l_o, p_o, r_o]``): ``static`` at
``(x0, y0)``; ``linear`` from ``(x0, y0)`` with velocity ``(x1, y1)``; ``patrol`` back and forth between
``(x0, y0)`` and ``(x1, y1)`` at ``speed``, starting towards ``(x1, y1)``; ``off`` is padding.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .elementary import sincos

TRAJ_SINUSOID, TRAJ_LINE, TRAJ_CIRCLE, TRAJ_LEMNISCATE, TRAJ_WAYPOINTS = 0, 1, 2, 3, 4
TRAJ_KINDS = {"sinusoid": 0, "line": 1, "circle": 2, "lemniscate": 3, "waypoints": 4}
TRAJ_PARAMS = 8

OBS_OFF, OBS_STATIC, OBS_LINEAR, OBS_PATROL = 0, 1, 2, 3
OBS_KINDS = {"static": 1, "linear": 2, "patrol": 3}
OBS_PARAMS = 9


@njit(cache=True, inline="always")
def seg_length(dx: float, dy: float) -> float:
    """``|(dx, dy)|`` as ``sqrt(dx^2 + dy^2)`` (libm's ``hypot`` only where the square overflows or
    underflows): the references and the patrolling obstacles take it every step, for every segment of a
    waypoint path."""
    d2 = dx * dx + dy * dy
    return math.sqrt(d2) if 1e-300 < d2 < math.inf else math.hypot(dx, dy)


@njit(cache=True, inline="always")
def reference_1(kind: int, par: np.ndarray, wps: np.ndarray, nwp: int, t: float):
    """Reference centroid ``(x, y)`` and its exact time derivative ``(dx, dy)`` at time ``t``."""
    if kind == TRAJ_SINUSOID:
        x = par[0] + par[2] * t
        arg = par[4] * x + par[5]
        s_arg, c_arg = sincos(arg)
        return x, par[1] + par[3] * s_arg, par[2], par[3] * par[4] * c_arg * par[2]
    if kind == TRAJ_LINE:
        return par[0] + par[2] * t, par[1] + par[3] * t, par[2], par[3]
    if kind == TRAJ_CIRCLE:
        s = par[3] * t + par[4]
        r = par[2]
        sn, cn = sincos(s)
        return par[0] + r * cn, par[1] + r * sn, -r * par[3] * sn, r * par[3] * cn
    if kind == TRAJ_LEMNISCATE:
        s = par[3] * t + par[4]
        amp = par[2]
        w = par[3]
        sn, cn = sincos(s)
        sn2, cn2 = sincos(2.0 * s)
        return par[0] + amp * sn, par[1] + 0.5 * amp * sn2, amp * w * cn, amp * w * cn2
    # waypoints: constant speed along the polyline
    speed = par[0]
    loop = par[1] > 0.5
    total = 0.0
    for k in range(nwp - 1):
        total += seg_length(wps[k + 1, 0] - wps[k, 0], wps[k + 1, 1] - wps[k, 1])
    if loop:
        total += seg_length(wps[0, 0] - wps[nwp - 1, 0], wps[0, 1] - wps[nwp - 1, 1])
    if nwp < 2 or total <= 0.0:
        return wps[0, 0], wps[0, 1], 0.0, 0.0
    s = speed * t
    if loop:
        s = s % total
    elif s >= total:
        return wps[nwp - 1, 0], wps[nwp - 1, 1], 0.0, 0.0
    nseg = nwp if loop else nwp - 1
    for k in range(nseg):
        k1 = (k + 1) % nwp
        dx = wps[k1, 0] - wps[k, 0]
        dy = wps[k1, 1] - wps[k, 1]
        seg = seg_length(dx, dy)
        if s <= seg or k == nseg - 1:
            if seg <= 0.0:
                return wps[k1, 0], wps[k1, 1], 0.0, 0.0
            f = min(s / seg, 1.0)
            return wps[k, 0] + f * dx, wps[k, 1] + f * dy, speed * dx / seg, speed * dy / seg
        s -= seg
    return wps[nwp - 1, 0], wps[nwp - 1, 1], 0.0, 0.0


@njit(cache=True, inline="always")
def obstacle_1(kind: int, par: np.ndarray, t: float):
    """Obstacle position ``(x, y)`` and velocity ``(vx, vy)`` at time ``t``."""
    if kind == OBS_LINEAR:
        return par[0] + par[2] * t, par[1] + par[3] * t, par[2], par[3]
    if kind == OBS_PATROL:
        dx = par[2] - par[0]
        dy = par[3] - par[1]
        length = seg_length(dx, dy)
        speed = par[4]
        if length <= 0.0 or speed == 0.0:
            return par[0], par[1], 0.0, 0.0
        s = (speed * t) % (2.0 * length)
        ux = dx / length
        uy = dy / length
        if s <= length:
            return par[0] + s * ux, par[1] + s * uy, speed * ux, speed * uy
        back = 2.0 * length - s
        return par[0] + back * ux, par[1] + back * uy, -speed * ux, -speed * uy
    return par[0], par[1], 0.0, 0.0
