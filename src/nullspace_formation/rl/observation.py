"""Observation of the RL task, computed per environment by a compiled kernel.

Shared by every front end (gymnasium Env and VectorEnv, SB3 adapter, PettingZoo env), so that each computes
the same numbers bit for bit. The layouts are declared once, below: :data:`FORMATION_OBSERVATION` (the
gymnasium env's observation), :data:`AGENT_OBSERVATION` (each PettingZoo agent's) and
:data:`PADDED_AGENT_OBSERVATION` (an agent's padded to the largest N, for one policy over every N). Their
sizes, the offsets the kernels write at, the vectors :mod:`.frames` turns, the padding, what a saved policy
records and the docs' tables (docs/env.md, docs/multiagent.md; ``python docs/make_docs.py``) come from them.
Every entry is divided by its scale to O(1) and clipped to ``[-OBS_CLIP, OBS_CLIP]``.

To add a field: a :class:`~.layout.Part` in its block here, its value in the kernel that writes the block
(``_write_shared``, ``_write_robot`` or ``_write_nearest``), and its test; then ``python docs/make_docs.py``.

The reward is in :mod:`nullspace_formation.rl.reward`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..physics import config as C
from ..physics.elementary import sincos
from ..physics.geometry import centroid_1
from ..physics.kinematics import jr_apply_cs
from ..physics.trajectory import OBS_OFF
from ..sim import core
from ..sim.core import (
    BatchArrays,
    EvaluationArrays,
    carve_block,
    carve_run,
    chunk,
    private_floats,
    private_ints,
    serial_and_parallel,
)
from .layout import ONE, Block, Count, Layout, Part

OBS_CLIP = 100.0
POS_SCALE = 2.0
REF_VEL_SCALE = 0.5
OBS_VEL_SCALE = 1.0
ANGLE_SCALE = math.pi
_N, _K, _N_1, _N_2 = Count(1), Count(0, 1), Count(1, 0, -1), Count(1, 0, -2)

_RHO = Block("rho", _N_1, (Part("error", 1, "shape errors ``rho~_2 .. rho~_N`` (``q_fd - q_f``)", "m"),))
_BETA = Block("beta", _N_2, (Part("error", 1, "shape errors ``beta~_3 .. beta~_N``", "rad", ANGLE_SCALE),))
_POSTURE = Block("posture", ONE, (
    Part("position_error", 2, "posture errors ``x~_c, y~_c``", "m", POS_SCALE, vector=True),
    Part("heading_error", 1, "posture error ``theta~``", "rad", ANGLE_SCALE),
    Part("reference_velocity", 2, "reference velocity ``dx_d, dy_d``", "m/s", REF_VEL_SCALE, vector=True),
))  # fmt: skip
#: One robot's values (``_write_robot``): in the formation's observation for every robot, in an agent's for itself.
_ROBOT_PARTS = (
    Part("position", 2, "position relative to the formation's centroid", "m", POS_SCALE, vector=True),
    Part("heading", 2, "``cos psi_i, sin psi_i``", vector=True),
    Part("velocity", 2, "velocity ``(u_i, omega_i)`` of the last step", "m/s, rad/s", "u_max, omega_max"),
    Part("baseline", 2, "the paper's controller's command ``(u_c, omega_c)``", "m/s, rad/s", "u_max, omega_max"),
    Part("potential", 1, "potential ``phi_i``"),
)
_PRESENT = Part("present", 1, "1 if the slot is filled, else 0 (padding)")


def _slots(relative_to: str) -> Block:
    """The K obstacle slots (``_write_nearest``): the obstacles and free robots nearest ``relative_to``."""
    return Block("slot", _K, (
        _PRESENT,
        Part("position", 2, f"position relative to {relative_to}", "m", POS_SCALE, vector=True),
        Part("velocity", 2, "velocity", "m/s", OBS_VEL_SCALE, vector=True),
    ), f"the K obstacles and free robots nearest {relative_to}, nearest first, zero-padded")  # fmt: skip


_TEAMMATE_PARTS = (
    Part("position", 2, "position relative to the agent", "m", POS_SCALE, vector=True),
    Part("velocity", 2, "velocity", "m/s", OBS_VEL_SCALE, vector=True),
)

#: The formation's observation: shape and posture errors, every robot, the K nearest obstacle slots.
FORMATION_OBSERVATION = Layout("formation observation", (
    _RHO, _BETA, _POSTURE, Block("robot", _N, _ROBOT_PARTS, "robot i, robot 1 first"), _slots("the formation's centroid"),
))  # fmt: skip
#: One agent's observation: the shared errors, its one-hot index, its own values, its K nearest obstacle slots
#: and its N - 1 teammates, nearest first.
AGENT_OBSERVATION = Layout("agent observation", (
    _RHO, _BETA, _POSTURE,
    Block("index", _N, (Part("one_hot", 1, "1 at the agent's own index, else 0"),)),
    Block("own", ONE, _ROBOT_PARTS, "the agent's own values"),
    _slots("the agent"),
    Block("teammate", _N_1, _TEAMMATE_PARTS, "the N - 1 teammates, nearest first"),
))  # fmt: skip
#: An agent's observation padded to ``n_max`` robots (:func:`pad_agent_obs`): each N-dependent block padded with
#: zeros, and each teammate slot led by a presence flag, as the obstacle slots are.
PADDED_AGENT_OBSERVATION = Layout("padded agent observation", tuple(
    b if b.name != "teammate" else b._replace(parts=(_PRESENT, *_TEAMMATE_PARTS)) for b in AGENT_OBSERVATION.blocks
))  # fmt: skip

# what the kernels read of the declarations: widths, each part's offset in its block, each block's start as
# (per robot, per slot, constant), a tuple numba takes as a compile-time constant (:func:`_at`)
POSTURE_WIDTH = _POSTURE.width
ROBOT_WIDTH = FORMATION_OBSERVATION.block("robot").width
SLOT_WIDTH = FORMATION_OBSERVATION.block("slot").width
TEAMMATE_WIDTH = AGENT_OBSERVATION.block("teammate").width
_P_POS, _P_HEAD, _P_VEL, _P_BASE, _P_PHI = (FORMATION_OBSERVATION.block("robot").at(p.name) for p in _ROBOT_PARTS)
_P_POSTURE_XY, _P_POSTURE_TH, _P_REF = (_POSTURE.at(p.name) for p in _POSTURE.parts)
_RHO_AT, _BETA_AT, _POSTURE_AT = (tuple(FORMATION_OBSERVATION.start(b)) for b in ("rho", "beta", "posture"))
_ROBOTS_AT, _SLOTS_AT = (tuple(FORMATION_OBSERVATION.start(b)) for b in ("robot", "slot"))
_INDEX_AT, _OWN_AT, _AGENT_SLOTS_AT, _MATES_AT = (tuple(AGENT_OBSERVATION.start(b))
                                                  for b in ("index", "own", "slot", "teammate"))  # fmt: skip
if any(AGENT_OBSERVATION.start(b) != FORMATION_OBSERVATION.start(b) for b in ("rho", "beta", "posture")):
    raise ImportError("the agent observation must start with the formation observation's shared errors")


@njit(cache=True, inline="always")
def _at(start, n, k):
    """The offset of a block that starts at ``start`` (:meth:`.Layout.start` as a tuple) for ``n``, ``k``."""
    return start[0] * n + start[1] * k + start[2]


def obs_size(n: int, k: int) -> int:
    """Length of the flat observation for ``n`` robots and ``k`` obstacle slots."""
    return FORMATION_OBSERVATION.size(n, k)


def nearest_source_distance(obs: np.ndarray, n: int, k: int, ahead_s: float = 0.0) -> np.ndarray:
    """(B, N) distance (m) from each formation robot to the nearest obstacle or free robot of the K observed
    slots of ``obs`` (B, obs_size(n, k)), as the observation has them (sensed, clipped); ``inf`` where no slot
    is occupied.

    With ``ahead_s > 0``, the closest approach within the next ``ahead_s`` seconds instead, every source moving
    on at its observed velocity and every robot at the reference velocity: ``|r + v t*|`` with ``r`` the
    source's position relative to the robot, ``v`` its relative velocity and ``t* = clip(-r.v / |v|^2, 0,
    ahead_s)``."""
    obs = np.asarray(obs, dtype=np.float64)
    if k == 0:
        return np.full((obs.shape[0], n), np.inf)
    f = FORMATION_OBSERVATION.unpack(obs, n, k)
    robots = f["robot.position"] * POS_SCALE  # (B, N, 2)
    occupied = f["slot.present"][:, :, 0] > 0.5  # (B, K)
    r = f["slot.position"][:, None, :, :] * POS_SCALE - robots[:, :, None, :]  # (B, N, K, 2)
    if ahead_s > 0.0:
        v_ref = f["posture.reference_velocity"][:, 0] * REF_VEL_SCALE  # (B, 2)
        v = f["slot.velocity"] * OBS_VEL_SCALE - v_ref[:, None, :]  # (B, K, 2), the same for every robot
        v2 = np.maximum((v * v).sum(axis=-1), 1e-12)[:, None, :]  # (B, 1, K)
        t = np.clip(-(r * v[:, None]).sum(axis=-1) / v2, 0.0, ahead_s)  # (B, N, K)
        r = r + v[:, None] * t[..., None]
    d = np.linalg.norm(r, axis=-1)  # (B, N, K)
    d[~np.broadcast_to(occupied[:, None, :], d.shape)] = np.inf
    return d.min(axis=2, initial=np.inf)


@njit(cache=True, inline="always")
def _put(out, i, v):
    if v > OBS_CLIP:
        v = OBS_CLIP
    elif v < -OBS_CLIP:
        v = -OBS_CLIP
    elif v != v:  # NaN cannot reach here from the core; keep the promise anyway
        v = 0.0
    out[i] = v


@njit(cache=True, inline="always")
def _write_shared(o, n, qf_err, qp_err, ref):
    """The blocks ``rho``, ``beta`` and ``posture`` (the formation's errors and the reference velocity)."""
    rho, beta, p = _at(_RHO_AT, n, 0), _at(_BETA_AT, n, 0), _at(_POSTURE_AT, n, 0)
    for r in range(n - 1):
        _put(o, rho + r, qf_err[r])
    for r in range(n - 2):
        _put(o, beta + r, qf_err[n - 1 + r] / ANGLE_SCALE)
    _put(o, p + _P_POSTURE_XY, qp_err[0] / POS_SCALE)
    _put(o, p + _P_POSTURE_XY + 1, qp_err[1] / POS_SCALE)
    _put(o, p + _P_POSTURE_TH, qp_err[2] / ANGLE_SCALE)
    _put(o, p + _P_REF, ref[3] / REF_VEL_SCALE)
    _put(o, p + _P_REF + 1, ref[4] / REF_VEL_SCALE)


@njit(cache=True, inline="always")
def _write_robot(o, j, i, pos, cs, vel, u_base, phi, cx, cy, umax, wmax):
    """Robot i's parts of a ``robot`` (or ``own``) block into ``o[j : j + ROBOT_WIDTH]``, its position relative
    to ``(cx, cy)``; ``cs`` (R, 2) holds ``(cos psi, sin psi)`` of the headings."""
    _put(o, j + _P_POS, (pos[i, 0] - cx) / POS_SCALE)
    _put(o, j + _P_POS + 1, (pos[i, 1] - cy) / POS_SCALE)
    o[j + _P_HEAD] = cs[i, 0]
    o[j + _P_HEAD + 1] = cs[i, 1]
    _put(o, j + _P_VEL, vel[i, 0] / umax)
    _put(o, j + _P_VEL + 1, vel[i, 1] / wmax)
    _put(o, j + _P_BASE, u_base[i, 0] / umax)
    _put(o, j + _P_BASE + 1, u_base[i, 1] / wmax)
    _put(o, j + _P_PHI, phi[i])


@njit(cache=True, inline="always")
def _gather_sources(n, pos, cs, vel, a, obs_kind, obs_pos, obs_vel, sx, sy, svx, svy):
    """Active obstacles, then free robots (their velocity ``J_r U`` of the last step); returns the count."""
    cnt = 0
    for s in range(obs_kind.shape[0]):
        if obs_kind[s] != OBS_OFF:
            sx[cnt] = obs_pos[s, 0]
            sy[cnt] = obs_pos[s, 1]
            svx[cnt] = obs_vel[s, 0]
            svy[cnt] = obs_vel[s, 1]
            cnt += 1
    for i in range(n, pos.shape[0]):
        sx[cnt] = pos[i, 0]
        sy[cnt] = pos[i, 1]
        vx, vy = jr_apply_cs(cs[i, 0], cs[i, 1], vel[i, 0], vel[i, 1], a)
        svx[cnt] = vx
        svy[cnt] = vy
        cnt += 1
    return cnt


@njit(cache=True, inline="always")
def _write_nearest(o, base, width, kslots, cnt, sx, sy, svx, svy, cx, cy, dist, order, flag):
    """The ``kslots`` sources nearest ``(cx, cy)`` (selection; ties keep their order), each ``width`` values
    from ``o[base]``: ``[1,] dx, dy, vx, vy`` (the presence flag when ``flag``); zero-padded."""
    for s in range(cnt):
        dist[s] = (sx[s] - cx) ** 2 + (sy[s] - cy) ** 2
        order[s] = s
    f = 1 if flag else 0
    for j in range(kslots):
        q = base + width * j
        if j < cnt:
            best = j
            for s in range(j + 1, cnt):
                if dist[order[s]] < dist[order[best]]:
                    best = s
            tmp = order[j]
            order[j] = order[best]
            order[best] = tmp
            s = order[j]
            if flag:
                o[q] = 1.0
            _put(o, q + f, (sx[s] - cx) / POS_SCALE)
            _put(o, q + f + 1, (sy[s] - cy) / POS_SCALE)
            _put(o, q + f + 2, svx[s] / OBS_VEL_SCALE)
            _put(o, q + f + 3, svy[s] / OBS_VEL_SCALE)
        else:
            for z in range(width):
                o[q + z] = 0.0


@njit(cache=True, inline="always")
def _source_views(floats, ns):
    """The scratch of :func:`_gather_sources` and :func:`_write_nearest` for ``ns`` sources, carved out of
    ``floats``: their positions ``sx``, ``sy``, velocities ``svx``, ``svy`` and squared distances ``dist``; then
    the floats it takes. Given None it only counts (:func:`~nullspace_formation.sim.core.carve_block`)."""
    sx, o = carve_run(floats, 0, ns)
    sy, o = carve_run(floats, o, ns)
    svx, o = carve_run(floats, o, ns)
    svy, o = carve_run(floats, o, ns)
    dist, o = carve_run(floats, o, ns)
    return sx, sy, svx, svy, dist, o


@njit(cache=True, inline="always")
def observe_scratch_sizes(r_all, n_obs, n):
    """Float and int scratch of one :func:`observe_1` call (plus ``2 R`` floats for the cosines)."""
    ns = n_obs + r_all - n
    return _source_views(None, ns)[5] + 2 * r_all, ns


@njit(cache=True, inline="always")
def observe_1(o, b, kslots, bt, ev, vel, cs, wsf, wsi):
    """The observation of environment ``b`` into ``o`` (obs_size,), from what the controller sensed (the
    ``s_*`` arrays of ``ev``, :data:`~nullspace_formation.sim.core.EvaluationArrays`; ``bt`` the
    :data:`~nullspace_formation.sim.core.BatchArrays`): ``vel`` (R, 2) the robots' velocities, ``cs`` (R, 2)
    the cosine and sine of the sensed headings, ``wsf``, ``wsi`` scratch of :func:`observe_scratch_sizes`.
    Shared by every caller, so that they give the same bits."""
    n, cfg, obs_kind = bt.n, bt.cfg[b], bt.obs_kind[b]
    pos, u_base, qf_err, qp_err = ev.s_pos[b], ev.u_base[b], ev.s_qf_err[b], ev.s_qp_err[b]
    phi, ref, obs_pos, obs_vel = ev.phi[b], ev.ref[b], ev.s_obs_pos[b], ev.s_obs_vel[b]
    sx, sy, svx, svy, dist, _ = _source_views(wsf, wsi.shape[0])
    _write_shared(o, n, qf_err, qp_err, ref)
    cx, cy = centroid_1(pos, n)
    robots = _at(_ROBOTS_AT, n, kslots)
    for i in range(n):
        _write_robot(o, robots + ROBOT_WIDTH * i, i, pos, cs, vel, u_base, phi, cx, cy, cfg[C.U_MAX], cfg[C.W_MAX])
    cnt = _gather_sources(n, pos, cs, vel, cfg[C.A], obs_kind, obs_pos, obs_vel, sx, sy, svx, svy)
    _write_nearest(o, _at(_SLOTS_AT, n, kslots), SLOT_WIDTH, kslots, cnt, sx, sy, svx, svy, cx, cy, dist, wsi, True)


@njit(cache=True, _nrt=False, error_model="numpy")
def _observe_range(lo, hi, idx, kslots, vel, bt, ev, out, wsf, wsi):
    """Observations of environments ``idx[lo:hi]`` into ``out``; ``vel`` (B, R, 2) the robots' velocities;
    ``wsf``, ``wsi`` scratch of ``observe_scratch_sizes``."""
    psi = ev.s_psi
    r_all = psi.shape[1]
    nf = wsf.shape[0] - 2 * r_all
    cs = wsf[nf:].reshape((r_all, 2))
    for q in range(lo, hi):
        b = idx[q]
        for i in range(r_all):
            s, c = sincos(psi[b, i])
            cs[i, 0] = c
            cs[i, 1] = s
        observe_1(out[b], b, kslots, bt, ev, vel[b], cs, wsf[:nf], wsi)


def agent_obs_size(n: int, k: int) -> int:
    """Length of one agent's observation (:data:`AGENT_OBSERVATION`)."""
    return AGENT_OBSERVATION.size(n, k)


def padded_agent_obs_size(n_max: int, k: int) -> int:
    """Length of one agent's observation padded to ``n_max`` robots (:func:`pad_agent_obs`)."""
    return PADDED_AGENT_OBSERVATION.size(n_max, k)


def pad_agent_obs(aobs: np.ndarray, k: int, n_max: int) -> np.ndarray:
    """The agent observations ``aobs`` (B, N, agent_obs_size(N, k)) of formations of N <= ``n_max`` robots in
    the layout :data:`PADDED_AGENT_OBSERVATION` for ``n_max`` (size :func:`padded_agent_obs_size`), so that one
    shared policy serves every N.

    Each N-dependent block is zero-padded to ``n_max``: the shape errors ``rho~_2 .. rho~_N`` to ``n_max - 1``
    values and ``beta~_3 .. beta~_N`` to ``n_max - 2``, the one-hot index to ``n_max``, and the ``N - 1``
    teammates to ``n_max - 1`` slots, each led by a presence flag (1 for a teammate, 0 for padding, as the
    obstacle slots are) so that a padded slot does not read as a teammate at the agent's own position. The
    shared posture block, the agent's own values and its obstacle slots are copied as they are."""
    b, n, d = aobs.shape
    if not 3 <= n <= n_max or d != agent_obs_size(n, k):
        raise ValueError(f"expected agent observations (B, N, {agent_obs_size(n, k)}) with 3 <= N <= {n_max}, "
                         f"got shape {aobs.shape} for K = {k}")  # fmt: skip
    return PADDED_AGENT_OBSERVATION.pad(aobs, AGENT_OBSERVATION, n, n_max, k)


@njit(cache=True, inline="always")
def _agent_views(floats, r_all, n_obs, n):
    """The scratch of :func:`_agent_observe_rows`, carved out of ``floats``: the sources'
    (:func:`_source_views`), the N - 1 teammates' positions ``tx``, ``ty`` and velocities ``tvx``, ``tvy``
    (N each), the headings' ``cs`` (R, 2); then the floats it takes. Given None it only counts."""
    ns = max(n_obs + r_all - n, n)
    sx, sy, svx, svy, dist, o = _source_views(floats, ns)
    tx, o = carve_run(floats, o, n)
    ty, o = carve_run(floats, o, n)
    tvx, o = carve_run(floats, o, n)
    tvy, o = carve_run(floats, o, n)
    cs, o = carve_block(floats, o, r_all, 2)
    return (sx, sy, svx, svy, dist), (tx, ty, tvx, tvy), cs, o


@njit(cache=True, inline="always")
def agent_observe_scratch_sizes(r_all, n_obs, n):
    """Float and int scratch of one :func:`_agent_observe_rows` call."""
    return _agent_views(None, r_all, n_obs, n)[3], max(n_obs + r_all - n, n)


@njit(cache=True, _nrt=False, error_model="numpy")
def _agent_observe_rows(lo, hi, idx, kslots, vel, bt, ev, out, wsf, wsi):
    """Per-agent observations ``out[b]`` (N, agent_obs_size) of environments ``b = idx[lo:hi]``: shared
    errors, the agent's one-hot index, its own 9 values (position relative to the centroid), its K nearest
    obstacles and its N-1 teammates, nearest first, relative to the agent; from what the controller sensed
    (the ``s_*`` arrays of ``ev``) and the robots' velocities ``vel`` (B, R, 2). ``wsf``, ``wsi``: scratch of
    :func:`agent_observe_scratch_sizes`."""
    n, cfg, obs_kind = bt.n, bt.cfg, bt.obs_kind
    pos, psi, u_base, qf_err, qp_err = ev.s_pos, ev.s_psi, ev.u_base, ev.s_qf_err, ev.s_qp_err
    phi, ref, obs_pos, obs_vel = ev.phi, ev.ref, ev.s_obs_pos, ev.s_obs_vel
    r_all = pos.shape[1]
    order = wsi
    (sx, sy, svx, svy, dist), (tx, ty, tvx, tvy), cs, _ = _agent_views(wsf, r_all, obs_kind.shape[1], n)
    for q in range(lo, hi):
        b = idx[q]
        for i in range(r_all):
            s, c = sincos(psi[b, i])
            cs[i, 0] = c
            cs[i, 1] = s
        cx, cy = centroid_1(pos[b], n)
        a = cfg[b, C.A]
        # the sources (obstacles, free robots) are the same for every agent, and _write_nearest only writes
        # dist and order: gathered once per environment
        cnt = _gather_sources(n, pos[b], cs, vel[b], a, obs_kind[b], obs_pos[b], obs_vel[b], sx, sy, svx, svy)
        index, own = _at(_INDEX_AT, n, kslots), _at(_OWN_AT, n, kslots)
        slots, mates = _at(_AGENT_SLOTS_AT, n, kslots), _at(_MATES_AT, n, kslots)
        for i in range(n):
            o = out[b, i]
            _write_shared(o, n, qf_err[b], qp_err[b], ref[b])
            for j in range(n):
                o[index + j] = 1.0 if j == i else 0.0
            _write_robot(o, own, i, pos[b], cs, vel[b], u_base[b], phi[b], cx, cy, cfg[b, C.U_MAX], cfg[b, C.W_MAX])
            px = pos[b, i, 0]
            py = pos[b, i, 1]
            _write_nearest(o, slots, SLOT_WIDTH, kslots, cnt, sx, sy, svx, svy, px, py, dist, order, True)
            t = 0
            for j in range(n):
                if j != i:
                    tx[t] = pos[b, j, 0]
                    ty[t] = pos[b, j, 1]
                    vx, vy = jr_apply_cs(cs[j, 0], cs[j, 1], vel[b, j, 0], vel[b, j, 1], a)
                    tvx[t] = vx
                    tvy[t] = vy
                    t += 1
            _write_nearest(o, mates, TEAMMATE_WIDTH, n - 1, n - 1, tx, ty, tvx, tvy, px, py, dist, order, False)


def _agent_observe_chunks(idx, kslots, vel, bt_t, ev_t, out, nchunk):
    """:func:`_agent_observe_rows` of environments ``idx``, in ``nchunk`` chunks
    (:func:`~nullspace_formation.sim.core.serial_and_parallel`)."""
    bt = BatchArrays(*bt_t)
    ev = EvaluationArrays(*ev_t)
    nf, ni = agent_observe_scratch_sizes(vel.shape[1], bt.obs_kind.shape[1], bt.n)
    for c in prange(nchunk):
        lo, hi = chunk(c, nchunk, idx.shape[0])
        _agent_observe_rows(lo, hi, idx, kslots, vel, bt, ev, out, private_floats(nf), private_ints(ni))


_agent_observe_ser, _agent_observe_par = serial_and_parallel(_agent_observe_chunks)


def agent_observe(state, ev, batch, kslots: int, out: np.ndarray | None = None,
                  idx: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """Per-agent observations (B, N, agent_obs_size(N, kslots)) float32, from what the controller senses.

    ``idx``: only these environments' rows of ``out`` are written (the others keep what they hold; ValueError
    for anything but integer indices in [0, B), before anything is written); all by default. From
    ``core.PARALLEL_MIN_BATCH`` rows on, on numba's threads."""
    if out is None:
        out = np.empty((batch.size, batch.n, agent_obs_size(batch.n, kslots)), dtype=np.float32)
    rows = np.arange(batch.size) if idx is None else core.check_indices(idx, batch.size)
    core.dispatch(_agent_observe_ser, _agent_observe_par, rows.size, rows, int(kslots), state.vel, batch.arrays(),
                  ev.arrays(), out)  # fmt: skip
    return out


def _observe_chunks(idx, kslots, vel, bt_t, ev_t, out, nchunk):
    """:func:`_observe_range` of environments ``idx``, in ``nchunk`` chunks
    (:func:`~nullspace_formation.sim.core.serial_and_parallel`)."""
    bt = BatchArrays(*bt_t)
    ev = EvaluationArrays(*ev_t)
    nf, ni = observe_scratch_sizes(vel.shape[1], bt.obs_kind.shape[1], bt.n)
    for c in prange(nchunk):
        lo, hi = chunk(c, nchunk, idx.shape[0])
        _observe_range(lo, hi, idx, kslots, vel, bt, ev, out, private_floats(nf), private_ints(ni))


_observe_ser, _observe_par = serial_and_parallel(_observe_chunks)


def observe(state, ev, batch, kslots: int, out: np.ndarray | None = None,
            parallel_min: int | None = None) -> np.ndarray:  # fmt: skip
    """Observations (B, obs_size(N, kslots)) float32 of every environment (see the module docstring).

    Positions, headings, errors and obstacles are the sensed ones (``ev.s_*``); the velocities are the
    robots' own (odometry)."""
    bsz = batch.size
    if out is None:
        out = np.empty((bsz, obs_size(batch.n, kslots)), dtype=np.float32)
    # the policy observes what the controller senses (delayed, noisy when the sensing options are on)
    core.dispatch(_observe_ser, _observe_par, bsz, np.arange(bsz), int(kslots), state.vel, batch.arrays(), ev.arrays(),
                  out, parallel_min=parallel_min)  # fmt: skip
    return out
