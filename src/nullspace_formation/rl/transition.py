"""The whole RL step of B environments in one compiled pass: commands, core step, observation, reward.

:meth:`FormationTask.step <nullspace_formation.rl.task.FormationTask.step>` calls :func:`transition`. Per
environment it runs the functions that the separate calls run (the residual or direct command, then
``core._step_range``: advance and evaluate, then ``observation.observe_1`` and ``reward.reward_1``), so
it gives the same bits as ``commands -> core.step -> observe -> reward`` (``tests/test_transition.py``),
in one parallel region a step instead of four, with no temporary arrays. The cosine and sine of each
heading are computed once a step (by the integration) and reused by the controller and the observation.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numba import njit, prange
from numba.core import types
from numba.experimental import structref

from ..physics import config as C
from ..scenarios.family import N_UNIFORMS, _sample_kernel
from ..sim import core
from ..sim.core import (
    Batch,
    BatchArrays,
    Evaluation,
    EvaluationArrays,
    Scratch,
    State,
    StateArrays,
    _eval_range,
    _step_range,
    chunk,
    n_chunks,
    private_floats,
    private_ints,
    private_scratch,
    run_parallel,
    serial_and_parallel,
)
from .observation import observe_1, observe_scratch_sizes
from .reward import reward_1


# --------------------------------------------------------------------------------------------------------
# what the kernels take besides the state, its evaluation and the batch (named tuples; Python passes them
# as plain tuples in this field order, as ``sim.core`` explains)
# --------------------------------------------------------------------------------------------------------
class TaskConstants(NamedTuple):
    """The task's constants: ``scale`` (B, 2) the command of an action of 1 per ``(u, omega)``; ``residual``
    add it to the baseline; ``kslots`` obstacle slots of the observation; ``weights`` the reward weights
    (:func:`~nullspace_formation.rl.reward.reward_weights`); ``horizon`` (B,) int episode lengths;
    ``terminate_on_collision``."""

    scale: np.ndarray
    residual: bool
    kslots: int
    weights: np.ndarray
    horizon: np.ndarray
    terminate_on_collision: bool


class StepOutputs(NamedTuple):
    """What a step writes besides the state and its evaluation (B environments): ``inputs`` (B, R, 2) the
    commands applied; ``obs`` (B, obs_size) float32; ``terms`` (B, N_TERMS); ``reward`` (B,); ``terminated``,
    ``truncated`` (B,) bool; ``elapsed`` (B,) int the steps of the episodes so far (read and written)."""

    inputs: np.ndarray
    obs: np.ndarray
    terms: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    elapsed: np.ndarray


class EpisodeStart(NamedTuple):
    """How new episodes start: drawn by a family (``family``: its :meth:`~nullspace_formation.scenarios.
    family.Family.params` ``params`` and horizon ``horizon_s``), or the fixed start of a scenario (``k`` (1,),
    ``pos`` (1, R, 2), ``psi`` (1, R), ``vel`` (1, R, 2): the template's first row)."""

    family: bool
    params: np.ndarray
    horizon_s: float
    k: np.ndarray
    pos: np.ndarray
    psi: np.ndarray
    vel: np.ndarray


class RestartDraws(NamedTuple):
    """The environments that start a new episode in a step: ``mask`` (B,) bool; ``u`` (K, N_UNIFORMS) and
    ``seeds`` (K,) the draws of the K masked ones, in ascending order of environment."""

    mask: np.ndarray
    u: np.ndarray
    seeds: np.ndarray


class StepScratch(NamedTuple):
    """Scratch of one chunk: the core's (:class:`~nullspace_formation.sim.core.Scratch`) and the observation's
    (``obs_floats``, ``obs_ints`` of :func:`~nullspace_formation.rl.observation.observe_scratch_sizes`)."""

    core: Scratch
    obs_floats: np.ndarray
    obs_ints: np.ndarray


@njit(cache=True, inline="always")
def _private_step_scratch(rows, r_all, n_obs, n):
    """The :class:`StepScratch` of ``rows`` environments for one chunk of a loop, with guards
    (:func:`~nullspace_formation.sim.core.private_floats`)."""
    of, oi = observe_scratch_sizes(r_all, n_obs, n)
    return StepScratch(private_scratch(rows, r_all, n_obs, n), private_floats(of), private_ints(oi))


@njit(cache=True, _nrt=False, error_model="numpy")
def _transition_range(lo, hi, idx, st, ev_in, acts, bt, task, nxt, ev, out, ws):
    """One RL step of environments ``idx[lo:hi]`` under the actions ``acts`` (B, 2N): from the state ``st``
    and its evaluation ``ev_in`` to the next state ``nxt`` (its noise seeds included), its evaluation ``ev``
    and the outputs ``out`` (:class:`StepOutputs`)."""
    n = bt.n
    u_prev, scale, u_cmd = ev_in.u_base, task.scale, out.inputs
    r_all = st.pos.shape[1]
    # the commands: the baseline at the current state (u_prev, eq. 21) plus the residual, or the action alone
    for q in range(lo, hi):
        b = idx[q]
        nxt.noise_seed[b] = st.noise_seed[b]
        for i in range(r_all):
            for j in range(2):
                if i < n:
                    v = acts[b, 2 * i + j] * scale[b, j]
                    u_cmd[b, i, j] = u_prev[b, i, j] + v if task.residual else v
                else:  # free robots run their own avoidance
                    u_cmd[b, i, j] = u_prev[b, i, j]
    # the integration starts from the cosines and sines of the headings that the evaluation computed (ev_in.cs)
    _step_range(lo, hi, idx, st, u_cmd, ev_in.cs, np.bool_(True), bt, nxt, ev, ws.core)
    cs = ws.core.cs
    for q in range(lo, hi):
        b = idx[q]
        # what the policy observes: what the controller sensed (cs: the sensed headings' cosines and sines)
        observe_1(out.obs[b], b, task.kslots, bt, ev, nxt.vel[b], cs[q - lo], ws.obs_floats, ws.obs_ints)
        reward_1(b, n, u_cmd, acts, bt.cfg, ev, task.weights, out.terms, out.reward)
        e = out.elapsed[b] + 1
        out.elapsed[b] = e
        out.terminated[b] = ev.collision[b] and task.terminate_on_collision
        out.truncated[b] = e >= task.horizon[b]  # as gymnasium's TimeLimit: a collision on the last step is both


def _transition_chunks(st_t, ev_in_t, acts, bt_t, task_t, nxt_t, ev_t, out_t, draws_t, start_t, info_of, nchunk):
    """The RL step of every environment, in ``nchunk`` chunks (:func:`~nullspace_formation.sim.core.
    serial_and_parallel`): :func:`_transition_range` of those that step, :func:`_restart_rows` of those that
    start a new episode instead (``draws.mask``: the NEXT_STEP autoreset), each chunk a share of both. Returns
    :func:`gather_info` of environment ``info_of`` after the step (a single env's info, from the named tuples of
    this call: naming them again in the caller would take a reference to each of their arrays again, and a call
    passes every array as its pointer, shape and strides: each about 4 % of the single env's kernel), or an
    empty array when ``info_of`` is negative."""
    st = StateArrays(*st_t)
    ev_in = EvaluationArrays(*ev_in_t)
    bt = BatchArrays(*bt_t)
    task = TaskConstants(*task_t)
    nxt = StateArrays(*nxt_t)
    ev = EvaluationArrays(*ev_t)
    out = StepOutputs(*out_t)
    draws = RestartDraws(*draws_t)
    start = EpisodeStart(*start_t)
    r_all = st.pos.shape[1]
    n_obs = bt.obs_kind.shape[1]
    step_idx, rs_idx = _split(draws.mask)
    ns = step_idx.shape[0]
    nr = rs_idx.shape[0]
    for c in prange(nchunk):
        lo, hi = chunk(c, nchunk, ns)
        _transition_range(lo, hi, step_idx, st, ev_in, acts, bt, task, nxt, ev, out,
                          _private_step_scratch(hi - lo, r_all, n_obs, bt.n))  # fmt: skip
        rlo, rhi = chunk(c, nchunk, nr)
        if rhi > rlo:
            _restart_rows(rs_idx[rlo:rhi].copy(), draws.u[rlo:rhi], draws.seeds[rlo:rhi], start, nxt, bt, ev,
                          task.kslots, out, _private_step_scratch(rhi - rlo, r_all, n_obs, bt.n))  # fmt: skip
    if info_of < 0:
        return np.empty((0, 2))
    return gather_info(info_of, bt.n, bt.cfg[info_of, C.DT], nxt.k, nxt.pos, nxt.psi, ev.obs_pos, ev.obs_vel,
                       ev.u_base, ev.qf_err, ev.qp_err, ev.phi, ev.clearance, ev.collision, bt.obs_kind, out.terms)  # fmt: skip


_transition_ser, _transition_par = serial_and_parallel(_transition_chunks)


@njit(cache=True)
def _split(mask):
    """The indices where ``mask`` (B,) is False, and where it is True, both ascending."""
    nr = 0
    for b in range(mask.shape[0]):
        nr += mask[b]
    keep = np.empty(mask.shape[0] - nr, dtype=np.int64)
    hit = np.empty(nr, dtype=np.int64)
    i = 0
    j = 0
    for b in range(mask.shape[0]):
        if mask[b]:
            hit[j] = b
            j += 1
        else:
            keep[i] = b
            i += 1
    return keep, hit


@njit(cache=True)
def _restart_rows(idx, u, seeds, start, st, bt, ev, kslots, out, ws):
    """New episodes in environments ``idx``, as :meth:`FormationTask.reset_envs
    <nullspace_formation.rl.task.FormationTask.reset_envs>` starts them: drawn by the family from the uniforms
    ``u`` (``start.family``), or the fixed start of a scenario (:class:`EpisodeStart`); then
    :func:`_restart_range`."""
    if start.family:
        _sample_kernel(idx, u, start.params, start.horizon_s, bt, st)
    else:
        for q in range(idx.shape[0]):
            b = idx[q]
            st.k[b] = start.k[0]
            for i in range(st.pos.shape[1]):
                for j in range(2):
                    st.pos[b, i, j] = start.pos[0, i, j]
                    st.vel[b, i, j] = start.vel[0, i, j]
                st.psi[b, i] = start.psi[0, i]
    _restart_range(idx, seeds, st, bt, ev, kslots, out, ws)


# The serial step takes its arguments bound in one object (:class:`StepCall`, a numba structref) instead of the
# 85 arrays of :func:`transition`'s tuples: numba's dispatcher types and unboxes every array of a call, about
# 7 us for 85 of them, more than the step of a single environment itself (about 4.5 us). A task that keeps
# its buffers binds them once per pair of state buffers (``FormationTask.step``) and a call then passes one
# object; :func:`transition` binds its arguments afresh each call, the same numbers either way.
@structref.register
class StepCallType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class StepCall(structref.StructRefProxy):
    """The arguments of one serial step, bound (:func:`bind_step`); :func:`step_bound` runs it."""


#: The fields of :class:`StepCall`: :func:`transition`'s tuples, in the order the kernels take them.
STEP_CALL_FIELDS = ("state", "ev_in", "acts", "batch", "task", "next_state", "ev", "out", "draws", "start")
structref.define_constructor(StepCall, StepCallType, list(STEP_CALL_FIELDS))
structref.define_boxing(StepCallType, StepCall)


@njit(cache=True)
def _bind(state, ev_in, acts, batch, task, next_state, ev, out, draws, start):
    return StepCall(state, ev_in, acts, batch, task, next_state, ev, out, draws, start)


@njit(cache=True)
def _transition_bound(call, info_of):
    """:func:`_transition_chunks` (its serial form, inlined) of the arguments bound in ``call``, and the info of
    environment ``info_of`` (an empty array when negative)."""
    return _transition_ser(call.state, call.ev_in, call.acts, call.batch, call.task, call.next_state, call.ev,
                           call.out, call.draws, call.start, info_of, np.int64(1))  # fmt: skip


class Restarts(NamedTuple):
    """Environments that start a new episode in a :func:`transition` instead of stepping (the native vector
    env's NEXT_STEP autoreset), as :meth:`FormationTask.reset_envs
    <nullspace_formation.rl.task.FormationTask.reset_envs>` would start them after it.

    Attributes: mask (B,) bool the environments; u (K, N_UNIFORMS) and seeds (K,) int64 the draws of the K
    masked ones (:func:`~nullspace_formation.rl.task.episode_draws`), in ascending order of environment; family_params the
    family's :meth:`~nullspace_formation.scenarios.family.Family.params` and horizon_s its horizon, or None for a fixed
    scenario, whose start is ``template`` (a :class:`~.core.State` of one environment).
    """

    mask: np.ndarray
    u: np.ndarray
    seeds: np.ndarray
    family_params: np.ndarray | None
    horizon_s: float
    template: State | None


@lru_cache(maxsize=16)
def _no_restarts(bsz: int, r_all: int) -> tuple[tuple, tuple]:
    """The :class:`RestartDraws` and :class:`EpisodeStart` of a step without restarts, as plain tuples (made
    once per shape; the kernels only read them): an all-False mask, no draws, and a start of the right
    types."""
    draws = (np.zeros(bsz, dtype=np.bool_), np.empty((0, N_UNIFORMS)), np.empty(0, dtype=np.int64))
    start = (False, np.empty(0), 0.0, np.zeros(1, dtype=np.int64), np.zeros((1, r_all, 2)), np.zeros((1, r_all)),
             np.zeros((1, r_all, 2)))  # fmt: skip
    return draws, start


def _start_args(family_params: np.ndarray | None, horizon_s: float, template: State | None, batch: Batch) -> tuple:
    """How new episodes start, as the kernels take it (the fields of :class:`EpisodeStart`): the family's
    parameters, or the fixed start ``template`` of a scenario (one row each)."""
    if family_params is not None:
        return (True, family_params, float(horizon_s), *_no_restarts(batch.size, batch.n_robots)[1][3:])
    return (False, np.empty(0), 0.0, template.k[:1], template.pos[:1], template.psi[:1], template.vel[:1])


def transition(
    state: State,
    ev: Evaluation,
    actions: np.ndarray,
    scale: np.ndarray,
    residual: bool,
    batch: Batch,
    kslots: int,
    weights: np.ndarray,
    horizon: np.ndarray,
    terminate_on_collision: bool,
    elapsed: np.ndarray,
    out_state: State,
    out_ev: Evaluation,
    inputs: np.ndarray,
    obs: np.ndarray,
    terms: np.ndarray,
    rew: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    restarts: Restarts | None = None,
) -> None:
    """One RL step of every environment, written into the ``out_*`` and output arrays.

    Args (shapes; B environments, R robots, N formation robots):
        state, ev: the state and its evaluation (``ev.u_base`` is the baseline the residual is added to).
        actions: (B, 2N) float64, finite and within [-1, 1] (the task validates them).
        scale: (B, 2) the command of an action of 1, per ``(u, omega)``; residual: add to the baseline.
        batch, kslots, weights (N_TERMS,): the task's constants; horizon (B,) int; terminate_on_collision.
        elapsed: (B,) int steps of the episodes so far, incremented in place.
        out_state: the next state (may not alias ``state``); out_ev: its evaluation (may be ``ev``).
        inputs (B, R, 2) the commands applied; obs (B, obs_size) float32; terms (B, N_TERMS); rew (B,);
        terminated, truncated (B,) bool.
        restarts: environments that start a new episode instead (:class:`Restarts`), in the same parallel
            region: the same numbers as stepping them and then calling ``reset_envs`` on them.
    """
    if restarts is None:
        draws, start = _no_restarts(batch.size, batch.n_robots)
    else:
        draws = (restarts.mask, restarts.u, restarts.seeds)
        start = _start_args(restarts.family_params, restarts.horizon_s, restarts.template, batch)
    task = (scale, bool(residual), int(kslots), weights, horizon, bool(terminate_on_collision))
    out = (inputs, obs, terms, rew, terminated, truncated, elapsed)
    args = (state.arrays(), ev.arrays(), actions, batch.arrays(), task, out_state.arrays(), out_ev.arrays(), out,
            draws, start)  # fmt: skip
    if batch.size >= core.PARALLEL_MIN_BATCH:
        run_parallel(_transition_par, *args, -1, n_chunks(batch.size))
    else:  # the serial form as the bound step runs it: one compiled kernel for both
        _transition_bound(_bind(*args), -1)


def bind_step(
    state: State,
    ev: Evaluation,
    actions: np.ndarray,
    scale: np.ndarray,
    residual: bool,
    batch: Batch,
    kslots: int,
    weights: np.ndarray,
    horizon: np.ndarray,
    terminate_on_collision: bool,
    elapsed: np.ndarray,
    out_state: State,
    out_ev: Evaluation,
    inputs: np.ndarray,
    obs: np.ndarray,
    terms: np.ndarray,
    rew: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
) -> StepCall:
    """The arguments of a serial :func:`transition` without restarts (B below ``core.PARALLEL_MIN_BATCH``),
    bound: :func:`step_bound` of the result then steps as ``transition`` of them does, reading the arrays'
    contents at that call (``actions`` included). It holds the arrays themselves: bind again after replacing
    one."""
    if batch.size >= core.PARALLEL_MIN_BATCH:
        raise ValueError(f"bind_step is the serial step: B = {batch.size} >= PARALLEL_MIN_BATCH "
                         f"({core.PARALLEL_MIN_BATCH}); call transition")  # fmt: skip
    draws, start = _no_restarts(batch.size, batch.n_robots)
    task = (scale, bool(residual), int(kslots), weights, horizon, bool(terminate_on_collision))
    out = (inputs, obs, terms, rew, terminated, truncated, elapsed)
    return _bind(state.arrays(), ev.arrays(), actions, batch.arrays(), task, out_state.arrays(), out_ev.arrays(),
                 out, draws, start)  # fmt: skip


def step_bound(call: StepCall, info_of: int = -1) -> np.ndarray | None:
    """Run the step bound by :func:`bind_step`; with ``info_of`` >= 0 return :func:`gather_info` of that
    environment after the step (from the same compiled call)."""
    got = _transition_bound(call, info_of)
    return got if info_of >= 0 else None


# --------------------------------------------------------------------------------------------------------
# the info of one environment
# --------------------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def gather_info(b, n, dt, k, pos, psi, obs_pos, obs_vel, u_base, qf_err, qp_err, phi, clearance, collision,
                obs_kind, terms):  # fmt: skip
    """The numbers of environment ``b``'s info in one new array ``g`` (rows, 2), from the state's ``k``, ``pos``,
    ``psi``, the evaluation's arrays, the batch's ``obs_kind`` and the reward ``terms``: its first N + 2 O rows
    the positions, the obstacle positions and velocities; then, read flat, the baseline command, headings,
    shape and posture errors, phi, clearance, reward terms, time, obstacle_active and collision as 0.0 / 1.0
    and zero padding to a whole row (``FormationTask._info_layout``). One array: numba boxes each array it
    returns through a Python call."""
    o = obs_pos.shape[1]
    size = 2 * (n + 2 * o) + 4 * n + qf_err.shape[1] + 3 + 1 + terms.shape[1] + 1 + o + 1
    g = np.empty(((size + 1) // 2, 2))
    f = g.reshape(g.size)
    j = 0
    for i in range(n):
        f[j] = pos[b, i, 0]
        f[j + 1] = pos[b, i, 1]
        j += 2
    for s in range(o):
        f[j] = obs_pos[b, s, 0]
        f[j + 1] = obs_pos[b, s, 1]
        j += 2
    for s in range(o):
        f[j] = obs_vel[b, s, 0]
        f[j + 1] = obs_vel[b, s, 1]
        j += 2
    for i in range(n):
        f[j] = u_base[b, i, 0]
        f[j + 1] = u_base[b, i, 1]
        j += 2
    for i in range(n):
        f[j] = psi[b, i]
        j += 1
    for s in range(qf_err.shape[1]):
        f[j] = qf_err[b, s]
        j += 1
    for s in range(3):
        f[j] = qp_err[b, s]
        j += 1
    for i in range(n):
        f[j] = phi[b, i]
        j += 1
    f[j] = clearance[b]
    j += 1
    for s in range(terms.shape[1]):
        f[j] = terms[b, s]
        j += 1
    f[j] = k[b] * dt  # as numpy computes ``k * dt``: the int converted to float64, then multiplied
    j += 1
    for s in range(o):
        f[j] = 1.0 if obs_kind[b, s] != 0 else 0.0
        j += 1
    f[j] = 1.0 if collision[b] else 0.0
    j += 1
    if j < f.size:
        f[j] = 0.0
    return g


# --------------------------------------------------------------------------------------------------------
# the first state of an episode
# --------------------------------------------------------------------------------------------------------
@njit(cache=True, _nrt=False, error_model="numpy")
def _restart_range(idx, seeds, st, bt, ev, kslots, out, ws):
    """The sensor-noise ``seeds``, the pose history (at rest), the evaluation, the observation and zero
    outputs of environments ``idx`` whose poses ``st`` holds."""
    rows = idx.shape[0]
    r_all = st.pos.shape[1]
    for q in range(rows):
        b = idx[q]
        st.noise_seed[b] = seeds[q]
        for j in range(st.hist_pos.shape[1]):  # at rest before t = 0 (the measurement delay's history)
            for i in range(r_all):
                st.hist_pos[b, j, i, 0] = st.pos[b, i, 0]
                st.hist_pos[b, j, i, 1] = st.pos[b, i, 1]
                st.hist_psi[b, j, i] = st.psi[b, i]
    _eval_range(np.int64(0), rows, idx, st, bt, ev, ws.core, np.bool_(False))
    cs = ws.core.cs
    for q in range(rows):
        b = idx[q]
        observe_1(out.obs[b], b, kslots, bt, ev, st.vel[b], cs[q], ws.obs_floats, ws.obs_ints)
        out.elapsed[b] = 0
        for i in range(out.inputs.shape[1]):
            out.inputs[b, i, 0] = 0.0
            out.inputs[b, i, 1] = 0.0
        out.reward[b] = 0.0
        for j in range(out.terms.shape[1]):
            out.terms[b, j] = 0.0
        out.terminated[b] = False
        out.truncated[b] = False


@njit(cache=True)
def _restart(idx, u, seeds, start_t, st_t, bt_t, ev_t, kslots, out_t):
    start = EpisodeStart(*start_t)
    st = StateArrays(*st_t)
    bt = BatchArrays(*bt_t)
    ev = EvaluationArrays(*ev_t)
    out = StepOutputs(*out_t)
    ws = _private_step_scratch(idx.shape[0], st.pos.shape[1], bt.obs_kind.shape[1], bt.n)
    _restart_rows(idx, u, seeds, start, st, bt, ev, kslots, out, ws)


def restart(
    state: State,
    batch: Batch,
    ev: Evaluation,
    idx: np.ndarray,
    u: np.ndarray,
    seeds: np.ndarray,
    family_params: np.ndarray | None,
    horizon_s: float,
    template: State | None,
    kslots: int,
    obs: np.ndarray,
    elapsed: np.ndarray,
    inputs: np.ndarray,
    rew: np.ndarray,
    terms: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
) -> None:
    """Start new episodes in environments ``idx`` (int64), in place, in one compiled call, as a
    :func:`transition` with :class:`Restarts` starts them: drawn by the family (``family_params``,
    ``horizon_s``) from the uniforms ``u`` (len(idx), N_UNIFORMS), or the fixed start ``template`` of a
    scenario; then their sensor-noise ``seeds``, their pose history (at rest), their evaluation and observation
    (the same functions as :func:`~nullspace_formation.sim.core.evaluate` and
    :func:`~nullspace_formation.rl.observation.observe`), and zeros for their step counters, last inputs, rewards
    and flags."""
    _restart(idx, u, seeds, _start_args(family_params, horizon_s, template, batch), state.arrays(), batch.arrays(),
             ev.arrays(), int(kslots), (inputs, obs, terms, rew, terminated, truncated, elapsed))  # fmt: skip


# --------------------------------------------------------------------------------------------------------
# the action check
# --------------------------------------------------------------------------------------------------------
@njit(cache=True, _nrt=False, error_model="numpy")
def clip_actions(a: np.ndarray, out: np.ndarray) -> int:
    """``out = clip(a, -1, 1)`` as float64 for ``a`` (B, K) float32 or float64, C-ordered.

    Returns -1, or the flat index of the first non-finite value. The same numbers as
    ``np.clip(a.astype(np.float64), -1, 1)``: the cast is exact, -0.0 stays -0.0. One branch-free pass (the
    compiler vectorises it), then a search for the index only when something was not finite."""
    src = a.reshape(a.size)
    dst = out.reshape(out.size)
    bad = False
    for i in range(src.size):
        v = np.float64(src[i])
        bad |= (v - v) != 0.0  # NaN and +-inf (inf - inf is NaN)
        v = -1.0 if v < -1.0 else v
        dst[i] = 1.0 if v > 1.0 else v
    if bad:
        for i in range(src.size):
            v = np.float64(src[i])
            if (v - v) != 0.0:
                return i
    return -1
