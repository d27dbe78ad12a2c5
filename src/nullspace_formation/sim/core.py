"""The one batched core: state, evaluation (controller + sensing), step (integration), rollout.

Every front end (gymnasium Env and VectorEnv, SB3 adapter, PettingZoo env, scorer, reproduction) calls these
functions and nothing else for physics. Arrays carry a leading batch axis ``B``; a single environment is
``B = 1``. Per environment the work is done by compiled kernels (numba); the batch loop is a ``prange``
over chunks of environments, so every environment is computed by the same code whatever ``B`` is and a
batch is bit-for-bit the same as its environments stepped alone.

Shapes: ``R = N + M`` robots (the N formation robots first, then M free robots), ``O`` obstacle slots
(padding slots are ``OBS_OFF``), ``m = 2N - 3`` shape variables.
"""

from __future__ import annotations

import math
from collections import namedtuple
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from functools import cache
from operator import attrgetter
from types import FunctionType
from typing import NamedTuple

import numpy as np
from numba import (
    get_num_threads,
    get_parallel_chunksize,
    njit,
    prange,
    set_parallel_chunksize,
    threading_layer,
)

from ..physics import config as C
from ..physics.controller import (
    ControllerOutputs,
    ControllerScratch,
    FreeRobots,
    ObstacleView,
    Reference,
    control_1,
    formation_errors_1,
)
from ..physics.elementary import sincos
from ..physics.geometry import wrap_angle
from ..physics.kinematics import clip_inputs, dynamics_step, jr_apply, zoh_step_from
from ..physics.potential import SRC_PARAMS
from ..physics.sensing import gauss, obstacle_track_1
from ..physics.trajectory import OBS_OFF, OBS_SOURCE, obstacle_1, reference_1
from .runtime import configure_threads

#: Batches at least this large run on all threads; smaller ones on the calling thread: waking the worker
#: threads and splitting the batch costs more than it saves while a whole batch steps in a few hundred
#: microseconds. Read at call time: tests set it lower to cover the parallel path with small batches.
PARALLEL_MIN_BATCH = 512


@cache
def _fields_getter(cls) -> attrgetter:
    return attrgetter(*(f.name for f in fields(cls)))


@dataclass
class Batch:
    """Per-environment constants of B scenarios (see :func:`~nullspace_formation.scenarios.batching.batch_from_scenarios`).

    Attributes (shapes):
        n: number of formation robots N (the same for the whole batch).
        cfg: (B, CFG_SIZE) configuration rows (:mod:`nullspace_formation.physics.config`).
        qfd: (B, 2N-3) shape reference ``q_fd``.
        theta_d: (B,) posture angle reference (rad).
        traj_kind: (B,) int trajectory code; traj_par: (B, 8); wps: (B, W, 2) waypoints; nwp: (B,) int.
        obs_kind: (B, O) int obstacle motion code (0 = padding); obs_par: (B, O, 9).
        free_vnom, free_psinom: (B, M) free robots' nominal speed (m/s) and heading (rad).
        horizon: (B,) int episode length in steps.
    """

    n: int
    cfg: np.ndarray
    qfd: np.ndarray
    theta_d: np.ndarray
    traj_kind: np.ndarray
    traj_par: np.ndarray
    wps: np.ndarray
    nwp: np.ndarray
    obs_kind: np.ndarray
    obs_par: np.ndarray
    free_vnom: np.ndarray
    free_psinom: np.ndarray
    horizon: np.ndarray

    @property
    def size(self) -> int:
        return self.cfg.shape[0]

    @property
    def n_free(self) -> int:
        return self.free_vnom.shape[1]

    @property
    def n_robots(self) -> int:
        return self.n + self.n_free

    @property
    def n_obstacles(self) -> int:
        return self.obs_kind.shape[1]

    def arrays(self) -> tuple:
        """The fields in order, as a plain tuple: how the kernels take them (see :data:`BatchArrays`)."""
        return _fields_getter(type(self))(self)

    def take(self, idx) -> Batch:
        """The sub-batch of environments ``idx`` (an index array or slice)."""
        return replace(self, **{f.name: getattr(self, f.name)[idx] for f in fields(self) if f.name != "n"})

    def assign(self, idx, other: Batch) -> None:
        """Overwrite environments ``idx`` in place with ``other`` (same N, M and obstacle slots)."""
        if other.n != self.n or other.n_free != self.n_free or other.n_obstacles != self.n_obstacles:
            raise ValueError("assign needs the same N, free robots and obstacle slots")
        if other.wps.shape[1] != self.wps.shape[1]:
            raise ValueError("assign needs the same number of waypoint slots")
        for f in fields(self):
            if f.name != "n":
                getattr(self, f.name)[idx] = getattr(other, f.name)


@dataclass
class State:
    """Dynamic state of B environments.

    Attributes: k (B,) int step counter (time ``t = k dt``); pos (B, R, 2) control points (m);
    psi (B, R) headings (rad, wrapped to (-pi, pi]); vel (B, R, 2) the velocities ``(u, omega)`` the robots
    moved with in the last step (the commands under perfect tracking, the dynamic model's state otherwise);
    hist_pos (B, D, R, 2) and hist_psi (B, D, R) the poses of the last D steps, newest first (for the
    measurement delay; D = 0 without it); noise_seed (B,) int the seed of each environment's sensor noise.
    """

    k: np.ndarray
    pos: np.ndarray
    psi: np.ndarray
    vel: np.ndarray
    hist_pos: np.ndarray = None  # type: ignore[assignment]
    hist_psi: np.ndarray = None  # type: ignore[assignment]
    noise_seed: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        b, r = self.psi.shape
        if self.hist_pos is None:
            self.hist_pos = np.zeros((b, 0, r, 2))
        if self.hist_psi is None:
            self.hist_psi = np.zeros((b, self.hist_pos.shape[1], r))
        if self.noise_seed is None:
            self.noise_seed = np.zeros(b, dtype=np.int64)

    def arrays(self) -> tuple:
        """The fields in order, as a plain tuple: how the kernels take them (see :data:`StateArrays`)."""
        return _fields_getter(type(self))(self)

    def copy(self) -> State:
        return State(*(getattr(self, f.name).copy() for f in fields(self)))

    def take(self, idx) -> State:
        return State(*(getattr(self, f.name)[idx] for f in fields(self)))

    def assign(self, idx, other: State) -> None:
        """Overwrite environments ``idx`` in place with ``other``."""
        for f in fields(self):
            getattr(self, f.name)[idx] = getattr(other, f.name)

    def empty_like(self) -> State:
        return State(*(np.empty_like(getattr(self, f.name)) for f in fields(self)))

    def restart_history(self, idx=slice(None)) -> None:
        """Fill the pose history of environments ``idx`` with their current pose (at rest before t = 0)."""
        if self.hist_pos.shape[1] == 0:  # no measurement delay: no history
            return
        self.hist_pos[idx] = self.pos[idx][:, None]
        self.hist_psi[idx] = self.psi[idx][:, None]


