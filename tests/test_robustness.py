"""Robustness of the RL front ends (issue 3, hypothesis).

1. Observations are always finite and inside the observation space, and rewards and the true state finite,
   over random actions (extreme finite values included) and random scenarios: random families (random
   ranges, robots 3..6, sensing and actuator options) with random seeds, direct and residual modes. The
   steps are batched in the native vector env to keep this fast (about 45,000 env-steps in all).
2. Every accepted setting (each numeric kwarg anywhere in its range of ``rl/validation.py``'s ``RANGES``,
   both action modes, the gate on or off) keeps rewards, observations and the state finite, at extreme
   actions and over whole episodes at the ranges' ends.
3. Bad input (actions of the wrong shape or dtype, garbage objects) always raises ValueError and never
   corrupts the state: the env steps afterwards exactly as a twin that never saw the bad input.
"""

from __future__ import annotations

import dataclasses as dc

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID, same
from hypothesis import given, settings
from hypothesis import strategies as st

from nullspace_formation.physics.trajectory import TRAJ_KINDS
from nullspace_formation.rl.validation import OPTIONAL, RANGES, WEIGHTS
from nullspace_formation.scenarios.family import Family, load_any
from nullspace_formation.scenarios.scenario import Robot, Sensing

B = 12  # below the core's parallel threshold: the serial path is fastest on 2 busy cores; the kernels are
#        the same per environment, and the parallel path is covered in test_core.py and test_vector.py
B_PARALLEL = 64
STEPS = 60
HORIZON = 25  # short episodes: the autoreset path runs often
EXTREMES = np.array([0.0, 1.0, -1.0, 1e300, -1e300, np.finfo(np.float64).max, -np.finfo(np.float64).max, 1e-300,
                     -5e-324, 1e6, -1e6, 3.0, -3.0])  # fmt: skip


def _range(draw, lo, hi, min_width=0.0):
    a = draw(st.floats(lo, hi - min_width))
    b = draw(st.floats(a + min_width, hi))
    return (a, b)


@st.composite
def families(draw) -> Family:
    base = load_any(draw(st.sampled_from(["random", "realistic"])))
    kinds = draw(st.lists(st.sampled_from(sorted(TRAJ_KINDS)), min_size=1, max_size=5, unique=True))
    c0 = draw(st.integers(0, 8))
    c1 = draw(st.integers(c0, 8))
    ref = dc.replace(base.reference, kinds=tuple(kinds), speed=_range(draw, 0.05, 0.7),
                     amplitude=_range(draw, 0.0, 3.0), wavelength=_range(draw, 2.0, 20.0),
                     radius=_range(draw, 1.0, 10.0), lemniscate_size=_range(draw, 1.0, 10.0),
                     segment=_range(draw, 0.5, 8.0), turn_deg=_range(draw, -180.0, 180.0),
                     theta_deg=_range(draw, -180.0, 180.0))  # fmt: skip
    obs = dc.replace(base.obstacles, count=(c0, c1), moving_probability=draw(st.floats(0.0, 1.0)),
                     speed=_range(draw, 0.0, 2.0), lateral_offset_m=_range(draw, -2.0, 2.0),
                     encounter_time_s=_range(draw, 0.0, 50.0), min_start_distance_m=draw(st.floats(0.0, 3.0)))  # fmt: skip
    start = dc.replace(base.start, scatter_m=draw(st.floats(0.0, 1.0)),
                       heading_spread_deg=draw(st.floats(0.0, 180.0)))  # fmt: skip
    robot = dc.replace(base.robot, limits=draw(st.booleans()), dynamics=draw(st.booleans()),
                       substeps=draw(st.integers(1, 10)))  # fmt: skip
    sensing = Sensing(position_std=draw(st.sampled_from([0.0, 0.02, 0.2])),
                      heading_std=draw(st.sampled_from([0.0, 0.05])),
                      obstacle_position_std=draw(st.sampled_from([0.0, 0.03, 0.3])),
                      delay_steps=draw(st.integers(0, 3)))  # fmt: skip
    return dc.replace(base, name="hypothesis", reference=ref, obstacles=obs, start=start, robot=robot,
                      sensing=sensing)  # fmt: skip


