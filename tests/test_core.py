"""The batched core: closed-loop error dynamics (eqs. 29, 33), exact integration, degenerate input, batch
invariance, the dynamic model and the limits, rollout bookkeeping."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from nullspace_formation.physics import config as C
from nullspace_formation.scenarios import batching
from nullspace_formation.scenarios.scenario import (
    Controller,
    Formation,
    FreeRobot,
    Obstacle,
    Robot,
    Scenario,
    Sensing,
    Trajectory,
    default_shape,
    load,
)
from nullspace_formation.sim import core

PAPER_POS = ((-1.5, 1.0), (-1.0, 1.0), (-1.0, -1.5))
PAPER_HD = (-30.0, -30.0, 0.0)


def scenario(positions=PAPER_POS, headings=None, *, dt=0.1, horizon=5.0, obstacles=(), free=(), robot=None,
             controller=None, trajectory=None, theta_deg=0.0, rho=None, beta=None, sensing=None):  # fmt: skip
    n = len(positions)
    r0, b0 = default_shape(n)
    return Scenario(
        formation=Formation(tuple(map(tuple, positions)), tuple(headings or (0.0,) * n), rho or r0, beta or b0,
                            theta_deg),
        dt=dt, horizon_s=horizon, obstacles=tuple(obstacles), free_robots=tuple(free), robot=robot or Robot(),
        controller=controller or Controller(), trajectory=trajectory or Trajectory(), sensing=sensing or Sensing(),
    )  # fmt: skip


def tanh_ode(e0, k, t):
    """Closed-form solution of de/dt = -k tanh(e): sinh(e(t)) = sinh(e0) exp(-k t)."""
    return np.arcsinh(np.sinh(e0) * np.exp(-k * np.asarray(t)))


def shape_from_slots(rho, beta_deg, p1, turn):
    """Positions of a formation with shape (rho, beta): v_2 along angle ``turn``, v_k at -beta_k from v_2."""
    ang = np.array([turn] + [turn - math.radians(b) for b in beta_deg])
    return np.vstack([p1, p1 + np.asarray(rho)[:, None] * np.c_[np.cos(ang), np.sin(ang)]])


def np_jf(p):
    n = p.shape[0]
    v = p[1:] - p[0]
    r2 = (v**2).sum(1)
    e = v / np.sqrt(r2)[:, None]
    g = np.c_[-v[:, 1], v[:, 0]] / r2[:, None]
    jf = np.zeros((2 * n - 3, 2 * n))
    for k in range(1, n):
        jf[k - 1, 0:2] = -e[k - 1]
        jf[k - 1, 2 * k : 2 * k + 2] = e[k - 1]
    for k in range(2, n):
        row = n - 1 + k - 2
        jf[row, 2:4] += g[0]
        jf[row, 0:2] += g[k - 1] - g[0]
        jf[row, 2 * k : 2 * k + 2] -= g[k - 1]
    return jf


def theta_rate_factor(p):
    """gamma = |P_N J_theta^T|^2 / |J_theta|^2, P_N the projector on N(J_f): the fraction of the commanded
    posture-angle rate that survives the projection of eq. 21 (numpy, undamped)."""
    n = p.shape[0]
    d = p[0] - p.mean(0)
    t = np.array([d[1], -d[0]]) / (d @ d)
    jth = np.concatenate([((1 - 1 / n) if k == 0 else -1 / n) * t for k in range(n)])
    jf = np_jf(p)
    proj = np.eye(2 * n) - np.linalg.pinv(jf) @ jf
    return float(jth @ proj @ jth / (jth @ jth))


# --------------------------------------------------------------------------------------------------------
# eq. 29: shape errors follow dq~_f = -K_f tanh q~_f (no obstacles, perfect tracking)
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [3, 4])
@pytest.mark.parametrize("k_f", [0.5, 1.0])
def test_eq29_shape_errors_follow_the_ode(n, k_f):
    """The rollout's q~_f(t) against the closed-form ODE solution, over 4 s.

    Zero-order hold makes the sampled loop a first-order discretisation of the continuous one, so the gap
    is O(dt): observed max |gap| ~ 0.11 dt (N = 3) and ~ 0.13 dt (N = 4) at K_f = 0.5. Asserted: gap <= 0.6 dt
    at dt = 0.005 and 0.0025, and the gap halves with dt (ratio 1.8..2.2), so it is discretisation, not a
    model mismatch. Initial errors are large (0.7 m, -1.35 m, -0.33 rad for the paper's start), so the
    tanh saturation is exercised.
    """
    pos = list(PAPER_POS) + ([(-2.2, -0.4)] if n == 4 else [])
    hd = list(PAPER_HD) + ([40.0] if n == 4 else [])
    gaps = []
    for dt in (0.005, 0.0025):
        s = scenario(pos, hd, dt=dt, horizon=4.0, controller=Controller(k_f=k_f))
        batch, state = batching.batch_from_scenarios([s])
        lg = core.rollout(batch, state)
        t, e = lg.t[:, 0], lg.qf_err[:, 0]
        assert abs(t[-1] - 4.0) < 1e-9
        pred = tanh_ode(e[0][None], k_f, t[:, None])
        gap = np.abs(e - pred).max()
        assert gap <= 0.6 * dt, (dt, gap)
        gaps.append(gap)
        assert np.abs(e[0]).max() > 0.6  # large initial errors
        assert np.abs(e[-1]).max() < 0.6 * np.abs(e[0]).max()  # and they decay
    assert 1.8 < gaps[0] / gaps[1] < 2.2


# --------------------------------------------------------------------------------------------------------
# eq. 33: posture errors
# --------------------------------------------------------------------------------------------------------
def test_eq33_centroid_errors_follow_the_ode():
    """x~_c, y~_c follow dq~ = -K_p tanh q~ exactly in continuous time, whatever the shape error (the centroid
    rows of J_p lie in N(J_f)). Sampled with ZOH: gap O(dt) (observed ~0.04 dt, shape error large too);
    asserted <= 0.2 dt and halving with dt."""
    gaps = []
    for dt in (0.005, 0.0025):
        s = scenario(PAPER_POS, PAPER_HD, dt=dt, horizon=4.0)
        batch, state = batching.batch_from_scenarios([s])
        lg = core.rollout(batch, state)
        t, e = lg.t[:, 0], lg.qp_err[:, 0, :2]
        gap = np.abs(e - tanh_ode(e[0][None], 0.5, t[:, None])).max()
        assert gap <= 0.2 * dt, (dt, gap)
        gaps.append(gap)
        assert np.abs(e[0]).max() > 0.8
    assert 1.8 < gaps[0] / gaps[1] < 2.2


def test_paper_triangle_theta_rate_factor_is_one_half():
    """For the equilateral triangle (rho = 1.2, 1.2, beta = 60 deg) the projection on N(J_f) keeps exactly
    half of the commanded theta rate: gamma = 1/2. The paper's eq. 33 (gamma = 1) assumes dX = J_p^+ dq_p
    (its eq. 31), which does not hold because J_theta^T is not a rigid motion."""
    p = shape_from_slots((1.2, 1.2), (60.0,), np.array([0.3, -0.2]), 1.1)
    assert theta_rate_factor(p) == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize("n", [3, 4])
def test_eq33_theta_error_follows_the_projected_ode(n):
    """Shape at its reference, theta off by 40 deg, no obstacles: theta~ follows
    d theta~/dt = -gamma K_p tanh theta~ with gamma = |P_N J_theta^T|^2 / |J_theta|^2 computed in numpy
    (1/2 for the paper's triangle), gap O(dt) (observed ~0.05 dt; asserted <= 0.2 dt, halving with dt).
    The paper's eq. 33 as printed (gamma = 1) is off by more than 0.1 rad here."""
    rho, beta = default_shape(n)
    pos = shape_from_slots(rho, beta, np.array([-1.3, 0.3]), math.radians(-100.0))
    gamma = theta_rate_factor(pos)
    assert 0.2 < gamma < 0.9
    gaps = []
    for dt in (0.005, 0.0025):
        s = scenario(pos, None, dt=dt, horizon=4.0, theta_deg=0.0)
        batch, state = batching.batch_from_scenarios([s])
        lg = core.rollout(batch, state)
        t, e = lg.t[:, 0], lg.qp_err[:, 0, 2]
        assert abs(e[0]) > 0.5 and np.abs(lg.qf_err[0, 0]).max() < 1e-12
        gap = np.abs(e - tanh_ode(e[0], gamma * 0.5, t)).max()
        assert gap <= 0.2 * dt, (dt, gap)
        gaps.append(gap)
        assert np.abs(e - tanh_ode(e[0], 0.5, t)).max() > 0.1  # eq. 33 as printed does not hold for theta
        assert np.abs(lg.qf_err[:, 0]).max() < 0.1 * dt  # the shape stays put (null-space motion)
    assert 1.8 < gaps[0] / gaps[1] < 2.2


# --------------------------------------------------------------------------------------------------------
# exact integration through the core
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bsz", [1, 64])
def test_constant_inputs_land_on_the_arc_through_advance(bsz):
    """core.advance (perfect tracking) holds (u, w) exactly: 300 steps on the closed-form arc to 1e-12 m,
    for w = 0, tiny w and real turns, serial (B = 1) and parallel (B = 64) paths."""
    s = scenario(PAPER_POS, PAPER_HD)
    batch, state = batching.batch_from_scenarios([s] * bsz)
    rng = np.random.default_rng(1)
    omegas = np.array([0.0, 1e-8, 1e-6, 1e-3, 0.4, -1.3, 2.5])
    u = np.empty((bsz, 3, 2))
    u[..., 0] = rng.uniform(-0.8, 0.8, (bsz, 3))
    u[..., 1] = omegas[rng.integers(0, len(omegas), (bsz, 3))]
    u[0, 0] = (0.6, 0.0)
    p0, psi0 = state.pos.copy(), state.psi.copy()
    for _ in range(300):
        state = core.advance(state, u, batch)
    t = 300 * 0.1
    half = 0.5 * u[..., 1] * t
    m0 = p0 - 0.2 * np.stack([np.cos(psi0), np.sin(psi0)], -1)
    m = m0 + (u[..., 0] * t * np.sinc(half / np.pi))[..., None] * np.stack([np.cos(psi0 + half), np.sin(psi0 + half)], -1)
    psi = psi0 + u[..., 1] * t
    want = m + 0.2 * np.stack([np.cos(psi), np.sin(psi)], -1)
    np.testing.assert_allclose(state.pos, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (state.psi - psi))), 0.0, atol=1e-12)
    np.testing.assert_array_equal(state.vel, u)
    np.testing.assert_array_equal(state.k, 300)


