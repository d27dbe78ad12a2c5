"""Every argument checked before any work, with a message naming it (issue 13): ``gym.make`` kwargs (no silent
coercion, documented ranges) and scenario / family files (unreadable files, physically meaningless values,
collisions at t = 0)."""

from __future__ import annotations

import math
import re
import runpy
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID

from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.physics import config as C
from nullspace_formation.physics.trajectory import OBS_OFF
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.rl.validation import RANGES, Range, check_setting, check_task_kwargs
from nullspace_formation.scenarios.family import MAX_ROBOTS, load_any
from nullspace_formation.scenarios.scenario import RANGES as SCENARIO_RANGES
from nullspace_formation.scenarios.scenario import ScenarioError, envs_dir

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------------------------------------
# gym.make kwargs
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, error, needle",
    [({"terminate_on_collision": "no"}, TypeError, "terminate_on_collision must be True or False, got 'no'"),
     ({"terminate_on_collision": 0}, TypeError, "terminate_on_collision"),
     ({"n_robots": 3.7}, TypeError, "n_robots must be None or an integer from 3 to 6, got 3.7 (float)"),
     ({"n_robots": "4"}, TypeError, "n_robots must be None or an integer from 3 to 6, got '4' (str)"),
     ({"n_robots": 4.0}, TypeError, "n_robots must be None or an integer"),
     ({"n_robots": True}, TypeError, "n_robots must be None or an integer"),
     ({"n_robots": 7}, ValueError, "n_robots must be None or an integer from 3 to 6, got 7"),
     ({"n_robots": 8}, ValueError, "n_robots must be None or an integer from 3 to 6, got 8"),
     ({"n_robots": 2}, ValueError, "n_robots must be None or an integer from 3 to 6, got 2"),
     ({"n_nearest_obstacles": 2.5}, TypeError, "n_nearest_obstacles must be an integer from 0 to 64, got 2.5"),
     ({"n_nearest_obstacles": -1}, ValueError, "n_nearest_obstacles must be an integer from 0 to 64, got -1"),
     ({"n_nearest_obstacles": 10**6}, ValueError, "n_nearest_obstacles must be an integer from 0 to 64, got 1000000"),
     ({"w_collision": -1.0}, ValueError, "w_collision must be a number from 0 to 1e6, got -1.0"),
     ({"w_shape": -0.5}, ValueError, "w_shape must be a number from 0 to 1e6"),
     ({"w_effort": math.inf}, ValueError, "w_effort must be a number from 0 to 1e6, got inf"),
     ({"w_posture": math.nan}, ValueError, "w_posture must be a number from 0 to 1e6, got nan"),
     ({"w_proximity": "1"}, TypeError, "w_proximity must be a number from 0 to 1e6, got '1' (str)"),
     ({"residual_scale": -0.1}, ValueError, "residual_scale must be a number from 0 to 10, got -0.1"),
     ({"residual_scale": 1e300}, ValueError, "residual_scale must be a number from 0 to 10, got 1e+300"),
     ({"residual_scale": 1e9}, ValueError, "residual_scale must be a number from 0 to 10, got 1000000000.0"),
     ({"residual_scale": math.inf}, ValueError, "residual_scale must be a number from 0 to 10"),
     ({"residual_scale": "0.3"}, TypeError, "residual_scale must be a number"),
     ({"scenario": 123}, TypeError, "scenario must be None, a name, a path, a Scenario or a Family, got 123 (int)"),
     ({"action_mode": "Residual"}, ValueError, "action_mode must be one of ('residual', 'direct', 'choice'), got 'Residual'"),
     ({"action_mode": None}, ValueError, "action_mode must be one of")],
)  # fmt: skip
def test_gym_make_refuses_coercions_and_out_of_range_values(kwargs, error, needle):
    with pytest.raises(error) as exc:
        gym.make(ENV_ID, **kwargs)
    assert needle in str(exc.value)
    with pytest.raises(error):  # the vector env and the task behind every front end check the same way
        gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)


