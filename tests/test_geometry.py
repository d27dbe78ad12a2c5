"""Formation variables, their closed-form Jacobians and the damped pseudo-inverse (DESIGN §2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from nullspace_formation.physics.geometry import (
    damped_pinv,
    formation_slots,
    posture_jacobian,
    posture_variables,
    shape_jacobian,
    shape_variables,
    wrap_angle,
    wrap_angles,
)
from nullspace_formation.scenarios.scenario import Controller, default_shape

LAMBDA_J = Controller().lambda_j  # the scenarios' default damping, 1e-6
assert LAMBDA_J == 1e-6


# --------------------------------------------------------------------------------------------------------
# helpers: random regular configurations and an independent numpy reading of DESIGN §2
# --------------------------------------------------------------------------------------------------------
def regular_config(rng: np.random.Generator, n: int) -> np.ndarray:
    """A random formation (n, 2) away from every singularity and from the beta = +-pi wrap."""
    while True:
        p1 = rng.uniform(-3.0, 3.0, 2)
        rho = rng.uniform(0.5, 2.5, n - 1)
        ang = rng.uniform(-math.pi, math.pi, n - 1)
        p = np.vstack([p1, p1 + rho[:, None] * np.c_[np.cos(ang), np.sin(ang)]])
        beta = np.angle(np.exp(1j * (ang[0] - ang[1:])))
        dmin = min(np.hypot(*(p[i] - p[j])) for i in range(n) for j in range(i + 1, n))
        if np.all(np.abs(beta) < math.pi - 0.2) and dmin > 0.3 and np.hypot(*(p[0] - p.mean(0))) > 0.3:
            return p


def np_shape(p: np.ndarray) -> np.ndarray:
    v = p[1:] - p[0]
    rho = np.hypot(v[:, 0], v[:, 1])
    ang = np.arctan2(v[:, 1], v[:, 0])
    beta = np.angle(np.exp(1j * (ang[0] - ang[1:])))
    return np.concatenate([rho, beta])


def np_posture(p: np.ndarray) -> np.ndarray:
    c = p.mean(0)
    d = p[0] - c
    return np.array([c[0], c[1], math.atan2(d[0], d[1])])


def central_fd(f, p: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """d f / d X by central differences, X = p.ravel() = [x_1, y_1, ..., x_N, y_N]."""
    x = p.ravel().astype(float)
    cols = []
    for k in range(x.size):
        xp = x.copy()
        xm = x.copy()
        xp[k] += h
        xm[k] -= h
        cols.append((f(xp.reshape(p.shape)) - f(xm.reshape(p.shape))) / (2 * h))
    return np.stack(cols, axis=1)


CONFIGS = [(n, seed) for n in (3, 4, 6) for seed in range(6)]


# --------------------------------------------------------------------------------------------------------
# the variables themselves
# --------------------------------------------------------------------------------------------------------
def test_paper_initial_shape_and_posture():
    """DESIGN §2: with the paper's start positions beta_3(0) = +78.7 deg (signed, no flip needed)."""
    p = np.array([[[-1.5, 1.0], [-1.0, 1.0], [-1.0, -1.5]]])
    qf = shape_variables(p)[0]
    assert qf[0] == pytest.approx(0.5, abs=1e-15)  # rho_2 = |R1R2| = d_2
    assert qf[1] == pytest.approx(math.hypot(0.5, 2.5), abs=1e-15)  # rho_3 = |R1R3| = d_1
    assert math.degrees(qf[2]) == pytest.approx(78.69006752597979, abs=1e-12)
    qp = posture_variables(p)[0]
    np.testing.assert_allclose(qp[:2], [-3.5 / 3, 0.5 / 3], atol=1e-15)
    # p_1 - c = (-1/3, 5/6): theta = atan2(dx, dy), measured from +y, clockwise positive
    assert qp[2] == pytest.approx(math.atan2(-1.0 / 3.0, 5.0 / 6.0), abs=1e-15)
    assert math.degrees(qp[2]) == pytest.approx(-21.801409486351812, abs=1e-12)