# --------------------------------------------------------------------------------------------------------
# no NaN, no inf (hypothesis)
# --------------------------------------------------------------------------------------------------------
small = st.floats(-3.0, 3.0, allow_nan=False)


@st.composite
def degenerate_states(draw):
    """A paper-like scenario (3 obstacles incl. a moving one, 1 free robot) and a degenerate configuration."""
    huge = draw(st.booleans())
    off = np.array([1e6, -1e6]) * draw(st.sampled_from([1.0, -0.5])) if huge else np.zeros(2)
    base = np.array([draw(small), draw(small)]) + off
    kind = draw(st.sampled_from(["all_coincident", "pair_coincident", "apex_at_centroid", "on_obstacle",
                                 "free_on_robot", "random"]))  # fmt: skip
    n = draw(st.integers(3, 5))
    p = base + np.array([[draw(small), draw(small)] for _ in range(n + 1)])
    if kind == "all_coincident":
        p[:] = base
    elif kind == "pair_coincident":
        p[draw(st.integers(0, n - 1))] = p[draw(st.integers(0, n - 1))]
    elif kind == "apex_at_centroid":
        d = p[1:n] - p[1:n].mean(0)
        p[1:n] = base + d
        p[0] = base
    elif kind == "free_on_robot":
        p[n] = p[draw(st.integers(0, n - 1))]
    obstacles = [Obstacle(position=tuple(base)), Obstacle(position=tuple(base + [0.3, -0.2]), motion="linear",
                                                              velocity=(draw(small), draw(small))),
                 Obstacle(position=tuple(base + [1.0, 1.0]), patrol_to=tuple(base + [1.0, -1.0]), speed=0.4)]  # fmt: skip
    if kind == "on_obstacle":
        p[draw(st.integers(0, n))] = base  # a robot (formation or free) on the static obstacle's centre
    robot = Robot(limits=draw(st.booleans()), dynamics=draw(st.booleans()))
    ctrl = Controller(use_dphidt=draw(st.booleans()))
    traj = Trajectory("line", (("x0", float(base[0])), ("y0", float(base[1])))) if draw(st.booleans()) else Trajectory()
    sensing = Sensing(0.01, 0.01, 0.02, draw(st.integers(0, 2)), draw(st.integers(0, 2**31))) if draw(st.booleans()) \
        else Sensing()  # fmt: skip
    s = scenario([(0.0, 0.0)] * n, dt=0.1, obstacles=obstacles, free=[FreeRobot(position=(0.0, 0.0), speed=0.5)],
                 robot=robot, controller=ctrl, trajectory=traj, sensing=sensing)  # fmt: skip
    batch, state = batching.batch_from_scenarios([s])
    state.pos[0] = p
    state.psi[0] = [draw(st.floats(-math.pi, math.pi)) for _ in range(n + 1)]
    state.restart_history()
    state.vel[0] = [[draw(small), draw(small)] for _ in range(n + 1)]
    state.k[0] = draw(st.integers(0, 500))
    return batch, state


