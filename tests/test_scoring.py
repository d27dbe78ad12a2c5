"""Scoring (issue 4): the paired bootstrap on synthetic data, verdicts, pairing checks, ``nsf score`` end to end
(``zero`` scores exactly as ``baseline``; ``random`` does not), bad inputs, and the seed ranges."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from nullspace_formation.rl.observation import obs_size
from nullspace_formation.scenarios import batching
from nullspace_formation.scenarios.scenario import load
from nullspace_formation.sim import core
from nullspace_formation.tools.cli import main
from nullspace_formation.tools.policy import make_policy
from nullspace_formation.tools.scoring import (
    METRICS,
    SCORING_SEED_START,
    VALIDATION_SEED_START,
    SuiteEntry,
    load_suite,
    paired_bootstrap_ci,
    parse_seeds,
    primary_cost,
    run_episodes,
    summarize,
    verdict,
)


# --------------------------------------------------------------------------------------------------------
# the paired bootstrap on synthetic data
# --------------------------------------------------------------------------------------------------------
def test_bootstrap_ci_covers_a_known_mean_difference():
    """200 seeded repetitions of 50 paired episodes whose difference has mean 0.3 (sd 1): the 95% percentile CI
    covers 0.3 in 90-99% of them (percentile bootstrap at n = 50 is slightly liberal: about 0.93-0.95)."""
    mu, reps, n = 0.3, 200, 50
    rng = np.random.default_rng(12345)
    covered = 0
    widths = []
    centres = []
    for r in range(reps):
        base = rng.normal(5.0, 3.0, n)  # the episodes' own difficulty, shared by policy and baseline
        pol = base + mu + rng.normal(0.0, 1.0, n)
        lo, hi = paired_bootstrap_ci(pol - base, n_boot=2000, seed=r)
        assert lo < hi
        covered += lo <= mu <= hi
        widths.append(hi - lo)
        centres.append(0.5 * (lo + hi))
    coverage = covered / reps
    assert 0.90 <= coverage <= 0.99, coverage
    # the width is the normal-theory 2 * 1.96 sd / sqrt(n) = 0.554 on average, and the CI is centred on mu
    assert np.mean(widths) == pytest.approx(2 * 1.96 / math.sqrt(n), rel=0.1)
    assert np.mean(centres) == pytest.approx(mu, abs=0.03)


def test_bootstrap_ci_level_and_seed():
    rng = np.random.default_rng(0)
    d = rng.normal(1.0, 2.0, 40)
    lo95, hi95 = paired_bootstrap_ci(d, seed=3)
    lo50, hi50 = paired_bootstrap_ci(d, level=0.5, seed=3)
    assert lo95 < lo50 < d.mean() < hi50 < hi95
    assert paired_bootstrap_ci(d, seed=3) == (lo95, hi95)  # reproducible from its seed
    assert paired_bootstrap_ci(d, seed=4) != (lo95, hi95)
    # degenerate inputs: constant differences give a point CI, no episodes give NaN
    assert paired_bootstrap_ci(np.full(7, 0.25)) == (0.25, 0.25)
    assert paired_bootstrap_ci(np.zeros(3)) == (0.0, 0.0)
    assert all(math.isnan(v) for v in paired_bootstrap_ci(np.array([])))


def unpaired_bootstrap_ci(p, b, n_boot=10_000, seed=0):
    """What an unpaired comparison does: resample the two samples independently (the pairing is lost)."""
    rng = np.random.default_rng(seed)
    ip = rng.integers(0, p.size, (n_boot, p.size))
    ib = rng.integers(0, b.size, (n_boot, b.size))
    d = p[ip].mean(1) - b[ib].mean(1)
    return tuple(np.quantile(d, [0.025, 0.975]))


def test_pairing_removes_the_between_episode_variance():
    """Strongly correlated policy and baseline samples (episode difficulty sd 3, policy 0.2 better per
    episode with noise sd 0.1): the paired CI excludes zero, an unpaired bootstrap of the two means does not."""
    rng = np.random.default_rng(7)
    base = rng.normal(10.0, 3.0, 64)
    pol = base - 0.2 + rng.normal(0.0, 0.1, 64)
    assert np.corrcoef(pol, base)[0, 1] > 0.99
    lo, hi = paired_bootstrap_ci(pol - base)
    ulo, uhi = unpaired_bootstrap_ci(pol, base)
    assert hi < 0 and lo > -0.3  # excludes zero and covers -0.2
    assert ulo < 0 < uhi
    assert (uhi - ulo) > 20 * (hi - lo)
    assert verdict(lo, hi, higher_is_better=False) == "better"
    assert verdict(ulo, uhi, higher_is_better=False) == "indistinguishable"


@pytest.mark.parametrize(
    "lo, hi, higher, want",
    [(0.1, 0.5, True, "better"), (0.1, 0.5, False, "worse"), (-0.5, -0.1, True, "worse"),
     (-0.5, -0.1, False, "better"), (-0.1, 0.1, True, "indistinguishable"), (-0.1, 0.1, False, "indistinguishable"),
     (0.0, 0.3, True, "indistinguishable"), (-0.3, 0.0, False, "indistinguishable"), (0.0, 0.0, True, "indistinguishable")],
)  # fmt: skip
def test_verdict_direction(lo, hi, higher, want):
    assert verdict(lo, hi, higher) == want


def test_metric_directions():
    assert METRICS["primary_cost"] is False and METRICS["collided"] is False and METRICS["effort"] is False
    assert METRICS["min_clearance_m"] is True and METRICS["success"] is True and METRICS["return"] is True
    for m in ("rms_shape_m", "rms_shape_rad", "rms_centroid_m", "rms_theta_rad"):
        assert METRICS[m] is False


def synthetic_rows(n: int, shift: float, seed: int, entry: str = "x") -> list[dict]:
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        row = {"entry": entry, "seed": 100 + i}
        for j, m in enumerate(METRICS):
            row[m] = float(i + j) + shift + 0.01 * rng.normal()
        rows.append(row)
    return rows


def test_summarize_numbers_and_verdicts():
    pol = synthetic_rows(30, 1.0, 0)
    base = synthetic_rows(30, 0.0, 1)
    s = summarize(pol, base, seed=5)
    assert list(s) == list(METRICS)
    for m, higher in METRICS.items():
        p = np.array([r[m] for r in pol])
        b = np.array([r[m] for r in base])
        assert s[m]["policy"] == pytest.approx(p.mean()) and s[m]["baseline"] == pytest.approx(b.mean())
        assert s[m]["diff"] == pytest.approx(1.0, abs=0.01)
        lo, hi = s[m]["ci95"]
        assert 0.99 < lo < s[m]["diff"] < hi < 1.01
        assert s[m]["verdict"] == ("better" if higher else "worse")
        assert s[m]["higher_is_better"] is higher


@pytest.mark.parametrize("how", ["swapped", "seed", "entry", "shorter"])
def test_summarize_rejects_mispaired_rows(how):
    pol = synthetic_rows(5, 0.0, 0)
    base = synthetic_rows(5, 0.0, 1)
    if how == "swapped":
        base[0], base[1] = base[1], base[0]
    elif how == "seed":
        base[3] = dict(base[3], seed=999)
    elif how == "entry":
        base[2] = dict(base[2], entry="y")
    else:
        base = base[:4]
    with pytest.raises(ValueError, match="pair"):
        summarize(pol, base)


def test_primary_cost_definition():
    row = {"collided": 1.0, "rms_shape_m": 0.1, "rms_shape_rad": 0.2, "rms_centroid_m": 0.3, "rms_theta_rad": 0.4}
    assert primary_cost(row) == pytest.approx(101.0)
    assert primary_cost(dict(row, collided=0.0)) == pytest.approx(1.0)


# --------------------------------------------------------------------------------------------------------
# run_episodes against the core's own rollout
# --------------------------------------------------------------------------------------------------------
def test_run_episodes_metrics_match_a_core_rollout():
    """The scorer's per-episode metrics of the baseline on paper_exp1 recomputed from core.rollout's log."""
    (row,) = run_episodes(SuiteEntry("paper_exp1"), [SCORING_SEED_START], make_policy("baseline"))
    s = load("paper_exp1")
    batch, state = batching.batch_from_scenarios([s])
    lg = core.rollout(batch, state)
    qf, qp = lg.qf_err[1:, 0], lg.qp_err[1:, 0]  # the scorer accumulates after each step
    assert row["rms_shape_m"] == pytest.approx(math.sqrt((qf[:, :2] ** 2).mean()), rel=1e-12)
    assert row["rms_shape_rad"] == pytest.approx(math.sqrt((qf[:, 2:] ** 2).mean()), rel=1e-12)
    assert row["rms_centroid_m"] == pytest.approx(math.sqrt((qp[:, 0] ** 2 + qp[:, 1] ** 2).mean()), rel=1e-12)
    assert row["rms_theta_rad"] == pytest.approx(math.sqrt((qp[:, 2] ** 2).mean()), rel=1e-12)
    u = lg.inputs[:, 0, :3]
    assert row["effort"] == pytest.approx(((u[..., 0] / 0.75) ** 2 + (u[..., 1] / 1.75) ** 2).mean(), rel=1e-12)
    assert row["min_clearance_m"] == lg.clearance[:, 0].min() > 0
    assert row["collided"] == 0.0 and row["collision_steps"] == 0  # the paper: no collision in Experiment 1
    tail = slice(-100, None)  # the last 10 s
    ok = math.sqrt((qp[tail, 0] ** 2 + qp[tail, 1] ** 2).mean()) < 0.1 and math.sqrt((qf[tail, :2] ** 2).mean()) < 0.1
    assert row["success"] == float(ok)
    assert row["primary_cost"] == pytest.approx(primary_cost(row))
    assert 0.0 < row["rms_centroid_m"] < 1.0 and row["return"] < 0.0


# --------------------------------------------------------------------------------------------------------
# nsf score end to end
# --------------------------------------------------------------------------------------------------------
def score_json(tmp_path, *args: str) -> dict:
    out = tmp_path / "score.json"
    assert main(["score", *args, "--out", str(out), "--quiet"]) == 0
    return json.loads(out.read_text())


@pytest.mark.parametrize("suite, episodes, n_rows", [("paper", None, 4), ("standard", 4, 4)])
def test_zero_scores_exactly_as_baseline(tmp_path, suite, episodes, n_rows):
    args = ["--policy", "zero", "--suite", suite] + (["--episodes", str(episodes)] if episodes else [])
    res = score_json(tmp_path, *args)
    assert {"policy_episodes", "baseline_episodes", "summary", "seeds", "suite", "entries"} <= set(res)
    assert res["policy"] == "zero" and res["suite"] == suite
    pe, be = res["policy_episodes"], res["baseline_episodes"]
    assert len(pe) == len(be) == n_rows
    assert pe == be  # every per-episode row equal, every metric bit for bit
    assert all(set(r) >= set(METRICS) | {"entry", "seed"} for r in pe)
    assert all(r["rms_shape_m"] > 0 and math.isfinite(r["primary_cost"]) for r in pe)  # real episodes
    assert set(res["summary"]) == set(METRICS)
    for m, s in res["summary"].items():
        assert s["diff"] == 0.0 and s["ci95"] == [s["diff"], s["diff"]], m
        assert s["verdict"] == "indistinguishable" and s["policy"] == s["baseline"]
    if suite == "paper":
        assert [r["entry"] for r in pe] == ["paper_exp1", "paper_exp2", "paper_fig12:1x_dphidt",
                                            "paper_fig12:3x_dphidt"]  # fmt: skip
        assert all(r["collided"] == 0.0 for r in pe)  # the paper's runs (with dphi/dt): no collision
    else:
        assert [r["seed"] for r in pe] == list(range(SCORING_SEED_START, SCORING_SEED_START + 4))
        assert len({r["rms_centroid_m"] for r in pe}) == 4  # four different episodes


def test_random_policy_differs_from_baseline(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["score", "--policy", "random", "--suite", "standard", "--episodes", "4", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "random vs baseline" in table and "verdict" in table and "collision" in table
    # what a user asks first: the success and collision rates lead the table, then the one-number summary
    rows = [line.split("│")[1].strip() for line in table.splitlines() if line.count("│") > 2]
    rows = [r for r in rows if r and r != "metric"]
    assert rows[:3] == ["success rate", "collision rate", "primary_cost"], rows
    res = json.loads(out.read_text())
    assert res["policy"] == "random" and res["seeds"] == [SCORING_SEED_START, 4]
    pe, be = res["policy_episodes"], res["baseline_episodes"]
    assert [(r["entry"], r["seed"]) for r in pe] == [(r["entry"], r["seed"]) for r in be]
    for s in res["summary"].values():
        assert all(math.isfinite(v) for v in (s["policy"], s["baseline"], s["diff"], *s["ci95"]))
        assert s["ci95"][0] <= s["diff"] <= s["ci95"][1]
    assert all(p["effort"] != b["effort"] for p, b in zip(pe, be, strict=True))
    # random residuals of up to 0.3 U_max add effort in every episode: the verdict says so
    eff = res["summary"]["effort"]
    assert eff["diff"] > 0.01 and eff["verdict"] == "worse"


@pytest.mark.parametrize(
    "args, needles",
    [(["--policy", "zero", "--suite", "nope"], ["nope", "no such suite", "standard"]),
     (["--policy", "zero", "--suite", "paper", "--seeds", "abc"], ["--seeds", "abc"]),
     (["--policy", "zero", "--suite", "paper", "--seeds", "5:0"], ["--seeds", "COUNT >= 1"]),
     (["--policy", "zero", "--suite", "paper", "--seeds", "1:2:3"], ["--seeds", "1:2:3"]),
     (["--policy", "zero", "--suite", "paper", "--seeds=-4:2"], ["--seeds", "START >= 0"]),
     (["--policy", "zero", "--suite", "paper", "--seeds", "10:3", "--episodes", "2"], ["--episodes", "disagree"]),
     (["--policy", "zero", "--suite", "paper", "--episodes", "0"], ["--episodes", ">= 1"]),
     (["--policy", "MISSING.zip", "--suite", "paper"], ["MISSING.zip", "no such policy file"]),
     (["--policy", "policy.pt", "--suite", "paper"], ["--policy", "policy.pt"])],
    ids=["suite", "seeds-text", "seeds-count", "seeds-parts", "seeds-negative", "episodes-vs-seeds",
         "episodes-zero", "missing-zip", "not-a-zip"],
)  # fmt: skip
def test_bad_inputs_exit_2_naming_the_problem(tmp_path, capsys, args, needles):
    args = [a.replace("MISSING.zip", str(tmp_path / "missing.zip")) for a in args]
    assert main(["score", *args, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("nsf score: error:")
    for needle in needles:
        assert needle.replace("MISSING.zip", "missing.zip") in err, err


@pytest.mark.parametrize(
    "body, field",
    [('name = "t"\nepisods = 3\n[[entries]]\nscenario = "random"\n', "episods"),
     ('name = "t"\n[[entries]]\nscenario = "random"\nn_robot = 4\n', "entries[0].n_robot"),
     ('name = "t"\n[[entries]]\nscenario = "random"\nn_robots = 2\n', "entries[0].n_robots"),
     ('name = "t"\nepisodes = 0\n[[entries]]\nscenario = "random"\n', "episodes"),
     ('name = "t"\n', "entries")],
)  # fmt: skip
def test_suite_toml_errors_name_file_and_field(tmp_path, capsys, body, field):
    p = tmp_path / "my_suite.toml"
    p.write_text(body)
    assert main(["score", "--policy", "zero", "--suite", str(p), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and f": {field}:" in err, err


def test_suite_with_an_unknown_scenario_fails_naming_it(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text('name = "s"\n[[entries]]\nscenario = "no_such_scenario"\n')
    assert main(["score", "--policy", "zero", "--suite", str(p), "--quiet"]) == 2
    assert "no_such_scenario" in capsys.readouterr().err


def test_suites_load():
    want = {"paper": (1, 4), "standard": (256, 1), "realistic": (256, 1), "large": (128, 2)}
    for name, (episodes, entries) in want.items():
        st = load_suite(name)
        assert (st.episodes, len(st.entries)) == (episodes, entries)
    assert [e.n_robots for e in load_suite("large").entries] == [5, 6]
    assert load_suite("paper").entries[3] == SuiteEntry("paper_fig12", "3x_dphidt")


# --------------------------------------------------------------------------------------------------------
# seeds: scoring, validation and training ranges are disjoint
# --------------------------------------------------------------------------------------------------------
def test_seed_ranges_are_disjoint(tmp_path):
    from nullspace_formation.tools.training import TRAINING_SEED_LIMIT, BaselineEvalCallback, TrainConfig

    assert TRAINING_SEED_LIMIT == VALIDATION_SEED_START == 500_000 < SCORING_SEED_START == 1_000_000
    assert parse_seeds(None, 128) == (1_000_000, 128)
    assert parse_seeds("1000005", 3) == (1_000_005, 3)
    assert parse_seeds("7:2", 3) == (7, 2)
    # training: the environments' seeds stay below the validation seeds
    TrainConfig(seed=499_000, n_envs=1000, init_from="none").validate()  # the teacher's seeds start 200000 above
    for bad in (TrainConfig(seed=500_000, n_envs=1), TrainConfig(seed=499_990, n_envs=16), TrainConfig(seed=-1)):
        with pytest.raises(ValueError, match="seed"):
            bad.validate()
    # validation: [500000, 500000 + K) stays below the scoring seeds
    with pytest.raises(ValueError, match="eval_episodes"):
        TrainConfig(eval_episodes=SCORING_SEED_START).validate()
    # the eval callback scores (and keeps the baseline's rows of) exactly the validation seeds
    cb = BaselineEvalCallback(TrainConfig(scenario="random", eval_episodes=2), tmp_path, {"scenario": "random"})
    assert [r["seed"] for r in cb.baseline_rows] == [VALIDATION_SEED_START, VALIDATION_SEED_START + 1]
    assert [r["entry"] for r in cb.baseline_rows] == ["random", "random"]


ROOT = Path(__file__).resolve().parents[1]
PPO_ZIP = ROOT / "baselines" / "ppo_realistic" / "ppo_realistic.zip"


def same_machine(a: dict, b: dict) -> bool:
    """Whether two scorecards' ``machine`` records name the same CPU and the same library versions."""
    ma, mb = a.get("machine") or {}, b.get("machine") or {}
    return bool(ma) and ma.get("cpu") == mb.get("cpu") and ma.get("versions") == mb.get("versions")


