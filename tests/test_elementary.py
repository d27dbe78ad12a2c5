"""The kernels' inlined ``tanh``, ``sincos`` and ``atan2`` against extended-precision references, in ulp of the double."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numba import njit

from nullspace_formation.physics.elementary import atan2, sincos, tanh
from nullspace_formation.physics.trajectory import seg_length

pytestmark = pytest.mark.skipif(np.finfo(np.longdouble).nmant < 63, reason="needs an extended long double")


@njit(cache=True)
def _tanh_all(x, out):
    for i in range(x.shape[0]):
        out[i] = tanh(x[i])


@njit(cache=True)
def _sincos_all(x, s, c):
    for i in range(x.shape[0]):
        s[i], c[i] = sincos(x[i])


@njit(cache=True)
def _atan2_all(y, x, out):
    for i in range(x.shape[0]):
        out[i] = atan2(y[i], x[i])


def _atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    out = np.empty_like(x)
    _atan2_all(y, x, out)
    return out


def _ulps(got: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """|got - ref| in units of the double spacing at ref (ref in long double); for |ref| below 2**-1022 the
    spacing of the smallest normal double."""
    r64 = ref.astype(np.float64)
    spacing = np.spacing(np.maximum(np.abs(r64), np.finfo(np.float64).tiny)).astype(np.longdouble)
    return np.abs(got.astype(np.longdouble) - ref) / spacing


def _tanh(x: np.ndarray) -> np.ndarray:
    out = np.empty_like(x)
    _tanh_all(x, out)
    return out


def _sc(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s, c = np.empty_like(x), np.empty_like(x)
    _sincos_all(x, s, c)
    return s, c


@pytest.mark.parametrize("half_width", [1e-12, 1e-3, 0.7, 3.0, 30.0])
def test_tanh_within_2_ulp_on_grids(half_width):
    x = np.random.default_rng(0).uniform(-half_width, half_width, 200_000)
    x = np.concatenate([x, [0.625, -0.625, np.nextafter(0.625, 0), 22.0, np.nextafter(22.0, 23)]])
    err = _ulps(_tanh(x), np.tanh(x.astype(np.longdouble)))
    assert err.max() <= 2.0, (x[np.argmax(err)], err.max())
    assert np.mean(err <= 0.5) > 0.6  # most are correctly rounded


def _sincos_error_ok(x: np.ndarray, got: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The documented bound: 2 ulp of the result plus 5e-31 |x| (the three-part reduction's error, which
    exceeds 2 ulp only within about 1e-6 of a zero of the result at |x| near 2**30: 2.8e-22 absolute there)."""
    bound = 2 * np.spacing(np.maximum(np.abs(ref.astype(np.float64)), np.finfo(np.float64).tiny)).astype(
        np.longdouble
    ) + np.longdouble(5e-31) * np.abs(x.astype(np.longdouble))
    return np.abs(got.astype(np.longdouble) - ref) <= bound


@pytest.mark.parametrize("half_width", [1e-9, math.pi, 50.0, 1e5, 2.0**30])
def test_sincos_within_bound_on_grids(half_width):
    rng = np.random.default_rng(1)
    x = rng.uniform(-half_width, half_width, 200_000)
    # and the doubles nearest to multiples of pi/2 and their neighbours, where sin or cos passes through zero
    k = np.unique(np.concatenate([np.arange(-64, 65), rng.integers(-(2**30), 2**30, 4000)]))
    near = k * (np.pi / 2)
    near = near[np.abs(near) <= half_width]
    x = np.concatenate([x, near, np.nextafter(near, -np.inf), np.nextafter(near, np.inf)])
    s, c = _sc(x)
    xl = x.astype(np.longdouble)
    if half_width <= 1e-9:  # sin x = x and cos x = 1 after rounding, as the polynomials give them
        assert np.array_equal(s, x) and np.all(c == 1.0)
    for got, ref in ((s, np.sin(xl)), (c, np.cos(xl))):
        ok = _sincos_error_ok(x, got, ref)
        assert ok.all(), x[~ok][:5]


@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-40.0, max_value=40.0))
def test_tanh_property(x):
    got = _tanh(np.array([x]))[0]
    assert _ulps(np.array([got]), np.tanh(np.array([x], dtype=np.longdouble)))[0] <= 2.0
    assert -1.0 <= got <= 1.0 and math.copysign(1.0, got) == math.copysign(1.0, x)
    assert _tanh(np.array([-x]))[0] == -got  # odd


