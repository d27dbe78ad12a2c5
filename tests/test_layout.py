"""The layouts declared once (rl/layout.py, rl/observation.py, rl/reward.py): what the kernels write is what the
declarations name, and the docs' tables are the declarations'."""

from __future__ import annotations

import math
import runpy
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from envtools import ENV_ID

import nullspace_formation
from nullspace_formation.rl.layout import ONE, Block, Count, Layout, Part
from nullspace_formation.rl.observation import (
    AGENT_OBSERVATION,
    FORMATION_OBSERVATION,
    PADDED_AGENT_OBSERVATION,
    POS_SCALE,
    agent_obs_size,
    obs_size,
    pad_agent_obs,
)
from nullspace_formation.rl.reward import DEFAULT_WEIGHTS, REWARD, REWARD_TERMS

ROOT = Path(__file__).resolve().parents[1]


def test_the_generated_tables_are_the_declarations():
    make_docs = runpy.run_path(str(ROOT / "docs" / "make_docs.py"))
    for path, text in make_docs["generated_sections"]().items():
        assert path.read_text() == text, f"{path} is stale: run python docs/make_docs.py"


def test_a_count_and_a_layout_do_their_arithmetic():
    assert Count(2, 0, -3).text() == "2N - 3" and Count(0, 5).text() == "5K" and Count().text() == "0"
    assert (Count(1, 0, -1) + Count(0, 1) * 3)(4, 2) == 9
    toy = Layout("toy", (Block("a", Count(1, 0, -1), (Part("x", 1, "x"),)),
                         Block("b", ONE, (Part("p", 2, "p", vector=True), Part("q", 1, "q"))),
                         Block("c", Count(0, 1), (Part("present", 1, "flag"), Part("v", 2, "v", vector=True)))))  # fmt: skip
    assert toy.size(3, 2) == 2 + 3 + 6 and toy.start("c") == Count(1, 0, 2) and toy.block("b").at("q") == 2
    assert toy.size_text() == "(N - 1) + 3 + 3K"
    assert toy.vector_columns(3, 2) == [(2, 3), (6, 7), (9, 10)]
    assert list(toy.fields(3, 2).items()) == [("a.x", 2), ("b.p", 2), ("b.q", 1), ("c.present", 2), ("c.v", 4)]
    obs = np.arange(toy.size(3, 2), dtype=float)
    assert toy.unpack(obs, 3, 2)["c.v"].tolist() == [[6, 7], [9, 10]]
    with pytest.raises(ValueError, match="expected 11 values for N = 3, K = 2"):
        toy.unpack(obs[:-1], 3, 2)
    with pytest.raises(KeyError, match="no block 'd'"):
        toy.start("d")


def test_differences_name_the_fields():
    recorded = FORMATION_OBSERVATION.fields(3, 4)
    assert FORMATION_OBSERVATION.differences(recorded, 3, 4) == []
    assert FORMATION_OBSERVATION.differences(recorded, 4, 4)[0] == "rho.error: 2 values, here 3"
    renamed = {"robot.speed" if f == "robot.velocity" else f: s for f, s in recorded.items()}
    assert FORMATION_OBSERVATION.differences(renamed, 3, 4) == ["robot.speed: not in this layout",
                                                                "robot.velocity: new in this layout"]  # fmt: skip
    assert "order differs" in FORMATION_OBSERVATION.differences(dict(reversed(recorded.items())), 3, 4)[0]


def test_the_observation_holds_what_its_fields_are_named():
    # paper_exp1 senses the true state, so the observation is the info's numbers, scaled
    env = gym.make(ENV_ID, scenario="paper_exp1")
    obs, info = env.reset(seed=0)
    for _ in range(30):
        obs, _, _, _, info = env.step(np.zeros(6, np.float32))
    n, k = 3, 4
    f = FORMATION_OBSERVATION.unpack(obs.astype(np.float64), n, k)
    pos = info["positions"]
    tol = dict(rtol=1e-6, atol=1e-6)  # float32 observation of float64 numbers
    np.testing.assert_allclose(f["rho.error"][:, 0], info["shape_error"][: n - 1], **tol)
    np.testing.assert_allclose(f["beta.error"][:, 0] * math.pi, info["shape_error"][n - 1 :], **tol)
    np.testing.assert_allclose(f["posture.position_error"][0] * POS_SCALE, info["posture_error"][:2], **tol)
    np.testing.assert_allclose(f["posture.heading_error"][0, 0] * math.pi, info["posture_error"][2], **tol)
    np.testing.assert_allclose(f["robot.position"] * POS_SCALE, pos - pos.mean(axis=0), **tol)
    np.testing.assert_allclose(f["robot.heading"], np.stack([np.cos(info["headings"]), np.sin(info["headings"])], 1),
                               **tol)  # fmt: skip
    u_max = np.array([0.75, 1.75])
    np.testing.assert_allclose(f["robot.baseline"] * u_max, info["baseline_action"].reshape(n, 2), **tol)
    np.testing.assert_allclose(f["robot.potential"][:, 0], info["phi"], **tol)
    active = info["obstacle_positions"][info["obstacle_active"]]
    assert f["slot.present"].sum() == min(k, len(active))
    nearest = active[np.argsort(np.linalg.norm(active - pos.mean(axis=0), axis=1))][:k]
    np.testing.assert_allclose(f["slot.position"][: len(nearest)] * POS_SCALE, nearest - pos.mean(axis=0), **tol)
    env.close()