def test_committed_ppo_policy_loads_and_scores():
    """The trained policy committed in baselines/ scores as its scorecard says: bit for bit on the machine and
    library versions that made the card (recorded in it), elsewhere with every outcome flag equal and every
    metric within the cross-CPU tolerance of docs/scoring.md. The same batch of 128 episodes: matrix products
    round differently for other batch sizes."""
    from nullspace_formation.tools.scoring import CROSS_CPU_ATOL, CROSS_CPU_RTOL, score, scorecard_differences

    card = json.loads((ROOT / "baselines" / "realistic" / "ppo_realistic.json").read_text())
    res = score(str(PPO_ZIP), "realistic", seeds="1000000:128", show=False)
    assert len(res["policy_episodes"]) == len(card["policy_episodes"]) == 128
    assert set(res["machine"]) >= {"cpu", "platform", "versions"} and res["machine"]["versions"]["torch"]
    assert card["machine"]["versions"]["stable-baselines3"]  # the card records what made it
    tol = (0.0, 0.0) if same_machine(res, card) else (CROSS_CPU_RTOL, CROSS_CPU_ATOL)
    assert scorecard_differences(res, card, *tol) == []
    # the comparison can fail: one outcome flag flipped, or a metric moved by 10x the tolerance
    flipped = json.loads(json.dumps(res))
    flipped["policy_episodes"][5]["success"] = 1.0 - flipped["policy_episodes"][5]["success"]
    assert any("success" in d for d in scorecard_differences(flipped, card))
    moved = json.loads(json.dumps(res))
    moved["policy_episodes"][7]["rms_shape_m"] *= 1 + 10 * CROSS_CPU_RTOL
    assert any("rms_shape_m" in d for d in scorecard_differences(moved, card))


