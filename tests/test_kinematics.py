"""Unicycle kinematics: J_r, the exact zero-order-hold step, limits, the dynamic model (DESIGN §1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from nullspace_formation.physics.kinematics import (
    DEFAULT_THETA,
    OMEGA_EPS,
    clip_inputs,
    dynamics_step,
    jr_apply,
    jr_inverse_apply,
    unicycle_step,
    zoh_step,
)

A = 0.2
DT = 0.1


def analytic_arc(p0, psi0, u, w, a, t):
    """Control point and (unwrapped) heading after holding (u, w) for t: the axle midpoint's circular arc.

    Written independently of the core with numpy's normalised sinc:
    ``m(t) = m0 + u t sinc(w t / 2) (cos(psi0 + w t / 2), sin(psi0 + w t / 2))``.
    """
    m0 = np.asarray(p0, float) - a * np.array([math.cos(psi0), math.sin(psi0)])
    half = 0.5 * w * t
    m = m0 + u * t * np.sinc(half / np.pi) * np.array([math.cos(psi0 + half), math.sin(psi0 + half)])
    psi = psi0 + w * t
    return m + a * np.array([math.cos(psi), math.sin(psi)]), psi


def angle_diff(a, b):
    return abs(math.remainder(a - b, 2 * math.pi))


# --------------------------------------------------------------------------------------------------------
# J_r
# --------------------------------------------------------------------------------------------------------
@given(st.floats(-10, 10), st.floats(-3, 3), st.floats(-3, 3), st.floats(0.05, 1.0))
def test_jr_inverse_is_the_inverse(psi, vx, vy, a):
    u, w = jr_inverse_apply(psi, vx, vy, a)
    bx, by = jr_apply(psi, u, w, a)
    assert bx == pytest.approx(vx, abs=1e-12)
    assert by == pytest.approx(vy, abs=1e-12)


def test_jr_matrix_entries():
    psi = 0.3
    c, s = math.cos(psi), math.sin(psi)
    assert jr_apply(psi, 1.0, 0.0, A) == pytest.approx((c, s), abs=1e-16)
    assert jr_apply(psi, 0.0, 1.0, A) == pytest.approx((-A * s, A * c), abs=1e-16)
    # det J_r = a: J_r^-1 = [[c, s], [-s/a, c/a]]
    assert jr_inverse_apply(psi, 1.0, 0.0, A) == pytest.approx((c, -s / A), abs=1e-15)
    assert jr_inverse_apply(psi, 0.0, 1.0, A) == pytest.approx((s, c / A), abs=1e-15)


# --------------------------------------------------------------------------------------------------------
# exact integration
# --------------------------------------------------------------------------------------------------------
OMEGAS = [0.0, 2e-9, 1e-8, 1e-6, 1e-4, 1.999e-3, 2e-3, 2.001e-3, 0.05, 0.5, -1.7, 3.0, 30.0]


@pytest.mark.parametrize("w", OMEGAS)
@pytest.mark.parametrize("u", [0.0, 0.7, -0.4])
@pytest.mark.parametrize("a", [0.2, 0.35])
def test_constant_inputs_land_on_the_analytic_arc(u, w, a):
    """300 ZOH steps of constant (u, w) equal the closed-form arc to 1e-12 m (observed <= 6e-13 m).

    Covers w = 0, tiny w (the sinc series branch below |w dt / 2| = 1e-4, i.e. |w| < 2e-3 at dt = 0.1,
    and both sides of that switch) and fast turns.
    """
    p0, psi0 = np.array([1.3, -0.7]), 0.4
    p = p0[None, None].copy()
    psi = np.array([[psi0]])
    inp = np.array([[[u, w]]])
    steps = 300
    for _ in range(steps):
        p, psi = unicycle_step(p, psi, inp, a, DT)
        assert -math.pi < psi[0, 0] <= math.pi
    pe, psie = analytic_arc(p0, psi0, u, w, a, steps * DT)
    np.testing.assert_allclose(p[0, 0], pe, rtol=0, atol=1e-12)
    assert angle_diff(psi[0, 0], psie) < 1e-12
    if u != 0.0:
        assert np.hypot(*(p[0, 0] - p0)) > 0.1 or abs(w) > 1.0  # the robot went somewhere


@pytest.mark.parametrize("w", [0.0, 1e-12, 5e-10, -9.9e-10])
def test_below_omega_eps_is_the_straight_line(w):
    """DESIGN §1: |w| < 1e-9 is integrated as the straight line (heading held). Over T = 30 s the gap to
    the true arc is about (|u| T^2 / 2 + a T) |w| (<= 3.2e-7 m here), and exactly zero for w = 0."""
    assert abs(w) < OMEGA_EPS
    p0, psi0, u = np.array([0.5, 2.0]), -1.1, 0.7
    x, y, psi = p0[0], p0[1], psi0
    for _ in range(300):
        x, y, psi = zoh_step(x, y, psi, u, w, A, DT)
    assert psi == psi0
    line = p0 + u * 30.0 * np.array([math.cos(psi0), math.sin(psi0)])
    np.testing.assert_allclose([x, y], line, rtol=0, atol=1e-12)
    arc, _ = analytic_arc(p0, psi0, u, w, A, 30.0)
    assert np.hypot(*(arc - line)) <= (abs(u) * 30.0**2 / 2 + A * 30.0) * abs(w) * 1.001 + 1e-13


@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-math.pi, math.pi), st.floats(-2, 2),
       st.floats(-5, 5))  # fmt: skip
def test_two_half_steps_equal_one_step(x, y, psi, u, w):
    """Exactness implies the semigroup property: one step of dt equals two of dt / 2 (constant inputs)."""
    if 0 < abs(w) < 2 * OMEGA_EPS:
        w = 0.0  # both sides of the straight-line threshold would differ by design
    one = zoh_step(x, y, psi, u, w, A, DT)
    half = zoh_step(x, y, psi, u, w, A, DT / 2)
    two = zoh_step(*half, u, w, A, DT / 2)
    assert one[0] == pytest.approx(two[0], abs=1e-12 * (1 + abs(x)))
    assert one[1] == pytest.approx(two[1], abs=1e-12 * (1 + abs(y)))
    assert angle_diff(one[2], two[2]) < 1e-13


def test_batched_step_equals_scalar_step():
    rng = np.random.default_rng(2)
    pos = rng.uniform(-5, 5, (70, 4, 2))
    psi = rng.uniform(-math.pi, math.pi, (70, 4))
    inp = rng.normal(size=(70, 4, 2))
    out_p, out_psi = unicycle_step(pos, psi, inp, A, DT)
    for b in range(70):
        for i in range(4):
            x, y, p = zoh_step(pos[b, i, 0], pos[b, i, 1], psi[b, i], inp[b, i, 0], inp[b, i, 1], A, DT)
            assert (out_p[b, i, 0], out_p[b, i, 1], out_psi[b, i]) == (x, y, p)
    assert np.abs(out_p - pos).max() > 0.1


def test_control_point_velocity_is_jr_u():
    """For a short hold, the displacement over dt is J_r(psi) U dt + O(dt^2)."""
    x, y, psi, u, w = 0.3, -0.2, 0.8, 0.6, 1.2
    for h in (1e-3, 1e-4):
        x1, y1, _ = zoh_step(x, y, psi, u, w, A, h)
        vx, vy = jr_apply(psi, u, w, A)
        assert (x1 - x) / h == pytest.approx(vx, abs=2 * h)
        assert (y1 - y) / h == pytest.approx(vy, abs=2 * h)


@given(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6), st.floats(-1e3, 1e3), st.floats(-1e6, 1e6),
       st.floats(-1e6, 1e6))  # fmt: skip
def test_step_is_finite(x, y, psi, u, w):
    x1, y1, p1 = zoh_step(x, y, psi, u, w, A, DT)
    assert math.isfinite(x1) and math.isfinite(y1) and -math.pi < p1 <= math.pi


# --------------------------------------------------------------------------------------------------------
# limits and the dynamic model
# --------------------------------------------------------------------------------------------------------
@given(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6))
def test_clip_inputs(u, w):
    cu, cw = clip_inputs(u, w, 0.75, 1.75)
    assert abs(cu) <= 0.75 and abs(cw) <= 1.75
    if abs(u) <= 0.75:
        assert cu == u
    else:
        assert cu == math.copysign(0.75, u)
    if abs(w) <= 1.75:
        assert cw == w
    else:
        assert cw == math.copysign(1.75, w)


DECOUPLED = np.array([0.2604, 0.2509, 0.0, 0.9965, 0.0, 1.0768])


@pytest.mark.parametrize("h", [1e-3, 0.01, 0.1, 0.7])
def test_decoupled_dynamics_step_is_exact(h):
    """th3 = th5 = 0: u(t) = u_ref/th4 + (u0 - u_ref/th4) exp(-th4 t / th1) (and likewise w) for any h."""
    th1, th2, _, th4, _, th6 = DECOUPLED
    u0, w0, ur, wr = 0.1, -0.3, 0.5, 1.2
    u, w = u0, w0
    steps = int(round(1.4 / h))
    for _ in range(steps):
        u, w = dynamics_step(u, w, ur, wr, DECOUPLED, h)
    t = steps * h
    assert u == pytest.approx(ur / th4 + (u0 - ur / th4) * math.exp(-th4 * t / th1), abs=1e-14)
    assert w == pytest.approx(wr / th6 + (w0 - wr / th6) * math.exp(-th6 * t / th2), abs=1e-14)


def test_coupled_dynamics_converge_to_the_ode():
    """With the default (coupled) parameters, small substeps converge to an RK4 solution of DESIGN §1's ODE
    at first order in h (the coupling terms are held over a substep)."""
    th = np.array(DEFAULT_THETA)
    th1, th2, th3, th4, th5, th6 = th

    def f(s, ur, wr):
        u, w = s
        return np.array([(th3 / th1) * w * w - (th4 / th1) * u + ur / th1,
                         -(th5 / th2) * u * w - (th6 / th2) * w + wr / th2])  # fmt: skip

    ur, wr, t_end = 0.7, 1.5, 1.0
    s = np.array([0.0, 0.0])
    hr = 1e-4
    for _ in range(int(round(t_end / hr))):
        k1 = f(s, ur, wr)
        k2 = f(s + hr / 2 * k1, ur, wr)
        k3 = f(s + hr / 2 * k2, ur, wr)
        k4 = f(s + hr * k3, ur, wr)
        s = s + hr / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    errs = []
    for h in (1e-2, 1e-3):
        u, w = 0.0, 0.0
        for _ in range(int(round(t_end / h))):
            u, w = dynamics_step(u, w, ur, wr, th, h)
        errs.append(max(abs(u - s[0]), abs(w - s[1])))
    assert errs[1] < 1e-5
    assert 5 < errs[0] / errs[1] < 20  # first order in h
    assert abs(s[0] - ur / th4) > 1e-4  # the coupling matters: not the decoupled steady state
