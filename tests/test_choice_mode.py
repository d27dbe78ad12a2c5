"""``action_mode="choice"`` (rl/choice.py): a pick among the observed planner's candidates, the decision gate and
its action masks, through the task, the gymnasium env, the vector env and the SB3 adapter."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import nullspace_formation  # noqa: F401  (registers the env)
from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.rl.choice import candidate_table
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.tools.planner import Planner, PlannerSettings

CHOICE = {"action_mode": "choice", "residual_scale": 1.0, "decision_gate": 1.0}


def _task(num_envs: int, seeds, **kw) -> FormationTask:
    t = FormationTask(num_envs, "realistic", **kw)
    t.reset_envs(np.arange(num_envs), seeded_generators(list(seeds), num_envs))
    return t


def test_pick_zero_is_the_papers_controller_bit_for_bit():
    """Pick 0 is the zero residual: the same numbers as residual mode's zero action, step after step."""
    res = _task(4, range(4), residual_scale=1.0)
    cho = _task(4, range(4), **CHOICE)
    for _ in range(150):
        res.step(np.zeros((4, 6)))
        cho.step(np.zeros(4, dtype=np.int64))
        assert np.array_equal(res.obs, cho.obs) and np.array_equal(res.reward, cho.reward)


def test_the_candidates_are_the_observed_planners():
    """With C = 32 the env's candidates are the fixed planner's (samples=32, horizon=20), so its cheapest is a pick."""
    task = _task(1, [0], **CHOICE)
    planner = Planner(PlannerSettings(samples=32, horizon=20, fixed=1))
    assert task.candidates.shape == (32, 6)
    assert np.array_equal(task.candidates, planner.fixed_candidates(6)[:, 0])
    assert np.all(task.candidates[0] == 0) and np.all(np.abs(task.candidates) <= 1)
    assert np.array_equal(candidate_table(8, 6), candidate_table(8, 6))  # drawn from a fixed seed


def test_where_the_gate_is_shut_only_pick_zero_is_valid_and_any_pick_acts_as_it():
    a, b = _task(16, range(16), **CHOICE), _task(16, range(16), **CHOICE)
    seen_open = seen_shut = False
    for _ in range(200):
        masks = a.action_masks()
        decide = a.decisions()
        assert masks.shape == (16, 32) and masks[:, 0].all()
        assert np.array_equal(masks[:, 1:].any(1), decide)
        seen_open |= decide.any()
        seen_shut |= (~decide).any()
        picks = np.full(16, 7)
        a.step(np.where(decide, picks, 7))  # pick 7 everywhere: shut steps act as pick 0
        b.step(np.where(decide, picks, 0))
        assert np.array_equal(a.obs, b.obs)
    assert seen_open and seen_shut


def test_without_a_gate_every_step_is_a_decision():
    t = _task(2, [0, 1], action_mode="choice", n_candidates=5)
    assert t.action_masks().all() and t.action_masks().shape == (2, 5)


@pytest.mark.parametrize(("action", "match"), [
    (np.array([0.0, 1.0]), "integers"),
    (np.array([0, 32]), r"in \[0, 32\), got 32 at index 1"),
    (np.array([-1, 0]), "got -1 at index 0"),
    (np.zeros((2, 6), dtype=np.int64), "one pick per environment"),
])  # fmt: skip
def test_bad_picks_are_named(action, match):
    t = _task(2, [0, 1], **CHOICE)
    with pytest.raises(ValueError, match=match):
        t.step(action)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"n_candidates": 8}, "n_candidates is the number of picks of action_mode='choice'"),
    ({"decision_gate": 1.0}, "decision_gate says where a pick"),
    ({"action_mode": "choice", "decision_gate": 0.0}, "decision_gate must be None or a number from 0.001 to 100 m"),
    ({"action_mode": "choice", "n_candidates": 1}, "n_candidates must be None or an integer from 2 to 1,024, got 1"),
    ({"action_mode": "choice", "decision_lookahead": -1.0}, "decision_lookahead must be a number from 0 to 60 s"),
])  # fmt: skip
def test_choice_settings_are_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FormationTask(1, "realistic", **kwargs)


def test_the_gymnasium_env_passes_the_checker_and_reports_masks():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("NullSpaceFormation-v0", scenario="realistic", **CHOICE)
    assert env.action_space == spaces.Discrete(32)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert np.array_equal(info["action_mask"], env.unwrapped.action_masks())
    obs, r, term, trunc, info = env.step(0)
    assert info["action_mask"].dtype == bool and info["action_mask"].shape == (32,)


def test_the_vector_env_and_the_sb3_adapter_give_the_tasks_masks():
    pytest.importorskip("stable_baselines3")
    from nullspace_formation.frontends.sb3 import make_vec_env

    venv = gym.make_vec("NullSpaceFormation-v0", num_envs=4, vectorization_mode="vector_entry_point",
                        scenario="realistic", **CHOICE)  # fmt: skip
    obs, info = venv.reset(seed=0)
    assert venv.action_space == spaces.MultiDiscrete([32] * 4)
    assert np.array_equal(info["action_mask"], venv.unwrapped.action_masks())
    sb3 = make_vec_env(4, seed=0, scenario="realistic", **CHOICE)
    sb3.reset()
    for _ in range(60):
        masks = np.stack(sb3.env_method("action_masks"))
        assert np.array_equal(masks, sb3.task.action_masks())
        sb3.step(np.where(masks[:, 3], 3, 0))


def test_the_reference_frame_turns_every_vector_and_keeps_the_distances():
    """``observation_frame="reference"`` is the world's observation turned by the reference's heading, row by
    row, after steps and after resets of some environments (never turned twice); distances, so the gates,
    are unchanged."""
    from nullspace_formation.rl.frames import to_reference_frame, vector_columns
    from nullspace_formation.rl.observation import nearest_source_distance

    world = _task(6, range(6), residual_scale=1.0)
    ref = _task(6, range(6), residual_scale=1.0, observation_frame="reference")
    rng = np.random.default_rng(0)
    for k in range(40):
        a = rng.uniform(-1, 1, (6, 6))
        world.step(a)
        ref.step(a)
        if k == 20:
            for t in (world, ref):
                t.reset_envs(np.array([1, 4]), seeded_generators([100, 101], 2))
        turned = world.obs.copy()
        to_reference_frame(turned, 3, 4)
        np.testing.assert_allclose(ref.obs, turned, rtol=0, atol=1e-5)
        np.testing.assert_allclose(nearest_source_distance(ref.obs, 3, 4, 2.0), nearest_source_distance(world.obs, 3, 4, 2.0),
                                   rtol=1e-5, atol=1e-5)  # fmt: skip
    m = 3
    assert np.allclose(ref.obs[:, m + 4], 0, atol=1e-6) and np.all(ref.obs[:, m + 3] > 0)  # (|v_d|, 0)
    cols = vector_columns(3, 4)
    np.testing.assert_allclose(np.hypot(ref.obs[:, cols[:, 0]], ref.obs[:, cols[:, 1]]),
                               np.hypot(world.obs[:, cols[:, 0]], world.obs[:, cols[:, 1]]), rtol=1e-5, atol=1e-5)  # fmt: skip
    with pytest.raises(ValueError, match="observation_frame must be one of"):
        FormationTask(1, "realistic", observation_frame="robot")
