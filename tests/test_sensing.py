"""Realism options (issue 4, DESIGN §1): counter-based sensor noise, measurement delay, finite-difference
obstacle velocities, true vs sensed errors, and the actuator limits / dynamic model as the front ends use them.

The core-level step response of the dynamic model (th3 = th5 = 0) and "limits never exceeded" for direct
``core.advance`` calls are in tests/test_core.py and tests/test_kinematics.py; this module covers what they do
not: the options configured from TOML and driven through the task over whole rollouts (the realistic family's
limits with the identified model included), and the equivalence "limits on + dynamic model" = "dynamic model fed
the clipped commands"."""

from __future__ import annotations

import dataclasses as dc
import math
import re
from dataclasses import fields

import numpy as np
import pytest

from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.physics import config as C
from nullspace_formation.physics.kinematics import DEFAULT_THETA
from nullspace_formation.physics.sensing import gauss, gaussian_samples
from nullspace_formation.rl.observation import FORMATION_OBSERVATION
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.scenarios import batching
from nullspace_formation.scenarios.family import load_any
from nullspace_formation.scenarios.scenario import Obstacle, Robot, Sensing, envs_dir, load
from nullspace_formation.sim import core

NOISY = Sensing(position_std=0.02, heading_std=0.02, obstacle_position_std=0.03, delay_steps=1, seed=7)


def exp1(**kw):
    """paper_exp1 with its moving obstacle replaced by a linear one (velocity (-0.3, 0.1)) and options ``kw``."""
    s = load("paper_exp1")
    obs = s.obstacles[:2] + (Obstacle(position=(6.0, 1.0), motion="linear", velocity=(-0.3, 0.1)),)
    return dc.replace(s, obstacles=obs, **kw)


def logged(scen, steps=120, inputs=None):
    """Step one scenario ``steps`` times under the baseline (or ``inputs(k, ev)``); every State and Evaluation."""
    batch, state = batching.batch_from_scenarios([scen])
    states, evs = [], []
    for k in range(steps + 1):
        ev = core.evaluate(state, batch)
        states.append(state)
        evs.append(ev)
        if k < steps:
            state = core.advance(state, ev.u_base if inputs is None else inputs(k, ev), batch)
    return batch, states, evs


def same_log(a, b) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))


# --------------------------------------------------------------------------------------------------------
# the noise generator
# --------------------------------------------------------------------------------------------------------
def test_gauss_statistics():
    """1e5 values of one channel over steps: mean 0 and std 1 within 1% (their standard errors are 0.3% and
    0.2%); tails and kurtosis of a normal; channels, lanes and neighbouring steps uncorrelated."""
    k = np.arange(100_000)
    x = gaussian_samples(2024, k, 0)
    assert abs(x.mean()) < 0.01
    assert abs(x.std() - 1.0) < 0.01
    assert np.mean(np.abs(x) < 1.959964) == pytest.approx(0.95, abs=0.005)
    assert np.mean(x**4) == pytest.approx(3.0, rel=0.05)
    y = gaussian_samples(2024, k, 1)
    z = gaussian_samples(2025, k, 0)
    for other in (y, z, x[1:]):
        assert abs(np.corrcoef(x[: other.size], other)[0, 1]) < 0.01
    # over channels at a fixed step, and over seeds, too
    ch = gaussian_samples(3, np.zeros(100_000, dtype=np.int64), np.arange(100_000))
    assert abs(ch.mean()) < 0.01 and abs(ch.std() - 1.0) < 0.01
    seeds = np.array([gauss(s, 17, 4) for s in range(20_000)])
    assert abs(seeds.mean()) < 0.03 and abs(seeds.std() - 1.0) < 0.02


def test_gauss_is_a_pure_function_of_seed_step_channel():
    ks, js = np.array([0, 5, 5, 123456, 3]), np.array([0, 0, 1, 7, 2])
    a = gaussian_samples(99, ks, js)
    assert np.array_equal(a, [gauss(99, int(k), int(j)) for k, j in zip(ks, js, strict=True)])
    assert np.array_equal(a, gaussian_samples(99, ks, js))
    assert np.array_equal(a[::-1], gaussian_samples(99, ks[::-1], js[::-1]))  # no hidden state, no order
    assert len(set(a.tolist())) == 5
    assert not np.array_equal(a, gaussian_samples(100, ks, js))


