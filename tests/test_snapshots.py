"""Snapshots (issue 14 item 1): ``get_state`` / ``set_state`` of the single env, the native vector env and the
task, ``copy.deepcopy`` and ``pickle`` of the envs.

The key test: restore a snapshot taken mid-episode, feed the same actions, and get the original continuation
bit for bit (observations, rewards, flags, info), across episode ends, with sensor noise, measurement delay
and the first-order dynamic model on (the ``realistic`` family, with 3 s episodes and obstacles met early).
"""

from __future__ import annotations

import copy
import dataclasses as dc
import pickle

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID

from nullspace_formation.frontends.env import NullSpaceFormationEnv
from nullspace_formation.frontends.vector import NullSpaceFormationVectorEnv
from nullspace_formation.physics import config as C
from nullspace_formation.rl.snapshot import EnvSnapshot, TaskSnapshot, VectorEnvSnapshot
from nullspace_formation.rl.streams import Streams
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.scenarios.family import Family, load_any

HORIZON = 30  # steps of 0.1 s


def short_realistic() -> Family:
    """The realistic family (noise, delay, dynamics, limits) with 3 s episodes and 2-4 obstacles met
    1-2.5 s in, close to the path."""
    fam = load_any("realistic")
    obs = dc.replace(fam.obstacles, count=(2, 4), encounter_time_s=(1.0, 2.5), lateral_offset_m=(-0.3, 0.3),
                     min_start_distance_m=0.5)  # fmt: skip
    return dc.replace(fam, name="realistic_short", horizon_s=HORIZON * fam.dt, obstacles=obs)


KW = {"scenario": short_realistic(), "residual_scale": 1.0}


def make_env(**kw) -> NullSpaceFormationEnv:
    return NullSpaceFormationEnv(**{**KW, **kw})


def make_vec(num_envs=4, **kw) -> NullSpaceFormationVectorEnv:
    # (gym.make_vec passes the registered max_episode_steps, the default family's horizon, unless told)
    return gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        **{**KW, "max_episode_steps": HORIZON, **kw})  # fmt: skip


def actions(space, steps, seed=42):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.0, 1.0, space.shape).astype(np.float32) for _ in range(steps)]


def run_single(env, acts):
    """The single env's outputs under ``acts``, resetting (unseeded) after every episode end."""
    out, ends = [], 0
    for a in acts:
        obs, rew, term, trunc, info = env.step(a)
        out.append((obs, rew, term, trunc, info))
        if term or trunc:
            ends += 1
            out.append(env.reset())
    return out, ends


def run_vec(venv, acts):
    out = [venv.step(a) for a in acts]
    return out, sum(int(np.sum(o[2] | o[3])) for o in out)


def difference(a, b, where="") -> str | None:
    """Where two (nested tuples, lists, dicts of) outputs first differ, bit for bit; None if nowhere."""
    if isinstance(a, dict):
        if not isinstance(b, dict) or a.keys() != b.keys():
            return f"{where}: keys {list(a)} != {list(b) if isinstance(b, dict) else type(b).__name__}"
        return next((d for k in a if (d := difference(a[k], b[k], f"{where}[{k!r}]"))), None)
    if isinstance(a, (list, tuple)):
        if not isinstance(b, (list, tuple)) or len(a) != len(b):
            return f"{where}: lengths {len(a)} != {len(b) if isinstance(b, (list, tuple)) else type(b).__name__}"
        return next((d for i, (x, y) in enumerate(zip(a, b, strict=True)) if (d := difference(x, y, f"{where}[{i}]"))),
                    None)  # fmt: skip
    return None if np.array_equal(np.asarray(a), np.asarray(b)) else f"{where}: {a!r} != {b!r}"


def assert_same(a, b) -> None:
    """Bit-for-bit equality, reported as the first difference (not the whole runs)."""
    diff = difference(a, b)
    assert diff is None, diff


def test_the_test_family_has_noise_delay_and_dynamics():
    cfg = FormationTask(1, short_realistic()).batch.cfg[0]
    assert cfg[C.SENSING_ON] == 1 and cfg[C.NOISE_POS] > 0 and cfg[C.NOISE_OBS] > 0 and cfg[C.DELAY] >= 1
    assert cfg[C.DYN_ON] == 1 and cfg[C.LIMITS_ON] == 1


def test_single_env_restores_mid_episode_bit_for_bit():
    env = make_env()
    env.reset(seed=3)
    run_single(env, actions(env.action_space, 7, seed=1))
    snap = env.get_state()
    acts = actions(env.action_space, 100)
    first, ends = run_single(env, acts)
    assert ends >= 3, "the continuation must cross episode ends (the resets draw from the restored np_random)"

    env.set_state(snap)  # the same env, which has run on
    again, _ = run_single(env, acts)
    assert_same(again, first)

    other = make_env()  # a fresh env of the same arguments, from a pickled snapshot
    other.set_state(pickle.loads(pickle.dumps(snap)))
    assert_same(run_single(other, acts)[0], first)

    env.set_state(snap)  # a snapshot is not changed by the steps after it: it restores again
    assert_same(run_single(env, acts)[0], first)


