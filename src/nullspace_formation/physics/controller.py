"""The null-space controller (paper eqs. 21-24): the analytical baseline, and the free robots' avoidance.

For the N formation robots (DESIGN §4)::

    U_c    = J_r^-1 ( J_f^+ (dq_fc + dq_obc) + (I - J_f^+ J_f) dX_pc )            (21)
    dq_fc  = dq_fd + K_f tanh(q~_f)                                                 (22)
    dq_obc = J_f J_phi^+ ( dphi_d + K_phi tanh(phi_d - phi) - dphi/dt ),  phi_d = dphi_d = 0   (23)
    dX_pc  = J_p^+ ( dq_pd + K_p tanh(q~_p) )                                      (24)

computed as ``dX = z + J_f^+ (dq_fc + J_f (J_phi^+ s - z))`` with ``z = dX_pc`` and
``s = K_phi tanh(-phi) - dphi/dt``: one damped solve for ``J_f^+``, one for ``J_p^+``, no explicit null-space
projector. The shape reference is constant, so ``dq_fd = 0``. ``USE_DPHIDT = 0`` drops the ``dphi/dt``
term (the paper's Fig. 12 ablation). ``PAIR_ON = 1`` (``[controller] inter_robot_avoidance``) adds the
formation's robot pairs to ``phi`` and ``J_phi`` (:func:`formation_pairs_1`; not in the paper, which has the
robots avoid external obstacles only).

Robots that are not in the formation (the paper's Experiment 2) move at a nominal velocity along a nominal
heading and run the same avoidance alone (N = 1, no shape projection)::

    dX_i = v_nom,i (cos psi_nom,i, sin psi_nom,i) + grad phi_i^T (K_phi tanh(-phi_i) - dphi_i/dt) / (|grad phi_i|^2 + lambda^2)

``phi_i`` is the potential of every obstacle and every other robot at robot i. **[choice]** The other
robots' velocities in ``dphi_i/dt`` are those they applied in the last step (what a sensor would see); the
formation sees the free robots' velocities of this step (they are computed first).
"""

from __future__ import annotations

import math
from collections import namedtuple

from numba import njit

from . import config as C
from .elementary import sincos, tanh
from .geometry import (
    damped_factor_1,
    damped_solve_apply_1,
    posture_1,
    posture_jacobian_1,
    shape_1,
    shape_jacobian_1,
    wrap_angle,
)
from .kinematics import jr_apply_cs, jr_inverse_apply_cs
from .potential import phi_pair, robot_potential_1


@njit(cache=True, inline="always")
def formation_errors_1(p, n, qfd, qpd, qf, qp, qf_err, qp_err):
    """``q~_f = q_fd - q_f`` (m,) and ``q~_p = q_pd - q_p`` (3,), angles wrapped; ``qf`` (>= m,) and
    ``qp`` (>= 3,) receive ``q_f`` and ``q_p``."""
    m = 2 * n - 3
    shape_1(p, n, qf)
    for r in range(m):
        e = qfd[r] - qf[r]
        qf_err[r] = wrap_angle(e) if r >= n - 1 else e
    posture_1(p, n, qp)
    qp_err[0] = qpd[0] - qp[0]
    qp_err[1] = qpd[1] - qp[1]
    qp_err[2] = wrap_angle(qpd[2] - qp[2])


#: The pair potential's region reaches at most this fraction of the pair's desired distance (see formation_pairs_1).
PAIR_REACH = 0.8