@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-(2.0**30), max_value=2.0**30))
def test_sincos_property(x):
    s, c = _sc(np.array([x, -x]))
    xs = np.array([x])
    xl = xs.astype(np.longdouble)
    assert _sincos_error_ok(xs, s[:1], np.sin(xl))[0] and _sincos_error_ok(xs, c[:1], np.cos(xl))[0]
    assert s[1] == -s[0] and c[1] == c[0]  # odd and even
    assert s[0] * s[0] + c[0] * c[0] == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("scale", [1e-320, 1e-300, 1e-3, 1.0, 1e5, 1e299])
def test_atan2_within_2_ulp(scale):
    rng = np.random.default_rng(2)
    y, x = rng.normal(size=(2, 200_000)) * scale
    # the reduction's boundaries (|y| / |x| = 0.66 and tan(3 pi / 8)), the axes and the diagonals
    r = np.array(
        [0.66, np.nextafter(0.66, 1), 2.41421356237309504880, np.nextafter(2.414213562373095, 0), 1.0]
    )
    y = np.concatenate([y, r * scale, -r * scale, [0.0, scale, -scale]])
    x = np.concatenate([x, [scale] * 5, [-scale] * 5, [scale, 0.0, -0.0]])
    got = _atan2(y, x)
    err = _ulps(got, np.arctan2(y.astype(np.longdouble), x.astype(np.longdouble)))
    assert err.max() <= 2.0, (y[np.argmax(err)], x[np.argmax(err)], err.max())
    assert np.all(np.abs(got) <= math.pi)


@given(st.floats(allow_nan=False, allow_infinity=False), st.floats(allow_nan=False, allow_infinity=False))
def test_atan2_property(y, x):
    got = _atan2(np.array([y]), np.array([x]))[0]
    want = np.arctan2(np.longdouble(y), np.longdouble(x))
    assert _ulps(np.array([got]), np.array([want]))[0] <= 2.0
    assert _atan2(np.array([-y]), np.array([x]))[0] == -got  # odd in y


def test_atan2_special_values_as_libm():
    z, inf = 0.0, math.inf
    # (y, x); the last five are both below 1e-300, where atan2 hands over to libm
    pairs = [(z, z), (-z, z), (z, -z), (-z, -z), (1.0, z), (-1.0, -z), (z, -1.0), (1.0, inf), (inf, 1.0), (inf, inf),
             (-inf, -inf), (1.0, -inf), (1.0, math.nan), (inf, -1.0), (math.nan, 1.0), (1.0, 1e308), (1e308, 1e308),
             (1e-320, 1e-320), (5e-324, 5e-324), (5e-324, -5e-324), (1.5e-323, 2e-323), (1e-301, 1.2e-301),
             (9e-301, -9.5e-301)]  # fmt: skip
    ys, xs = np.array(pairs).T.copy()
    got, want = _atan2(ys, xs), np.arctan2(ys, xs)
    assert np.array_equal(got, want, equal_nan=True)
    ok = ~np.isnan(want)
    assert np.array_equal(np.signbit(got[ok]), np.signbit(want[ok]))


def test_special_values_as_libm():
    x = np.array([0.0, -0.0, 5e-324, -5e-324, np.inf, -np.inf, np.nan, 2.0**31, -1e300])
    with np.errstate(invalid="ignore"):
        want_t, want_s, want_c = np.tanh(x), np.sin(x), np.cos(x)
    s, c = _sc(x)
    for got, want in ((_tanh(x), want_t), (s, want_s), (c, want_c)):
        assert np.array_equal(got, want, equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(want))  # -0.0 stays -0.0


@njit(cache=True)
def _seg_all(dx, dy, out):
    for i in range(dx.shape[0]):
        out[i] = seg_length(dx[i], dy[i])


def test_seg_length_is_hypot_within_1_25_ulp_and_at_the_edges():
    rng = np.random.default_rng(3)
    dx, dy = rng.normal(size=(2, 100_000)) * 10.0 ** rng.uniform(-150, 150, size=(2, 100_000))
    edges = np.array([[0.0, 0.0], [3.0, 4.0], [-3.0, -4.0], [1e200, 1e200], [1e-200, 1e-200], [1e308, -1e308],
                      [5e-324, 0.0], [np.inf, 1.0], [1.0, -np.inf]])  # fmt: skip
    dx, dy = np.concatenate([dx, edges[:, 0]]), np.concatenate([dy, edges[:, 1]])
    out = np.empty_like(dx)
    _seg_all(dx, dy, out)
    ref = np.hypot(dx.astype(np.longdouble), dy.astype(np.longdouble))
    finite = np.isfinite(ref)
    assert _ulps(out[finite], ref[finite]).max() <= 1.25  # two roundings in the square, one in sqrt
    assert np.array_equal(out[-9:], np.hypot(edges[:, 0], edges[:, 1]))  # where libm takes over, and 3-4-5