@given(degenerate_states())
def test_evaluate_and_advance_stay_finite(case):
    batch, state = case
    for _ in range(3):
        ev = core.evaluate(state, batch)
        for f in fields(ev):
            arr = getattr(ev, f.name)
            assert np.all(np.isfinite(arr)), f.name
        state = core.advance(state, ev.u_base, batch)
        assert np.all(np.isfinite(state.pos)) and np.all(np.isfinite(state.psi)) and np.all(np.isfinite(state.vel))
        assert np.all(np.abs(state.psi) <= math.pi)


@pytest.mark.parametrize("d", [0.00390625, 1e-3])
def test_near_coincident_formation_regression(d):
    """Regression: robots 3..5 on robot 1, robot 2 d away. evaluate returned NaN commands (d = 3.9 mm) before
    the damped pseudo-inverse floored its damping at the rounding of J J^T (geometry.damped_pinv_apply_1)."""
    p = np.zeros((5, 2))
    p[1, 1] = d
    s = scenario(tuple(map(tuple, p)), obstacles=[Obstacle(position=(0.2, 0.1))])
    batch, state = batching.batch_from_scenarios([s])
    for _ in range(5):
        ev = core.evaluate(state, batch)
        assert np.all(np.isfinite(ev.u_base))
        assert np.abs(ev.u_base).max() < 100.0  # bounded, not 1e12
        state = core.advance(state, ev.u_base, batch)
    assert np.all(np.isfinite(state.pos))


