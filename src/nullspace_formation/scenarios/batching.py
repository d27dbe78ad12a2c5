"""Conversion of scenarios to the batched simulator: a :class:`~.core.Batch` and its start
:class:`~.core.State` (one configuration row, obstacle rows, references and start poses per scenario)."""

from __future__ import annotations

import math

import numpy as np

from ..physics import config as C
from ..physics import trajectory as T
from ..physics.geometry import wrap_angles
from ..physics.trajectory import OBS_KINDS, OBS_PARAMS, TRAJ_INDEX, TRAJ_KINDS, TRAJ_PARAMS
from ..sim.core import Batch, State
from .scenario import Obstacle, Scenario, ScenarioError


def _cfg_row(s: Scenario) -> np.ndarray:
    pot = s.potential
    if s.controller.inter_robot_avoidance and not pot.r_v > pot.r_o > 0.0:
        raise ScenarioError(f"{s.source}: controller.inter_robot_avoidance needs potential.r_v > potential.r_o > 0 "
                            f"(a bounded region for the robot pairs), got r_v = {pot.r_v}, r_o = {pot.r_o}")  # fmt: skip
    row = np.zeros(C.CFG_SIZE)
    row[C.A] = s.robot.a
    row[C.DT] = s.dt
    row[C.K_F] = s.controller.k_f
    row[C.K_P] = s.controller.k_p
    row[C.K_PHI] = s.controller.k_phi
    row[C.EPS] = s.potential.eps
    row[C.LAM_J] = s.controller.lambda_j
    row[C.LAM_PHI] = s.controller.lambda_phi
    row[C.USE_DPHIDT] = 1.0 if s.controller.use_dphidt else 0.0
    row[C.PAIR_ON] = 1.0 if s.controller.inter_robot_avoidance else 0.0
    row[C.OBS_TRACK] = s.controller.obstacle_track
    row[C.ROBOT_RV] = s.potential.r_v
    row[C.ROBOT_L] = s.potential.l_o
    row[C.ROBOT_P] = s.potential.p_o
    row[C.ROBOT_RO] = s.potential.r_o
    row[C.LIMITS_ON] = 1.0 if s.robot.limits else 0.0
    row[C.U_MAX] = s.robot.u_max
    row[C.W_MAX] = s.robot.w_max
    row[C.DYN_ON] = 1.0 if s.robot.dynamics else 0.0
    row[C.DYN_SUBSTEPS] = s.robot.substeps
    row[C.TH1 : C.TH1 + 6] = s.robot.theta
    row[C.COLL_OBS] = s.collision.obstacle_distance
    row[C.COLL_ROB] = s.collision.robot_distance
    row[C.SENSING_ON] = 1.0 if s.sensing.on else 0.0
    row[C.NOISE_POS] = s.sensing.position_std
    row[C.NOISE_PSI] = s.sensing.heading_std
    row[C.NOISE_OBS] = s.sensing.obstacle_position_std
    row[C.DELAY] = s.sensing.delay_steps
    return row


def _obstacle_row(o: Obstacle) -> tuple[int, np.ndarray]:
    row = np.zeros(OBS_PARAMS)
    row[T.OBS_X0], row[T.OBS_Y0] = o.position
    if o.motion == "linear":
        row[T.OBS_X1], row[T.OBS_Y1] = o.velocity
    elif o.motion == "patrol":
        row[T.OBS_X1], row[T.OBS_Y1] = o.patrol_to
        row[T.OBS_SPEED] = o.speed
    row[T.OBS_RV], row[T.OBS_LO], row[T.OBS_PO], row[T.OBS_RO] = o.r_v, o.l_o, o.p_o, o.r_o
    return OBS_KINDS[o.motion], row


