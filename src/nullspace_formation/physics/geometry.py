"""Formation variables and their closed-form Jacobians (paper eqs. 5-6, 9, 14; DESIGN §2).

Robot 1 of the paper is index 0 here. With ``v_k = p_k - p_1``:

* shape ``q_f = [rho_2 .. rho_N, beta_3 .. beta_N]`` (``m = 2N - 3`` values), ``rho_k = |v_k|``,
  ``beta_k = wrap(angle(v_2) - angle(v_k))`` (signed, counter-clockwise positive). For N = 3 this is the
  paper's ``q_f = [d_1, d_2, beta]`` reordered as ``[d_2, d_1, beta]`` (``d_2 = |R1R2| = rho_2``).
  **[fix]** eq. 5 prints ``-`` inside the square roots; it is ``+``. **[fix]** the paper's ``acos`` is
  unsigned; the signed angle tells a triangle from its mirror image and keeps ``J_f`` regular when the
  robots are collinear.
* posture ``q_p = [x_c, y_c, theta]``: the centroid and ``theta = atan2(dx, dy)`` with
  ``(dx, dy) = p_1 - c`` (eq. 6 in ``atan2`` form).

Every function comes in two forms: a per-environment kernel (``*_1``, compiled with numba, used inside the
batched core) and a batched wrapper over a leading axis ``B`` for users and tests. There is one
implementation: the batched wrappers loop the kernels.

Singular configurations (two robots at one point, robot 1 at the centroid) never give NaN or inf: the
angle gradients use ``|v|^2 + DELTA^2`` in their denominators and the pseudo-inverses are damped least
squares ``J^T (J J^T + lambda^2 I)^-1``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .elementary import atan2

#: Guard added to squared lengths in angle gradients (m^2); only prevents 0/0.
DELTA2 = 1e-18
TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always")
def wrap_angle(x: float) -> float:
    """Wrap an angle to ``(-pi, pi]``."""
    if -math.pi < x < math.pi:
        # the common case without the floating-point remainder: (x + pi) is in (0, 2 pi] here, where the
        # remainder below returns it unchanged (or 0 -> pi for 2 pi), so these are the same bits
        return (x + math.pi) - math.pi
    w = (x + math.pi) % TWO_PI - math.pi  # in [-pi, pi)
    if w <= -math.pi:
        w += TWO_PI
    return w


@njit(cache=True)
def wrap_angles(x: np.ndarray) -> np.ndarray:
    """Element-wise :func:`wrap_angle` on an array of any shape."""
    out = np.empty_like(x)
    flat_in = x.ravel()
    flat_out = out.ravel()
    for i in range(flat_in.size):
        flat_out[i] = wrap_angle(flat_in[i])
    return out


# --------------------------------------------------------------------------------------------------------
# per-environment kernels: p is (R, 2) with the N formation robots first
# --------------------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def shape_1(p: np.ndarray, n: int, qf: np.ndarray) -> None:
    """Shape variables ``q_f`` (eq. 5, generalised) of one formation into ``qf`` (2n-3,)."""
    x1 = p[0, 0]
    y1 = p[0, 1]
    v2x = p[1, 0] - x1
    v2y = p[1, 1] - y1
    for k in range(1, n):
        vx = p[k, 0] - x1
        vy = p[k, 1] - y1
        qf[k - 1] = math.sqrt(vx * vx + vy * vy)
    for k in range(2, n):
        # beta_k = wrap(angle(v_2) - angle(v_k)): one atan2 of the cross and the dot product of v_k and v_2
        # instead of two atan2 and a difference; atan2 gives [-pi, pi], and -pi (a cross product of -0.0) is pi
        vx = p[k, 0] - x1
        vy = p[k, 1] - y1
        beta = atan2(vx * v2y - vy * v2x, vx * v2x + vy * v2y)
        qf[n - 1 + k - 2] = math.pi if beta <= -math.pi else beta


@njit(cache=True, inline="always")
def shape_jacobian_1(p: np.ndarray, n: int, jf: np.ndarray) -> None:
    """Closed-form ``J_f = d q_f / d X`` (eq. 9) into ``jf`` (2n-3, 2n); ``X = [x_1, y_1, ..., y_n]``."""
    jf[:, :] = 0.0
    x1 = p[0, 0]
    y1 = p[0, 1]
    # d angle(v_2) / d v_2
    v2x = p[1, 0] - x1
    v2y = p[1, 1] - y1
    s2 = v2x * v2x + v2y * v2y + DELTA2
    g2x = -v2y / s2
    g2y = v2x / s2
    for k in range(1, n):
        vx = p[k, 0] - x1
        vy = p[k, 1] - y1
        r2 = vx * vx + vy * vy
        # rho_k row: unit vector (zero when the two robots coincide)
        r = math.sqrt(r2)
        if r > 0.0:
            ex = vx / r
            ey = vy / r
        else:
            ex = 0.0
            ey = 0.0
        row = k - 1
        jf[row, 0] = -ex
        jf[row, 1] = -ey
        jf[row, 2 * k] = ex
        jf[row, 2 * k + 1] = ey
        if k >= 2:
            # beta_k = angle(v_2) - angle(v_k)
            sk = r2 + DELTA2
            gkx = -vy / sk
            gky = vx / sk
            row = n - 1 + k - 2
            jf[row, 0] = -g2x + gkx
            jf[row, 1] = -g2y + gky
            jf[row, 2] = g2x
            jf[row, 3] = g2y
            jf[row, 2 * k] = -gkx
            jf[row, 2 * k + 1] = -gky


@njit(cache=True, inline="always")
def centroid_1(p: np.ndarray, n: int):
    """Centroid ``(x_c, y_c)`` of the first ``n`` points of ``p`` (R, 2) (eq. 6)."""
    cx = 0.0
    cy = 0.0
    for k in range(n):
        cx += p[k, 0]
        cy += p[k, 1]
    return cx / n, cy / n


@njit(cache=True, inline="always")
def posture_1(p: np.ndarray, n: int, qp: np.ndarray) -> None:
    """Posture variables ``q_p = [x_c, y_c, theta]`` (eq. 6) into ``qp`` (3,)."""
    cx, cy = centroid_1(p, n)
    qp[0] = cx
    qp[1] = cy
    qp[2] = atan2(p[0, 0] - cx, p[0, 1] - cy)


@njit(cache=True, inline="always")
def posture_jacobian_1(p: np.ndarray, n: int, jp: np.ndarray) -> None:
    """Closed-form ``J_p = d q_p / d X`` (eq. 14) into ``jp`` (3, 2n)."""
    cx, cy = centroid_1(p, n)
    dx = p[0, 0] - cx
    dy = p[0, 1] - cy
    s = dx * dx + dy * dy + DELTA2
    # d theta / d(dx, dy) = (dy, -dx) / (dx^2 + dy^2)
    tx = dy / s
    ty = -dx / s
    inv_n = 1.0 / n
    for k in range(n):
        jp[0, 2 * k] = inv_n
        jp[0, 2 * k + 1] = 0.0
        jp[1, 2 * k] = 0.0
        jp[1, 2 * k + 1] = inv_n
        # d(dx, dy)/d p_1 = (1 - 1/n) I, d(dx, dy)/d p_k = -(1/n) I
        c = (1.0 - inv_n) if k == 0 else -inv_n
        jp[2, 2 * k] = c * tx
        jp[2, 2 * k + 1] = c * ty


@njit(cache=True)
def damped_pinv_apply_1(
    j: np.ndarray, y: np.ndarray, lam: float, a: np.ndarray, z: np.ndarray, out: np.ndarray
) -> None:
    """``out = J^T (J J^T + lam^2 I)^-1 y`` for one ``J`` (m, n); ``a`` (m, m) and ``z`` (m,) are scratch.

    The m x m system is symmetric positive definite (positive semi-definite plus ``lam^2 I``) and is solved
    by a Cholesky factorisation in place (m <= 9 here, so a hand-written factorisation beats a LAPACK call):
    :func:`damped_factor_1` then :func:`damped_solve_apply_1`, which the controller calls apart so that the
    two factorisations of a step (``J_p`` and ``J_f``) come before the potentials. A zero row of ``J`` gives a
    zero column of ``J^+``, never an inf.
    """
    damped_factor_1(j, lam, a)
    damped_solve_apply_1(j, a, y, z, out)


@njit(cache=True, inline="always")
def damped_factor_1(j: np.ndarray, lam: float, a: np.ndarray) -> None:
    """Cholesky factor ``L`` of ``J J^T + lam^2 I`` into the lower triangle of ``a`` (m, m), with ``1 / L_rr``
    on the diagonal: the substitutions of :func:`damped_solve_apply_1` multiply by it instead of dividing (six
    dependent divisions fewer per 3 x 3 solve, on the controller's critical path). The factorisation itself
    divides by ``L_cc``, which it keeps in the last column of the unused upper triangle.

    Near singular configurations ``J`` can be rank-deficient with large entries (e.g. ``1 / |v|`` for a robot
    a few mm from robot 1); ``lam^2`` then falls below the rounding of ``J J^T`` and the factorisation would
    break down (NaN, or gains of 1e12). So the damping is floored at ``1e-14 max diag(J J^T)`` (a few tens of
    ulps) and every pivot at the damping (exact pivots of ``J J^T + lam^2 I`` are ``>= lam^2``). In regular
    configurations ``lam^2`` dominates and neither floor changes a bit.

    The shapes of ``J_p`` and ``J_f`` for N = 3 and 4 robots ((3, 6), (3, 8), (5, 8)) go to compiled copies
    whose sizes are compile-time constants (the lengths of the tuple types ``_T3`` .. ``_T8``): fully unrolled,
    twice as fast. Every copy does the same operations in the same order, so all give the general loop's
    bits (tested). The copies are numba functions of their own, compiled once: inlined by numba at each call
    site, the copies for all seven shapes of N = 3-6 made the package's first compilation 4x slower and 5x
    larger in memory. N = 5 and 6 keep the general loop: their unrolled copies, even as functions, made that
    compilation 30 s longer.
    """
    m, ncol = j.shape
    if m == 3 and ncol == 6:
        _factor_t(j, lam, a, _T3, _T6)
    elif m == 3 and ncol == 8:
        _factor_t(j, lam, a, _T3, _T8)
    elif m == 5 and ncol == 8:
        _factor_t(j, lam, a, _T5, _T8)
    else:
        _factor_sized(j, lam, a, m, ncol)


#: Tuples whose lengths (part of their numba types) are the sizes of the sized copies below.
_T3, _T5, _T6, _T8 = (0,) * 3, (0,) * 5, (0,) * 6, (0,) * 8


@njit(cache=True, _nrt=False, error_model="numpy")
def _factor_t(j: np.ndarray, lam: float, a: np.ndarray, mt: tuple, nt: tuple) -> None:
    """:func:`_factor_sized` with the sizes ``len(mt)`` x ``len(nt)`` known when compiling."""
    _factor_sized(j, lam, a, len(mt), len(nt))


@njit(cache=True, _nrt=False, error_model="numpy")
def _solve_t(j: np.ndarray, a: np.ndarray, y: np.ndarray, z: np.ndarray, out: np.ndarray, mt: tuple,
             nt: tuple) -> None:  # fmt: skip
    """:func:`_solve_sized` with the sizes ``len(mt)`` x ``len(nt)`` known when compiling."""
    _solve_sized(j, a, y, z, out, len(mt), len(nt))


@njit(cache=True, inline="always")
def _factor_sized(j: np.ndarray, lam: float, a: np.ndarray, m: int, ncol: int) -> None:
    """:func:`damped_factor_1` for ``j`` of shape ``(m, ncol)`` (constants where the caller passes literals)."""
    dmax = 0.0
    for r in range(m):
        for c in range(r + 1):
            acc = 0.0
            for k in range(ncol):
                acc += j[r, k] * j[c, k]
            a[r, c] = acc
        dmax = max(dmax, a[r, r])
    lam2 = max(lam * lam, 1e-14 * dmax, 1e-300)
    for r in range(m):
        a[r, r] += lam2
    # Cholesky A = L L^T into the lower triangle of a
    for r in range(m):
        for c in range(r + 1):
            acc = a[r, c]
            for k in range(c):
                acc -= a[r, k] * a[c, k]
            if r == c:
                if acc < lam2:
                    acc = lam2
                piv = math.sqrt(acc)
                a[r, r] = 1.0 / piv  # the solves multiply by the reciprocal of the pivot
                if r < m - 1:
                    a[r, m - 1] = piv  # the pivot itself, in the unused upper triangle, for the rows below
            else:
                a[r, c] = acc / a[c, m - 1]


@njit(cache=True, inline="always")
def damped_solve_apply_1(j: np.ndarray, a: np.ndarray, y: np.ndarray, z: np.ndarray, out: np.ndarray) -> None:
    """``out = J^T (L L^T)^-1 y`` with ``L`` from :func:`damped_factor_1` in ``a``; ``z`` (m,) is scratch.
    Dispatched on the shape of ``j`` as :func:`damped_factor_1`."""
    m, ncol = j.shape
    if m == 3 and ncol == 6:
        _solve_t(j, a, y, z, out, _T3, _T6)
    elif m == 3 and ncol == 8:
        _solve_t(j, a, y, z, out, _T3, _T8)
    elif m == 5 and ncol == 8:
        _solve_t(j, a, y, z, out, _T5, _T8)
    else:
        _solve_sized(j, a, y, z, out, m, ncol)


@njit(cache=True, inline="always")
def _solve_sized(j: np.ndarray, a: np.ndarray, y: np.ndarray, z: np.ndarray, out: np.ndarray, m: int,
                 ncol: int) -> None:  # fmt: skip
    """:func:`damped_solve_apply_1` for ``j`` of shape ``(m, ncol)``."""
    # forward then backward substitution: A z = y (a[r, r] holds 1 / L_rr)
    for r in range(m):
        acc = y[r]
        for k in range(r):
            acc -= a[r, k] * z[k]
        z[r] = acc * a[r, r]
    for r in range(m - 1, -1, -1):
        acc = z[r]
        for k in range(r + 1, m):
            acc -= a[k, r] * z[k]
        z[r] = acc * a[r, r]
    for k in range(ncol):
        acc = 0.0
        for r in range(m):
            acc += j[r, k] * z[r]
        out[k] = acc


# --------------------------------------------------------------------------------------------------------
# batched wrappers: (B, N, 2) in, (B, ...) out
# --------------------------------------------------------------------------------------------------------
@njit(cache=True, parallel=True)
def _shape_batch(pos: np.ndarray, qf: np.ndarray) -> None:
    n = pos.shape[1]
    for b in prange(pos.shape[0]):
        shape_1(pos[b], n, qf[b])


@njit(cache=True, parallel=True)
def _shape_jac_batch(pos: np.ndarray, jf: np.ndarray) -> None:
    n = pos.shape[1]
    for b in prange(pos.shape[0]):
        shape_jacobian_1(pos[b], n, jf[b])


@njit(cache=True, parallel=True)
def _posture_batch(pos: np.ndarray, qp: np.ndarray) -> None:
    n = pos.shape[1]
    for b in prange(pos.shape[0]):
        posture_1(pos[b], n, qp[b])


@njit(cache=True, parallel=True)
def _posture_jac_batch(pos: np.ndarray, jp: np.ndarray) -> None:
    n = pos.shape[1]
    for b in prange(pos.shape[0]):
        posture_jacobian_1(pos[b], n, jp[b])


@njit(cache=True, parallel=True)
def _pinv_batch(j: np.ndarray, lam: float, out: np.ndarray) -> None:
    bsz, m, ncol = j.shape
    for b in prange(bsz):
        a = np.empty((m, m))
        e = np.zeros(m)
        z = np.empty(m)
        col = np.empty(ncol)
        for r in range(m):
            e[:] = 0.0
            e[r] = 1.0
            damped_pinv_apply_1(j[b], e, lam, a, z, col)
            out[b, :, r] = col


def _check_positions(pos: np.ndarray) -> np.ndarray:
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 2 or pos.shape[1] < 3:
        raise ValueError(f"positions must have shape (B, N, 2) with N >= 3, got {pos.shape}")
    return pos


def shape_variables(pos: np.ndarray) -> np.ndarray:
    """Shape ``q_f`` of B formations. ``pos`` (B, N, 2) -> (B, 2N-3)."""
    pos = _check_positions(pos)
    out = np.empty((pos.shape[0], 2 * pos.shape[1] - 3))
    _shape_batch(pos, out)
    return out


def shape_jacobian(pos: np.ndarray) -> np.ndarray:
    """``J_f`` of B formations. ``pos`` (B, N, 2) -> (B, 2N-3, 2N)."""
    pos = _check_positions(pos)
    n = pos.shape[1]
    out = np.empty((pos.shape[0], 2 * n - 3, 2 * n))
    _shape_jac_batch(pos, out)
    return out


def posture_variables(pos: np.ndarray) -> np.ndarray:
    """Posture ``q_p = [x_c, y_c, theta]`` of B formations. ``pos`` (B, N, 2) -> (B, 3)."""
    pos = _check_positions(pos)
    out = np.empty((pos.shape[0], 3))
    _posture_batch(pos, out)
    return out


def posture_jacobian(pos: np.ndarray) -> np.ndarray:
    """``J_p`` of B formations. ``pos`` (B, N, 2) -> (B, 3, 2N)."""
    pos = _check_positions(pos)
    n = pos.shape[1]
    out = np.empty((pos.shape[0], 3, 2 * n))
    _posture_jac_batch(pos, out)
    return out


def damped_pinv(j: np.ndarray, lam: float = 1e-6) -> np.ndarray:
    """Damped right pseudo-inverse ``J^T (J J^T + lam^2 I)^-1``. ``j`` (B, m, n) -> (B, n, m)."""
    j = np.ascontiguousarray(j, dtype=np.float64)
    if j.ndim != 3:
        raise ValueError(f"J must have shape (B, m, n) got {j.shape}")
    out = np.empty((j.shape[0], j.shape[2], j.shape[1]))
    _pinv_batch(j, float(lam), out)
    return out


# --------------------------------------------------------------------------------------------------------
# the inverse map: where the robots stand for a given shape and posture (start poses, the rendered ghost)
# --------------------------------------------------------------------------------------------------------
@njit(cache=True)
def formation_slots_1(qfd: np.ndarray, n: int, cx: float, cy: float, theta: float, out: np.ndarray) -> None:
    """Positions ``out`` (n, 2) whose shape is ``qfd`` and whose posture is ``(cx, cy, theta)``.

    Robot 1 at the origin, ``v_2`` along +x, ``v_k`` at ``-beta_k`` from it; then the formation is turned
    counter-clockwise by ``theta_0 - theta`` (``theta = atan2(dx, dy)`` decreases as the formation turns
    counter-clockwise) and moved so that its centroid is ``(cx, cy)``.
    """
    out[0, 0] = 0.0
    out[0, 1] = 0.0
    out[1, 0] = qfd[0]
    out[1, 1] = 0.0
    for k in range(2, n):
        ang = -qfd[n - 1 + k - 2]
        out[k, 0] = qfd[k - 1] * math.cos(ang)
        out[k, 1] = qfd[k - 1] * math.sin(ang)
    mx = 0.0
    my = 0.0
    for k in range(n):
        mx += out[k, 0]
        my += out[k, 1]
    mx /= n
    my /= n
    th0 = math.atan2(-mx, -my)
    rot = th0 - theta
    c = math.cos(rot)
    s = math.sin(rot)
    for k in range(n):
        x = out[k, 0] - mx
        y = out[k, 1] - my
        out[k, 0] = cx + c * x - s * y
        out[k, 1] = cy + s * x + c * y


@njit(cache=True)
def _slots_batch(qfd, n, post, out):
    for b in range(qfd.shape[0]):
        formation_slots_1(qfd[b], n, post[b, 0], post[b, 1], post[b, 2], out[b])


def formation_slots(qfd: np.ndarray, posture: np.ndarray) -> np.ndarray:
    """Robot positions for shapes ``qfd`` (B, 2N-3) and postures ``[x_c, y_c, theta]`` (B, 3) -> (B, N, 2)."""
    qfd = np.ascontiguousarray(qfd, dtype=np.float64)
    posture = np.ascontiguousarray(posture, dtype=np.float64)
    n = (qfd.shape[1] + 3) // 2
    out = np.empty((qfd.shape[0], n, 2))
    _slots_batch(qfd, n, posture, out)
    return out
