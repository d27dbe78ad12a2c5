"""The frame the observation's vectors are given in: the world's (default), or the reference's.

With ``observation_frame="reference"`` every planar vector of the observation (:mod:`.observation`'s layout)
is turned by ``-alpha``, ``alpha`` the heading of the reference velocity ``(dx_d, dy_d)``: the posture
errors ``x~_c, y~_c``, the reference velocity itself (which becomes ``(|v_d|, 0)``), each robot's position
relative to the centroid and its heading ``(cos psi_i, sin psi_i)``, and each obstacle slot's relative
position and velocity. Scalars (shape errors, ``theta~``, the robots' velocities and baseline commands, which
are in each robot's own frame, the potentials, the slot flags) are left as they are.

Why: the candidate residuals and the controller's commands are in the robots' frames, the obstacles in the
world's. A policy that maps one to the other from world-frame vectors has to learn the rotation in between
for every heading of the path; in the reference's frame a head-on obstacle is the same numbers on every
path. Distances are unchanged by the turn, so the decision gate and the residual gate
(:func:`~.observation.nearest_source_distance`) read the same values in either frame.
"""

from __future__ import annotations

import numpy as np

from .observation import FORMATION_OBSERVATION, OBS_CLIP

#: The values of ``observation_frame``.
OBSERVATION_FRAMES = ("world", "reference")


def vector_columns(n: int, k: int) -> np.ndarray:
    """(V, 2) the columns (x, y) of the planar vectors of an observation of ``n`` robots and ``k`` slots (the
    parts of :data:`~.observation.FORMATION_OBSERVATION` declared ``vector``)."""
    return np.array(FORMATION_OBSERVATION.vector_columns(n, k), dtype=np.int64).reshape(-1, 2)


def to_reference_frame(obs: np.ndarray, n: int, k: int, rows: np.ndarray | None = None) -> None:
    """Turn the vectors of ``obs`` (B, D) into the reference's frame, in place (rows ``rows`` only, if given).
    A reference at rest has no heading: its rows are left in the world's frame."""
    sel = slice(None) if rows is None else rows
    x = obs[sel]
    ref = FORMATION_OBSERVATION.unpack(x, n, k)["posture.reference_velocity"][:, 0]  # (B, 2)
    vx, vy = ref[:, 0].astype(np.float64), ref[:, 1].astype(np.float64)
    speed = np.hypot(vx, vy)
    moving = speed > 1e-9
    c = np.where(moving, vx / np.where(moving, speed, 1.0), 1.0)[:, None]
    s = np.where(moving, vy / np.where(moving, speed, 1.0), 0.0)[:, None]
    cols = vector_columns(n, k)
    ax, ay = x[:, cols[:, 0]].astype(np.float64), x[:, cols[:, 1]].astype(np.float64)
    # a turned vector of clipped parts can reach sqrt(2) times the clip: clipped again, as the space promises
    x[:, cols[:, 0]] = np.clip(c * ax + s * ay, -OBS_CLIP, OBS_CLIP)
    x[:, cols[:, 1]] = np.clip(-s * ax + c * ay, -OBS_CLIP, OBS_CLIP)
    obs[sel] = x
