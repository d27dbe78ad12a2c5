"""The gymnasium env ``NullSpaceFormation-v0`` (issue 3): registration, checkers, the residual baseline bit for
bit, action validation, determinism, info, N = 3..6, modes, collisions, rendering and video."""

from __future__ import annotations

import dataclasses
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID, crowded_family, fields, head_on_scenario, not_numeric, same
from gymnasium.utils.env_checker import check_env as gym_check_env

from nullspace_formation.frontends.env import NullSpaceFormationEnv
from nullspace_formation.frontends.vector import NullSpaceFormationVectorEnv
from nullspace_formation.rl.observation import obs_size
from nullspace_formation.rl.reward import REWARD_TERMS
from nullspace_formation.rl.task import REWARD_INFO_KEYS
from nullspace_formation.scenarios import batching
from nullspace_formation.scenarios.family import load_any
from nullspace_formation.scenarios.scenario import ScenarioError, load
from nullspace_formation.sim import core


def make(**kw) -> gym.Env:
    return gym.make(ENV_ID, **kw)


# --------------------------------------------------------------------------------------------------------
# registration and checkers
# --------------------------------------------------------------------------------------------------------
def test_registration():
    assert ENV_ID in gym.registry
    spec = gym.spec(ENV_ID)
    assert spec.max_episode_steps is None  # the env truncates at its scenario's horizon itself
    assert spec.vector_entry_point == "nullspace_formation.frontends.vector:NullSpaceFormationVectorEnv"
    env = make()
    assert isinstance(env.unwrapped, NullSpaceFormationEnv)
    assert env.unwrapped.task.horizon[0] == load_any("random").horizon_steps == 500
    env.close()
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")
    assert type(venv) is NullSpaceFormationVectorEnv
    venv.close()


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"scenario": "paper_exp2"}, {"n_robots": 5, "action_mode": "direct", "n_nearest_obstacles": 2},
     {"scenario": "realistic"}],
    ids=["default", "paper_exp2", "n5-direct", "realistic"],
)  # fmt: skip
def test_gymnasium_check_env_without_warnings(kwargs):
    env = make(**kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    env.close()


def test_sb3_check_env_without_warnings():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = make()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True)
    assert [str(w.message) for w in caught] == []
    env.close()


# --------------------------------------------------------------------------------------------------------
# residual mode: a zero action is the analytical controller, bit for bit
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper_exp1", "paper_exp2"])
def test_zero_residual_is_the_analytical_controller(name):
    scen = load(name)
    batch, state = batching.batch_from_scenarios([scen])
    log = core.rollout(batch, state)
    n, steps = scen.n, scen.horizon_steps

    env = make(scenario=name)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    _, info = env.reset(seed=0)
    pos, psi, base = [info["positions"]], [info["headings"]], [info["baseline_action"]]
    free = [info.get("free_robot_positions")]
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(zero)
        done = terminated or truncated
        pos.append(info["positions"])
        psi.append(info["headings"])
        base.append(info["baseline_action"])
        free.append(info.get("free_robot_positions"))
    assert not terminated and truncated and len(pos) == steps + 1
    assert np.array_equal(np.stack(pos), log.pos[:, 0, :n])
    assert np.array_equal(np.stack(psi), log.psi[:, 0, :n])
    # the baseline command of each step is what the rollout applied
    assert np.array_equal(np.stack(base[:-1]), log.inputs[:, 0, :n].reshape(steps, 2 * n))
    if scen.free_robots:
        assert np.array_equal(np.stack(free), log.pos[:, 0, n:])
    env.close()


# --------------------------------------------------------------------------------------------------------
# actions
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [(5,), (7,), (1, 6), (6, 1), (), (2, 3)])
def test_wrong_action_shape_names_expected_shape(shape):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        env.step(np.zeros(shape, dtype=np.float32))
    env.close()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("index", [0, 3, 5])
def test_non_finite_action_names_index(bad, index):
    env = make()
    env.reset(seed=0)
    a = np.zeros(6, dtype=np.float32)
    a[index] = bad
    with pytest.raises(ValueError, match=rf"non-finite.*index {index}\b"):
        env.step(a)
    env.close()