# --------------------------------------------------------------------------------------------------------
# batch invariance
# --------------------------------------------------------------------------------------------------------
def varied_scenarios(count: int, seed: int = 0) -> list[Scenario]:
    """Scenarios that differ in everything a batch may mix: positions, gains, switch, limits, dynamics, dt,
    trajectory kind, obstacles (static, linear, patrol, padding), free robots near the formation, and
    sensing (noise with per-environment seeds, delays)."""
    rng = np.random.default_rng(seed)
    trajs = [Trajectory(), Trajectory("line", (("vx", 0.2), ("vy", 0.1))), Trajectory("circle", (("radius", 2.0),)),
             Trajectory("lemniscate", (("amplitude", 2.0), ("omega", 0.2))),
             Trajectory("waypoints", (("speed", 0.4), ("loop", 1.0)), ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0)))]  # fmt: skip
    out = []
    for b in range(count):
        p = np.array(PAPER_POS) + rng.uniform(-0.4, 0.4, (3, 2))
        c = p.mean(0)
        obs = [Obstacle(position=tuple(c + rng.uniform(-1.0, 1.0, 2)))]
        if b % 3 != 0:
            obs.append(Obstacle(position=tuple(c + rng.uniform(-2, 2, 2)), motion="linear",
                                velocity=tuple(rng.uniform(-0.4, 0.4, 2))))  # fmt: skip
        if b % 2 == 0:
            obs.append(Obstacle(position=tuple(c + [1.0, 1.5]), patrol_to=tuple(c + [1.0, -1.5]),
                                speed=float(rng.uniform(0.2, 1.2))))  # fmt: skip
        free = [FreeRobot(position=tuple(c + rng.uniform(-1.5, 1.5, 2)), heading_deg=float(rng.uniform(-180, 180)),
                          speed=float(rng.uniform(0.0, 0.5))) for _ in range(2)]  # fmt: skip
        out.append(scenario(
            tuple(map(tuple, p)), tuple(rng.uniform(-180, 180, 3)), dt=float(rng.choice([0.05, 0.1])),
            obstacles=obs, free=free, trajectory=trajs[b % len(trajs)],
            controller=Controller(k_f=float(rng.uniform(0.3, 1.0)), k_p=float(rng.uniform(0.3, 1.0)),
                                  use_dphidt=bool(b % 4 != 1)),
            robot=Robot(limits=bool(b % 5 == 2), dynamics=bool(b % 7 == 3)),
            sensing=Sensing(0.01, 0.005, 0.02 * (b % 2), b % 3, seed=1000 + b) if b % 6 == 5 else Sensing(),
        ))  # fmt: skip
    return out


def test_batch_equals_each_environment_alone_bit_for_bit(parallel_from_16):
    """B = 72 (the parallel path) rolled out together equal each rolled out alone (B = 1, the serial path),
    every logged array bit for bit over 200 steps, with obstacles and free robots."""
    assert 72 >= core.PARALLEL_MIN_BATCH
    scen = varied_scenarios(72)
    batch, state = batching.batch_from_scenarios(scen)
    steps = 200
    lg = core.rollout(batch, state.copy(), steps)
    assert (lg.phi[:, :, :3].sum(-1) > 0).any(axis=0).sum() > 20  # many formations meet an obstacle
    assert (lg.phi[:, :, 3:] > 0).any()  # and free robots avoid
    for b in range(72):
        one_batch, one_state = batching.batch_from_scenarios([scen[b]], n_obstacles=batch.n_obstacles,
                                                         n_waypoints=batch.wps.shape[1])  # fmt: skip
        one = core.rollout(one_batch, one_state, steps)
        for f in fields(lg):
            full = getattr(lg, f.name)
            want = full[b : b + 1] if f.name == "obs_on" else full[:, b : b + 1]  # obs_on is (B, O)
            np.testing.assert_array_equal(getattr(one, f.name), want, err_msg=f"env {b}: {f.name}")


def _chunk_spy(kernel, name: str, seen: dict):
    """``kernel``, recording numba's chunk size at each call under ``seen[name]``."""
    import numba

    def spy(*args):
        seen.setdefault(name, []).append(numba.get_parallel_chunksize())
        return kernel(*args)

    return spy