def test_numpy_scalars_and_plain_values_are_accepted():
    kw = check_task_kwargs({"n_robots": np.int64(4), "terminate_on_collision": np.bool_(False), "w_shape": np.float32(2),
                            "n_nearest_obstacles": np.int32(2), "residual_scale": 1, "num_envs": np.uint8(3)})  # fmt: skip
    assert kw == {"n_robots": 4, "terminate_on_collision": False, "w_shape": 2.0, "n_nearest_obstacles": 2,
                  "residual_scale": 1.0, "num_envs": 3}  # fmt: skip
    assert all(type(v) in (int, float, bool) for v in kw.values())
    env = gym.make(ENV_ID, n_robots=np.int64(MAX_ROBOTS), w_collision=0, terminate_on_collision=np.bool_(True))
    assert env.action_space.shape == (2 * MAX_ROBOTS,)
    env.close()


@pytest.mark.parametrize("num_envs, error", [(0, ValueError), (2.0, TypeError), ("2", TypeError)])
def test_task_num_envs(num_envs, error):
    with pytest.raises(error, match="num_envs"):
        FormationTask(num_envs)


def _build(name: str, value):
    """The front end that takes the setting ``name``, built with ``value``."""
    if name == "num_envs":
        return FormationTask(value)
    if name == "max_episode_steps":
        return gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps=value)
    if name in ("n_candidates", "decision_gate", "decision_lookahead"):  # the choice mode's settings
        return gym.make(ENV_ID, action_mode="choice", **{name: value})
    return gym.make(ENV_ID, **{name: value})


def _outside(r: Range) -> list:
    """Values just outside ``r``, and absurd ones."""
    step = 1 if r.integer else max(1e-9, 1e-9 * abs(r.hi))
    out = [r.lo - step, r.hi + step, 10**9 if r.integer else 1e300, -(10**9)]
    return out + ([] if r.integer else [math.nan, math.inf, -math.inf])


@pytest.mark.parametrize("name", sorted(RANGES))
def test_every_numeric_setting_is_refused_outside_its_range_naming_it_and_the_range(name):
    r = RANGES[name]
    for value in _outside(r):
        with pytest.raises(ValueError) as exc:
            _build(name, value)
        assert f"{name} must be " in str(exc.value) and r.text() in str(exc.value), (value, str(exc.value))
    for value in ("1", [1], 1j, True):
        with pytest.raises(TypeError) as exc:
            _build(name, value)
        assert f"{name} must be " in str(exc.value) and r.text() in str(exc.value), (value, str(exc.value))


@pytest.mark.parametrize("name", sorted(RANGES))
def test_the_ends_of_every_range_are_accepted(name):
    r = RANGES[name]
    for value in (r.lo, r.hi):
        if name == "num_envs" and value > 64:
            assert check_setting(name, value) == value  # (not built: a million environments)
            continue
        if name == "max_episode_steps":
            env = _build(name, int(value))
            assert env.unwrapped.task.horizon.tolist() == [int(value)] * 2
        else:
            env = _build(name, int(value) if r.integer else float(value))
        if hasattr(env, "close"):
            env.close()


def test_the_arguments_table_states_the_ranges_the_code_enforces():
    """docs/env.md's "accepted" column is what docs/make_docs.py generates from RANGES, FLAGS and
    ACTION_MODES, and every numeric setting has a row."""
    make_docs = runpy.run_path(str(ROOT / "docs" / "make_docs.py"))
    text = (ROOT / "docs" / "env.md").read_text()
    assert make_docs["env_page"](text) == text, "docs/env.md's arguments table is stale: run python docs/make_docs.py"
    table = text.split("| kwarg | default | accepted | meaning |")[1].split("\n\n")[0]
    rows = {n for line in table.splitlines() for n in re.findall(r"`(\w+)`", line.split(" | ")[0])}
    assert set(RANGES) <= rows and {"terminate_on_collision", "action_mode"} <= rows
    for name in RANGES:
        assert RANGES[name].text() in table