@dataclass
class Evaluation:
    """What the controller computes and the sensors see at a state (B environments).

    Attributes: u_base (B, R, 2) the analytical controller's commands (formation: eq. 21; free robots:
    their avoidance); qf_err (B, 2N-3) ``q~_f``; qp_err (B, 3) ``q~_p``; phi (B, R) each robot's potential;
    dphidt (B, R) its ``dphi/dt``; ref (B, 6) ``[x_d, y_d, theta_d, dx_d, dy_d, dtheta_d]``;
    obs_pos, obs_vel (B, O, 2); clearance (B,) the smallest distance minus its collision threshold over
    every robot-obstacle and robot-robot pair (m; +inf with no pair); collision (B,) bool ``clearance < 0``;
    cs (B, R, 2) ``(cos psi, sin psi)`` of the headings (the next step's integration starts from them).
    These are the true values. What the controller (and a policy) sensed: s_pos (B, R, 2), s_psi (B, R),
    s_qf_err (B, 2N-3), s_qp_err (B, 3), s_obs_pos, s_obs_vel (B, O, 2); equal to the true values when the
    sensing options are off.
    """

    u_base: np.ndarray
    qf_err: np.ndarray
    qp_err: np.ndarray
    phi: np.ndarray
    dphidt: np.ndarray
    ref: np.ndarray
    obs_pos: np.ndarray
    obs_vel: np.ndarray
    clearance: np.ndarray
    collision: np.ndarray
    s_pos: np.ndarray
    s_psi: np.ndarray
    s_qf_err: np.ndarray
    s_qp_err: np.ndarray
    s_obs_pos: np.ndarray
    s_obs_vel: np.ndarray
    cs: np.ndarray

    @staticmethod
    def empty(batch: Batch) -> Evaluation:
        b, r, o, m = batch.size, batch.n_robots, batch.n_obstacles, 2 * batch.n - 3
        return Evaluation(
            np.empty((b, r, 2)),
            np.empty((b, m)),
            np.empty((b, 3)),
            np.empty((b, r)),
            np.empty((b, r)),
            np.empty((b, 6)),
            np.empty((b, o, 2)),
            np.empty((b, o, 2)),
            np.empty(b),
            np.empty(b, dtype=np.bool_),
            np.empty((b, r, 2)),
            np.empty((b, r)),
            np.empty((b, m)),
            np.empty((b, 3)),
            np.empty((b, o, 2)),
            np.empty((b, o, 2)),
            np.empty((b, r, 2)),
        )

    def arrays(self) -> tuple:
        """The fields in order, as a plain tuple: how the kernels take them (see :data:`EvaluationArrays`)."""
        return _fields_getter(type(self))(self)

    def take(self, idx) -> Evaluation:
        return Evaluation(*(getattr(self, f.name)[idx] for f in fields(self)))

    def assign(self, idx, other: Evaluation) -> None:
        """Overwrite environments ``idx`` in place with ``other``."""
        for f in fields(self):
            getattr(self, f.name)[idx] = getattr(other, f.name)


# --------------------------------------------------------------------------------------------------------
# the kernels' view of the data
# --------------------------------------------------------------------------------------------------------
# A kernel takes the state, the evaluation and the batch as named tuples of their arrays (``st.pos``,
# ``ev.u_base``, ``bt.cfg``) with the fields of the dataclasses above. Python hands them over as plain tuples
# (``arrays()``) and the outermost kernel names them (``st = StateArrays(*st_t)``): numba's dispatcher types
# a plain tuple of arrays in C but a named tuple in Python, so a call with the 70 arrays of an RL step in named
# tuples takes about 2.5 times as long. One statement per name, under a name of its own: numba's parallel
# lowering looks up where a named tuple that a ``prange`` body uses was made.
def _arrays_type(cls, name: str) -> type:
    return namedtuple(name, [f.name for f in fields(cls)], module=__name__)


#: The kernels' named tuples of :class:`State`, :class:`Evaluation` and :class:`Batch` (the same fields).
StateArrays = _arrays_type(State, "StateArrays")
EvaluationArrays = _arrays_type(Evaluation, "EvaluationArrays")
BatchArrays = _arrays_type(Batch, "BatchArrays")


class Scratch(NamedTuple):
    """Scratch of one ``_eval_range`` call (:func:`private_scratch`): ``floats`` and ``bools``, carved by
    :func:`_eval_views`; ``cs`` (rows, R, 2) the cosines and sines of the headings of its rows."""

    floats: np.ndarray
    bools: np.ndarray
    cs: np.ndarray