# --------------------------------------------------------------------------------------------------------
# reproducible from the seed
# --------------------------------------------------------------------------------------------------------
def test_same_sensing_seed_same_rollout_bit_for_bit():
    s = exp1(sensing=NOISY)
    batch, state = batching.batch_from_scenarios([s])
    a = core.rollout(batch, state.copy(), 200)
    b = core.rollout(*batching.batch_from_scenarios([s]), 200)
    assert same_log(a, b)
    c = core.rollout(*batching.batch_from_scenarios([exp1(sensing=dc.replace(NOISY, seed=8))]), 200)
    assert np.array_equal(a.pos[0], c.pos[0])  # the same start ...
    assert np.abs(a.pos[-1] - c.pos[-1]).max() > 1e-3  # ... other noise, another trajectory
    clean = core.rollout(*batching.batch_from_scenarios([exp1()]), 200)
    assert np.abs(a.pos[-1] - clean.pos[-1]).max() > 1e-3


def test_env_noise_seed_follows_the_env_seed():
    """Through the task, each episode's noise seed is drawn from the environment's generator."""
    def run(seed):
        t = FormationTask(2, "realistic")
        t.reset_envs(np.arange(2), seeded_generators(seed, 2))
        seeds = t.state.noise_seed.copy()
        obs = [t.obs.copy()]
        for _ in range(30):
            t.step(np.zeros((2, 6)))
            obs.append(t.obs.copy())
        return seeds, np.array(obs), t.state.pos.copy()

    s1, o1, p1 = run(3)
    s2, o2, p2 = run(3)
    s3, o3, _ = run(4)
    assert np.array_equal(s1, s2) and np.array_equal(o1, o2) and np.array_equal(p1, p2)
    assert s1[0] != s1[1] and not np.array_equal(s1, s3) and not np.array_equal(o1[5], o3[5])


# --------------------------------------------------------------------------------------------------------
# sensing off is no sensing
# --------------------------------------------------------------------------------------------------------
def test_sensing_table_of_zeros_is_bit_for_bit_no_sensing(tmp_path):
    text = (envs_dir() / "paper_exp1.toml").read_text()
    p = tmp_path / "exp1_sensing_off.toml"
    p.write_text(text + "\n[sensing]\nposition_std = 0.0\nheading_std = 0.0\nobstacle_position_std = 0.0\n"
                        "delay_steps = 0\nseed = 12345\n")  # fmt: skip
    off = load(p)
    assert off.sensing == Sensing(seed=12345) and not off.sensing.on
    a = core.rollout(*batching.batch_from_scenarios([off]))
    b = core.rollout(*batching.batch_from_scenarios([load("paper_exp1")]))
    assert same_log(a, b)
    assert np.abs(a.pos[-1] - a.pos[0]).max() > 5.0  # a whole 50 s run


def test_family_sensing_off_is_bit_for_bit_no_sensing(tmp_path):
    """The realistic family with its [sensing] table zeroed equals it with the table removed, through the task
    (limits and the dynamic model still on), episode draws included."""
    text = (envs_dir() / "realistic.toml").read_text()
    head, sensing = text.split("[sensing]")
    zero = "\n".join(ln.split("=")[0] + "= 0" if "=" in ln else ln for ln in sensing.splitlines())
    (tmp_path / "zero.toml").write_text(head + "[sensing]" + zero)
    (tmp_path / "none.toml").write_text(head)
    assert not load_any(tmp_path / "zero.toml").sensing.on
    assert load_any("realistic").sensing.on and load_any(tmp_path / "zero.toml").robot.dynamics

    def run(path):
        t = FormationTask(3, str(path), terminate_on_collision=False)
        t.reset_envs(np.arange(3), seeded_generators(41, 3))
        rng = np.random.default_rng(0)
        out = []
        for _ in range(150):
            t.step(rng.uniform(-1, 1, (3, 6)))
            out.append((t.state.pos.copy(), t.obs.copy(), t.reward.copy(), t.ev.u_base.copy()))
        return out

    a, b = run(tmp_path / "zero.toml"), run(tmp_path / "none.toml")
    assert all(all(np.array_equal(x, y) for x, y in zip(sa, sb, strict=True)) for sa, sb in zip(a, b, strict=True))
    noisy = run(envs_dir() / "realistic.toml")
    assert not np.array_equal(noisy[-1][0], a[-1][0])


