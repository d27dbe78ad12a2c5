"""The native vector env (issue 3): ``gym.make_vec(..., vectorization_mode="vector_entry_point")``.

The key tests: B sub-environments seeded s_1..s_B are, step for step and across many episode ends
(truncations and collisions), bit for bit the B single envs ``gym.make`` seeded alike, with gymnasium's
NEXT_STEP autoreset (the step after an episode ends returns the reset observation, reward 0, not done); and,
in each of gymnasium's autoreset modes, bit for bit gymnasium's ``SyncVectorEnv`` over those single envs.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID, crowded_family, not_numeric, same
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv
from gymnasium.vector.utils import batch_space

from nullspace_formation.frontends.vector import NullSpaceFormationVectorEnv
from nullspace_formation.rl.observation import obs_size
from nullspace_formation.rl.reward import REWARD_TERMS

B = 16  # with the parallel_from_16 fixture (every test here), the batched core's parallel path
pytestmark = pytest.mark.usefixtures("parallel_from_16")


def make_vec(num_envs=B, **kw) -> NullSpaceFormationVectorEnv:
    return gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **kw)


def test_make_vec_is_a_batched_vector_env():
    venv = make_vec()
    single = gym.make(ENV_ID)
    assert isinstance(venv, VectorEnv) and isinstance(venv, NullSpaceFormationVectorEnv)
    assert venv.num_envs == B
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    assert venv.observation_space == batch_space(single.observation_space, B)
    assert venv.action_space == batch_space(single.action_space, B)
    assert venv.observation_space.shape == (B, obs_size(3, 4)) and venv.action_space.shape == (B, 6)
    assert venv.spec.id == ENV_ID and venv.task.horizon.tolist() == [500] * B  # the registered limit
    obs, info = venv.reset(seed=0)
    venv.action_space.seed(0)
    assert venv.observation_space.contains(obs)
    obs, rew, te, tr, info = venv.step(venv.action_space.sample())
    assert venv.observation_space.contains(obs)
    assert rew.shape == te.shape == tr.shape == (B,) and te.dtype == tr.dtype == bool
    venv.close()
    single.close()


CASES = {
    # name: (env kwargs, max_episode_steps, steps, seed)
    "random-residual": ({}, 40, 130, 1000),
    "crowded-direct-collisions": ({"scenario": crowded_family(), "action_mode": "direct"}, 50, 130, [7 * i + 3 for i in range(B)]),
    "realistic-n4-strong-residual": ({"scenario": "realistic", "n_robots": 4, "residual_scale": 1.0}, 30, 100, 99),
    "paper_exp2-free-robots": ({"scenario": "paper_exp2", "action_mode": "direct"}, 45, 100, 5),
}  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_vector_env_is_the_single_envs_bit_for_bit(case):
    kwargs, horizon, steps, seed = CASES[case]
    venv = make_vec(max_episode_steps=horizon, **kwargs)
    envs = [gym.make(ENV_ID, max_episode_steps=horizon, **kwargs) for _ in range(B)]
    seeds = [seed + i for i in range(B)] if isinstance(seed, int) else seed

    vobs, vinfo = venv.reset(seed=seed)
    for i, env in enumerate(envs):
        obs, info = env.reset(seed=seeds[i])
        assert np.array_equal(vobs[i], obs)
        assert same({k: v for k, v in _unbatch(vinfo, i).items()}, info)

    rng = np.random.default_rng(42)
    done = np.zeros(B, dtype=bool)
    ends = np.zeros(B, dtype=int)
    terminations = truncations = 0
    for _ in range(steps):
        actions = rng.uniform(-1.0, 1.0, venv.action_space.shape).astype(np.float32)
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(actions)
        for i, env in enumerate(envs):
            if done[i]:  # NEXT_STEP: this step resets the sub-environment and ignores its action
                obs, info = env.reset()
                rew, term, trunc = 0.0, False, False
            else:
                obs, rew, term, trunc, info = env.step(actions[i])
            assert np.array_equal(vobs[i], obs)
            assert vrew[i] == rew and vterm[i] == term and vtrunc[i] == trunc
            assert same(_unbatch(vinfo, i), info)
            done[i] = term or trunc
            ends[i] += done[i]
        terminations += int(vterm.sum())
        truncations += int(vtrunc.sum())
    assert ends.min() >= 2, "every sub-environment must cross several episode ends"
    if case.startswith("crowded"):
        assert terminations >= 20
    assert truncations >= B
    venv.close()


def _unbatch(vinfo, i):
    """Sub-environment i's info from gymnasium's batched layout (every key has a ``_key`` mask)."""
    out = {}
    for k, v in vinfo.items():
        if k.startswith("_"):
            continue
        assert vinfo[f"_{k}"][i]
        out[k] = _unbatch(v, i) if isinstance(v, dict) else v[i]
    return out


# episodes that end inside the test window: by collision (crowded obstacles, direct random actions) and by
# truncation (short step limits); the second case adds the pose history of the sensing delay
AUTORESET_CASES = {
    # name: (env kwargs, max_episode_steps, steps, seed)
    "crowded-direct-collisions": ({"scenario": crowded_family(), "action_mode": "direct"}, 30, 100, 11),
    "realistic-n4": ({"scenario": "realistic", "n_robots": 4, "residual_scale": 1.0}, 20, 70, 50),
}  # fmt: skip


@pytest.mark.parametrize("mode", list(AutoresetMode), ids=lambda m: m.name)
@pytest.mark.parametrize("case", list(AUTORESET_CASES))
def test_autoreset_modes_are_sync_vector_env_bit_for_bit(case, mode):
    """``gym.make_vec(..., autoreset_mode=mode)`` gives, step for step across episode ends, what gymnasium's
    ``SyncVectorEnv(..., autoreset_mode=mode)`` over single envs seeded alike gives: observations, rewards,
    flags, and the info with its keys, masks, dtypes and values (``final_obs`` / ``final_info`` in SAME_STEP;
    in DISABLED the ended sub-environments are reset with ``reset_mask``)."""
    kwargs, horizon, steps, seed = AUTORESET_CASES[case]
    venv = make_vec(max_episode_steps=horizon, autoreset_mode=mode, **kwargs)
    sync = SyncVectorEnv([lambda: gym.make(ENV_ID, max_episode_steps=horizon, **kwargs) for _ in range(B)],
                         autoreset_mode=mode)  # fmt: skip
    assert venv.autoreset_mode is mode and venv.metadata["autoreset_mode"] is mode
    assert sync.metadata["autoreset_mode"] is mode
    _same_results(venv.reset(seed=seed), sync.reset(seed=seed))
    rng = np.random.default_rng(7)
    ends = np.zeros(B, dtype=int)
    terminations = finals = 0
    for _ in range(steps):
        act = rng.uniform(-1.0, 1.0, venv.action_space.shape).astype(np.float32)
        v, s = venv.step(act), sync.step(act)
        _same_results(v, s)
        done = s[2] | s[3]
        ends += done
        terminations += int(s[2].sum())
        finals += "final_obs" in v[4]
        if mode is AutoresetMode.DISABLED and done.any():
            _same_results(venv.reset(options={"reset_mask": done.copy()}),
                          sync.reset(options={"reset_mask": done.copy()}))  # fmt: skip
    assert ends.min() >= 2, "every sub-environment must cross several episode ends"
    if case.startswith("crowded"):
        assert terminations >= 10
    assert (finals > 0) == (mode is AutoresetMode.SAME_STEP)
    venv.close()
    sync.close()


def _same_results(v, s):
    """The native env's reset or step results ``v`` are bit for bit ``SyncVectorEnv``'s ``s``."""
    assert len(v) == len(s)
    for a, b in zip(v[:-1], s[:-1], strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    _same_info(v[-1], s[-1])


def _same_info(vi, si):
    """The same keys and masks; where a mask is True, the same dtypes, shapes and values (where it is False,
    SyncVectorEnv holds zeros and the native env, after a ``reset_mask``, the sub-environment's values)."""
    assert set(vi) == set(si)
    for k, sv in si.items():
        vv = vi[k]
        if k.startswith("_"):
            assert vv.dtype == sv.dtype == bool and np.array_equal(vv, sv), k
        elif isinstance(sv, dict):
            _same_info(vv, sv)
        elif sv.dtype == object:  # final_obs: the observation arrays, None where no episode ended
            assert vv.dtype == object and vv.shape == sv.shape
            for x, y, m in zip(vv, sv, si[f"_{k}"], strict=True):
                assert (x.dtype == y.dtype and np.array_equal(x, y)) if m else (x is None and y is None), k
        else:
            m = si[f"_{k}"]
            assert vv.dtype == sv.dtype and vv.shape == sv.shape, k
            assert np.array_equal(vv[m], sv[m]), k


def test_autoreset_mode_errors():
    with pytest.raises(ValueError, match="autoreset_mode must be one of"):
        make_vec(num_envs=2, autoreset_mode="sometimes")
    assert make_vec(num_envs=2, autoreset_mode="SameStep").autoreset_mode is AutoresetMode.SAME_STEP
    assert make_vec(num_envs=2).autoreset_mode is AutoresetMode.NEXT_STEP
    venv = make_vec(num_envs=4, max_episode_steps=3, autoreset_mode=AutoresetMode.DISABLED)
    venv.reset(seed=0)
    zero = np.zeros((4, 6))
    for _ in range(3):
        *_, tr, _ = venv.step(zero)
    assert tr.all()
    with pytest.raises(RuntimeError, match=r"sub-environments \[0, 1, 2, 3\] ended; reset them"):
        venv.step(zero)
    venv.reset(options={"reset_mask": np.array([True, True, False, False])})
    with pytest.raises(RuntimeError, match=r"sub-environments \[2, 3\] ended"):
        venv.step(zero)
    with pytest.raises(ValueError, match="bool array of shape"):
        venv.reset(options={"reset_mask": np.array([1, 1, 0, 0])})
    venv.reset(options={"reset_mask": np.array([False, False, True, True])})
    venv.step(zero)


def test_int_seed_is_seed_plus_index():
    a, b = make_vec(), make_vec()
    obs_a, _ = a.reset(seed=30)
    obs_b, _ = b.reset(seed=[30 + i for i in range(B)])
    assert np.array_equal(obs_a, obs_b)
    a.action_space.seed(30)
    for _ in range(3):
        act = a.action_space.sample()
        assert same(a.step(act), b.step(act))
    assert len({row.tobytes() for row in obs_a}) == B  # each sub-environment draws its own episode
    with pytest.raises(ValueError, match=f"{B} entries"):
        a.reset(seed=[1, 2])


def test_info_is_batched_as_gymnasium_does():
    """The native env's info has the keys, masks, shapes and values of gymnasium's SyncVectorEnv over
    single envs seeded alike."""
    horizon = 20
    venv = make_vec(num_envs=4, max_episode_steps=horizon)
    sync = SyncVectorEnv([lambda: gym.make(ENV_ID, max_episode_steps=horizon) for _ in range(4)])
    assert sync.metadata["autoreset_mode"] == venv.metadata["autoreset_mode"]
    infos = [(venv.reset(seed=3)[1], sync.reset(seed=3)[1])]
    rng = np.random.default_rng(0)
    for _ in range(2 * horizon + 3):
        act = rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32)
        v, s = venv.step(act), sync.step(act)
        for j in range(4):
            assert np.array_equal(v[j], s[j])
        infos.append((v[4], s[4]))
    for vi, si in infos:
        _compare_batched_infos(vi, si)
    n = 3
    vi = infos[-1][0]
    assert vi["positions"].shape == (4, n, 2) and vi["baseline_action"].shape == (4, 2 * n)
    assert vi["obstacle_positions"].shape == (4, 4, 2) and vi["collision"].shape == (4,)
    assert vi["_positions"].dtype == bool and vi["_positions"].all()
    assert [k for k in vi if k.startswith("reward_")] == [f"reward_{t}" for t in REWARD_TERMS]
    assert not_numeric(vi) == []  # flat numeric arrays: what every RL library can batch


