"""The privileged planner (tools/planner.py): its rollouts are the task's own future, with one zero candidate
it is the paper's controller, and it avoids a collision the paper's controller makes."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.physics.trajectory import (
    OBS_LINEAR,
    OBS_OFF,
    OBS_STATIC,
    OBS_X0,
    OBS_X1,
    OBS_Y0,
    OBS_Y1,
)
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.scenarios.family import Family, load_any
from nullspace_formation.tools.planner import Planner, PlannerSettings, parse_planner_spec
from nullspace_formation.tools.policy import make_policy
from nullspace_formation.tools.scoring import SuiteEntry, run_episodes

HORIZON = 30  # steps of 0.1 s


def short_realistic() -> Family:
    """The realistic family (noise, delay, dynamics, limits) with 3 s episodes and obstacles met early."""
    fam = load_any("realistic")
    obs = dc.replace(fam.obstacles, count=(2, 4), encounter_time_s=(1.0, 2.5), lateral_offset_m=(-0.3, 0.3),
                     min_start_distance_m=0.5)  # fmt: skip
    return dc.replace(fam, name="realistic_short", horizon_s=HORIZON * fam.dt, obstacles=obs)


def started_task(b=3, seed=7, warm=6):
    task = FormationTask(b, short_realistic(), residual_scale=1.0, terminate_on_collision=False)
    task.reset_envs(np.arange(b), seeded_generators(list(range(seed, seed + b)), b))
    rng = np.random.default_rng(seed)
    for _ in range(warm):  # mid-episode, off the baseline's path
        task.step(rng.uniform(-1, 1, (b, task.action_size)))
    return task


def test_rollouts_reproduce_the_task_bit_for_bit():
    """Every candidate of a zero sequence, rolled out from the snapshot, ends where the task itself goes
    under zero actions (noise, delay and dynamics on): the planner's model is exact."""
    task = started_task()
    pl = Planner(PlannerSettings(samples=3, horizon=5))
    pl._prepare(task)
    b, k, h = task.num_envs, 3, 5
    costs = pl.rollout_costs(task, np.zeros((b, k, h, task.action_size)))
    ro = pl._rollout_task(b * k)
    for _ in range(h):
        task.step(np.zeros((b, task.action_size)))
    for i in range(b):
        for j in range(k):
            np.testing.assert_array_equal(ro.state.pos[i * k + j], task.state.pos[i])
            np.testing.assert_array_equal(ro.state.psi[i * k + j], task.state.psi[i])
            np.testing.assert_array_equal(ro.obs[i * k + j], task.obs[i])
            np.testing.assert_array_equal(ro.ev.obs_pos[i * k + j], task.ev.obs_pos[i])
        assert np.all(costs[i] == costs[i, 0])


def test_costs_of_some_environments_are_theirs_among_all():
    """``held_costs(..., envs=...)`` rolls out only those environments, in a rollout task of a power-of-two size,
    and gives the numbers the call for all of them gives, bit for bit (the rollouts are the same environments)."""
    task = started_task(b=5)
    cand = np.random.default_rng(1).uniform(-1, 1, (5, 3, task.action_size))
    full = Planner(PlannerSettings(samples=3, horizon=4, observed=1)).held_costs(task, cand)
    some = np.array([4, 1, 2])
    part = Planner(PlannerSettings(samples=3, horizon=4, observed=1)).held_costs(task, cand[some], envs=some)
    np.testing.assert_array_equal(part, full[some])


@pytest.mark.parametrize("settings", [{"residual_gate": 1.0}, {"controller": {"inter_robot_avoidance": True}}])
def test_rollouts_act_as_the_scored_task_with_its_gate_and_controller(settings):
    """A gated task, or one over ``baseline_plus``, plans with rollouts of the same settings: a random candidate
    rolled out ends where the scored task goes under the same residuals."""
    task = FormationTask(2, short_realistic(), residual_scale=1.0, terminate_on_collision=False, **settings)
    task.reset_envs(np.arange(2), seeded_generators([3, 4], 2))
    pl = Planner(PlannerSettings(samples=2, horizon=4))
    pl._prepare(task)
    cand = np.random.default_rng(0).uniform(-1, 1, (2, 2, 4, task.action_size))
    pl.rollout_costs(task, cand)
    for j in range(4):
        task.step(cand[:, 0, j])
    np.testing.assert_array_equal(pl._rollout_task(4).state.pos[0::2], task.state.pos)
    np.testing.assert_array_equal(pl._rollout_task(4).obs[0::2], task.obs)