def test_parallel_kernels_get_one_chunk_at_a_time_and_the_callers_setting_survives(parallel_from_16, monkeypatch):
    """Every parallel kernel of the step runs with numba's chunk size 1 on TBB (numba's default on OpenMP),
    called from each front end; the caller's own setting is back afterwards, also when a kernel raises. By
    default numba gives each thread one contiguous block, so a TBB worker that wakes late leaves its whole
    block to the calling thread; handed out one chunk at a time, the late worker takes a share of the rest."""
    import gymnasium as gym
    import numba

    import nullspace_formation  # noqa: F401  (registers the env)
    from nullspace_formation.frontends.env import seeded_generators
    from nullspace_formation.frontends.sb3 import make_vec_env
    from nullspace_formation.frontends.sb3_agents import make_agent_vec_env
    from nullspace_formation.rl import observation, transition
    from nullspace_formation.rl.observation import agent_observe, observe

    seen: dict[str, list[int]] = {}
    for mod, name in ((core, "_step_par"), (core, "_eval_par"), (core, "_advance_par"),
                      (transition, "_transition_par"), (observation, "_observe_par"),
                      (observation, "_agent_observe_par")):  # fmt: skip
        monkeypatch.setattr(mod, name, _chunk_spy(getattr(mod, name), name, seen))
    prev = numba.set_parallel_chunksize(3)  # (starts numba's threads: the layer is known from here on)
    want = 1 if numba.threading_layer() == "tbb" else 0
    try:
        env = gym.make_vec("NullSpaceFormation-v0", num_envs=20, vectorization_mode="vector_entry_point")
        env.reset(seed=0)
        env.action_space.seed(0)
        for _ in range(3):
            env.step(env.action_space.sample())
        env.close()
        venv = make_vec_env(20, seed=0)
        venv.reset()
        venv.step(np.zeros((20, venv.action_space.shape[0]), dtype=np.float32))
        agents = make_agent_vec_env(20, seed=0)
        agents.reset()
        agents.step(np.zeros((agents.num_envs, 2), dtype=np.float32))
        batch, state = batching.batch_from_scenarios(varied_scenarios(20))
        core.rollout(batch, state, 3)
        ev = core.evaluate(state, batch)
        nxt = core.advance(state, np.zeros((20, batch.n_robots, 2)), batch)
        core.step(state, np.zeros((20, batch.n_robots, 2)), batch)
        observe(nxt, ev, batch, 4)
        t = env.unwrapped.task if hasattr(env, "unwrapped") else env.task
        t.reset_envs(np.arange(20), seeded_generators(1, 20))
        agent_observe(t.state, t.ev, t.batch, t.k_obs)
        assert set(seen) == {"_step_par", "_eval_par", "_advance_par", "_transition_par", "_observe_par",
                             "_agent_observe_par"}  # fmt: skip
        assert all(v == [want] * len(v) for v in seen.values()), seen
        assert numba.get_parallel_chunksize() == 3

        def boom(*args):
            assert numba.get_parallel_chunksize() == want
            raise RuntimeError("boom")

        with pytest.raises(RuntimeError, match="boom"):
            core.run_parallel(boom, 1, 2)
        assert numba.get_parallel_chunksize() == 3
    finally:
        numba.set_parallel_chunksize(prev)


def test_sub_batches_and_take_are_bit_identical():
    """A 64-batch, its 100-batch superset (a different chunking) and a taken sub-batch step identically."""
    scen = varied_scenarios(100, seed=3)
    big_b, big_s = batching.batch_from_scenarios(scen)
    idx = np.arange(10, 74)
    sub_b, sub_s = big_b.take(idx), big_s.take(idx)
    assert sub_b.size == 64
    rng = np.random.default_rng(9)
    for k in range(60):
        ev_big = core.evaluate(big_s, big_b)
        ev_sub = core.evaluate(sub_s, sub_b)
        for f in fields(ev_big):
            np.testing.assert_array_equal(getattr(ev_big, f.name)[idx], getattr(ev_sub, f.name))
        if k == 5:  # sensing is on in environments 5, 11, ... (noise): the sensed poses differ from the true
            assert np.abs(ev_big.s_pos[11] - big_s.pos[11]).max() > 1e-4
            np.testing.assert_array_equal(ev_big.s_pos[12], big_s.pos[12])
        act = ev_big.u_base + 0.05 * rng.normal(size=ev_big.u_base.shape)  # a policy's perturbation
        big_s = core.advance(big_s, act, big_b)
        sub_s = core.advance(sub_s, act[idx], sub_b)
        for f in fields(big_s):
            np.testing.assert_array_equal(getattr(big_s, f.name)[idx], getattr(sub_s, f.name))


# --------------------------------------------------------------------------------------------------------
# the dynamic model and the actuator limits
# --------------------------------------------------------------------------------------------------------
DECOUPLED = (0.2604, 0.2509, 0.0, 0.9965, 0.0, 1.0768)


def test_dynamic_model_step_response_is_first_order():
    """robot.dynamics = true with th3 = th5 = 0: from rest, a step of U_ref = (0.5, 0.8) gives
    u(t) = (u_ref/th4)(1 - exp(-th4 t/th1)) and w(t) = (w_ref/th6)(1 - exp(-th6 t/th2)) at every step, to 1e-13,
    whatever the substeps (the exponential integrator is exact for the decoupled model)."""
    th1, th2, _, th4, _, th6 = DECOUPLED
    for substeps in (1, 10):
        s = scenario(PAPER_POS, PAPER_HD, robot=Robot(dynamics=True, theta=DECOUPLED, substeps=substeps))
        batch, state = batching.batch_from_scenarios([s])
        cmd = np.tile([0.5, 0.8], (1, 3, 1))
        for k in range(1, 31):
            state = core.advance(state, cmd, batch)
            t = k * 0.1
            np.testing.assert_allclose(state.vel[0, :, 0], 0.5 / th4 * (1 - math.exp(-th4 * t / th1)), atol=1e-13)
            np.testing.assert_allclose(state.vel[0, :, 1], 0.8 / th6 * (1 - math.exp(-th6 * t / th2)), atol=1e-13)
        assert state.vel[0, 0, 0] == pytest.approx(0.5 / th4, rel=1e-4)  # 3 s = 11.5 time constants