def _compare_batched_infos(vi, si):
    assert set(vi) == set(si)
    for k in vi:
        if isinstance(vi[k], dict):
            _compare_batched_infos(vi[k], si[k])
        else:
            assert np.asarray(vi[k]).shape == np.asarray(si[k]).shape, k
            assert np.array_equal(np.asarray(vi[k], dtype=float), np.asarray(si[k], dtype=float)), k


def test_action_errors_and_closed_env():
    venv = make_vec(num_envs=4)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((4, 6)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4, 6\)"):
        venv.step(np.zeros((4, 5)))
    with pytest.raises(ValueError, match=r"shape \(4, 6\)"):
        venv.step(np.zeros(24))
    a = np.zeros((4, 6))
    a[2, 5] = np.nan
    with pytest.raises(ValueError, match=r"index \(2, 5\)"):
        venv.step(a)
    a[2, 5] = -np.inf
    with pytest.raises(ValueError, match=r"index \(2, 5\)"):
        venv.step(a)
    # out-of-box values are clipped
    twin = make_vec(num_envs=4)
    twin.reset(seed=0)
    big = np.random.default_rng(0).uniform(-5, 5, (4, 6))
    assert same(venv.step(big), twin.step(np.clip(big, -1, 1)))
    venv.close()
    with pytest.raises(RuntimeError, match="closed"):
        venv.step(np.zeros((4, 6)))
    with pytest.raises(RuntimeError, match="closed"):
        venv.reset()