# --------------------------------------------------------------------------------------------------------
# compiled kernels
# --------------------------------------------------------------------------------------------------------
# Three kinds of compiled function:
# - Loops over the environments (``_eval_chunks``, ``_advance_chunks``, ``_step_chunks`` here; the RL step's
#   and the observations' in rl/): each a ``prange`` over chunks of environments, written once and compiled in
#   a serial and a parallel form (:func:`serial_and_parallel`); :func:`dispatch` picks one by batch size. Each
#   chunk allocates its own scratch (the ``private_*`` allocators below) and hands it, with its range of
#   environments, to a range kernel. Inside a ``prange`` body every output is written by a range kernel, never
#   by the body itself.
# - Range kernels (``_eval_range``, ``_advance_range``, ``_sense_1``, the controller ``control_1``): the work
#   per environment, compiled without numba's reference counting (``_nrt=False``). They allocate nothing and
#   only take views of arrays that their caller owns for the whole call, so no count could drop to zero; with
#   counting on, every view such as ``pos[b]`` costs an atomic increment and decrement, a large share of a step
#   that does little arithmetic per view. It changes no number.
# - Small helpers, inlined (``inline="always"``).
# Callers hand range kernels ``np.int64(0)`` and ``np.bool_(...)``, never a literal ``0`` or ``True``: numba
# compiles a function once per literal value of an argument, so ``_eval_range``, the largest kernel, would be
# compiled three times over (``tests/test_core.py`` checks the calls and the signatures).
# What is inlined and what is called is chosen for the compile time of a first use, which every new cache
# pays where no prebuilt kernel applies (docs/benchmarks.md, "First use: compilation"):
# - ``inline="always"`` splices a function's code into each caller before numba types the caller, and typing
#   time grows faster than the code. The controller, the largest function, is therefore compiled on its own,
#   with the same ``_nrt=False, error_model="numpy"`` as the kernels that call it, so that it computes the
#   same bits. Inlined, it makes the first ``env.step`` 12-19 % slower to compile and doubles the compile's
#   peak memory; called, it costs about 5 % of the serial step (a call passes every array as its pointer,
#   shape and strides). The observation and the reward are inlined: called, they would cost about 4 % of the
#   step for a few seconds of compile time.
# - numba optimises each compiled function's module again after linking its callees in, so every level of
#   calls re-optimises all the code below it. Thin wrappers are therefore inlined, a level fewer above the
#   controller: ``_step_range``, and the serial RL step inside the bound one (``transition._transition_bound``).
# - ``transition._restart_rows`` is compiled on its own although thin: inlined into the RL step, numba
#   compiles the fixed start of a scenario's episodes wrongly (``tests/test_transition.py`` checks them).
def serial_and_parallel(loop: Callable) -> tuple[Callable, Callable]:
    """``loop`` compiled twice: ``(serial, parallel)``, the same code on the calling thread and on numba's.

    ``loop`` is a plain function whose last argument is the number of chunks ``nchunk`` and whose loop over
    them is a ``prange``. Without ``parallel=True`` numba runs a ``prange`` as a ``range``, so the serial form
    (called with ``nchunk = 1``) is that loop's code on one chunk, with no parallel region to enter; it is
    also inlined where a kernel calls it (a level of calls fewer, see above). Each form is compiled from a copy
    of ``loop`` named ``LOOP_serial`` or ``LOOP_parallel``: numba names a function's cache files after its
    qualified name and first line, and its index key (signature, CPU, bytecode) does not include
    ``parallel``, so two dispatchers of one function would share one cache entry and load the form compiled
    last for both (``tests/test_runtime.py`` checks that each form caches in files of its own)."""
    forms = []
    for suffix, options in (("serial", {"inline": "always"}), ("parallel", {"parallel": True})):
        name = f"{loop.__name__}_{suffix}"
        f = FunctionType(loop.__code__, loop.__globals__, name, loop.__defaults__, loop.__closure__)
        f.__qualname__ = name
        forms.append(njit(cache=True, **options)(f))
    return forms[0], forms[1]


@njit(cache=True, inline="always")
def carve_block(buf, o, rows, cols):
    """The ``(rows, cols)`` block of the flat scratch ``buf`` from offset ``o``, and the offset after it. With
    ``buf`` None, only the offset: numba drops the other branch by type, so counting costs no call."""
    end = o + rows * cols
    if buf is None:
        return None, end
    return buf[o:end].reshape((rows, cols)), end


@njit(cache=True, inline="always")
def carve_run(buf, o, size):
    """The ``size`` elements of ``buf`` from offset ``o``, and the offset after them (see :func:`carve_block`)."""
    if buf is None:
        return None, o + size
    return buf[o : o + size], o + size


@njit(cache=True, inline="always")
def _eval_views(floats, bools, r_all, n_obs, n):
    """``_eval_range``'s scratch carved out of ``floats`` and ``bools``: the controller's
    (:data:`~nullspace_formation.physics.controller.ControllerScratch`), the obstacles' source rows ``obs_p4``
    (O, 4) and slots in use ``obs_on`` (O,), the posture reference ``ref`` (2, 3) (``qpd``, ``dqpd``); then the
    floats and the bools it takes. Given None for both it only counts (:func:`_eval_sizes`)."""
    m = 2 * n - 3
    nx = 2 * n
    ns = n_obs + r_all
    src_pos, o = carve_block(floats, 0, ns, 2)
    src_vel, o = carve_block(floats, o, ns, 2)
    src_par, o = carve_block(floats, o, ns, 4)
    jf, o = carve_block(floats, o, m, nx)
    jp, o = carve_block(floats, o, 3, nx)
    wa, o = carve_block(floats, o, m, m)
    wap, o = carve_block(floats, o, 3, 3)
    wv, o = carve_block(floats, o, 6, nx)
    obs_p4, o = carve_block(floats, o, n_obs, 4)
    ref, o = carve_block(floats, o, 2, 3)
    src_on, ob = carve_run(bools, 0, ns)
    obs_on, ob = carve_run(bools, ob, n_obs)
    ctrl = ControllerScratch(src_pos, src_vel, src_par, src_on, jf, jp, wa, wap, wv)
    return ctrl, obs_p4, obs_on, ref, o, ob


@njit(cache=True)
def _eval_sizes(r_all, n_obs, n):
    """The floats and the bools of :func:`_eval_views`, from its own carving. Compiled on its own: inlined, its
    dozen inlined blocks would be typed again in every kernel that allocates the scratch (about half a second
    of compile time each)."""
    got = _eval_views(None, None, r_all, n_obs, n)
    return got[4], got[5]


