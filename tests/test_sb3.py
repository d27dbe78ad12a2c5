"""The Stable-Baselines3 adapter (issue 3): ``nullspace_formation.frontends.sb3.make_vec_env`` over the batched task."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID, crowded_family, same

pytest.importorskip("stable_baselines3")
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize  # noqa: E402

from nullspace_formation.frontends.sb3 import NullSpaceFormationSB3VecEnv, make_vec_env  # noqa: E402
from nullspace_formation.rl.observation import obs_size  # noqa: E402


def test_make_vec_env_is_an_sb3_vecenv():
    venv = make_vec_env(4, seed=0)
    assert isinstance(venv, VecEnv) and isinstance(venv, NullSpaceFormationSB3VecEnv)
    single = gym.make(ENV_ID)
    assert venv.num_envs == 4
    assert venv.observation_space == single.observation_space
    assert venv.action_space == single.action_space
    obs = venv.reset()
    assert obs.shape == (4, obs_size(3, 4)) and obs.dtype == np.float32
    obs, rew, dones, infos = venv.step(np.zeros((4, 6), dtype=np.float32))
    assert rew.shape == (4,) and dones.shape == (4,) and dones.dtype == bool and len(infos) == 4
    venv.close()
    with pytest.raises(RuntimeError, match="closed"):
        venv.step(np.zeros((4, 6), dtype=np.float32))


@pytest.mark.parametrize("kwargs, horizon", [({}, 25), ({"scenario": crowded_family(), "action_mode": "direct"}, 40)],
                         ids=["truncations", "collisions"])  # fmt: skip
def test_same_step_reset_matches_single_envs(kwargs, horizon):
    """SB3 semantics: a finished environment is reset in the same step; its last observation goes into
    ``infos[i]["terminal_observation"]``. Every step equals single gymnasium envs seeded ``seed + i``."""
    num, seed = 6, 77
    venv = make_vec_env(num, seed=seed, max_episode_steps=horizon, **kwargs)
    envs = [gym.make(ENV_ID, max_episode_steps=horizon, **kwargs) for _ in range(num)]
    obs = venv.reset()
    for i, env in enumerate(envs):
        assert np.array_equal(obs[i], env.reset(seed=seed + i)[0])
    rng = np.random.default_rng(5)
    ends = terminations = 0
    for _ in range(3 * horizon + 5):
        act = rng.uniform(-1, 1, (num, 6)).astype(np.float32)
        obs, rew, dones, infos = venv.step(act)
        for i, env in enumerate(envs):
            o, r, te, tr, _ = env.step(act[i])
            assert rew[i] == np.float32(r) and dones[i] == (te or tr)
            if te or tr:
                assert np.array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] == (tr and not te)
                o, _ = env.reset()
                ends += 1
                terminations += te
            else:
                assert "terminal_observation" not in infos[i]
            assert np.array_equal(obs[i], o)
    assert ends >= 2 * num
    if kwargs:
        assert terminations >= 3


def test_seed_reproducibility():
    def run(venv, steps=30):
        out = [venv.reset()]
        rng = np.random.default_rng(0)
        for _ in range(steps):
            out.append(venv.step(rng.uniform(-1, 1, (3, 6)).astype(np.float32))[:3])
        return out

    a, b, c = make_vec_env(3, seed=4), make_vec_env(3, seed=4), make_vec_env(3, seed=5)
    first = run(a)
    assert same(first, run(b))
    assert not np.array_equal(first[0], run(c)[0])
    assert a.seed(4) == [4, 5, 6]
    assert same(first, run(a))  # VecEnv.seed applies at the next reset
    # seed s + i is a single env seeded s + i
    assert np.array_equal(first[0][2], gym.make(ENV_ID).reset(seed=6)[0])


def test_attributes_methods_and_render():
    venv = make_vec_env(3, seed=0, render_mode="rgb_array", action_mode="residual")
    venv.reset()
    assert venv.get_attr("action_mode") == ["residual"] * 3
    assert venv.get_attr("render_mode", indices=[1]) == ["rgb_array"]
    assert venv.get_attr("n") == [3, 3, 3]
    venv.set_attr("residual_scale", 0.5)
    assert venv.get_attr("residual_scale") == [0.5] * 3 and venv.task.residual_scale == 0.5
    for bad in (-1.0, 1e300):  # the range of gym.make's residual_scale holds for set_attr too
        with pytest.raises(ValueError, match="residual_scale must be a number from 0 to 10"):
            venv.set_attr("residual_scale", bad)
    with pytest.raises(ValueError, match="all"):
        venv.set_attr("residual_scale", 0.2, indices=[0])
    with pytest.raises(AttributeError):
        venv.set_attr("not_an_attribute", 1)
    with pytest.raises(AttributeError):
        venv.get_attr("not_an_attribute")
    infos = venv.env_method("info", indices=[0, 2])
    assert len(infos) == 2 and infos[1]["positions"].shape == (3, 2)
    assert np.array_equal(infos[1]["positions"], venv.task.state.pos[2, :3])
    assert venv.env_is_wrapped(Monitor) == [False] * 3
    frames = venv.env_method("render", indices=1)
    assert frames[0].dtype == np.uint8 and frames[0].shape[2] == 3
    big = venv.render()
    assert big.dtype == np.uint8 and big.ndim == 3 and big.shape[2] == 3
    assert big.shape[0] >= frames[0].shape[0] and big.shape[1] >= 2 * frames[0].shape[1]  # tiled
    assert len(venv.get_images()) == 3
    plain = make_vec_env(2)
    plain.reset()
    with pytest.warns(UserWarning):
        assert plain.render() is None


def test_vecnormalize_and_vecmonitor():
    horizon = 20
    venv = VecNormalize(VecMonitor(make_vec_env(4, seed=1, max_episode_steps=horizon)), gamma=0.99)
    obs = venv.reset()
    episodes = []
    for _ in range(2 * horizon):
        obs, rew, dones, infos = venv.step(np.zeros((4, 6), dtype=np.float32))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        episodes += [info["episode"] for info in infos if "episode" in info]
    assert len(episodes) == 8
    assert all(ep["l"] == horizon and np.isfinite(ep["r"]) and ep["r"] < 0 for ep in episodes)
    assert venv.obs_rms.count > 2 * horizon * 4
    assert np.abs(obs).max() <= venv.clip_obs
    raw = venv.get_original_obs()
    assert raw.shape == obs.shape and not np.array_equal(raw, obs)


def test_ppo_learns_2048_steps():
    torch = pytest.importorskip("torch")
    from stable_baselines3 import PPO

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny net: threads only add overhead on 2 busy cores
    try:
        venv = VecNormalize(VecMonitor(make_vec_env(8, seed=0, max_episode_steps=128)))
        model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, n_epochs=2, learning_rate=3e-4,
                    policy_kwargs={"net_arch": [32, 32]}, device="cpu", seed=0, verbose=0)  # fmt: skip
        model.learn(total_timesteps=2048)
    finally:
        torch.set_num_threads(threads)
    assert model.num_timesteps >= 2048
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (8, 6) and np.all(np.isfinite(action))
