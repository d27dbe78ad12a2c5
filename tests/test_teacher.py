"""The teacher start of a choice policy (tools/teacher.py) and ``train.py --action-mode choice --init-from
planner`` end to end: the rounds, their files, resuming across the phases, the saved policy scoring alone and
searching."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("sb3_contrib")

from nullspace_formation.tools.policy import make_policy  # noqa: E402
from nullspace_formation.tools.scoring import SuiteEntry, run_episodes  # noqa: E402
from nullspace_formation.tools.teacher import REGRET_CLIP, collect, teacher_targets  # noqa: E402
from nullspace_formation.tools.training import TrainConfig, train  # noqa: E402

CHOICE = {"scenario": "realistic", "action_mode": "choice", "residual_scale": 1.0, "decision_gate": 1.0}
TINY = {**CHOICE, "init_from": "planner", "teacher_episodes": 3, "dagger_rounds": 1, "dagger_episodes": 2,
        "bc_epochs": 2, "timesteps": 1024, "n_envs": 8, "n_steps": 64, "batch_size": 256, "n_epochs": 1,
        "eval_every": 100_000, "eval_episodes": 2, "eval_search": 2, "checkpoint_every": 100_000,
        "net_arch": (32, 32)}  # fmt: skip


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_teacher_targets_weigh_the_cheap_candidates_and_clip_the_regret():
    costs = np.array([[1.0, 1.05, 40.0, np.inf]])
    w, regret = teacher_targets(costs, temperature=0.05)
    assert w.sum() == pytest.approx(1.0) and w[0, 0] > w[0, 1] > w[0, 2] and w[0, 3] == 0.0
    np.testing.assert_allclose(regret, [[0.0, 0.05, REGRET_CLIP, REGRET_CLIP]])


def test_collect_labels_the_decisions_with_the_costs_of_every_candidate():
    kw = {k: v for k, v in CHOICE.items()}
    pairs, stats = collect(kw, [7, 8], gamma=0.98, student=None)
    assert stats["episodes"] == 2
    assert len(pairs.obs) == len(pairs.costs) > 0 and pairs.costs.shape[1] == 32
    assert np.isfinite(pairs.costs).all()  # the teacher costs all C
    # value samples: the decisions and a share of the other steps, none in the last 3 / (1 - gamma) = 150 steps
    assert len(pairs.value_obs) == len(pairs.value_returns) > 0
    assert np.all(pairs.value_returns <= 0)  # costs: returns are <= 0
    # a student's search of M costs M candidates per decision, the others unknown
    pairs2, _ = collect(kw, [7], gamma=0.98, student=lambda obs: np.zeros((len(obs), 32)), search=3)
    assert np.all(np.isfinite(pairs2.costs).sum(1) == 3)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("choice")
    cfg = TrainConfig(out=str(out), **TINY)
    summary = train(cfg, progress=False, command="train.py --tiny")
    return cfg, out, summary


def test_the_rounds_are_saved_logged_and_validated(run):
    cfg, out, summary = run
    log = json.loads((out / "teacher" / "log.json").read_text())
    assert [r["round"] for r in log["rounds"]] == [0, 1]
    for r in log["rounds"]:
        assert {"success_rate", "collision_rate", "search_success_rate", "search_collision_rate"} <= set(r)
        assert (out / "teacher" / f"round_{r['round']}.zip").is_file()
    assert summary["teacher_rounds"] == log["rounds"]
    meta = json.loads((out / "final_model.json").read_text())
    assert meta["algorithm"] == "MaskablePPO" and meta["command"] == "train.py --tiny"
    assert meta["env_kwargs"]["action_mode"] == "choice" and meta["action_size"] == 32


def test_the_trained_choice_policy_scores_alone_and_searching(run):
    cfg, out, _ = run
    entry = SuiteEntry("realistic", None, None)
    for spec in (str(out / "final_model.zip"), f"{out / 'final_model.zip'}:search=2"):
        pol = make_policy(spec)
        assert pol.env_kwargs["action_mode"] == "choice" and pol.env_kwargs["decision_gate"] == 1.0
        rows = run_episodes(entry, [1_000_000], pol)
        assert rows and np.isfinite(rows[0]["primary_cost"])


def test_a_second_run_resumes_the_teacher_rounds_instead_of_redoing_them(run):
    cfg, out, first = run
    pairs = out / "teacher" / "pairs_0.npz"
    stamp = pairs.stat().st_mtime_ns
    again = train(TrainConfig(out=str(out), **TINY), progress=False, command="train.py --tiny")
    assert pairs.stat().st_mtime_ns == stamp  # loaded, not collected again
    assert [r["round"] for r in again["teacher_rounds"]] == [0, 1]
    assert again["teacher_rounds"][1]["decisions"] == first["teacher_rounds"][1]["decisions"]


def test_choice_settings_need_the_choice_mode():
    """The defaults are the choice recipe; a choice-mode setting given to another mode is named, and so is a
    teacher start without a decision gate."""
    TrainConfig().validate()
    residual = {"action_mode": "residual", "init_from": "none"}
    TrainConfig(**residual).validate(given={"action_mode", "init_from"})  # the choice defaults stay unused
    with pytest.raises(ValueError, match="--decision-gate: settings of --action-mode choice"):
        TrainConfig(**residual, decision_gate=2.0).validate(given={"decision_gate"})
    with pytest.raises(ValueError, match="--init-from planner starts a choice policy"):
        TrainConfig(action_mode="residual").validate()
    with pytest.raises(ValueError, match="--init-from planner labels the decisions"):
        TrainConfig(decision_gate=0.0).validate()
    with pytest.raises(ValueError, match="--init-from must be planner"):
        TrainConfig(init_from="expert").validate()


def test_a_missing_round_is_redone_with_every_round_after_it(run, tmp_path):
    """A round's files gone: that round and every later one are labelled and fitted again (they were fitted on
    it); the rounds before it are loaded."""
    import shutil

    cfg, out, first = run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / "teacher" / "round_0.zip").unlink()
    stamp = (copy / "teacher" / "pairs_1.npz").stat().st_mtime_ns
    again = train(TrainConfig(**{**TINY, "out": str(copy)}), progress=False, command="train.py --tiny")
    assert [r["round"] for r in again["teacher_rounds"]] == [0, 1]
    assert (copy / "teacher" / "round_0.zip").is_file()
    assert (copy / "teacher" / "pairs_1.npz").stat().st_mtime_ns != stamp  # round 1 labelled again


def test_a_choice_checkpoint_resumes(run, tmp_path):
    """A choice run's checkpoint resumes as a MaskablePPO on the semi-MDP, with the checkpoint's settings."""
    cfg, out, _ = run
    ckpt = out / "final_model.zip"
    resumed = train(TrainConfig(**{**TINY, "out": str(tmp_path / "more"), "resume": str(ckpt), "timesteps": 512}),
                    progress=False, given={"timesteps", "resume", "out"})  # fmt: skip
    meta = json.loads((tmp_path / "more" / "final_model.json").read_text())
    assert meta["algorithm"] == "MaskablePPO" and meta["env_kwargs"]["action_mode"] == "choice"
    assert resumed["timesteps"] > first_steps(out)


def first_steps(out) -> int:
    return json.loads((out / "final_model.json").read_text())["timesteps"]
