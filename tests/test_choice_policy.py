"""The choice policy (tools/choice_policy.py): one residual of a fixed table per step, by the largest logit of an
MLP, gated to steps near obstacles; saved as NAME.npz + NAME.json and scored by ``nsf score``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.rl.observation import nearest_source_distance
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.scenarios.family import load_any
from nullspace_formation.tools.choice_policy import ChoicePolicy, NearGate
from nullspace_formation.tools.cli import main
from nullspace_formation.tools.policy import make_policy, read_choice_policy, save_choice_policy

K, HIDDEN = 3, 8


def started_task(b: int = 6, scenario: str = "random", steps: int = 40) -> FormationTask:
    """``b`` episodes of the standard suite's scenario ``steps`` steps in, so that some robots have obstacles near and some not."""
    task = FormationTask(b, load_any(scenario), action_mode="residual", terminate_on_collision=False)
    task.reset_envs(np.arange(b), seeded_generators(list(range(100, 100 + b)), b))
    for _ in range(steps):
        task.step(np.zeros((b, task.action_size)))
    return task


def policy_for(task: FormationTask, bias=(0.0, 1.0, 0.5), out_scale: float = 0.0, gate: NearGate | None = None,
               seed: int = 0) -> ChoicePolicy:  # fmt: skip
    """A random MLP for ``task``'s observations; with ``out_scale`` 0 its logits are ``bias`` whatever it sees."""
    rng = np.random.default_rng(seed)
    d, a = task.obs.shape[1], task.action_size
    layers = [(rng.normal(size=(d, HIDDEN)), rng.normal(size=HIDDEN)),
              (out_scale * rng.normal(size=(HIDDEN, K)), np.asarray(bias, dtype=np.float64))]  # fmt: skip
    candidates = np.stack([np.zeros(a), np.full(a, 0.2), np.full(a, -0.2)])
    return ChoicePolicy(rng.normal(size=d), rng.uniform(0.5, 2.0, size=d), layers, candidates, gate)


def test_logits_are_the_mlp_of_the_normalised_observation():
    task = started_task()
    pol = policy_for(task, out_scale=1.0)
    (w0, b0), (w1, b1) = pol.layers
    x = (task.obs - pol.obs_mean) / pol.obs_scale
    want = np.tanh(x @ w0 + b0) @ w1 + b1
    np.testing.assert_allclose(pol.logits(task.obs), want, rtol=1e-12, atol=1e-12)  # float64, one formula
    act = pol(task.obs, task)
    np.testing.assert_array_equal(act, pol.candidates[want.argmax(1)])


def test_it_acts_only_where_the_gate_is_open_and_with_the_zero_residual_elsewhere():
    task = started_task()
    nearest = nearest_source_distance(task.obs, task.n, task.k_obs, 2.0).min(1)
    assert np.isfinite(nearest).all()
    distance = float(np.median(nearest))  # half the episodes near, half not
    pol = policy_for(task, gate=NearGate(distance, 2.0))
    open_ = nearest < distance
    assert 0 < open_.sum() < len(open_)
    np.testing.assert_array_equal(pol.pick(task.obs, task), np.where(open_, 1, -1))
    act = pol(task.obs, task)
    np.testing.assert_array_equal(act[open_], np.full((open_.sum(), task.action_size), 0.2))
    assert (act[~open_] == 0.0).all()


def test_save_and_load_act_bit_for_bit(tmp_path):
    task = started_task()
    pol = policy_for(task, out_scale=1.0, gate=NearGate(0.8, 1.5))
    path = tmp_path / "p.npz"
    save_choice_policy(pol, path, {"action_mode": "residual", "residual_scale": 1.0, "reward_weights": "ignored"},
                       {"trained": "a test"})  # fmt: skip
    meta = json.loads((tmp_path / "p.json").read_text())
    assert meta["policy_kind"] == "candidate_choice" and meta["near_gate"] == {"distance_m": 0.8, "ahead_s": 1.5}
    assert meta["observation_size"] == task.obs.shape[1] and meta["action_size"] == task.action_size
    back, _ = read_choice_policy(path)
    np.testing.assert_array_equal(back(task.obs, task), pol(task.obs, task))
    spec = make_policy(str(path))
    assert spec.name == "p" and spec.env_kwargs == {"action_mode": "residual", "residual_scale": 1.0}
    np.testing.assert_array_equal(spec.act(task.obs, task), pol(task.obs, task))


def score_rows(tmp_path, policy: ChoicePolicy) -> dict:
    path, out = tmp_path / "p.npz", tmp_path / "score.json"
    save_choice_policy(policy, path, {"action_mode": "residual"})
    assert main(["score", "--policy", str(path), "--suite", "standard", "--episodes", "3", "--out", str(out),
                 "--quiet"]) == 0  # fmt: skip
    return json.loads(out.read_text())