def test_beta_is_signed_mirror_image_flips_it():
    p = np.array([[[0.0, 0.0], [1.0, 0.0], [0.5, -1.0]], [[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]]])
    qf = shape_variables(p)
    assert qf[0, 2] == pytest.approx(math.atan2(1.0, 0.5), abs=1e-15)  # v_3 clockwise of v_2: positive
    assert qf[1, 2] == pytest.approx(-math.atan2(1.0, 0.5), abs=1e-15)
    np.testing.assert_array_equal(qf[0, :2], qf[1, :2])


def test_theta_zero_when_robot1_straight_above_centroid():
    p = np.array([[[0.0, 2.0], [-1.0, -1.0], [1.0, -1.0]]])
    qp = posture_variables(p)[0]
    np.testing.assert_allclose(qp, [0.0, 0.0, 0.0], atol=1e-15)
    p_right = np.array([[[2.0, 0.0], [-1.0, -1.0], [-1.0, 1.0]]])  # robot 1 in +x: theta = +90 deg
    assert posture_variables(p_right)[0, 2] == pytest.approx(math.pi / 2, abs=1e-15)


@pytest.mark.parametrize("n", [3, 4, 5, 6])
def test_variables_match_independent_numpy(n):
    rng = np.random.default_rng(100 + n)
    p = np.stack([regular_config(rng, n) for _ in range(20)])
    qf = shape_variables(p)
    qp = posture_variables(p)
    assert qf.shape == (20, 2 * n - 3) and qp.shape == (20, 3)
    for b in range(20):
        np.testing.assert_allclose(qf[b], np_shape(p[b]), rtol=0, atol=1e-14)
        np.testing.assert_allclose(qp[b], np_posture(p[b]), rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", [3, 4, 6])
def test_shape_invariant_under_rigid_motion_and_theta_turns(n):
    """Shape is invariant under rotation + translation; theta decreases by the counter-clockwise turn."""
    rng = np.random.default_rng(7 * n)
    p = regular_config(rng, n)
    alpha = 0.7
    rot = np.array([[math.cos(alpha), -math.sin(alpha)], [math.sin(alpha), math.cos(alpha)]])
    q = p @ rot.T + np.array([3.0, -2.0])
    np.testing.assert_allclose(shape_variables(q[None])[0], shape_variables(p[None])[0], atol=1e-13)
    t0 = posture_variables(p[None])[0, 2]
    t1 = posture_variables(q[None])[0, 2]
    assert wrap_angle(t1 - (t0 - alpha)) == pytest.approx(0.0, abs=1e-13)


def test_bad_shapes_rejected():
    with pytest.raises(ValueError, match="N >= 3"):
        shape_variables(np.zeros((1, 2, 2)))
    with pytest.raises(ValueError):
        posture_jacobian(np.zeros((3, 2)))
    with pytest.raises(ValueError):
        damped_pinv(np.zeros((3, 3)))


# --------------------------------------------------------------------------------------------------------
# closed-form Jacobians against central finite differences
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n,seed", CONFIGS)
def test_shape_jacobian_matches_finite_differences(n, seed):
    p = regular_config(np.random.default_rng(seed), n)
    jf = shape_jacobian(p[None])[0]
    fd = central_fd(lambda q: shape_variables(q[None])[0], p)
    assert jf.shape == (2 * n - 3, 2 * n)
    # FD error: h^2 |q'''| / 6 ~ 1e-12 plus rounding ~ 1e-16 / h ~ 1e-10
    np.testing.assert_allclose(jf, fd, rtol=0, atol=2e-8)
    assert np.abs(jf).max() > 0.3  # not vacuous


@pytest.mark.parametrize("n,seed", CONFIGS)
def test_posture_jacobian_matches_finite_differences(n, seed):
    p = regular_config(np.random.default_rng(1000 + seed), n)
    jp = posture_jacobian(p[None])[0]
    fd = central_fd(lambda q: posture_variables(q[None])[0], p)
    assert jp.shape == (3, 2 * n)
    np.testing.assert_allclose(jp, fd, rtol=0, atol=2e-8)
    assert np.abs(jp[2]).max() > 0.05


def test_jacobians_batched_equal_one_by_one():
    rng = np.random.default_rng(3)
    p = np.stack([regular_config(rng, 5) for _ in range(40)])
    jf = shape_jacobian(p)
    jp = posture_jacobian(p)
    for b in range(40):
        np.testing.assert_array_equal(jf[b], shape_jacobian(p[b : b + 1])[0])
        np.testing.assert_array_equal(jp[b], posture_jacobian(p[b : b + 1])[0])


# --------------------------------------------------------------------------------------------------------
# pseudo-inverse identities and the null space
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [3, 4, 5, 6])
def test_pinv_identities(n):
    """J_f J_f^+ = I and J_f (I - J_f^+ J_f) = 0 to 1e-9 with the default damping lambda_j = 1e-6."""
    rng = np.random.default_rng(50 + n)
    p = np.stack([regular_config(rng, n) for _ in range(25)])
    jf = shape_jacobian(p)
    jfp = damped_pinv(jf, LAMBDA_J)
    m, nx = 2 * n - 3, 2 * n
    eye = np.eye(m)
    for b in range(25):
        np.testing.assert_allclose(jf[b] @ jfp[b], eye, rtol=0, atol=1e-9)
        proj = np.eye(nx) - jfp[b] @ jf[b]
        np.testing.assert_allclose(jf[b] @ proj, 0.0, rtol=0, atol=1e-9)
        # the projector is idempotent and symmetric
        np.testing.assert_allclose(proj @ proj, proj, rtol=0, atol=1e-9)
        np.testing.assert_allclose(proj, proj.T, rtol=0, atol=1e-9)
        assert np.trace(proj) == pytest.approx(3.0, abs=1e-9)


