"""Randomised scenario families (``kind = "family"`` TOML files such as ``envs/random.toml``).

A family draws, for every episode, a reference trajectory from the core's kinds with randomised size,
frequency and speed, start poses scattered around the desired formation at the reference start, and a
number of static and moving obstacles placed near the reference path. Every draw of one environment comes
from a fixed-length vector of uniforms of that environment's own generator (:data:`N_UNIFORMS` per episode),
and the mapping from uniforms to the scenario is a compiled per-environment kernel, so a vector env's
sub-environment seeded ``s`` samples exactly what a single env seeded ``s`` samples.

.. code-block:: toml

    kind = "family"
    name = "random"
    horizon_s = 50.0
    dt = 0.1
    n_robots = 3
    [start]       # scatter_m, heading_spread_deg
    [reference]   # kinds, speed, amplitude, wavelength, radius, lemniscate_size, segment, turn_deg, theta_deg
    [obstacles]   # count, moving_probability, speed, lateral_offset_m, encounter_time_s, min_start_distance_m
    [controller] [robot] [potential] [collision] [sensing]   # as in scenario files
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import cached_property
from pathlib import Path

import numpy as np
from numba import njit

from ..physics import trajectory as T
from ..physics.geometry import formation_slots_1, wrap_angle
from ..physics.potential import DEFAULT_SOURCE
from ..physics.trajectory import OBS_LINEAR, OBS_OFF, OBS_STATIC, TRAJ_KINDS, reference_1
from ..sim.core import Batch, BatchArrays, State, StateArrays
from .batching import batch_from_scenarios
from .scenario import (
    OPTION_SECTIONS,
    Collision,
    Controller,
    Formation,
    Potential,
    Robot,
    Scenario,
    ScenarioError,
    Sensing,
    _check_positive,
    _Ctx,
    check_timing,
    default_shape,
    in_range,
    read_toml,
    scenario_from_dict,
)

#: Uniform draws per episode and environment (fixed, whatever is drawn).
N_UNIFORMS = 96
#: Waypoints of a ``waypoints`` reference drawn by a family.
FAMILY_WAYPOINTS = 5
#: The largest N of a family (docs/env.md: 3 to 6).
MAX_ROBOTS = 6
MAX_FAMILY_OBSTACLES = 8
# the potential of a drawn obstacle: the defaults
_SRC_RV, _SRC_L, _SRC_P, _SRC_RO = DEFAULT_SOURCE


@dataclass(frozen=True)
class StartRanges:
    scatter_m: float = 0.3
    heading_spread_deg: float = 60.0


@dataclass(frozen=True)
class ReferenceRanges:
    kinds: tuple[str, ...] = ("sinusoid", "line", "circle", "lemniscate", "waypoints")
    speed: tuple[float, float] = (0.2, 0.4)
    amplitude: tuple[float, float] = (0.5, 1.5)
    wavelength: tuple[float, float] = (6.0, 16.0)
    radius: tuple[float, float] = (4.0, 8.0)
    lemniscate_size: tuple[float, float] = (4.0, 8.0)
    segment: tuple[float, float] = (3.0, 6.0)
    turn_deg: tuple[float, float] = (-60.0, 60.0)
    theta_deg: tuple[float, float] = (-30.0, 30.0)


@dataclass(frozen=True)
class ObstacleRanges:
    count: tuple[float, float] = (0, 4)
    moving_probability: float = 0.5
    speed: tuple[float, float] = (0.1, 0.6)
    lateral_offset_m: tuple[float, float] = (-1.0, 1.0)
    encounter_time_s: tuple[float, float] = (12.0, 45.0)
    min_start_distance_m: float = 2.5


@dataclass(frozen=True)
class Family:
    """A randomised family of scenarios; see the module docstring for the file format."""

    name: str = "random"
    description: str = ""
    horizon_s: float = 50.0
    dt: float = 0.1
    n_robots: int = 3
    start: StartRanges = field(default_factory=StartRanges)
    reference: ReferenceRanges = field(default_factory=ReferenceRanges)
    obstacles: ObstacleRanges = field(default_factory=ObstacleRanges)
    controller: Controller = field(default_factory=Controller)
    robot: Robot = field(default_factory=Robot)
    potential: Potential = field(default_factory=Potential)
    collision: Collision = field(default_factory=Collision)
    sensing: Sensing = field(default_factory=Sensing)
    source: str = "<memory>"

    @property
    def n_obstacle_slots(self) -> int:
        return int(self.obstacles.count[1])

    @property
    def horizon_steps(self) -> int:
        return int(round(self.horizon_s / self.dt))

    def with_robots(self, n: int) -> Family:
        from dataclasses import replace

        if not 3 <= n <= MAX_ROBOTS:
            raise ValueError(f"n_robots must be in [3, {MAX_ROBOTS}], got {n}")
        return replace(self, n_robots=n)

    def base_scenario(self) -> Scenario:
        """A scenario with this family's options (the per-episode draws are filled in by :func:`sample`)."""
        n = self.n_robots
        rho, beta = default_shape(n)
        slots = np.zeros((n, 2))
        return Scenario(
            formation=Formation(tuple(map(tuple, slots)), (0.0,) * n, rho, beta, 0.0),
            name=self.name, description=self.description, horizon_s=self.horizon_s, dt=self.dt,
            controller=self.controller, robot=self.robot, potential=self.potential, collision=self.collision,
            sensing=self.sensing, source=self.source,
        )  # fmt: skip

    @cached_property
    def _params(self) -> np.ndarray:
        return self._make_params()

    def params(self) -> np.ndarray:
        """The ranges as the flat float array the sampling kernel reads (computed once; do not modify)."""
        return self._params

    def _make_params(self) -> np.ndarray:
        r, o, s = self.reference, self.obstacles, self.start
        p = np.zeros(P_SIZE)
        for k in r.kinds:
            p[P_KINDS + TRAJ_KINDS[k]] = 1.0
        for at, pair in ((P_SPEED, r.speed), (P_AMP, r.amplitude), (P_WAVE, r.wavelength), (P_RAD, r.radius),
                         (P_LEM, r.lemniscate_size), (P_SEG, r.segment), (P_TURN, np.radians(r.turn_deg)),
                         (P_THETA, np.radians(r.theta_deg)), (P_COUNT, o.count), (P_OSPEED, o.speed),
                         (P_LAT, o.lateral_offset_m), (P_TENC, o.encounter_time_s)):  # fmt: skip
            p[at : at + 2] = pair
        p[P_MOVP] = o.moving_probability
        p[P_MINSTART] = o.min_start_distance_m
        p[P_SCATTER] = s.scatter_m
        p[P_HSPREAD] = math.radians(s.heading_spread_deg)
        return p

    def empty_batch(self, num_envs: int) -> tuple[Batch, State]:
        """A batch of ``num_envs`` environments with this family's options and unfilled episodes."""
        base = self.base_scenario()
        return batch_from_scenarios([base] * num_envs, n_obstacles=self.n_obstacle_slots,
                                    n_waypoints=FAMILY_WAYPOINTS)  # fmt: skip


