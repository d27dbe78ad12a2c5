"""The batched multi-agent form (issue 5): an SB3 VecEnv with one slot per agent over B batched environments;
zero actions are the baseline; SB3's same-step reset per environment; shared rewards; PPO on it; the shared
policy of examples/shared_policy_ppo.py saved and scored by ``nsf score``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from envtools import agent_fields, crowded_family, head_on_scenario

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize  # noqa: E402

import nullspace_formation  # noqa: E402
from nullspace_formation.frontends.env import seeded_generators  # noqa: E402
from nullspace_formation.frontends.sb3_agents import AgentSlotsVecEnv, make_agent_vec_env  # noqa: E402
from nullspace_formation.rl.observation import agent_obs_size, agent_observe  # noqa: E402
from nullspace_formation.rl.task import FormationTask  # noqa: E402
from nullspace_formation.tools.cli import main as nsf  # noqa: E402
from nullspace_formation.tools.policy import load_sb3_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("b, n", [(3, 3), (2, 5), (1, 6)])
def test_slots_are_b_times_n(b, n):
    venv = make_agent_vec_env(b, seed=0, n_robots=n)
    assert isinstance(venv, VecEnv) and isinstance(venv, AgentSlotsVecEnv)
    assert venv.num_envs == b * n and venv.n_envs == b and venv.n_agents == n
    assert venv.observation_space.shape == (agent_obs_size(n, 4),) and venv.action_space.shape == (2,)
    obs = venv.reset()
    assert obs.shape == (b * n, agent_obs_size(n, 4)) and obs.dtype == np.float32
    # slot s = b * N + i carries agent i's one-hot index
    np.testing.assert_array_equal(agent_fields(obs, n)["index.one_hot"][..., 0], np.tile(np.eye(n), (b, 1)))
    assert venv.seed(10) == [10 + e for e in range(b) for _ in range(n)]
    with pytest.raises(ValueError, match=r"one row per agent slot"):
        venv.step(np.zeros((b, 2 * n)))


def test_zero_actions_are_the_baseline_and_the_parallel_env():
    """Zero slot actions step the FormationTask exactly as its zero (baseline) actions; the slot observations
    are the PettingZoo env's per-agent observations of environments seeded seed + b."""
    b, seed = 3, 5
    venv = make_agent_vec_env(b, seed=seed)
    ref = FormationTask(b)
    ref.reset_envs(np.arange(b), seeded_generators(seed, b))
    penvs = [nullspace_formation.parallel_env() for _ in range(b)]
    pobs = [p.reset(seed=seed + e)[0] for e, p in enumerate(penvs)]
    obs = venv.reset()
    start = ref.state.pos.copy()
    for k in range(60):
        assert np.array_equal(venv.task.state.pos, ref.state.pos), k
        np.testing.assert_array_equal(obs, agent_observe(ref.state, ref.ev, ref.batch, 4).reshape(b * 3, -1))
        for e in range(b):
            for i in range(3):
                assert np.array_equal(obs[e * 3 + i], pobs[e][f"robot_{i}"])
        obs, rew, dones, infos = venv.step(np.zeros((b * 3, 2), np.float32))
        ref.step(np.zeros((b, 6)))
        pobs = [p.step({a: np.zeros(2) for a in p.possible_agents})[0] for p in penvs]
        np.testing.assert_array_equal(rew, np.repeat(ref.reward, 3).astype(np.float32))
        assert not dones.any() and not any(infos)
    assert np.abs(ref.state.pos - start).max() > 0.5  # the formations went somewhere


@pytest.mark.parametrize("kwargs, horizon", [({}, 20), ({"scenario": crowded_family(), "action_mode": "direct"}, 40)],
                         ids=["truncations", "collisions"])  # fmt: skip