@pytest.mark.parametrize("name", ["choice_realistic.npz", "choice_finetuned_realistic.npz", "choice_ppo_realistic.zip"])
def test_committed_choice_policies_score_as_their_cards(name):
    """The committed choice policies (``PATH.npz``, and ``train.py``'s ``PATH.zip``) score as their scorecards
    say, bit for bit, on the card's
    whole batch of 256 episodes (numpy's float64 products can round differently for another batch size). Only
    on the card's machine and versions: elsewhere a last-bit difference can flip an argmax between near-tied
    logits, and the closed loop turns that into another episode, so no tolerance would hold."""
    from nullspace_formation.tools.scoring import score, scorecard_differences

    stem = Path(name).stem
    if name.endswith(".zip"):
        pytest.importorskip("sb3_contrib")
    card = json.loads((ROOT / "baselines" / "realistic" / f"{stem}.json").read_text())
    res = score(str(ROOT / "baselines" / stem / name), "realistic", seeds="1000000:256", show=False)
    assert len(res["policy_episodes"]) == len(card["policy_episodes"]) == 256
    if not same_machine(res, card):
        pytest.skip(f"the card was made on {card['machine'].get('cpu')!r} with other versions or another CPU")
    assert scorecard_differences(res, card, 0.0, 0.0) == []