@pytest.mark.parametrize("seed, error, needle", [
    ("x", TypeError, "seed must be None, an integer >= 0 or a list of 4 of them (one per sub-environment), got 'x' (str)"),
    (1.5, TypeError, "seed must be None, an integer >= 0 or a list of 4 of them"),
    (-1, ValueError, "seed must be None or an integer >= 0, got -1"),
    ([0, 1, 2], ValueError, "seed: a list of seeds must have 4 entries (one per sub-environment), got 3"),
    ([0, 1, "2", 3], TypeError, "seed[2] must be None or an integer >= 0, got '2' (str)"),
    ([0, 1, -2, 3], ValueError, "seed[2] must be None or an integer >= 0, got -2"),
])  # fmt: skip
def test_a_bad_seed_names_the_argument(seed, error, needle):
    venv = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point")
    with pytest.raises(error) as exc:
        venv.reset(seed=seed)
    assert needle in str(exc.value)
    venv.reset(seed=[0, None, np.int64(2), 3])  # ints, numpy ints and None are seeds


def test_a_bad_seed_of_the_single_and_pettingzoo_envs_and_the_sb3_adapter_names_it():
    import nullspace_formation

    env = gym.make(ENV_ID)
    for bad, error in (("x", TypeError), (-3, ValueError), (2.0, TypeError)):
        with pytest.raises(error, match="seed must be None or an integer >= 0"):
            env.reset(seed=bad)
    env.reset(seed=np.int64(3))  # a numpy integer is a seed (gymnasium's own seeding takes Python ints only)
    with pytest.raises(TypeError, match="seed must be None or an integer >= 0"):
        nullspace_formation.parallel_env().reset(seed="x")
    pytest.importorskip("stable_baselines3")
    from nullspace_formation.frontends.sb3 import make_vec_env

    with pytest.raises(TypeError, match="seed must be None or an integer >= 0"):
        make_vec_env(2, seed="x")


def test_unknown_reset_options_are_refused_naming_them():
    import nullspace_formation

    env = gym.make(ENV_ID)
    with pytest.raises(ValueError, match=r"NullSpaceFormationEnv.reset: unknown options \['bogus'\] \(it takes none\)"):
        env.reset(options={"bogus": 1})
    with pytest.raises(TypeError, match="options must be None or a dict, got 'reset_mask' \\(str\\)"):
        env.reset(options="reset_mask")
    env.reset(seed=0, options={})  # gymnasium's checkers pass an empty dict
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match=r"unknown options \['reset_msk'\] \(it takes only \['reset_mask'\]\)"):
        venv.reset(options={"reset_msk": np.ones(2, bool)})
    venv.reset(seed=0, options={"reset_mask": np.ones(2, bool)})
    # PettingZoo's API test resets with options={"options": 1}: a warning there, still naming the option
    with pytest.warns(UserWarning, match=r"NullSpaceFormationParallelEnv.reset: unknown options \['bogus'\].*ignored"):
        nullspace_formation.parallel_env().reset(options={"bogus": 1})
    pytest.importorskip("stable_baselines3")
    from nullspace_formation.frontends.sb3 import make_vec_env
    from nullspace_formation.frontends.sb3_agents import make_agent_vec_env

    for sb3 in (make_vec_env(2), make_agent_vec_env(2), make_agent_vec_env(2, n_robots=[3, 4])):
        sb3.reset()
        sb3.set_options({"bogus": 1})
        with pytest.raises(ValueError, match=r"reset: unknown options \['bogus'\] \(it takes none\)"):
            sb3.reset()


def test_docs_state_the_n_robots_range_the_code_enforces():
    assert MAX_ROBOTS == 6
    text = (ROOT / "docs" / "env.md").read_text()
    assert f"3 to {MAX_ROBOTS}" in text