def test_same_step_reset_for_every_slot_of_an_ended_env(kwargs, horizon):
    """Lockstep against B PettingZoo envs seeded seed + b: rewards shared by an env's slots, dones per env,
    ``terminal_observation`` in every slot of an ended env and the fresh episode's observation returned."""
    b, seed = 4, 77
    venv = make_agent_vec_env(b, seed=seed, max_episode_steps=horizon, **kwargs)
    penvs = [nullspace_formation.parallel_env(max_episode_steps=horizon, **kwargs) for _ in range(b)]
    obs = venv.reset()
    for e, p in enumerate(penvs):
        o, _ = p.reset(seed=seed + e)
        assert np.array_equal(obs[3 * e : 3 * e + 3], np.stack([o[a] for a in p.possible_agents]))
    rng = np.random.default_rng(3)
    ends = terminations = 0
    for _ in range(3 * horizon + 5):
        act = rng.uniform(-1, 1, (3 * b, 2)).astype(np.float32)
        obs, rew, dones, infos = venv.step(act)
        assert len(infos) == 3 * b
        for e, p in enumerate(penvs):
            o, r, te, tr, _ = p.step({f"robot_{i}": act[3 * e + i] for i in range(3)})
            te, tr = te["robot_0"], tr["robot_0"]
            sl = slice(3 * e, 3 * e + 3)
            assert np.all(rew[sl] == np.float32(r["robot_0"]))  # one team reward in every slot
            assert np.all(dones[sl] == (te or tr))
            last = np.stack([o[a] for a in p.possible_agents])
            if te or tr:
                for i in range(3):
                    assert np.array_equal(infos[3 * e + i]["terminal_observation"], last[i])
                    assert infos[3 * e + i]["TimeLimit.truncated"] == (tr and not te)
                o, _ = p.reset()
                last = np.stack([o[a] for a in p.possible_agents])
                ends += 1
                terminations += te
            else:
                assert all("terminal_observation" not in infos[3 * e + i] for i in range(3))
            assert np.array_equal(obs[sl], last)
    assert ends >= 2 * b
    if kwargs:
        assert terminations >= 2 and ends > terminations  # both kinds of episode end


def test_collision_on_the_last_step_is_not_a_time_limit_truncation():
    """terminated and truncated on the same step (a collision at the horizon): SB3 must not bootstrap, so
    ``TimeLimit.truncated`` is False (as in nullspace_formation.frontends.sb3)."""
    probe = nullspace_formation.parallel_env(scenario=head_on_scenario(), action_mode="direct")
    probe.reset(seed=0)
    hit = 0
    while probe.agents:
        _, _, term, _, _ = probe.step({a: np.zeros(2) for a in probe.agents})
        hit += 1
    assert all(term.values()) and hit > 5
    venv = make_agent_vec_env(1, seed=0, scenario=head_on_scenario(), action_mode="direct", max_episode_steps=hit)
    venv.reset()
    for k in range(hit):
        _, _, dones, infos = venv.step(np.zeros((3, 2), np.float32))
        assert dones.all() == (k == hit - 1) and dones.any() == dones.all()
    assert all(info["TimeLimit.truncated"] is False for info in infos)
    assert all("terminal_observation" in info for info in infos)


def test_ppo_learns_1024_steps():
    venv = VecNormalize(VecMonitor(make_agent_vec_env(2, seed=0, max_episode_steps=64)))
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=128, n_epochs=2, policy_kwargs={"net_arch": [32, 32]},
                device="cpu", seed=0, verbose=0)  # fmt: skip
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=1024)
    assert model.num_timesteps >= 1024
    assert any(not torch.equal(a, p) for a, p in zip(before, model.policy.parameters(), strict=True))
    assert len(model.ep_info_buffer) >= 6  # VecMonitor saw each slot's 64-step episodes
    assert all(ep["l"] == 64 for ep in model.ep_info_buffer)
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (6, 2) and np.all(np.isfinite(action))