@njit(cache=True, inline="always")
def private_floats(n):
    """``n`` floats of scratch for one chunk of a loop, with a cache line of guard on each side: the scratch of
    chunks on other threads never shares a cache line with it (two threads writing to one line take it from
    each other's cache at every write: false sharing)."""
    return np.empty(n + 16)[8 : 8 + n]


@njit(cache=True, inline="always")
def private_bools(n):
    """``n`` bools of chunk scratch with guards (see :func:`private_floats`)."""
    return np.empty(n + 128, dtype=np.bool_)[64 : 64 + n]


@njit(cache=True, inline="always")
def private_ints(n):
    """``n`` int64 of chunk scratch with guards (see :func:`private_floats`)."""
    return np.empty(n + 16, dtype=np.int64)[8 : 8 + n]


@njit(cache=True, inline="always")
def private_trig(m, r_all):
    """``(m, R, 2)`` float chunk scratch with guards (see :func:`private_floats`)."""
    return np.empty((m + 8, r_all, 2))[4 : 4 + m]


@njit(cache=True, inline="always")
def private_scratch(rows, r_all, n_obs, n):
    """The :class:`Scratch` of ``rows`` environments for one chunk of a loop, with guards."""
    nf, nb = _eval_sizes(r_all, n_obs, n)
    return Scratch(private_floats(nf), private_bools(nb), private_trig(rows, r_all))


@njit(cache=True, inline="always")
def _closest(dx, dy, best2, far):
    """Fold the pair ``(dx, dy)`` into a running minimum distance: ``best2`` the smallest squared distance;
    ``far`` the smallest ``hypot`` of the pairs whose square overflows. (The minimum as a select, not an early
    return: which pair is nearest changes from environment to environment, so a branch on it would be
    mispredicted.)"""
    d2 = dx * dx + dy * dy
    if d2 == math.inf:
        far = min(far, math.hypot(dx, dy))
    return (d2 if d2 < best2 else best2), far


@njit(cache=True, _nrt=False, error_model="numpy")
def _eval_range(lo, hi, idx, st, bt, ev, ws, have_cs):
    """Evaluate environments ``idx[lo:hi]`` of the state ``st`` (:data:`StateArrays`) and batch ``bt``
    (:data:`BatchArrays`) into ``ev`` (:data:`EvaluationArrays`). ``ws.cs`` (hi - lo, R, 2) holds
    ``(cos psi, sin psi)`` of the true headings on entry when ``have_cs`` (``_advance_range`` computed them),
    and receives those of the sensed headings (what the controller used) on exit; ``ev.cs`` receives those of
    the true headings."""
    k, pos, psi, vel = st.k, st.pos, st.psi, st.vel
    n, cfg, qfd, theta_d = bt.n, bt.cfg, bt.qfd, bt.theta_d
    traj_kind, traj_par, wps, nwp = bt.traj_kind, bt.traj_par, bt.wps, bt.nwp
    obs_kind, obs_par, free_vnom, free_psinom = bt.obs_kind, bt.obs_par, bt.free_vnom, bt.free_psinom
    cs = ws.cs
    r_all = pos.shape[1]
    n_obs = obs_kind.shape[1]
    m = 2 * n - 3
    ctrl, obs_p4, obs_on, ref, _, _ = _eval_views(ws.floats, ws.bools, r_all, n_obs, n)
    qpd = ref[0]
    dqpd = ref[1]
    wv = ctrl.vec
    for q in range(lo, hi):
        b = idx[q]
        dt = cfg[b, C.DT]
        t = k[b] * dt
        # references and obstacles: closed form in t
        x, y, dx, dy = reference_1(traj_kind[b], traj_par[b], wps[b], nwp[b], t)
        qpd[0] = x
        qpd[1] = y
        qpd[2] = theta_d[b]
        dqpd[0] = dx
        dqpd[1] = dy
        dqpd[2] = 0.0
        for j in range(3):
            ev.ref[b, j] = qpd[j]
            ev.ref[b, 3 + j] = dqpd[j]
        for o in range(n_obs):
            kind = obs_kind[b, o]
            obs_on[o] = kind != OBS_OFF
            ox, oy, ovx, ovy = obstacle_1(kind, obs_par[b, o], t)
            ev.obs_pos[b, o, 0] = ox
            ev.obs_pos[b, o, 1] = oy
            ev.obs_vel[b, o, 0] = ovx
            ev.obs_vel[b, o, 1] = ovy
            for j in range(SRC_PARAMS):  # the potential's source row [r_v, l_o, p_o, r_o]
                obs_p4[o, j] = obs_par[b, o, OBS_SOURCE + j]
        # what the controller senses: the true state, or a delayed, noisy measurement of it; and the cosine
        # and sine of the sensed headings, computed once here for the controller and the observation
        csb = cs[q - lo]
        for i in range(r_all):
            if have_cs:
                ev.cs[b, i, 0] = csb[i, 0]
                ev.cs[b, i, 1] = csb[i, 1]
            else:
                s, c = sincos(psi[b, i])
                ev.cs[b, i, 0] = c
                ev.cs[b, i, 1] = s
                csb[i, 0] = c
                csb[i, 1] = s
        if cfg[b, C.SENSING_ON] > 0.5:
            _sense_1(b, st, bt, ev)
            for i in range(r_all):
                s, c = sincos(ev.s_psi[b, i])
                csb[i, 0] = c
                csb[i, 1] = s
        else:
            for i in range(r_all):
                ev.s_pos[b, i, 0] = pos[b, i, 0]
                ev.s_pos[b, i, 1] = pos[b, i, 1]
                ev.s_psi[b, i] = psi[b, i]
            for o in range(n_obs):
                for j in range(2):
                    ev.s_obs_pos[b, o, j] = ev.obs_pos[b, o, j]
                    ev.s_obs_vel[b, o, j] = ev.obs_vel[b, o, j]
        control_1(
            ev.s_pos[b], csb, vel[b], n, cfg[b], Reference(qfd[b], qpd, dqpd),
            ObstacleView(ev.s_obs_pos[b], ev.s_obs_vel[b], obs_p4, obs_on), FreeRobots(free_vnom[b], free_psinom[b]),
            ctrl,
            ControllerOutputs(ev.u_base[b], ev.s_qf_err[b], ev.s_qp_err[b], ev.phi[b], ev.dphidt[b]),
        )  # fmt: skip
        if cfg[b, C.SENSING_ON] > 0.5:
            formation_errors_1(pos[b], n, qfd[b], qpd, wv[0], wv[1], ev.qf_err[b], ev.qp_err[b])  # the true errors
        else:
            for j in range(m):
                ev.qf_err[b, j] = ev.s_qf_err[b, j]
            for j in range(3):
                ev.qp_err[b, j] = ev.s_qp_err[b, j]
        clear = _clearance_1(pos[b], ev.obs_pos[b], obs_on, cfg[b])
        ev.clearance[b] = clear
        ev.collision[b] = in_collision(clear)