def test_validation_seeds_are_checked():
    from nullspace_formation.tools.scoring import (
        SCORING_SEED_START,
        VALIDATION_SEED_START,
        parse_validation_seeds,
    )

    assert parse_validation_seeds(None, 64) == (VALIDATION_SEED_START, 64)
    assert parse_validation_seeds("500010:256", 64, at_most=16) == (500010, 16)
    for bad in (f"{VALIDATION_SEED_START - 1}:4", f"{SCORING_SEED_START - 2}:4", "1000000:8"):
        with pytest.raises(ValueError, match="validation seeds lie in"):
            parse_validation_seeds(bad, 64)
    with pytest.raises(ValueError, match="START:COUNT"):
        parse_validation_seeds("a:b", 64)


_OTHER_PATH = """
import json, sys
import numpy as np
from stable_baselines3 import PPO
from nullspace_formation.tools.policy import float64_actor
from nullspace_formation.tools.scoring import score
m = PPO.load(sys.argv[1], device="cpu")
x = np.random.default_rng(0).normal(size=(128, m.observation_space.shape[0])).astype(np.float32)
res = score(sys.argv[1], "realistic", seeds="1000000:16", show=False)
print(json.dumps({"a32": m.predict(x, deterministic=True)[0].tolist(),
                  "a64": float64_actor(m, sys.argv[1])(x).tolist(), "score": res}))
"""


