"""The fictitious potential, its gradient J_phi and its time derivative (paper eqs. 1, 16-20; DESIGN §3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from nullspace_formation.physics.potential import DEFAULT_EPS, DEFAULT_SOURCE, phi_pair, potential

R_V, L_O, P_O, R_O = DEFAULT_SOURCE


def np_phi_pair_raw(dx, dy, r_v=R_V, l_o=L_O, p_o=P_O, r_o=R_O, eps=DEFAULT_EPS):
    """DESIGN §3 before the max(0, .): r_v exp(-(dx^2/l_o + dy^2/p_o)) (1 + eps (dx + dy)) - r_o."""
    return r_v * np.exp(-(dx**2 / l_o + dy**2 / p_o)) * (1.0 + eps * (dx + dy)) - r_o


def np_phi(robots, src_pos, src_par, eps):
    """Per-robot potential (N,) from sources (S, 2) with rows [r_v, l_o, p_o, r_o]."""
    out = np.zeros(robots.shape[0])
    for i, (x, y) in enumerate(robots):
        for (sx, sy), (r_v, l_o, p_o, r_o) in zip(src_pos, src_par, strict=True):
            out[i] += max(0.0, np_phi_pair_raw(x - sx, y - sy, r_v, l_o, p_o, r_o, eps))
    return out


def random_case(rng, n, s, margin=1e-3):
    """Robots and sources with every pair clear of the phi = 0 kink by ``margin`` (the FD stencil is 1e-6)."""
    while True:
        src = rng.uniform(-2.0, 2.0, (s, 2))
        par = np.c_[rng.uniform(0.8, 1.5, s), rng.uniform(0.2, 0.6, s), rng.uniform(0.2, 0.6, s),
                    rng.uniform(0.05, 0.3, s)]  # fmt: skip
        rob = src[rng.integers(0, s, n)] + rng.uniform(-0.8, 0.8, (n, 2))
        raw = np.array([[np_phi_pair_raw(*(r - q), *pp) for q, pp in zip(src, par, strict=True)] for r in rob])
        if np.all(np.abs(raw) > margin) and np.count_nonzero(raw > 0) >= max(1, n // 2):
            return rob, src, par


# --------------------------------------------------------------------------------------------------------
# values
# --------------------------------------------------------------------------------------------------------
def test_values_at_obstacle_centre():
    """At the centre: phi = r_v - r_o = 0.9 and grad = r_v eps (1, 1): no saddle, no local minimum."""
    v, gx, gy = phi_pair(0.0, 0.0, R_V, L_O, P_O, R_O, DEFAULT_EPS)
    assert v == pytest.approx(0.9, abs=1e-15)
    assert gx == pytest.approx(0.1, abs=1e-15)
    assert gy == pytest.approx(0.1, abs=1e-15)


def test_region_of_influence_is_bounded_near_0_9_m():
    """DESIGN §3: the region reaches about 0.9 m; far away (and in the paper's bad world-tilt case) phi = 0."""
    for ang in np.linspace(0, 2 * math.pi, 16, endpoint=False):
        c, s = math.cos(ang), math.sin(ang)
        r = np.linspace(0.0, 1.5, 15001)
        raw = np_phi_pair_raw(r * c, r * s)
        r_edge = r[np.argmax(raw <= 0.0)]
        assert 0.80 < r_edge < 1.0
        assert phi_pair(1.01 * c, 1.01 * s, R_V, L_O, P_O, R_O, DEFAULT_EPS) == (0.0, 0.0, 0.0)
    # x + y > r_o / eps = 1 far from the obstacle: the localised tilt keeps phi = 0 (the paper's tilt would not)
    phi, grad, dphi = potential(np.array([[[50.0, 50.0]]]), np.zeros((1, 1, 2)))
    assert phi[0, 0] == 0.0 and np.all(grad == 0.0) and dphi[0, 0] == 0.0


def test_phi_pair_matches_formula():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1.2, 1.2, (400, 2))
    n_pos = 0
    for dx, dy in pts:
        v, gx, gy = phi_pair(dx, dy, 1.3, 0.3, 0.5, 0.2, 0.07)
        raw = np_phi_pair_raw(dx, dy, 1.3, 0.3, 0.5, 0.2, 0.07)
        assert v == pytest.approx(max(raw, 0.0), abs=1e-15)
        if raw <= 0:
            assert (gx, gy) == (0.0, 0.0)
        else:
            n_pos += 1
    assert 50 < n_pos < 350  # both sides of the region are exercised