def test_reset_mask_resets_only_the_masked_envs():
    venv = make_vec(num_envs=4)
    obs0, _ = venv.reset(seed=0)
    for _ in range(5):
        obs, *_ = venv.step(np.zeros((4, 6)))
    mask = np.array([True, False, True, False])
    obs1, info = venv.reset(options={"reset_mask": mask})
    assert np.array_equal(obs1[~mask], obs[~mask])
    assert not np.array_equal(obs1[mask], obs0[mask])  # new episodes from the continuing generators
    assert np.all(info["time"][mask] == 0.0) and np.all(info["time"][~mask] > 0.0)
    assert np.array_equal(info["_time"], mask)  # as gymnasium: the info is the reset sub-environments'
    # a seed with a mask seeds the masked sub-environments only (seed + i), as SyncVectorEnv does
    twin = make_vec(num_envs=4)
    obs2, _ = venv.reset(seed=10, options={"reset_mask": mask})
    assert np.array_equal(obs2[mask], twin.reset(seed=10)[0][mask])
    twin.reset(seed=0)  # the unmasked sub-environments go on with their generators, seeded 0 + i
    obs3, _ = venv.reset(options={"reset_mask": ~mask})
    assert np.array_equal(obs3[~mask], twin.reset(options={"reset_mask": ~mask})[0][~mask])