def test_single_env_snapshot_before_reset_and_at_episode_end():
    env = make_env()
    env.reset(seed=5)
    acts = actions(env.action_space, HORIZON)
    for a in acts:
        *_, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    snap = env.get_state()
    assert snap.needs_reset
    with pytest.raises(RuntimeError, match="reset"):
        env.step(acts[0])
    after = env.reset()
    env.step(acts[0])
    env.set_state(snap)  # back at the episode end: step() needs a reset() again, which draws as before
    with pytest.raises(RuntimeError, match="reset"):
        env.step(acts[0])
    assert_same(env.reset(), after)

    fresh = make_env()
    unstarted = fresh.get_state()
    fresh.reset(seed=0)
    fresh.set_state(unstarted)
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(acts[0])


def test_deepcopy_and_pickle_of_the_single_env_continue_bit_for_bit():
    env = make_env(render_mode="rgb_array")
    env.reset(seed=11)
    run_single(env, actions(env.action_space, 12, seed=2))
    frame = env.render()  # the renderer exists now: it is not part of a copy
    clones = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    acts = actions(env.action_space, 60)
    ref, ends = run_single(env, acts)
    assert ends >= 2
    for clone in clones:
        assert_same(run_single(clone, acts)[0], ref)
    assert clones[0].render().shape == frame.shape

    wrapped = gym.make(ENV_ID, **KW)  # gym.make's wrappers (order enforcing, the passive checker) as well
    wrapped.reset(seed=11)
    clone = pickle.loads(pickle.dumps(copy.deepcopy(wrapped)))
    a = actions(wrapped.action_space, 5)
    assert_same([wrapped.step(x) for x in a], [clone.step(x) for x in a])


def test_vector_env_restores_across_autoresets_bit_for_bit():
    venv = make_vec()
    venv.reset(seed=[1, 20, 300, 4000])
    for a in actions(venv.action_space, 2 * HORIZON, seed=3):  # up to a step that ends episodes
        _, _, term, trunc, _ = venv.step(a)
        if np.any(term | trunc):
            break
    snap = venv.get_state()
    assert snap.autoreset.any(), "the snapshot must be taken with autoresets pending"
    acts = actions(venv.action_space, 80)
    first, ends = run_vec(venv, acts)
    assert ends >= 8

    before = first[-1][0].copy()
    venv.set_state(snap)
    assert np.array_equal(first[-1][0], before), "arrays returned before set_state are left as they were"
    assert_same(run_vec(venv, acts)[0], first)

    other = make_vec()  # never reset: a full restore starts it
    other.set_state(pickle.loads(pickle.dumps(snap)))
    assert_same(run_vec(other, acts)[0], first)


def test_vector_env_rows_restore_into_other_rows():
    venv = make_vec()
    venv.reset(seed=7)
    for a in actions(venv.action_space, 17, seed=4):
        venv.step(a)
    acts = actions(venv.action_space, 50)
    one = venv.get_state([2])
    two = venv.get_state(np.array([1, 3]))
    ref, _ = run_vec(venv, acts)

    # one row written into every row: with row 2's actions each row continues as row 2 did
    other = make_vec()
    other.reset(seed=0)
    other.set_state(one, np.arange(4))
    out, _ = run_vec(other, [np.repeat(a[2:3], 4, axis=0) for a in acts])
    for i in range(4):
        assert_same([tuple(_row(x, i) for x in step) for step in out], [tuple(_row(x, 2) for x in step) for step in ref])

    # rows 1 and 3 swapped; rows 0 and 2 of this env continue their own episodes
    other = make_vec()
    other.reset(seed=0)
    for a in actions(other.action_space, 17, seed=4):
        other.step(a)
    mine, _ = run_vec(copy.deepcopy(other), acts)
    other.set_state(two, [3, 1])
    swapped = [np.asarray(a)[[0, 3, 2, 1]] for a in acts]
    out, _ = run_vec(other, swapped)
    for i, j in ((1, 3), (3, 1)):
        assert_same([tuple(_row(x, i) for x in step) for step in out], [tuple(_row(x, j) for x in step) for step in ref])
    for i in (0, 2):
        assert_same([tuple(_row(x, i) for x in step) for step in out], [tuple(_row(x, i) for x in step) for step in mine])


def _row(x, i):
    """Row ``i`` of a batched output, for an info dict the rows of its arrays (without the masks)."""
    if isinstance(x, dict):
        return {k: _row(v, i) for k, v in x.items() if not k.startswith("_")}
    return x[i]