# --------------------------------------------------------------------------------------------------------
# what is sensed
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("d", [1, 3])
def test_delay_senses_the_true_state_of_d_steps_before(d):
    """delay_steps = d, no noise: sensed poses, obstacle positions and velocities are the true ones of step
    k - d (the robots at rest at their start before t = 0), bit for bit; so are the sensed shape errors."""
    _, states, evs = logged(exp1(sensing=Sensing(delay_steps=d)), steps=100)
    for k in range(len(states)):
        j = max(k - d, 0)
        assert np.array_equal(evs[k].s_pos, states[j].pos), k
        assert np.array_equal(evs[k].s_psi, states[j].psi), k
        assert np.array_equal(evs[k].s_obs_pos, evs[j].obs_pos), k
        assert np.array_equal(evs[k].s_obs_vel, evs[j].obs_vel), k
        if k >= d:
            # the shape depends only on positions: the sensed error at k is the true error at k - d
            np.testing.assert_allclose(evs[k].s_qf_err, evs[j].qf_err, rtol=0, atol=1e-15)
    moved = np.abs(states[-1].pos - states[-1 - d].pos).max()
    assert moved > 0.02  # the delay matters: the robots moved in d steps
    assert not np.array_equal(evs[50].s_pos, states[50].pos)
    # the controller acts on the delayed measurement: another trajectory than without delay
    _, clean, _ = logged(exp1(), steps=100)
    assert np.abs(clean[-1].pos - states[-1].pos).max() > 1e-4


def test_position_noise_is_the_seeded_gaussian_on_the_true_pose():
    """No delay: s_pos = pos + std * gauss(seed, k, 3 i + {0, 1}), s_psi = wrap(psi + std * gauss(seed, k, 3 i + 2)),
    bit for bit: the noise is a pure function of (seed, step, channel)."""
    sens = Sensing(position_std=0.02, heading_std=0.05, seed=31)
    _, states, evs = logged(exp1(sensing=sens), steps=40)
    r = states[0].pos.shape[1]
    for k in (0, 1, 17, 40):
        g = gaussian_samples(31, np.full(3 * r, k), np.arange(3 * r)).reshape(r, 3)
        assert np.array_equal(evs[k].s_pos[0], states[k].pos[0] + 0.02 * g[:, :2])
        psi = states[k].psi[0] + 0.05 * g[:, 2]
        np.testing.assert_allclose(evs[k].s_psi[0], np.angle(np.exp(1j * psi)), rtol=0, atol=1e-15)
    err = np.concatenate([evs[k].s_pos[0] - states[k].pos[0] for k in range(41)])
    assert err.std() == pytest.approx(0.02, rel=0.25)
    # obstacles are sensed exactly when only the robots' poses are noisy
    assert all(np.array_equal(e.s_obs_pos, e.obs_pos) and np.array_equal(e.s_obs_vel, e.obs_vel) for e in evs)


@pytest.mark.parametrize("d", [0, 2])
def test_noisy_obstacle_velocity_is_the_finite_difference_of_sensed_positions(d):
    dt = 0.1
    _, states, evs = logged(exp1(sensing=Sensing(obstacle_position_std=0.03, delay_steps=d, seed=5)), steps=150)
    on = np.array([True, True, True])
    for k in range(1, len(evs)):
        fd = (evs[k].s_obs_pos - evs[k - 1].s_obs_pos) / dt
        assert np.array_equal(evs[k].s_obs_vel, fd), k
    est = np.array([e.s_obs_vel[0, 2] for e in evs[1 + d :]])
    true = evs[10].obs_vel[0, 2]
    assert np.array_equal(true, [-0.3, 0.1])
    # sensed velocities are noisy (sd sqrt(2) * 0.03 / 0.1 = 0.42 m/s) but unbiased
    assert np.std(est[:, 0]) == pytest.approx(math.sqrt(2) * 0.03 / dt, rel=0.2)
    assert np.abs(est.mean(0) - true).max() < 0.1
    assert on.all() and not np.array_equal(evs[20].s_obs_pos, evs[20].obs_pos)


