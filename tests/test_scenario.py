"""Scenarios as data: the paper's files, defaults, and validation errors that name the file and the field."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from nullspace_formation.scenarios.scenario import (
    Controller,
    Robot,
    ScenarioError,
    default_shape,
    envs_dir,
    load,
    scenario_from_dict,
)

GOOD = """\
name = "t"
horizon_s = 10.0
dt = 0.1

[formation]
positions = [[-1.5, 1.0], [-1.0, 1.0], [-1.0, -1.5]]
headings_deg = [-30.0, -30.0, 0.0]
rho = [1.2, 1.2]
beta_deg = [60.0]

[trajectory]
kind = "sinusoid"
speed = 0.3

[[obstacles]]
position = [2.5, 2.0]

[[obstacles]]
position = [10.0, 2.0]
patrol_to = [10.0, -2.0]
speed = 0.4

[[free_robots]]
position = [9.0, -1.5]
heading_deg = 180.0
speed = 0.3

[controller]
k_f = 0.5
use_dphidt = true

[robot]
a = 0.2
substeps = 10

[potential]
eps = 0.1

[collision]
robot_distance = 0.4
"""


def write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def replace_line(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def expect_error(path: Path, *fragments: str) -> str:
    with pytest.raises(ScenarioError) as info:
        load(path)
    msg = str(info.value)
    assert str(path) in msg, msg
    for f in fragments:
        assert f in msg, (f, msg)
    return msg


# --------------------------------------------------------------------------------------------------------
# the paper's scenario files carry DESIGN §5's numbers
# --------------------------------------------------------------------------------------------------------
def test_paper_exp1_values():
    s = load("paper_exp1")
    assert s.source == str(envs_dir() / "paper_exp1.toml")
    assert s.formation.positions == ((-1.5, 1.0), (-1.0, 1.0), (-1.0, -1.5))
    assert s.formation.headings_deg == (-30.0, -30.0, 0.0)
    assert s.formation.rho == (1.2, 1.2) and s.formation.beta_deg == (60.0,) and s.formation.theta_deg == 0.0
    assert (s.horizon_s, s.dt, s.horizon_steps) == (50.0, 0.1, 500)
    tr = s.trajectory
    assert tr.kind == "sinusoid"
    assert (tr.value("x0"), tr.value("y0"), tr.value("speed"), tr.value("amplitude")) == (-1.0, 0.0, 0.3, 1.0)
    assert tr.value("omega") == pytest.approx(math.pi / 4, abs=1e-16)
    assert [o.position for o in s.obstacles] == [(2.5, 2.0), (2.0, 0.0), (10.0, 2.0)]
    assert [o.motion for o in s.obstacles] == ["static", "static", "patrol"]
    assert s.obstacles[2].patrol_to == (10.0, -2.0) and s.obstacles[2].speed == 0.4
    c = s.controller
    assert (c.k_f, c.k_p, c.k_phi, c.use_dphidt) == (0.5, 0.5, 4.0, True)
    assert s.robot.a == 0.2 and not s.robot.limits and not s.robot.dynamics
    assert (s.collision.obstacle_distance, s.collision.robot_distance) == (0.35, 0.4)
    assert s.free_robots == ()


def test_paper_exp2_values():
    s = load("paper_exp2")
    assert s.obstacles == ()
    fr = s.free_robots
    assert [(r.position, r.heading_deg, r.speed) for r in fr] == [
        ((10.0, 2.0), -145.0, 0.6), ((2.5, 2.0), 0.0, 0.0), ((9.0, -1.5), 180.0, 0.3)]  # fmt: skip
    assert s.formation.positions == load("paper_exp1").formation.positions


def test_paper_fig12_variants():
    s = load("paper_fig12")
    assert [v.name for v in s.variants] == ["1x_dphidt", "1x_no_dphidt", "3x_dphidt", "3x_no_dphidt"]
    fast = s.variant("3x_no_dphidt")
    assert fast.obstacles[2].speed == pytest.approx(1.2, abs=1e-15)
    assert fast.obstacles[0].speed == 0.0 and fast.obstacles[0].position == (2.5, 2.0)
    assert fast.controller.use_dphidt is False and fast.variants == ()
    assert fast.name == "paper_fig12_3x_no_dphidt"
    assert s.variant("1x_dphidt").obstacles[2].speed == 0.4
    with pytest.raises(KeyError):
        s.variant("9x")


def test_good_file_and_defaults(tmp_path):
    s = load(write(tmp_path, GOOD))
    assert s.n == 3 and s.horizon_steps == 100
    assert s.obstacles[1].motion == "patrol"  # inferred from patrol_to
    assert s.controller == Controller(k_f=0.5)
    assert s.controller.lambda_j == 1e-6 and s.controller.lambda_phi == 0.05
    assert s.robot == Robot()
    assert s.robot.theta == (0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768)
    minimal = scenario_from_dict({"formation": {"positions": [[0, 0], [1, 0], [0, 1], [1, 1]]}}, "mem")
    assert minimal.formation.rho == (1.2, 1.2, 1.2)
    assert minimal.formation.beta_deg == pytest.approx((40.0, 80.0))
    assert minimal.formation.headings_deg == (0.0,) * 4 and minimal.name == "mem"


@pytest.mark.parametrize("n,opening", [(3, 60.0), (4, 80.0), (6, 120.0)])
def test_default_shape(n, opening):
    rho, beta = default_shape(n)
    assert rho == (1.2,) * (n - 1)
    assert beta[-1] == pytest.approx(opening) and len(beta) == n - 2
    # neighbours on the fan are at least the robot-robot collision distance apart
    step = math.radians(opening / (n - 2))
    assert 2 * 1.2 * math.sin(step / 2) > 0.4
    with pytest.raises(ValueError):
        default_shape(2)


# --------------------------------------------------------------------------------------------------------
# validation: every error names the file and the field
# --------------------------------------------------------------------------------------------------------
BAD = [
    # (old line, new line, fragments that must appear in the message)
    ('name = "t"', 'nmae = "t"', ["nmae", "unknown field"]),
    ("speed = 0.3\n\n[[obstacles]]", "sped = 0.3\n\n[[obstacles]]", ["trajectory.sped", "unknown field"]),
    ("k_f = 0.5", "k_ff = 0.5", ["controller.k_ff", "unknown field"]),
    ("position = [2.5, 2.0]", "position = [2.5, 2.0]\nradius = 3.0", ["obstacles[0].radius", "unknown field"]),
    ("heading_deg = 180.0", "heading = 180.0", ["free_robots[0].heading", "unknown field"]),
    ("a = 0.2", 'a = "0.2"', ["robot.a", "expected a number"]),
    ("k_f = 0.5", "k_f = true", ["controller.k_f", "expected a number"]),
    ("use_dphidt = true", "use_dphidt = 1", ["controller.use_dphidt", "true or false"]),
    ("dt = 0.1", "dt = nan", ["dt", "finite"]),
    ("horizon_s = 10.0", "horizon_s = inf", ["horizon_s", "finite"]),
    ("eps = 0.1", "eps = -nan", ["potential.eps", "finite"]),
    ("beta_deg = [60.0]", "beta_deg = [nan]", ["formation.beta_deg[0]", "finite"]),
    ("position = [2.5, 2.0]", "position = [2.5, inf]", ["obstacles[0].position[1]", "finite"]),
    ("positions = [[-1.5, 1.0], [-1.0, 1.0], [-1.0, -1.5]]", "positions = [[-1.5, 1.0], [-1.0, 1.0]]",
     ["formation.positions", "N >= 3"]),
    ("headings_deg = [-30.0, -30.0, 0.0]", "headings_deg = [-30.0, -30.0]", ["formation.headings_deg", "3 values"]),
    ("rho = [1.2, 1.2]", "rho = [1.2, -1.2]", ["formation.rho[1]", "> 0"]),
    ("beta_deg = [60.0]", "beta_deg = [200.0]", ["formation.beta_deg[0]", "(-180, 180]"]),
    ('kind = "sinusoid"', 'kind = "spiral"', ["trajectory.kind", "spiral"]),
    ("patrol_to = [10.0, -2.0]\n", 'patrol_to = "down"\n', ["obstacles[1].patrol_to", "[x, y]"]),
    ("speed = 0.4", "speed = -0.4", ["obstacles[1].speed", ">= 0"]),
    ("substeps = 10", "substeps = 2.5", ["robot.substeps", "integer"]),
    ("substeps = 10", "substeps = 0", ["robot.substeps", "> 0"]),
    ("a = 0.2", "a = 0.0", ["robot.a", "> 0"]),
    ("robot_distance = 0.4", "robot_distance = -1", ["collision.robot_distance", "> 0"]),
    ("a = 0.2", "a = 0.2\ntheta = [0.2, 0.2, 0.0]", ["robot.theta", "6 values"]),
    ("[collision]", "[sensing]\ndelay_steps = -1\n[collision]", ["sensing.delay_steps", ">= 0"]),
    ("[collision]", "[sensing]\ndelay_steps = 1.5\n[collision]", ["sensing.delay_steps", "integer"]),
    ("[collision]", "[sensing]\nposition_std = nan\n[collision]", ["sensing.position_std", "finite"]),
    ("[collision]", "[sensing]\nheading_std = -0.1\n[collision]", ["sensing.heading_std", ">= 0"]),
    ("[collision]", "[sensing]\nnoise = 0.1\n[collision]", ["sensing.noise", "unknown field"]),
    ("a = 0.2", "a = 0.2\ntheta = [0.0, 0.25, 0.0, 1.0, 0.0, 1.0]", ["robot.theta", "> 0"]),
    ("[[free_robots]]\nposition = [9.0, -1.5]", "[[free_robots]]\nspeed_x = 1", ["free_robots[0]"]),
]


@pytest.mark.parametrize("old,new,fragments", BAD, ids=[b[2][0] for b in BAD])
def test_bad_field_or_value_names_file_and_field(tmp_path, old, new, fragments):
    path = write(tmp_path, replace_line(GOOD, old, new))
    expect_error(path, *fragments)


def test_missing_pieces(tmp_path):
    no_formation = "\n".join(line for line in GOOD.splitlines() if not line.startswith(("positions", "headings",
                                                                                       "rho", "beta", "[formation")))  # fmt: skip
    expect_error(write(tmp_path, no_formation, "a.toml"), "formation", "missing")
    no_positions = replace_line(GOOD, "positions = [[-1.5, 1.0], [-1.0, 1.0], [-1.0, -1.5]]\n", "")
    expect_error(write(tmp_path, no_positions, "b.toml"), "formation.positions", "missing")
    patrol = replace_line(GOOD, "patrol_to = [10.0, -2.0]\n", 'motion = "patrol"\n')
    expect_error(write(tmp_path, patrol, "c.toml"), "obstacles[1].patrol_to", "missing")
    nopos = replace_line(GOOD, "[[obstacles]]\nposition = [2.5, 2.0]", "[[obstacles]]\nspeed = 1.0")
    expect_error(write(tmp_path, nopos, "d.toml"), "obstacles[0].position", "missing")
    wp = replace_line(GOOD, 'kind = "sinusoid"\nspeed = 0.3', 'kind = "waypoints"\npoints = [[0.0, 0.0]]')
    expect_error(write(tmp_path, wp, "e.toml"), "trajectory.points", ">= 2")
    wp_ok = replace_line(GOOD, 'kind = "sinusoid"\nspeed = 0.3', 'kind = "waypoints"\npoints = [[0.0, 0.0], [1, 2]]')
    assert load(write(tmp_path, wp_ok, "f.toml")).trajectory.points == ((0.0, 0.0), (1.0, 2.0))
    amp = replace_line(GOOD, 'kind = "sinusoid"\nspeed = 0.3', 'kind = "line"\namplitude = 0.3')
    expect_error(write(tmp_path, amp, "g.toml"), "trajectory.amplitude", "unknown field")


@pytest.mark.parametrize("patch,fragments", [
    ({"formation": 3}, ["formation", "expected a table"]),
    ({"trajectory": [1]}, ["trajectory", "expected a table"]),
    ({"obstacles": {"position": [1, 2]}}, ["obstacles", "array of tables"]),
    ({"obstacles": [3]}, ["obstacles[0]", "expected a table"]),
    ({"free_robots": 1}, ["free_robots", "array of tables"]),
    ({"variants": [{"obstacle_speed_scale": 2.0}]}, ["variants[0].name", "missing"]),
    ({"variants": [{"name": "v", "use_dphidt": "no"}]}, ["variants[0].use_dphidt", "true or false"]),
    ({"name": 3}, ["name", "expected a string"]),
])
def test_bad_structure_names_source_and_field(patch, fragments):
    data = {"formation": {"positions": [[0, 0], [1, 0], [0, 1]]}}
    data.update(patch)
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, source="envs/broken.toml")
    msg = str(info.value)
    assert msg.startswith("envs/broken.toml: ")
    for f in fragments:
        assert f in msg, (f, msg)


def test_bad_toml_syntax_names_file_and_line(tmp_path):
    path = write(tmp_path, replace_line(GOOD, "k_f = 0.5", "k_f = = 0.5"))
    msg = expect_error(path, "invalid TOML")
    assert "line" in msg  # tomllib reports where: "(at line 35, column 7)"
    line_no = GOOD.splitlines().index("k_f = 0.5") + 1
    assert f"line {line_no}" in msg


def test_missing_file_names_it(tmp_path):
    with pytest.raises(ScenarioError, match="no_such_file"):
        load(tmp_path / "no_such_file.toml")
    with pytest.raises(ScenarioError, match="no_such_scenario"):
        load("no_such_scenario")


FIELD_NAMES = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12)


@given(FIELD_NAMES, st.sampled_from(["controller", "robot", "potential", "collision", "formation"]))
def test_any_unknown_field_is_named(key, section):
    known = {"controller": Controller.__dataclass_fields__, "robot": Robot.__dataclass_fields__,
             "potential": {"eps", "r_v", "l_o", "p_o", "r_o"}, "collision": {"obstacle_distance", "robot_distance"},
             "formation": {"positions", "headings_deg", "rho", "beta_deg", "theta_deg"}}  # fmt: skip
    assume(key not in known[section])
    data = {"formation": {"positions": [[0, 0], [1, 0], [0, 1]]}}
    data.setdefault(section, {})[key] = 1.0
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, source="envs/x.toml")
    assert str(info.value).startswith(f"envs/x.toml: {section}.{key}: unknown field")
