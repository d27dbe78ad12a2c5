"""The PettingZoo ParallelEnv (issue 5): API and seed tests, frames, zero residuals = the analytical baseline =
the gymnasium env's trajectory, the agent observation (size, one-hot, content), collisions, bad actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID, agent_fields, fields, head_on_scenario, not_numeric, same

pettingzoo = pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

import nullspace_formation  # noqa: E402
from nullspace_formation.frontends.pettingzoo_env import NullSpaceFormationParallelEnv  # noqa: E402
from nullspace_formation.rl.observation import agent_obs_size  # noqa: E402
from nullspace_formation.rl.reward import REWARD_TERMS  # noqa: E402
from nullspace_formation.scenarios import batching  # noqa: E402
from nullspace_formation.scenarios.scenario import load  # noqa: E402
from nullspace_formation.sim import core  # noqa: E402

KW = [{}, {"scenario": "paper_exp2"}]
IDS = ["random-family", "paper_exp2-free-robots"]


def zeros(env):
    return {a: np.zeros(2, dtype=np.float32) for a in env.agents}


# --------------------------------------------------------------------------------------------------------
# PettingZoo's own tests
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs", KW, ids=IDS)
@pytest.mark.filterwarnings("ignore:NullSpaceFormationParallelEnv.reset. unknown options")  # the API test's own
def test_pettingzoo_api_and_seed_tests(kwargs):
    env = nullspace_formation.parallel_env(**kwargs)
    assert isinstance(env, NullSpaceFormationParallelEnv) and isinstance(env, pettingzoo.ParallelEnv)
    parallel_api_test(env, num_cycles=300)
    parallel_seed_test(lambda: nullspace_formation.parallel_env(**kwargs))


@pytest.mark.parametrize("kwargs", KW, ids=IDS)
def test_same_seed_same_episode_whole_horizon(kwargs):
    """PettingZoo's seed test stops after one step (it tests ``any(dict)``); this runs whole episodes."""
    def episode(env, seed, steps=500):
        obs, infos = env.reset(seed=seed)
        out = [(obs, infos)]
        rng = np.random.default_rng(1)
        while env.agents and len(out) <= steps:
            out.append(env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}))
        return out

    e1, e2 = nullspace_formation.parallel_env(**kwargs), nullspace_formation.parallel_env(**kwargs)
    a = episode(e1, 42)
    assert len(a) > 100 and not e1.agents  # to the end: truncated at the horizon or terminated by a collision
    assert len(a) == 501 or a[-1][2]["robot_0"]
    assert same(a, episode(e2, 42))
    assert same(a, episode(e1, 42))  # the same env reseeded replays it
    b = episode(e2, 43, steps=3)
    if kwargs:  # a fixed scenario: another seed, the same start
        assert same(a[0][0], b[0][0])
    else:
        assert not same(a[0][0], b[0][0])


