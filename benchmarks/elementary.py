"""Per-call cost of the kernels' inlined elementary functions (``elementary.py``) against libm's.

    .venv/bin/python benchmarks/elementary.py

Each function runs in a compiled loop over a million arguments (best of 7 passes, ns per call): ``tanh`` on
|x| < 0.5 (the controller's errors; the rational branch) and on |x| < 3 (half the calls take the ``exp``
branch), a ``sin`` + ``cos`` pair on [-pi, pi] stored to an array, and ``atan2`` of normal deviates. The
libm rows are numba's ``math.tanh`` / ``math.sin`` / ``math.cos`` / ``math.atan2``. Prints a table.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from nullspace_formation.physics.elementary import atan2, sincos, tanh


@njit(cache=True)
def _tanh_inl(x):
    s = 0.0
    for i in range(x.shape[0]):
        s += tanh(x[i])
    return s


@njit(cache=True)
def _tanh_libm(x):
    s = 0.0
    for i in range(x.shape[0]):
        s += math.tanh(x[i])
    return s


@njit(cache=True)
def _sincos_inl(x, out):
    for i in range(x.shape[0]):
        s, c = sincos(x[i])
        out[i, 0] = s
        out[i, 1] = c


@njit(cache=True)
def _sincos_libm(x, out):
    for i in range(x.shape[0]):
        out[i, 0] = math.sin(x[i])
        out[i, 1] = math.cos(x[i])


@njit(cache=True)
def _atan2_inl(y, x):
    s = 0.0
    for i in range(x.shape[0]):
        s += atan2(y[i], x[i])
    return s


@njit(cache=True)
def _atan2_libm(y, x):
    s = 0.0
    for i in range(x.shape[0]):
        s += math.atan2(y[i], x[i])
    return s


def _ns_per_call(fn, *args, n: int) -> float:
    fn(*args)  # compile or load, warm up
    best = math.inf
    for _ in range(7):
        t0 = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e9


def main() -> None:
    n = 1_000_000
    rng = np.random.default_rng(0)
    small, wide, ang = rng.uniform(-0.5, 0.5, n), rng.uniform(-3, 3, n), rng.uniform(-math.pi, math.pi, n)
    y, x = rng.normal(size=(2, n))
    out = np.empty((n, 2))
    rows = [
        ("tanh, |x| < 0.5", _ns_per_call(_tanh_inl, small, n=n), _ns_per_call(_tanh_libm, small, n=n)),
        ("tanh, |x| < 3", _ns_per_call(_tanh_inl, wide, n=n), _ns_per_call(_tanh_libm, wide, n=n)),
        ("sin + cos pair", _ns_per_call(_sincos_inl, ang, out, n=n), _ns_per_call(_sincos_libm, ang, out, n=n)),
        ("atan2", _ns_per_call(_atan2_inl, y, x, n=n), _ns_per_call(_atan2_libm, y, x, n=n)),
    ]
    print("| function | inlined (ns / call) | libm (ns / call) |\n|---|---:|---:|")
    for name, a, b in rows:
        print(f"| {name} | {a:.1f} | {b:.1f} |")


if __name__ == "__main__":
    main()