# --------------------------------------------------------------------------------------------------------
# scenario and family files
# --------------------------------------------------------------------------------------------------------
def test_every_committed_scenario_and_family_loads():
    names = sorted(p.stem for p in envs_dir().glob("*.toml"))
    assert {"random", "realistic", "paper_exp1", "paper_exp2", "paper_fig12", "bench_3obs"} <= set(names)
    for name in names:
        src = load_any(name)
        assert src.dt <= src.horizon_s
        for v in getattr(src, "variants", ()):
            src.variant(v.name)


def test_a_directory_or_a_binary_file_is_a_scenario_error(tmp_path):
    d = tmp_path / "scen.toml"
    d.mkdir()
    with pytest.raises(ScenarioError, match="is a directory") as exc:
        load_any(str(d))
    assert str(d) in str(exc.value)
    b = tmp_path / "blob.toml"
    b.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ScenarioError, match="not a text file") as exc:
        load_any(str(b))
    assert str(b) in str(exc.value)
    with pytest.raises(ScenarioError, match="blob.toml"):
        gym.make(ENV_ID, scenario=str(b))


EXP1 = (ROOT / "envs" / "paper_exp1.toml").read_text()
RANDOM = (ROOT / "envs" / "random.toml").read_text()


def _with(text: str, section: str | None, line: str) -> str:
    """``text`` with ``key = value`` (``line``) set at the top level or in ``[section]``: the key's line replaced
    where it is, else added (with the table when it is absent)."""
    import re

    key = line.split("=")[0].strip()
    lines = text.splitlines()
    if section is None:
        lo, hi = 0, next(i for i, t in enumerate(lines) if t.startswith("["))
    elif any(t.split("#")[0].strip() == f"[{section}]" for t in lines):
        lo = next(i for i, t in enumerate(lines) if t.split("#")[0].strip() == f"[{section}]") + 1
        hi = next((i for i in range(lo, len(lines)) if lines[i].startswith("[")), len(lines))
    else:
        return text + f"\n[{section}]\n{line}\n"
    for i in range(lo, hi):
        if re.match(rf"{re.escape(key)}\s*=", lines[i]):
            lines[i] = line
            break
    else:
        lines.insert(lo, line)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    "base, section, line, field, needle",
    [(EXP1, "robot", "a = 1e-300", "robot.a", "must be in [0.01, 2]"),
     (EXP1, "robot", "u_max = 1e300", "robot.u_max", "must be in [0.01, 10]"),
     (EXP1, "robot", "substeps = 100000", "robot.substeps", "must be in [1, 1000]"),
     (EXP1, "controller", "k_phi = 1e300", "controller.k_phi", "must be in"),
     (EXP1, "sensing", "position_std = 1e200", "sensing.position_std", "must be in [0, 10]"),
     (EXP1, "collision", "obstacle_distance = 1e-300", "collision.obstacle_distance", "must be in"),
     (EXP1, None, "dt = 60.0", "dt", "must be in [0.001, 1]"),
     (EXP1, None, "horizon_s = 0.05", "dt", "longer than horizon_s = 0.05 s"),
     (EXP1, None, "horizon_s = 1e300", "horizon_s", "must be in [0.01, 100000]"),
     (EXP1, "trajectory", "speed = 1e300", "trajectory.speed", "must be in [0, 10]"),
     (EXP1, "trajectory", "x0 = 1e300", "trajectory.x0", "must be in"),
     (EXP1 + "\n[[obstacles]]\nposition = [5.0, 0.0]\nvelocity = [1e300, 0.0]\n", None, "", "obstacles[3].velocity",
      "must be in [0, 10]"),
     (EXP1 + "\n[[obstacles]]\nposition = [5.0, 0.0]\nmotion = \"patrol\"\npatrol_to = [6.0, 0.0]\nspeed = 1e300\n",
      None, "", "obstacles[3].speed", "must be in [0, 10]"),
     (EXP1 + "\n[[obstacles]]\nposition = [-1.1, 1.1]\n", None, "", "obstacles[3].position",
      "closer than collision.obstacle_distance = 0.35 m (in collision at t = 0)"),
     (EXP1 + "\n[[free_robots]]\nposition = [-1.0, -1.3]\n", None, "", "free_robots[0].position",
      "from formation.positions[2], closer than collision.robot_distance"),
     (EXP1.replace("[-1.0, 1.0]", "[-1.3, 1.0]", 1), None, "", "formation.positions[1]",
      "closer than collision.robot_distance = 0.4 m"),
     (RANDOM, "obstacles", "min_start_distance_m = 0.5", "obstacles.min_start_distance_m", "can start on a robot"),
     (RANDOM.replace("speed = [0.1, 0.6]", "speed = [0.1, 1e300]"), None, "", "obstacles.speed[1]", "must be in [0, 10]"),
     (RANDOM.replace("speed = [0.2, 0.4]", "speed = [0.2, 400.0]"), None, "", "reference.speed[1]", "must be in"),
     (RANDOM, None, "dt = 100.0", "dt", "must be in"),
     (RANDOM, "robot", "a = 1e-300", "robot.a", "must be in [0.01, 2]")],
    ids=["a", "u_max", "substeps", "k_phi", "position_std", "obstacle_distance", "dt", "dt-vs-horizon", "horizon",
         "trajectory-speed", "x0", "obstacle-velocity", "obstacle-speed", "obstacle-on-robot", "free-robot-on-robot",
         "robots-overlap", "family-min-start", "family-obstacle-speed", "family-reference-speed", "family-dt",
         "family-a"],
)  # fmt: skip
def test_meaningless_values_are_refused_naming_file_and_field(tmp_path, base, section, line, field, needle):
    p = tmp_path / "bad.toml"
    p.write_text(_with(base, section, line) if line else base)
    with pytest.raises(ScenarioError) as exc:
        load_any(str(p))
    msg = str(exc.value)
    assert msg.startswith(f"{p}: {field}") and needle in msg, msg