@pytest.mark.parametrize("n", [3, 4, 5, 6])
def test_null_space_dimension_is_three_and_rigid(n):
    """dim N(J_f) = 3 (numpy SVD rank 2N-3) and N(J_f) is the rigid motions; [J_f; J_p] is invertible."""
    rng = np.random.default_rng(90 + n)
    for _ in range(10):
        p = regular_config(rng, n)
        jf = shape_jacobian(p[None])[0]
        jp = posture_jacobian(p[None])[0]
        assert np.linalg.matrix_rank(jf) == 2 * n - 3
        assert 2 * n - np.linalg.matrix_rank(jf) == 3
        sv = np.linalg.svd(jf, compute_uv=False)
        assert sv.min() > 1e-3  # the rank is not borderline
        tx = np.tile([1.0, 0.0], n)
        ty = np.tile([0.0, 1.0], n)
        rot = np.c_[-(p[:, 1] - 1.3), p[:, 0] + 0.4].ravel()  # rotation about an arbitrary point
        for v in (tx, ty, rot):
            np.testing.assert_allclose(jf @ v, 0.0, atol=1e-12)
        assert np.linalg.matrix_rank(np.vstack([jf, jp])) == 2 * n


def test_damped_pinv_matches_formula():
    rng = np.random.default_rng(11)
    for m, ncol in ((1, 6), (3, 6), (5, 8), (9, 12)):
        j = rng.normal(size=(8, m, ncol))
        for lam in (1e-6, 0.05, 1.0):
            got = damped_pinv(j, lam)
            assert got.shape == (8, ncol, m)
            for b in range(8):
                want = j[b].T @ np.linalg.inv(j[b] @ j[b].T + lam**2 * np.eye(m))
                np.testing.assert_allclose(got[b], want, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("m, ncol", [(3, 6), (3, 8), (5, 8), (7, 10)])
def test_sized_solves_give_the_general_loops_bits(m, ncol):
    """The sizes of N = 3 and 4 have copies with compile-time sizes (unrolled); they must give the general
    loop's bits, in regular configurations and where the damping floors act (rank-deficient, large entries).
    (7, 10), a shape of N = 5, goes down the general loop itself: that case guards the dispatch's fallback."""
    from numba import njit

    from nullspace_formation.physics import geometry as g

    @njit
    def general(j, lam, y, m, ncol):  # m, ncol: run-time values, so the loops are not unrolled
        a = np.zeros((m, m))
        z = np.zeros(m)
        out = np.zeros(ncol)
        g._factor_sized(j, lam, a, m, ncol)
        g._solve_sized(j, a, y, z, out, m, ncol)
        return a, out

    @njit
    def dispatched(j, lam, y):
        a = np.zeros((j.shape[0], j.shape[0]))
        z = np.zeros(j.shape[0])
        out = np.zeros(j.shape[1])
        g.damped_factor_1(j, lam, a)
        g.damped_solve_apply_1(j, a, y, z, out)
        return a, out

    rng = np.random.default_rng(m * 100 + ncol)
    for trial in range(50):
        j = rng.normal(size=(m, ncol)) * 10.0 ** rng.uniform(-3, 3)
        if trial % 5 == 0:
            j[-1] = j[0] * 1e6  # rank-deficient with large entries: the floors of damped_factor_1 act
        y = rng.normal(size=m)
        for lam in (1e-6, 0.05):
            a1, o1 = general(j, lam, y, m, ncol)
            a2, o2 = dispatched(j, lam, y)
            assert np.array_equal(np.tril(a1), np.tril(a2)) and np.array_equal(o1, o2)
            assert np.isfinite(o2).all()


def test_damped_pinv_of_zero_and_rank_deficient_is_finite():
    z = damped_pinv(np.zeros((1, 3, 6)), 1e-6)
    np.testing.assert_array_equal(z, 0.0)
    j = np.zeros((1, 3, 6))
    j[0, 0, 0] = 2.0  # one non-zero row: its column of J^+ is J^T / (|J|^2 + lam^2), the others 0
    jp = damped_pinv(j, 1e-3)
    assert jp[0, 0, 0] == pytest.approx(2.0 / (4.0 + 1e-6), rel=1e-14)
    assert np.count_nonzero(jp) == 1


@pytest.mark.parametrize("n", [3, 4, 6])
def test_formation_slots_inverts_shape_and_posture(n):
    """formation_slots(q_f, q_p) puts the robots where shape_variables / posture_variables read q_f, q_p."""
    rho, beta = default_shape(n)
    qf = np.array([list(rho) + [math.radians(b) for b in beta], [1.0 + 0.1 * k for k in range(n - 1)]
                   + [math.radians(-50.0 + 30.0 * k) for k in range(n - 2)]])  # fmt: skip
    post = np.array([[1.5, -2.0, 0.3], [-4.0, 0.5, -2.8]])
    p = formation_slots(qf, post)
    assert p.shape == (2, n, 2)
    np.testing.assert_allclose(shape_variables(p), qf, rtol=0, atol=1e-13)
    got = posture_variables(p)
    np.testing.assert_allclose(got[:, :2], post[:, :2], rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.angle(np.exp(1j * (got[:, 2] - post[:, 2]))), 0.0, atol=1e-13)


# --------------------------------------------------------------------------------------------------------
# degenerate configurations: finite everywhere (hypothesis)
# --------------------------------------------------------------------------------------------------------
coord = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@st.composite
def degenerate_configs(draw):
    n = draw(st.integers(3, 6))
    base = np.array([draw(coord), draw(coord)])
    kind = draw(st.sampled_from(["all_coincident", "pair_coincident", "apex_at_centroid", "tiny", "random"]))
    if kind == "all_coincident":
        p = np.tile(base, (n, 1))
    elif kind == "pair_coincident":
        p = base + np.array([[draw(st.floats(-3, 3)), draw(st.floats(-3, 3))] for _ in range(n)])
        i, j = draw(st.integers(0, n - 1)), draw(st.integers(0, n - 1))
        p[i] = p[j]
    elif kind == "apex_at_centroid":
        d = np.array([[draw(st.floats(-3, 3)), draw(st.floats(-3, 3))] for _ in range(n - 1)])
        d -= d.mean(0)
        p = np.vstack([base, base + d])  # mean of the others is robot 1: the centroid is robot 1
    elif kind == "tiny":
        p = base + 1e-12 * np.array([[draw(st.floats(-1, 1)), draw(st.floats(-1, 1))] for _ in range(n)])
    else:
        p = np.array([[draw(coord), draw(coord)] for _ in range(n)])
    return p


@given(degenerate_configs())
def test_degenerate_configurations_stay_finite(p):
    p = p[None]
    for arr in (shape_variables(p), posture_variables(p), shape_jacobian(p), posture_jacobian(p)):
        assert np.all(np.isfinite(arr))
    jf = shape_jacobian(p)
    jp = posture_jacobian(p)
    for lam in (LAMBDA_J, 0.05):
        for j in (jf, jp):
            jpinv = damped_pinv(j, lam)
            assert np.all(np.isfinite(jpinv))
            # |J^T (J J^T + lam^2)^-1|_2 = max sigma / (sigma^2 + lam^2) <= 1 / (2 lam)
            assert np.linalg.norm(jpinv[0], 2) <= 1.01 / (2 * lam)


@pytest.mark.parametrize("d", [0.00390625, 1e-3, 1e-6])
def test_rank_deficient_jacobian_with_large_entries(d):
    """Regression (found by hypothesis): N = 5, robots 3..5 on robot 1 and robot 2 a few mm away. The beta rows
    of J_f are equal with entries 1/d, lambda^2 = 1e-12 is below the rounding of J J^T, and the plain
    Cholesky returned NaN (d = 3.9 mm) or gains of 1e12 (d = 1 mm). The floored damping keeps J^+ bounded
    and close to the true pseudo-inverse."""
    p = np.zeros((1, 5, 2))
    p[0, 1, 1] = d
    jf = shape_jacobian(p)
    assert np.abs(jf).max() == pytest.approx(1.0 / d, rel=2e-6)  # d / (d^2 + DELTA2)
    jpinv = damped_pinv(jf, LAMBDA_J)
    assert np.all(np.isfinite(jpinv))
    assert np.abs(jpinv).max() < 1.0  # the exact damped pseudo-inverse: rho_2 column 1/2, beta columns ~d/6
    # against numpy's SVD pseudo-inverse: the system is conditioned ~1e14, so the beta columns (~d/6) carry
    # rounding of a few percent (observed <= 3.2% when the substitutions divided by the pivots; since they multiply
    # by their reciprocals 5.0% at d = 1 mm, where it was 1.6%, the other two cases unchanged); the rest is exact
    want = np.linalg.pinv(jf[0])
    np.testing.assert_allclose(jpinv[0], want, rtol=0.06, atol=1e-12)


# --------------------------------------------------------------------------------------------------------
# wrapping
# --------------------------------------------------------------------------------------------------------
def test_wrap_angle_values():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi  # (-pi, pi]: -pi maps to +pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi, abs=1e-15)
    assert wrap_angle(-1.5 * math.pi) == pytest.approx(0.5 * math.pi, abs=1e-15)
    assert wrap_angle(0.25) == 0.25


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_range_and_congruence(x):
    w = wrap_angle(x)
    assert -math.pi < w <= math.pi
    k = (x - w) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-9
    np.testing.assert_array_equal(wrap_angles(np.array([[x, x]])), [[w, w]])