# The layout of Family.params(): a flag per trajectory kind (P_KINDS + kind code), the [low, high] ranges
# (two slots each) and single values
P_KINDS = 0
P_SPEED, P_AMP, P_WAVE, P_RAD, P_LEM, P_SEG, P_TURN, P_THETA = 5, 7, 9, 11, 13, 15, 17, 19
P_COUNT, P_MOVP, P_OSPEED, P_LAT, P_TENC, P_MINSTART, P_SCATTER, P_HSPREAD = 21, 23, 24, 26, 28, 30, 31, 32
P_SIZE = 33

# The layout of an episode's uniform draws (N_UNIFORMS per episode; each slot is one uniform in [0, 1)):
U_TRAJ_KIND, U_SPEED, U_PHASE = 0, 1, 2  # the trajectory kind among the allowed ones, its speed, phase/heading
U_SIZE_A, U_SIZE_B = 3, 4  # amplitude, radius or lemniscate size; wavelength or the circle's sense
U_WAYPOINTS = 3  # waypoints: the turn at waypoint j (j >= 2) at U_WAYPOINTS + j, the segment to waypoint j
#                  (j >= 1) at U_WAYPOINTS + W + j, W waypoint slots (FAMILY_WAYPOINTS)
U_THETA = 15  # the posture angle theta_d
U_START = 16  # per formation robot i, from U_START + 3 i: scatter radius, scatter angle, heading
U_START_PER_ROBOT = 3
U_OBSTACLE_COUNT = 40
U_OBSTACLE0 = 41  # per obstacle slot o, from U_OBSTACLE0 + U_PER_OBSTACLE o: the slots below
U_PER_OBSTACLE = 6
U_OB_TIME, U_OB_LATERAL, U_OB_MOVING, U_OB_SPEED, U_OB_ANGLE = 0, 1, 2, 3, 4  # encounter time, offset, ...