def batch_from_scenarios(
    scenarios: list[Scenario], n_obstacles: int | None = None, n_waypoints: int | None = None
) -> tuple[Batch, State]:
    """Stack B scenarios into a core :class:`Batch` and their start :class:`State`.

    All scenarios need the same N and the same number of free robots; obstacle lists are padded to
    ``n_obstacles`` slots (default: the largest list).
    """
    if not scenarios:
        raise ValueError("to_batch needs at least one scenario")
    n = scenarios[0].n
    mfree = len(scenarios[0].free_robots)
    for s in scenarios:
        if s.n != n or len(s.free_robots) != mfree:
            raise ValueError(
                f"{s.source}: a batch needs one N and one number of free robots; got N={s.n}, "
                f"M={len(s.free_robots)} beside N={n}, M={mfree}"
            )
    o_max = max(len(s.obstacles) for s in scenarios) if n_obstacles is None else n_obstacles
    bsz = len(scenarios)
    r = n + mfree
    wmax = max(2, max(len(s.trajectory.points) for s in scenarios))
    if n_waypoints is not None:
        if n_waypoints < wmax:
            raise ValueError(f"{wmax} waypoints do not fit {n_waypoints} slots")
        wmax = n_waypoints
    cfg = np.stack([_cfg_row(s) for s in scenarios])
    qfd = np.array([s.formation.rho + tuple(math.radians(b) for b in s.formation.beta_deg) for s in scenarios])
    theta_d = np.array([math.radians(s.formation.theta_deg) for s in scenarios])
    traj_kind = np.array([TRAJ_KINDS[s.trajectory.kind] for s in scenarios], dtype=np.int64)
    traj_par = np.zeros((bsz, TRAJ_PARAMS))
    wps = np.zeros((bsz, wmax, 2))
    nwp = np.zeros(bsz, dtype=np.int64)
    obs_kind = np.zeros((bsz, o_max), dtype=np.int64)
    obs_par = np.zeros((bsz, o_max, OBS_PARAMS))
    free_vnom = np.zeros((bsz, mfree))
    free_psinom = np.zeros((bsz, mfree))
    pos = np.zeros((bsz, r, 2))
    psi = np.zeros((bsz, r))
    for b, s in enumerate(scenarios):
        tr = s.trajectory
        for name, j in TRAJ_INDEX[tr.kind].items():
            traj_par[b, j] = tr.value(name)
        if tr.points:
            wps[b, : len(tr.points)] = tr.points
            nwp[b] = len(tr.points)
        if len(s.obstacles) > o_max:
            raise ValueError(f"{s.source}: {len(s.obstacles)} obstacles do not fit {o_max} slots")
        for o, ob in enumerate(s.obstacles):
            obs_kind[b, o], obs_par[b, o] = _obstacle_row(ob)
        pos[b, :n] = s.formation.positions
        psi[b, :n] = np.radians(s.formation.headings_deg)
        for j, fr in enumerate(s.free_robots):
            pos[b, n + j] = fr.position
            psi[b, n + j] = math.radians(fr.heading_deg)
            free_vnom[b, j] = fr.speed
            hd = fr.heading_deg if fr.nominal_heading_deg is None else fr.nominal_heading_deg
            free_psinom[b, j] = math.radians(hd)
    psi = wrap_angles(psi)
    batch = Batch(
        n=n, cfg=cfg, qfd=qfd, theta_d=theta_d, traj_kind=traj_kind, traj_par=traj_par, wps=wps, nwp=nwp,
        obs_kind=obs_kind, obs_par=obs_par, free_vnom=free_vnom, free_psinom=free_psinom,
        horizon=np.array([s.horizon_steps for s in scenarios], dtype=np.int64),
    )  # fmt: skip
    depth = max(s.sensing.delay_steps for s in scenarios)
    state = State(np.zeros(bsz, dtype=np.int64), pos, psi, np.zeros((bsz, r, 2)), np.zeros((bsz, depth, r, 2)),
                  np.zeros((bsz, depth, r)), np.array([s.sensing.seed for s in scenarios], dtype=np.int64))  # fmt: skip
    state.restart_history()
    return batch, state