def test_dynamic_model_positions_converge_with_substeps():
    """Positions under the dynamic model: the velocities are held over each substep, so the path is first
    order in the substep h. Reference: the analytic u(t), w(t) above integrated by RK4 with h = 1e-4."""
    th1, th2, _, th4, _, th6 = DECOUPLED
    ur, wr, t_end = 0.5, 0.8, 3.0

    def uw(t):
        return ur / th4 * (1 - math.exp(-th4 * t / th1)), wr / th6 * (1 - math.exp(-th6 * t / th2))

    def f(t, z):  # axle midpoint and heading
        u, w = uw(t)
        return np.array([u * math.cos(z[2]), u * math.sin(z[2]), w])

    z = np.array([-1.5 - 0.2 * math.cos(math.radians(-30)), 1.0 - 0.2 * math.sin(math.radians(-30)), math.radians(-30)])
    h = 1e-4
    for i in range(int(round(t_end / h))):
        t = i * h
        k1 = f(t, z)
        k2 = f(t + h / 2, z + h / 2 * k1)
        k3 = f(t + h / 2, z + h / 2 * k2)
        k4 = f(t + h, z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    want = z[:2] + 0.2 * np.array([math.cos(z[2]), math.sin(z[2])])
    errs = []
    for substeps in (10, 40):
        s = scenario(PAPER_POS, PAPER_HD, robot=Robot(dynamics=True, theta=DECOUPLED, substeps=substeps))
        batch, state = batching.batch_from_scenarios([s])
        for _ in range(30):
            state = core.advance(state, np.tile([ur, wr], (1, 3, 1)), batch)
        errs.append(np.hypot(*(state.pos[0, 0] - want)))
    assert errs[0] < 0.01 and errs[1] < 3e-3
    assert 3.0 < errs[0] / errs[1] < 5.0  # first order: 4x substeps, 4x smaller
    assert np.hypot(*(want - np.array([-1.5, 1.0]))) > 1.0


@given(st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=4, max_size=4))
def test_limits_are_never_exceeded(cmds):
    """Limits on, perfect tracking: the applied velocities are the clipped commands, never beyond the limits;
    the robots move exactly as under the clipped commands."""
    s = scenario(PAPER_POS, PAPER_HD, free=[FreeRobot(position=(3.0, 3.0), speed=0.5)],
                 robot=Robot(limits=True, u_max=0.75, w_max=1.75))  # fmt: skip
    s_free = replace(s, robot=Robot(limits=False))
    batch, state = batching.batch_from_scenarios([s])
    batch_nl, _ = batching.batch_from_scenarios([s_free])
    u = np.array(cmds, dtype=float)[None]
    clipped = np.stack([np.clip(u[..., 0], -0.75, 0.75), np.clip(u[..., 1], -1.75, 1.75)], -1)
    st1 = state
    st2 = state.copy()
    for _ in range(5):
        st1 = core.advance(st1, u, batch)
        st2 = core.advance(st2, clipped, batch_nl)
        assert np.all(np.abs(st1.vel[..., 0]) <= 0.75) and np.all(np.abs(st1.vel[..., 1]) <= 1.75)
        np.testing.assert_array_equal(st1.vel, clipped)
        np.testing.assert_array_equal(st1.pos, st2.pos)


def test_limits_with_dynamic_model():
    """Limits clip U_ref and saturate the model's velocities: with unit static gain (th4 = th6 = 1,
    th3 = th5 = 0) the velocities reach the limits exactly; with the identified Pioneer parameters (static gain
    of u 1/th4 = 1.0035, so an unsaturated model would settle at 0.75 / 0.9965 = 0.7526 m/s) they never exceed
    them either."""
    unit = (0.2604, 0.2509, 0.0, 1.0, 0.0, 1.0)
    s = scenario(PAPER_POS, PAPER_HD, robot=Robot(limits=True, dynamics=True, theta=unit))
    batch, state = batching.batch_from_scenarios([s])
    cmd = np.array([[[5.0, -9.0], [-3.0, 4.0], [0.2, 0.1]]])
    peak = np.zeros(2)
    for _ in range(60):
        state = core.advance(state, cmd, batch)
        peak = np.maximum(peak, np.abs(state.vel[0]).max(0))
    assert peak[0] <= 0.75 and peak[1] <= 1.75
    assert peak[0] == pytest.approx(0.75, abs=1e-6) and peak[1] == pytest.approx(1.75, abs=1e-6)
    s2 = scenario(PAPER_POS, PAPER_HD, robot=Robot(limits=True, dynamics=True))
    batch2, state2 = batching.batch_from_scenarios([s2])
    cmd2 = np.array([[[5.0, 0.0], [5.0, 0.0], [5.0, 0.0]]])
    peak2 = 0.0
    for _ in range(60):
        state2 = core.advance(state2, cmd2, batch2)
        peak2 = max(peak2, float(np.abs(state2.vel[0, :, 0]).max()))
    assert peak2 <= 0.75
    assert state2.vel[0, 0, 0] == 0.75  # saturated, where the unsaturated model would give 0.7526