def test_out_of_box_actions_are_clipped():
    raw = np.array([3.0, -7.0, 1e30, -1e30, 0.5, 1.0 + 1e-6])
    results = []
    for a in (raw, np.clip(raw, -1.0, 1.0)):
        env = make()
        env.reset(seed=3)
        results.append([env.step(a) for _ in range(5)])
        env.close()
    assert same(results[0], results[1])
    # and the clipped action is not the zero action (the test sees the clipping, not a no-op)
    env = make()
    env.reset(seed=3)
    zero = env.step(np.zeros(6))
    assert not np.array_equal(zero[0], results[0][0][0])


def test_episodes_end_at_the_scenarios_own_horizon():
    """The step limit follows the scenario (here 60 s at 0.1 s: 600 steps), for gym.make and gym.make_vec
    alike; an explicit max_episode_steps still adds gymnasium's TimeLimit."""
    scen = dataclasses.replace(load("paper_exp1"), horizon_s=60.0, obstacles=(), free_robots=())
    assert scen.horizon_steps == 600
    env = make(scenario=scen)
    assert not any(isinstance(w, gym.wrappers.TimeLimit) for w in _wrappers(env))
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    steps, truncated = 0, False
    while not truncated and steps < 700:
        _, _, terminated, truncated, _ = env.step(zero)
        steps += 1
        assert not terminated
    assert (steps, truncated) == (600, True)
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", scenario=scen)
    venv.reset(seed=0)
    steps, trunc = 0, np.zeros(2, dtype=bool)
    while not trunc.any() and steps < 700:
        _, _, term, trunc, _ = venv.step(np.zeros(venv.action_space.shape, dtype=np.float32))
        steps += 1
        assert not term.any()
    assert steps == 600 and trunc.all()
    short = make(scenario=scen, max_episode_steps=20)
    assert isinstance(short, gym.wrappers.TimeLimit) and short.spec.max_episode_steps == 20
    for e in (env, venv, short):
        e.close()


def _wrappers(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


def test_bad_arguments_raise_clear_errors(tmp_path):
    with pytest.raises(TypeError, match="not_an_option"):
        make(not_an_option=1)
    with pytest.raises(ValueError, match="action_mode"):
        make(action_mode="torque")
    with pytest.raises(ValueError, match="residual_scale"):
        make(residual_scale=-1.0)
    with pytest.raises(ValueError, match="n_robots"):
        make(n_robots=2)
    with pytest.raises(ValueError, match="n_robots"):
        make(scenario="paper_exp1", n_robots=4)
    with pytest.raises(ValueError, match="render_mode"):
        NullSpaceFormationEnv(render_mode="ascii")
    with pytest.raises(ValueError, match="n_nearest_obstacles"):
        make(n_nearest_obstacles=-1)
    with pytest.raises(ValueError, match="w_effort"):
        make(w_effort=math.nan)
    with pytest.raises(ScenarioError, match="no_such_scenario"):
        make(scenario="no_such_scenario")
    # a scenario file with a misspelt field: the error names the file and the field
    bad = tmp_path / "typo.toml"
    bad.write_text(open(load("paper_exp1").source).read().replace("amplitude", "amplitud"))
    with pytest.raises(ScenarioError, match=r"typo\.toml: trajectory\.amplitud"):
        make(scenario=str(bad))
    fam = tmp_path / "fam.toml"
    fam.write_text(open(load_any("random").source).read().replace("count = [0, 4]", "count = [0, 40]"))
    with pytest.raises(ScenarioError, match=r"fam\.toml: obstacles\.count"):
        make(scenario=str(fam))


def test_closed_env_raises():
    env = make()
    env.reset(seed=0)
    env.action_space.seed(0)
    env.step(env.action_space.sample())
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros(6, dtype=np.float32))
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()
    raw = NullSpaceFormationEnv()
    with pytest.raises(RuntimeError, match="reset"):
        raw.step(np.zeros(6, dtype=np.float32))  # before the first reset


# --------------------------------------------------------------------------------------------------------
# determinism
# --------------------------------------------------------------------------------------------------------
def _episode(env, seed, actions):
    out = [env.reset(seed=seed)]
    for a in actions:
        step = env.step(a)
        out.append(step)
        if step[2] or step[3]:
            break
    return out