def test_each_agent_observes_its_own_fields():
    env = nullspace_formation.parallel_env(scenario="paper_exp1")
    obs, _ = env.reset(seed=0)
    whole = FORMATION_OBSERVATION.unpack(env.state().astype(np.float64), 3, 4)
    for i, agent in enumerate(env.agents):
        a = AGENT_OBSERVATION.unpack(obs[agent], 3, 4)
        assert a["index.one_hot"][:, 0].tolist() == [float(j == i) for j in range(3)]
        for part in ("position", "heading", "velocity", "baseline", "potential"):
            assert np.array_equal(a[f"own.{part}"][0], whole[f"robot.{part}"][i]), part
        mates = (whole["robot.position"][np.arange(3) != i] - whole["robot.position"][i]).astype(np.float32)
        got = a["teammate.position"]
        assert sorted(map(tuple, np.round(got, 5))) == sorted(map(tuple, np.round(mates, 5)))
    env.close()


def test_padding_keeps_every_field_and_flags_the_teammates():
    rng = np.random.default_rng(0)
    aobs = rng.normal(size=(2, 4, agent_obs_size(4, 3))).astype(np.float32)
    p = PADDED_AGENT_OBSERVATION.unpack(pad_agent_obs(aobs, 3, 6), 6, 3)
    a = AGENT_OBSERVATION.unpack(aobs, 4, 3)
    for name, values in a.items():
        assert np.array_equal(p[name][..., : values.shape[-2], :], values), name
        assert not p[name][..., values.shape[-2] :, :].any(), name
    assert p["teammate.present"][..., 0].tolist() == [[[1, 1, 1, 0, 0]] * 4] * 2


def test_the_reward_terms_are_declared_once():
    assert REWARD_TERMS == tuple(t.name for t in REWARD)
    assert list(DEFAULT_WEIGHTS) == [f"w_{t.name}" for t in REWARD]
    from nullspace_formation.tools.training import TRAIN_WEIGHTS, TrainConfig

    assert list(TRAIN_WEIGHTS) == list(DEFAULT_WEIGHTS)
    assert all(w in TrainConfig().env_kwargs() for w in DEFAULT_WEIGHTS)
    env = gym.make(ENV_ID, w_residual=2.0)
    _, info = env.reset(seed=0)
    _, r, _, _, info = env.step(np.full(6, 0.5, np.float32))
    assert [k for k in info if k.startswith("reward_")] == [f"reward_{t}" for t in REWARD_TERMS]
    assert info["reward_residual"] == pytest.approx(-2.0 * 0.5**2 * 2)  # mean over robots of a_u^2 + a_w^2
    env.close()
    with pytest.raises(TypeError, match="unexpected keyword argument 'w_speed'.*w_shape, w_posture"):
        gym.make(ENV_ID, w_speed=1.0)


def test_no_observation_size_is_written_by_hand():
    # the sizes a test asks for come from the declarations
    assert obs_size(3, 4) == FORMATION_OBSERVATION.size(3, 4) == sum(FORMATION_OBSERVATION.fields(3, 4).values())


def _policy_with_fields(tmp_path, edit=None) -> Path:
    """The committed residual policy, its sidecar given the fields it was trained on (it predates the key)."""
    import json
    import shutil

    from nullspace_formation.tools.policy import OBSERVATION_FIELDS_KEY, observation_layout

    src = ROOT / "baselines" / "ppo_realistic" / "ppo_realistic"
    for ext in (".zip", ".json", ".vecnormalize.pkl"):
        shutil.copy(src.with_suffix(ext) if ext != ".vecnormalize.pkl" else Path(f"{src}{ext}"), tmp_path / f"p{ext}")
    meta_path = tmp_path / "p.json"
    meta = json.loads(meta_path.read_text())
    layout, n, k = observation_layout(meta["env_kwargs"], meta)
    meta[OBSERVATION_FIELDS_KEY] = layout.fields(n, k) if edit is None else edit(layout.fields(n, k))
    meta_path.write_text(json.dumps(meta))
    return tmp_path / "p.zip"


def test_a_policy_of_another_layout_fails_naming_the_fields(tmp_path):
    from nullspace_formation.tools.policy import make_policy
    from nullspace_formation.tools.scoring import SuiteEntry, run_episodes

    ok = make_policy(str(_policy_with_fields(tmp_path)))  # its own layout loads
    renamed = _policy_with_fields(tmp_path, lambda f: {"slot.speed" if n == "slot.velocity" else n: s for n, s in f.items()})
    with pytest.raises(ValueError, match=r"p.json: the policy was trained on another observation .*"
                                         r"slot.speed: not in this layout; slot.velocity: new in this layout"):
        make_policy(str(renamed))
    # on a task of another N, the fields that differ are named
    with pytest.raises(ValueError, match=rf"observes {obs_size(3, 4)} values, the task gives {obs_size(5, 4)} "
                                         r"\(N = 5, K = 4 differs in rho.error: 2 values, here 4"):
        run_episodes(SuiteEntry("realistic", n_robots=5), [0], ok)


def test_every_shipped_policy_records_the_fields_it_observes():
    import json

    from nullspace_formation.tools.policy import OBSERVATION_FIELDS_KEY, check_layout

    sidecars = [p for p in (ROOT / "baselines").rglob("*.json")
                if '"observation_size"' in p.read_text() and '"env_kwargs"' in p.read_text()]  # fmt: skip
    assert len(sidecars) >= 7
    for p in sidecars:
        meta = json.loads(p.read_text())
        assert OBSERVATION_FIELDS_KEY in meta, p
        check_layout(meta, p)  # the package's layout is the one each was trained on
