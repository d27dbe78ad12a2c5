"""A choice policy that searches (tools/choice_search.py): its M best-ranked candidates rolled out with the
observed planner's model at the gated steps, the cheapest acted on; ``--policy PATH.npz:search=M``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_choice_policy import K, policy_for, started_task
from test_planner import step_cost

from nullspace_formation.tools.choice_policy import NearGate
from nullspace_formation.tools.choice_search import ChoiceSearch, SearchSettings, parse_search_options
from nullspace_formation.tools.cli import main
from nullspace_formation.tools.planner import Planner, PlannerSettings
from nullspace_formation.tools.policy import make_policy, save_choice_policy

HORIZON = 6  # short rollouts keep the tests fast; the search is the same at any horizon


def test_one_candidate_is_the_choice_policy_itself():
    gate = NearGate(2.7, 2.0)
    pol = policy_for(started_task(), bias=(0.0, 0.0, 0.0), out_scale=3.0, gate=gate, seed=1)  # picks vary
    search = ChoiceSearch(pol, SearchSettings(candidates=1, horizon=HORIZON))
    task = started_task()
    picks, gated, rolled = set(), 0, 0
    for _ in range(8):
        want = pol(task.obs, task)
        np.testing.assert_array_equal(search(task.obs, task), want)
        picks |= set(pol.pick(task.obs, task).tolist())
        g = int(gate.open(task.obs, task).sum())
        gated += g
        rolled += (1 << (g - 1).bit_length()) if g else 0  # the gated ones alone, in a power-of-two rollout task
        task.step(want)
    assert -1 in picks and len(picks) >= 3  # the gate shut somewhere, and it acted with more than one candidate
    assert search.stats["gated"] == gated
    assert search.stats["control_steps"] == 8 and search.stats["env_steps"] == rolled * HORIZON


def test_every_candidate_is_the_observed_planners_cheapest_at_the_gated_steps():
    """With M = K the ranking cannot matter: at the gated steps the action is the candidate the observed model
    costs least (the fixed planner would act on their MPPI-weighted mean instead)."""
    gate = NearGate(2.7, 2.0)
    pol = policy_for(started_task(), out_scale=3.0, gate=gate)
    search = ChoiceSearch(pol, SearchSettings(candidates=K, horizon=HORIZON))
    model = Planner(PlannerSettings(samples=K, horizon=HORIZON, observed=1))
    task = started_task()
    acted = 0
    for _ in range(8):
        cost = model.held_costs(task, np.repeat(pol.candidates[None], task.num_envs, axis=0))
        want = np.where(gate.open(task.obs, task)[:, None], pol.candidates[cost.argmin(1)], 0.0)
        got = search(task.obs, task)
        np.testing.assert_array_equal(got, want)
        acted += int((got != 0).any(1).sum())
        task.step(got)
    assert acted > 0  # the gate opened and the search acted
    assert 0 < search.stats["gated"] < 8 * task.num_envs


def test_the_search_departs_from_the_ranking_where_the_model_says_so():
    """M = 2 of a policy that always ranks +0.2 first and 0 second: the action is whichever of the two the
    model costs less, so it is the ranking's first only where that one is the cheaper."""
    pol = policy_for(started_task(), bias=(0.5, 1.0, 0.0))
    search = ChoiceSearch(pol, SearchSettings(candidates=2, horizon=HORIZON))
    model = Planner(PlannerSettings(samples=2, horizon=HORIZON, observed=1))
    task = started_task()
    chose_first = []
    for _ in range(6):
        two = np.repeat(pol.candidates[None, [1, 0]], task.num_envs, axis=0)
        cost = model.held_costs(task, two)
        got = search(task.obs, task)
        first = cost[:, 0] <= cost[:, 1]
        np.testing.assert_array_equal(got, np.where(first[:, None], pol.candidates[1], pol.candidates[0]))
        chose_first += first.tolist()
        task.step(got)
    assert 0 < sum(chose_first) < len(chose_first)  # both happened: the test can tell a search from a ranking


def test_held_costs_are_each_environments_own_future():
    """Environment b's residual k is costed by its own future: the task stepped for real under it, held."""
    model = Planner(PlannerSettings(samples=2, horizon=HORIZON))
    task = started_task()
    residuals = np.random.default_rng(3).uniform(-0.6, 0.6, size=(task.num_envs, 2, task.action_size))
    cost = model.held_costs(task, residuals)
    for k in range(2):
        twin = started_task()  # the same state
        want = np.zeros(task.num_envs)
        for _ in range(HORIZON):
            twin.step(residuals[:, k])
            want += step_cost(twin, model.settings)
        # the rollouts are the task bit for bit (tests/test_planner.py); only the order of the sums differs
        np.testing.assert_allclose(cost[:, k], want / HORIZON, rtol=1e-12, atol=1e-15)
    assert len(set(cost[:, 0].tolist())) == task.num_envs  # each environment its own residual and cost
    with pytest.raises(ValueError, match=r"held_costs: residuals \(6, 3, 6\), expected .* \(6, 2, 6\)"):
        model.held_costs(task, np.zeros((6, 3, 6)))