def test_the_ranges_admit_the_papers_values():
    """docs/design.md: a = 0.2 m, K_f = K_p = 0.5, K_phi = 4, lambda_J = 1e-6, lambda_phi = 0.05, dt = 0.1 s."""
    paper = {"robot.a": 0.2, "controller.k_f": 0.5, "controller.k_p": 0.5, "controller.k_phi": 4.0,
             "controller.lambda_j": 1e-6, "controller.lambda_phi": 0.05, "dt": 0.1, "horizon_s": 50.0,
             "potential.l_o": 0.35, "potential.p_o": 0.35, "potential.r_o": 0.1, "potential.eps": 0.1,
             "collision.obstacle_distance": 0.35, "collision.robot_distance": 0.4, "speed": 1.8}  # fmt: skip
    for key, v in paper.items():
        lo, hi = SCENARIO_RANGES[key]
        assert lo <= v <= hi, key


@pytest.mark.parametrize("family", ["random", "realistic"])
def test_family_draws_never_start_an_obstacle_on_a_robot(family):
    """512 episodes per N of each committed family: at t = 0 every active obstacle is farther than the
    collision distance from every robot (the family drops obstacles near the reference start, and its
    min_start_distance_m is checked to cover the largest formation)."""
    for n in range(3, MAX_ROBOTS + 1):
        task = FormationTask(512, family, n_robots=n, terminate_on_collision=False)
        task.reset_envs(np.arange(512), seeded_generators(1000 * n, 512))
        on = task.batch.obs_kind != OBS_OFF
        assert on.any()
        d = np.linalg.norm(task.state.pos[:, :n, None, :] - task.ev.obs_pos[:, None, :, :], axis=-1)
        d = np.where(on[:, None, :], d, np.inf)
        assert d.min() > task.batch.cfg[0, C.COLL_OBS]
