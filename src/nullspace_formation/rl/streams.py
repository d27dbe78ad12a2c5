"""Random streams of many environments in one array: numpy's PCG64, compiled.

A vector env draws each new episode of sub-environment ``i`` from that sub-environment's own generator (what
a single env seeded the same way draws from its ``np_random``). With thousands of sub-environments a few of
them start an episode at every step, and calling thousands of separate ``numpy.random.Generator`` objects,
each cold in the caches, costs more than the rest of the reset. :class:`Streams` keeps the generators' PCG64
states as rows of one ``(B, 4)`` uint64 array and draws from them in compiled code: the same numbers as
``Generator.random`` and ``Generator.integers(0, 2**62)`` on the generators it was made from
(``tests/test_streams.py`` compares them).

PCG64 (O'Neill's XSL-RR 128/64, as numpy implements it): a 128-bit LCG ``s <- s * M + inc (mod 2^128)``,
then the output ``rotr64(hi(s) ^ lo(s), s >> 122)``. Here 128-bit numbers are pairs of uint64 words.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..scenarios.family import N_UNIFORMS
from ..sim.core import check_indices

#: numpy's PCG_DEFAULT_MULTIPLIER_128, as (high, low) words.
_MUL_HI = np.uint64(2549297995355413924)
_MUL_LO = np.uint64(4865540595714422341)
_M32 = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
_MASK64 = (1 << 64) - 1


@njit(cache=True, inline="always")
def _mulhi64(a, b):
    """The high 64 bits of the 128-bit product of two uint64."""
    a_lo = a & _M32
    a_hi = a >> _S32
    b_lo = b & _M32
    b_hi = b >> _S32
    ll = a_lo * b_lo
    lh = a_lo * b_hi
    hl = a_hi * b_lo
    hh = a_hi * b_hi
    mid = (ll >> _S32) + (lh & _M32) + (hl & _M32)
    return hh + (lh >> _S32) + (hl >> _S32) + (mid >> _S32)


@njit(cache=True, inline="always")
def next_uint64(st, b):
    """Advance stream ``b`` of ``st`` (B, 4) ``[state_hi, state_lo, inc_hi, inc_lo]`` and return its next
    64-bit output (numpy's ``pcg64_next64``: step, then output of the new state)."""
    hi = st[b, 0]
    lo = st[b, 1]
    # s * M (mod 2^128)
    p_lo = lo * _MUL_LO
    p_hi = _mulhi64(lo, _MUL_LO) + lo * _MUL_HI + hi * _MUL_LO
    # + inc, with the carry of the low words
    n_lo = p_lo + st[b, 3]
    carry = np.uint64(1) if n_lo < p_lo else np.uint64(0)
    n_hi = p_hi + st[b, 2] + carry
    st[b, 0] = n_hi
    st[b, 1] = n_lo
    x = n_hi ^ n_lo
    rot = n_hi >> np.uint64(58)
    return (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))


@njit(cache=True, _nrt=False)
def _draw_episodes(st, idx, u, seeds):
    """For each ``idx[q]``: ``u[q]`` = ``random(u.shape[1])`` (``(next >> 11) * 2^-53``), then ``seeds[q]`` =
    ``integers(0, 2**62)`` (``next >> 2``: Lemire's bounded integers never reject for a power-of-two range)."""
    for q in range(idx.shape[0]):
        b = idx[q]
        for j in range(u.shape[1]):
            u[q, j] = np.float64(next_uint64(st, b) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
        seeds[q] = np.int64(next_uint64(st, b) >> np.uint64(2))


class Streams:
    """The PCG64 streams of ``generators`` (a list of ``numpy.random.Generator`` on fresh ``PCG64`` bit
    generators, e.g. from ``gymnasium.utils.seeding.np_random``), continued in one (B, 4) uint64 array.

    The generators themselves are not advanced: the streams continue from their current states.
    """

    def __init__(self, generators: list[np.random.Generator]) -> None:
        self.state = np.empty((len(generators), 4), dtype=np.uint64)
        for b, g in enumerate(generators):
            self.set(b, g)

    def set(self, b: int, generator: np.random.Generator) -> None:
        """Stream ``b`` continues from the current state of ``generator`` (which is not advanced)."""
        s = generator.bit_generator.state
        if s["bit_generator"] != "PCG64":
            raise TypeError(f"Streams needs PCG64 generators, got {s['bit_generator']}")
        if s["has_uint32"]:
            raise ValueError("Streams needs generators without a buffered 32-bit draw")
        state, inc = s["state"]["state"], s["state"]["inc"]
        self.state[b] = (state >> 64, state & _MASK64, inc >> 64, inc & _MASK64)

    def __len__(self) -> int:
        return self.state.shape[0]

    def get_state(self, idx: np.ndarray | None = None) -> np.ndarray:
        """A copy of the PCG64 states of streams ``idx`` (default all): (len(idx), 4) uint64."""
        if idx is None:
            return self.state.copy()
        return self.state[check_indices(idx, self.state.shape[0], "stream indices", IndexError)]

    def set_state(self, state: np.ndarray, idx: np.ndarray | None = None) -> None:
        """Streams ``idx`` (default all) continue from ``state`` (len(idx), 4) uint64, as :meth:`get_state`
        returned it."""
        rows = np.arange(self.state.shape[0]) if idx is None else check_indices(idx, self.state.shape[0],
                                                                                 "stream indices", IndexError)
        state = np.asarray(state)
        if state.shape != (rows.size, 4) or state.dtype != np.uint64:
            raise ValueError(f"stream states must be ({rows.size}, 4) uint64, got {state.dtype} {state.shape}")
        self.state[rows] = state

    def episode_draws(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(u, seeds)`` of streams ``idx``, as :func:`~nullspace_formation.rl.task.episode_draws` on their
        generators: ``u`` (len(idx), N_UNIFORMS) uniforms in [0, 1), ``seeds`` (len(idx),) int64."""
        idx = check_indices(idx, self.state.shape[0], "stream indices", IndexError)
        u = np.empty((idx.shape[0], N_UNIFORMS))
        seeds = np.empty(idx.shape[0], dtype=np.int64)
        _draw_episodes(self.state, idx, u, seeds)
        return u, seeds

    def generator(self, b: int) -> np.random.Generator:
        """A ``numpy.random.Generator`` at the current state of stream ``b`` (a copy: drawing from it does not
        advance the stream)."""
        bg = np.random.PCG64()
        hi, lo, ihi, ilo = (int(x) for x in self.state[b])
        bg.state = {"bit_generator": "PCG64", "state": {"state": (hi << 64) | lo, "inc": (ihi << 64) | ilo},
                    "has_uint32": 0, "uinteger": 0}  # fmt: skip
        return np.random.Generator(bg)