@njit(cache=True, inline="always")
def formation_pairs_1(p, n, qfd, cfg, g, phi_out):
    """Inter-robot avoidance of the formation (``[controller] inter_robot_avoidance``; not in the paper).

    Every formation pair ``i < j`` adds to the primary task's potential (eq. 17) the symmetric term
    ``phi_ij = max(0, r_v exp(-|p_i - p_j|^2 / w_ij) - r_o)`` (``phi_pair`` with ``eps = 0``, ``r_v``, ``r_o``
    of the robot potential): its gradient to ``J_phi`` at robot i (``+grad``) and at robot j (``-grad``), and
    nothing to ``dphi/dt``: both robots move by the ``J_phi dX`` the primary task acts on, so the pair has
    no partial time derivative (eq. 16 counts exogenous motion only). ``g`` (2N,) is ``J_phi`` so far; each
    robot's ``phi_out`` gets the pairs it belongs to. Returns ``sum_{i<j} phi_ij``.

    **[choice]** The width ``w_ij`` makes the region a disc of radius ``min(R, PAIR_REACH * d_ij)``, with
    ``d_ij`` the pair's distance in the desired shape ``qfd`` and ``R = sqrt(max(l_o, p_o) ln(r_v / r_o))``
    the reach of the robot potential without its tilt: a region reaching the desired spacing would fight
    the shape task (eq. 22) for ever. ``d_ij`` comes from the desired slots (``geometry.formation_slots_1``
    before its rotation: robot 1 at the origin, robot k at ``rho_k`` along ``-beta_k``) by the law of cosines.
    """
    r_v = cfg[C.ROBOT_RV]
    r_o = cfg[C.ROBOT_RO]
    if r_v <= r_o:  # the robot potential is nowhere positive
        return 0.0
    log_ratio = math.log(r_v / r_o)
    w_max = max(cfg[C.ROBOT_L], cfg[C.ROBOT_P])
    total = 0.0
    for i in range(n):
        ri = 0.0 if i == 0 else qfd[i - 1]
        ai = 0.0 if i < 2 else -qfd[n + i - 3]
        for j in range(i + 1, n):
            rj = qfd[j - 1]
            aj = 0.0 if j < 2 else -qfd[n + j - 3]
            d2 = max(0.0, ri * ri + rj * rj - 2.0 * ri * rj * math.cos(ai - aj))
            w = min(w_max, PAIR_REACH * PAIR_REACH * d2 / log_ratio)
            if w <= 0.0:  # two slots at one point: no reach can stay inside their spacing
                continue
            v, gx, gy = phi_pair(p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], r_v, w, w, r_o, 0.0)
            if v > 0.0:
                total += v
                phi_out[i] += v
                phi_out[j] += v
                g[2 * i] += gx
                g[2 * i + 1] += gy
                g[2 * j] -= gx
                g[2 * j + 1] -= gy
    return total


#: The formation's references: the shape ``qfd`` (m,), the posture ``qpd`` (3,) and its derivative ``dqpd`` (3,).
Reference = namedtuple("Reference", ("qfd", "qpd", "dqpd"))
#: One environment's obstacles as the controller sees them: ``pos``, ``vel`` (O, 2), the potential's source rows
#: ``par`` (O, 4) ``[r_v, l_o, p_o, r_o]`` and the slots in use ``on`` (O,) bool.
ObstacleView = namedtuple("ObstacleView", ("pos", "vel", "par", "on"))
#: The free robots' nominal speed ``vnom`` (M,) and heading ``psinom`` (M,).
FreeRobots = namedtuple("FreeRobots", ("vnom", "psinom"))
#: Scratch of :func:`control_1`: the sources ``src_pos``, ``src_vel`` (O + R, 2), ``src_par`` (O + R, 4),
#: ``src_on`` (O + R,); the Jacobians ``jf`` (m, 2N), ``jp`` (3, 2N); the solves' matrices ``a`` (m, m),
#: ``ap`` (3, 3); vectors ``vec`` (6, 2N).
ControllerScratch = namedtuple("ControllerScratch", ("src_pos", "src_vel", "src_par", "src_on", "jf", "jp", "a", "ap",
                                                     "vec"))  # fmt: skip
#: What :func:`control_1` writes: the commands ``u`` (R, 2) ``(u, omega)``, ``qf_err`` (m,) ``q~_f``, ``qp_err``
#: (3,) ``q~_p``, each robot's potential ``phi`` (R,) and its ``dphidt`` (R,).
ControllerOutputs = namedtuple("ControllerOutputs", ("u", "qf_err", "qp_err", "phi", "dphidt"))