def test_the_fixed_planner_acts_as_a_function_of_the_state():
    """``fixed=1``: the same candidates at every step (zero first, each constant over the horizon), no warm
    start; asked twice in the same state it gives the same action, where MPPI draws new perturbations."""
    task = started_task()
    fixed = Planner(parse_planner_spec("planner:samples=6,horizon=4,fixed=1"))
    cand = fixed.fixed_candidates(task.action_size)
    assert cand.shape == (6, 4, task.action_size) and np.all(cand[0] == 0.0)
    assert np.all(cand == cand[:, :1]) and np.all(np.abs(cand) <= 1.0)
    first = fixed(task.obs, task)
    np.testing.assert_array_equal(fixed(task.obs, task), first)
    np.testing.assert_array_equal(Planner(fixed.settings)(task.obs, task), first)
    # a convex combination of the candidates' first steps
    assert first.shape == (task.num_envs, task.action_size) and np.all(np.abs(first) <= np.abs(cand[:, 0]).max(0))
    mppi = Planner(parse_planner_spec("planner:samples=6,horizon=4"))
    assert not np.array_equal(mppi(task.obs, task), mppi(task.obs, task))
    with pytest.raises(ValueError, match="fixed must be 0 or 1"):
        parse_planner_spec("planner:fixed=2")
    with pytest.raises(ValueError, match="iterations must be 1"):
        parse_planner_spec("planner:fixed=1,iterations=2")


def step_cost(task: FormationTask, s: PlannerSettings) -> np.ndarray:
    """(B,) the planner's cost of the step the task just took (the module docstring's, from the task's outputs)."""
    n, qf, qp, ev = task.n, task.ev.qf_err, task.ev.qp_err, task.ev
    return (s.collision_weight * ev.collision + (qf[:, : n - 1] ** 2).mean(1) + (qf[:, n - 1 :] ** 2).mean(1)
            + (qp**2).sum(1) + s.clearance_weight * np.maximum(0.0, 1.0 - ev.clearance / s.clearance_margin) ** 2)  # fmt: skip


def test_candidate_costs_are_each_candidates_future_cost():
    """``candidate_costs``: candidate k's cost is the mean over the horizon of what the task itself then
    measures under that candidate (the module docstring's cost, recomputed here from the task's outputs), and
    the fixed planner's action is the candidates' first steps under ``mppi_weights``. MPPI refuses it."""
    h = 4
    fixed = Planner(parse_planner_spec(f"planner:samples=3,horizon={h},fixed=1"))
    s = fixed.settings
    cand, cost = fixed.candidate_costs(started_task())
    assert cand.shape[:2] == (3, h) and cost.shape == (3, 3)
    for k in range(3):
        task = started_task()  # the same state, stepped for real under candidate k
        want = np.zeros(task.num_envs)
        for j in range(h):
            task.step(np.broadcast_to(cand[k, j], (task.num_envs, task.action_size)))
            want += step_cost(task, s)
        # the rollouts are the task bit for bit (the first test); only the order of the sums differs
        np.testing.assert_allclose(cost[:, k], want / h, rtol=1e-12, atol=1e-15)
    assert len(set(cost[0].tolist())) > 1  # the candidates differ, so a mix-up of k would fail above
    task = started_task()
    w = fixed.mppi_weights(cost)
    np.testing.assert_allclose(w.sum(1), 1.0)
    np.testing.assert_array_equal(np.einsum("bk,ka->ba", w, cand[:, 0]), Planner(s)(task.obs, task))
    with pytest.raises(ValueError, match="fixed=1"):
        Planner(parse_planner_spec("planner:samples=3,horizon=4")).candidate_costs(task)