@pytest.mark.parametrize("d", [0, 2])
def test_obstacle_track_is_the_least_squares_line_through_the_sensed_positions(d):
    """``[controller] obstacle_track = T``: the sensed obstacle position and velocity are the value at the newest
    measurement and the slope of ``np.polyfit``'s line through the last ``min(T, k + 2)`` measurements (each
    the true position of ``d`` steps before, clamped at t = 0, plus the seeded noise of its step), 1 dt apart.
    The tolerance: two least-squares solutions in float64 of 10 points of magnitude ~10 m."""
    dt, std, seed, track = 0.1, 0.03, 5, 10
    scen = exp1(sensing=Sensing(obstacle_position_std=std, delay_steps=d, seed=seed))
    scen = dc.replace(scen, controller=dc.replace(scen.controller, obstacle_track=track))
    batch, states, evs = logged(scen, steps=60)
    assert batch.cfg[0, C.OBS_TRACK] == track
    r = states[0].pos.shape[1]
    o = 2  # the linear obstacle
    truth = [e.obs_pos[0, o] for e in evs]  # true positions at steps 0..60
    for k in (0, 1, 4, 9, 30, 60):
        n = min(track, k + 2)
        steps = np.arange(k, k - n, -1)
        pos = np.array([truth[max(s - d, 0)] for s in steps])
        pos = pos + std * gaussian_samples(seed, np.repeat(steps, 2), np.tile([3 * r + 2 * o, 3 * r + 2 * o + 1], n)).reshape(n, 2)
        for c in range(2):
            slope, value = np.polyfit(-dt * np.arange(n), pos[:, c], 1)
            assert evs[k].s_obs_pos[0, o, c] == pytest.approx(value, abs=1e-9), (k, c)
            assert evs[k].s_obs_vel[0, o, c] == pytest.approx(slope, abs=1e-9), (k, c)
    # 10 positions instead of 2: the velocity's noise falls from 0.42 m/s to 0.03 / (dt sqrt(82.5)) = 0.033
    est = np.array([e.s_obs_vel[0, o] for e in evs[track + d :]])
    assert np.std(est, axis=0).max() < 0.06
    assert np.abs(est.mean(0) - [-0.3, 0.1]).max() < 0.03


def test_obstacle_track_default_is_the_finite_difference():
    """The default, 2, takes the finite-difference path (the test above; every committed scorecard and
    ``benchmarks/fingerprint.py`` hold it bit for bit); a track of 3 starts from the same two measurements at
    step 0 (equal up to rounding) and then differs. Without obstacle noise a track changes nothing."""
    scen = exp1(sensing=Sensing(obstacle_position_std=0.03, delay_steps=1, seed=5))
    assert scen.controller.obstacle_track == 2
    _, _, a = logged(scen, steps=30)
    _, _, b = logged(dc.replace(scen, controller=dc.replace(scen.controller, obstacle_track=3)), steps=30)
    np.testing.assert_allclose(b[0].s_obs_vel, a[0].s_obs_vel, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b[0].s_obs_pos, a[0].s_obs_pos, rtol=0, atol=1e-12)
    assert np.abs(a[30].s_obs_vel - b[30].s_obs_vel).max() > 1e-3
    exact = exp1(sensing=Sensing(delay_steps=1, position_std=0.02, seed=5))
    _, _, c = logged(exact, steps=30)
    _, _, d = logged(dc.replace(exact, controller=dc.replace(exact.controller, obstacle_track=10)), steps=30)
    assert all(same_log(x, y) for x, y in zip(c, d, strict=True))


@pytest.mark.parametrize("value, message", [(1, "controller.obstacle_track: must be in [2, 1000]"),
                                            (2.5, "controller.obstacle_track: expected an integer")])