@njit(cache=True, inline="always")
def in_collision(clearance):
    """A collision: the clearance (distance minus its threshold, :func:`_clearance_1`) below zero."""
    return clearance < 0.0


@njit(cache=True, inline="always")
def pair_distance(dx, dy):
    """The distance of a pair as the clearance measures it: ``sqrt(dx^2 + dy^2)`` (``hypot`` where the square
    overflows). ``min(pair_distance)`` over pairs is ``sqrt`` of the smallest square (``sqrt`` rounds
    correctly, so it keeps the order), which is how :func:`_clearance_1` takes it."""
    d2 = dx * dx + dy * dy
    return math.sqrt(d2) if d2 < math.inf else math.hypot(dx, dy)


@njit(cache=True, inline="always")
def _clearance_1(pos, obs_pos, obs_on, cfg):
    """Clearance of one environment over its robot-obstacle and robot-robot pairs (true positions): the
    smallest :func:`pair_distance` minus its threshold (``cfg[COLL_OBS]``, ``cfg[COLL_ROB]``); +inf with no
    pair. One square root per kind of pair (of the smallest squared distance) instead of one per pair."""
    r_all = pos.shape[0]
    b2o, far_o = math.inf, math.inf
    b2r, far_r = math.inf, math.inf
    for i in range(r_all):
        for o in range(obs_pos.shape[0]):
            if obs_on[o]:
                b2o, far_o = _closest(pos[i, 0] - obs_pos[o, 0], pos[i, 1] - obs_pos[o, 1], b2o, far_o)
        for j in range(i + 1, r_all):
            b2r, far_r = _closest(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], b2r, far_r)
    d_obs = math.sqrt(b2o) if b2o < math.inf else far_o
    d_rob = math.sqrt(b2r) if b2r < math.inf else far_r
    return min(d_obs - cfg[C.COLL_OBS], d_rob - cfg[C.COLL_ROB])


@njit(cache=True, _nrt=False, error_model="numpy")
def _sense_1(b, st, bt, ev):
    """Delayed (``DELAY`` steps) and noisy measurement of environment ``b`` (see :mod:`.sensing`) into the
    ``s_*`` arrays of ``ev``."""
    kb = st.k[b]
    seed = st.noise_seed[b]
    cfg = bt.cfg[b]
    obs_kind = bt.obs_kind[b]
    obs_par = bt.obs_par[b]
    s_pos, s_psi, s_opos, s_ovel = ev.s_pos[b], ev.s_psi[b], ev.s_obs_pos[b], ev.s_obs_vel[b]
    r_all = st.pos.shape[1]
    d = min(int(cfg[C.DELAY]), st.hist_pos.shape[1])
    sp = cfg[C.NOISE_POS]
    sa = cfg[C.NOISE_PSI]
    so = cfg[C.NOISE_OBS]
    dt = cfg[C.DT]
    for i in range(r_all):
        if d == 0:
            x, y, h = st.pos[b, i, 0], st.pos[b, i, 1], st.psi[b, i]
        else:
            x, y, h = st.hist_pos[b, d - 1, i, 0], st.hist_pos[b, d - 1, i, 1], st.hist_psi[b, d - 1, i]
        if sp > 0.0:
            x += sp * gauss(seed, kb, 3 * i)
            y += sp * gauss(seed, kb, 3 * i + 1)
        if sa > 0.0:
            h = wrap_angle(h + sa * gauss(seed, kb, 3 * i + 2))
        s_pos[i, 0] = x
        s_pos[i, 1] = y
        s_psi[i] = h
    t_now = max(kb - d, 0) * dt
    t_prev = max(kb - d - 1, 0) * dt
    track = int(cfg[C.OBS_TRACK])
    for o in range(obs_kind.shape[0]):
        j = 3 * r_all + 2 * o
        if so > 0.0 and track > 2:
            # the oldest measurement is step -1's, the one the finite difference takes at step 0
            ox, oy, vx, vy = obstacle_track_1(obs_kind[o], obs_par[o], seed, kb, d, dt, so, j, min(track, kb + 2))
        else:
            ox, oy, vx, vy = obstacle_1(obs_kind[o], obs_par[o], t_now)
        if so > 0.0 and track <= 2:
            ox += so * gauss(seed, kb, j)
            oy += so * gauss(seed, kb, j + 1)
            px, py, _, _ = obstacle_1(obs_kind[o], obs_par[o], t_prev)
            px += so * gauss(seed, kb - 1, j)
            py += so * gauss(seed, kb - 1, j + 1)
            vx = (ox - px) / dt
            vy = (oy - py) / dt
        s_opos[o, 0] = ox
        s_opos[o, 1] = oy
        s_ovel[o, 0] = vx
        s_ovel[o, 1] = vy