def test_the_spec_loads_scores_and_names_it(tmp_path):
    task = started_task()
    pol = policy_for(task, out_scale=3.0, gate=NearGate(2.7, 2.0))
    path = tmp_path / "p.npz"
    save_choice_policy(pol, path, {"action_mode": "residual"})
    spec = make_policy(f"{path}:search=2,horizon={HORIZON}")
    assert spec.name == f"p:search=2,horizon={HORIZON}" and spec.env_kwargs == {"action_mode": "residual"}
    assert make_policy(f"{path}:search=2,track=10").name == "p:search=2"  # the defaults left out
    out = tmp_path / "score.json"
    assert main(["score", "--policy", f"{path}:search=2,horizon={HORIZON}", "--suite", "standard", "--episodes", "3",
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    card = json.loads(out.read_text())
    assert card["policy"] == f"p:search=2,horizon={HORIZON}" and len(card["policy_episodes"]) == 3
    assert parse_search_options("search=3,track=5,horizon=7") == SearchSettings(candidates=3, horizon=7, track=5)


@pytest.mark.parametrize(
    "suffix, error, needle",
    [("search=0", ValueError, "option search=0: must be an integer >= 1"),
     ("search=4", ValueError, "search=4: the policy has only 3 candidates"),
     ("search=two", ValueError, "search='two': not an integer"),
     ("horizon=5", ValueError, "search=M"),
     ("search=2,search=3", ValueError, "search is given twice"),
     ("search=2,depth=3", ValueError, "'depth=3'"),
     ("search=2,horizon=0", ValueError, "option horizon=0: must be an integer >= 1")],
)
def test_bad_options_are_named(tmp_path, suffix, error, needle):
    path = tmp_path / "p.npz"
    save_choice_policy(policy_for(started_task()), path, {"action_mode": "residual"})
    with pytest.raises(error, match=needle.replace("(", r"\(").replace("[", r"\[")):
        make_policy(f"{path}:{suffix}")


def test_a_search_of_another_kind_of_file_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.npz: no such policy file"):
        make_policy(str(tmp_path / "nothing.npz") + ":search=2")
    # a .zip may be a choice-mode model, which searches: a missing one is missing, a residual one is refused
    with pytest.raises(FileNotFoundError, match="model.zip: no such policy file"):
        make_policy(str(tmp_path / "model.zip") + ":search=2")
    with pytest.raises(ValueError, match="PATH.zip:search=M"):
        make_policy(str(tmp_path / "model.pt") + ":search=2")
    pytest.importorskip("stable_baselines3")
    residual = Path(__file__).resolve().parents[1] / "baselines" / "ppo_realistic" / "ppo_realistic.zip"
    with pytest.raises(ValueError, match="searches the picks of a choice policy; this model acts in 'residual' mode"):
        make_policy(f"{residual}:search=2")


def test_search_prior_script_compares_the_learned_and_a_random_ranking(tmp_path):
    """``research/search_prior.py`` end to end on two episodes, run as a process (the package never imports
    research/): one row per M and ranking, and with every candidate searched the ranking does not matter."""
    root = Path(__file__).resolve().parents[1]
    pol = policy_for(started_task(), out_scale=3.0, gate=NearGate(2.7, 2.0))
    saved = tmp_path / "p.npz"
    save_choice_policy(pol, saved, {"action_mode": "residual"})
    out = tmp_path / "prior.json"
    r = subprocess.run([sys.executable, str(root / "research" / "search_prior.py"), "--policy", str(saved), "--suite",
                        "standard", "--seeds", "500000:2", "--search", "1", str(K), "--out", str(out)],
                       capture_output=True, text=True, cwd=root)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = json.loads(out.read_text())["rows"]
    assert [(r["search"], r["ranking"]) for r in rows] == [(1, "learned"), (1, "random"), (K, "learned"), (K, "random")]
    assert all(0 <= r["collisions"] <= 1 and 0 <= r["success"] <= 1 and 0 < r["gated_share"] <= 1 for r in rows)
    # with every candidate searched, the ranking cannot matter: the same actions, the same episodes
    assert {k: v for k, v in rows[2].items() if k not in ("ranking", "wall_s")} == {
        k: v for k, v in rows[3].items() if k not in ("ranking", "wall_s")}
