"""The choice-student scripts of baselines/: the ensemble's merge, the fine-tuning's copy of a student, and a
short fine-tuning run end to end (its outputs load as policies; bad arguments are named)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

th = pytest.importorskip("torch")

from nullspace_formation.tools.choice_policy import ChoicePolicy, NearGate  # noqa: E402
from nullspace_formation.tools.policy import read_choice_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STUDENT = ROOT / "baselines" / "choice_realistic" / "choice_realistic.npz"


def script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "baselines" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def random_policy(rng, sizes, gate=None) -> ChoicePolicy:
    layers = [(rng.normal(size=(a, b)), rng.normal(size=b)) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    return ChoicePolicy(rng.normal(size=sizes[0]), rng.uniform(0.5, 2, sizes[0]), layers,
                        rng.normal(size=(sizes[-1], 6)), gate)  # fmt: skip


@pytest.mark.parametrize("sizes", [(5, 4), (5, 7, 4), (5, 7, 6, 4)])
def test_ensemble_is_the_mean_of_its_members_logits(sizes):
    rng = np.random.default_rng(1)
    members = [random_policy(rng, sizes) for _ in range(3)]
    same = [ChoicePolicy(members[0].obs_mean, members[0].obs_scale, m.layers, members[0].candidates) for m in members]
    merged = ChoicePolicy(members[0].obs_mean, members[0].obs_scale, script("choice_student").mean_of(
        [m.layers for m in same]), members[0].candidates)  # fmt: skip
    x = rng.normal(size=(50, sizes[0]))
    # float64 throughout; the merged sums add the same terms in another order: a few ulps of O(10) logits
    np.testing.assert_allclose(merged.logits(x), np.mean([m.logits(x) for m in same], axis=0), rtol=0, atol=1e-12)
    widths = [w.shape[1] for w, _ in merged.layers]
    assert widths == [3 * s for s in sizes[1:-1]] + [sizes[-1]]  # M times as wide, the same logits


def test_the_fine_tuned_actor_starts_as_the_student():
    ft = script("choice_finetune")
    student = random_policy(np.random.default_rng(2), (9, 16, 16, 5), NearGate(1.0, 2.0))
    actor = ft.actor_of(student)
    x = np.random.default_rng(3).normal(size=(40, 9))
    with th.no_grad():
        got = actor(th.as_tensor(((x - student.obs_mean) / student.obs_scale).astype(np.float32))).numpy()
    # torch computes in float32: O(10) logits agree to about 1e-6 relative
    np.testing.assert_allclose(got, student.logits(x), rtol=1e-4, atol=1e-4)
    back = ft.policy_of(actor, student)
    for (w, b), (w0, b0) in zip(back.layers, student.layers, strict=True):  # the float32 copy, exactly
        assert np.array_equal(w, w0.astype(np.float32)) and np.array_equal(b, b0.astype(np.float32))


def run_finetune(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "baselines" / "choice_finetune.py"), "--student", str(STUDENT),
                           "--out", str(tmp_path / "ft"), *extra], capture_output=True, text=True, cwd=ROOT)  # fmt: skip


def test_a_short_fine_tuning_saves_policies_that_score(tmp_path):
    r = run_finetune(tmp_path, "--iterations", "2", "--envs", "4", "--eval-every", "1", "--critic-warmup", "1",
                     "--eval-episodes", "2", "--batch-size", "64", "--critic-batch-size", "512", "--replay-share", "0.5")  # fmt: skip
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "ft" / "summary.json").read_text())
    assert [row["policy"] for row in summary["rows"]] == ["paper's controller", "student (start)", "iteration 1",
                                                          "iteration 2"]  # fmt: skip
    assert sum(bool(row.get("selected")) for row in summary["rows"]) == 1
    for path in (tmp_path / "ft" / "choice_finetuned.npz", tmp_path / "ft" / "iterations" / "2.npz"):
        policy, meta = read_choice_policy(path)
        assert policy.gate == NearGate(1.0, 2.0) and meta["env_kwargs"]["residual_scale"] == 1.0
    # the first iteration fits the value only (--critic-warmup 1): its policy is the student's float32 copy;
    # the second updates the actor too
    start = read_choice_policy(STUDENT)[0]
    first, second = (read_choice_policy(tmp_path / "ft" / "iterations" / f"{i}.npz")[0] for i in (1, 2))
    assert all(np.array_equal(w, w0.astype(np.float32)) for (w, _), (w0, _) in zip(first.layers, start.layers, strict=True))
    assert not np.array_equal(second.layers[-1][0], start.layers[-1][0].astype(np.float32))


@pytest.mark.parametrize("args, named", [(["--gamma", "0"], "--gamma"), (["--temperature", "-1"], "--temperature"),
                                         (["--seeds", "1000000:8"], "validation seeds"), (["--replay-share", "1"], "--replay-share"),
                                         (["--student", "missing.npz"], "--student"),
                                         (["--scenario", "no_such_scenario"], "--scenario no_such_scenario")])  # fmt: skip
def test_bad_arguments_are_named(tmp_path, monkeypatch, capsys, args, named):
    monkeypatch.setattr(sys, "argv", ["choice_finetune.py", "--student", str(STUDENT), "--out", str(tmp_path / "ft"), *args])
    with pytest.raises(SystemExit) as exit_:
        script("choice_finetune").main()
    assert exit_.value.code == 2 and named in capsys.readouterr().err
    assert not (tmp_path / "ft").exists()


def test_replayed_seeds_are_the_newest_collided_and_leave_the_pool():
    ft = script("choice_finetune")
    pool = [7, 3, 9, 5]
    seeds, next_seed = ft.draw_seeds(pool, 100, 6, 0.5)
    assert seeds == [3, 9, 5, 100, 101, 102] and next_seed == 103 and pool == [7]
    seeds, next_seed = ft.draw_seeds(pool, next_seed, 6, 0.5)  # fewer collided seeds than the share: fresh ones
    assert seeds == [7, 103, 104, 105, 106, 107] and next_seed == 108 and pool == []
    assert ft.draw_seeds([1, 2], 10, 4, 0.0) == ([10, 11, 12, 13], 14)
    assert ft.draw_seeds([1, 2, 3], 10, 3, 0.9) == ([2, 3, 10], 11)  # floor(2.7): a fresh seed is always left


def test_the_pool_keeps_the_newest_collided_seeds():
    ft = script("choice_finetune")
    pool = [1, 2]
    ft.remember_collided(pool, [5, 6, 7, 8], np.array([True, False, True, True]), 4)
    assert pool == [2, 5, 7, 8]
    ft.remember_collided(pool, [9], np.array([False]), 4)
    assert pool == [2, 5, 7, 8]