# --------------------------------------------------------------------------------------------------------
# frames
# --------------------------------------------------------------------------------------------------------
def test_rgb_array_frames():
    env = nullspace_formation.parallel_env(scenario="paper_exp2", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    assert first.shape[0] >= 100 and first.shape[1] >= 100
    colours = np.unique(first.reshape(-1, 3), axis=0)
    assert len(colours) >= 8  # background, robots, obstacles, path, text ...
    for _ in range(30):
        env.step(zeros(env))
    later = env.render()
    assert later.shape == first.shape and not np.array_equal(later, first)  # the robots moved
    assert env.metadata["render_fps"] == 10
    plain = nullspace_formation.parallel_env()
    plain.reset(seed=0)
    assert plain.render() is None
    with pytest.raises(ValueError, match="render_mode"):
        nullspace_formation.parallel_env(render_mode="human")


# --------------------------------------------------------------------------------------------------------
# zero residuals: the analytical baseline, and the gymnasium env's trajectory
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper_exp1", "paper_exp2"])
def test_joint_zero_residuals_are_the_analytical_baseline(name):
    scen = load(name)
    lg = core.rollout(*batching.batch_from_scenarios([scen]))
    env = nullspace_formation.parallel_env(scenario=name)
    obs, infos = env.reset(seed=3)
    n = scen.n
    k = 0
    while True:
        assert np.array_equal(env.task.state.pos[0], lg.pos[k, 0]), k  # formation and free robots
        assert np.array_equal(env.task.state.psi[0], lg.psi[k, 0]), k
        for i, a in enumerate(env.possible_agents):
            assert np.array_equal(infos[a]["position"], lg.pos[k, 0, i])
            if k < lg.inputs.shape[0]:
                assert np.array_equal(infos[a]["baseline_action"], lg.inputs[k, 0, i])
        if not env.agents:
            break
        obs, rew, term, trunc, infos = env.step(zeros(env))
        k += 1
    assert k == scen.horizon_steps == 500 and all(trunc.values()) and not any(term.values())
    assert np.abs(lg.pos[-1, 0, :n] - lg.pos[0, 0, :n]).max() > 5.0


@pytest.mark.parametrize("seed", [0, 1, 7, 2024])
@pytest.mark.parametrize("actions", ["zero", "random"])
def test_same_trajectory_as_the_gymnasium_env(seed, actions):
    """Default random family, same seed: zero (and random) joint actions give the gymnasium env's trajectory,
    rewards and episode ends bit for bit, and ``state()`` is the gymnasium observation."""
    genv = gym.make(ENV_ID)
    penv = nullspace_formation.parallel_env()
    gobs, ginfo = genv.reset(seed=seed)
    pobs, pinfos = penv.reset(seed=seed)
    assert np.array_equal(penv.state(), gobs) and penv.state().shape == penv.state_space.shape
    rng = np.random.default_rng(seed)
    steps = 0
    while penv.agents:
        joint = rng.uniform(-1, 1, 6).astype(np.float32) if actions == "random" else np.zeros(6, np.float32)
        gobs, grew, gterm, gtrunc, ginfo = genv.step(joint)
        pobs, prew, pterm, ptrunc, pinfos = penv.step({f"robot_{i}": joint[2 * i : 2 * i + 2] for i in range(3)})
        steps += 1
        assert np.array_equal(penv.state(), gobs), steps
        assert all(r == grew for r in prew.values())
        assert all(t == gterm for t in pterm.values()) and all(t == gtrunc for t in ptrunc.values())
        for i in range(3):
            assert np.array_equal(pinfos[f"robot_{i}"]["position"], ginfo["positions"][i])
        if gterm or gtrunc:
            break
    assert not penv.agents and (steps == 500 or gterm)
    genv.close()


# --------------------------------------------------------------------------------------------------------
# the agent observation
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [3, 4, 5, 6])
@pytest.mark.parametrize("k", [4, 2])
def test_agent_observation_size(n, k):
    env = nullspace_formation.parallel_env(n_robots=n, n_nearest_obstacles=k)
    size = agent_obs_size(n, k)
    assert env.possible_agents == [f"robot_{i}" for i in range(n)]
    obs, _ = env.reset(seed=n)
    for a in env.possible_agents:
        assert env.observation_space(a).shape == (size,) and env.action_space(a).shape == (2,)
        assert obs[a].shape == (size,) and obs[a].dtype == np.float32 and env.observation_space(a).contains(obs[a])