# --------------------------------------------------------------------------------------------------------
# bookkeeping: purity, rollout log, clearance, batch construction
# --------------------------------------------------------------------------------------------------------
def test_evaluate_is_pure_and_rollout_log_is_consistent():
    s = load("paper_exp2")
    batch, state = batching.batch_from_scenarios([s, s])
    before = state.copy()
    cfg = batch.cfg.copy()
    core.evaluate(state, batch)
    for f in fields(state):
        np.testing.assert_array_equal(getattr(state, f.name), getattr(before, f.name))
    np.testing.assert_array_equal(batch.cfg, cfg)
    lg = core.rollout(batch, state, 40)
    assert lg.pos.shape == (41, 2, 6, 2) and lg.inputs.shape == (40, 2, 6, 2)
    np.testing.assert_allclose(lg.t[:, 0], np.arange(41) * 0.1, atol=1e-15)
    # replaying the logged inputs reproduces the logged states bit for bit
    st = before.copy()
    for k in range(40):
        st = core.advance(st, lg.inputs[k], batch)
        np.testing.assert_array_equal(st.pos, lg.pos[k + 1])
        np.testing.assert_array_equal(st.psi, lg.psi[k + 1])
    # reference: the paper's sinusoid and its derivative
    t = lg.t[:, 0]
    np.testing.assert_allclose(lg.ref[:, 0, 0], -1 + 0.3 * t, atol=1e-14)
    np.testing.assert_allclose(lg.ref[:, 0, 1], np.sin(math.pi * (-1 + 0.3 * t) / 4), atol=1e-14)
    np.testing.assert_allclose(lg.ref[:, 0, 4], 0.3 * math.pi / 4 * np.cos(math.pi * (-1 + 0.3 * t) / 4), atol=1e-14)
    assert core.rollout(batch, before.copy()).pos.shape[0] == s.horizon_steps + 1 == 501


def test_clearance_matches_pairwise_distances():
    s = load("paper_exp1")
    batch, state = batching.batch_from_scenarios([s])
    state.k[:] = 10
    ev = core.evaluate(state, batch)
    p = state.pos[0]
    obs = np.array([[2.5, 2.0], [2.0, 0.0], [10.0, 2.0 - 0.4 * 1.0]])  # obstacle 3 patrols down at 0.4 m/s
    np.testing.assert_allclose(ev.obs_pos[0], obs, atol=1e-14)
    np.testing.assert_allclose(ev.obs_vel[0], [[0, 0], [0, 0], [0, -0.4]], atol=1e-15)
    d_obs = np.hypot(*(p[:, None] - obs[None]).transpose(2, 0, 1)) - 0.35
    d_rob = [math.hypot(*(p[i] - p[j])) - 0.4 for i in range(3) for j in range(i + 1, 3)]
    assert ev.clearance[0] == pytest.approx(min(d_obs.min(), min(d_rob)), abs=1e-14)
    assert not ev.collision[0]
    state.pos[0, 1] = obs[1] + [0.1, 0.0]
    ev = core.evaluate(state, batch)
    assert ev.clearance[0] == pytest.approx(0.1 - 0.35, abs=1e-14) and ev.collision[0]


@pytest.mark.parametrize("traj", [
    Trajectory(), Trajectory("line", (("vx", 0.2), ("vy", -0.1))), Trajectory("circle", (("radius", 2.0), ("phase", 0.3))),
    Trajectory("lemniscate", (("amplitude", 3.0), ("omega", 0.2))),
    Trajectory("waypoints", (("speed", 0.5), ("loop", 1.0)), ((0.0, 0.0), (3.0, 0.0), (3.0, 4.0))),
], ids=["sinusoid", "line", "circle", "lemniscate", "waypoints"])  # fmt: skip
def test_reference_velocity_is_the_time_derivative(traj):
    """ev.ref[3:5] (the feed-forward dq_pd of eq. 24) equals the central difference of ev.ref[0:2] in time."""
    dt = 0.001
    s = scenario(PAPER_POS, PAPER_HD, dt=dt, trajectory=traj)
    batch, state = batching.batch_from_scenarios([s])
    speeds = []
    for k in (1500, 4100, 7300, 9900, 13700):  # t = 1.5 .. 13.7 s, clear of the waypoint corners
        refs = []
        for kk in (k - 1, k, k + 1):
            state.k[:] = kk
            refs.append(core.evaluate(state, batch).ref[0].copy())
        fd = (refs[2][:2] - refs[0][:2]) / (2 * dt)
        np.testing.assert_allclose(refs[1][3:5], fd, rtol=0, atol=1e-6)
        assert refs[1][2] == 0.0 and refs[1][5] == 0.0  # theta_d = 0, constant
        speeds.append(np.hypot(*refs[1][3:5]))
    assert min(speeds) > 0.05
    if traj.kind == "waypoints":
        np.testing.assert_allclose(speeds, 0.5, atol=1e-12)  # constant speed along the polyline


def test_patrol_obstacle_turns_around():
    s = load("paper_exp1")
    batch, state = batching.batch_from_scenarios([s])
    for k, y, vy in ((0, 2.0, -0.4), (50, 0.0, -0.4), (100, -2.0, -0.4), (150, 0.0, 0.4), (230, 0.8, -0.4)):
        state.k[:] = k
        ev = core.evaluate(state, batch)
        assert ev.obs_pos[0, 2, 1] == pytest.approx(y, abs=1e-12)
        assert ev.obs_vel[0, 2, 1] == pytest.approx(vy, abs=1e-15) or k == 100


