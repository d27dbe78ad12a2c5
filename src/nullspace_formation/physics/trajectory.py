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

Obstacle motions (``OBS_*`` codes; rows of ``OBS_PARAMS`` floats, ``[x0, y0, x1, y1, speed, r_v, l_o, p_o,
r_o]`` at the indices ``OBS_X0 .. OBS_RO``): ``static`` at ``(x0, y0)``; ``linear`` from ``(x0, y0)`` with
velocity ``(x1, y1)``; ``patrol`` back and forth between ``(x0, y0)`` and ``(x1, y1)`` at ``speed``, starting
towards ``(x1, y1)``; ``off`` is padding. ``r_v, l_o, p_o, r_o`` (from ``OBS_SOURCE``) are the obstacle's
potential parameters, in the order of the potential's source rows (:mod:`.potential`).

Each row layout is defined here once, by the index constants below; everything else uses their names.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .elementary import sincos
from .potential import SRC_L, SRC_P, SRC_RO, SRC_RV

TRAJ_SINUSOID, TRAJ_LINE, TRAJ_CIRCLE, TRAJ_LEMNISCATE, TRAJ_WAYPOINTS = 0, 1, 2, 3, 4
TRAJ_KINDS = {"sinusoid": 0, "line": 1, "circle": 2, "lemniscate": 3, "waypoints": 4}
TRAJ_PARAMS = 8
# the parameter row of each kind (the table above)
SIN_X0, SIN_Y0, SIN_SPEED, SIN_AMPLITUDE, SIN_OMEGA, SIN_PHASE = 0, 1, 2, 3, 4, 5
LINE_X0, LINE_Y0, LINE_VX, LINE_VY = 0, 1, 2, 3
CIRCLE_CX, CIRCLE_CY, CIRCLE_RADIUS, CIRCLE_OMEGA, CIRCLE_PHASE = 0, 1, 2, 3, 4
LEM_CX, LEM_CY, LEM_AMPLITUDE, LEM_OMEGA, LEM_PHASE = 0, 1, 2, 3, 4
WP_SPEED, WP_LOOP = 0, 1
#: Index in the parameter row of each kind's parameter, by the names of the scenario files' ``[trajectory]``.
TRAJ_INDEX = {
    "sinusoid": {"x0": SIN_X0, "y0": SIN_Y0, "speed": SIN_SPEED, "amplitude": SIN_AMPLITUDE, "omega": SIN_OMEGA,
                 "phase": SIN_PHASE},
    "line": {"x0": LINE_X0, "y0": LINE_Y0, "vx": LINE_VX, "vy": LINE_VY},
    "circle": {"cx": CIRCLE_CX, "cy": CIRCLE_CY, "radius": CIRCLE_RADIUS, "omega": CIRCLE_OMEGA,
               "phase": CIRCLE_PHASE},
    "lemniscate": {"cx": LEM_CX, "cy": LEM_CY, "amplitude": LEM_AMPLITUDE, "omega": LEM_OMEGA, "phase": LEM_PHASE},
    "waypoints": {"speed": WP_SPEED, "loop": WP_LOOP},
}  # fmt: skip

OBS_OFF, OBS_STATIC, OBS_LINEAR, OBS_PATROL = 0, 1, 2, 3
OBS_KINDS = {"static": 1, "linear": 2, "patrol": 3}
# the obstacle row: start (x0, y0); velocity (linear) or patrol end (patrol) (x1, y1); patrol speed; the
# potential's source parameters r_v, l_o, p_o, r_o from OBS_SOURCE on, in the potential's order
OBS_X0, OBS_Y0, OBS_X1, OBS_Y1, OBS_SPEED = 0, 1, 2, 3, 4
OBS_SOURCE = 5
OBS_RV, OBS_LO, OBS_PO, OBS_RO = OBS_SOURCE + SRC_RV, OBS_SOURCE + SRC_L, OBS_SOURCE + SRC_P, OBS_SOURCE + SRC_RO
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
        x = par[SIN_X0] + par[SIN_SPEED] * t
        arg = par[SIN_OMEGA] * x + par[SIN_PHASE]
        s_arg, c_arg = sincos(arg)
        return (x, par[SIN_Y0] + par[SIN_AMPLITUDE] * s_arg, par[SIN_SPEED],
                par[SIN_AMPLITUDE] * par[SIN_OMEGA] * c_arg * par[SIN_SPEED])  # fmt: skip
    if kind == TRAJ_LINE:
        return par[LINE_X0] + par[LINE_VX] * t, par[LINE_Y0] + par[LINE_VY] * t, par[LINE_VX], par[LINE_VY]
    if kind == TRAJ_CIRCLE:
        s = par[CIRCLE_OMEGA] * t + par[CIRCLE_PHASE]
        r = par[CIRCLE_RADIUS]
        sn, cn = sincos(s)
        return (par[CIRCLE_CX] + r * cn, par[CIRCLE_CY] + r * sn, -r * par[CIRCLE_OMEGA] * sn,
                r * par[CIRCLE_OMEGA] * cn)  # fmt: skip
    if kind == TRAJ_LEMNISCATE:
        s = par[LEM_OMEGA] * t + par[LEM_PHASE]
        amp = par[LEM_AMPLITUDE]
        w = par[LEM_OMEGA]
        sn, cn = sincos(s)
        sn2, cn2 = sincos(2.0 * s)
        return par[LEM_CX] + amp * sn, par[LEM_CY] + 0.5 * amp * sn2, amp * w * cn, amp * w * cn2
    # waypoints: constant speed along the polyline
    speed = par[WP_SPEED]
    loop = par[WP_LOOP] > 0.5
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
    if kind == OBS_LINEAR:  # (x1, y1) is the velocity
        return par[OBS_X0] + par[OBS_X1] * t, par[OBS_Y0] + par[OBS_Y1] * t, par[OBS_X1], par[OBS_Y1]
    if kind == OBS_PATROL:
        dx = par[OBS_X1] - par[OBS_X0]
        dy = par[OBS_Y1] - par[OBS_Y0]
        length = seg_length(dx, dy)
        speed = par[OBS_SPEED]
        if length <= 0.0 or speed == 0.0:
            return par[OBS_X0], par[OBS_Y0], 0.0, 0.0
        s = (speed * t) % (2.0 * length)
        ux = dx / length
        uy = dy / length
        if s <= length:
            return par[OBS_X0] + s * ux, par[OBS_Y0] + s * uy, speed * ux, speed * uy
        back = 2.0 * length - s
        return par[OBS_X0] + back * ux, par[OBS_Y0] + back * uy, -speed * ux, -speed * uy
    return par[OBS_X0], par[OBS_Y0], 0.0, 0.0