def test_vector_render():
    venv = make_vec(num_envs=2, render_mode="rgb_array")
    venv.reset(seed=0)
    frame = venv.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    venv.render_env = 1
    assert not np.array_equal(venv.render(), frame)
    assert make_vec(num_envs=2).render() is None


# ---- stagger_episodes: desynchronised first episodes (docs/env.md, "Autoreset") ----------------------------
def _episode_lengths(env, steps: int, b: int) -> list[list[int]]:
    """The lengths of the episodes each of ``b`` sub-environments ends within ``steps`` vector steps (NEXT_STEP:
    the step after an end is the reset step, not counted)."""
    lengths: list[list[int]] = [[] for _ in range(b)]
    count = np.zeros(b, dtype=int)
    pending = np.zeros(b, dtype=bool)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(zero)
        count[~pending] += 1
        for i in np.flatnonzero((term | trunc) & ~pending):
            lengths[i].append(int(count[i]))
            count[i] = 0
        pending = term | trunc
    return lengths


def test_stagger_episodes_cuts_each_first_episode_at_a_seeded_length_and_leaves_the_rest_whole():
    horizon, b = 40, 8
    kw = dict(max_episode_steps=horizon, terminate_on_collision=False)
    venv = make_vec(b, stagger_episodes=True, **kw)
    venv.reset(seed=11)
    lengths = _episode_lengths(venv, 3 * horizon, b)
    firsts = [ep[0] for ep in lengths]
    assert all(1 <= n <= horizon for n in firsts) and len(set(firsts)) > b // 2  # ends spread over the horizon
    assert all(n == horizon for ep in lengths for n in ep[1:])  # the later episodes run the whole horizon
    # seeded: the same lengths again; another seed, others; the default env does not stagger
    venv.reset(seed=11)
    assert [ep[0] for ep in _episode_lengths(venv, horizon + 1, b)] == firsts
    venv.reset(seed=12)
    assert [ep[0] for ep in _episode_lengths(venv, horizon + 1, b)] != firsts
    plain = make_vec(b, **kw)
    plain.reset(seed=11)
    assert [ep[0] for ep in _episode_lengths(plain, horizon + 1, b)] == [horizon] * b
    # a reset of all without a seed (TorchRL's, after its seeded one) cuts again, from the seeded lengths' streams
    def seeded_then_reset() -> list[int]:
        venv.reset(seed=11)
        venv.reset()
        return [ep[0] for ep in _episode_lengths(venv, horizon + 1, b)]

    again = seeded_then_reset()
    assert again == seeded_then_reset() and again != firsts and len(set(again)) > b // 2
    # a masked reset (of ended sub-environments) starts a whole episode
    venv.reset(seed=11)
    venv.reset(options={"reset_mask": np.arange(b) < 2})
    assert [ep[0] for ep in _episode_lengths(venv, horizon + 1, b)][:2] == [horizon] * 2