@st.composite
def env_kwargs(draw) -> dict:
    return {
        "scenario": draw(families()),
        "n_robots": draw(st.integers(3, 6)),
        "action_mode": draw(st.sampled_from(["residual", "direct"])),
        "residual_scale": draw(st.sampled_from([0.0, 0.3, 1.0, 5.0])),
        "n_nearest_obstacles": draw(st.integers(0, 6)),
        "terminate_on_collision": draw(st.booleans()),
        "w_proximity": draw(st.sampled_from([0.0, 1.0])),
    }


def _actions(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform in [-2, 2], with about a third of the entries replaced by extreme finite values."""
    a = rng.uniform(-2.0, 2.0, shape)
    mask = rng.random(shape) < 0.33
    a[mask] = rng.choice(EXTREMES, size=int(mask.sum()))
    return a


def _check_state(venv, obs, rew=None):
    space = venv.single_observation_space
    assert obs.dtype == np.float32 and np.all(np.isfinite(obs))
    assert venv.observation_space.contains(obs), f"max |obs| = {np.abs(obs).max()}"
    assert all(space.contains(o) for o in obs)
    t = venv.task
    assert np.all(np.isfinite(t.state.pos)) and np.all(np.isfinite(t.state.psi)) and np.all(np.isfinite(t.state.vel))
    assert np.all(np.isfinite(t.ev.u_base)) and np.all(np.isfinite(t.ev.phi))
    if rew is not None:
        assert np.all(np.isfinite(rew))


@settings(max_examples=50)
@given(kwargs=env_kwargs(), seed=st.integers(0, 2**32 - 1))
def test_vector_observations_always_finite_and_in_space(kwargs, seed):
    venv = gym.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point", max_episode_steps=HORIZON,
                        **kwargs)  # fmt: skip
    obs, _ = venv.reset(seed=seed)
    _check_state(venv, obs)
    rng = np.random.default_rng(seed)
    ends = 0
    for _ in range(STEPS):
        obs, rew, term, trunc, info = venv.step(_actions(rng, venv.action_space.shape))
        _check_state(venv, obs, rew)
        assert np.all(rew <= 0.0)  # costs
        assert np.all(np.isfinite(info["clearance"]))
        ends += int((term | trunc).sum())
    assert ends >= B  # every sub-environment ended at least once (HORIZON < STEPS)
    venv.close()


@settings(max_examples=8)
@given(kwargs=env_kwargs(), seed=st.integers(0, 2**32 - 1))
def test_single_env_observations_always_finite(kwargs, seed):
    env = gym.make(ENV_ID, max_episode_steps=HORIZON, **kwargs)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(2 * HORIZON + 5):
        assert env.observation_space.contains(obs) and np.all(np.isfinite(obs))
        obs, r, te, tr, info = env.step(_actions(rng, env.action_space.shape))
        assert np.isfinite(r) and np.all(np.isfinite(info["positions"]))
        if te or tr:
            obs, _ = env.reset()
    env.close()


def test_extreme_configurations_stay_finite():
    """Hand-picked corners: every robot at its slot with the same heading; scatter that lets robots start
    almost on top of each other; obstacles everywhere; fast dynamics."""
    fam = load_any("random")
    corners = [
        dc.replace(fam, start=dc.replace(fam.start, scatter_m=0.0, heading_spread_deg=0.0)),
        dc.replace(fam, start=dc.replace(fam.start, scatter_m=5.0, heading_spread_deg=180.0)),
        dc.replace(fam, obstacles=dc.replace(fam.obstacles, count=(8, 8), min_start_distance_m=0.0,
                                             encounter_time_s=(0.0, 1.0), lateral_offset_m=(0.0, 0.0))),
        dc.replace(fam, robot=Robot(limits=True, dynamics=True, substeps=1)),
    ]  # fmt: skip
    for f in corners:
        for mode in ("residual", "direct"):
            venv = gym.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point", scenario=f,
                                action_mode=mode, n_robots=6, max_episode_steps=HORIZON,
                                terminate_on_collision=False)  # fmt: skip
            obs, _ = venv.reset(seed=1)
            rng = np.random.default_rng(1)
            for _ in range(40):
                _check_state(venv, obs)
                obs, rew, *_ = venv.step(_actions(rng, venv.action_space.shape))
                assert np.all(np.isfinite(rew))


@pytest.mark.parametrize("mode", ["residual", "direct"])
def test_parallel_path_stays_finite(mode, parallel_from_16):
    """The batch above the parallel threshold, over the crowded realistic family with N = 5."""
    fam = load_any("realistic")
    fam = dc.replace(fam, obstacles=dc.replace(fam.obstacles, count=(4, 8), encounter_time_s=(0.0, 3.0)))
    venv = gym.make_vec(ENV_ID, num_envs=B_PARALLEL, vectorization_mode="vector_entry_point", scenario=fam,
                        action_mode=mode, residual_scale=2.0, n_robots=5, max_episode_steps=HORIZON)  # fmt: skip
    obs, _ = venv.reset(seed=2)
    rng = np.random.default_rng(2)
    for _ in range(STEPS):
        _check_state(venv, obs)
        obs, rew, *_ = venv.step(_actions(rng, venv.action_space.shape))
        assert np.all(np.isfinite(rew))


# --------------------------------------------------------------------------------------------------------
# every accepted setting keeps rewards and observations finite
# --------------------------------------------------------------------------------------------------------
def _in_range(name: str):
    """Any value of the setting ``name`` that its range accepts (hypothesis favours the ends), or None where
    None is its default."""
    r = RANGES[name]
    values = (st.integers(int(r.lo), int(r.hi)) if r.integer
              else st.floats(r.lo, r.hi, allow_nan=False))  # fmt: skip
    return st.one_of(st.none(), values) if name in OPTIONAL else values


@st.composite
def accepted_settings(draw) -> dict:
    """Every task kwarg of RANGES drawn from its range (``num_envs`` from 1 to 8: a million environments would
    only take memory), with a shipped family and either action mode."""
    kw = {name: draw(_in_range(name)) for name in ("residual_scale", "n_robots", "n_nearest_obstacles",
                                                     "max_episode_steps", *WEIGHTS)}  # fmt: skip
    kw["action_mode"] = draw(st.sampled_from(["residual", "direct"]))
    if kw["action_mode"] == "residual":
        kw["residual_gate"] = draw(_in_range("residual_gate"))
    kw["scenario"] = draw(st.sampled_from(["random", "realistic"]))
    kw["terminate_on_collision"] = draw(st.booleans())
    return kw


def _check_finite_steps(venv, steps: int, seed: int) -> None:
    obs, _ = venv.reset(seed=seed)
    _check_state(venv, obs)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs, rew, term, trunc, info = venv.step(_actions(rng, venv.action_space.shape))
        _check_state(venv, obs, rew)
        assert np.all(rew <= 0.0)
        for key in ("clearance", "shape_error", "posture_error", "phi", "baseline_action", *[f"reward_{w[2:]}" for w in WEIGHTS]):
            assert np.all(np.isfinite(info[key])), key
        # what SB3 hands its learners: the rewards as float32
        assert np.all(np.isfinite(rew.astype(np.float32)))


@settings(max_examples=40, deadline=None)
@given(kwargs=accepted_settings(), num_envs=st.integers(1, 8), seed=st.integers(0, 2**32 - 1))
def test_every_accepted_setting_keeps_rewards_and_observations_finite(kwargs, num_envs, seed):
    venv = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    _check_finite_steps(venv, STEPS, seed)
    venv.close()


@pytest.mark.parametrize("scenario", ["random", "realistic"])
def test_the_ranges_ends_stay_finite_over_whole_episodes(scenario):
    """The largest residual, the heaviest weights, the most obstacle slots, the largest formation, bang-bang
    actions and no collision ending the episode: 500 steps (a whole episode of both families)."""
    top = {name: RANGES[name].hi for name in ("residual_scale", "n_robots", "n_nearest_obstacles", *WEIGHTS)}
    venv = gym.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point", scenario=scenario,
                        terminate_on_collision=False, **{k: int(v) if RANGES[k].integer else v for k, v in top.items()})  # fmt: skip
    _check_finite_steps(venv, 500, seed=3)
    venv.close()


# --------------------------------------------------------------------------------------------------------
# bad input never corrupts the state
# --------------------------------------------------------------------------------------------------------
def _garbage(draw, shape):
    kind = draw(st.sampled_from(["shape", "dtype", "object", "nonfinite"]))
    if kind == "shape":
        dims = draw(st.lists(st.integers(0, 7), min_size=0, max_size=3).filter(lambda d: tuple(d) != shape))
        return np.zeros(dims, dtype=draw(st.sampled_from([np.float32, np.float64, np.int64])))
    if kind == "dtype":
        dt = draw(st.sampled_from(["U3", "S2", "complex128", "O", "datetime64[s]", "timedelta64[s]"]))
        return np.zeros(shape, dtype=dt)
    if kind == "object":
        return draw(st.sampled_from([None, "left", {"a": 1}, [[1, 2], [3]], object(), b"\x00" * 8,
                                     [["x"] * shape[-1]] * (shape[0] if len(shape) == 2 else 1)]))  # fmt: skip
    a = np.zeros(shape)
    flat = draw(st.integers(0, a.size - 1))
    a.flat[flat] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    return a


@st.composite
def garbage_for(draw, shape):
    return _garbage(draw, shape)


@settings(max_examples=60)
@given(data=st.data())
def test_bad_actions_raise_and_never_corrupt_the_vector_env(data):
    num = data.draw(st.sampled_from([1, 5, 12]))
    kw = {"max_episode_steps": 6}
    venv = gym.make_vec(ENV_ID, num_envs=num, vectorization_mode="vector_entry_point", **kw)
    twin = gym.make_vec(ENV_ID, num_envs=num, vectorization_mode="vector_entry_point", **kw)
    venv.reset(seed=3)
    twin.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(data.draw(st.integers(1, 8))):
        for _ in range(data.draw(st.integers(0, 3))):
            bad = data.draw(garbage_for((num, 6)))
            with pytest.raises(ValueError):
                venv.step(bad)
        a = rng.uniform(-1, 1, (num, 6))
        assert same(venv.step(a), twin.step(a))


@settings(max_examples=40)
@given(bad=garbage_for((6,)), steps_before=st.integers(0, 7))
def test_bad_actions_raise_and_never_corrupt_the_single_env(bad, steps_before):
    env = gym.make(ENV_ID, max_episode_steps=8)
    twin = gym.make(ENV_ID, max_episode_steps=8)
    env.reset(seed=9)
    twin.reset(seed=9)
    a = np.full(6, 0.25, dtype=np.float32)
    for _ in range(steps_before):
        env.step(a)
        twin.step(a)
    with pytest.raises(ValueError):
        env.step(bad)
    with pytest.raises(ValueError):
        env.step(bad)
    assert same(env.step(a), twin.step(a))


@settings(max_examples=20)
@given(bad=garbage_for((3, 6)))
def test_bad_actions_raise_and_never_corrupt_the_sb3_adapter(bad):
    pytest.importorskip("stable_baselines3")
    from nullspace_formation.frontends.sb3 import make_vec_env

    venv, twin = make_vec_env(3, seed=2, max_episode_steps=5), make_vec_env(3, seed=2, max_episode_steps=5)
    venv.reset()
    twin.reset()
    a = np.full((3, 6), -0.5, dtype=np.float32)
    for _ in range(4):
        with pytest.raises(ValueError):
            venv.step(bad)
        assert same(venv.step(a)[:3], twin.step(a)[:3])