@njit(cache=True)  # compiled once, not inlined by numba at each of _sample_kernel's dozen calls (compile time)
def _lerp(rng2, u):
    return rng2[0] + (rng2[1] - rng2[0]) * u


@njit(cache=True)
def _sample_kernel(idx, u, fp, horizon_s, bt, st):
    """Fill environments ``idx`` of the batch ``bt`` and the state ``st`` (the kernels' named tuples,
    :data:`~nullspace_formation.sim.core.BatchArrays` and ``StateArrays``) from their uniforms ``u``
    (len(idx), N_UNIFORMS) and the family's parameters ``fp`` (``Family.params()``)."""
    n, qfd, theta_d, traj_kind, traj_par, wps, nwp = bt.n, bt.qfd, bt.theta_d, bt.traj_kind, bt.traj_par, bt.wps, bt.nwp
    obs_kind, obs_par, k, pos, psi, vel = bt.obs_kind, bt.obs_par, st.k, st.pos, st.psi, st.vel
    slots = np.empty((n, 2))
    n_obs = obs_kind.shape[1]
    for row in range(idx.shape[0]):
        b = idx[row]
        uu = u[row]
        # ---- reference kind among the allowed ones
        n_allowed = 0
        for j in range(5):
            if fp[P_KINDS + j] > 0.5:
                n_allowed += 1
        pick = min(int(uu[U_TRAJ_KIND] * n_allowed), n_allowed - 1)
        kind = 0
        for j in range(5):
            if fp[P_KINDS + j] > 0.5:
                if pick == 0:
                    kind = j
                    break
                pick -= 1
        speed = _lerp(fp[P_SPEED : P_SPEED + 2], uu[U_SPEED])
        phase = 2.0 * math.pi * uu[U_PHASE]
        traj_kind[b] = kind
        traj_par[b, :] = 0.0
        nwp[b] = 0
        wps[b, :, :] = 0.0
        if kind == 0:  # sinusoid along +x, reference start at the origin's x
            amp = _lerp(fp[P_AMP : P_AMP + 2], uu[U_SIZE_A])
            om = 2.0 * math.pi / _lerp(fp[P_WAVE : P_WAVE + 2], uu[U_SIZE_B])
            traj_par[b, T.SIN_X0] = 0.0
            traj_par[b, T.SIN_Y0] = 0.0
            traj_par[b, T.SIN_SPEED] = speed
            traj_par[b, T.SIN_AMPLITUDE] = amp
            traj_par[b, T.SIN_OMEGA] = om
            traj_par[b, T.SIN_PHASE] = phase
        elif kind == 1:  # line in a random direction
            traj_par[b, T.LINE_VX] = speed * math.cos(phase)
            traj_par[b, T.LINE_VY] = speed * math.sin(phase)
        elif kind == 2:  # circle through the origin, either sense
            rad = _lerp(fp[P_RAD : P_RAD + 2], uu[U_SIZE_A])
            om = speed / rad * (1.0 if uu[U_SIZE_B] < 0.5 else -1.0)
            traj_par[b, T.CIRCLE_CX] = -rad * math.cos(phase)
            traj_par[b, T.CIRCLE_CY] = -rad * math.sin(phase)
            traj_par[b, T.CIRCLE_RADIUS] = rad
            traj_par[b, T.CIRCLE_OMEGA] = om
            traj_par[b, T.CIRCLE_PHASE] = phase
        elif kind == 3:  # Gerono lemniscate through the origin, peak speed = speed
            amp = _lerp(fp[P_LEM : P_LEM + 2], uu[U_SIZE_A])
            om = speed / (amp * math.sqrt(2.0))
            traj_par[b, T.LEM_CX] = -amp * math.sin(phase)
            traj_par[b, T.LEM_CY] = -0.5 * amp * math.sin(2.0 * phase)
            traj_par[b, T.LEM_AMPLITUDE] = amp
            traj_par[b, T.LEM_OMEGA] = om
            traj_par[b, T.LEM_PHASE] = phase
        else:  # waypoints: a random walk from the origin
            traj_par[b, T.WP_SPEED] = speed
            traj_par[b, T.WP_LOOP] = 0.0
            nw = wps.shape[1]
            h = phase
            wps[b, 0, 0] = 0.0
            wps[b, 0, 1] = 0.0
            for j in range(1, nw):
                if j > 1:
                    h += _lerp(fp[P_TURN : P_TURN + 2], uu[U_WAYPOINTS + j])
                seg = _lerp(fp[P_SEG : P_SEG + 2], uu[U_WAYPOINTS + nw + j])
                wps[b, j, 0] = wps[b, j - 1, 0] + seg * math.cos(h)
                wps[b, j, 1] = wps[b, j - 1, 1] + seg * math.sin(h)
            nwp[b] = nw
        th = _lerp(fp[P_THETA : P_THETA + 2], uu[U_THETA])
        theta_d[b] = th
        # ---- start: the desired formation at the reference start, scattered
        x0, y0, dx0, dy0 = reference_1(traj_kind[b], traj_par[b], wps[b], nwp[b], 0.0)
        formation_slots_1(qfd[b], n, x0, y0, th, slots)
        dmin = math.inf
        for i in range(n):
            for j in range(i + 1, n):
                dmin = min(dmin, math.hypot(slots[i, 0] - slots[j, 0], slots[i, 1] - slots[j, 1]))
        scatter = min(fp[P_SCATTER], max(0.0, 0.5 * (dmin - 0.45)))
        head = math.atan2(dy0, dx0) if dx0 * dx0 + dy0 * dy0 > 0.0 else 0.0
        for i in range(n):
            ui = U_START + U_START_PER_ROBOT * i
            r = scatter * math.sqrt(uu[ui])
            a = 2.0 * math.pi * uu[ui + 1]
            pos[b, i, 0] = slots[i, 0] + r * math.cos(a)
            pos[b, i, 1] = slots[i, 1] + r * math.sin(a)
            psi[b, i] = wrap_angle(head + fp[P_HSPREAD] * (2.0 * uu[ui + 2] - 1.0))
            vel[b, i, 0] = 0.0
            vel[b, i, 1] = 0.0
        k[b] = 0
        # ---- obstacles near the path
        lo = fp[P_COUNT]
        hi = fp[P_COUNT + 1]
        count = int(lo + math.floor((hi - lo + 1.0) * uu[U_OBSTACLE_COUNT]))
        count = min(count, int(hi), n_obs)
        for o in range(n_obs):
            base = U_OBSTACLE0 + U_PER_OBSTACLE * o
            obs_kind[b, o] = OBS_OFF
            obs_par[b, o, :] = 0.0
            obs_par[b, o, T.OBS_RV] = _SRC_RV
            obs_par[b, o, T.OBS_LO] = _SRC_L
            obs_par[b, o, T.OBS_PO] = _SRC_P
            obs_par[b, o, T.OBS_RO] = _SRC_RO
            if o >= count:
                continue
            tau = min(_lerp(fp[P_TENC : P_TENC + 2], uu[base + U_OB_TIME]), horizon_s)
            rx, ry, rdx, rdy = reference_1(traj_kind[b], traj_par[b], wps[b], nwp[b], tau)
            nv = math.hypot(rdx, rdy)
            if nv > 0.0:
                nx_ = -rdy / nv
                ny_ = rdx / nv
            else:
                nx_ = 0.0
                ny_ = 1.0
            lat = _lerp(fp[P_LAT : P_LAT + 2], uu[base + U_OB_LATERAL])
            mx = rx + lat * nx_
            my = ry + lat * ny_
            if uu[base + U_OB_MOVING] < fp[P_MOVP]:
                sp = _lerp(fp[P_OSPEED : P_OSPEED + 2], uu[base + U_OB_SPEED])
                ang = 2.0 * math.pi * uu[base + U_OB_ANGLE]
                vx = sp * math.cos(ang)
                vy = sp * math.sin(ang)
                sx = mx - vx * tau
                sy = my - vy * tau
                kind_o = OBS_LINEAR
            else:
                vx = 0.0
                vy = 0.0
                sx = mx
                sy = my
                kind_o = OBS_STATIC
            if math.hypot(sx - x0, sy - y0) < fp[P_MINSTART]:
                continue  # would start on the formation: this slot stays empty
            obs_kind[b, o] = kind_o
            obs_par[b, o, T.OBS_X0] = sx
            obs_par[b, o, T.OBS_Y0] = sy
            obs_par[b, o, T.OBS_X1] = vx  # a linear obstacle's velocity
            obs_par[b, o, T.OBS_Y1] = vy


