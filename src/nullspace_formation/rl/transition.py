"""The whole RL step of B environments in one compiled pass: commands, core step, observation, reward.

:meth:`FormationTask.step <nullspace_formation.rl.task.FormationTask.step>` calls :func:`transition`. Per
environment it runs the functions that the separate calls run (the residual or direct command, then
``core._step_range``: advance and evaluate, then ``observation.observe_1`` and ``observation.reward_1``), so
it gives the same bits as ``commands -> core.step -> observe -> reward`` (``tests/test_transition.py``),
in one parallel region a step instead of four, with no temporary arrays. The cosine and sine of each
heading are computed once a step (by the integration) and reused by the controller and the observation.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from ..scenarios.family import N_UNIFORMS, _sample_kernel
from ..sim import core
from ..sim.core import (
    Batch,
    Evaluation,
    State,
    _eval_range,
    _scratch_sizes,
    _step_range,
    n_chunks,
    private_bools,
    private_floats,
    private_ints,
    private_trig,
    run_parallel,
)
from .observation import observe_1, observe_scratch_sizes, reward_1


@njit(cache=True, _nrt=False, error_model="numpy")
def _transition_range(
    lo, hi, idx, k, pos, psi, vel, hist_pos, hist_psi, u_prev, cs_prev, noise_seed, n, cfg, qfd, theta_d, traj_kind,
    traj_par, wps, nwp, obs_kind, obs_par, free_vnom, free_psinom, acts, scale, residual, kslots, weights, horizon,
    term_on, elapsed, o_k, o_pos, o_psi, o_vel, o_hpos, o_hpsi, o_u, o_qf, o_qp, o_phi, o_dphi, o_ref, o_opos,
    o_ovel, o_clear, o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs, u_cmd, obs, terms, rew,
    terminated, truncated, wsf, wsb, cs, osf, osi,
):  # fmt: skip
    r_all = pos.shape[1]
    # the commands: the baseline at the current state (u_prev, eq. 21) plus the residual, or the action alone
    for q in range(lo, hi):
        b = idx[q]
        for i in range(r_all):
            for j in range(2):
                if i < n:
                    v = acts[b, 2 * i + j] * scale[b, j]
                    u_cmd[b, i, j] = u_prev[b, i, j] + v if residual else v
                else:  # free robots run their own avoidance
                    u_cmd[b, i, j] = u_prev[b, i, j]
    # the integration starts from the cosines and sines of the headings that the evaluation computed (cs_prev)
    _step_range(
        lo, hi, idx, k, pos, psi, vel, hist_pos, hist_psi, u_cmd, cs_prev, True, noise_seed, n, cfg, qfd, theta_d,
        traj_kind, traj_par, wps, nwp, obs_kind, obs_par, free_vnom, free_psinom, o_k, o_pos, o_psi, o_vel, o_hpos,
        o_hpsi, o_u, o_qf, o_qp, o_phi, o_dphi, o_ref, o_opos, o_ovel, o_clear, o_coll, o_spos, o_spsi, o_sqf,
        o_sqp, o_sopos, o_sovel, o_cs, wsf, wsb, cs,
    )  # fmt: skip
    for q in range(lo, hi):
        b = idx[q]
        # what the policy observes: what the controller sensed (cs: the sensed headings' cosines and sines)
        observe_1(obs[b], n, kslots, o_spos[b], cs[q - lo], o_vel[b], cfg[b], obs_kind[b], o_u[b], o_sqf[b],
                  o_sqp[b], o_phi[b], o_ref[b], o_sopos[b], o_sovel[b], osf, osi)  # fmt: skip
        reward_1(b, n, u_cmd, cfg, o_qf, o_qp, o_coll, o_clear, weights, terms, rew)
        e = elapsed[b] + 1
        elapsed[b] = e
        terminated[b] = o_coll[b] and term_on
        truncated[b] = e >= horizon[b]  # as gymnasium's TimeLimit: a collision on the last step is both


@njit(cache=True, parallel=True)
def _transition_par(
    k, pos, psi, vel, hist_pos, hist_psi, u_prev, cs_prev, noise_seed, n, cfg, qfd, theta_d, traj_kind, traj_par, wps, nwp,
    obs_kind, obs_par, free_vnom, free_psinom, acts, scale, residual, kslots, weights, horizon, term_on, elapsed,
    o_k, o_pos, o_psi, o_vel, o_hpos, o_hpsi, o_u, o_qf, o_qp, o_phi, o_dphi, o_ref, o_opos, o_ovel, o_clear,
    o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs, u_cmd, obs, terms, rew, terminated, truncated,
    o_seed, rs_mask, rs_u, rs_seeds, fam, fp, horizon_s, t_k, t_pos, t_psi, t_vel, nchunk,
):  # fmt: skip
    r_all = pos.shape[1]
    nf, nb = _scratch_sizes(r_all, obs_kind.shape[1], n)
    of, oi = observe_scratch_sizes(r_all, obs_kind.shape[1], n)
    step_idx, rs_idx = _split(rs_mask)
    ns = step_idx.shape[0]
    nr = rs_idx.shape[0]
    for c in prange(nchunk):
        lo = c * ns // nchunk
        hi = (c + 1) * ns // nchunk
        _transition_range(
            lo, hi, step_idx, k, pos, psi, vel, hist_pos, hist_psi, u_prev, cs_prev, noise_seed, n, cfg, qfd, theta_d,
            traj_kind, traj_par, wps, nwp, obs_kind, obs_par, free_vnom, free_psinom, acts, scale, residual, kslots,
            weights, horizon, term_on, elapsed, o_k, o_pos, o_psi, o_vel, o_hpos, o_hpsi, o_u, o_qf, o_qp, o_phi,
            o_dphi, o_ref, o_opos, o_ovel, o_clear, o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs,
            u_cmd, obs, terms, rew, terminated, truncated, private_floats(nf), private_bools(nb),
            private_trig(hi - lo, r_all), private_floats(of), private_ints(oi),
        )  # fmt: skip
        rlo = c * nr // nchunk
        rhi = (c + 1) * nr // nchunk
        if rhi > rlo:  # the environments that start a new episode instead (NEXT_STEP autoreset)
            _restart_rows(
                rs_idx[rlo:rhi].copy(), rs_u[rlo:rhi], rs_seeds[rlo:rhi], fam, fp, horizon_s, t_k, t_pos, t_psi,
                t_vel, o_k, o_pos, o_psi, o_vel, o_hpos, o_hpsi, o_seed, n, cfg, qfd, theta_d, traj_kind, traj_par,
                wps, nwp, obs_kind, obs_par, free_vnom, free_psinom, o_u, o_qf, o_qp, o_phi, o_dphi, o_ref, o_opos,
                o_ovel, o_clear, o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs, kslots, obs, elapsed,
                u_cmd, rew, terms, terminated, truncated, private_floats(nf), private_bools(nb),
                private_trig(rhi - rlo, r_all), private_floats(of), private_ints(oi),
            )  # fmt: skip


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
def _restart_rows(
    idx, u, seeds, fam, fp, horizon_s, t_k, t_pos, t_psi, t_vel, k, pos, psi, vel, hist_pos, hist_psi, noise_seed, n,
    cfg, qfd, theta_d, traj_kind, traj_par, wps, nwp, obs_kind, obs_par, free_vnom, free_psinom, o_u, o_qf, o_qp,
    o_phi, o_dphi, o_ref, o_opos, o_ovel, o_clear, o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs,
    kslots, obs, elapsed, inputs, rew, terms, terminated, truncated, wsf, wsb, cs, osf, osi,
):  # fmt: skip
    """New episodes in environments ``idx``, as :meth:`FormationTask.reset_envs
    <nullspace_formation.rl.task.FormationTask.reset_envs>` starts them: drawn by the family from the uniforms
    ``u`` (``fam``), or the fixed start ``t_*`` (1, ...) of a scenario; then :func:`_restart_range`."""
    if fam:
        _sample_kernel(idx, u, fp, n, horizon_s, qfd, theta_d, traj_kind, traj_par, wps, nwp, obs_kind, obs_par, k,
                       pos, psi, vel)  # fmt: skip
    else:
        for q in range(idx.shape[0]):
            b = idx[q]
            k[b] = t_k[0]
            for i in range(pos.shape[1]):
                for j in range(2):
                    pos[b, i, j] = t_pos[0, i, j]
                    vel[b, i, j] = t_vel[0, i, j]
                psi[b, i] = t_psi[0, i]
    _restart_range(
        idx, seeds, k, pos, psi, vel, hist_pos, hist_psi, noise_seed, n, cfg, qfd, theta_d, traj_kind, traj_par, wps,
        nwp, obs_kind, obs_par, free_vnom, free_psinom, o_u, o_qf, o_qp, o_phi, o_dphi, o_ref, o_opos, o_ovel, o_clear,
        o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs, kslots, obs, elapsed, inputs, rew, terms,
        terminated, truncated, wsf, wsb, cs, osf, osi,
    )  # fmt: skip


@njit(cache=True)
def _transition_ser(
    k, pos, psi, vel, hist_pos, hist_psi, u_prev, cs_prev, noise_seed, n, cfg, qfd, theta_d, traj_kind, traj_par, wps, nwp,
    obs_kind, obs_par, free_vnom, free_psinom, acts, scale, residual, kslots, weights, horizon, term_on, elapsed,
    o_k, o_pos, o_psi, o_vel, o_hpos, o_hpsi, o_u, o_qf, o_qp, o_phi, o_dphi, o_ref, o_opos, o_ovel, o_clear,
    o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs, u_cmd, obs, terms, rew, terminated, truncated,
    o_seed, rs_mask, rs_u, rs_seeds, fam, fp, horizon_s, t_k, t_pos, t_psi, t_vel,
):  # fmt: skip
    r_all = pos.shape[1]
    nf, nb = _scratch_sizes(r_all, obs_kind.shape[1], n)
    of, oi = observe_scratch_sizes(r_all, obs_kind.shape[1], n)
    step_idx, rs_idx = _split(rs_mask)
    ns = step_idx.shape[0]
    wsf, wsb = np.empty(nf), np.empty(nb, dtype=np.bool_)
    osf, osi = np.empty(of), np.empty(oi, dtype=np.int64)
    _transition_range(
        0, ns, step_idx, k, pos, psi, vel, hist_pos, hist_psi, u_prev, cs_prev, noise_seed, n, cfg, qfd, theta_d,
        traj_kind, traj_par, wps, nwp, obs_kind, obs_par, free_vnom, free_psinom, acts, scale, residual, kslots,
        weights, horizon, term_on, elapsed, o_k, o_pos, o_psi, o_vel, o_hpos, o_hpsi, o_u, o_qf, o_qp, o_phi,
        o_dphi, o_ref, o_opos, o_ovel, o_clear, o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs, u_cmd, obs,
        terms, rew, terminated, truncated, wsf, wsb, np.empty((ns, r_all, 2)), osf, osi,
    )  # fmt: skip
    if rs_idx.shape[0]:
        _restart_rows(
            rs_idx, rs_u, rs_seeds, fam, fp, horizon_s, t_k, t_pos, t_psi, t_vel, o_k, o_pos, o_psi, o_vel, o_hpos,
            o_hpsi, o_seed, n, cfg, qfd, theta_d, traj_kind, traj_par, wps, nwp, obs_kind, obs_par, free_vnom,
            free_psinom, o_u, o_qf, o_qp, o_phi, o_dphi, o_ref, o_opos, o_ovel, o_clear, o_coll, o_spos, o_spsi, o_sqf,
            o_sqp, o_sopos, o_sovel, o_cs, kslots, obs, elapsed, u_cmd, rew, terms, terminated, truncated, wsf, wsb,
            np.empty((rs_idx.shape[0], r_all, 2)), osf, osi,
        )  # fmt: skip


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
def _no_restarts(bsz: int, r_all: int) -> tuple:
    """The restart arguments of a step without restarts (made once per shape; the kernels only read them):
    an all-False mask, no draws, and a template of the right types."""
    return (np.zeros(bsz, dtype=np.bool_), np.empty((0, N_UNIFORMS)), np.empty(0, dtype=np.int64), False,
            np.empty(0), 0.0, np.zeros(1, dtype=np.int64), np.zeros((1, r_all, 2)), np.zeros((1, r_all)),
            np.zeros((1, r_all, 2)))  # fmt: skip


def _start_args(family_params: np.ndarray | None, horizon_s: float, template: State | None, batch: Batch) -> tuple:
    """How new episodes start, as the kernels take it: ``(fam, fp, horizon_s, t_k, t_pos, t_psi, t_vel)``, the
    family's parameters (``fam``), or the fixed start ``template`` of a scenario (``t_*``, one row each)."""
    if family_params is not None:
        return (True, family_params, float(horizon_s), *_no_restarts(batch.size, batch.n_robots)[6:])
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
        batch, kslots, weights (5,): the task's constants; horizon (B,) int; terminate_on_collision.
        elapsed: (B,) int steps of the episodes so far, incremented in place.
        out_state: the next state (may not alias ``state``); out_ev: its evaluation (may be ``ev``).
        inputs (B, R, 2) the commands applied; obs (B, obs_size) float32; terms (B, 5); rew (B,);
        terminated, truncated (B,) bool.
        restarts: environments that start a new episode instead (:class:`Restarts`), in the same parallel
            region: the same numbers as stepping them and then calling ``reset_envs`` on them.
    """
    if restarts is None:
        rs = _no_restarts(batch.size, batch.n_robots)
    else:
        rs = (restarts.mask, restarts.u, restarts.seeds,
              *_start_args(restarts.family_params, restarts.horizon_s, restarts.template, batch))  # fmt: skip
    args = (
        state.k, state.pos, state.psi, state.vel, state.hist_pos, state.hist_psi, ev.u_base, ev.cs, state.noise_seed,
        batch.n, batch.cfg, batch.qfd, batch.theta_d, batch.traj_kind, batch.traj_par, batch.wps, batch.nwp,
        batch.obs_kind, batch.obs_par, batch.free_vnom, batch.free_psinom, actions, scale, bool(residual),
        int(kslots), weights, horizon, bool(terminate_on_collision), elapsed, out_state.k, out_state.pos,
        out_state.psi, out_state.vel, out_state.hist_pos, out_state.hist_psi, out_ev.u_base, out_ev.qf_err,
        out_ev.qp_err, out_ev.phi, out_ev.dphidt, out_ev.ref, out_ev.obs_pos, out_ev.obs_vel, out_ev.clearance,
        out_ev.collision, out_ev.s_pos, out_ev.s_psi, out_ev.s_qf_err, out_ev.s_qp_err, out_ev.s_obs_pos,
        out_ev.s_obs_vel, out_ev.cs, inputs, obs, terms, rew, terminated, truncated, out_state.noise_seed, *rs,
    )  # fmt: skip
    out_state.noise_seed[:] = state.noise_seed
    if batch.size >= core.PARALLEL_MIN_BATCH:
        run_parallel(_transition_par, *args, n_chunks(batch.size))
    else:
        _transition_ser(*args)


# --------------------------------------------------------------------------------------------------------
# the first state of an episode
# --------------------------------------------------------------------------------------------------------
@njit(cache=True, _nrt=False, error_model="numpy")
def _restart_range(
    idx, seeds, k, pos, psi, vel, hist_pos, hist_psi, noise_seed, n, cfg, qfd, theta_d, traj_kind, traj_par, wps,
    nwp, obs_kind, obs_par, free_vnom, free_psinom, o_u, o_qf, o_qp, o_phi, o_dphi, o_ref, o_opos, o_ovel, o_clear,
    o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs, kslots, obs, elapsed, inputs, rew, terms,
    terminated, truncated, wsf, wsb, cs, osf, osi,
):  # fmt: skip
    rows = idx.shape[0]
    r_all = pos.shape[1]
    for q in range(rows):
        b = idx[q]
        noise_seed[b] = seeds[q]
        for j in range(hist_pos.shape[1]):  # at rest before t = 0 (the measurement delay's history)
            for i in range(r_all):
                hist_pos[b, j, i, 0] = pos[b, i, 0]
                hist_pos[b, j, i, 1] = pos[b, i, 1]
                hist_psi[b, j, i] = psi[b, i]
    _eval_range(
        0, rows, idx, k, pos, psi, vel, hist_pos, hist_psi, noise_seed, n, cfg, qfd, theta_d, traj_kind, traj_par,
        wps, nwp, obs_kind, obs_par, free_vnom, free_psinom, o_u, o_qf, o_qp, o_phi, o_dphi, o_ref, o_opos, o_ovel,
        o_clear, o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs, wsf, wsb, cs, False,
    )  # fmt: skip
    for q in range(rows):
        b = idx[q]
        observe_1(obs[b], n, kslots, o_spos[b], cs[q], vel[b], cfg[b], obs_kind[b], o_u[b], o_sqf[b], o_sqp[b],
                  o_phi[b], o_ref[b], o_sopos[b], o_sovel[b], osf, osi)  # fmt: skip
        elapsed[b] = 0
        for i in range(inputs.shape[1]):
            inputs[b, i, 0] = 0.0
            inputs[b, i, 1] = 0.0
        rew[b] = 0.0
        for j in range(terms.shape[1]):
            terms[b, j] = 0.0
        terminated[b] = False
        truncated[b] = False


@njit(cache=True)
def _restart(
    idx, u, seeds, fam, fp, horizon_s, t_k, t_pos, t_psi, t_vel, k, pos, psi, vel, hist_pos, hist_psi, noise_seed, n,
    cfg, qfd, theta_d, traj_kind, traj_par, wps, nwp, obs_kind, obs_par, free_vnom, free_psinom, o_u, o_qf, o_qp,
    o_phi, o_dphi, o_ref, o_opos, o_ovel, o_clear, o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel, o_cs,
    kslots, obs, elapsed, inputs, rew, terms, terminated, truncated,
):  # fmt: skip
    r_all = pos.shape[1]
    nf, nb = _scratch_sizes(r_all, obs_kind.shape[1], n)
    of, oi = observe_scratch_sizes(r_all, obs_kind.shape[1], n)
    _restart_rows(
        idx, u, seeds, fam, fp, horizon_s, t_k, t_pos, t_psi, t_vel, k, pos, psi, vel, hist_pos, hist_psi, noise_seed,
        n, cfg, qfd, theta_d, traj_kind, traj_par, wps, nwp, obs_kind, obs_par, free_vnom, free_psinom, o_u, o_qf,
        o_qp, o_phi, o_dphi, o_ref, o_opos, o_ovel, o_clear, o_coll, o_spos, o_spsi, o_sqf, o_sqp, o_sopos, o_sovel,
        o_cs, kslots, obs, elapsed, inputs, rew, terms, terminated, truncated, np.empty(nf),
        np.empty(nb, dtype=np.bool_), np.empty((idx.shape[0], r_all, 2)), np.empty(of), np.empty(oi, dtype=np.int64),
    )  # fmt: skip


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
    _restart(
        idx, u, seeds, *_start_args(family_params, horizon_s, template, batch), state.k, state.pos, state.psi,
        state.vel, state.hist_pos, state.hist_psi, state.noise_seed, batch.n, batch.cfg, batch.qfd, batch.theta_d,
        batch.traj_kind, batch.traj_par, batch.wps, batch.nwp, batch.obs_kind, batch.obs_par, batch.free_vnom,
        batch.free_psinom, ev.u_base, ev.qf_err, ev.qp_err, ev.phi, ev.dphidt, ev.ref, ev.obs_pos, ev.obs_vel,
        ev.clearance, ev.collision, ev.s_pos, ev.s_psi, ev.s_qf_err, ev.s_qp_err, ev.s_obs_pos, ev.s_obs_vel, ev.cs,
        int(kslots), obs, elapsed, inputs, rew, terms, terminated, truncated,
    )  # fmt: skip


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