@njit(cache=True, _nrt=False, error_model="numpy")
def _advance_range(lo, hi, idx, st, u_cmd, cfg, cs_in, have_cs_in, nxt, o_cs):
    """Advance environments ``idx[lo:hi]`` of ``st`` under the commands ``u_cmd`` (B, R, 2) into ``nxt`` (both
    :data:`StateArrays`; ``nxt.noise_seed`` is the caller's); ``o_cs`` (hi - lo, R, 2) receives
    ``(cos psi', sin psi')``. With ``have_cs_in``, ``cs_in`` (B, R, 2) holds ``(cos psi, sin psi)`` of the
    current headings."""
    k, pos, psi, vel, hist_pos, hist_psi = st.k, st.pos, st.psi, st.vel, st.hist_pos, st.hist_psi
    o_k, o_pos, o_psi, o_vel, o_hpos, o_hpsi = nxt.k, nxt.pos, nxt.psi, nxt.vel, nxt.hist_pos, nxt.hist_psi
    r_all = pos.shape[1]
    depth = hist_pos.shape[1]
    for q in range(lo, hi):
        b = idx[q]
        a = cfg[b, C.A]
        dt = cfg[b, C.DT]
        limits = cfg[b, C.LIMITS_ON] > 0.5
        dyn = cfg[b, C.DYN_ON] > 0.5
        nsub = max(1, int(cfg[b, C.DYN_SUBSTEPS]))
        th = cfg[b, C.TH1 : C.TH1 + 6]
        # pose history for the measurement delay: newest first
        for j in range(depth - 1, 0, -1):
            for i in range(r_all):
                o_hpos[b, j, i, 0] = hist_pos[b, j - 1, i, 0]
                o_hpos[b, j, i, 1] = hist_pos[b, j - 1, i, 1]
                o_hpsi[b, j, i] = hist_psi[b, j - 1, i]
        if depth > 0:
            for i in range(r_all):
                o_hpos[b, 0, i, 0] = pos[b, i, 0]
                o_hpos[b, 0, i, 1] = pos[b, i, 1]
                o_hpsi[b, 0, i] = psi[b, i]
        for i in range(r_all):
            u = u_cmd[b, i, 0]
            w = u_cmd[b, i, 1]
            if limits:
                u, w = clip_inputs(u, w, cfg[b, C.U_MAX], cfg[b, C.W_MAX])
            x = pos[b, i, 0]
            y = pos[b, i, 1]
            p = psi[b, i]
            if have_cs_in:
                c1 = cs_in[b, i, 0]
                s1 = cs_in[b, i, 1]
            else:
                s1, c1 = sincos(p)
            if dyn:
                # the robot receives U_ref = (u, w); its velocities follow the first-order model
                vu = vel[b, i, 0]
                vw = vel[b, i, 1]
                h = dt / nsub
                for _ in range(nsub):
                    x, y, p, c1, s1 = zoh_step_from(x, y, p, c1, s1, vu, vw, a, h)
                    vu, vw = dynamics_step(vu, vw, u, w, th, h)
                    if limits:  # the actuators saturate the motion too (the model's static gain is not 1)
                        vu, vw = clip_inputs(vu, vw, cfg[b, C.U_MAX], cfg[b, C.W_MAX])
                o_vel[b, i, 0] = vu
                o_vel[b, i, 1] = vw
            else:
                x, y, p, c1, s1 = zoh_step_from(x, y, p, c1, s1, u, w, a, dt)
                o_vel[b, i, 0] = u
                o_vel[b, i, 1] = w
            o_pos[b, i, 0] = x
            o_pos[b, i, 1] = y
            o_psi[b, i] = p
            o_cs[q - lo, i, 0] = c1
            o_cs[q - lo, i, 1] = s1
        o_k[b] = k[b] + 1


@njit(cache=True, inline="always")  # a thin wrapper (see above)
def _step_range(lo, hi, idx, st, u_cmd, cs_in, have_cs_in, bt, nxt, ev, ws):
    """``_advance_range`` of ``st`` into ``nxt``, then ``_eval_range`` of ``nxt`` into ``ev``, for environments
    ``idx[lo:hi]``; ``ws.cs`` receives ``(cos, sin)`` of the sensed headings."""
    _advance_range(lo, hi, idx, st, u_cmd, bt.cfg, cs_in, have_cs_in, nxt, ws.cs)
    _eval_range(lo, hi, idx, nxt, bt, ev, ws, np.bool_(True))


@njit(cache=True, inline="always")
def chunk(c, nchunk, size):
    """``(lo, hi)``: chunk ``c`` of ``nchunk`` near-equal chunks of ``range(size)``."""
    return c * size // nchunk, (c + 1) * size // nchunk


def _eval_chunks(st_t, bt_t, ev_t, nchunk):
    """:func:`_eval_range` of every environment, in ``nchunk`` chunks (:func:`serial_and_parallel`)."""
    st = StateArrays(*st_t)
    bt = BatchArrays(*bt_t)
    ev = EvaluationArrays(*ev_t)
    bsz = st.pos.shape[0]
    idx = np.arange(bsz)
    for c in prange(nchunk):
        lo, hi = chunk(c, nchunk, bsz)
        ws = private_scratch(hi - lo, st.pos.shape[1], bt.obs_kind.shape[1], bt.n)
        _eval_range(lo, hi, idx, st, bt, ev, ws, np.bool_(False))


def _advance_chunks(st_t, u_cmd, cfg, nxt_t, nchunk):
    """:func:`_advance_range` of every environment, in ``nchunk`` chunks (:func:`serial_and_parallel`)."""
    st = StateArrays(*st_t)
    nxt = StateArrays(*nxt_t)
    bsz = st.pos.shape[0]
    idx = np.arange(bsz)
    for c in prange(nchunk):
        lo, hi = chunk(c, nchunk, bsz)
        _advance_range(lo, hi, idx, st, u_cmd, cfg, st.vel, np.bool_(False), nxt, private_trig(hi - lo, st.pos.shape[1]))