def sample(family: Family, batch: Batch, state: State, idx: np.ndarray, uniforms: np.ndarray) -> None:
    """Draw new episodes for environments ``idx`` of ``batch``/``state`` in place from ``uniforms``
    (len(idx), N_UNIFORMS) in [0, 1)."""
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    uniforms = np.ascontiguousarray(uniforms, dtype=np.float64)
    if uniforms.shape != (idx.shape[0], N_UNIFORMS):
        raise ValueError(f"uniforms must have shape ({idx.shape[0]}, {N_UNIFORMS}), got {uniforms.shape}")
    _sample(idx, uniforms, family.params(), float(family.horizon_s), batch.arrays(), state.arrays())


@njit(cache=True)
def _sample(idx, u, fp, horizon_s, bt, st):
    _sample_kernel(idx, u, fp, horizon_s, BatchArrays(*bt), StateArrays(*st))


# --------------------------------------------------------------------------------------------------------
# TOML
# --------------------------------------------------------------------------------------------------------
def family_from_dict(data: dict, source: str = "<memory>") -> Family:
    """Validate a parsed family TOML document."""
    ctx = _Ctx(source)
    top = {"kind", "name", "description", "horizon_s", "dt", "n_robots", "start", "reference", "obstacles",
           "controller", "robot", "potential", "collision", "sensing"}  # fmt: skip
    ctx.table(data, "", top)
    if data.get("kind") != "family":
        raise ctx.fail("kind", f"expected 'family', got {data.get('kind')!r}")
    n = ctx.number(data.get("n_robots", 3), "n_robots")
    if n != int(n) or not 3 <= n <= MAX_ROBOTS:
        raise ctx.fail("n_robots", f"must be an integer in [3, {MAX_ROBOTS}], got {data.get('n_robots')!r}")

    def ranges(cls, name):
        tab = ctx.table(data.get(name, {}), name, {f.name for f in fields(cls)})
        kw = {}
        for f in fields(cls):
            if f.name not in tab:
                continue
            w = f"{name}.{f.name}"
            if f.name == "kinds":
                v = tab[f.name]
                if not isinstance(v, list) or not v:
                    raise ctx.fail(w, f"expected a non-empty list of {sorted(TRAJ_KINDS)}, got {v!r}")
                kw[f.name] = tuple(ctx.string(x, f"{w}[{i}]", tuple(TRAJ_KINDS)) for i, x in enumerate(v))
            elif isinstance(f.default, tuple):
                lo, hi = ctx.numbers(tab[f.name], w, length=2)
                if lo > hi:
                    raise ctx.fail(w, f"expected [low, high] with low <= high, got {[lo, hi]}")
                kw[f.name] = (lo, hi)
            else:
                kw[f.name] = ctx.number(tab[f.name], w, nonneg=True)
        return cls(**kw)

    start = ranges(StartRanges, "start")
    reference = ranges(ReferenceRanges, "reference")
    obstacles = ranges(ObstacleRanges, "obstacles")
    c0, c1 = obstacles.count
    if c0 < 0 or c0 != int(c0) or c1 != int(c1) or c1 > MAX_FAMILY_OBSTACLES:
        raise ctx.fail("obstacles.count", f"expected integers 0 <= low <= high <= {MAX_FAMILY_OBSTACLES}")
    if not 0.0 <= obstacles.moving_probability <= 1.0:
        raise ctx.fail("obstacles.moving_probability", "must be in [0, 1]")
    if reference.speed[0] <= 0 or reference.radius[0] <= 0 or reference.wavelength[0] <= 0 \
            or reference.lemniscate_size[0] <= 0:  # fmt: skip
        raise ctx.fail("reference", "speed, radius, wavelength and lemniscate_size must be > 0")
    for key, rkey in _RANGE_KEYS.items():
        sec, name = key.split(".")
        v = getattr({"reference": reference, "obstacles": obstacles, "start": start}[sec], name)
        for i, x in enumerate(v if isinstance(v, tuple) else (v,)):
            in_range(ctx, abs(x) if rkey in ("angle_deg",) else x, rkey, f"{key}[{i}]" if isinstance(v, tuple) else key)
    sections = {}
    for name, cls in OPTION_SECTIONS:
        obj = ctx.simple(cls, data.get(name, {}), name)
        _check_positive(ctx, obj, name)
        sections[name] = obj
    horizon, dt = check_timing(ctx, data)
    # the kernel drops an obstacle that would start within min_start_distance_m of the reference start; the
    # robots start within (formation radius + scatter) of it, so this keeps every obstacle clear at t = 0
    need = formation_radius(MAX_ROBOTS) + start.scatter_m + sections["collision"].obstacle_distance
    if obstacles.min_start_distance_m < need:
        raise ctx.fail("obstacles.min_start_distance_m",
                       f"must be >= {need:.3g} m (the largest formation's radius {formation_radius(MAX_ROBOTS):.3g} "
                       f"+ start.scatter_m + collision.obstacle_distance), else an obstacle can start on a robot; "
                       f"got {obstacles.min_start_distance_m!r}")  # fmt: skip
    return Family(
        name=ctx.string(data.get("name", Path(source).stem), "name"),
        description=ctx.string(data.get("description", ""), "description"),
        horizon_s=horizon, dt=dt, n_robots=int(n), start=start,
        reference=reference, obstacles=obstacles, source=source, **sections,
    )  # fmt: skip


