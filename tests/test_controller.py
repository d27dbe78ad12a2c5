"""The null-space controller (paper eqs. 21-24, 27) and the free robots' avoidance (DESIGN §4).

Every expected value here is computed in plain numpy from DESIGN's formulas (closed-form J_f written
again, the potential written again, undamped ``np.linalg.pinv``), and compared with what
``core.evaluate`` returns as ``u_base``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from nullspace_formation.scenarios import batching
from nullspace_formation.scenarios.scenario import (
    Controller,
    Formation,
    FreeRobot,
    Obstacle,
    Scenario,
    default_shape,
)
from nullspace_formation.sim import core

TOL = 1e-9


# --------------------------------------------------------------------------------------------------------
# an independent numpy reading of DESIGN §2-§4
# --------------------------------------------------------------------------------------------------------
def np_shape(p):
    v = p[1:] - p[0]
    ang = np.arctan2(v[:, 1], v[:, 0])
    return np.concatenate([np.hypot(v[:, 0], v[:, 1]), np.angle(np.exp(1j * (ang[0] - ang[1:])))])


def np_jf(p):
    n = p.shape[0]
    v = p[1:] - p[0]
    r2 = (v**2).sum(1)
    e = v / np.sqrt(r2)[:, None]
    g = np.c_[-v[:, 1], v[:, 0]] / r2[:, None]  # d angle(v_k) / d v_k
    jf = np.zeros((2 * n - 3, 2 * n))
    for k in range(1, n):
        jf[k - 1, 0:2] = -e[k - 1]
        jf[k - 1, 2 * k : 2 * k + 2] = e[k - 1]
    for k in range(2, n):
        row = n - 1 + k - 2  # beta_k = angle(v_2) - angle(v_k)
        jf[row, 2:4] += g[0]
        jf[row, 0:2] -= g[0]
        jf[row, 2 * k : 2 * k + 2] -= g[k - 1]
        jf[row, 0:2] += g[k - 1]
    return jf


def np_posture(p):
    c = p.mean(0)
    d = p[0] - c
    return np.array([c[0], c[1], math.atan2(d[0], d[1])])


def np_jp(p):
    n = p.shape[0]
    d = p[0] - p.mean(0)
    t = np.array([d[1], -d[0]]) / (d @ d)
    jp = np.zeros((3, 2 * n))
    jp[0, 0::2] = 1.0 / n
    jp[1, 1::2] = 1.0 / n
    for k in range(n):
        jp[2, 2 * k : 2 * k + 2] = ((1.0 - 1.0 / n) if k == 0 else -1.0 / n) * t
    return jp


def np_potential(x, y, sources, eps):
    """(phi, grad, dphi/dt) at (x, y); sources = [(pos, vel, (r_v, l_o, p_o, r_o))]."""
    phi, grad, dphi = 0.0, np.zeros(2), 0.0
    for (sx, sy), vel, (r_v, l_o, p_o, r_o) in sources:
        dx, dy = x - sx, y - sy
        gau = r_v * math.exp(-(dx * dx / l_o + dy * dy / p_o))
        tilt = 1.0 + eps * (dx + dy)
        val = gau * tilt - r_o
        if val > 0:
            g = gau * np.array([-2 * dx / l_o * tilt + eps, -2 * dy / p_o * tilt + eps])
            phi += val
            grad += g
            dphi -= g @ np.asarray(vel)
    return phi, grad, dphi


def jr(psi, a):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -a * s], [s, a * c]])


def blockdiag_jr(psis, a):
    n = len(psis)
    out = np.zeros((2 * n, 2 * n))
    for i, p in enumerate(psis):
        out[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = jr(p, a)
    return out


def sinusoid_ref(t, x0=-1.0, y0=0.0, speed=0.3, amp=1.0, om=math.pi / 4, ph=0.0):
    x = x0 + speed * t
    return np.array([x, y0 + amp * math.sin(om * x + ph)]), np.array([speed, amp * om * math.cos(om * x + ph) * speed])


def obstacle_at(o: Obstacle, t):
    assert o.motion in ("static", "linear")
    v = np.asarray(o.velocity) if o.motion == "linear" else np.zeros(2)
    return np.asarray(o.position) + v * t, v


def formation_terms(s: Scenario, pos, psi, u_free, t):
    """dq_fc, dq_obc, their ingredients and J_f, from numpy alone (DESIGN §4; dq_fd = 0, phi_d = 0)."""
    n, a, c = s.n, s.robot.a, s.controller
    p = pos[:n]
    qfd = np.array(s.formation.rho + tuple(math.radians(b) for b in s.formation.beta_deg))
    err = qfd - np_shape(p)
    err[n - 1 :] = np.angle(np.exp(1j * err[n - 1 :]))
    dq_fc = c.k_f * np.tanh(err)
    pot = s.potential
    sources = [(*obstacle_at(o, t), (o.r_v, o.l_o, o.p_o, o.r_o)) for o in s.obstacles]
    for j in range(len(s.free_robots)):  # the free robots, moving with this step's commands
        i = n + j
        sources.append((pos[i], jr(psi[i], a) @ u_free[j], (pot.r_v, pot.l_o, pot.p_o, pot.r_o)))
    phis, j_phi, dphis = [], [], []
    for i in range(n):
        ph, g, dph = np_potential(pos[i, 0], pos[i, 1], sources, pot.eps)
        phis.append(ph)
        j_phi.extend(g)
        dphis.append(dph)
    j_phi = np.array(j_phi)
    phi, dphi = sum(phis), sum(dphis)
    gain = c.k_phi * math.tanh(0.0 - phi) - (dphi if c.use_dphidt else 0.0)
    j_phi_pinv = j_phi / (j_phi @ j_phi + c.lambda_phi**2)
    jf = np_jf(p)
    dq_obc = jf @ j_phi_pinv * gain if phi > 0 else np.zeros(2 * n - 3)
    return dict(dq_fc=dq_fc, dq_obc=dq_obc, jf=jf, phi=phi, dphi=dphi, phis=np.array(phis), err=err)


def make_scenario(positions, headings, obstacles=(), free=(), **ctrl):
    n = len(positions)
    rho, beta = default_shape(n)
    return Scenario(
        formation=Formation(tuple(map(tuple, positions)), tuple(headings), rho, beta, 0.0),
        obstacles=tuple(obstacles), free_robots=tuple(free), controller=Controller(**ctrl), dt=0.1,
    )  # fmt: skip


def near_obstacle_case(rng, n, moving=True, n_free=0):
    """A formation of n robots with obstacles within their regions of influence (phi > 0)."""
    p1 = rng.uniform(-1.0, 1.0, 2)
    ang = np.radians(-90 + np.linspace(0, 60 + 20 * (n - 3), n - 1)) + rng.uniform(-0.3, 0.3)
    rho = rng.uniform(0.9, 1.5, n - 1)
    pos = np.vstack([p1, p1 + rho[:, None] * np.c_[np.cos(ang), np.sin(ang)]])
    t = 0.7
    obstacles = []
    for i in rng.choice(n, size=min(2, n), replace=False):
        v = tuple(rng.uniform(-0.6, 0.6, 2)) if moving else (0.0, 0.0)
        here = pos[i] + rng.uniform(-0.5, 0.5, 2)  # where it is at t
        start = tuple(here - np.asarray(v) * t)
        obstacles.append(Obstacle(position=start, motion="linear" if moving else "static", velocity=v))
    obstacles.append(Obstacle(position=(30.0, 30.0)))  # far away: phi_io = 0
    free = [FreeRobot(position=tuple(pos[rng.integers(n)] + rng.uniform(-0.6, 0.6, 2)),
                      heading_deg=float(rng.uniform(-180, 180)), speed=float(rng.uniform(0, 0.6)))
            for _ in range(n_free)]  # fmt: skip
    headings = rng.uniform(-180, 180, n)
    return pos, headings, obstacles, free, t


def evaluate_at(s: Scenario, pos, t, vel=None):
    batch, state = batching.batch_from_scenarios([s])
    k = int(round(t / s.dt))
    state.k[:] = k
    state.pos[0, : len(pos)] = pos
    if vel is not None:
        state.vel[0] = vel
    return batch, state, core.evaluate(state, batch)


# --------------------------------------------------------------------------------------------------------
# eq. 27: the primary task is untouched by the secondary
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n,seed", [(n, seed) for n in (3, 4, 5, 6) for seed in range(5)])
def test_eq27_shape_rate_is_dq_fc_plus_dq_obc_with_obstacles(n, seed):
    """Perfect tracking: J_f J_r U_c = dq_fc + dq_obc to 1e-9, obstacles active (phi > 0) and moving."""
    rng = np.random.default_rng(seed + 10 * n)
    pos, hd, obs, _, t = near_obstacle_case(rng, n)
    s = make_scenario(pos, hd, obs)
    batch, state, ev = evaluate_at(s, pos, t)
    ref = formation_terms(s, state.pos[0], state.psi[0], [], t)
    assert ref["phi"] > 0.05 and abs(ref["dphi"]) > 1e-3  # obstacles active and moving
    assert np.abs(ref["dq_obc"]).max() > 0.05  # the obstacle term is not negligible
    np.testing.assert_allclose(ev.phi[0, :n], ref["phis"], rtol=0, atol=1e-13)
    np.testing.assert_allclose(ev.dphidt[0, :n].sum(), ref["dphi"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ev.qf_err[0], ref["err"], rtol=0, atol=1e-14)
    dx = blockdiag_jr(state.psi[0, :n], s.robot.a) @ ev.u_base[0, :n].ravel()
    np.testing.assert_allclose(ref["jf"] @ dx, ref["dq_fc"] + ref["dq_obc"], rtol=0, atol=TOL)


@pytest.mark.parametrize("seed", range(6))
def test_eq27_with_free_robots_as_obstacles(seed):
    """Free robots are obstacles of the formation, moving with the velocity of this step's commands."""
    rng = np.random.default_rng(77 + seed)
    pos, hd, obs, free, t = near_obstacle_case(rng, 3, moving=False, n_free=2)
    s = make_scenario(pos, hd, obs[-1:], free)  # only the far obstacle: the free robots do the work
    batch, state, ev = evaluate_at(s, pos, t)
    ref = formation_terms(s, state.pos[0], state.psi[0], ev.u_base[0, 3:], t)
    assert ref["phi"] > 0.01
    dx = blockdiag_jr(state.psi[0, :3], s.robot.a) @ ev.u_base[0, :3].ravel()
    np.testing.assert_allclose(ref["jf"] @ dx, ref["dq_fc"] + ref["dq_obc"], rtol=0, atol=TOL)