def test_scores_agree_when_the_math_library_takes_another_code_path():
    """``MKL_CBWR=COMPATIBLE`` makes MKL use its generic kernels, as another CPU would use its own: SB3's
    float32 actions move (by ~1e-7, as between an AVX2 and an AVX-512 CPU), the float64 inference used for
    scoring by ~1e-15, and 16 scored episodes stay within the cross-CPU tolerance with every flag equal."""
    import os
    import subprocess
    import sys

    torch = pytest.importorskip("torch")
    if not torch.backends.mkl.is_available():
        pytest.skip("torch without MKL: MKL_CBWR selects nothing")
    from stable_baselines3 import PPO

    from nullspace_formation.tools.policy import float64_actor
    from nullspace_formation.tools.scoring import score, scorecard_differences

    env = {**os.environ, "MKL_CBWR": "COMPATIBLE"}
    out = subprocess.run([sys.executable, "-c", _OTHER_PATH, str(PPO_ZIP)], env=env, capture_output=True, text=True,
                         check=True).stdout  # fmt: skip
    other = json.loads(out.strip().splitlines()[-1])
    m = PPO.load(PPO_ZIP, device="cpu")
    x = np.random.default_rng(0).normal(size=(128, m.observation_space.shape[0])).astype(np.float32)
    a32 = m.predict(x, deterministic=True)[0]
    a64 = float64_actor(m, PPO_ZIP)(x)
    assert np.any(a32 != np.array(other["a32"], dtype=np.float32))  # the other code path really differs ...
    assert np.abs(a32 - np.array(other["a32"])).max() < 1e-5
    assert np.abs(a64 - np.array(other["a64"])).max() < 1e-13  # ... by ~1e-15 in float64
    np.testing.assert_allclose(a64, a32, rtol=0, atol=1e-5)  # float64 inference is the model's policy
    res = score(str(PPO_ZIP), "realistic", seeds="1000000:16", show=False)
    assert scorecard_differences(other["score"], res) == []


