"""Unicycle kinematics of the control point (paper eqs. 2-4; DESIGN §1).

Each robot's state is its control point ``p = (x, y)``, a distance ``a`` ahead of the wheel-axle midpoint,
and its heading ``psi``; its inputs are ``U = (u, omega)``::

    dp/dt = J_r(psi) U,   J_r = [[cos psi, -a sin psi], [sin psi, a cos psi]],   det J_r = a.

Integration holds ``U`` over the control period (zero-order hold) and is **exact**: the axle midpoint
``m = p - a (cos psi, sin psi)`` moves on a circular arc, written in the ``sinc`` form
``m' = m + u dt sinc(omega dt / 2) (cos(psi + omega dt / 2), sin(psi + omega dt / 2))`` that has no
cancellation for small ``omega`` and is the straight line when ``|omega| < 1e-9``.

Options: actuator limits (clip ``|u|``, ``|omega|``) and the identified first-order dynamic model of the
unicycle (De La Cruz & Carelli; Martins et al.), in which the robot receives ``U_ref`` and its velocities
follow ``du/dt = (th3/th1) w^2 - (th4/th1) u + u_ref/th1``,
``dw/dt = -(th5/th2) u w - (th6/th2) w + w_ref/th2``, integrated with substeps.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .elementary import sincos
from .geometry import wrap_angle

#: Below this |omega| (rad/s) the arc is a straight line (DESIGN §1).
OMEGA_EPS = 1e-9
#: Identified dynamic parameters of a Pioneer robot (DESIGN §1, configurable default).
DEFAULT_THETA = (0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768)


@njit(cache=True, inline="always")
def jr_apply_cs(c: float, s: float, u: float, w: float, a: float):
    """:func:`jr_apply` given ``c = cos psi`` and ``s = sin psi`` (the core computes them once a step)."""
    return c * u - a * s * w, s * u + a * c * w


@njit(cache=True, inline="always")
def jr_apply(psi: float, u: float, w: float, a: float):
    """``J_r(psi) (u, w)``: the control point's velocity (m/s)."""
    s, c = sincos(psi)
    return jr_apply_cs(c, s, u, w, a)


@njit(cache=True, inline="always")
def jr_inverse_apply_cs(c: float, s: float, vx: float, vy: float, a: float):
    """:func:`jr_inverse_apply` given ``c = cos psi`` and ``s = sin psi``."""
    return c * vx + s * vy, (-s * vx + c * vy) / a


@njit(cache=True, inline="always")
def jr_inverse_apply(psi: float, vx: float, vy: float, a: float):
    """``J_r(psi)^-1 (vx, vy)``: the inputs ``(u, omega)`` that move the control point at ``(vx, vy)``."""
    s, c = sincos(psi)
    return jr_inverse_apply_cs(c, s, vx, vy, a)


@njit(cache=True, inline="always")
def _sinc(x: float, sin_x: float) -> float:
    """``sin(x) / x`` given ``sin_x = sin(x)`` (its series near 0)."""
    if abs(x) < 1e-4:
        x2 = x * x
        return 1.0 - x2 / 6.0 + x2 * x2 / 120.0
    return sin_x / x


@njit(cache=True, inline="always")
def zoh_step(x: float, y: float, psi: float, u: float, w: float, a: float, dt: float):
    """Exact zero-order-hold step of one unicycle's control point; returns ``(x', y', psi')``."""
    x1, y1, psi1, _, _ = zoh_step_cs(x, y, psi, u, w, a, dt)
    return x1, y1, psi1


@njit(cache=True, inline="always")
def zoh_step_cs(x: float, y: float, psi: float, u: float, w: float, a: float, dt: float):
    """:func:`zoh_step` that also returns ``cos psi'`` and ``sin psi'``: ``(x', y', psi', c', s')``."""
    s, c = sincos(psi)
    return zoh_step_from(x, y, psi, c, s, u, w, a, dt)


@njit(cache=True, inline="always")
def zoh_step_from(x: float, y: float, psi: float, c0: float, s0: float, u: float, w: float, a: float, dt: float):
    """:func:`zoh_step_cs` given ``c0 = cos psi`` and ``s0 = sin psi`` (computed by the step before)."""
    mx = x - a * c0
    my = y - a * s0
    if abs(w) < OMEGA_EPS:
        mx += u * dt * c0
        my += u * dt * s0
        psi1 = psi
    else:
        half = 0.5 * w * dt
        sh, ch = sincos(half)
        k = u * dt * _sinc(half, sh)
        # (cos, sin) of psi + half by the angle sum, from those of psi and of half (whose sin the sinc needs
        # anyway): one sincos of half instead of sin(half) and a sincos of psi + half
        mx += k * (c0 * ch - s0 * sh)
        my += k * (s0 * ch + c0 * sh)
        psi1 = psi + w * dt
    psi1 = wrap_angle(psi1)
    s1, c1 = sincos(psi1)
    return mx + a * c1, my + a * s1, psi1, c1, s1


@njit(cache=True, inline="always")
def clip_inputs(u: float, w: float, u_max: float, w_max: float):
    """Actuator limits ``|u| <= u_max``, ``|omega| <= w_max``."""
    return min(max(u, -u_max), u_max), min(max(w, -w_max), w_max)


@njit(cache=True, inline="always")
def dynamics_step(u: float, w: float, u_ref: float, w_ref: float, th: np.ndarray, h: float):
    """One substep ``h`` of the first-order dynamic model (velocities follow ``U_ref``).

    Exponential integrator: the linear part is integrated exactly with the coupling terms
    (``th3 w^2`` and ``th5 u w``) held over the substep, so the decoupled model (``th3 = th5 = 0``) is
    exact for any ``h``.
    """
    th1 = th[0]
    th2 = th[1]
    th3 = th[2]
    th4 = th[3]
    th5 = th[4]
    th6 = th[5]
    u_ss = (th3 * w * w + u_ref) / th4
    w_ss = (-th5 * u * w + w_ref) / th6
    du = math.exp(-h * th4 / th1)
    dw = math.exp(-h * th6 / th2)
    return u_ss + (u - u_ss) * du, w_ss + (w - w_ss) * dw


@njit(cache=True, parallel=True)
def _zoh_batch(pos, psi, u, a, dt, out_pos, out_psi):
    for b in prange(pos.shape[0]):
        for i in range(pos.shape[1]):
            x, y, p = zoh_step(pos[b, i, 0], pos[b, i, 1], psi[b, i], u[b, i, 0], u[b, i, 1], a, dt)
            out_pos[b, i, 0] = x
            out_pos[b, i, 1] = y
            out_psi[b, i] = p


def unicycle_step(
    pos: np.ndarray, psi: np.ndarray, inputs: np.ndarray, a: float = 0.2, dt: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH step of B x R unicycles.

    Args:
        pos: (B, R, 2) control points (m). psi: (B, R) headings (rad). inputs: (B, R, 2) ``(u, omega)``.
        a: control-point offset (m). dt: hold period (s).

    Returns:
        ``(pos', psi')`` with the same shapes; headings wrapped to ``(-pi, pi]``.
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    psi = np.ascontiguousarray(psi, dtype=np.float64)
    inputs = np.ascontiguousarray(inputs, dtype=np.float64)
    out_pos = np.empty_like(pos)
    out_psi = np.empty_like(psi)
    _zoh_batch(pos, psi, inputs, float(a), float(dt), out_pos, out_psi)
    return out_pos, out_psi