@pytest.mark.parametrize("kwargs", [{}, {"scenario": "realistic", "n_robots": 4}, {"action_mode": "direct"}],
                         ids=["default", "realistic-n4", "direct"])  # fmt: skip
def test_same_seed_same_episode(kwargs):
    env1, env2 = make(**kwargs), make(**kwargs)
    actions = np.random.default_rng(0).uniform(-1, 1, (500,) + env1.action_space.shape).astype(np.float32)
    first = _episode(env1, 11, actions)
    assert same(first, _episode(env2, 11, actions))
    # the same env reseeded after other episodes replays it too
    _episode(env1, 12, actions[:50])
    assert same(first, _episode(env1, 11, actions))
    # another seed draws another episode
    assert not np.array_equal(first[0][0], _episode(env2, 12, actions[:1])[0][0])
    env1.close()
    env2.close()


def test_unseeded_resets_follow_the_seed():
    env1, env2 = make(), make()
    env1.reset(seed=5)
    env2.reset(seed=5)
    for _ in range(3):
        assert same(env1.reset(), env2.reset())


# --------------------------------------------------------------------------------------------------------
# info
# --------------------------------------------------------------------------------------------------------
def _check_info(info, n, n_obs, n_free=0):
    m = 2 * n - 3
    shapes = {"positions": (n, 2), "headings": (n,), "obstacle_positions": (n_obs, 2),
              "obstacle_velocities": (n_obs, 2), "obstacle_active": (n_obs,), "baseline_action": (2 * n,),
              "shape_error": (m,), "posture_error": (3,), "phi": (n,), "clearance": (), "collision": (),
              "time": ()}  # fmt: skip
    for key, shape in shapes.items():
        assert np.shape(info[key]) == shape, key
    assert np.asarray(info["collision"]).dtype == bool
    assert np.asarray(info["obstacle_active"]).dtype == bool
    # one flat key per reward term, and only numbers and numeric arrays (every RL library batches them)
    assert [k for k in info if k.startswith("reward_")] == [f"reward_{t}" for t in REWARD_TERMS]
    assert not_numeric(info) == []
    if n_free:
        assert np.shape(info["free_robot_positions"]) == (n_free, 2)
    else:
        assert "free_robot_positions" not in info
    for key in ("positions", "headings", "baseline_action", "shape_error", "posture_error", "phi"):
        assert np.all(np.isfinite(info[key])), key


@pytest.mark.parametrize("scenario, n, n_obs, n_free", [(None, 3, 4, 0), ("paper_exp1", 3, 3, 0),
                                                         ("paper_exp2", 3, 0, 3)])  # fmt: skip
def test_info_keys_and_shapes(scenario, n, n_obs, n_free):
    env = make(scenario=scenario)
    obs, info = env.reset(seed=1)
    _check_info(info, n, n_obs, n_free)
    assert all(float(info[k]) == 0.0 for k in REWARD_INFO_KEYS)
    assert float(info["time"]) == 0.0
    env.action_space.seed(0)  # unseeded, 3 of 400 sampled actions collide in paper_exp2 within 29 steps
    a = env.action_space.sample()
    for k in range(1, 30):
        prev = info
        obs, reward, terminated, truncated, info = env.step(a)
        assert not (terminated or truncated), (k, info["collision"])
        _check_info(info, n, n_obs, n_free)
        assert float(info["time"]) == pytest.approx(0.1 * k)
        assert sum(info[k] for k in REWARD_INFO_KEYS) == pytest.approx(reward, rel=1e-12, abs=1e-12)
        assert isinstance(reward, float)
        # info and observation tell the same story (no sensing noise here)
        c = info["positions"].mean(axis=0)
        f = fields(obs, n)
        for i in range(n):
            assert f["robot.position"][i] == pytest.approx((info["positions"][i] - c) / 2.0, abs=1e-6)
            assert f["robot.heading"][i, 0] == pytest.approx(math.cos(info["headings"][i]), abs=1e-6)
            assert f["robot.baseline"][i] == pytest.approx(info["baseline_action"][2 * i : 2 * i + 2] / [0.75, 1.75],
                                                           abs=1e-6)  # fmt: skip
        assert f["rho.error"][:, 0] == pytest.approx(info["shape_error"][: n - 1], abs=1e-6)
        assert f["beta.error"][:, 0] == pytest.approx(info["shape_error"][n - 1 :] / math.pi, abs=1e-6)
        # the residual mode applies U_c + a * 0.3 * U_max: the observed velocity of the step
        for i in range(n):
            u = prev["baseline_action"][2 * i] + a[2 * i] * 0.3 * 0.75
            w = prev["baseline_action"][2 * i + 1] + a[2 * i + 1] * 0.3 * 1.75
            assert f["robot.velocity"][i] == pytest.approx([u / 0.75, w / 1.75], abs=1e-5)
        if np.any(info["obstacle_active"]):
            assert f["slot.present"][0, 0] == 1.0
    env.close()