@pytest.mark.parametrize("seed", range(8))
def test_potential_sums_sources_with_their_parameters_and_mask(seed):
    rng = np.random.default_rng(seed)
    rob, src, par = random_case(rng, 4, 3)
    full = potential(rob[None], src[None], None, par[None], None, eps=0.13)[0]
    np.testing.assert_allclose(full[0], np_phi(rob, src, par, 0.13), rtol=0, atol=1e-14)
    assert full.max() > 1e-3  # random_case puts at least two robots inside a region
    on = np.array([True, False, True])
    phi, grad, dphi = potential(rob[None], src[None], None, par[None], on[None], eps=0.13)
    np.testing.assert_allclose(phi[0], np_phi(rob, src[on], par[on], 0.13), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(dphi, 0.0)  # static sources
    contrib = np_phi(rob, src[1:2], par[1:2], 0.13)
    np.testing.assert_allclose(full[0] - phi[0], contrib, rtol=0, atol=1e-14)  # the masked source's share


def test_default_parameters_and_batch():
    rng = np.random.default_rng(4)
    rob = rng.uniform(-1, 1, (70, 3, 2))
    src = rng.uniform(-1, 1, (70, 2, 2))
    phi, grad, _ = potential(rob, src)
    par = np.tile(DEFAULT_SOURCE, (2, 1))
    for b in range(70):
        np.testing.assert_allclose(phi[b], np_phi(rob[b], src[b], par, DEFAULT_EPS), rtol=0, atol=1e-14)
        one = potential(rob[b : b + 1], src[b : b + 1])
        np.testing.assert_array_equal(one[0][0], phi[b])
        np.testing.assert_array_equal(one[1][0], grad[b])
    assert np.count_nonzero(phi) > 50


# --------------------------------------------------------------------------------------------------------
# J_phi and dphi/dt against finite differences
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n,s,seed", [(n, s, seed) for n in (3, 4, 6) for s in (1, 3) for seed in range(4)])
def test_gradient_matches_finite_differences(n, s, seed):
    """J_phi = [d phi/d x_1, d phi/d y_1, ...] (eq. 17) of phi = sum_i phi_i, by central differences."""
    rob, src, par = random_case(np.random.default_rng(10 * seed + n + 100 * s), n, s)
    _, grad, _ = potential(rob[None], src[None], None, par[None], None, eps=0.1)
    j_phi = grad.reshape(-1)
    h = 1e-6

    def total(r):
        return potential(r[None], src[None], None, par[None], None, eps=0.1)[0].sum()

    fd = np.empty(2 * n)
    for k in range(2 * n):
        rp = rob.copy().ravel()
        rm = rob.copy().ravel()
        rp[k] += h
        rm[k] -= h
        fd[k] = (total(rp.reshape(n, 2)) - total(rm.reshape(n, 2))) / (2 * h)
    np.testing.assert_allclose(j_phi, fd, rtol=0, atol=1e-8)
    assert np.abs(j_phi).max() > 1e-2


@pytest.mark.parametrize("seed", range(10))
def test_dphidt_matches_moving_the_sources(seed):
    """dphi_i/dt = sum_o -grad phi_io . v_o: move every source along its velocity, difference phi_i."""
    rng = np.random.default_rng(500 + seed)
    rob, src, par = random_case(rng, 4, 3)
    vel = rng.normal(size=(3, 2))
    _, _, dphi = potential(rob[None], src[None], vel[None], par[None], None, eps=0.1)
    h = 1e-6
    php = potential(rob[None], (src + h * vel)[None], vel[None], par[None], None, eps=0.1)[0]
    phm = potential(rob[None], (src - h * vel)[None], vel[None], par[None], None, eps=0.1)[0]
    np.testing.assert_allclose(dphi[0], (php - phm)[0] / (2 * h), rtol=0, atol=1e-8)
    assert np.abs(dphi).max() > 1e-2


# --------------------------------------------------------------------------------------------------------
# finite everywhere
# --------------------------------------------------------------------------------------------------------
big = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@given(st.lists(st.tuples(big, big), min_size=1, max_size=5), st.lists(st.tuples(big, big), min_size=1, max_size=4),
       st.booleans(), st.floats(-5, 5))  # fmt: skip
def test_finite_for_any_input(robots, sources, on_top, v):
    rob = np.array(robots, dtype=float)
    src = np.array(sources, dtype=float)
    if on_top:  # a robot exactly on a source centre
        rob[0] = src[0]
    vel = np.full_like(src, v)
    phi, grad, dphi = potential(rob[None], src[None], vel[None])
    assert np.all(np.isfinite(phi)) and np.all(np.isfinite(grad)) and np.all(np.isfinite(dphi))
    assert np.all(phi >= 0.0)
    if on_top:
        assert phi[0, 0] >= 0.9 - 1e-12


@pytest.mark.parametrize("par,eps", [((1.0, 0.35, 0.35, 0.1), 0.0), ((1.0, 0.35, 0.35, 0.1), 0.1),
                                     ((2.0, 0.5, 0.2, 0.3), 0.25)])  # fmt: skip
def test_influence_radius_is_where_the_potential_ends(par, eps):
    """The radius drawn around a source (the renderer's) is the potential's own region: positive just inside
    it along some direction, zero everywhere beyond it."""
    from nullspace_formation.physics.potential import influence_radius, phi_pair

    r = influence_radius(*par, eps)
    ang = np.linspace(0.0, 2.0 * np.pi, 1440, endpoint=False)
    inside = max(phi_pair(0.999 * r * math.cos(a), 0.999 * r * math.sin(a), *par, eps)[0] for a in ang)
    beyond = max(phi_pair(1.01 * r * math.cos(a), 1.01 * r * math.sin(a), *par, eps)[0] for a in ang)
    assert inside > 0.0 and beyond == 0.0
    if eps == 0.0 and par[1] == par[2]:  # the untilted region is a disc
        assert r == pytest.approx(math.sqrt(par[1] * math.log(par[0] / par[3])), rel=1e-12)
    assert influence_radius(0.1, 0.35, 0.35, 0.1, eps) == 0.0  # r_v <= r_o: positive nowhere near the source
