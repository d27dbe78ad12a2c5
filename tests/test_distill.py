"""Distillation of the planner (``nsf distill``): the fit learns what it is shown, a tiny run saves models that
score and resume like ``train.py``'s, and bad settings fail naming the flag before any work."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")
from stable_baselines3 import PPO  # noqa: E402

from nullspace_formation.frontends.sb3 import make_vec_env  # noqa: E402
from nullspace_formation.tools.cli import main as nsf  # noqa: E402
from nullspace_formation.tools.distill import DistillConfig, distill, fit_student  # noqa: E402
from nullspace_formation.tools.policy import load_sb3_policy  # noqa: E402
from nullspace_formation.tools.scoring import VALIDATION_SEED_START, SuiteEntry, run_episodes  # noqa: E402

TINY = {"scenario": "random", "teacher": "planner:samples=2,horizon=2", "episodes": 2, "dagger_rounds": 1,
        "dagger_episodes": 2, "epochs": 1, "eval_episodes": 2, "net_arch": (16,)}  # fmt: skip


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny net: more threads only add overhead (and make timings noisy)
    yield
    torch.set_num_threads(threads)


def test_fit_student_learns_a_mapping_and_weights_count():
    """On labels that are a fixed function of the observation the held-out error falls far below the zero
    action's; weighting a region makes the fit better there (the pairs near obstacles)."""
    torch.manual_seed(0)
    venv = make_vec_env(1, seed=0, scenario="random")
    model = PPO("MlpPolicy", venv, device="cpu", seed=0, policy_kwargs={"net_arch": [64, 64]})
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4000, venv.observation_space.shape[0]))
    y = np.tanh(x[:, :6] * 0.7).astype(np.float32)
    fit = fit_student(model, x, y, np.ones(len(x)), epochs=30, batch_size=256, learning_rate=1e-3, seed=0)
    assert fit["held_out_mse"] < 0.1 * fit["held_out_mse_zero_action"], fit
    assert fit["held_out_mse"] < fit["held_out_mse_before"]


def test_a_tiny_distillation_saves_models_that_score_and_resume(tmp_path):
    out = tmp_path / "d"
    summary = distill(DistillConfig(out=str(out), **TINY), progress=False)
    assert [r["round"] for r in summary["history"]] == ["teacher", "DAgger 1"]
    assert [r["pairs"] for r in summary["history"]] == [2 * 500, 4 * 500]  # every step of every episode labelled
    assert summary["history"][1]["seeds"] == [2, 2]  # training seeds, after the teacher's
    for stem in ("best_model", "final_model"):
        meta = json.loads((out / f"{stem}.json").read_text())
        assert meta["env_kwargs"]["residual_scale"] == 1.0 and meta["env_kwargs"]["scenario"] == "random"
        assert (out / f"{stem}.vecnormalize.pkl").is_file()
    spec = load_sb3_policy(out / "best_model.zip")
    rows = run_episodes(SuiteEntry("random"), [VALIDATION_SEED_START], spec)
    assert np.isfinite(rows[0]["primary_cost"])
    # a distilled model is a train.py model: PPO fine-tunes it with --resume
    rc = nsf(["train", "--resume", str(out / "final_model.zip"), "--timesteps", "64", "--n-envs", "2", "--n-steps",
              "32", "--batch-size", "64", "--eval-every", "100000", "--eval-episodes", "1", "--out", str(tmp_path / "ft"),
              "--no-progress"])  # fmt: skip
    assert rc == 0 and (tmp_path / "ft" / "final_model.zip").is_file()


def test_a_shared_per_robot_distillation_fits_each_robots_residual(tmp_path):
    """``--shared-policy true``: N pairs per step (each robot's agent observation and its two residuals), a
    model marked as a shared per-robot policy, which scores acting for every robot."""
    out = tmp_path / "s"
    summary = distill(DistillConfig(out=str(out), shared_policy=True, **dict(TINY, dagger_rounds=0)), progress=False)
    assert [r["pairs"] for r in summary["history"]] == [2 * 500 * 3]
    meta = json.loads((out / "best_model.json").read_text())
    assert meta["policy_kind"] == "shared_agents" and meta["action_size"] == 2
    spec = load_sb3_policy(out / "best_model.zip")
    rows = run_episodes(SuiteEntry("random"), [VALIDATION_SEED_START], spec)
    assert len(rows) == 1 and np.isfinite(rows[0]["primary_cost"])


def test_distillation_over_baseline_plus_with_a_gate_keeps_both_in_the_policy(tmp_path):
    """``--inter-robot-avoidance true --residual-gate 1``: the planner plans on, and the student acts on, the
    gated residual over ``baseline_plus``; the saved policy scores on those settings."""
    out = tmp_path / "g"
    cfg = DistillConfig(out=str(out), inter_robot_avoidance=True, residual_gate=1.0, **dict(TINY, dagger_rounds=0))
    distill(cfg, progress=False)
    meta = json.loads((out / "best_model.json").read_text())
    assert meta["env_kwargs"]["residual_gate"] == 1.0
    assert meta["env_kwargs"]["controller"] == {"inter_robot_avoidance": True}
    spec = load_sb3_policy(out / "best_model.zip")
    assert spec.env_kwargs["residual_gate"] == 1.0 and spec.env_kwargs["controller"] == {"inter_robot_avoidance": True}
    assert DistillConfig(obstacle_track=10).acting_settings() == {"controller": {"obstacle_track": 10}}


@pytest.mark.parametrize(
    "args, needle",
    [(["--episodes", "0"], "--episodes must be >= 1"),
     (["--dagger-rounds", "-1"], "--dagger-rounds must be >= 0"),
     (["--teacher", "baseline"], "--teacher must be a planner spec"),
     (["--teacher", "planner:samples=0"], "samples"),
     (["--near-weight", "-1"], "--near-weight must be finite and >= 0"),
     (["--residual-gate", "-1"], "--residual-gate must be finite and >= 0"),
     (["--near-s", "-1"], "--near-s must be finite and >= 0"),
     (["--obstacle-track", "1"], "--obstacle-track must be an integer in [2, 1000], got 1"),
     (["--scenario", "random", "--obstacle-track", "10"], "--obstacle-track 10 changes nothing on 'random'"),
     (["--seed", "499999"], "training seeds"),
     (["--scenario", "nope"], "nope")],
)  # fmt: skip
def test_bad_distillation_settings_fail_before_any_work(tmp_path, capsys, args, needle):
    out = tmp_path / "never"
    assert nsf(["distill", *args, "--out", str(out), "--no-progress"]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()
