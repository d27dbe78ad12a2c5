"""research/choice_student.py, run as a process (the package never imports research/): a two-episode run with
an ensemble of two saves one student twice as wide that loads as a choice policy; a bad argument is named."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")

from nullspace_formation.tools.policy import read_choice_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "research" / "choice_student.py"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=ROOT)


def test_a_short_run_saves_an_ensemble_that_loads_as_a_policy(tmp_path):
    out = tmp_path / "student"
    r = run("--scenario", "random", "--episodes", "2", "--dagger-rounds", "0", "--ensemble", "2", "--net-arch", "8",
            "--epochs", "1", "--batch-size", "256", "--eval-episodes", "2", "--no-planner-rows", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert [row["policy"] for row in summary["rows"]] == ["paper's controller", "student, teacher"]
    assert summary["selected"] == "student, teacher"
    policy, meta = read_choice_policy(out / "choice_student.npz")
    # two members of one hidden layer of 8, saved side by side as one MLP: 16 hidden units, one logit per candidate
    assert [w.shape[1] for w, _ in policy.layers] == [16, len(policy.candidates)]
    assert policy.gate is None and meta["env_kwargs"]["action_mode"] == "residual"
    assert (out / "pairs.npz").is_file() and (out / "students").is_dir()


@pytest.mark.parametrize("args, named", [(["--ensemble", "0"], "--ensemble"),
                                         (["--teacher", "planner:samples=8"], "add fixed=1")])  # fmt: skip
def test_bad_arguments_are_named(tmp_path, args, named):
    r = run("--out", str(tmp_path / "student"), *args)
    assert r.returncode == 2 and named in r.stderr
    assert not (tmp_path / "student").exists()