def test_a_staggered_first_episode_is_the_same_episode_cut_short():
    """Sub-environment i of a staggered env seeded s plays the single env seeded s + i (staggered alike), whose
    first episode is the unstaggered one's first L steps, truncated at L. (The scenario's own horizon: a single
    env's ``max_episode_steps`` is gymnasium's TimeLimit, outside the env.)"""
    horizon, b, seed = 500, 4, 5
    kw = dict(terminate_on_collision=False)
    venv = make_vec(b, stagger_episodes=True, **kw)
    vobs, _ = venv.reset(seed=seed)
    zero_v = np.zeros(venv.action_space.shape, dtype=np.float32)
    steps = [venv.step(zero_v) for _ in range(horizon)]
    for i in range(b):
        single = gym.make(ENV_ID, stagger_episodes=True, **kw)
        plain = gym.make(ENV_ID, **kw)
        obs, _ = single.reset(seed=seed + i)
        ref, _ = plain.reset(seed=seed + i)
        assert np.array_equal(obs, vobs[i]) and np.array_equal(obs, ref)
        zero = np.zeros(single.action_space.shape, dtype=np.float32)
        for k in range(horizon):
            obs, rew, term, trunc, _ = single.step(zero)
            ref, rew_ref, _, trunc_ref, _ = plain.step(zero)
            assert np.array_equal(obs, steps[k][0][i]) and rew == steps[k][1][i] and trunc == steps[k][3][i]
            assert np.array_equal(obs, ref) and rew == rew_ref  # the same episode...
            if trunc:  # ... cut short
                assert not trunc_ref or k == horizon - 1
                break
        # an unseeded reset after it starts a whole episode
        single.reset()
        n = 0
        while True:
            n += 1
            if single.step(zero)[3]:
                break
        assert n == horizon


def test_stagger_episodes_must_be_a_bool():
    with pytest.raises(TypeError, match="stagger_episodes must be True or False"):
        make_vec(2, stagger_episodes="yes")
    with pytest.raises(TypeError, match="stagger_episodes must be True or False"):
        gym.make(ENV_ID, stagger_episodes=1)


def test_a_restored_single_env_does_not_cut_its_next_unseeded_episode():
    """The snapshot's env had been reset, so a copy restored into a fresh env cuts no unseeded episode either."""
    kw = dict(stagger_episodes=True, terminate_on_collision=False)
    env = gym.make(ENV_ID, **kw).unwrapped
    env.reset(seed=3)
    fresh = gym.make(ENV_ID, **kw).unwrapped
    fresh.set_state(env.get_state())
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for e in (env, fresh):
        e.reset()
        n = 1
        while not e.step(zero)[3]:
            n += 1
        assert n == 500