def test_obstacle_track_is_checked(value, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        FormationTask(1, "realistic", controller={"obstacle_track": value})


def test_true_and_sensed_errors_differ_under_noise():
    """Under noise the Evaluation's qf_err / qp_err are the true errors (those a sensing-free evaluation of the
    same state gives) and s_qf_err / s_qp_err the sensed ones, which differ."""
    scen = exp1(sensing=NOISY)
    batch, states, evs = logged(scen, steps=60)
    clean_batch, _ = batching.batch_from_scenarios([dc.replace(scen, sensing=Sensing())])
    assert batch.cfg[0, C.SENSING_ON] == 1.0 and clean_batch.cfg[0, C.SENSING_ON] == 0.0
    gaps = []
    for k in (0, 10, 30, 60):
        ev = evs[k]
        truth = core.evaluate(states[k], clean_batch)
        np.testing.assert_allclose(ev.qf_err, truth.qf_err, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ev.qp_err, truth.qp_err, rtol=0, atol=1e-12)
        gaps.append(max(np.abs(ev.qf_err - ev.s_qf_err).max(), np.abs(ev.qp_err - ev.s_qp_err).max()))
    assert min(gaps) > 1e-3
    # the policy observes the sensed state: the gymnasium observation's robot positions are the sensed ones
    task = FormationTask(1, scen)
    task.reset_envs(np.zeros(1, dtype=np.int64), seeded_generators(0, 1))
    for _ in range(5):
        task.step(np.zeros((1, 6)))
    sp = task.ev.s_pos[0, :3]
    rel = ((sp - sp.mean(0)) / 2.0).astype(np.float32)
    got = FORMATION_OBSERVATION.unpack(task.obs[0], 3, 4)["robot.position"]
    np.testing.assert_allclose(got, rel, rtol=0, atol=1e-6)
    tp = task.state.pos[0, :3]
    assert np.abs(got - (tp - tp.mean(0)) / 2.0).max() > 1e-3
    assert np.array_equal(task.infos(0)["positions"], tp)  # the info keeps the truth


# --------------------------------------------------------------------------------------------------------
# actuator limits and the dynamic model through the task
# --------------------------------------------------------------------------------------------------------
def test_limits_never_exceeded_over_a_rollout_with_large_commands():
    """Limits on, dynamics off: residuals of up to 4 U_max on top of the baseline, random, for a whole episode;
    the velocities the robots move with are the clipped commands and never beyond 0.75 m/s, 1.75 rad/s."""
    fam = dc.replace(load_any("random"), robot=Robot(limits=True, u_max=0.75, w_max=1.75))
    t = FormationTask(4, fam, residual_scale=4.0, terminate_on_collision=False)
    t.reset_envs(np.arange(4), seeded_generators(3, 4))
    rng = np.random.default_rng(1)
    over = 0
    for _ in range(int(t.horizon.max())):
        t.step(rng.choice([-1.0, 1.0], (4, 6)) * rng.uniform(0.5, 1.0, (4, 6)))
        v = t.state.vel
        assert np.abs(v[..., 0]).max() <= 0.75 and np.abs(v[..., 1]).max() <= 1.75
        clipped = np.stack([np.clip(t.inputs[..., 0], -0.75, 0.75), np.clip(t.inputs[..., 1], -1.75, 1.75)], -1)
        assert np.array_equal(v, clipped)
        over += int((np.abs(t.inputs[..., 0]) > 0.75).sum() + (np.abs(t.inputs[..., 1]) > 1.75).sum())
    assert over > 1000  # the commands went far beyond the limits, often


def test_limits_clip_the_commands_before_the_dynamic_model():
    """Limits + dynamic model under a command X equal the dynamic model alone under clip(X), bit for bit, for the
    formation and a free robot. The model here has unit static gain and no coupling (th3 = th5 = 0,
    th4 = th6 = 1), so from inside the limits it never leaves them and the core's saturation of the model's
    velocities is a no-op: what is left is the clipping of the command before the model."""
    unit = (0.2604, 0.2509, 0.0, 1.0, 0.0, 1.0)
    base = exp1(free_robots=load("paper_exp2").free_robots[:1])
    on = dc.replace(base, robot=Robot(limits=True, dynamics=True, substeps=4, theta=unit))
    off = dc.replace(base, robot=Robot(limits=False, dynamics=True, substeps=4, theta=unit))
    b_on, s_on = batching.batch_from_scenarios([on])
    b_off, s_off = batching.batch_from_scenarios([off])
    s_raw = s_off.copy()
    rng = np.random.default_rng(2)
    beyond = 0
    for _ in range(80):
        x = rng.normal(0.0, 2.0, s_on.vel.shape)
        x[..., 1] *= 2.0
        clipped = np.stack([np.clip(x[..., 0], -0.75, 0.75), np.clip(x[..., 1], -1.75, 1.75)], -1)
        beyond += int((x != clipped).sum())
        s_on = core.advance(s_on, x, b_on)
        s_off = core.advance(s_off, clipped, b_off)
        s_raw = core.advance(s_raw, x, b_off)
        assert np.array_equal(s_on.pos, s_off.pos) and np.array_equal(s_on.vel, s_off.vel)
    assert beyond > 300
    assert np.abs(s_raw.pos - s_on.pos).max() > 0.1  # unclipped commands would have moved the robots elsewhere


def test_limits_never_exceeded_with_the_pioneer_dynamic_model():
    """The realistic family (limits, the identified model whose static gain 1/th4 exceeds 1, noise, delay),
    residuals of up to 4 U_max for a whole episode: the robots' velocities never exceed the limits; without the
    limits the same commands drive them far beyond."""
    fam = load_any("realistic")
    free = dc.replace(fam, robot=dc.replace(fam.robot, limits=False))
    runs = []
    for f in (fam, free):
        t = FormationTask(4, f, residual_scale=4.0, terminate_on_collision=False)
        t.reset_envs(np.arange(4), seeded_generators(8, 4))
        rng = np.random.default_rng(4)
        peak = np.zeros(2)
        for k in range(int(t.horizon.max())):
            a = np.ones((4, 6)) if k % 50 < 30 else rng.uniform(-1, 1, (4, 6))  # held saturation, then noise
            t.step(a)
            peak = np.maximum(peak, np.abs(t.state.vel).max(axis=(0, 1)))
        runs.append(peak)
    assert runs[0][0] <= 0.75 and runs[0][1] <= 1.75
    assert runs[0][0] == 0.75  # held at the limit (the unsaturated model would settle at 0.7526 m/s)
    assert runs[1][0] > 1.5 and runs[1][1] > 3.0


def test_dynamic_model_from_toml_step_response_through_the_task(tmp_path):
    """A scenario whose [robot] table turns the decoupled first-order model on (th3 = th5 = 0), in direct mode
    with a constant action: every robot's velocity is u(t) = u_ref/th4 (1 - exp(-th4 t / th1)) (and likewise
    omega) at every step, to 1e-12."""
    th = (0.2604, 0.2509, 0.0, 0.9965, 0.0, 1.0768)
    text = (envs_dir() / "paper_exp1.toml").read_text().replace(
        "[robot]\n", f"[robot]\ndynamics = true\nsubsteps = 7\ntheta = {list(th)}\n")
    p = tmp_path / "dyn.toml"
    p.write_text(text)
    t = FormationTask(1, str(p), action_mode="direct", terminate_on_collision=False)
    assert t.batch.cfg[0, C.DYN_ON] == 1.0 and tuple(t.batch.cfg[0, C.TH1 : C.TH1 + 6]) == th
    t.reset_envs(np.zeros(1, dtype=np.int64), seeded_generators(0, 1))
    a = np.tile([0.6, -0.4], 3)[None]
    u_ref, w_ref = 0.6 * 0.75, -0.4 * 1.75
    for k in range(1, 26):
        t.step(a)
        s = k * 0.1
        np.testing.assert_allclose(t.state.vel[0, :, 0], u_ref / th[3] * (1 - math.exp(-th[3] * s / th[0])), atol=1e-12)
        np.testing.assert_allclose(t.state.vel[0, :, 1], w_ref / th[5] * (1 - math.exp(-th[5] * s / th[1])), atol=1e-12)
    assert t.state.vel[0, 0, 0] == pytest.approx(u_ref / th[3], rel=1e-3)


def test_realistic_family_turns_every_option_on():
    t = FormationTask(2, "realistic")
    cfg = t.batch.cfg
    assert np.all(cfg[:, C.LIMITS_ON] == 1) and np.all(cfg[:, C.DYN_ON] == 1) and np.all(cfg[:, C.SENSING_ON] == 1)
    assert np.all(cfg[:, [C.U_MAX, C.W_MAX]] == [0.75, 1.75]) and np.all(cfg[:, C.DYN_SUBSTEPS] == 10)
    assert np.all(cfg[:, C.TH1 : C.TH1 + 6] == DEFAULT_THETA)
    assert np.all(cfg[:, [C.NOISE_POS, C.NOISE_PSI, C.NOISE_OBS, C.DELAY]] == [0.02, 0.02, 0.03, 1])
    assert t.state.hist_pos.shape[1] == 1