#: family range fields -> their key in scenario.RANGES (angles are checked by magnitude)
_RANGE_KEYS = {"reference.speed": "speed", "reference.amplitude": "amplitude", "reference.wavelength": "length",
               "reference.radius": "length", "reference.lemniscate_size": "length", "reference.segment": "length",
               "reference.turn_deg": "angle_deg", "reference.theta_deg": "angle_deg", "obstacles.speed": "speed",
               "obstacles.lateral_offset_m": "coordinate", "obstacles.encounter_time_s": "time",
               "obstacles.min_start_distance_m": "length", "start.scatter_m": "scatter",
               "start.heading_spread_deg": "heading_spread"}  # fmt: skip


def formation_radius(n: int) -> float:
    """The largest distance from the centroid to a slot of the default N-robot formation (m)."""
    rho, beta = default_shape(n)
    pts = [(0.0, 0.0), (rho[0], 0.0)] + [(r * math.cos(-math.radians(b)), r * math.sin(-math.radians(b)))
                                         for r, b in zip(rho[1:], beta, strict=True)]  # fmt: skip
    cx = sum(p[0] for p in pts) / n
    cy = sum(p[1] for p in pts) / n
    return max(math.hypot(p[0] - cx, p[1] - cy) for p in pts)


def load_any(name_or_path) -> Scenario | Family:
    """Load a scenario or a family by name (under ``envs/``) or path; families have ``kind = "family"``."""
    if isinstance(name_or_path, (Scenario, Family)):
        return name_or_path
    data, p = read_toml(name_or_path)
    if data.get("kind") == "family":
        return family_from_dict(data, source=str(p))
    if "kind" in data:
        raise ScenarioError(f"{p}: kind: expected 'family' or no kind (a scenario), got {data['kind']!r}")
    return scenario_from_dict(data, source=str(p))
