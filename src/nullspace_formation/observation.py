"""Observation and reward of the RL task, computed per environment by a compiled kernel.

Shared by every front end (gymnasium Env and VectorEnv, SB3 adapter, PettingZoo env), so that each computes
the same numbers bit for bit. Layout of the flat observation for N robots and K obstacle slots
(``obs_size(N, K) = (2N - 3) + 3 + 2 + 9N + 5K``); every entry is scaled to O(1) and clipped to
``[-OBS_CLIP, OBS_CLIP]``:

=================  ====================================================  ===========  ==================
index              meaning                                               unit         scale (divided by)
=================  ====================================================  ===========  ==================
``0 .. N-2``       shape errors ``rho~_2 .. rho~_N``                     m            1
``N-1 .. 2N-4``    shape errors ``beta~_3 .. beta~_N``                   rad          pi
``m + 0, 1``       posture errors ``x~_c, y~_c``                         m            2
``m + 2``          posture error ``theta~``                              rad          pi
``m + 3, 4``       reference velocity ``dx_d, dy_d``                     m/s          0.5
per robot i        9 values from ``m + 5 + 9 i``:                                     
  ``+0, +1``       position relative to the formation's centroid         m            2
  ``+2, +3``       ``cos psi_i, sin psi_i``                              1            1
  ``+4, +5``       velocity ``(u_i, omega_i)`` of the last step          m/s, rad/s   u_max, omega_max
  ``+6, +7``       baseline command ``(u_c, omega_c)``                   m/s, rad/s   u_max, omega_max
  ``+8``           potential ``phi_i``                                   1            1
per slot j         5 values from ``m + 5 + 9 N + 5 j``, the K nearest obstacles (and free robots) to the
                   centroid, nearest first, zero-padded:
  ``+0``           1 if the slot holds an obstacle, else 0               1            1
  ``+1, +2``       position relative to the formation's centroid         m            2
  ``+3, +4``       velocity                                              m/s          1
=================  ====================================================  ===========  ==================

Reward per step: ``r = -(w_shape * sum q~_f^2 + w_posture * (x~_c^2 + y~_c^2 + theta~^2)
+ w_effort * mean_i((u_i/u_max)^2 + (omega_i/omega_max)^2) + w_collision * [collision])``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import config as C
from .core import n_chunks
from .kinematics import jr_apply
from .trajectory import OBS_OFF

OBS_CLIP = 100.0
POS_SCALE = 2.0
REF_VEL_SCALE = 0.5
OBS_VEL_SCALE = 1.0
#: Names of the reward terms, in the order of the kernel's output columns.
REWARD_TERMS = ("shape", "posture", "effort", "collision")


def obs_size(n: int, k: int) -> int:
    """Length of the flat observation for ``n`` robots and ``k`` obstacle slots."""
    return (2 * n - 3) + 5 + 9 * n + 5 * k


@njit(cache=True, inline="always")
def _put(out, i, v):
    if v > OBS_CLIP:
        v = OBS_CLIP
    elif v < -OBS_CLIP:
        v = -OBS_CLIP
    elif v != v:  # NaN cannot reach here from the core; keep the promise anyway
        v = 0.0
    out[i] = v


@njit(cache=True)
def _observe_range(lo, hi, n, kslots, pos, psi, vel, cfg, obs_kind, u_base, qf_err, qp_err, phi, ref, obs_pos,
                   obs_vel, out):  # fmt: skip
    r_all = pos.shape[1]
    n_obs = obs_kind.shape[1]
    m = 2 * n - 3
    ns = n_obs + r_all - n
    dist = np.empty(ns)
    order = np.empty(ns, dtype=np.int64)
    sx = np.empty(ns)
    sy = np.empty(ns)
    svx = np.empty(ns)
    svy = np.empty(ns)
    for b in range(lo, hi):
        o = out[b]
        umax = cfg[b, C.U_MAX]
        wmax = cfg[b, C.W_MAX]
        for r in range(m):
            _put(o, r, qf_err[b, r] / (math.pi if r >= n - 1 else 1.0))
        _put(o, m, qp_err[b, 0] / POS_SCALE)
        _put(o, m + 1, qp_err[b, 1] / POS_SCALE)
        _put(o, m + 2, qp_err[b, 2] / math.pi)
        _put(o, m + 3, ref[b, 3] / REF_VEL_SCALE)
        _put(o, m + 4, ref[b, 4] / REF_VEL_SCALE)
        cx = 0.0
        cy = 0.0
        for i in range(n):
            cx += pos[b, i, 0]
            cy += pos[b, i, 1]
        cx /= n
        cy /= n
        base = m + 5
        for i in range(n):
            j = base + 9 * i
            _put(o, j, (pos[b, i, 0] - cx) / POS_SCALE)
            _put(o, j + 1, (pos[b, i, 1] - cy) / POS_SCALE)
            o[j + 2] = math.cos(psi[b, i])
            o[j + 3] = math.sin(psi[b, i])
            _put(o, j + 4, vel[b, i, 0] / umax)
            _put(o, j + 5, vel[b, i, 1] / wmax)
            _put(o, j + 6, u_base[b, i, 0] / umax)
            _put(o, j + 7, u_base[b, i, 1] / wmax)
            _put(o, j + 8, phi[b, i])
        # sources: active obstacles, then free robots
        cnt = 0
        for s in range(n_obs):
            if obs_kind[b, s] != OBS_OFF:
                sx[cnt] = obs_pos[b, s, 0]
                sy[cnt] = obs_pos[b, s, 1]
                svx[cnt] = obs_vel[b, s, 0]
                svy[cnt] = obs_vel[b, s, 1]
                cnt += 1
        for i in range(n, r_all):
            sx[cnt] = pos[b, i, 0]
            sy[cnt] = pos[b, i, 1]
            vx, vy = jr_apply(psi[b, i], vel[b, i, 0], vel[b, i, 1], cfg[b, C.A])
            svx[cnt] = vx
            svy[cnt] = vy
            cnt += 1
        for s in range(cnt):
            dist[s] = (sx[s] - cx) ** 2 + (sy[s] - cy) ** 2
            order[s] = s
        # selection of the K nearest (stable: ties keep their order)
        base = m + 5 + 9 * n
        for j in range(kslots):
            q = base + 5 * j
            if j < cnt:
                best = j
                for s in range(j + 1, cnt):
                    if dist[order[s]] < dist[order[best]]:
                        best = s
                tmp = order[j]
                order[j] = order[best]
                order[best] = tmp
                s = order[j]
                o[q] = 1.0
                _put(o, q + 1, (sx[s] - cx) / POS_SCALE)
                _put(o, q + 2, (sy[s] - cy) / POS_SCALE)
                _put(o, q + 3, svx[s] / OBS_VEL_SCALE)
                _put(o, q + 4, svy[s] / OBS_VEL_SCALE)
            else:
                for z in range(5):
                    o[q + z] = 0.0


@njit(cache=True, parallel=True)
def _observe_par(n, kslots, pos, psi, vel, cfg, obs_kind, u_base, qf_err, qp_err, phi, ref, obs_pos, obs_vel, out,
                 nchunk):  # fmt: skip
    bsz = pos.shape[0]
    for c in prange(nchunk):
        _observe_range(c * bsz // nchunk, (c + 1) * bsz // nchunk, n, kslots, pos, psi, vel, cfg, obs_kind,
                       u_base, qf_err, qp_err, phi, ref, obs_pos, obs_vel, out)  # fmt: skip


def observe(state, ev, batch, kslots: int, out: np.ndarray | None = None, parallel_min: int = 16) -> np.ndarray:
    """Observations (B, obs_size(N, kslots)) float32 of every environment (see the module docstring).

    Positions, headings, errors and obstacles are the sensed ones (``ev.s_*``); the velocities are the
    robots' own (odometry)."""
    bsz = batch.size
    if out is None:
        out = np.empty((bsz, obs_size(batch.n, kslots)), dtype=np.float32)
    # the policy observes what the controller senses (delayed, noisy when the sensing options are on)
    args = (batch.n, kslots, ev.s_pos, ev.s_psi, state.vel, batch.cfg, batch.obs_kind, ev.u_base, ev.s_qf_err,
            ev.s_qp_err, ev.phi, ev.ref, ev.s_obs_pos, ev.s_obs_vel, out)  # fmt: skip
    if bsz >= parallel_min:
        _observe_par(*args, n_chunks(bsz))
    else:
        _observe_range(0, bsz, *args)
    return out


