"""The learning curve of training episodes (tools/curve.py): every way in records the scorer's numbers.

The key test: played by the analytical controller (zero residuals) on the scorer's seeds, the episodes a
:class:`LearningCurve` records through each front end (the native vector env in its three autoreset modes,
gymnasium's ``SyncVectorEnv``, the SB3 adapter's step observer) have the scorer's return, collision and success
rates for those seeds.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID
from gymnasium.vector import AutoresetMode

from nullspace_formation.tools.curve import COLUMNS, LearningCurve, RecordLearningCurve, episode_outcome
from nullspace_formation.tools.policy import make_policy
from nullspace_formation.tools.scoring import VALIDATION_SEED_START, SuiteEntry, run_episodes

B, HORIZON = 4, 500  # the random family's 500 steps: the scorer's episodes run the scenario's horizon
SEED = VALIDATION_SEED_START + 40  # seeds with collisions and successes among the four episodes


@pytest.fixture(scope="module")
def scored_rows() -> list[dict[str, float]]:
    return run_episodes(SuiteEntry("random"), [SEED + i for i in range(B)], make_policy("baseline"))


@pytest.fixture(scope="module")
def scored(scored_rows) -> dict[str, float]:
    means = {k: float(np.mean([r[k] for r in scored_rows])) for k in ("return", "collided", "success")}
    assert 0 < means["collided"] < 1 or 0 < means["success"] < 1  # the comparison tells outcomes apart
    return means


def _play(env, steps: int, reset_mask_mode: bool = False) -> None:
    env.reset(seed=SEED)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(zero)
        if reset_mask_mode and (term | trunc).any():
            env.reset(options={"reset_mask": term | trunc})


def _check(curve: LearningCurve, scored: dict[str, float]) -> None:
    row = curve.rows[0]
    assert row["env_steps"] == B * HORIZON and row["episodes"] == B
    assert row["return"] == pytest.approx(scored["return"], rel=1e-12)  # the terms' sum, not the kernel's
    assert row["collision_rate"] == scored["collided"] and row["success_rate"] == scored["success"]


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_the_native_vector_env_records_the_scorers_numbers(mode, scored):
    venv = gym.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point", autoreset_mode=mode,
                        terminate_on_collision=False)  # fmt: skip
    lines: list[str] = []
    curve = LearningCurve(every=B * HORIZON, out=lines.append, count_first_episodes=True)
    # two episodes each: the autoreset steps (NEXT_STEP) and the masked resets (DISABLED) are not counted
    _play(RecordLearningCurve(venv, curve), 2 * HORIZON + 1, reset_mask_mode=mode is AutoresetMode.DISABLED)
    _check(curve, scored)
    assert len(curve.rows) == 2 and curve.rows[1]["episodes"] == B and len(lines) == 2
    assert lines[0].startswith(f"env steps {B * HORIZON:>10,} | episodes     {B}")


def test_a_sync_vector_env_of_single_envs_with_reward_wrappers_records_the_env_rewards(scored):
    def make():
        return gym.wrappers.TransformReward(gym.make(ENV_ID, terminate_on_collision=False), lambda r: 1e3 * r)

    venv = gym.vector.SyncVectorEnv([make] * B, autoreset_mode=AutoresetMode.SAME_STEP)
    curve = LearningCurve(every=B * HORIZON, out=None, count_first_episodes=True)
    _play(RecordLearningCurve(venv, curve), HORIZON)
    _check(curve, scored)


def test_the_sb3_adapters_step_observer_records_the_scorers_numbers(scored):
    pytest.importorskip("stable_baselines3")
    from nullspace_formation.frontends.sb3 import make_vec_env

    venv = make_vec_env(B, seed=SEED, terminate_on_collision=False)
    curve = LearningCurve(every=B * HORIZON, out=None, count_first_episodes=True)
    venv.add_step_observer(curve.observe, on_reset=curve.reset)
    venv.reset()
    for _ in range(HORIZON):
        venv.step(np.zeros((B, 6), dtype=np.float32))
    _check(curve, scored)
    with pytest.raises(TypeError, match="observer must be callable"):
        venv.add_step_observer("curve")


def test_the_outcome_of_a_whole_episode_is_the_scorers(scored_rows):
    """``episode_outcome`` (for libraries that hand over whole episodes, RLlib's callback) from the infos."""
    venv = gym.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point", terminate_on_collision=False)
    venv.reset(seed=SEED)
    zero = np.zeros(venv.action_space.shape, dtype=np.float32)
    infos = [venv.step(zero)[4] for _ in range(HORIZON)]
    for i, row in enumerate(scored_rows):
        collided, success = episode_outcome(np.array([f["collision"][i] for f in infos]),
                                            np.array([f["shape_error"][i] for f in infos]),
                                            np.array([f["posture_error"][i] for f in infos]))  # fmt: skip
        assert (float(collided), float(success)) == (row["collided"], row["success"])


def test_the_table_compares_the_first_row_with_the_last():
    curve = LearningCurve(every=2, dt=0.1, out=None, count_first_episodes=True)
    ones, no = np.ones(2), np.zeros(2, dtype=bool)
    zeros_qf, zeros_qp = np.zeros((2, 3)), np.zeros((2, 3))
    curve.record(-ones, no, zeros_qf, zeros_qp, ended=np.array([True, False]))  # a success, return -1
    curve.record(-ones, no, zeros_qf, zeros_qp, ended=no)  # no episode ends in this row
    curve.record(-ones, ~no, zeros_qf, zeros_qp, ended=np.array([False, True]))  # a collision, return -3
    assert [r["episodes"] for r in curve.rows] == [1, 0, 1]
    assert list(curve.rows[0]) == list(COLUMNS)
    table = curve.table()
    assert "| 4 | 0 | - | - | - |" in table
    assert "first -> last row: return -1.0 -> -3.0, collision rate 0.000 -> 1.000, success rate 1.000 -> 0.000" in table


def test_the_first_episode_of_each_environment_is_left_out_unless_asked_for():
    """By default the curve starts with each environment's second episode (the first is the staggered one), and
    a seeded reset starts first episodes again."""
    venv = gym.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point", max_episode_steps=10,
                        stagger_episodes=True, terminate_on_collision=False)  # fmt: skip
    curve = LearningCurve(every=B * 10, out=None)
    env = RecordLearningCurve(venv, curve)
    _play(env, 22)  # each environment ends its cut-short first episode and its second within 21 steps
    assert sum(r["episodes"] for r in curve.rows) == B
    _play(env, 11)  # reset(seed=...): first episodes again, then a 10-step one may not have ended
    assert sum(r["episodes"] for r in curve.rows) == B


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="every must be an integer >= 1"):
        LearningCurve(every=0)
    with pytest.raises(ValueError, match="dt must be a number > 0"):
        LearningCurve(every=10, dt=0)
    def step(curve, b):
        curve.record(np.zeros(b), np.zeros(b, dtype=bool), np.zeros((b, 3)), np.zeros((b, 3)), np.zeros(b, dtype=bool))

    with pytest.raises(ValueError, match="the env's step is unknown"):
        step(LearningCurve(every=10, out=None), 2)
    with pytest.raises(ValueError, match=r"every \(4\) must be at least the number of environments \(8\)"):
        step(LearningCurve(every=4, dt=0.1, out=None), 8)
    curve = LearningCurve(every=10, dt=0.1, out=None)
    step(curve, 2)
    with pytest.raises(ValueError, match="records 2 environments, got a step of 3"):
        step(curve, 3)
    with pytest.raises(ValueError, match="this curve's dt is 0.1 s, the env's 0.05 s"):
        curve.use_dt(0.05)
    with pytest.raises(TypeError, match="RecordLearningCurve records NullSpaceFormation vector envs"):
        RecordLearningCurve(gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="sync"), curve)


def test_a_reset_of_the_sb3_adapter_cuts_the_curves_episode():
    """An episode that ``reset()`` cuts short is not merged into the next one (``on_reset=curve.reset``)."""
    pytest.importorskip("stable_baselines3")
    from nullspace_formation.frontends.sb3 import make_vec_env

    def returns_seen(reset_after: int) -> list[float]:
        venv = make_vec_env(1, seed=SEED, max_episode_steps=20, terminate_on_collision=False)
        curve = LearningCurve(every=1, out=None, count_first_episodes=True)
        venv.add_step_observer(curve.observe, on_reset=curve.reset)
        venv.reset()
        for _ in range(reset_after):
            venv.step(np.zeros((1, 6), dtype=np.float32))
        venv.seed(SEED)
        venv.reset()  # seeded again: the same 20-step episode whatever came before
        for _ in range(20):
            venv.step(np.zeros((1, 6), dtype=np.float32))
        return [r["return"] for r in curve.rows if r["episodes"]]

    assert returns_seen(10) == returns_seen(0) and len(returns_seen(0)) == 1
    with pytest.raises(TypeError, match="on_reset must be callable or None"):
        make_vec_env(1).add_step_observer(print, on_reset="reset")