# --------------------------------------------------------------------------------------------------------
# N, modes, collisions
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [3, 4, 5, 6])
@pytest.mark.parametrize("mode", ["residual", "direct"])
def test_n_robots(n, mode):
    k = 4 if n % 2 else 2
    env = make(n_robots=n, action_mode=mode, n_nearest_obstacles=k)
    assert env.observation_space.shape == (obs_size(n, k),)
    assert env.action_space.shape == (2 * n,)
    obs, info = env.reset(seed=n)
    env.action_space.seed(n)
    assert obs.shape == (obs_size(n, k),) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    _check_info(info, n, 4)
    for _ in range(20):
        obs, r, te, tr, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and math.isfinite(r)
        _check_info(info, n, 4)
        if te or tr:
            obs, info = env.reset()
    env.close()


def test_default_formation_keeps_shape_for_each_n():
    """With the baseline (zero residual) and no obstacles, each default shape reference N = 3..6 is reached
    from the scattered start without collision."""
    fam = load_any("random")
    fam = dataclasses.replace(fam, obstacles=dataclasses.replace(fam.obstacles, count=(0, 0)))
    for n in (3, 4, 5, 6):
        env = make(n_robots=n, scenario=fam)
        _, info = env.reset(seed=100 + n)
        zero = np.zeros(2 * n, dtype=np.float32)
        for _ in range(150):
            _, _, te, tr, info = env.step(zero)
            assert not te
        assert np.linalg.norm(info["shape_error"]) < 1e-2 and np.linalg.norm(info["posture_error"]) < 5e-2, n
        env.close()


def test_direct_mode_commands_are_the_action():
    env = make(action_mode="direct", scenario="paper_exp1", terminate_on_collision=False)
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(10):
        a = rng.uniform(-1.5, 1.5, 6)
        obs, r, _, _, info = env.step(a)
        ac = np.clip(a, -1, 1)
        assert fields(obs, 3)["robot.velocity"].ravel() == pytest.approx(ac, abs=1e-6)
        effort = -0.01 * np.mean(ac[0::2] ** 2 + ac[1::2] ** 2)
        assert info["reward_effort"] == pytest.approx(effort, rel=1e-9)
    # a zero direct action leaves the robots where they are
    before = env.unwrapped.task.infos(0)["positions"]
    _, _, _, _, info = env.step(np.zeros(6))
    assert np.allclose(info["positions"], before, atol=1e-12)
    env.close()


@pytest.mark.parametrize("terminate", [True, False])
def test_terminate_on_collision(terminate):
    env = make(scenario=head_on_scenario(), action_mode="direct", terminate_on_collision=terminate)
    env.reset(seed=0)
    zero = np.zeros(6, dtype=np.float32)
    for k in range(1, 60):  # noqa: B007  (k is the step of the hit, read below)
        _, r, te, tr, info = env.step(zero)
        if info["collision"]:
            break
        assert not te and info["reward_collision"] == 0.0
    else:
        pytest.fail("the head-on obstacle never hit the formation")
    assert 10 <= k <= 20 and info["clearance"] < 0  # robot 2, 1 m away, is hit after 1.3 s
    assert info["reward_collision"] == -10.0 and r <= -10.0
    assert te is terminate and not tr
    if not terminate:  # the episode goes on through the collision
        _, _, te, tr, info = env.step(zero)
        assert not te and not tr
    env.close()