def test_deepcopy_and_pickle_of_the_vector_env_continue_bit_for_bit():
    venv = make_vec(render_mode="rgb_array")
    venv.reset(seed=9)
    for a in actions(venv.action_space, 25, seed=5):
        venv.step(a)
    venv.render()
    clones = [copy.deepcopy(venv), pickle.loads(pickle.dumps(venv))]
    acts = actions(venv.action_space, 40)
    ref, ends = run_vec(venv, acts)
    assert ends >= 4
    for clone in clones:
        assert_same(run_vec(clone, acts)[0], ref)


def test_task_snapshot_is_a_copy_and_restores_the_task():
    task = FormationTask(3, short_realistic(), fresh_outputs=False)
    streams = Streams([np.random.default_rng(s) for s in range(3)])
    task.reset_envs(np.arange(3), streams)
    a = np.zeros((3, task.action_size))
    for _ in range(5):
        task.step(a)
    snap, rng = task.get_state(), streams.get_state()
    obs = snap.obs.copy()
    restart = np.zeros(3, dtype=bool)
    outs = []
    for _ in range(40):
        restart[:] = task.terminated | task.truncated
        task.step(a, restart=restart, rngs=streams)
        outs.append((task.obs.copy(), task.reward.copy(), task.infos()))
    assert np.array_equal(snap.obs, obs)  # the task's buffers are reused; the snapshot's arrays are its own
    task.set_state(snap)
    streams.set_state(rng)
    for ref in outs:
        restart[:] = task.terminated | task.truncated
        task.step(a, restart=restart, rngs=streams)
        assert_same((task.obs, task.reward, task.infos()), ref)


def test_mismatched_snapshots_raise_naming_the_mismatch():
    env = make_env()
    env.reset(seed=0)
    snap = env.get_state()
    bad = {
        "N = 3 robots, this task N = 4": make_env(n_robots=4),
        "K = 4 observed obstacle slots": make_env(n_nearest_obstacles=2),
        "scenario 'realistic_short'": make_env(scenario="realistic"),
        "residual_scale = 1.0": make_env(residual_scale=0.3),
        "reward weights": make_env(w_proximity=1.0),
        "terminate_on_collision": make_env(terminate_on_collision=False),
        "action_mode": make_env(action_mode="direct"),
    }
    for message, other in bad.items():
        with pytest.raises(ValueError, match=message):
            other.set_state(snap)
    with pytest.raises(TypeError, match="EnvSnapshot"):
        env.set_state(snap.task)
    with pytest.raises(ValueError, match="version"):
        env.set_state(dc.replace(snap, version=0))
    with pytest.raises(ValueError, match="version"):
        env.set_state(dc.replace(snap, task=dc.replace(snap.task, version=0)))

    venv = make_vec(4)
    venv.reset(seed=0)
    vsnap = venv.get_state()
    with pytest.raises(ValueError, match="holds 4 environments, this task has 3"):
        make_vec(3).set_state(vsnap)
    with pytest.raises(ValueError, match="holds 4 environments, indices select 2"):
        venv.set_state(vsnap, [0, 1])
    with pytest.raises(ValueError, match="repeat"):
        venv.set_state(venv.get_state([0, 1]), [1, 1])
    with pytest.raises(ValueError, match="indices"):
        venv.get_state([4])
    with pytest.raises(ValueError, match="episode length"):
        make_vec(4, max_episode_steps=10).set_state(vsnap)
    with pytest.raises(TypeError, match="VectorEnvSnapshot"):
        venv.set_state(snap)
    # a rejected snapshot changes nothing
    a = actions(venv.action_space, 3)
    ref = run_vec(copy.deepcopy(venv), a)[0]
    with pytest.raises(ValueError):
        venv.set_state(make_vec(4, residual_scale=0.5).get_state())
    assert_same(run_vec(venv, a)[0], ref)


def test_snapshot_types():
    env = make_env()
    env.reset(seed=0)
    venv = make_vec(2)
    venv.reset(seed=0)
    s, v = env.get_state(), venv.get_state()
    assert isinstance(s, EnvSnapshot) and isinstance(s.task, TaskSnapshot) and s.task.num_envs == 1
    assert isinstance(v, VectorEnvSnapshot) and v.num_envs == 2 and v.streams.shape == (2, 4)
    with pytest.raises(dc.FrozenInstanceError):
        s.needs_reset = True  # type: ignore[misc]


def test_the_manuals_snapshot_example_runs():
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "env.md").read_text()
    section = text.split("## Snapshots\n", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, re.S)
    ns: dict = {}
    exec(compile(code, "docs/env.md", "exec"), ns)
    assert ns["envs"].get_state().num_envs == 8