def _copy_policy(tmp_path) -> Path:
    import shutil

    for ext in (".zip", ".json", ".vecnormalize.pkl"):
        shutil.copy(PPO_ZIP.with_suffix("").with_name("ppo_realistic" + ext), tmp_path / ("p" + ext))
    return tmp_path / "p.zip"


@pytest.mark.parametrize(
    "damage, needles",
    [("truncated_zip", ["p.zip", "cannot load the SB3 model"]),
     ("truncated_pkl", ["p.vecnormalize.pkl", "cannot load the VecNormalize"]),
     ("missing_pkl", ["p.vecnormalize.pkl", "missing"]),
     ("broken_json", ["p.json", "not a readable sidecar json"]),
     ("json_not_an_object", ["p.json", "env_kwargs"]),
     ("json_other_n", ["p.json", "claims 64 observations and 8 actions", f"observes {obs_size(3, 4)} and acts on 6"]),
     ("missing_json", ["p.json", "missing"])],
)  # fmt: skip
def test_damaged_policy_files_name_the_file_and_the_problem(tmp_path, capsys, damage, needles):
    path = _copy_policy(tmp_path)
    pkl, js = tmp_path / "p.vecnormalize.pkl", tmp_path / "p.json"
    if damage == "truncated_zip":
        path.write_bytes(path.read_bytes()[:5000])
    elif damage == "truncated_pkl":
        pkl.write_bytes(pkl.read_bytes()[:300])
    elif damage == "missing_pkl":
        pkl.unlink()
    elif damage == "broken_json":
        js.write_text(js.read_text()[:40])
    elif damage == "json_not_an_object":
        js.write_text("[1, 2]")
    elif damage == "json_other_n":
        meta = json.loads(js.read_text())
        js.write_text(json.dumps(dict(meta, observation_size=64, action_size=8)))
    else:
        js.unlink()
    out = tmp_path / "s.json"
    assert main(["score", "--policy", str(path), "--suite", "paper", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("nsf score: error:")
    for needle in needles:
        assert needle in err, err
    assert not out.exists()


@pytest.mark.parametrize("where", ["a_directory", "under_a_file"])
def test_unwritable_out_fails_before_any_episode(tmp_path, capsys, monkeypatch, where):
    from nullspace_formation.tools import scoring

    calls = []
    monkeypatch.setattr(scoring, "run_episodes", lambda *a, **k: calls.append(1) or [])
    (tmp_path / "f").write_text("x")
    out = tmp_path if where == "a_directory" else tmp_path / "f" / "s.json"
    assert main(["score", "--policy", "zero", "--suite", "paper", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"--out {out}" in err and calls == []


def test_baseline_with_controller_fields_scores_that_controller():
    """``baseline:NAME=VALUE,...`` is the analytical controller with those ``[controller]`` fields (zero
    residuals); ``baseline_plus:...`` keeps inter-robot avoidance on; bad fields fail naming them."""
    from nullspace_formation.scenarios.scenario import ScenarioError

    spec = make_policy("baseline:obstacle_track=10")
    assert spec.env_kwargs == {"action_mode": "residual", "controller": {"obstacle_track": 10}}
    plus = make_policy("baseline_plus:obstacle_track=5,k_phi=2.5")
    assert plus.env_kwargs["controller"] == {"inter_robot_avoidance": True, "obstacle_track": 5, "k_phi": 2.5}
    seeds = [VALIDATION_SEED_START + i for i in range(4)]
    rows = run_episodes(SuiteEntry("realistic"), seeds, spec)
    same = run_episodes(SuiteEntry("realistic"), seeds, make_policy("baseline:obstacle_track=2"))
    base = run_episodes(SuiteEntry("realistic"), seeds, make_policy("baseline"))
    assert same == base and rows != base  # 2 is the default; 10 changes what the controller senses
    with pytest.raises(ScenarioError, match="controller.obstacle_tracks: unknown field"):
        make_policy("baseline:obstacle_tracks=10")
    with pytest.raises(ValueError, match="expected NAME=VALUE"):
        make_policy("baseline:obstacle_track")
    with pytest.raises(ValueError, match="obstacle_track is given twice"):
        make_policy("baseline:obstacle_track=3,obstacle_track=4")
