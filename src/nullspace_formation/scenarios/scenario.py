"""Scenarios as data: dataclasses, TOML loading with validation (the accepted ranges: :data:`RANGES`, documented
in docs/env.md, "Scenario files: accepted values"), and their conversion to a core batch.

A scenario file (``envs/*.toml``) has top-level ``name``, ``description``, ``horizon_s``, ``dt`` and the
tables below; every field has a default except the formation's start. Unknown fields and bad values raise
:class:`ScenarioError` naming the file and the field (``envs/x.toml: trajectory.amplitud: unknown field``).

.. code-block:: toml

    name = "paper_exp1"
    horizon_s = 50.0
    dt = 0.1
    [formation]            # N >= 3 robots; robot 1 (index 0) is the apex
    positions = [[-1.5, 1.0], [-1.0, 1.0], [-1.0, -1.5]]
    headings_deg = [-30.0, -30.0, 0.0]
    rho = [1.2, 1.2]       # rho_2 .. rho_N (m)
    beta_deg = [60.0]      # beta_3 .. beta_N (deg, signed)
    theta_deg = 0.0        # posture angle reference
    [trajectory]           # kind = sinusoid | line | circle | lemniscate | waypoints (see trajectory.py)
    kind = "sinusoid"
    x0 = -1.0
    speed = 0.3
    [[obstacles]]          # motion = static | linear (velocity) | patrol (patrol_to, speed)
    position = [2.5, 2.0]
    [[free_robots]]        # robots outside the formation (paper's Experiment 2)
    position = [10.0, 2.0]
    heading_deg = -145.0
    speed = 0.6
    [controller]  # k_f, k_p, k_phi, use_dphidt, lambda_j, lambda_phi, inter_robot_avoidance (off: the paper's),
                  # obstacle_track (2: the finite difference)
    [robot]       # a, limits, u_max, w_max, dynamics, substeps, theta
    [potential]   # eps, r_v, l_o, p_o, r_o of a robot seen as an obstacle
    [collision]   # obstacle_distance, robot_distance
    [sensing]     # position_std, heading_std, obstacle_position_std, delay_steps, seed (realism; off by default)
    [[variants]]  # name, obstacle_speed_scale, use_dphidt: derived runs (the paper's Fig. 12)
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from ..physics.trajectory import OBS_KINDS, TRAJ_KINDS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ScenarioError(ValueError):
    """A scenario file or value is invalid; the message names the file and the field."""


#: The scenario, family and suite files shipped with the package (package data; ``envs/`` in the repository
#: is a link to this folder).
DATA_DIR = Path(__file__).resolve().parent / "data"


def envs_dir() -> Path:
    """The folder that scenario and family names (``"paper_exp1"``) and suite names (under its ``suites/``)
    are looked up in: ``$NSF_ENVS_DIR`` when set (your own collection of files), else the package's
    :data:`DATA_DIR`. Paths to TOML files work whatever this is."""
    env = os.environ.get("NSF_ENVS_DIR")
    if env:
        return Path(env)
    return DATA_DIR


# --------------------------------------------------------------------------------------------------------
# dataclasses
# --------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Formation:
    positions: tuple[tuple[float, float], ...]
    headings_deg: tuple[float, ...] = ()
    rho: tuple[float, ...] = ()
    beta_deg: tuple[float, ...] = ()
    theta_deg: float = 0.0


TRAJ_FIELDS: dict[str, dict[str, float]] = {
    "sinusoid": {"x0": -1.0, "y0": 0.0, "speed": 0.3, "amplitude": 1.0, "omega": math.pi / 4, "phase": 0.0},
    "line": {"x0": 0.0, "y0": 0.0, "vx": 0.3, "vy": 0.0},
    "circle": {"cx": 0.0, "cy": 0.0, "radius": 3.0, "omega": 0.1, "phase": 0.0},
    "lemniscate": {"cx": 0.0, "cy": 0.0, "amplitude": 4.0, "omega": 0.07, "phase": 0.0},
    "waypoints": {"speed": 0.3, "loop": 0.0},
}


@dataclass(frozen=True)
class Trajectory:
    kind: str = "sinusoid"
    params: tuple[tuple[str, float], ...] = ()
    points: tuple[tuple[float, float], ...] = ()

    def value(self, name: str) -> float:
        return dict(self.params).get(name, TRAJ_FIELDS[self.kind][name])


@dataclass(frozen=True)
class Obstacle:
    position: tuple[float, float]
    motion: str = "static"
    velocity: tuple[float, float] = (0.0, 0.0)
    patrol_to: tuple[float, float] | None = None
    speed: float = 0.0
    r_v: float = 1.0
    l_o: float = 0.35
    p_o: float = 0.35
    r_o: float = 0.1


@dataclass(frozen=True)
class FreeRobot:
    position: tuple[float, float]
    heading_deg: float = 0.0
    speed: float = 0.0
    nominal_heading_deg: float | None = None


@dataclass(frozen=True)
class Controller:
    k_f: float = 0.5
    k_p: float = 0.5
    k_phi: float = 4.0
    use_dphidt: bool = True
    lambda_j: float = 1e-6
    lambda_phi: float = 0.05
    #: formation robot pairs as potentials of the primary task (docs/design.md; not in the paper)
    inter_robot_avoidance: bool = False
    #: with noisy obstacle sensing, the number of sensed positions an obstacle's position and velocity are
    #: estimated from (a least-squares line); 2, the default, is the last position and a finite difference
    obstacle_track: int = 2


@dataclass(frozen=True)
class Robot:
    a: float = 0.2
    limits: bool = False
    u_max: float = 0.75
    w_max: float = 1.75
    dynamics: bool = False
    substeps: int = 10
    theta: tuple[float, ...] = (0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768)


@dataclass(frozen=True)
class Potential:
    eps: float = 0.1
    r_v: float = 1.0
    l_o: float = 0.35
    p_o: float = 0.35
    r_o: float = 0.1


@dataclass(frozen=True)
class Collision:
    obstacle_distance: float = 0.35
    robot_distance: float = 0.4


@dataclass(frozen=True)
class Sensing:
    """What the controller and the policy observe (realism options; all off by default)."""

    position_std: float = 0.0
    heading_std: float = 0.0
    obstacle_position_std: float = 0.0
    delay_steps: int = 0
    seed: int = 0

    @property
    def on(self) -> bool:
        return self.position_std > 0 or self.heading_std > 0 or self.obstacle_position_std > 0 or self.delay_steps > 0


@dataclass(frozen=True)
class Variant:
    name: str
    obstacle_speed_scale: float = 1.0
    use_dphidt: bool = True


@dataclass(frozen=True)
class Scenario:
    """One scenario: the formation, its references, the obstacles and free robots, and the options."""

    formation: Formation
    name: str = "scenario"
    description: str = ""
    horizon_s: float = 50.0
    dt: float = 0.1
    trajectory: Trajectory = field(default_factory=Trajectory)
    obstacles: tuple[Obstacle, ...] = ()
    free_robots: tuple[FreeRobot, ...] = ()
    controller: Controller = field(default_factory=Controller)
    robot: Robot = field(default_factory=Robot)
    potential: Potential = field(default_factory=Potential)
    collision: Collision = field(default_factory=Collision)
    sensing: Sensing = field(default_factory=Sensing)
    variants: tuple[Variant, ...] = ()
    source: str = "<memory>"

    @property
    def n(self) -> int:
        return len(self.formation.positions)

    @property
    def horizon_steps(self) -> int:
        return int(round(self.horizon_s / self.dt))

    def variant(self, name: str) -> Scenario:
        """The scenario with variant ``name`` applied (moving obstacles' speeds scaled, dphi/dt switch)."""
        for v in self.variants:
            if v.name == name:
                obs = tuple(
                    replace(o, speed=o.speed * v.obstacle_speed_scale,
                            velocity=(o.velocity[0] * v.obstacle_speed_scale, o.velocity[1] * v.obstacle_speed_scale))
                    for o in self.obstacles
                )  # fmt: skip
                return replace(
                    self, name=f"{self.name}_{v.name}", obstacles=obs, variants=(),
                    controller=replace(self.controller, use_dphidt=v.use_dphidt),
                )  # fmt: skip
        raise KeyError(f"{self.source}: no variant {name!r} (have {[v.name for v in self.variants]})")


# --------------------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------------------
class _Ctx:
    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {where}: {msg}")

    def number(self, v: Any, where: str, *, positive: bool = False, nonneg: bool = False) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(where, f"expected a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.fail(where, f"must be finite, got {v}")
        if positive and v <= 0:
            raise self.fail(where, f"must be > 0, got {v}")
        if nonneg and v < 0:
            raise self.fail(where, f"must be >= 0, got {v}")
        return v

    def boolean(self, v: Any, where: str) -> bool:
        if not isinstance(v, bool):
            raise self.fail(where, f"expected true or false, got {v!r}")
        return v

    def string(self, v: Any, where: str, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(v, str):
            raise self.fail(where, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.fail(where, f"must be one of {list(choices)}, got {v!r}")
        return v

    def point(self, v: Any, where: str) -> tuple[float, float]:
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise self.fail(where, f"expected [x, y], got {v!r}")
        return (self.number(v[0], f"{where}[0]"), self.number(v[1], f"{where}[1]"))

    def numbers(self, v: Any, where: str, length: int | None = None, **kw) -> tuple[float, ...]:
        if not isinstance(v, (list, tuple)):
            raise self.fail(where, f"expected a list of numbers, got {v!r}")
        if length is not None and len(v) != length:
            raise self.fail(where, f"expected {length} values, got {len(v)}")
        return tuple(self.number(x, f"{where}[{i}]", **kw) for i, x in enumerate(v))

    def table(self, v: Any, where: str, allowed: set[str]) -> dict:
        if not isinstance(v, dict):
            raise self.fail(where, f"expected a table, got {v!r}")
        for key in v:
            if key not in allowed:
                raise self.fail(f"{where}.{key}" if where else key,
                                f"unknown field (expected one of {sorted(allowed)})")  # fmt: skip
        return v

    def simple(self, cls, v: Any, where: str, skip: tuple[str, ...] = ()):
        """Build a dataclass of numbers / bools / number tuples from table ``v``."""
        names = {f.name for f in fields(cls)} - set(skip)
        tab = self.table(v, where, names)
        kw = {}
        for f in fields(cls):
            if f.name not in tab or f.name in skip:
                continue
            val = tab[f.name]
            w = f"{where}.{f.name}"
            default = f.default
            if isinstance(default, bool):
                kw[f.name] = self.boolean(val, w)
            elif isinstance(default, int):
                n = self.number(val, w)
                if n != int(n):
                    raise self.fail(w, f"expected an integer, got {val!r}")
                kw[f.name] = int(n)
            elif isinstance(default, tuple):
                kw[f.name] = self.numbers(val, w, length=len(default))
            elif isinstance(default, str):
                kw[f.name] = self.string(val, w)
            else:
                kw[f.name] = self.number(val, w)
        return cls(**kw)


#: Accepted ranges ``(low, high)`` of the numbers of scenario and family files, inclusive; documented in
#: docs/env.md ("Scenario files: accepted values"). They admit every file under envs/ and the paper's values
#: (docs/design.md) with wide margins and refuse what makes no physical sense (a control point at 1e-300 m, an
#: obstacle at 1e300 m/s), which would give inf rewards or one-step episodes.
RANGES: dict[str, tuple[float, float]] = {
    "horizon_s": (0.01, 1e5),
    "dt": (1e-3, 1.0),
    "controller.k_f": (1e-3, 100.0), "controller.k_p": (1e-3, 100.0), "controller.k_phi": (1e-3, 1e3),
    "controller.lambda_j": (1e-12, 1.0), "controller.lambda_phi": (1e-6, 10.0), "controller.obstacle_track": (2, 1000),
    "robot.a": (0.01, 2.0), "robot.u_max": (0.01, 10.0), "robot.w_max": (0.01, 50.0), "robot.substeps": (1, 1000),
    "potential.eps": (0.0, 10.0), "potential.r_v": (1e-3, 100.0), "potential.l_o": (1e-3, 100.0),
    "potential.p_o": (1e-3, 100.0), "potential.r_o": (0.0, 100.0),
    "collision.obstacle_distance": (1e-3, 10.0), "collision.robot_distance": (1e-3, 10.0),
    "sensing.position_std": (0.0, 10.0), "sensing.heading_std": (0.0, math.pi),
    "sensing.obstacle_position_std": (0.0, 10.0), "sensing.delay_steps": (0, 1000), "sensing.seed": (0, 2**63 - 1),
    "coordinate": (-1e6, 1e6),  # any position, waypoint, centre or start (m)
    "speed": (0.0, 10.0),  # any robot, obstacle or reference speed (m/s); velocity components: within +-speed
    "length": (1e-3, 1e4),  # a formation distance rho, a radius, an amplitude (m)
    "rate": (-100.0, 100.0),  # a reference's angular frequency omega (rad/s)
    "angle_deg": (-3600.0, 3600.0),  # headings and posture angles (deg)
    "amplitude": (0.0, 1e4),  # |amplitude| of a sinusoid or lemniscate (m)
    "phase": (-1e6, 1e6),  # a reference's phase (rad)
    "scatter": (0.0, 10.0),  # a family's start scatter (m)
    "time": (0.0, 1e5),  # a family's encounter times (s)
    "heading_spread": (0.0, 180.0),  # a family's start heading spread (deg)
    "variants.obstacle_speed_scale": (0.0, 100.0),
}
#: trajectory field -> (its RANGES key, signed); unsigned fields are checked by their magnitude
_TRAJ_RANGE = {"x0": ("coordinate", True), "y0": ("coordinate", True), "cx": ("coordinate", True),
               "cy": ("coordinate", True), "speed": ("speed", False), "vx": ("speed", False), "vy": ("speed", False),
               "amplitude": ("amplitude", False), "omega": ("rate", True), "phase": ("phase", True),
               "radius": ("length", True)}  # fmt: skip
_POSITIVE_INT = {"robot": ("substeps",)}


def in_range(ctx: _Ctx, v: float, key: str, where: str | None = None) -> float:
    """``v`` if ``RANGES[key][0] <= v <= RANGES[key][1]``, else a :class:`ScenarioError` naming ``where``."""
    lo, hi = RANGES[key]
    if not lo <= v <= hi:
        sign = "> 0, " if v <= 0 < lo else ">= 0, " if v < 0 == lo else ""  # the usual reason, said first
        raise ctx.fail(where or key, f"must be {sign}in [{lo:g}, {hi:g}], got {v!r}")
    return v


def _coords(ctx: _Ctx, p: tuple[float, float], where: str) -> tuple[float, float]:
    for c in range(2):
        in_range(ctx, p[c], "coordinate", f"{where}[{c}]")
    return p


def _check_positive(ctx: _Ctx, obj, section: str) -> None:
    """The option table ``section`` (built by ``_Ctx.simple``) within :data:`RANGES`."""
    for f in fields(obj):
        key = f"{section}.{f.name}"
        if key in RANGES:
            in_range(ctx, getattr(obj, f.name), key)
    if section == "robot":
        th = obj.theta
        if th[0] <= 0 or th[1] <= 0 or th[3] <= 0 or th[5] <= 0:
            raise ctx.fail("robot.theta", "th1, th2, th4 and th6 must be > 0")
        for i, v in enumerate(th):
            if abs(v) > 100.0:
                raise ctx.fail(f"robot.theta[{i}]", f"must be in [-100, 100], got {v!r}")


def check_start(ctx: _Ctx, scenario: Scenario) -> None:
    """Nothing in collision at t = 0: an obstacle within ``collision.obstacle_distance`` of a robot, or two
    robots (formation or free) within ``collision.robot_distance``, would end the episode at its first step."""
    robots = list(scenario.formation.positions) + [fr.position for fr in scenario.free_robots]
    names = [f"formation.positions[{i}]" for i in range(scenario.n)]
    names += [f"free_robots[{j}].position" for j in range(len(scenario.free_robots))]
    d_obs, d_rob = scenario.collision.obstacle_distance, scenario.collision.robot_distance
    for i, p in enumerate(robots):
        for j in range(i + 1, len(robots)):
            d = math.hypot(p[0] - robots[j][0], p[1] - robots[j][1])
            if d < d_rob:
                raise ctx.fail(names[j], f"starts {d:.3g} m from {names[i]}, closer than collision.robot_distance "
                                         f"= {d_rob:g} m (in collision at t = 0)")  # fmt: skip
        for o, ob in enumerate(scenario.obstacles):
            d = math.hypot(p[0] - ob.position[0], p[1] - ob.position[1])
            if d < d_obs:
                raise ctx.fail(f"obstacles[{o}].position", f"starts {d:.3g} m from {names[i]}, closer than "
                                                           f"collision.obstacle_distance = {d_obs:g} m (in collision at t = 0)")  # fmt: skip


def controller_with(base: Controller, overrides: dict, source: str = "controller=") -> Controller:
    """``base`` with the fields of ``overrides`` replaced, validated as a ``[controller]`` table is (unknown
    keys and bad values raise :class:`ScenarioError` naming them)."""
    if not isinstance(overrides, dict):
        raise ScenarioError(f"{source}: expected a dict of [controller] fields, got {overrides!r}")
    ctx = _Ctx(source)
    given = ctx.simple(Controller, overrides, "controller")
    _check_positive(ctx, given, "controller")
    return replace(base, **{k: getattr(given, k) for k in overrides})


OPTION_SECTIONS = (("controller", Controller), ("robot", Robot), ("potential", Potential), ("collision", Collision),
                   ("sensing", Sensing))  # fmt: skip


def scenario_from_dict(data: dict, source: str = "<memory>") -> Scenario:
    """Validate a parsed TOML document and build the :class:`Scenario`."""
    ctx = _Ctx(source)
    top = {"name", "description", "horizon_s", "dt", "formation", "trajectory", "obstacles", "free_robots",
           "controller", "robot", "potential", "collision", "sensing", "variants"}  # fmt: skip
    ctx.table(data, "", top)
    if "formation" not in data:
        raise ctx.fail("formation", "missing table (the robots' start positions)")
    # ---- formation
    ft = ctx.table(data["formation"], "formation", {f.name for f in fields(Formation)})
    if "positions" not in ft:
        raise ctx.fail("formation.positions", "missing")
    raw = ft["positions"]
    if not isinstance(raw, list) or len(raw) < 3:
        raise ctx.fail("formation.positions", f"expected a list of N >= 3 [x, y] pairs, got {raw!r}")
    positions = tuple(ctx.point(p, f"formation.positions[{i}]") for i, p in enumerate(raw))
    for i, p in enumerate(positions):
        for c in range(2):
            in_range(ctx, p[c], "coordinate", f"formation.positions[{i}][{c}]")
    n = len(positions)
    headings = ctx.numbers(ft.get("headings_deg", [0.0] * n), "formation.headings_deg", length=n)
    rho_def, beta_def = default_shape(n)
    rho = ctx.numbers(ft.get("rho", list(rho_def)), "formation.rho", length=n - 1, positive=True)
    beta = ctx.numbers(ft.get("beta_deg", list(beta_def)), "formation.beta_deg", length=n - 2)
    for i, r in enumerate(rho):
        in_range(ctx, r, "length", f"formation.rho[{i}]")
    for i, h in enumerate(headings):
        in_range(ctx, h, "angle_deg", f"formation.headings_deg[{i}]")
    for i, bv in enumerate(beta):
        if not -180.0 < bv <= 180.0:
            raise ctx.fail(f"formation.beta_deg[{i}]", f"must be in (-180, 180], got {bv}")
    theta = in_range(ctx, ctx.number(ft.get("theta_deg", 0.0), "formation.theta_deg"), "angle_deg",
                     "formation.theta_deg")  # fmt: skip
    formation = Formation(positions, headings, rho, beta, theta)
    # ---- trajectory
    tt = data.get("trajectory", {})
    if not isinstance(tt, dict):
        raise ctx.fail("trajectory", f"expected a table, got {tt!r}")
    kind = ctx.string(tt.get("kind", "sinusoid"), "trajectory.kind", tuple(TRAJ_KINDS))
    allowed = set(TRAJ_FIELDS[kind]) | {"kind"} | ({"points"} if kind == "waypoints" else set())
    ctx.table(tt, "trajectory", allowed)
    params = []
    for key in TRAJ_FIELDS[kind]:
        if key in tt:
            if key == "loop":
                params.append((key, 1.0 if ctx.boolean(tt[key], "trajectory.loop") else 0.0))
            else:
                v = ctx.number(tt[key], f"trajectory.{key}")
                rkey, signed = _TRAJ_RANGE[key]
                in_range(ctx, v if signed else abs(v), rkey, f"trajectory.{key}")
                params.append((key, v))
    points: tuple = ()
    if kind == "waypoints":
        pts = tt.get("points")
        if not isinstance(pts, list) or len(pts) < 2:
            raise ctx.fail("trajectory.points", f"expected a list of >= 2 [x, y] points, got {pts!r}")
        points = tuple(ctx.point(p, f"trajectory.points[{i}]") for i, p in enumerate(pts))
        for i, p in enumerate(points):
            for c in range(2):
                in_range(ctx, p[c], "coordinate", f"trajectory.points[{i}][{c}]")
    trajectory = Trajectory(kind, tuple(params), points)
    # ---- obstacles
    obstacles = []
    ol = data.get("obstacles", [])
    if not isinstance(ol, list):
        raise ctx.fail("obstacles", "expected an array of tables ([[obstacles]])")
    for i, ot in enumerate(ol):
        w = f"obstacles[{i}]"
        ctx.table(ot, w, {f.name for f in fields(Obstacle)})
        if "position" not in ot:
            raise ctx.fail(f"{w}.position", "missing")
        motion = ctx.string(ot.get("motion", "patrol" if "patrol_to" in ot else
                                   "linear" if "velocity" in ot else "static"), f"{w}.motion", tuple(OBS_KINDS))  # fmt: skip
        kw: dict[str, Any] = {"position": _coords(ctx, ctx.point(ot["position"], f"{w}.position"), f"{w}.position"),
                              "motion": motion}  # fmt: skip
        if "velocity" in ot:
            kw["velocity"] = ctx.point(ot["velocity"], f"{w}.velocity")
            in_range(ctx, math.hypot(*kw["velocity"]), "speed", f"{w}.velocity (its norm)")
        if "patrol_to" in ot:
            kw["patrol_to"] = _coords(ctx, ctx.point(ot["patrol_to"], f"{w}.patrol_to"), f"{w}.patrol_to")
        if motion == "patrol" and "patrol_to" not in kw:
            raise ctx.fail(f"{w}.patrol_to", "missing (motion = 'patrol' needs the far end)")
        if "speed" in ot:
            kw["speed"] = in_range(ctx, ctx.number(ot["speed"], f"{w}.speed", nonneg=True), "speed", f"{w}.speed")
        for key in ("r_v", "l_o", "p_o"):
            if key in ot:
                kw[key] = in_range(ctx, ctx.number(ot[key], f"{w}.{key}", positive=True), f"potential.{key}",
                                   f"{w}.{key}")  # fmt: skip
        if "r_o" in ot:
            kw["r_o"] = in_range(ctx, ctx.number(ot["r_o"], f"{w}.r_o", nonneg=True), "potential.r_o", f"{w}.r_o")
        obstacles.append(Obstacle(**kw))
    # ---- free robots
    free = []
    fl = data.get("free_robots", [])
    if not isinstance(fl, list):
        raise ctx.fail("free_robots", "expected an array of tables ([[free_robots]])")
    for i, rt in enumerate(fl):
        w = f"free_robots[{i}]"
        ctx.table(rt, w, {f.name for f in fields(FreeRobot)})
        if "position" not in rt:
            raise ctx.fail(f"{w}.position", "missing")
        kw = {"position": _coords(ctx, ctx.point(rt["position"], f"{w}.position"), f"{w}.position")}
        for key in ("heading_deg", "nominal_heading_deg"):
            if key in rt:
                kw[key] = in_range(ctx, ctx.number(rt[key], f"{w}.{key}"), "angle_deg", f"{w}.{key}")
        if "speed" in rt:
            kw["speed"] = in_range(ctx, ctx.number(rt["speed"], f"{w}.speed", nonneg=True), "speed", f"{w}.speed")
        free.append(FreeRobot(**kw))
    # ---- option tables
    sections = {}
    for name, cls in OPTION_SECTIONS:
        obj = ctx.simple(cls, data.get(name, {}), name)
        _check_positive(ctx, obj, name)
        sections[name] = obj
    # ---- variants
    variants = []
    vl = data.get("variants", [])
    if not isinstance(vl, list):
        raise ctx.fail("variants", "expected an array of tables ([[variants]])")
    for i, vt in enumerate(vl):
        w = f"variants[{i}]"
        ctx.table(vt, w, {f.name for f in fields(Variant)})
        if "name" not in vt:
            raise ctx.fail(f"{w}.name", "missing")
        kw = {"name": ctx.string(vt["name"], f"{w}.name")}
        if "obstacle_speed_scale" in vt:
            kw["obstacle_speed_scale"] = in_range(ctx, ctx.number(vt["obstacle_speed_scale"], f"{w}.obstacle_speed_scale",
                                                                  nonneg=True), "variants.obstacle_speed_scale",
                                                  f"{w}.obstacle_speed_scale")  # fmt: skip
            fastest = max([o.speed for o in obstacles] + [math.hypot(*o.velocity) for o in obstacles] + [0.0])
            in_range(ctx, fastest * kw["obstacle_speed_scale"], "speed",
                     f"{w}.obstacle_speed_scale (the fastest obstacle, scaled)")  # fmt: skip
        if "use_dphidt" in vt:
            kw["use_dphidt"] = ctx.boolean(vt["use_dphidt"], f"{w}.use_dphidt")
        variants.append(Variant(**kw))
    horizon, dt = check_timing(ctx, data)
    scenario = Scenario(
        formation=formation,
        name=ctx.string(data.get("name", Path(source).stem), "name"),
        description=ctx.string(data.get("description", ""), "description"),
        horizon_s=horizon, dt=dt, trajectory=trajectory, obstacles=tuple(obstacles), free_robots=tuple(free),
        variants=tuple(variants), source=source, **sections,
    )  # fmt: skip
    check_start(ctx, scenario)
    return scenario


def check_timing(ctx: _Ctx, data: dict) -> tuple[float, float]:
    """``horizon_s`` and ``dt`` in :data:`RANGES`, and at least one step of ``dt`` in the horizon."""
    horizon = in_range(ctx, ctx.number(data.get("horizon_s", 50.0), "horizon_s", positive=True), "horizon_s")
    dt = in_range(ctx, ctx.number(data.get("dt", 0.1), "dt", positive=True), "dt")
    if dt > horizon:
        raise ctx.fail("dt", f"{dt:g} s is longer than horizon_s = {horizon:g} s (an episode needs a step)")
    return horizon, dt


def default_shape(n: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Default shape reference ``(rho_2..rho_N, beta_3..beta_N in deg)`` for N robots [choice].

    Every ``rho_k = 1.2 m``; robots 2..N lie on a fan around robot 1 of total opening ``60 + 20 (N - 3)``
    deg in equal steps. N = 3 is the paper's triangle (``beta_3 = 60 deg``); N = 6 has neighbours 0.62 m
    apart, clear of the 0.4 m robot-robot collision distance.
    """
    if n < 3:
        raise ValueError(f"a formation needs N >= 3 robots, got {n}")
    opening = 60.0 + 20.0 * (n - 3)
    betas = tuple(opening * (k - 2) / (n - 2) for k in range(3, n + 1))
    return (1.2,) * (n - 1), betas


def read_toml(name_or_path: str | os.PathLike, folder: Path | None = None, what: str = "scenario file"
              ) -> tuple[dict, Path]:  # fmt: skip
    """Parse a TOML file given by name (``FOLDER/NAME.toml``, default ``envs/``) or path.

    Raises :class:`ScenarioError` naming the file when it is missing or not valid TOML."""
    folder = envs_dir() if folder is None else folder
    p = Path(name_or_path)
    if not p.suffix:
        cand = folder / f"{p}.toml"
        if cand.exists():
            p = cand
    if not p.exists():
        have = sorted(q.stem for q in folder.glob("*.toml")) if folder.exists() else []
        raise ScenarioError(f"{name_or_path}: no such {what} (looked in {folder}; have {have})")
    if p.is_dir():
        raise ScenarioError(f"{p}: is a directory, not a {what}")
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh), p
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: invalid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{p}: not a text file (not UTF-8 at byte {exc.start}): expected a TOML {what}") from exc
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read the {what}: {exc.strerror or exc}") from exc


def load(name_or_path: str | os.PathLike) -> Scenario:
    """Load a scenario by name (``envs/NAME.toml``) or path; errors name the file and the field."""
    data, p = read_toml(name_or_path)
    return scenario_from_dict(data, source=str(p))