@pytest.mark.parametrize("n", [3, 5])
def test_agent_observation_content(n):
    """One-hot index; the shared errors and the agent's own 9 values are the gymnasium observation's; teammates
    are relative to the agent, nearest first; obstacle slots hold the agent's nearest obstacles."""
    env = nullspace_formation.parallel_env(n_robots=n)
    for seed in range(50):  # the first episode with at least two obstacles
        env.reset(seed=seed)
        if (env.task.batch.obs_kind[0] != 0).sum() >= 2:
            break
    for _ in range(25):
        obs, *_ , infos = env.step(zeros(env))
    g = env.state()
    whole = fields(g, n)
    pos = env.task.state.pos[0, :n]
    obstacles = [(p, v) for p, v, on in zip(env.task.ev.obs_pos[0], env.task.ev.obs_vel[0], env.task.batch.obs_kind[0], strict=True)
                 if on]  # fmt: skip
    for i, a in enumerate(env.possible_agents):
        o = agent_fields(obs[a], n)
        for name in ("rho.error", "beta.error", "posture.position_error", "posture.heading_error",
                     "posture.reference_velocity"):  # fmt: skip
            assert np.array_equal(o[name], whole[name]), name  # shape and posture errors, reference velocity
        assert np.array_equal(o["index.one_hot"][:, 0], np.eye(n)[i])
        for part in ("position", "heading", "velocity", "baseline", "potential"):
            assert np.array_equal(o[f"own.{part}"][0], whole[f"robot.{part}"][i]), part
        # obstacles nearest to the agent
        near = sorted(obstacles, key=lambda pv: np.hypot(*(pv[0] - pos[i])))[:4]
        assert o["slot.present"][:, 0].tolist() == [1.0] * len(near) + [0.0] * (4 - len(near))
        assert not o["slot.position"][len(near) :].any() and not o["slot.velocity"][len(near) :].any()
        for j, (p, v) in enumerate(near):
            np.testing.assert_allclose(o["slot.position"][j], (p - pos[i]) / 2.0, atol=1e-6)
            np.testing.assert_allclose(o["slot.velocity"][j], v, atol=1e-6)
        # teammates relative to the agent, nearest first
        mates = o["teammate.position"]
        others = sorted((j for j in range(n) if j != i), key=lambda j: np.hypot(*(pos[j] - pos[i])))
        np.testing.assert_allclose(mates, (pos[others] - pos[i]) / 2.0, atol=1e-6)
        assert np.all(np.diff(np.hypot(mates[:, 0], mates[:, 1])) >= 0)
        # per-agent infos: its own effort and potential, the team's terms
        u = env.task.inputs[0, i]
        assert infos[a]["effort"] == pytest.approx((u[0] / 0.75) ** 2 + (u[1] / 1.75) ** 2)
        assert infos[a]["phi"] == env.task.ev.phi[0, i]
        assert [k for k in infos[a] if k.startswith("reward_")] == [f"reward_{t}" for t in REWARD_TERMS]
        assert not_numeric(infos[a]) == []  # flat numbers and numeric arrays: every library can batch them
    assert len(obstacles) >= 2
    team_effort = infos["robot_0"]["reward_effort"]
    assert team_effort == pytest.approx(-0.01 * np.mean([infos[a]["effort"] for a in env.possible_agents]))


@pytest.mark.parametrize("name,kw", [("paper_exp2", {}), ("random", {"n_robots": 4})], ids=["free-robots", "n4"])
def test_agent_observe_parallel_and_rows_equal_the_serial_batch(name, kw, parallel_from_16, monkeypatch):
    """``agent_observe`` on numba's threads (B >= the threshold) gives the serial pass's bits (races, chunk
    bounds); with ``idx`` it writes those environments' rows and no others; bad indices raise before anything
    is written. (That the numbers are the agents' observations: test_agent_observation_content.)"""
    from nullspace_formation.frontends.env import seeded_generators
    from nullspace_formation.rl.observation import agent_observe
    from nullspace_formation.rl.task import FormationTask

    b = 20
    t = FormationTask(b, name, **kw)
    t.reset_envs(np.arange(b), seeded_generators(3, b))
    rng = np.random.default_rng(4)
    for _ in range(15):
        t.step(rng.uniform(-1, 1, (b, t.action_size)))
    par = agent_observe(t.state, t.ev, t.batch, t.k_obs)
    monkeypatch.setattr(core, "PARALLEL_MIN_BATCH", 10**9)
    ser = agent_observe(t.state, t.ev, t.batch, t.k_obs)
    assert np.isfinite(ser).all() and np.array_equal(par, ser)
    for rows, min_batch in (([3, 7, 19], 10**9), ([19, 2], 10**9), (list(range(17)), 16), (list(range(1, 18)), 16)):
        monkeypatch.setattr(core, "PARALLEL_MIN_BATCH", min_batch)
        out = np.full_like(ser, np.nan)
        agent_observe(t.state, t.ev, t.batch, t.k_obs, out=out, idx=np.array(rows))
        assert np.array_equal(out[rows], ser[rows])
        others = np.setdiff1d(np.arange(b), rows)
        assert np.isnan(out[others]).all()
    out = np.full_like(ser, np.nan)
    for bad in ([0, 20], [-1], [[1, 2]], np.ones(b, dtype=bool), [1.0, 2.0]):  # a mask or floats are no indices
        with pytest.raises(ValueError, match=r"idx must be 1-D integer indices in \[0, 20\)"):
            agent_observe(t.state, t.ev, t.batch, t.k_obs, out=out, idx=np.array(bad))
    assert np.isnan(out).all()