def test_batch_from_scenarios_layout_and_errors():
    s1 = load("paper_exp1")
    s2 = load("paper_exp2")
    batch, state = batching.batch_from_scenarios([s1])
    assert batch.cfg[0, C.A] == 0.2 and batch.cfg[0, C.DT] == 0.1 and batch.cfg[0, C.K_PHI] == 4.0
    assert batch.cfg[0, C.USE_DPHIDT] == 1.0 and batch.cfg[0, C.LAM_J] == 1e-6
    np.testing.assert_allclose(batch.qfd[0], [1.2, 1.2, math.pi / 3], atol=1e-15)
    np.testing.assert_allclose(state.psi[0], np.radians(PAPER_HD), atol=1e-15)
    assert batch.horizon[0] == 500
    with pytest.raises(ValueError, match="free robots"):
        batching.batch_from_scenarios([s1, s2])
    with pytest.raises(ValueError):
        batching.batch_from_scenarios([])
    with pytest.raises(ValueError, match="slots"):
        batching.batch_from_scenarios([s1], n_obstacles=2)
    padded, _ = batching.batch_from_scenarios([s1], n_obstacles=5)
    np.testing.assert_array_equal(padded.obs_kind[0], [1, 1, 3, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        core.advance(state, np.zeros((1, 2, 2)), batch)


def test_batch_assign_roundtrip():
    scen = varied_scenarios(6, seed=5)
    batch, state = batching.batch_from_scenarios(scen)
    other_b, other_s = batching.batch_from_scenarios(scen[::-1], n_obstacles=batch.n_obstacles,
                                                 n_waypoints=batch.wps.shape[1])  # fmt: skip
    batch.assign([0], other_b.take([0]))
    state.assign([0], other_s.take([0]))
    np.testing.assert_array_equal(batch.cfg[0], other_b.cfg[0])
    np.testing.assert_array_equal(state.pos[0], other_s.pos[0])
    np.testing.assert_array_equal(batch.cfg[5], other_b.cfg[0])  # scen[5] is other's first


def _separately_compiled_kernels(tree):
    """Names of the module's ``@njit`` functions that numba compiles on their own (not ``inline="always"``)."""
    import ast

    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef):
            for deco in node.decorator_list:
                if isinstance(deco, ast.Call) and getattr(deco.func, "id", "") == "njit":
                    inline = {k.arg: getattr(k.value, "value", None) for k in deco.keywords}.get("inline")
                    if inline != "always":
                        names.add(node.name)
    return names


def test_kernel_calls_pass_no_literal_arguments():
    """A kernel calling another separately compiled kernel passes ``np.int64(0)`` / ``np.bool_(True)``, never a
    bare ``0`` or ``True``: numba types a bare constant as a ``Literal`` and compiles a specialisation of the
    callee for each value (``_eval_range`` alone is a large share of a first use's compile time).

    Read from the source, so it holds whatever the kernel cache holds: with a warm cache the callers load
    compiled code and the callees are never typed in this process (their ``signatures`` stay empty)."""
    import ast
    from pathlib import Path

    import nullspace_formation

    root = Path(nullspace_formation.__file__).parent
    trees = {path: ast.parse(path.read_text()) for path in root.rglob("*.py")}
    kernels = set().union(*(_separately_compiled_kernels(tree) for tree in trees.values()))
    assert {"_eval_range", "control_1", "_advance_range", "_transition_range"} <= kernels
    # an inlined function that calls a kernel hands its arguments on: a literal passed to it reaches the kernel
    forwarders = {
        node.name
        for tree in trees.values()
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef) and node.decorator_list and node.name not in kernels
        and any(isinstance(c, ast.Call) and getattr(c.func, "id", None) in kernels for c in ast.walk(node))
        and any("njit" in ast.unparse(d) for d in node.decorator_list)
    }  # fmt: skip
    assert "_step_range" in forwarders
    kernels |= forwarders
    literal_calls = []
    for path, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) in kernels:
                args = list(node.args) + [k.value for k in node.keywords]
                if any(isinstance(a, ast.Constant) and isinstance(a.value, (bool, int)) for a in args):
                    literal_calls.append(f"{path.relative_to(root)}:{node.lineno} {node.func.id}")
    assert not literal_calls, literal_calls


def test_each_step_kernel_compiled_here_has_no_literal_signature():
    """Where this process compiled a per-environment kernel (a cold or partly warm cache), none of its
    signatures is a ``Literal`` specialisation. With a warm cache a callee may not be compiled here at all;
    the source check above covers that case."""
    import gymnasium as gym
    import numpy as np

    import nullspace_formation  # noqa: F401
    from nullspace_formation.physics import controller
    from nullspace_formation.rl import transition

    env = gym.make("NullSpaceFormation-v0")
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape, np.float32))
    venv = gym.make_vec("NullSpaceFormation-v0", num_envs=4, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    venv.step(np.zeros(venv.action_space.shape, np.float32))
    for kernel in (core._eval_range, controller.control_1, core._advance_range, transition._transition_range):
        sigs = [str(s) for s in kernel.signatures]
        assert not any("Literal" in s for s in sigs), (kernel.__name__, sigs)
