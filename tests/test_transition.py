"""The fused RL step (``transition``) against the separate calls it replaces, and the fresh-output mode."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from numba import types as numba_types

import nullspace_formation  # noqa: F401  (registers the env)
from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.rl.observation import observe
from nullspace_formation.rl.reward import reward
from nullspace_formation.rl.streams import Streams
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.sim import core

CASES = [
    ("bench_3obs", {}, 20),  # parallel path
    ("bench_3obs", {}, 3),  # serial path
    ("realistic", {}, 20),  # sensing (noise, delay), dynamic model, limits
    ("paper_exp2", {}, 17),  # free robots
    ("random", {"n_robots": 5, "action_mode": "direct"}, 18),
]


def _commands(t: FormationTask, a: np.ndarray) -> np.ndarray:
    """DESIGN §7 in numpy: ``U = U_c + a * residual_scale * U_max`` (residual) or ``a * U_max`` (direct), for
    the formation; free robots keep their own avoidance."""
    u = t.ev.u_base.copy()
    scale = t.u_max * (t.residual_scale if t.action_mode == "residual" else 1.0)
    a3 = a.reshape(t.num_envs, t.n, 2) * scale[:, None, :]
    if t.action_mode == "residual":
        u[:, : t.n] += a3
    else:
        u[:, : t.n] = a3
    return u


def _reference_step(t: FormationTask, a: np.ndarray):
    """The RL step as separate calls (numpy commands, then three kernels); the fused kernel must equal it."""
    u = _commands(t, t.check_actions(a))
    nxt, ev = core.step(t.state, u, t.batch)
    obs = observe(nxt, ev, t.batch, t.k_obs)
    rew, terms = reward(u, ev, t.batch, t.weights, t.check_actions(a))
    elapsed = t.elapsed + 1
    return u, nxt, ev, obs, rew, terms, ev.collision & t.terminate_on_collision, elapsed >= t.horizon


@pytest.mark.parametrize("name,kw,b", CASES)
def test_transition_equals_the_separate_calls_bit_for_bit(name, kw, b, parallel_from_16):
    t = FormationTask(b, name, **kw)
    rngs = seeded_generators(11, b)
    t.reset_envs(np.arange(b), rngs)
    act = np.random.default_rng(5)
    checked = 0
    for _ in range(40):
        a = act.uniform(-1.3, 1.3, (b, t.action_size))  # some outside the box: clipped
        u, nxt, ev, obs, rew, terms, term, trunc = _reference_step(t, a)
        t.step(a)
        assert np.array_equal(t.inputs, u)
        for f in ("k", "pos", "psi", "vel", "hist_pos", "hist_psi", "noise_seed"):
            assert np.array_equal(getattr(t.state, f), getattr(nxt, f)), f
        for f in ev.__dataclass_fields__:
            assert np.array_equal(getattr(t.ev, f), getattr(ev, f)), f
        assert np.array_equal(t.obs, obs)
        assert np.array_equal(t.reward, rew) and np.array_equal(t.terms, terms)
        assert np.array_equal(t.terminated, term) and np.array_equal(t.truncated, trunc)
        checked += 1
        done = np.flatnonzero(t.terminated | t.truncated)
        if done.size:
            t.reset_envs(done, [rngs[i] for i in done])
    assert checked == 40


@pytest.mark.parametrize("name,kw,b", CASES)
def test_restarts_inside_the_step_equal_a_step_then_reset_envs(name, kw, b, parallel_from_16):
    """``step(restart=mask)`` (the native vector env's autoreset, in the same pass) gives the numbers of
    stepping every environment and then ``reset_envs`` on the masked ones, bit for bit: families and a fixed
    scenario with free robots, sensing, the serial and the parallel path."""
    one, two = FormationTask(b, name, **kw), FormationTask(b, name, **kw)
    s1, s2 = Streams(seeded_generators(4, b)), Streams(seeded_generators(4, b))
    one.reset_envs(np.arange(b), s1)
    two.reset_envs(np.arange(b), s2)
    rng = np.random.default_rng(9)
    restarted = 0
    for step in range(30):
        a = rng.uniform(-1, 1, (b, one.action_size))
        mask = rng.random(b) < (0.0 if step % 7 == 0 else 0.3)  # none, or about a third
        one.step(a)
        one.reset_envs(np.flatnonzero(mask), s1)
        two.step(a, restart=mask, rngs=s2)
        restarted += int(mask.sum())
        for f in ("k", "pos", "psi", "vel", "hist_pos", "hist_psi", "noise_seed"):
            assert np.array_equal(getattr(one.state, f), getattr(two.state, f)), f
        for f in one.ev.__dataclass_fields__:
            assert np.array_equal(getattr(one.ev, f), getattr(two.ev, f)), f
        for f in ("obs", "reward", "terms", "terminated", "truncated", "inputs", "elapsed"):
            assert np.array_equal(getattr(one, f), getattr(two, f)), f
        for f in ("qfd", "theta_d", "traj_kind", "traj_par", "wps", "nwp", "obs_kind", "obs_par"):
            assert np.array_equal(getattr(one.batch, f), getattr(two.batch, f)), f
        assert np.array_equal(s1.state, s2.state)
    assert restarted > b  # every case restarted many environments, some of them several times


def test_restarts_and_resets_reject_bad_input_before_changing_anything():
    t = FormationTask(3, "bench_3obs")
    t.reset_envs(np.arange(3), seeded_generators(0, 3))
    streams = Streams(seeded_generators(0, 3))
    before = (t.state.copy(), t.obs.copy(), t.elapsed.copy(), streams.state.copy())
    a = np.zeros((3, t.action_size))
    with pytest.raises(ValueError, match="Streams"):
        t.step(a, restart=np.array([True, False, False]))
    with pytest.raises(ValueError, match="Streams of the 3"):
        t.step(a, restart=np.array([True, False, False]), rngs=Streams(seeded_generators(0, 2)))
    for bad in (np.array([True, False]), np.ones((3, 1), dtype=bool), np.ones(4, dtype=bool)):
        with pytest.raises(ValueError, match=r"shape \(3,\)"):
            t.step(a, restart=bad, rngs=streams)
    with pytest.raises(ValueError, match="indices"):
        t.reset_envs(np.array([0, 3]), streams)
    with pytest.raises(ValueError, match="indices"):
        t.reset_envs(np.array([-1]), streams)
    with pytest.raises(ValueError, match="one generator per index"):
        t.reset_envs(np.array([0, 1]), seeded_generators(0, 1))
    with pytest.raises(ValueError, match="Streams of 2"):
        t.reset_envs(np.array([0]), Streams(seeded_generators(0, 2)))
    for got, want in zip((t.state, t.obs, t.elapsed, streams.state), before, strict=True):
        if isinstance(got, np.ndarray):
            assert np.array_equal(got, want)
        else:
            for f in ("k", "pos", "psi", "vel"):
                assert np.array_equal(getattr(got, f), getattr(want, f))


def test_reset_evaluates_in_place_as_a_full_evaluation():
    """``reset_envs`` evaluates and observes only the reset rows; they equal a whole-batch evaluation."""
    t = FormationTask(24, "bench_3obs")
    rngs = seeded_generators(3, 24)
    t.reset_envs(np.arange(24), rngs)
    for _ in range(5):
        t.step(np.zeros((24, t.action_size)))
    idx = np.array([1, 7, 8, 23])
    t.reset_envs(idx, [rngs[i] for i in idx])
    full = core.evaluate(t.state, t.batch)
    for f in full.__dataclass_fields__:
        assert np.array_equal(getattr(t.ev, f), getattr(full, f)), f
    assert np.array_equal(t.obs, observe(t.state, full, t.batch, t.k_obs))


def test_vector_env_returns_arrays_that_later_steps_leave_alone():
    env = gym.make_vec("NullSpaceFormation-v0", num_envs=8, vectorization_mode="vector_entry_point", scenario="bench_3obs")
    obs0, info0 = env.reset(seed=1)
    kept = [(obs0.copy(), {k: np.copy(v) for k, v in info0.items() if isinstance(v, np.ndarray)}, obs0, info0)]
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs, rew, term, trunc, info = env.step(rng.uniform(-1, 1, (8, env.single_action_space.shape[0])))
        kept.append((obs.copy(), {k: np.copy(v) for k, v in info.items() if isinstance(v, np.ndarray)}, obs, info))
    env.reset(seed=2)  # a reset outside a step must not write into what earlier calls returned
    env.step(np.zeros((8, env.single_action_space.shape[0])))
    for obs_copy, info_copy, obs, info in kept:
        assert np.array_equal(obs, obs_copy)
        for k, v in info_copy.items():
            assert np.array_equal(info[k], v), k
    env.close()


def test_vector_info_arrays_are_read_only_and_writing_them_cannot_change_the_run():
    env = gym.make_vec("NullSpaceFormation-v0", num_envs=4, vectorization_mode="vector_entry_point", scenario="bench_3obs")
    env.reset(seed=3)
    obs, _, _, _, info = env.step(np.zeros((4, env.single_action_space.shape[0])))
    for key in ("positions", "headings", "baseline_action", "phi", "shape_error", "reward_shape", "reward_effort"):
        with pytest.raises(ValueError, match="read-only"):
            info[key][...] = 0.0
    # the masks are one array shared by every key, step and env of this B: read-only for good
    assert info["_positions"] is info["_phi"] and info["_positions"].all()
    with pytest.raises(ValueError, match="WRITEABLE"):
        info["_positions"].flags.writeable = True
    obs[...] = 0.0  # the observation is the caller's: the next step does not read it
    twin = gym.make_vec("NullSpaceFormation-v0", num_envs=4, vectorization_mode="vector_entry_point",
                        scenario="bench_3obs")  # fmt: skip
    twin.reset(seed=3)
    twin.step(np.zeros((4, env.single_action_space.shape[0])))
    a = np.full((4, env.single_action_space.shape[0]), 0.3)
    assert np.array_equal(env.step(a)[0], twin.step(a)[0])


def test_action_layout_and_long_double_range():
    t = FormationTask(3, "bench_3obs")
    t.reset_envs(np.arange(3), seeded_generators(0, 3))
    a = np.random.default_rng(0).uniform(-1.5, 1.5, (t.action_size, 3)).T  # Fortran order
    checked = t.check_actions(a)
    assert checked.flags.c_contiguous and np.array_equal(checked, np.clip(np.ascontiguousarray(a), -1, 1))
    if np.finfo(np.longdouble).max > 1e400:  # x86-64: 80-bit long double
        big = np.zeros((3, t.action_size), dtype=np.longdouble)
        big[1, 2] = np.longdouble("1e400")  # finite as a long double, inf as the float64 the core uses
        with pytest.raises(ValueError, match=r"non-finite value \(inf\) at index \(1, 2\)"):
            t.check_actions(big)


_TASK3: list = []


@given(
    hnp.arrays(
        st.sampled_from([np.float32, np.float64, np.float16, np.int64, np.uint8, np.bool_, ">f4", ">f8"]),
        (3, 6),
        elements={"allow_nan": True, "allow_infinity": True},
    )
    | hnp.arrays(np.float64, (3, 6), elements=st.sampled_from([-0.0, 0.0, -1.0, 1.0, -2.5, 7.0, np.nan, -np.inf])),
    st.sampled_from(["C", "F", "strided", "read-only"]),
)
def test_action_check_is_numpys_clip_or_names_the_first_non_finite(a, layout):
    """The compiled check gives ``np.clip(a as float64, -1, 1)`` bit for bit (signs of zero included) or a
    ValueError naming the first non-finite value in C order, whatever the dtype and the memory layout."""
    if not _TASK3:
        t = FormationTask(3, "bench_3obs")
        t.reset_envs(np.arange(3), seeded_generators(0, 3))
        _TASK3.append(t)
    t = _TASK3[0]
    if layout == "F":
        a = np.asfortranarray(a)
    elif layout == "strided":
        a = np.repeat(a, 2, axis=1)[:, ::2]
    elif layout == "read-only":
        a = a.copy()
        a.flags.writeable = False
    ref = np.clip(a.astype(np.float64), -1.0, 1.0)
    bad = np.argwhere(~np.isfinite(a.astype(np.float64)))
    if len(bad):
        with pytest.raises(ValueError, match=rf"non-finite value .* at index \({bad[0][0]}, {bad[0][1]}\)"):
            t.check_actions(a)
    else:
        got = t.check_actions(a)
        assert got.dtype == np.float64 and got.flags.c_contiguous
        assert np.array_equal(got.view(np.int64), ref.view(np.int64))  # the same bits, -0.0 included
        assert not np.shares_memory(got, a)  # never the caller's memory


def test_action_check_compiles_one_kernel_per_dtype():
    """Layouts, byte orders and read-only arrays are copied to C-ordered, aligned, writeable arrays first, so
    the compiled check sees two array types only (float32 and float64): no recompilation mid-run."""
    from nullspace_formation.rl.transition import clip_actions

    t = FormationTask(2, "bench_3obs")
    t.reset_envs(np.arange(2), seeded_generators(0, 2))
    ro = np.zeros((2, t.action_size), dtype=np.float32)
    ro.flags.writeable = False
    for a in (ro, np.zeros((t.action_size, 2)).T, np.zeros((2, t.action_size), dtype=">f8"), np.ones((2, 6), int)):
        t.check_actions(a)
    kinds = {(sig[0].dtype, sig[0].layout, sig[0].mutable, sig[0].aligned) for sig in clip_actions.signatures}
    assert kinds <= {(d, "C", True, True) for d in (numba_types.float32, numba_types.float64)}


# --------------------------------------------------------------------------------------------------------
# every output field of the parallel kernels is written (the kernels take named tuples of arrays; a write to
# a field directly in a prange body was seen to write nothing, so every write is in a helper)
# --------------------------------------------------------------------------------------------------------
def _poison(arr: np.ndarray, like: np.ndarray) -> None:
    """Fill ``arr`` with values that differ from ``like`` everywhere (NaN, the negation, a shift)."""
    if arr.dtype == np.bool_:
        arr[...] = ~like
    elif arr.dtype.kind in "iu":
        arr[...] = like + 12345
    else:
        arr[...] = np.nan


def _poisoned(obj, like, keep=()):
    for f in dataclasses.fields(obj):
        if f.name not in keep:
            _poison(getattr(obj, f.name), getattr(like, f.name))
    return obj


def _assert_fields_equal(got, want, what):
    for f in dataclasses.fields(want):
        assert np.array_equal(getattr(got, f.name), getattr(want, f.name)), f"{what}.{f.name}"


@pytest.mark.parametrize("name", ["bench_3obs", "realistic", "paper_exp2"])
def test_parallel_core_kernels_write_every_output_field(name, monkeypatch):
    b = 20
    t = FormationTask(b, name)
    t.reset_envs(np.arange(b), seeded_generators(3, b))
    u = core.full_inputs(t.ev, None, t.n)
    monkeypatch.setattr(core, "PARALLEL_MIN_BATCH", 10**9)  # the serial path: the reference
    ev_s = core.evaluate(t.state, t.batch)
    nxt_s = core.advance(t.state, u, t.batch)
    st_s, stev_s = core.step(t.state, u, t.batch)
    obs_s = observe(t.state, t.ev, t.batch, t.k_obs)
    monkeypatch.setattr(core, "PARALLEL_MIN_BATCH", 16)
    ev_p = core.evaluate(t.state, t.batch, out=_poisoned(core.Evaluation.empty(t.batch), ev_s))
    _assert_fields_equal(ev_p, ev_s, "evaluate")
    nxt_p = core.advance(t.state, u, t.batch, out=_poisoned(t.state.empty_like(), nxt_s))
    _assert_fields_equal(nxt_p, nxt_s, "advance")
    st_p, stev_p = core.step(t.state, u, t.batch, out_state=_poisoned(t.state.empty_like(), st_s),
                             out_eval=_poisoned(core.Evaluation.empty(t.batch), stev_s))  # fmt: skip
    _assert_fields_equal(st_p, st_s, "step state")
    _assert_fields_equal(stev_p, stev_s, "step evaluation")
    obs_p = np.full_like(obs_s, np.nan)
    observe(t.state, t.ev, t.batch, t.k_obs, out=obs_p)
    assert np.array_equal(obs_p, obs_s)


@pytest.mark.parametrize("name", ["bench_3obs", "realistic", "paper_exp2"])
def test_parallel_transition_writes_every_output_field(name, monkeypatch):
    """A step with restarts (every third environment) on the parallel path, into outputs that hold other
    values, gives the serial path's numbers in every field."""
    b = 21
    tasks = [FormationTask(b, name) for _ in range(2)]
    streams = [Streams(seeded_generators(9, b)) for _ in range(2)]
    for t, s in zip(tasks, streams, strict=True):
        t.reset_envs(np.arange(b), s)
    mask = np.arange(b) % 3 == 1
    act = np.random.default_rng(2).uniform(-1, 1, (b, tasks[0].action_size))
    outs = ("obs", "inputs", "reward", "terms", "terminated", "truncated")
    for k in range(3):
        monkeypatch.setattr(core, "PARALLEL_MIN_BATCH", 10**9)
        ref = tasks[0]
        ref.step(act, restart=mask if k else None, rngs=streams[0])
        monkeypatch.setattr(core, "PARALLEL_MIN_BATCH", 16)
        t = tasks[1]
        _poisoned(t._next, ref.state)
        _poisoned(t.ev, ref.ev, keep=("u_base", "cs"))  # what the step reads of the evaluation it starts from
        for o in outs:
            _poison(getattr(t, o), getattr(ref, o))
        t.step(act, restart=mask if k else None, rngs=streams[1])
        _assert_fields_equal(t.state, ref.state, "state")
        _assert_fields_equal(t.ev, ref.ev, "evaluation")
        for o in outs + ("elapsed",):
            assert np.array_equal(getattr(t, o), getattr(ref, o)), o


@pytest.mark.parametrize("scenario", ["realistic", "paper_exp2"])
def test_the_bound_serial_step_and_its_infos_match_fresh_outputs_through_setting_changes(scenario):
    """A task of its own buffers steps its bound arguments (``transition.bind_step``) and gathers each info
    into new arrays; a ``fresh_outputs`` task binds afresh every step and copies its infos. Both give the same
    bits, also after a new ``residual_scale``, a ``set_state`` and a ``detach``, with infos of the same keys,
    dtypes and shapes as the batched ones; an info handed out earlier is not changed by later steps."""
    own, fresh = FormationTask(3, scenario), FormationTask(3, scenario, fresh_outputs=True)
    for t in (own, fresh):
        t.reset_envs(np.arange(3), seeded_generators(5, 3))
    rng = np.random.default_rng(1)
    kept = []
    for k in range(12):
        if k == 3:
            own.residual_scale = fresh.residual_scale = 0.5
        if k == 5:
            own.set_state(own.get_state())
            fresh.set_state(fresh.get_state())
        if k == 7:
            own.detach()
        a = rng.uniform(-1, 1, (3, own.action_size))
        own.step(a)
        fresh.step(a)
        for name in ("obs", "reward", "terms", "terminated", "truncated", "inputs"):
            assert np.array_equal(getattr(own, name), getattr(fresh, name)), (k, name)
        batched = own.infos()
        for i in range(3):
            info, ref = own.infos(i), fresh.infos(i)
            assert info.keys() == ref.keys() == batched.keys()
            for key, v in info.items():
                assert np.array_equal(v, ref[key]) and np.array_equal(v, batched[key][i]), (k, i, key)
                assert np.asarray(v).dtype == np.asarray(ref[key]).dtype and np.shape(v) == np.shape(ref[key])
                assert type(v) is type(ref[key]), (key, type(v), type(ref[key]))
                # as before the gather: the time a numpy float, every other value an array (0-d for the numbers)
                assert type(v) is (np.float64 if key == "time" else np.ndarray), (key, type(v))
        kept.append((own.infos(1), {key: np.copy(v) for key, v in own.infos(1).items()}))
    for info, copy in kept:
        for key, v in info.items():
            assert np.array_equal(v, copy[key]), key
    assert own.infos(-1).keys() == own.infos(2).keys()
    with pytest.raises(IndexError, match="out of range"):
        own.infos(3)