# --------------------------------------------------------------------------------------------------------
# collisions end the episode for every agent
# --------------------------------------------------------------------------------------------------------
def test_collision_terminates_every_agent():
    env = nullspace_formation.parallel_env(scenario=head_on_scenario(), action_mode="direct")
    env.reset(seed=0)
    steps = 0
    while env.agents:
        obs, rew, term, trunc, infos = env.step(zeros(env))  # robots stand still, the obstacle comes
        steps += 1
    assert 10 <= steps <= 30  # robot 2, 1 m ahead, is hit after about 1.3 s
    assert set(term) == set(env.possible_agents) and all(term.values()) and not any(trunc.values())
    assert all(infos[a]["collision"] and infos[a]["clearance"] < 0 for a in env.possible_agents)
    assert len(set(rew.values())) == 1 and rew["robot_0"] <= -10.0  # the shared collision penalty
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: np.zeros(2) for a in env.possible_agents})
    # without terminate_on_collision the episode goes on through the contact
    env2 = nullspace_formation.parallel_env(scenario=head_on_scenario(), action_mode="direct",
                                            terminate_on_collision=False)  # fmt: skip
    env2.reset(seed=0)
    for _ in range(steps + 5):
        _, _, term, trunc, infos = env2.step(zeros(env2))
        assert not any(term.values())
    assert env2.agents == env2.possible_agents


# --------------------------------------------------------------------------------------------------------
# bad actions
# --------------------------------------------------------------------------------------------------------
def test_bad_actions_raise_naming_the_problem():
    env = nullspace_formation.parallel_env()
    env.reset(seed=0)
    good = {a: np.zeros(2, np.float32) for a in env.agents}
    before = env.task.state.copy()
    missing = {k: v for k, v in good.items() if k != "robot_1"}
    with pytest.raises(ValueError, match=r"missing \['robot_1'\]"):
        env.step(missing)
    with pytest.raises(ValueError, match=r"unknown \['robot_9'\]"):
        env.step(dict(good, robot_9=np.zeros(2)))
    with pytest.raises(ValueError, match=r"robot_2 must have shape \(2,\), got \(3,\)"):
        env.step(dict(good, robot_2=np.zeros(3)))
    with pytest.raises(ValueError, match=r"robot_0 must have shape \(2,\), got \(\)"):
        env.step(dict(good, robot_0=0.5))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(dict(good, robot_1=np.array([0.0, np.nan])))
    # a rejected step changes nothing: the episode goes on from where it was
    assert np.array_equal(env.task.state.pos, before.pos) and env.task.elapsed[0] == 0
    env.step(good)
    assert env.task.elapsed[0] == 1
    closed = nullspace_formation.parallel_env()
    closed.close()
    with pytest.raises(RuntimeError, match="closed"):
        closed.reset()