def test_observed_planner_fits_straight_obstacle_tracks():
    """``observed=1``: each obstacle's velocity and position are the least-squares line through the sensed
    positions of the episode so far (at most ``track`` of them), at their measurement times."""
    task = started_task(b=3)
    pl = Planner(parse_planner_spec("planner:samples=2,horizon=3,observed=1,track=4"))
    pl._prepare(task)
    o = task.batch.n_obstacles
    times = np.array([0.0, 0.0, 1.0, 2.0])  # two measurements of t = 0 (before the delay has passed), then one a step
    pl._track_t[:] = times + 5.0
    line = np.array([1.0, 2.0]) + np.array([0.3, -1.2]) * times[:, None] * task.dt
    pl._tracks[:] = (line + 0.01 * np.array([1, -1, -1, 1])[:, None])[None, :, None]  # 0.01 m of scatter
    pl._tracked[:] = [4, 3, 1]  # the whole track; its last 3 samples; one sample
    vel, pos = pl._obstacle_lines(task)
    assert vel.shape == pos.shape == (3, o, 2)
    for env, m in ((0, 4), (1, 3)):
        t = times[-m:] * task.dt
        for axis in range(2):
            slope, icpt = np.polyfit(t, pl._tracks[env, -m:, 0, axis], 1)
            np.testing.assert_allclose(vel[env, :, axis], slope, rtol=1e-12)
            np.testing.assert_allclose(pos[env, :, axis], icpt + slope * t[-1], rtol=1e-12)
    assert np.all(vel[2] == 0.0)  # one sample: at rest where it was seen
    np.testing.assert_array_equal(pos[2], pl._tracks[2, -1])
    with pytest.raises(ValueError, match="observed must be 0 or 1"):
        parse_planner_spec("planner:observed=2")
    with pytest.raises(ValueError, match="track must be an integer >= 1"):
        parse_planner_spec("planner:observed=1,track=0")


def test_observed_planner_tracks_follow_the_step_counter():
    """One sample per step of an episode: a second call in the same state adds none, the count stops at
    ``track``, and a new episode (or a state that does not follow the last one) starts the track anew."""
    task = started_task(b=2)
    pl = Planner(parse_planner_spec("planner:samples=2,horizon=2,observed=1,track=3"))
    rng = np.random.default_rng(1)
    counts = []
    for _ in range(4):
        pl(task.obs, task)
        pl(task.obs, task)  # the same state again: nothing added
        counts.append(pl._tracked.copy())
        np.testing.assert_array_equal(pl._tracks[:, -1], task.ev.s_obs_pos)
        task.step(rng.uniform(-1, 1, (2, task.action_size)))
    np.testing.assert_array_equal(np.array(counts), [[1, 1], [2, 2], [3, 3], [3, 3]])
    np.testing.assert_array_equal(np.diff(pl._track_t, axis=1), 1.0)  # one step apart (the delay has passed)
    task.reset_envs(np.array([0]), seeded_generators([50], 1))
    pl(task.obs, task)
    np.testing.assert_array_equal(pl._tracked, [1, 3])
    task.step(np.zeros((2, task.action_size)))
    pl(task.obs, task)
    np.testing.assert_array_equal(pl._tracked, [2, 3])
    snap = task.get_state()
    task.step(np.zeros((2, task.action_size)))
    pl(task.obs, task)
    np.testing.assert_array_equal(pl._tracked, [3, 3])
    task.set_state(snap)  # a step back: not the continuation of the tracks
    pl(task.obs, task)
    np.testing.assert_array_equal(pl._tracked, [1, 1])