@pytest.mark.parametrize("seed", range(4))
def test_dphidt_switch(seed):
    """USE_DPHIDT off (the Fig. 12 ablation): dq_obc = J_f J_phi^+ K_phi tanh(-phi), no dphi/dt term."""
    rng = np.random.default_rng(300 + seed)
    pos, hd, obs, _, t = near_obstacle_case(rng, 3)
    on = make_scenario(pos, hd, obs)
    off = make_scenario(pos, hd, obs, use_dphidt=False)
    _, state, ev_on = evaluate_at(on, pos, t)
    _, _, ev_off = evaluate_at(off, pos, t)
    ref = formation_terms(off, state.pos[0], state.psi[0], [], t)
    assert abs(ref["dphi"]) > 1e-3
    dx = blockdiag_jr(state.psi[0, :3], 0.2) @ ev_off.u_base[0, :3].ravel()
    np.testing.assert_allclose(ref["jf"] @ dx, ref["dq_fc"] + ref["dq_obc"], rtol=0, atol=TOL)
    assert np.abs(ev_on.u_base - ev_off.u_base).max() > 1e-3


@pytest.mark.parametrize("n,seed", [(n, seed) for n in (3, 4, 6) for seed in range(3)])
def test_eq21_full_command_against_numpy(n, seed):
    """U_c = J_r^-1 (J_f^+ (dq_fc + dq_obc) + (I - J_f^+ J_f) J_p^+ (dq_pd + K_p tanh q~_p)), undamped
    numpy pseudo-inverses; the core's damping (1e-6) changes U_c by less than 1e-9."""
    rng = np.random.default_rng(900 + seed + 10 * n)
    pos, hd, obs, _, t = near_obstacle_case(rng, n)
    s = make_scenario(pos, hd, obs)
    _, state, ev = evaluate_at(s, pos, t)
    ref = formation_terms(s, state.pos[0], state.psi[0], [], t)
    p = state.pos[0, :n]
    r, dr = sinusoid_ref(t)
    qpd = np.array([r[0], r[1], 0.0])
    err_p = qpd - np_posture(p)
    err_p[2] = math.remainder(err_p[2], 2 * math.pi)
    jf, jp = ref["jf"], np_jp(p)
    jfp, jpp = np.linalg.pinv(jf), np.linalg.pinv(jp)
    dx_pc = jpp @ (np.array([dr[0], dr[1], 0.0]) + s.controller.k_p * np.tanh(err_p))
    dx = jfp @ (ref["dq_fc"] + ref["dq_obc"]) + (np.eye(2 * n) - jfp @ jf) @ dx_pc
    u = np.linalg.solve(blockdiag_jr(state.psi[0, :n], s.robot.a), dx)
    np.testing.assert_allclose(ev.u_base[0, :n].ravel(), u, rtol=0, atol=TOL)
    np.testing.assert_allclose(ev.qp_err[0], err_p, rtol=0, atol=1e-13)


