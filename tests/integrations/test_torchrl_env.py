"""The batched multi-agent TorchRL env (``frontends.torchrl_env``, docs/integrations.md "TorchRL"): its specs pass
TorchRL's ``check_env_specs``, its episodes are the native vector env's on the same seeds bit for bit (through
TorchRL's own partial resets), a ``"_reset"`` mask restarts only the masked formations, and bad input is an error
naming the problem. Runs where TorchRL is installed (the CI jobs ``integrations`` and ``benchmarl``)."""

from __future__ import annotations

import numpy as np
import pytest
from docblocks import recipe
from envtools import crowded_family

torch = pytest.importorskip("torch", reason="the CI job 'integrations' installs torch and TorchRL")
pytest.importorskip("torchrl", reason="the CI job 'integrations' installs TorchRL")

from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from nullspace_formation.frontends.pettingzoo_env import parallel_env  # noqa: E402
from nullspace_formation.frontends.torchrl_env import NullSpaceFormationTorchRLEnv  # noqa: E402
from nullspace_formation.frontends.vector import NullSpaceFormationVectorEnv  # noqa: E402
from nullspace_formation.rl.observation import agent_obs_size, agent_observe, obs_size  # noqa: E402

B, N, HORIZON = 4, 3, 12
KW = {"scenario": crowded_family(), "action_mode": "direct"}  # collisions and truncations both end episodes


def _env(**kw) -> NullSpaceFormationTorchRLEnv:
    return NullSpaceFormationTorchRLEnv(B, max_episode_steps=HORIZON, **{**KW, **kw})


def test_the_recipe_block_runs():
    ns: dict = {}
    exec(compile(recipe("torchrl-agents"), "docs/integrations.md", "exec"), ns)
    data = ns["data"]
    assert data.batch_size == (1024, 100) and data["next", "agents", "observation"].shape == (1024, 100, N, 48)
    assert data["next", "state"].shape == (1024, 100, obs_size(N, 4))


def test_specs_are_one_group_of_agents_and_a_global_state():
    env = _env(seed=0)
    check_env_specs(env)
    d, s = agent_obs_size(N, 4), obs_size(N, 4)
    assert env.batch_size == torch.Size([B]) and env.group_map == {"agents": ["robot_0", "robot_1", "robot_2"]}
    obs = env.observation_spec
    assert obs["agents", "observation"].shape == (B, N, d) and obs["state"].shape == (B, s)
    act = env.full_action_spec["agents", "action"]
    assert act.shape == (B, N, 2) and (act.space.low == -1).all() and (act.space.high == 1).all()
    assert env.full_reward_spec["agents", "reward"].shape == (B, N, 1)
    for flag in ("done", "terminated", "truncated"):
        assert env.full_done_spec[flag].shape == (B, 1) and env.full_done_spec["agents", flag].shape == (B, N, 1)
    assert set(env.reset_keys) == {"_reset", ("agents", "_reset")}


@pytest.mark.parametrize("stagger", [False, True])
def test_episodes_are_the_native_vector_envs_bit_for_bit(stagger):
    """Stepped as TorchRL's collectors step it (``step_and_maybe_reset``: the ended formations reset through
    ``"_reset"`` masks), against the native vector env reset by masks (``autoreset_mode="Disabled"``)."""
    env = _env(seed=7, stagger_episodes=stagger)
    venv = NullSpaceFormationVectorEnv(B, max_episode_steps=HORIZON, autoreset_mode="Disabled",
                                       stagger_episodes=stagger, **KW)  # fmt: skip
    td = env.reset()
    obs, _ = venv.reset(seed=7)

    def same_observations(t, obs):
        assert np.array_equal(t["state"].numpy(), obs)
        assert np.array_equal(t["agents", "observation"].numpy(), agent_observe(venv.task.state, venv.task.ev,
                                                                                 venv.task.batch, 4))  # fmt: skip

    same_observations(td, obs)
    first = parallel_env(max_episode_steps=HORIZON, **KW).reset(seed=7 + 2)[0]  # environment 2 as a single env
    assert all(np.array_equal(td["agents", "observation"][2, i].numpy(), first[f"robot_{i}"]) for i in range(N))
    rng = np.random.default_rng(0)
    ended = {"terminated": 0, "truncated": 0}
    for _ in range(4 * HORIZON):
        a = rng.uniform(-1, 1, (B, N, 2)).astype(np.float32)
        td["agents", "action"] = torch.from_numpy(a)
        data, td = env.step_and_maybe_reset(td)
        obs, rew, term, trunc, _ = venv.step(a.reshape(B, 2 * N))
        nxt = data["next"]
        same_observations(nxt, obs)
        assert np.array_equal(nxt["agents", "reward"].numpy(), np.repeat(rew.astype(np.float32)[:, None, None], N, 1))
        for flag, want in (("terminated", term), ("truncated", trunc), ("done", term | trunc)):
            assert np.array_equal(nxt[flag].numpy()[:, 0], want)
            assert np.array_equal(nxt["agents", flag].numpy(), np.repeat(want[:, None, None], N, 1))
        done = term | trunc
        ended["terminated"] += int(term.sum())
        ended["truncated"] += int((trunc & ~term).sum())
        if done.any():
            obs, _ = venv.reset(options={"reset_mask": done})
        same_observations(td, obs)
        assert not td["done"].any()
    assert ended["terminated"] > 0 and ended["truncated"] > 0