def test_shared_policy_example_trains_saves_and_scores(tmp_path, capsys):
    # the example runs as a user runs it, a process of its own
    out = tmp_path / "shared"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "shared_policy_ppo.py"), "--timesteps", "256",
                        "--n-envs", "4", "--out", str(out), "--score-episodes", "2"],
                       capture_output=True, text=True, cwd=ROOT, env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "shared_policy vs baseline" in r.stdout
    path = out / "shared_policy.zip"
    assert path.is_file() and (out / "shared_policy.vecnormalize.pkl").is_file()
    meta = json.loads((out / "shared_policy.json").read_text())
    assert meta["policy_kind"] == "shared_agents" and meta["observation_size"] == agent_obs_size(3, 4)
    assert meta["action_size"] == 2
    # the scorer runs one model for every robot on the agents' observations (normalised)
    spec = load_sb3_policy(path)
    task = FormationTask(2, "random")
    task.reset_envs(np.arange(2), seeded_generators(9, 2))
    model = PPO.load(path, device="cpu")
    norm = VecNormalize.load(str(out / "shared_policy.vecnormalize.pkl"), make_agent_vec_env(1))
    x = agent_observe(task.state, task.ev, task.batch, 4).reshape(6, -1)
    x = np.clip((x - norm.obs_rms.mean) / np.sqrt(norm.obs_rms.var + norm.epsilon), -norm.clip_obs, norm.clip_obs)
    want, _ = model.predict(x, deterministic=True)
    got = spec.act(task.obs, task)
    assert got.shape == (2, 6)
    np.testing.assert_allclose(got, want.reshape(2, 6), rtol=0, atol=1e-6)
    res_path = tmp_path / "score.json"
    assert nsf(["score", "--policy", str(path), "--suite", "standard", "--episodes", "2", "--out", str(res_path),
                "--quiet"]) == 0  # fmt: skip
    res = json.loads(res_path.read_text())
    assert res["policy"] == "shared_policy" and len(res["policy_episodes"]) == 2
    assert all(np.isfinite(s["policy"]) and np.isfinite(s["diff"]) for s in res["summary"].values())
    assert res["policy_episodes"] != res["baseline_episodes"]
    # a policy of 3-robot agents on the 5- and 6-robot suite fails naming both sizes
    assert nsf(["score", "--policy", str(path), "--suite", "large", "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"observes {agent_obs_size(3, 4)} values per agent" in err and f"gives {agent_obs_size(5, 4)}" in err


def test_padded_agent_observations_keep_every_value_in_one_layout():
    """pad_agent_obs: every value of the N-robot layout lands in the padded one, teammates behind a presence
    flag, the rest zero; sizes and shapes are checked."""
    from nullspace_formation.rl.observation import (
        PADDED_AGENT_OBSERVATION,
        pad_agent_obs,
        padded_agent_obs_size,
    )

    task = FormationTask(2, "random", n_robots=4)
    task.reset_envs(np.arange(2), seeded_generators(3, 2))
    task.step(np.zeros((2, 8)))
    a = agent_observe(task.state, task.ev, task.batch, 4)  # (2, 4, 61)
    p = pad_agent_obs(a, 4, 6)
    assert p.shape == (2, 4, padded_agent_obs_size(6, 4)) and p.dtype == np.float32
    padded = PADDED_AGENT_OBSERVATION.unpack(p, 6, 4)
    for name, values in agent_fields(a, 4).items():  # each field in front of its block, zeros behind
        count = values.shape[-2]
        np.testing.assert_array_equal(padded[name][..., :count, :], values)
        np.testing.assert_array_equal(padded[name][..., count:, :], 0.0)
    np.testing.assert_array_equal(padded["teammate.present"][..., 0], np.tile([1.0, 1, 1, 0, 0], (2, 4, 1)))
    with pytest.raises(ValueError, match=r"3 <= N <= 3"):
        pad_agent_obs(a, 4, 3)
    with pytest.raises(ValueError, match=r"for K = 2"):
        pad_agent_obs(a, 2, 6)


def test_mixed_n_slots_step_each_formation_as_its_own_vec_env():
    """make_agent_vec_env(B, n_robots=(3, 6)): B environments of each N side by side, padded to 6; zero actions
    give each part's padded observations of the AgentSlotsVecEnv of that N seeded as documented."""
    from nullspace_formation.frontends.sb3_agents import MixedAgentSlotsVecEnv
    from nullspace_formation.rl.observation import pad_agent_obs, padded_agent_obs_size

    venv = make_agent_vec_env(2, seed=7, n_robots=(3, 6))
    assert isinstance(venv, MixedAgentSlotsVecEnv) and venv.num_envs == 2 * 3 + 2 * 6
    assert venv.observation_space.shape == (padded_agent_obs_size(6, 4),)
    obs = venv.reset()
    for _ in range(3):
        obs, rew, done, infos = venv.step(np.zeros((venv.num_envs, 2)))
    assert obs.shape == (18, padded_agent_obs_size(6, 4)) and rew.shape == done.shape == (18,) and len(infos) == 18
    for part_obs, n, seed in ((obs[:6], 3, 7), (obs[6:], 6, 9)):
        ref = make_agent_vec_env(2, seed=seed, n_robots=n)
        ref.reset()
        for _ in range(3):
            ref.step(np.zeros((2 * n, 2)))
        want = pad_agent_obs(ref._obs, 4, 6).reshape(2 * n, -1)
        np.testing.assert_array_equal(part_obs, want)
    with pytest.raises(ValueError, match="one row per agent slot"):
        venv.step(np.zeros((6, 2)))
    with pytest.raises(ValueError, match="n_robots: expected different integers, each an integer from 3 to 6"):
        make_agent_vec_env(2, n_robots=(3, 3))
    with pytest.raises(ValueError, match="n_robots must be an integer from 3 to 6, got 7"):
        make_agent_vec_env(2, n_robots=(3, 7))
    with pytest.raises(ValueError, match=r"pad_to must be an integer in \[N, 6\] = \[5, 6\], got 4"):
        make_agent_vec_env(1, n_robots=5, pad_to=4)