@pytest.mark.parametrize("seed", range(5))
def test_centroid_tracks_exactly_even_with_obstacles(seed):
    """The centroid rows of J_p lie in N(J_f) (translations), so under perfect tracking
    d c / dt = dc_d/dt + K_p tanh(c~) holds exactly even while the formation deforms around obstacles."""
    rng = np.random.default_rng(40 + seed)
    pos, hd, obs, _, t = near_obstacle_case(rng, 4)
    s = make_scenario(pos, hd, obs)
    _, state, ev = evaluate_at(s, pos, t)
    dx = blockdiag_jr(state.psi[0, :4], 0.2) @ ev.u_base[0, :4].ravel()
    r, dr = sinusoid_ref(t)
    c = state.pos[0, :4].mean(0)
    np.testing.assert_allclose(np_jp(state.pos[0, :4])[:2] @ dx, dr + 0.5 * np.tanh(r - c), rtol=0, atol=TOL)
    assert ev.phi[0, :4].sum() > 0.05


def test_obstacle_term_exactly_zero_when_phi_is_zero():
    rng = np.random.default_rng(5)
    pos, hd, _, _, t = near_obstacle_case(rng, 4)
    far = make_scenario(pos, hd, [Obstacle(position=(40.0, -40.0)), Obstacle(position=(0.0, 0.0), motion="linear",
                                                                             velocity=(50.0, 0.0))])  # fmt: skip
    none = make_scenario(pos, hd)
    _, _, ev_far = evaluate_at(far, pos, t)
    _, _, ev_none = evaluate_at(none, pos, t)
    assert np.all(ev_far.phi == 0.0) and np.all(ev_far.dphidt == 0.0)
    np.testing.assert_array_equal(ev_far.u_base, ev_none.u_base)
    assert np.abs(ev_none.u_base).max() > 0.1


