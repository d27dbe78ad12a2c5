"""The compiled PCG64 streams of the vector envs against numpy's generators (bit for bit)."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils import seeding
from hypothesis import given, settings
from hypothesis import strategies as st

from nullspace_formation.rl.streams import Streams
from nullspace_formation.rl.task import episode_draws
from nullspace_formation.scenarios.family import N_UNIFORMS


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), picks=st.lists(st.lists(st.integers(0, 11), max_size=12), max_size=8))
def test_streams_draw_what_the_generators_draw(seed, picks):
    gens = [seeding.np_random(seed + i)[0] for i in range(12)]
    ref = [seeding.np_random(seed + i)[0] for i in range(12)]
    streams = Streams(gens)
    for pick in picks:
        idx = np.unique(np.array(pick, dtype=np.int64))
        u, seeds = streams.episode_draws(idx)
        assert u.shape == (idx.size, N_UNIFORMS) and seeds.dtype == np.int64
        want_u, want_seeds = episode_draws([ref[b] for b in idx])  # Generator.random, then .integers
        assert np.array_equal(u, want_u) and np.array_equal(seeds, want_seeds)
    # the generators it was made from were not advanced; a generator at a stream's state continues it
    assert np.array_equal(gens[3].random(4), seeding.np_random(seed + 3)[0].random(4))
    assert np.array_equal(streams.generator(5).random(7), ref[5].random(7))


def test_streams_set_and_bad_generators():
    streams = Streams([seeding.np_random(i)[0] for i in range(3)])
    streams.set(1, seeding.np_random(99)[0])
    u, seeds = streams.episode_draws(np.array([1]))
    g = seeding.np_random(99)[0]
    assert np.array_equal(u[0], g.random(N_UNIFORMS)) and seeds[0] == g.integers(0, 2**62)
    with pytest.raises(TypeError, match="PCG64"):
        Streams([np.random.Generator(np.random.MT19937(0))])
    g = np.random.default_rng(0)
    g.integers(0, 10, dtype=np.uint32)  # leaves half of a 64-bit draw buffered
    with pytest.raises(ValueError, match="buffered"):
        Streams([g])
    with pytest.raises(IndexError, match=r"\[0, 3\)"):
        streams.episode_draws(np.array([3]))
    with pytest.raises(IndexError):
        streams.episode_draws(np.array([-1]))