@njit(cache=True, _nrt=False, error_model="numpy")  # compiled on its own: sim/core.py, "compiled kernels"
def control_1(p, cs, vel, n, cfg, reference, obstacles, free, ws, out):
    """Baseline commands of one environment.

    Args (shapes; R = N + M robots, the N formation robots first; O obstacle slots; m = 2N - 3):
        p (R, 2), cs (R, 2) ``(cos psi_i, sin psi_i)`` of the headings, vel (R, 2) the inputs applied in the
        last step, n = N, cfg (CFG_SIZE,);
        reference: :data:`Reference`, obstacles: :data:`ObstacleView`, free: :data:`FreeRobots`;
        ws: :data:`ControllerScratch`, overwritten.

    Outputs: ``out`` (:data:`ControllerOutputs`), written.
    """
    qfd, qpd, dqpd = reference.qfd, reference.qpd, reference.dqpd
    obs_pos, obs_vel, obs_par, obs_on = obstacles.pos, obstacles.vel, obstacles.par, obstacles.on
    free_vnom, free_psinom = free.vnom, free.psinom
    ws_src_pos, ws_src_vel, ws_src_par, ws_src_on = ws.src_pos, ws.src_vel, ws.src_par, ws.src_on
    ws_jf, ws_jp, ws_a, ws_ap, ws_vec = ws.jf, ws.jp, ws.a, ws.ap, ws.vec
    u_out, qf_err, qp_err, phi_out, dphi_out = out.u, out.qf_err, out.qp_err, out.phi, out.dphidt
    a = cfg[C.A]
    k_phi = cfg[C.K_PHI]
    eps = cfg[C.EPS]
    lam_j = cfg[C.LAM_J]
    lam_phi2 = cfg[C.LAM_PHI] * cfg[C.LAM_PHI]
    use_dt = cfg[C.USE_DPHIDT] > 0.5
    r_all = p.shape[0]
    n_obs = obs_pos.shape[0]
    m = 2 * n - 3
    nx = 2 * n

    # ---- sources: obstacles, then every robot (world velocity from the last applied inputs)
    for o in range(n_obs):
        ws_src_pos[o, 0] = obs_pos[o, 0]
        ws_src_pos[o, 1] = obs_pos[o, 1]
        ws_src_vel[o, 0] = obs_vel[o, 0]
        ws_src_vel[o, 1] = obs_vel[o, 1]
        for k in range(4):
            ws_src_par[o, k] = obs_par[o, k]
        ws_src_on[o] = obs_on[o]
    for i in range(r_all):
        s = n_obs + i
        ws_src_pos[s, 0] = p[i, 0]
        ws_src_pos[s, 1] = p[i, 1]
        vx, vy = jr_apply_cs(cs[i, 0], cs[i, 1], vel[i, 0], vel[i, 1], a)
        ws_src_vel[s, 0] = vx
        ws_src_vel[s, 1] = vy
        ws_src_par[s, 0] = cfg[C.ROBOT_RV]
        ws_src_par[s, 1] = cfg[C.ROBOT_L]
        ws_src_par[s, 2] = cfg[C.ROBOT_P]
        ws_src_par[s, 3] = cfg[C.ROBOT_RO]
        ws_src_on[s] = True

    # ---- free robots: nominal motion plus single-robot avoidance (N = 1, no projection)
    for i in range(n, r_all):
        j = i - n
        phi, gx, gy, dphi = robot_potential_1(
            p[i, 0], p[i, 1], ws_src_pos, ws_src_vel, ws_src_par, ws_src_on, eps, n_obs + i
        )
        phi_out[i] = phi
        dphi_out[i] = dphi
        s_nom, c_nom = sincos(free_psinom[j])
        vx = free_vnom[j] * c_nom
        vy = free_vnom[j] * s_nom
        if phi > 0.0:
            sgain = k_phi * tanh(-phi) - (dphi if use_dt else 0.0)
            den = gx * gx + gy * gy + lam_phi2
            vx += gx * sgain / den
            vy += gy * sgain / den
        u, w = jr_inverse_apply_cs(cs[i, 0], cs[i, 1], vx, vy, a)
        u_out[i, 0] = u
        u_out[i, 1] = w
    # the formation sees the free robots' velocities of this step, and not itself
    for i in range(r_all):
        s = n_obs + i
        if i < n:
            ws_src_on[s] = False
        else:
            vx, vy = jr_apply_cs(cs[i, 0], cs[i, 1], u_out[i, 0], u_out[i, 1], a)
            ws_src_vel[s, 0] = vx
            ws_src_vel[s, 1] = vy

    # ---- formation variables, errors and Jacobians (eqs. 5, 6, 9, 14)
    qf = ws_vec[0]
    qp = ws_vec[1]
    formation_errors_1(p, n, qfd, qpd, qf, qp, qf_err, qp_err)
    shape_jacobian_1(p, n, ws_jf)
    posture_jacobian_1(p, n, ws_jp)
    # both damped factorisations and the posture solve now: they do not depend on the potentials, so their
    # chains of square roots and divisions may overlap with the potentials below (for N = 3 and 4 they are
    # calls of their own, see geometry.damped_factor_1; the same operations, in the same order for each
    # result, as computing them where they are used)
    damped_factor_1(ws_jp, lam_j, ws_ap)
    damped_factor_1(ws_jf, lam_j, ws_a)

    # ---- z = dX_pc = J_p^+ (dq_pd + K_p tanh q~_p)   (eq. 24)
    rhs = ws_vec[4]
    k_p = cfg[C.K_P]
    for r in range(3):
        rhs[r] = dqpd[r] + k_p * tanh(qp_err[r])
    z = ws_vec[5]
    damped_solve_apply_1(ws_jp, ws_ap, rhs[:3], qp[:3], z)
    # (qp is no longer needed: qp[:3] served as the 3-vector scratch of the solve, qp[3 : 3 + m] keeps
    # K_f tanh(q~_f) of eq. 22 for below; dq_fd = 0: constant shape reference)
    k_f = cfg[C.K_F]
    tf = qp[3 : 3 + m]
    for r in range(m):
        tf[r] = k_f * tanh(qf_err[r])

    # ---- potential of the formation: phi = sum_i phi_i, J_phi (eq. 17), dphi/dt (eq. 16)
    g = ws_vec[2]
    phi_tot = 0.0
    dphi_tot = 0.0
    for i in range(n):
        phi, gx, gy, dphi = robot_potential_1(
            p[i, 0], p[i, 1], ws_src_pos, ws_src_vel, ws_src_par, ws_src_on, eps, -1
        )
        phi_out[i] = phi
        dphi_out[i] = dphi
        g[2 * i] = gx
        g[2 * i + 1] = gy
        phi_tot += phi
        dphi_tot += dphi
    if cfg[C.PAIR_ON] > 0.5:
        phi_tot += formation_pairs_1(p, n, qfd, cfg, g, phi_out)
    # xob = J_phi^+ s (eq. 19 / 23); exactly zero when phi = 0
    xob = ws_vec[3]
    if phi_tot > 0.0:
        sgain = k_phi * tanh(-phi_tot) - (dphi_tot if use_dt else 0.0)
        gg = 0.0
        for k in range(nx):
            gg += g[k] * g[k]
        f = sgain / (gg + lam_phi2)
        for k in range(nx):
            xob[k] = g[k] * f
    else:
        for k in range(nx):
            xob[k] = 0.0

    # ---- dX = z + J_f^+ (dq_fc + J_f (xob - z))   (eqs. 21-23)
    for k in range(nx):
        xob[k] -= z[k]
    for r in range(m):
        acc = tf[r]
        for k in range(nx):
            acc += ws_jf[r, k] * xob[k]
        rhs[r] = acc
    dx = ws_vec[2]  # g is no longer needed
    damped_solve_apply_1(ws_jf, ws_a, rhs[:m], qf[:m], dx)
    for i in range(n):
        u, w = jr_inverse_apply_cs(cs[i, 0], cs[i, 1], z[2 * i] + dx[2 * i], z[2 * i + 1] + dx[2 * i + 1], a)
        u_out[i, 0] = u
        u_out[i, 1] = w