def test_no_obstacles_shape_rate_is_k_tanh():
    """eq. 28 instantaneously: no obstacles, dq_f = K_f tanh(q~_f) (dq_fd = 0), for K_f = 0.5 and 1.3."""
    rng = np.random.default_rng(8)
    pos, hd, _, _, t = near_obstacle_case(rng, 5)
    for k_f in (0.5, 1.3):
        s = make_scenario(pos, hd, k_f=k_f)
        _, state, ev = evaluate_at(s, pos, t)
        dx = blockdiag_jr(state.psi[0, :5], 0.2) @ ev.u_base[0, :5].ravel()
        want = k_f * np.tanh(ev.qf_err[0])
        np.testing.assert_allclose(np_jf(state.pos[0, :5]) @ dx, want, rtol=0, atol=TOL)
        assert np.abs(want).max() > 0.05


# --------------------------------------------------------------------------------------------------------
# the free robots (DESIGN §4)
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(6))
def test_free_robot_avoidance_formula(seed):
    """dX_i = v_nom (cos, sin)(psi_nom) + grad phi_i (K_phi tanh(-phi_i) - dphi_i/dt) / (|grad|^2 + lambda^2);
    phi_i from every obstacle and every other robot, these moving with the inputs of the last step."""
    rng = np.random.default_rng(600 + seed)
    pos, hd, obs, free, t = near_obstacle_case(rng, 3, moving=True, n_free=3)
    s = make_scenario(pos, hd, obs, free)
    r = 6
    vel = np.c_[rng.uniform(-0.5, 0.5, r), rng.uniform(-1, 1, r)]  # last step's inputs (u, w)
    _, state, ev = evaluate_at(s, pos, t, vel=vel)
    a, c, pot = s.robot.a, s.controller, s.potential
    rob_par = (pot.r_v, pot.l_o, pot.p_o, pot.r_o)
    n_active = 0
    for j, fr in enumerate(free):
        i = 3 + j
        sources = [(*obstacle_at(o, t), (o.r_v, o.l_o, o.p_o, o.r_o)) for o in obs]
        sources += [(state.pos[0, q], jr(state.psi[0, q], a) @ vel[q], rob_par) for q in range(r) if q != i]
        phi, g, dphi = np_potential(*state.pos[0, i], sources, pot.eps)
        hn = math.radians(fr.heading_deg)
        dx = fr.speed * np.array([math.cos(hn), math.sin(hn)])
        if phi > 0:
            n_active += 1
            dx = dx + g * (c.k_phi * math.tanh(-phi) - dphi) / (g @ g + c.lambda_phi**2)
        u = np.linalg.solve(jr(state.psi[0, i], a), dx)
        np.testing.assert_allclose(ev.u_base[0, i], u, rtol=0, atol=1e-12)
        assert ev.phi[0, i] == pytest.approx(phi, abs=1e-13)
        assert ev.dphidt[0, i] == pytest.approx(dphi, abs=1e-12)
    assert n_active >= 1


def test_free_robot_alone_moves_at_nominal_velocity():
    pos = np.array([[-1.5, 1.0], [-1.0, 1.0], [-1.0, -1.5]])
    fr = FreeRobot(position=(20.0, 5.0), heading_deg=10.0, speed=0.6, nominal_heading_deg=-145.0)
    s = make_scenario(pos, [0, 0, 0], free=[fr])
    _, state, ev = evaluate_at(s, pos, 0.0)
    assert ev.phi[0, 3] == 0.0
    want = np.linalg.solve(jr(math.radians(10.0), 0.2), 0.6 * np.array([math.cos(math.radians(-145.0)),
                                                                         math.sin(math.radians(-145.0))]))  # fmt: skip
    np.testing.assert_allclose(ev.u_base[0, 3], want, rtol=0, atol=1e-15)