def test_crowded_family_collides_under_random_direct_actions():
    env = make(scenario=crowded_family(), action_mode="direct", max_episode_steps=60)
    rng = np.random.default_rng(0)
    terminated = truncated = 0
    env.reset(seed=0)
    for _ in range(600):
        _, _, te, tr, info = env.step(rng.uniform(-1, 1, 6))
        if te:
            assert info["collision"]
        terminated += te
        truncated += tr and not te
        if te or tr:
            env.reset()
    assert terminated >= 3 and truncated >= 1


# --------------------------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------------------------
def test_rgb_array_render():
    env = make(render_mode="rgb_array", scenario="paper_exp1")
    env.reset(seed=0)
    frames = [env.render()]
    env.action_space.seed(0)
    for _ in range(5):
        env.step(env.action_space.sample())
    frames.append(env.render())
    for f in frames:
        assert isinstance(f, np.ndarray) and f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3
        assert f.shape[0] >= 100 and f.shape[1] >= 100
        colors = np.unique(f.reshape(-1, 3), axis=0)
        assert len(colors) >= 20  # background, grid, path, robots in their colours, obstacles, text
        # the robots' colours are drawn (robot 1 red, robot 2 blue, robot 3 green)
        for rgb in ((0xD6, 0x27, 0x28), (0x1F, 0x77, 0xB4), (0x2C, 0xA0, 0x2C)):
            assert np.any(np.all(f == rgb, axis=-1)), rgb
    assert not np.array_equal(frames[0], frames[1])
    env.close()
    silent = make()
    silent.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert silent.unwrapped.render() is None