def test_a_reset_mask_restarts_only_the_masked_formations():
    kw = {**KW, "terminate_on_collision": False}  # no episode ends in the steps before the reset
    env = _env(seed=3, **kw)
    venv = NullSpaceFormationVectorEnv(B, max_episode_steps=HORIZON, autoreset_mode="Disabled", **kw)
    td = env.reset()
    venv.reset(seed=3)
    zero = torch.zeros(B, N, 2)
    for _ in range(3):
        td["agents", "action"] = zero
        td = env.step(td)["next"].clone()
        venv.step(np.zeros((B, 2 * N), np.float32))
    before = td.clone()
    mask = torch.tensor([False, True, False, False])
    td.set("_reset", mask[:, None])
    out = env.reset(td)
    obs, _ = venv.reset(options={"reset_mask": mask.numpy()})
    assert np.array_equal(out["state"].numpy(), obs)
    keep = ~mask
    assert (out["state"][keep] == before["state"][keep]).all() and not (out["state"][1] == before["state"][1]).all()
    assert (out["agents", "observation"][keep] == before["agents", "observation"][keep]).all()
    # the agents' masks select formations too (any robot of a formation restarts it)
    agents_mask = torch.zeros(B, N, 1, dtype=torch.bool)
    agents_mask[2, 0] = True
    out = env.reset(out.set(("agents", "_reset"), agents_mask))
    obs, _ = venv.reset(options={"reset_mask": np.array([False, False, True, False])})
    assert np.array_equal(out["state"].numpy(), obs)


def test_a_mask_of_every_formation_restarts_them_without_a_stagger_cut():
    """As the native env's: staggering cuts the episodes of a reset of all (or a seeded one), not those a mask
    restarts, even when the mask selects every formation."""
    env = _env(seed=4, stagger_episodes=True)
    venv = NullSpaceFormationVectorEnv(B, max_episode_steps=HORIZON, autoreset_mode="Disabled",
                                       stagger_episodes=True, **KW)  # fmt: skip
    env.reset()
    venv.reset(seed=4)
    assert np.array_equal(env.task.elapsed, venv.task.elapsed) and env.task.elapsed.any()  # the cut
    out = env.reset(TensorDict({"_reset": torch.ones(B, 1, dtype=torch.bool)}, batch_size=[B]))
    obs, _ = venv.reset(options={"reset_mask": np.ones(B, dtype=bool)})
    assert np.array_equal(out["state"].numpy(), obs) and not env.task.elapsed.any() and not venv.task.elapsed.any()


def _zero_policy(td):
    return td.set(("agents", "action"), torch.zeros(B, N, 2))


def test_the_same_seed_gives_the_same_rollout():
    a, b, c = _env(seed=5), _env(), _env(seed=6)
    b.set_seed(5)
    ra, rb, rc = (e.rollout(2 * HORIZON, _zero_policy, break_when_any_done=False) for e in (a, b, c))
    assert (ra == rb).all() and not (ra["state"] == rc["state"]).all()


def test_bad_input_is_an_error_naming_the_problem():
    with pytest.raises(ValueError, match="action_mode 'residual' or 'direct'"):
        NullSpaceFormationTorchRLEnv(2, action_mode="choice")
    with pytest.raises(TypeError, match="seed must be None or an integer"):
        NullSpaceFormationTorchRLEnv(2, seed=1.5)
    with pytest.raises(ValueError, match="max_episode_steps"):
        NullSpaceFormationTorchRLEnv(2, max_episode_steps=0)
    env = _env(seed=0)
    env.reset()
    flat = TensorDict({"agents": {"action": torch.zeros(B, 2 * N)}}, batch_size=[B])
    with pytest.raises(ValueError, match=r"\('agents', 'action'\) must have shape \(4, 3, 2\), got \(4, 6\)"):
        env.step(flat)
    nan = torch.zeros(B, N, 2)
    nan[1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite value \(nan\) at index \(1, 4\)"):
        env.step(TensorDict({"agents": {"action": nan}}, batch_size=[B]))
    with pytest.raises(ValueError, match=r"'_reset' must be a bool mask of shape \(4, 1\)"):
        env.reset(TensorDict({"_reset": torch.ones(B, 2, dtype=torch.bool)}, batch_size=[B]))