def test_scored_it_is_the_baseline_where_it_never_acts_and_differs_where_it_does(tmp_path):
    task = started_task()
    shut = score_rows(tmp_path, policy_for(task, gate=NearGate(1e-9, 0.0)))  # no robot is ever that near
    assert shut["policy_episodes"] == shut["baseline_episodes"]  # every metric of every episode, bit for bit
    zero = score_rows(tmp_path, policy_for(task, bias=(1.0, 0.0, 0.0)))  # always the zero residual
    assert zero["policy_episodes"] == zero["baseline_episodes"]
    acting = score_rows(tmp_path, policy_for(task))  # always +0.2 on every residual
    assert all(p["effort"] != b["effort"] for p, b in zip(acting["policy_episodes"], acting["baseline_episodes"],
                                                          strict=True))  # fmt: skip


@pytest.mark.parametrize(
    "damage, needles",
    [("missing_json", ["p.json", "missing", "choice_student.py"]),
     ("other_kind", ["p.json", "policy_kind", "candidate_choice"]),
     ("truncated_npz", ["p.npz", "not a readable .npz"]),
     ("npy_as_npz", ["p.npz", "not a readable .npz"]),
     ("missing_array", ["p.npz", "missing arrays", "candidates"]),
     ("layer_gap", ["p.npz", "layer_3_weight", "gap"]),
     ("nan_weights", ["p.npz", "NaN"]),
     ("bad_gate", ["p.json", "near_gate", "distance_m"]),
     ("boolean_gate", ["p.json", "near_gate"]),
     ("no_gate_key", ["p.json", "near_gate"]),
     ("json_other_n", ["p.json", "claims 64 observations and 8 actions"]),
     ("other_observation", ["p.npz", "observes 10 values", "the task gives"]),
     ("other_action", ["p.npz", "acts on 4", "takes 6"])],
)  # fmt: skip
def test_damaged_files_name_the_file_and_the_problem(tmp_path, capsys, damage, needles):
    task = started_task(b=1, steps=0)
    pol = policy_for(task, gate=NearGate(1.0, 2.0))
    if damage == "other_observation":  # a policy of another N or K: consistent files, the wrong suite
        d = 10
        pol = ChoicePolicy(np.zeros(d), np.ones(d), [(np.zeros((d, K)), np.zeros(K))], pol.candidates)
    elif damage == "other_action":
        pol = ChoicePolicy(pol.obs_mean, pol.obs_scale, pol.layers, pol.candidates[:, :4])
    path, js = tmp_path / "p.npz", tmp_path / "p.json"
    save_choice_policy(pol, path, {"action_mode": "residual"})
    meta = json.loads(js.read_text())
    if damage == "missing_json":
        js.unlink()
    elif damage == "other_kind":
        js.write_text(json.dumps(dict(meta, policy_kind="shared_agents")))
    elif damage == "truncated_npz":
        path.write_bytes(path.read_bytes()[:200])
    elif damage == "npy_as_npz":
        with open(path, "wb") as f:
            np.save(f, np.zeros(3))
    elif damage in ("missing_array", "layer_gap", "nan_weights"):
        arrays = pol.arrays()
        if damage == "missing_array":
            del arrays["candidates"]
        elif damage == "layer_gap":
            arrays["layer_3_weight"], arrays["layer_3_bias"] = np.zeros((K, K)), np.zeros(K)  # no layer_2
        else:
            arrays["layer_0_bias"] = np.where(np.arange(HIDDEN) == 3, np.nan, arrays["layer_0_bias"])
        with open(path, "wb") as f:
            np.savez(f, **arrays)
    elif damage == "bad_gate":
        js.write_text(json.dumps(dict(meta, near_gate={"distance_m": -1.0, "ahead_s": 2.0})))
    elif damage == "boolean_gate":
        js.write_text(json.dumps(dict(meta, near_gate={"distance_m": True, "ahead_s": 2.0})))
    elif damage == "no_gate_key":
        js.write_text(json.dumps({k: v for k, v in meta.items() if k != "near_gate"}))
    elif damage == "json_other_n":
        js.write_text(json.dumps(dict(meta, observation_size=64, action_size=8)))
    out = tmp_path / "s.json"
    assert main(["score", "--policy", str(path), "--suite", "standard", "--episodes", "1", "--out", str(out),
                 "--quiet"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert err.startswith("nsf score: error:")
    for needle in needles:
        assert needle in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    "make, needle",
    [(lambda: ChoicePolicy(np.zeros(4), np.ones(3), [(np.zeros((4, 2)), np.zeros(2))], np.zeros((2, 6))),
      "obs_mean"),
     (lambda: ChoicePolicy(np.zeros(4), np.ones(4), [(np.zeros((5, 2)), np.zeros(2))], np.zeros((2, 6))),
      "layer 0"),
     (lambda: ChoicePolicy(np.zeros(4), np.ones(4), [(np.zeros((4, 2)), np.zeros(2))], np.zeros((3, 6))),
      "one row per logit"),
     (lambda: NearGate(0.0, 1.0), "distance_m"),
     (lambda: save_choice_policy(ChoicePolicy(np.zeros(4), np.ones(4), [(np.zeros((4, 2)), np.zeros(2))],
                                              np.zeros((2, 6))), "p.zip", {}), "NAME.npz"),
     (lambda: NearGate(1.0, float("nan")), "ahead_s")],
)  # fmt: skip
def test_inconsistent_policies_are_refused_naming_the_part(make, needle):
    with pytest.raises(ValueError, match=needle):
        make()
