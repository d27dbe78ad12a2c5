"""Elementary functions inlined into the compiled kernels: ``tanh``, ``sincos`` and ``atan2``.

numba compiles ``math.tanh``, ``math.sin`` and ``math.cos`` to calls of the C library (glibc's libm), which
LLVM cannot inline or overlap with the arithmetic around them. A step of an environment of 3 robots takes 7
``tanh`` (the controller, eqs. 22-24), 4 ``sin`` / ``cos`` per robot (the exact ZOH step, eq. 4), 2 for the
reference and 2 ``atan2`` (the shape and posture angles, eqs. 5-6), a large share of its time as calls.
These are the Cephes library's double-precision algorithms (S. L. Moshier), written out so that they are
inlined: the same polynomial and rational approximations and range reductions.

Accuracy (``tests/test_elementary.py`` measures it against long-double references with hypothesis and on
dense grids): ``tanh`` and ``atan2`` within 2 ulp; ``sin`` / ``cos`` within 2 ulp plus ``5e-31 |x|`` on
``|x| <= 2**30`` (the reduction's error, which exceeds 2 ulp only within about 1e-6 of a zero of the result
at ``|x|`` near ``2**30``, nearer for smaller ``|x|``). Beyond ``2**30`` (``sincos``) or ``1e300``
(``atan2``), for ``atan2`` of two values both below 1e-300, and for inf and NaN, they call libm. Signed
zeros give what libm gives. Every environment, in any batch and on any thread, runs the same instructions,
so the single env and the vector env stay bit for bit equal; the numbers differ from libm's in the last
bits (the committed scorecards are computed with these functions).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# tanh (Cephes tanh.c): x + x^3 P(x^2) / Q(x^2) for |x| < 0.625, else 1 - 2 / (exp(2|x|) + 1)
_TP0 = -9.64399179425052238628e-1
_TP1 = -9.92877231001918586564e1
_TP2 = -1.61468768441708447952e3
_TQ0 = 1.12811678491632931402e2
_TQ1 = 2.23548839060100448583e3
_TQ2 = 4.84406305325125486048e3

# sin / cos (Cephes sin.c): reduction by pi/4 in three parts (Cody-Waite), then degree-13 / -14 polynomials
_FOPI = 1.27323954473516268615  # 4 / pi
_DP1 = 7.85398125648498535156e-1
_DP2 = 3.77489470793079817668e-8
_DP3 = 2.69515142907905952645e-15
_LOSSLESS = 1.073741824e9  # 2**30: beyond, the three-part reduction loses bits; libm takes over
_S0 = 1.58962301576546568060e-10
_S1 = -2.50507477628578072866e-8
_S2 = 2.75573136213857245213e-6
_S3 = -1.98412698295895385996e-4
_S4 = 8.33333333332211858878e-3
_S5 = -1.66666666666666307295e-1
_C0 = -1.13585365213876817300e-11
_C1 = 2.08757008419747316778e-9
_C2 = -2.75573141792967388112e-7
_C3 = 2.48015872888517045348e-5
_C4 = -1.38888888888730564116e-3
_C5 = 4.16666666666665929218e-2

# atan (Cephes atan.c): t + t^3 P(t^2) / Q(t^2) after reduction to |t| <= 0.66 by pi/4 and pi/2
_T3P8 = 2.41421356237309504880  # tan(3 pi / 8)
_MOREBITS = 6.123233995736765886130e-17  # pi/2 - fl(pi/2)
_AP0 = -8.750608600031904122785e-1
_AP1 = -1.615753718733365076637e1
_AP2 = -7.500855792314704667340e1
_AP3 = -1.228866684490136173410e2
_AP4 = -6.485021904942025371773e1
_AQ0 = 2.485846490142306297962e1
_AQ1 = 1.650270098316988542046e2
_AQ2 = 4.328810604912902668951e2
_AQ3 = 4.853903996359136964868e2
_AQ4 = 1.945506571482613964425e2
_HALF_PI = 0.5 * math.pi
_QUARTER_PI = 0.25 * math.pi


@njit(cache=True, inline="always")
def tanh(x: float) -> float:
    """``tanh(x)``, within 2 ulp (see the module docstring)."""
    ax = abs(x)
    if ax < 0.625:
        if ax == 0.0:
            return x  # keeps the sign of -0.0
        z = x * x
        return x + x * z * (((_TP0 * z + _TP1) * z + _TP2) / (((z + _TQ0) * z + _TQ1) * z + _TQ2))
    if ax > 22.0:  # 1 - tanh(22) = 1.6e-19 < 2**-54: tanh rounds to 1.0
        return 1.0 if x > 0.0 else -1.0
    t = 1.0 - 2.0 / (math.exp(2.0 * ax) + 1.0)  # NaN stays NaN here
    return -t if x < 0.0 else t


@njit(cache=True, inline="always")
def sincos(x: float):
    """``(sin x, cos x)`` with one shared range reduction, within 2 ulp for ``|x| <= 2**30`` (libm's
    beyond, and for inf and NaN). The octant's choice of polynomial and signs are selects, not branches
    (headings are in every octant)."""
    ax = abs(x)
    if not ax <= _LOSSLESS:  # large, inf or NaN
        return math.sin(x), math.cos(x)
    j = int(ax * _FOPI)  # the octant (truncation is floor here: ax >= 0)
    j += j & 1  # to an even octant: z in [-pi/4, pi/4]
    y = float(j)
    z = ((ax - y * _DP1) - y * _DP2) - y * _DP3
    zz = z * z
    sp = z + z * zz * (((((_S0 * zz + _S1) * zz + _S2) * zz + _S3) * zz + _S4) * zz + _S5)
    cp = 1.0 - 0.5 * zz + zz * zz * (((((_C0 * zz + _C1) * zz + _C2) * zz + _C3) * zz + _C4) * zz + _C5)
    swap = (j & 2) != 0  # octants 2 and 6: ax = +-pi/2 + z
    s = cp if swap else sp
    c = sp if swap else cp
    if (j & 4) != 0:  # octants 4 and 6: sin < 0
        s = -s
    if ((j + 2) & 4) != 0:  # octants 2 and 4: cos < 0
        c = -c
    return (-s if math.copysign(1.0, x) < 0.0 else s), c  # sin is odd (and sin(-0.0) = -0.0)


@njit(cache=True, inline="always")
def atan2(y: float, x: float) -> float:
    """``atan2(y, x)`` in ``[-pi, pi]``, within 2 ulp (libm's where ``|x|`` or ``|y|`` is beyond 1e300, where
    both are below 1e-300, and for inf and NaN). The angle of ``(|x|, |y|)`` in ``[0, pi/2]`` without forming
    ``y / x`` (no overflow), then the quadrant by symmetry."""
    ax = abs(x)
    ay = abs(y)
    if not (ax < 1e300 and ay < 1e300) or (ax < 1e-300 and ay < 1e-300):
        # huge, inf or NaN; or both tiny, where 0.66 * ax and tan(3 pi / 8) * ax round to whole subnormals and
        # the reduction below could pick the wrong branch (atan2(5e-324, 5e-324) was 1.6e-10 off)
        return math.atan2(y, x)
    if ay > _T3P8 * ax:  # within pi/8 of pi/2 (x = 0 included, y = 0 not)
        base, t, more = _HALF_PI, -ax / ay, _MOREBITS
    elif ay <= 0.66 * ax:  # within about pi/5.4 of 0 (both zero included)
        base, t, more = 0.0, (ay / ax if ax > 0.0 else 0.0), 0.0
    else:
        base, t, more = _QUARTER_PI, (ay - ax) / (ay + ax), 0.5 * _MOREBITS
    z = t * t
    r = t + t * z * (((((_AP0 * z + _AP1) * z + _AP2) * z + _AP3) * z + _AP4) /
                     (((((z + _AQ0) * z + _AQ1) * z + _AQ2) * z + _AQ3) * z + _AQ4))  # fmt: skip
    a = base + (r + more)
    if math.copysign(1.0, x) < 0.0:  # x < 0 or x = -0.0: the left half-plane
        a = math.pi - a
    return math.copysign(a, y)


@njit(cache=True)
def _cos_sin_flat(x, out):
    for i in range(x.shape[0]):
        s, c = sincos(x[i])
        out[i, 0] = c
        out[i, 1] = s


def cos_sin(angles: np.ndarray) -> np.ndarray:
    """``(cos, sin)`` of ``angles`` (any shape), shape ``angles.shape + (2,)``: the bits the kernels compute
    (:func:`sincos`), for Python code that must hand them the same values (an evaluation's ``cs``)."""
    x = np.ascontiguousarray(angles, dtype=np.float64)
    out = np.empty((x.size, 2))
    _cos_sin_flat(x.reshape(x.size), out)
    return out.reshape(x.shape + (2,))