def test_observed_planner_plans_from_the_sensed_state():
    """The rollouts of ``observed=1`` start from the sensed poses, at rest in their history, with straight
    obstacle lines and other noise seeds; without sensing noise and with obstacles that go straight (the
    `random` family) the lines are the obstacles' own, and the planner acts as the privileged one."""
    task = started_task()
    pl = Planner(parse_planner_spec("planner:samples=2,horizon=2,observed=1"))
    pl(task.obs, task)
    ro = pl._rollout_task(task.num_envs * 2)
    rows = np.repeat(np.arange(task.num_envs), 2)
    ro.set_state(task.get_state(rows))
    pl._believe_observed(task, ro, rows)
    np.testing.assert_array_equal(ro.state.pos, task.ev.s_pos[rows])
    np.testing.assert_array_equal(ro.state.hist_pos[:, 0], task.ev.s_pos[rows])
    assert np.all(ro.state.noise_seed != task.state.noise_seed[rows])
    on = task.batch.obs_kind[rows] != OBS_OFF
    assert np.all((ro.batch.obs_kind == OBS_LINEAR) == on)  # linear where an obstacle is on, off elsewhere

    b = 4
    free = FormationTask(b, "random", residual_scale=1.0, terminate_on_collision=False)
    free.reset_envs(np.arange(b), seeded_generators(list(range(20, 20 + b)), b))
    truth = Planner(parse_planner_spec("planner:samples=4,horizon=5,fixed=1"))
    seen = Planner(parse_planner_spec("planner:samples=4,horizon=5,fixed=1,observed=1"))
    for _ in range(3):
        a_seen = seen(free.obs, free)
        a_truth = truth(free.obs, free)
        free.step(a_truth)
    a_seen, a_truth = seen(free.obs, free), truth(free.obs, free)
    ro = seen._rollout_task(b * 4)
    rows = np.repeat(np.arange(b), 4)
    ro.set_state(free.get_state(rows))
    seen._believe_observed(free, ro, rows)
    kind, par = free.batch.obs_kind[rows], free.batch.obs_par[rows]
    on = kind != OBS_OFF
    assert np.any(kind == OBS_LINEAR) and np.any(kind == OBS_STATIC)
    for start, velocity in ((OBS_X0, OBS_X1), (OBS_Y0, OBS_Y1)):  # a static obstacle's line has no velocity
        np.testing.assert_allclose(ro.batch.obs_par[..., start][on], par[..., start][on], atol=1e-9)
        true_velocity = np.where(kind == OBS_LINEAR, par[..., velocity], 0.0)
        np.testing.assert_allclose(ro.batch.obs_par[..., velocity][on], true_velocity[on], atol=1e-9)
    np.testing.assert_array_equal(ro.state.pos, free.state.pos[rows])  # exact sensing: the truth
    np.testing.assert_array_equal(ro.ev.cs, free.ev.cs[rows])
    # the same actions up to the rounding of the line fits
    np.testing.assert_allclose(a_seen, a_truth, atol=1e-9)


def test_one_zero_candidate_is_the_baseline():
    """K = 1: the only candidate is the zero sequence, so every episode metric equals the baseline's."""
    entry = SuiteEntry("paper_fig12", "3x_no_dphidt")
    pl = make_policy("planner:samples=1,horizon=2")
    assert pl.env_kwargs["residual_scale"] == 1.0
    rows = run_episodes(entry, [1], pl)
    base = run_episodes(entry, [1], make_policy("baseline"))
    assert rows == base
    assert rows[0]["collided"] == 1.0  # (and the baseline does collide here: the next test's case)


def test_planner_avoids_the_collision_of_the_baseline():
    """Fig. 12 at 3x obstacle speed without dphi/dt: the paper's controller collides; the planner does not."""
    entry = SuiteEntry("paper_fig12", "3x_no_dphidt")
    pl = make_policy("planner:samples=8,horizon=10")
    row = run_episodes(entry, [1], pl)[0]
    assert row["collided"] == 0.0 and row["min_clearance_m"] > 0
    assert pl.act.stats["control_steps"] == 500 and pl.act.stats["env_steps"] == 500 * 8 * 10


def test_planner_spec_errors_name_the_problem():
    assert parse_planner_spec("planner:samples=4,noise=0.2") == PlannerSettings(samples=4, noise=0.2)
    with pytest.raises(ValueError, match="samples must be an integer >= 1"):
        parse_planner_spec("planner:samples=0")
    with pytest.raises(ValueError, match="NAME one of"):
        parse_planner_spec("planner:K=4")
    with pytest.raises(ValueError, match="not a"):
        parse_planner_spec("planner:horizon=ten")
    with pytest.raises(ValueError, match="plans residuals"):
        Planner()(None, FormationTask(1, "paper_exp1", action_mode="direct"))