def _step_chunks(st_t, u_cmd, bt_t, nxt_t, ev_t, nchunk):
    """:func:`_step_range` of every environment, in ``nchunk`` chunks (:func:`serial_and_parallel`)."""
    st = StateArrays(*st_t)
    bt = BatchArrays(*bt_t)
    nxt = StateArrays(*nxt_t)
    ev = EvaluationArrays(*ev_t)
    bsz = st.pos.shape[0]
    idx = np.arange(bsz)
    for c in prange(nchunk):
        lo, hi = chunk(c, nchunk, bsz)
        ws = private_scratch(hi - lo, st.pos.shape[1], bt.obs_kind.shape[1], bt.n)
        _step_range(lo, hi, idx, st, u_cmd, st.vel, np.bool_(False), bt, nxt, ev, ws)


_eval_ser, _eval_par = serial_and_parallel(_eval_chunks)
_advance_ser, _advance_par = serial_and_parallel(_advance_chunks)
_step_ser, _step_par = serial_and_parallel(_step_chunks)


# --------------------------------------------------------------------------------------------------------
# python API
# --------------------------------------------------------------------------------------------------------
def n_chunks(bsz: int) -> int:
    """Chunks of environments a parallel kernel splits a batch into (a few per thread, for balance; handed
    out one at a time by :func:`run_parallel`)."""
    configure_threads()  # before get_num_threads starts numba's threads (and so picks the layer)
    return max(1, min(bsz, 8 * get_num_threads()))


#: The chunk size :func:`run_parallel` sets: 1 on TBB, numba's default (0) on the other layers (looked up at
#: the first call, when numba has started its threads).
_CHUNK: list[int] = []


def run_parallel(kernel: Callable, *args) -> None:
    """Call the parallel ``kernel``; on TBB with its ``prange`` chunks handed to the threads one at a time.

    By default numba gives each thread one contiguous block of ``nchunk / threads`` chunks, so on TBB a
    worker that wakes late leaves its whole block to the calling thread, which then does the step alone; one
    chunk at a time, the late worker takes a share of what remains. On OpenMP, the fallback, one chunk at
    a time is slower than numba's default, so it keeps the default. (numba's ``set_parallel_chunksize`` is set here and not inside
    the kernels: called there, it makes them uncacheable.)"""
    if not _CHUNK:
        configure_threads()  # TBB loadable before numba picks its threading layer (sim/runtime.py)
        set_parallel_chunksize(get_parallel_chunksize())  # starts numba's threads, so the layer is known
        _CHUNK.append(1 if threading_layer() == "tbb" else 0)
    prev = set_parallel_chunksize(_CHUNK[0])
    try:
        kernel(*args)
    finally:
        set_parallel_chunksize(prev)


def dispatch(serial: Callable, parallel: Callable, size: int, *args, parallel_min: int | None = None) -> None:
    """Run a loop over ``size`` environments in the form :func:`serial_and_parallel` compiled it in: from
    :data:`PARALLEL_MIN_BATCH` environments on (``parallel_min`` when given), ``parallel(*args, nchunk)`` on
    numba's threads in :func:`n_chunks` chunks (:func:`run_parallel`); below it, ``serial(*args, 1)`` on the
    calling thread, in one chunk."""
    if size >= (PARALLEL_MIN_BATCH if parallel_min is None else parallel_min):
        run_parallel(parallel, *args, n_chunks(size))
    else:
        serial(*args, 1)


def check_indices(idx, size: int, what: str = "idx", error: type[Exception] = ValueError) -> np.ndarray:
    """``idx`` as a 1-D int64 array of indices in ``[0, size)``; ``error`` naming the problem otherwise (a
    boolean mask or floats are not indices). Empty input gives an empty array."""
    a = np.asarray(idx)
    if a.size == 0:
        return np.empty(0, dtype=np.int64)
    if a.dtype.kind not in "iu" or a.ndim != 1 or a.min() < 0 or a.max() >= size:
        raise error(f"{what} must be 1-D integer indices in [0, {size}), got {a.dtype} {a.shape}: {a}")
    return np.ascontiguousarray(a, dtype=np.int64)


def evaluate(state: State, batch: Batch, out: Evaluation | None = None) -> Evaluation:
    """Run the analytical controller and the sensors at ``state``: references, obstacles, potentials,
    errors, baseline commands, clearance. Pure: ``state`` and ``batch`` are not modified."""
    ev = Evaluation.empty(batch) if out is None else out
    dispatch(_eval_ser, _eval_par, batch.size, state.arrays(), batch.arrays(), ev.arrays())
    return ev


def advance(state: State, inputs: np.ndarray, batch: Batch, out: State | None = None) -> State:
    """Integrate every robot over one control period under ``inputs`` (B, R, 2) ``(u, omega)``.

    Exact zero-order hold, after the actuator limits (when on) and through the dynamic model (when on; the
    limits then also saturate the model's velocities, whose static gain ``1/th4`` is not exactly 1).
    Returns a new state (or fills ``out``, which may not alias ``state``).
    """
    inputs = np.ascontiguousarray(inputs, dtype=np.float64)
    if inputs.shape != state.vel.shape:
        raise ValueError(f"inputs must have shape {state.vel.shape} (B, R, 2), got {inputs.shape}")
    nxt = state.empty_like() if out is None else out
    nxt.noise_seed[:] = state.noise_seed
    dispatch(_advance_ser, _advance_par, batch.size, state.arrays(), inputs, batch.cfg, nxt.arrays())
    return nxt