def test_record_video(tmp_path):
    pytest.importorskip("moviepy")
    env = make(render_mode="rgb_array", max_episode_steps=15)
    env = gym.wrappers.RecordVideo(env, str(tmp_path / "videos"), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    env.action_space.seed(0)
    done = False
    while not done:
        _, _, te, tr, _ = env.step(env.action_space.sample())
        done = te or tr
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_the_residual_term_prices_the_clipped_action():
    """``w_residual * mean_i(a_2i^2 + a_2i+1^2)`` on the clipped action: zero for the baseline's zero action, and
    independent of the rest of the reward."""
    env = gym.make("NullSpaceFormation-v0", w_residual=2.0, terminate_on_collision=False)
    env.reset(seed=3)
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
    assert info["reward_residual"] == 0.0
    a = np.full(env.action_space.shape, 0.5, np.float32)
    a[0] = 3.0  # clipped to 1
    _, r, _, _, info = env.step(a)
    n = env.action_space.shape[0] // 2
    want = -2.0 * (1.0 + 0.25 * (2 * n - 1)) / n
    assert info["reward_residual"] == pytest.approx(want, rel=1e-12)
    assert r == pytest.approx(sum(info[f"reward_{t}"] for t in REWARD_TERMS), rel=1e-12)
    env0 = gym.make("NullSpaceFormation-v0", terminate_on_collision=False)  # default weight 0: the term is off
    env0.reset(seed=3)
    assert env0.step(a)[4]["reward_residual"] == 0.0


def test_nearest_source_distance_reads_the_observation_layout():
    """From the observation alone, each robot's distance to the nearest observed obstacle: on the paper's
    Experiment 1 (no sensor noise, every obstacle in a slot) it equals the distance in the true state."""
    from nullspace_formation.rl.observation import nearest_source_distance
    from nullspace_formation.rl.task import FormationTask

    task = FormationTask(1, "paper_exp1", n_nearest_obstacles=6)
    task.reset_envs(np.arange(1), [np.random.default_rng(0)])
    for _ in range(3):
        n = task.n
        pos, obs_pos = task.state.pos[0, :n], task.ev.obs_pos[0]
        want = np.linalg.norm(pos[:, None] - obs_pos[None], axis=-1).min(axis=1)
        np.testing.assert_allclose(nearest_source_distance(task.obs, n, 6)[0], want, rtol=1e-5)  # float32 obs
        task.step(np.zeros((1, task.action_size)))
    assert np.all(nearest_source_distance(task.obs, task.n, 0) == np.inf)  # no slots: nothing observed


def test_nearest_source_distance_ahead_is_the_closest_approach():
    """``ahead_s``: the closest approach within that many seconds, the source at its observed velocity and the
    robots at the reference velocity (a synthetic observation: one robot at the centroid, one slot)."""
    from nullspace_formation.rl.observation import (
        FORMATION_OBSERVATION,
        OBS_VEL_SCALE,
        POS_SCALE,
        REF_VEL_SCALE,
        nearest_source_distance,
        obs_size,
    )

    n, k = 3, 1

    def obs(vx, ref_vx=0.0):
        o = np.zeros((1, obs_size(n, k)))
        f = FORMATION_OBSERVATION.unpack(o, n, k)  # views into o
        # robots 1 and 2 behind robot 0, at the centroid's x - 1
        f["robot.position"][0] = np.array([[0.0, 0.0], [-1.0, 1.0], [-1.0, -1.0]]) / POS_SCALE
        f["posture.reference_velocity"][0, 0] = ref_vx / REF_VEL_SCALE, 0.0
        f["slot.present"][0, 0] = 1.0
        f["slot.position"][0, 0] = 3.0 / POS_SCALE, 0.0
        f["slot.velocity"][0, 0] = vx / OBS_VEL_SCALE, 0.0
        return o

    approaching = obs(-1.0)
    np.testing.assert_allclose(nearest_source_distance(approaching, n, k)[0, 0], 3.0)
    np.testing.assert_allclose(nearest_source_distance(approaching, n, k, 1.0)[0, 0], 2.0)
    np.testing.assert_allclose(nearest_source_distance(approaching, n, k, 10.0)[0], [0.0, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(nearest_source_distance(obs(1.0), n, k, 10.0)[0, 0], 3.0)  # moving away
    np.testing.assert_allclose(nearest_source_distance(obs(-1.0, -1.0), n, k, 10.0)[0, 0], 3.0)  # moving along


def test_the_residual_gate_runs_the_baseline_away_from_obstacles():
    """``residual_gate=g``: a robot farther than 2 g from every observed obstacle gets no residual (the step is
    the zero action's, bit for bit); within g it gets all of it."""
    from nullspace_formation.rl.task import FormationTask

    def run(gate, action):
        task = FormationTask(1, "paper_exp1", residual_gate=gate, terminate_on_collision=False)
        task.reset_envs(np.arange(1), [np.random.default_rng(0)])
        gates, pos = [], []
        for _ in range(40):
            gates.append(task.action_gate()[0].copy())
            task.step(np.full((1, task.action_size), action))
            pos.append(task.state.pos[0].copy())
        return np.array(gates), np.array(pos)

    g_far, p_far = run(0.01, 0.7)  # 2 g = 2 cm: the robots never come that close
    _, p_zero = run(None, 0.0)
    assert np.all(g_far == 0.0) and np.array_equal(p_far, p_zero)
    g_big, p_big = run(100.0, 0.7)  # the largest gate: every obstacle of paper_exp1 is within 100 m
    _, p_plain = run(None, 0.7)
    assert np.all(g_big == 1.0) and np.array_equal(p_big, p_plain)
    g_mid, _ = run(1.0, 0.7)
    assert np.all((g_mid >= 0.0) & (g_mid <= 1.0))


@pytest.mark.parametrize(
    "kw, err, needle",
    [({"residual_gate": 0.0}, ValueError, "residual_gate must be None or a number from 0.001 to 100 m, got 0.0"),
     ({"residual_gate": -1.0}, ValueError, "residual_gate must be None or a number from 0.001 to 100 m, got -1.0"),
     ({"residual_gate": 101}, ValueError, "residual_gate must be None or a number from 0.001 to 100 m, got 101"),
     ({"residual_gate": "1"}, TypeError, "residual_gate must be None or a number from 0.001 to 100 m, got '1' (str)"),
     ({"residual_gate": 1.0, "action_mode": "direct"}, ValueError, "needs action_mode='residual'")],
)  # fmt: skip
def test_bad_residual_gates_are_errors(kw, err, needle):
    with pytest.raises(err) as exc:
        gym.make(ENV_ID, **kw)
    assert needle in str(exc.value)