@njit(cache=True)
def _reward_kernel(n, inputs, cfg, qf_err, qp_err, collision, weights, terms, reward):
    m = 2 * n - 3
    for b in range(inputs.shape[0]):
        sh = 0.0
        for r in range(m):
            sh += qf_err[b, r] * qf_err[b, r]
        po = qp_err[b, 0] ** 2 + qp_err[b, 1] ** 2 + qp_err[b, 2] ** 2
        ef = 0.0
        for i in range(n):
            ef += (inputs[b, i, 0] / cfg[b, C.U_MAX]) ** 2 + (inputs[b, i, 1] / cfg[b, C.W_MAX]) ** 2
        ef /= n
        co = 1.0 if collision[b] else 0.0
        terms[b, 0] = -weights[0] * sh
        terms[b, 1] = -weights[1] * po
        terms[b, 2] = -weights[2] * ef
        terms[b, 3] = -weights[3] * co
        reward[b] = terms[b, 0] + terms[b, 1] + terms[b, 2] + terms[b, 3]


def reward(inputs: np.ndarray, ev, batch, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-step reward (B,) and its weighted terms (B, 4) in the order of :data:`REWARD_TERMS`.

    ``inputs`` (B, R, 2) are the commands applied this step; ``ev`` the evaluation at the new state.
    """
    bsz = batch.size
    terms = np.empty((bsz, 4))
    rew = np.empty(bsz)
    _reward_kernel(batch.n, np.ascontiguousarray(inputs), batch.cfg, ev.qf_err, ev.qp_err, ev.collision,
                   np.ascontiguousarray(weights, dtype=np.float64), terms, rew)  # fmt: skip
    return rew, terms