def step(
    state: State,
    inputs: np.ndarray,
    batch: Batch,
    out_state: State | None = None,
    out_eval: Evaluation | None = None,
) -> tuple[State, Evaluation]:
    """:func:`advance` then :func:`evaluate` at the new state, in one pass over the batch.

    The same per-environment code as the two calls, hence the same numbers bit for bit, in one parallel
    region instead of two. Fills ``out_state`` (which may not alias ``state``) and ``out_eval`` when given.
    Returns ``(next_state, evaluation at next_state)``.
    """
    inputs = np.ascontiguousarray(inputs, dtype=np.float64)
    if inputs.shape != state.vel.shape:
        raise ValueError(f"inputs must have shape {state.vel.shape} (B, R, 2), got {inputs.shape}")
    nxt = state.empty_like() if out_state is None else out_state
    nxt.noise_seed[:] = state.noise_seed
    ev = Evaluation.empty(batch) if out_eval is None else out_eval
    dispatch(_step_ser, _step_par, batch.size, state.arrays(), inputs, batch.arrays(), nxt.arrays(), ev.arrays())
    return nxt, ev


def full_inputs(ev: Evaluation, formation_inputs: np.ndarray | None, n: int) -> np.ndarray:
    """Commands of every robot: ``formation_inputs`` (B, N, 2) for the formation (the baseline if None),
    the free robots' own avoidance for the others."""
    u = ev.u_base.copy()
    if formation_inputs is not None:
        u[:, :n] = formation_inputs
    return u


@dataclass
class Log:
    """Time series of a batched rollout; T + 1 samples at ``t = 0, dt, ..., T dt`` (inputs: T).

    Attributes: t (T+1, B); pos (T+1, B, R, 2); psi (T+1, B, R); qf_err (T+1, B, m); qp_err (T+1, B, 3);
    phi (T+1, B, R); dphidt (T+1, B, R); ref (T+1, B, 6); obs_pos (T+1, B, O, 2); obs_on (B, O);
    clearance (T+1, B); collision (T+1, B); inputs (T, B, R, 2) the commands applied.
    """

    t: np.ndarray
    pos: np.ndarray
    psi: np.ndarray
    qf_err: np.ndarray
    qp_err: np.ndarray
    phi: np.ndarray
    dphidt: np.ndarray
    ref: np.ndarray
    obs_pos: np.ndarray
    obs_on: np.ndarray
    clearance: np.ndarray
    collision: np.ndarray
    inputs: np.ndarray


Policy = Callable[[State, Evaluation], "np.ndarray | None"]


def rollout(
    batch: Batch,
    state: State,
    steps: int | None = None,
    policy: Policy | None = None,
    progress: Callable[[int], None] | None = None,
) -> Log:
    """Run B scenarios for ``steps`` control periods (default: the batch's largest horizon).

    ``policy(state, ev)`` returns the formation's commands (B, N, 2) or None for the analytical baseline;
    the free robots always run their own avoidance. ``progress(k)`` is called after each step.
    """
    steps = int(batch.horizon.max()) if steps is None else int(steps)
    bsz, r, o, n = batch.size, batch.n_robots, batch.n_obstacles, batch.n
    m = 2 * n - 3
    lg = Log(
        t=np.empty((steps + 1, bsz)), pos=np.empty((steps + 1, bsz, r, 2)), psi=np.empty((steps + 1, bsz, r)),
        qf_err=np.empty((steps + 1, bsz, m)), qp_err=np.empty((steps + 1, bsz, 3)),
        phi=np.empty((steps + 1, bsz, r)), dphidt=np.empty((steps + 1, bsz, r)), ref=np.empty((steps + 1, bsz, 6)),
        obs_pos=np.empty((steps + 1, bsz, o, 2)), obs_on=batch.obs_kind != OBS_OFF,
        clearance=np.empty((steps + 1, bsz)), collision=np.empty((steps + 1, bsz), dtype=bool),
        inputs=np.empty((steps, bsz, r, 2)),
    )  # fmt: skip
    ev = Evaluation.empty(batch)
    for k in range(steps + 1):
        evaluate(state, batch, out=ev)
        lg.t[k] = state.k * batch.cfg[:, C.DT]
        lg.pos[k] = state.pos
        lg.psi[k] = state.psi
        lg.qf_err[k] = ev.qf_err
        lg.qp_err[k] = ev.qp_err
        lg.phi[k] = ev.phi
        lg.dphidt[k] = ev.dphidt
        lg.ref[k] = ev.ref
        lg.obs_pos[k] = ev.obs_pos
        lg.clearance[k] = ev.clearance
        lg.collision[k] = ev.collision
        if k == steps:
            break
        u = full_inputs(ev, None if policy is None else policy(state, ev), n)
        lg.inputs[k] = u
        state = advance(state, u, batch)
        if progress is not None:
            progress(k + 1)
    return lg


def collision_thresholds(cfg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The collision thresholds of configuration rows ``cfg`` (..., CFG_SIZE): ``(robot-obstacle centre,
    robot-robot)`` in m, as the clearance subtracts them (copies)."""
    return cfg[..., C.COLL_OBS].copy(), cfg[..., C.COLL_ROB].copy()


def distances(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """:func:`pair_distance` of every element of ``dx``, ``dy`` (same shape): the distances of pairs as the
    core's clearance measures them."""
    dx = np.ascontiguousarray(dx, dtype=np.float64)
    dy = np.ascontiguousarray(dy, dtype=np.float64)
    if dx.shape != dy.shape:
        raise ValueError(f"dx and dy must have the same shape, got {dx.shape} and {dy.shape}")
    out = np.empty(dx.shape)
    _pair_distances(dx.reshape(-1), dy.reshape(-1), out.reshape(-1))
    return out


@njit(cache=True)
def _pair_distances(dx, dy, out):
    for i in range(dx.shape[0]):
        out[i] = pair_distance(dx[i], dy[i])


def world_velocity(state: State, batch: Batch) -> np.ndarray:
    """Control-point velocities ``J_r(psi) U`` (B, R, 2) of the last step's motion."""
    return _world_velocity(state.psi, state.vel, batch.cfg)


@njit(cache=True)
def _world_velocity(psi, vel, cfg):
    out = np.empty(vel.shape)
    for b in range(vel.shape[0]):
        for i in range(vel.shape[1]):
            vx, vy = jr_apply(psi[b, i], vel[b, i, 0], vel[b, i, 1], cfg[b, C.A])
            out[b, i, 0] = vx
            out[b, i, 1] = vy
    return out
