"""Residual PPO training (issue 4): a smoke run saves, loads and scores; the untrained policy is the baseline;
resuming works and refuses another N; config errors name the field; ``train.py --help``."""

from __future__ import annotations

import json
import os
import pickle
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecNormalize  # noqa: E402

from nullspace_formation.frontends.env import seeded_generators  # noqa: E402
from nullspace_formation.frontends.sb3 import make_vec_env  # noqa: E402
from nullspace_formation.rl.observation import obs_size  # noqa: E402
from nullspace_formation.rl.task import FormationTask  # noqa: E402
from nullspace_formation.scenarios.scenario import ScenarioError  # noqa: E402
from nullspace_formation.tools.cli import main as nsf  # noqa: E402
from nullspace_formation.tools.policy import load_sb3_policy, make_policy  # noqa: E402
from nullspace_formation.tools.scoring import VALIDATION_SEED_START, SuiteEntry, run_episodes  # noqa: E402
from nullspace_formation.tools.training import TrainConfig, init_residual_head, resume_config, train  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: the residual PPO of these tests (train.py's defaults are the choice recipe: tests/test_teacher.py)
RESIDUAL = {"action_mode": "residual", "init_from": "none", "residual_scale": 0.3, "inter_robot_avoidance": False,
            "w_collision": 10.0, "w_proximity": 1.0, "learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2}  # fmt: skip
SMOKE = {**RESIDUAL, "timesteps": 2048, "n_envs": 4, "n_steps": 128, "batch_size": 256, "n_epochs": 2, "eval_every": 1024,
         "eval_episodes": 2, "checkpoint_every": 1024, "scenario": "random", "net_arch": (64, 64)}  # fmt: skip


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny nets on 2 busy cores: threads only add overhead
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    cfg = TrainConfig(out=str(out), **SMOKE)
    summary = train(cfg, progress=False)
    return cfg, out, summary


def test_smoke_run_writes_models_sidecars_logs_and_summary(run):
    cfg, out, summary = run
    for stem in ("best_model", "final_model"):
        for ext in (".zip", ".json", ".vecnormalize.pkl"):
            assert (out / f"{stem}{ext}").is_file(), f"{stem}{ext}"
        meta = json.loads((out / f"{stem}.json").read_text())
        assert meta["env_kwargs"] == cfg.env_kwargs()
        assert meta["observation_size"] == obs_size(3, 4) and meta["action_size"] == 6
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "env.json", "ppo_1024_steps.json", "ppo_1024_steps.zip", "ppo_2048_steps.json", "ppo_2048_steps.zip",
        "ppo_vecnormalize_1024_steps.pkl", "ppo_vecnormalize_2048_steps.pkl"]  # fmt: skip
    # a checkpoint scores like any saved policy: its sidecars are its own json and SB3's vecnormalize file
    from nullspace_formation.tools.policy import sidecars

    meta_p, norm_p = sidecars(out / "checkpoints" / "ppo_1024_steps.zip")
    assert meta_p.name == "ppo_1024_steps.json" and norm_p.name == "ppo_vecnormalize_1024_steps.pkl" and norm_p.is_file()
    first = [{"from_step": 0, "env_kwargs": json.loads(json.dumps(cfg.env_kwargs()))}]
    for name in ("ppo_1024_steps.json", "ppo_2048_steps.json", "env.json"):
        meta = json.loads((out / "checkpoints" / name).read_text())
        assert meta["env_kwargs"] == cfg.env_kwargs() and meta["settings_history"] == first, name
    assert json.loads(meta_p.read_text())["timesteps"] == 1024
    assert list((out / "tb").rglob("events.out.tfevents*"))
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["timesteps"] == summary["timesteps"] == 2048
    assert on_disk["config"]["timesteps"] == 2048 and on_disk["best_model"] == str(out / "best_model.zip")
    recorded = (summary["env_steps_per_s"], summary["wall_s"])  # recorded, not a speed target
    assert all(v > 0 for v in recorded)
    log = json.loads((out / "eval_log.json").read_text())
    hist = log["history"]
    assert [h["timesteps"] for h in hist] == [1024, 2048, 2048]  # every 1024 steps, then the final evaluation
    for h in hist:
        assert np.isfinite(h["primary_cost"]) and h["verdict"] in ("better", "worse", "indistinguishable")
        assert h["ci95"][0] <= h["diff"] <= h["ci95"][1]
    assert summary["best_validation_primary_cost"] == min(h["primary_cost"] for h in hist)
    # the callback's baseline is the analytical controller on the validation seeds
    rows = run_episodes(SuiteEntry("random"), [VALIDATION_SEED_START, VALIDATION_SEED_START + 1], make_policy("baseline"))
    assert hist[-1]["baseline_primary_cost"] == pytest.approx(np.mean([r["primary_cost"] for r in rows]), rel=1e-12)
    assert summary["final_validation"]["primary_cost"] == hist[-1]["primary_cost"]


def test_saved_model_loads_and_scores(run, tmp_path, capsys):
    _, out, _ = run
    path = out / "best_model.zip"
    spec = load_sb3_policy(path)
    assert spec.name == "best_model" and spec.env_kwargs == {"action_mode": "residual", "residual_scale": 0.3}
    # its actions are the model's on the VecNormalize-normalised observation
    model = PPO.load(path, device="cpu")
    norm = VecNormalize.load(str(out / "best_model.vecnormalize.pkl"), make_vec_env(1, scenario="random"))
    task = FormationTask(3, "random")
    task.reset_envs(np.arange(3), seeded_generators(5, 3))
    want, _ = model.predict(np.clip((task.obs - norm.obs_rms.mean) / np.sqrt(norm.obs_rms.var + norm.epsilon),
                                    -norm.clip_obs, norm.clip_obs), deterministic=True)  # fmt: skip
    np.testing.assert_allclose(spec.act(task.obs, task), want, rtol=0, atol=1e-6)
    res_path = tmp_path / "s.json"
    assert nsf(["score", "--policy", str(path), "--suite", "standard", "--episodes", "2", "--out", str(res_path),
                "--quiet"]) == 0  # fmt: skip
    res = json.loads(res_path.read_text())
    assert res["policy"] == "best_model" and len(res["policy_episodes"]) == 2
    assert all(np.isfinite(s["policy"]) and np.isfinite(s["diff"]) for s in res["summary"].values())
    # a trained residual is not exactly zero: its episodes differ from the baseline's
    assert res["policy_episodes"] != res["baseline_episodes"]
    # a 3-robot policy on the 5- and 6-robot suite fails naming both observation sizes
    assert nsf(["score", "--policy", str(path), "--suite", "large", "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"observes {obs_size(3, 4)} values" in err and f"gives {obs_size(5, 4)}" in err


def test_untrained_policy_outputs_about_zero():
    venv = VecNormalize(make_vec_env(4, seed=0, scenario="random"))
    model = PPO("MlpPolicy", venv, device="cpu", seed=0, policy_kwargs={"net_arch": [128, 128], "log_std_init": -2.0})
    net = model.policy.action_net
    w0 = net.weight.detach().clone()
    worst = init_residual_head(model, 0.1)
    assert 0 < worst < 0.05
    assert torch.equal(net.bias, torch.zeros_like(net.bias))
    assert torch.allclose(net.weight, 0.1 * w0)
    assert torch.allclose(model.policy.log_std, torch.full((6,), -2.0))
    # on the env's own (normalised) observations the deterministic residual is about zero ...
    obs = venv.reset()
    acts = []
    for _ in range(20):
        a, _ = model.predict(obs, deterministic=True)
        acts.append(a)
        obs = venv.step(a)[0]
    acts = np.array(acts)
    assert np.abs(acts).max() < 0.05 and np.abs(acts).max() > 0
    # ... and the sampled ones explore around it with std exp(-2) = 0.135 of the action box
    a, _ = model.predict(obs, deterministic=False)
    assert 0.01 < np.abs(a).mean() < 0.3


def test_resume_from_a_checkpoint_continues_with_its_normalisation(run, tmp_path):
    _, out, _ = run
    ckpt = out / "checkpoints" / "ppo_2048_steps.zip"
    with open(out / "checkpoints" / "ppo_vecnormalize_2048_steps.pkl", "rb") as fh:
        before = pickle.load(fh).obs_rms
    cfg = TrainConfig(out=str(tmp_path), resume=str(ckpt), **dict(SMOKE, timesteps=1024, eval_every=10**9))
    summary = train(cfg, progress=False)
    assert summary["timesteps"] == 2048 + 1024  # the step count continues
    assert PPO.load(tmp_path / "final_model.zip", device="cpu").num_timesteps == 3072
    with open(tmp_path / "final_model.vecnormalize.pkl", "rb") as fh:
        after = pickle.load(fh).obs_rms
    # the checkpoint's running statistics were loaded and updated, not restarted
    assert before.count > 2048
    assert after.count == pytest.approx(before.count + 1024, abs=8)
    # resuming from a model saved with sidecars works too
    cfg2 = TrainConfig(out=str(tmp_path / "again"), resume=str(tmp_path / "final_model.zip"),
                       **dict(SMOKE, timesteps=512, eval_every=10**9))  # fmt: skip
    assert train(cfg2, progress=False)["timesteps"] == 3072 + 512


def test_resume_with_another_n_fails_naming_the_flag(run, tmp_path, capsys):
    _, out, _ = run
    cfg = TrainConfig(out=str(tmp_path), resume=str(out / "best_model.zip"), **dict(SMOKE, n_robots=4))
    with pytest.raises(ValueError) as exc:
        train(cfg, progress=False)
    msg = str(exc.value)
    assert "--n-robots 4 (the checkpoint has None)" in msg and "best_model.zip" in msg
    # a checkpoint (its sidecar is its own ppo_1024_steps.json), through nsf train
    ckpt = out / "checkpoints" / "ppo_1024_steps.zip"
    rc = nsf(["train", "--resume", str(ckpt), "--n-robots", "5", "--timesteps", "64", "--n-envs", "2",
              "--out", str(tmp_path / "x"), "--no-progress"])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert "--n-robots 5 (the checkpoint has None)" in err and "ppo_1024_steps.json" in err
    assert not (tmp_path / "x").exists()  # refused before any work


def _checkpoint_with_settings(run, tmp_path, **env) -> Path:
    """The run's 1024-step checkpoint in a folder of its own, its env.json claiming other (size-neutral) env
    settings: what a run trained with those flags would have saved."""
    import shutil

    _, out, _ = run
    ck = tmp_path / "ck"
    ck.mkdir()
    for name in ("ppo_1024_steps.zip", "ppo_vecnormalize_1024_steps.pkl", "env.json"):
        shutil.copy(out / "checkpoints" / name, ck / name)
    meta = json.loads((ck / "env.json").read_text())
    meta["env_kwargs"].update(env)
    (ck / "env.json").write_text(json.dumps(meta))
    return ck / "ppo_1024_steps.zip"


DEMO_WEIGHTS = {"residual_scale": 0.5, "w_posture": 5.0, "w_proximity": 5.0, "w_collision": 20.0}


def test_resume_keeps_the_checkpoints_env_settings(run, tmp_path):
    """docs/training.md's resume example (`--resume CKPT --timesteps N --out DIR`, no env flags) continues
    with the checkpoint's reward weights and residual scale, not the defaults."""
    ckpt = _checkpoint_with_settings(run, tmp_path, **DEMO_WEIGHTS)
    rc = nsf(["train", "--resume", str(ckpt), "--timesteps", "256", "--n-envs", "2", "--n-steps", "128",
              "--batch-size", "128", "--eval-every", "100000", "--eval-episodes", "1", "--out", str(tmp_path / "more"),
              "--no-progress"])  # fmt: skip
    assert rc == 0
    for f in ("final_model.json", "checkpoints/env.json"):
        kw = json.loads((tmp_path / "more" / f).read_text())["env_kwargs"]
        assert {k: kw[k] for k in DEMO_WEIGHTS} == DEMO_WEIGHTS, f
    summary = json.loads((tmp_path / "more" / "summary.json").read_text())
    assert summary["config"]["w_proximity"] == 5.0 and summary["config"]["scenario"] == "random"
    assert summary["timesteps"] == 1024 + 256 and summary["interrupted"] is False


def test_resume_refuses_flags_that_contradict_the_checkpoint(run, tmp_path, capsys):
    ckpt = _checkpoint_with_settings(run, tmp_path, **DEMO_WEIGHTS)
    rc = nsf(["train", "--resume", str(ckpt), "--residual-scale", "0.9", "--scenario", "realistic",
              "--w-proximity", "5", "--out", str(tmp_path / "x"), "--no-progress"])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert "--residual-scale 0.9 (the checkpoint has 0.5)" in err
    assert "--scenario 'realistic' (the checkpoint has 'random')" in err
    assert "--w-proximity" not in err  # agrees with the checkpoint: fine
    assert str(ckpt.with_name("env.json")) in err and not (tmp_path / "x").exists()
    # an explicit --allow-env-change true fine-tunes on the changed env (the committed policy's stage 2 did)
    rc = nsf(["train", "--resume", str(ckpt), "--w-posture", "20", "--allow-env-change", "true", "--timesteps", "256",
              "--n-envs", "2", "--n-steps", "128", "--batch-size", "128", "--eval-every", "100000",
              "--eval-episodes", "1", "--out", str(tmp_path / "y"), "--no-progress"])  # fmt: skip
    assert rc == 0
    kw = json.loads((tmp_path / "y" / "final_model.json").read_text())["env_kwargs"]
    assert kw["w_posture"] == 20.0 and kw["w_proximity"] == 5.0 and kw["residual_scale"] == 0.5


def _copy_run(run, to: Path) -> Path:
    """The smoke run's folder copied (its checkpoints, sidecars and models): a run to resume into."""
    import shutil

    _, out, _ = run
    shutil.copytree(out, to, ignore=shutil.ignore_patterns("tb"))
    return to


RESUME_FLAGS = ["--timesteps", "1024", "--n-envs", "4", "--n-steps", "128", "--batch-size", "256", "--n-epochs", "1",
                "--eval-every", "100000", "--eval-episodes", "1", "--checkpoint-every", "1024", "--no-progress"]  # fmt: skip


def _kw(path: Path) -> dict:
    return json.loads(path.read_text())["env_kwargs"]


def test_resuming_with_a_changed_setting_into_the_same_out_keeps_the_history(run, tmp_path):
    """Issue 30: resuming with --allow-env-change into the run's own --out relabelled its checkpoints (the
    shared env.json was rewritten), so an older checkpoint then resumed on the new settings without a flag.
    Now every checkpoint keeps its own settings, env.json only grows by the change (with its step), and an
    older checkpoint resumes on what it was trained with."""
    out = _copy_run(run, tmp_path / "run")
    ck = out / "checkpoints"
    before = {p.name: p.read_bytes() for p in ck.iterdir()}
    rc = nsf(["train", "--resume", str(ck / "ppo_2048_steps.zip"), "--w-collision", "3", "--allow-env-change", "true",
              "--out", str(out), *RESUME_FLAGS])  # fmt: skip
    assert rc == 0
    # nothing the first run wrote into checkpoints/ was rewritten but env.json, which only gained an entry
    for name, data in before.items():
        if name != "env.json":
            assert (ck / name).read_bytes() == data, name
    env = json.loads((ck / "env.json").read_text())
    assert env["env_kwargs"]["w_collision"] == 10.0  # the first run's settings, as before
    assert env["settings_history"][0]["env_kwargs"]["w_collision"] == 10.0
    change = env["settings_history"][1]
    assert change["from_step"] == 2048 and change["changed"] == {"w_collision": [10.0, 3.0]}
    assert change["resumed_from"] == str(ck / "ppo_2048_steps.zip") and change["env_kwargs"]["w_collision"] == 3.0
    # the new checkpoint says what it was trained with, step by step; the first one written is 1024 new steps in
    new = sorted(set(p.name for p in ck.iterdir()) - set(before))
    assert new == ["ppo_3072_steps.json", "ppo_3072_steps.zip", "ppo_vecnormalize_3072_steps.pkl"]
    meta = json.loads((ck / "ppo_3072_steps.json").read_text())
    assert meta["env_kwargs"]["w_collision"] == 3.0 and meta["settings_history"] == env["settings_history"]
    final = json.loads((out / "final_model.json").read_text())
    assert final["env_kwargs"]["w_collision"] == 3.0 and final["settings_history"] == env["settings_history"]
    # an older checkpoint of the run resumes on its own settings, with no flag and nothing to refuse
    rc = nsf(["train", "--resume", str(ck / "ppo_1024_steps.zip"), "--out", str(tmp_path / "older"), *RESUME_FLAGS])
    assert rc == 0
    assert _kw(tmp_path / "older" / "final_model.json")["w_collision"] == 10.0
    # and resuming it with 10 is not a contradiction, while the newer one's 3 is
    cfg = TrainConfig(resume=str(ck / "ppo_1024_steps.zip"), w_collision=10.0)
    assert resume_config(cfg, given={"w_collision"})[1]["w_collision"] == 10.0
    with pytest.raises(ValueError, match=r"--w-collision 10.0 \(the checkpoint has 3.0\)"):
        resume_config(TrainConfig(resume=str(ck / "ppo_3072_steps.zip"), w_collision=10.0), given={"w_collision"})


def test_a_checkpoint_without_its_own_sidecar_keeps_reading_the_first_settings(run, tmp_path):
    """Checkpoints written before each had its own sidecar read the run's env.json: a resume into their folder
    with a changed setting leaves its env_kwargs alone."""
    out = _copy_run(run, tmp_path / "run")
    ck = out / "checkpoints"
    for p in ck.glob("ppo_*_steps.json"):
        p.unlink()
    env = json.loads((ck / "env.json").read_text())
    del env["settings_history"]
    (ck / "env.json").write_text(json.dumps(env))
    rc = nsf(["train", "--resume", str(ck / "ppo_2048_steps.zip"), "--w-collision", "3", "--allow-env-change", "true",
              "--out", str(out), *RESUME_FLAGS])  # fmt: skip
    assert rc == 0
    after = json.loads((ck / "env.json").read_text())
    assert after["env_kwargs"] == env["env_kwargs"]
    assert [e["from_step"] for e in after["settings_history"]] == [2048]
    assert after["settings_history"][0]["changed"] == {"w_collision": [10.0, 3.0]}
    from nullspace_formation.tools.policy import sidecars

    assert _kw(sidecars(ck / "ppo_1024_steps.zip")[0])["w_collision"] == 10.0
    assert _kw(sidecars(ck / "ppo_3072_steps.zip")[0])["w_collision"] == 3.0


def test_resuming_an_older_checkpoint_into_its_own_out_would_overwrite_later_ones(run, tmp_path, capsys):
    out = _copy_run(run, tmp_path / "run")
    ck = out / "checkpoints"
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    rc = nsf(["train", "--resume", str(ck / "ppo_1024_steps.zip"), "--out", str(out), *RESUME_FLAGS])
    assert rc == 2
    err = capsys.readouterr().err
    assert "resuming at step 1024 into" in err and "ppo_2048_steps.zip" in err and "another --out" in err
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_no_checkpoint_is_written_before_the_first_new_step(run):
    """A resumed run's checkpoint callback counts from the step it starts at, and saving before a new step
    (Ctrl-C at once) writes nothing: the model is the checkpoint it started from."""
    from nullspace_formation.tools.training import AtomicCheckpoints

    _, out, _ = run
    model = PPO.load(out / "checkpoints" / "ppo_2048_steps.zip", device="cpu")
    folder = out / "never"
    cb = AtomicCheckpoints(folder, 1024)
    assert cb.save(model) is None  # before learning started
    cb.init_callback(model)
    cb.on_training_start({}, {})
    assert cb.save(model) is None and not folder.exists()
    model.num_timesteps += 4  # one step of 4 environments
    cb.update_locals({})
    assert cb.on_step() and not folder.exists()  # 4 new steps, not 1024


@pytest.mark.parametrize("damage", ["missing", "truncated"])
def test_resume_without_a_good_normalisation_file_is_an_error(run, tmp_path, damage):
    ckpt = _checkpoint_with_settings(run, tmp_path)
    pkl = ckpt.with_name("ppo_vecnormalize_1024_steps.pkl")
    if damage == "missing":
        pkl.unlink()
    else:
        pkl.write_bytes(pkl.read_bytes()[:200])
    cfg = TrainConfig(out=str(tmp_path / "x"), resume=str(ckpt), **dict(SMOKE, timesteps=64))
    with pytest.raises((FileNotFoundError, ValueError), match="ppo_vecnormalize_1024_steps.pkl") as exc:
        train(cfg, progress=False)
    assert ("missing" if damage == "missing" else "cannot load the VecNormalize") in str(exc.value)


def test_files_are_written_atomically(run, tmp_path):
    """An interrupted write (here a KeyboardInterrupt inside the writer) leaves the previous file intact and no
    temporary file behind; a finished run leaves no temporary file either."""
    from nullspace_formation.tools.policy import write_atomic

    _, out, _ = run
    assert not [p for p in out.rglob(".*") if p.is_file()]
    target = tmp_path / "model.zip"
    target.write_bytes(b"old")

    def half(tmp: Path) -> None:
        tmp.write_bytes(b"half-writ")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, half)
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]
    write_atomic(target, lambda tmp: tmp.write_bytes(b"new"))
    assert target.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_atomic_writes_get_the_umasks_mode(tmp_path, umask):
    """A file written by write_atomic has the mode of any new file of the process: 0o666 less the umask."""
    from nullspace_formation.tools.policy import write_atomic

    old = os.umask(umask)
    try:
        write_atomic(tmp_path / "a.json", lambda t: t.write_text("{}"))
        write_atomic(tmp_path / "b.zip", lambda t: t.write_bytes(b"x"))
    finally:
        os.umask(old)
    for name in ("a.json", "b.zip"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o666 & ~umask, name


def test_a_runs_files_get_the_umasks_mode(run):
    """Models, sidecars, checkpoints, logs and the summary: none private to their owner unless the umask
    says so."""
    _, out, _ = run
    want = 0o666 & ~_umask()
    modes = {str(p.relative_to(out)): oct(stat.S_IMODE(p.stat().st_mode)) for p in out.rglob("*") if p.is_file()}
    assert "summary.json" in modes and "checkpoints/env.json" in modes and "best_model.zip" in modes
    assert {k: v for k, v in modes.items() if v != oct(want)} == {}


def test_ctrl_c_saves_a_checkpoint_and_the_summary(tmp_path):
    """SIGINT to a running train.py: exit code 130, no traceback, a final checkpoint (with its statistics),
    final_model.zip and summary.json saying interrupted."""
    import os
    import signal
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), "--config", str(ROOT / "recipes" / "residual_v0.toml"),
           "--scenario", "random", "--timesteps", "10000000", "--n-envs", "2",
           "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1", "--net-arch", "16", "--eval-every", "100000000",
           "--eval-episodes", "1", "--checkpoint-every", "128", "--out", str(out), "--no-progress"]  # fmt: skip
    # A shell's background job (`make test &`, nohup) starts with SIGINT ignored, and Python then installs no
    # KeyboardInterrupt handler: the child gets SIGINT's default back, as a foreground run has it.
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    try:
        deadline = time.monotonic() + 900
        while not (out / "checkpoints" / "ppo_256_steps.zip").exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint written"
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted at" in stderr, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and 256 <= summary["timesteps"] < 10_000_000
    last = Path(summary["last_checkpoint"])
    assert last.is_file() and last.name == f"ppo_{summary['timesteps']}_steps.zip"
    assert last.with_name(f"ppo_vecnormalize_{summary['timesteps']}_steps.pkl").is_file()
    assert PPO.load(out / "final_model.zip", device="cpu").num_timesteps == summary["timesteps"]
    spec = load_sb3_policy(out / "final_model.zip")  # with its sidecars
    assert spec.env_kwargs["residual_scale"] == 0.3


@pytest.mark.parametrize(
    "args, needle",
    [(["--eval-every", "0"], "--eval-every must be >= 1"),
     (["--checkpoint-every", "-1"], "--checkpoint-every must be >= 1"),
     (["--net-arch", "0"], "--net-arch: expected one or more layer sizes >= 1"),
     (["--n-robots", "7"], "n_robots must be None or an integer from 3 to 6, got 7"),
     (["--w-collision", "-1"], "w_collision must be a number from 0 to 1e6, got -1.0"),
     (["--learning-rate", "0"], "--learning-rate must be in (0, inf]"),
     (["--gamma", "1.5"], "--gamma must be in (0, 1]"),
     (["--obstacle-track", "1001"], "--obstacle-track must be an integer in [2, 1000], got 1001"),
     (["--action-mode", "residul"], "action_mode must be one of"),
     (["--terminate-on-collision", "maybe"], "expected true or false, got 'maybe'")],
)  # fmt: skip
def test_bad_training_arguments_fail_before_any_work(tmp_path, capsys, args, needle):
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as ex:
        _train_script().main([*args, "--out", str(out), "--no-progress"])
    assert ex.value.code == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("where", ["a_file", "under_a_file"])
def test_an_unusable_out_fails_before_any_work(tmp_path, capsys, where):
    (tmp_path / "f").write_text("x")
    out = tmp_path / "f" if where == "a_file" else tmp_path / "f" / "run"
    assert nsf(["train", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"--out {out}" in err and ("is not a directory" in err or "not writable" in err)


def _train_script():
    sys.path.insert(0, str(ROOT))
    try:
        import train as train_script
    finally:
        sys.path.remove(str(ROOT))
    return train_script


def test_resume_from_a_missing_file_names_it(tmp_path):
    cfg = TrainConfig(out=str(tmp_path), resume=str(tmp_path / "nope.zip"), **dict(SMOKE, timesteps=64))
    with pytest.raises(FileNotFoundError, match="nope.zip"):
        train(cfg, progress=False)


def test_toml_config(tmp_path, capsys):
    good = tmp_path / "ppo.toml"
    good.write_text('scenario = "random"\ntimesteps = 5000\nnet_arch = [32, 16]\nlearning_rate = 1e-4\n')
    cfg = TrainConfig.from_toml(good, timesteps=7000, seed=None)
    assert (cfg.scenario, cfg.timesteps, cfg.net_arch, cfg.learning_rate, cfg.seed) == ("random", 7000, (32, 16), 1e-4, 0)
    bad = tmp_path / "bad.toml"
    bad.write_text('scenario = "random"\nlearning_rat = 1e-4\n')
    with pytest.raises(ScenarioError, match="learning_rat: unknown field") as exc:
        TrainConfig.from_toml(bad)
    assert str(bad) in str(exc.value)
    # through train.py: argparse's usage error (exit 2) with the message
    sys.path.insert(0, str(ROOT))
    try:
        import train as train_script
    finally:
        sys.path.remove(str(ROOT))
    with pytest.raises(SystemExit) as ex:
        train_script.main(["--config", str(bad)])
    assert ex.value.code == 2
    err = capsys.readouterr().err
    assert "learning_rat" in err and str(bad) in err
    # and through nsf train
    assert nsf(["train", "--config", str(bad)]) == 2
    assert "learning_rat: unknown field" in capsys.readouterr().err


def test_train_py_help_runs():
    res = subprocess.run([sys.executable, str(ROOT / "train.py"), "--help"], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)  # fmt: skip
    assert res.returncode == 0, res.stderr
    for flag in ("--config", "--timesteps", "--n-envs", "--seed", "--resume", "--eval-every", "--learning-rate",
                 "--net-arch", "--no-progress"):
        assert flag in res.stdout, flag


def test_summary_splits_the_wall_time_into_rollouts_updates_and_evaluations(run):
    _, out, summary = run
    t = dict(summary["timing"])
    assert t.pop("teacher_s") == 0.0  # no --init-from: no teacher phase, which runs before learn's wall time
    assert set(t) == {"rollout_s", "update_s", "eval_and_checkpoint_s"}
    assert all(v > 0 for v in t.values()), t  # the smoke run evaluates and checkpoints every 1024 steps
    assert sum(t.values()) == pytest.approx(summary["wall_s"], rel=1e-9)
    hist = json.loads((out / "eval_log.json").read_text())["history"]
    assert {"success_rate", "baseline_success_rate", "collision_rate"} <= set(hist[0])


def test_a_residual_over_baseline_plus_is_trained_evaluated_and_scored_on_it(run, tmp_path):
    """``--inter-robot-avoidance true`` trains the residual over ``baseline_plus``: the setting rides in the
    sidecars' ``controller``, the policy acts on it when scored, and resuming keeps it."""
    cfg = TrainConfig(**{**RESIDUAL, "inter_robot_avoidance": True}, w_residual=0.5)
    kw = cfg.env_kwargs()
    assert kw["controller"] == {"inter_robot_avoidance": True} and kw["w_residual"] == 0.5
    assert "controller" not in TrainConfig(**RESIDUAL).env_kwargs()
    ckpt = _checkpoint_with_settings(run, tmp_path, controller={"inter_robot_avoidance": True})
    spec = load_sb3_policy(ckpt)
    assert spec.env_kwargs["controller"] == {"inter_robot_avoidance": True}
    from nullspace_formation.physics import config as C

    # the scorer builds the policy's episodes from spec.env_kwargs: there the controller avoids robot pairs
    task = FormationTask(2, "random", **spec.env_kwargs)
    assert np.all(task.batch.cfg[:, C.PAIR_ON] == 1.0)
    assert np.all(FormationTask(2, "random", **make_policy("baseline").env_kwargs).batch.cfg[:, C.PAIR_ON] == 0.0)
    with pytest.raises(ValueError, match=r"--inter-robot-avoidance False \(the checkpoint has True\)"):
        train(TrainConfig(out=str(tmp_path / "x"), resume=str(ckpt), **dict(SMOKE, timesteps=64, inter_robot_avoidance=False)),
              progress=False, given={"inter_robot_avoidance"})  # fmt: skip


def test_a_shared_per_robot_policy_trains_saves_scores_and_resumes(tmp_path):
    """``--shared-policy true``: one policy acts for every robot on its own view (agent slots); the sidecars
    mark it, scoring runs it robot by robot, and resuming keeps the kind (a contradicting flag is an error)."""
    cfg = TrainConfig(out=str(tmp_path / "s"), shared_policy=True, **dict(SMOKE, timesteps=1536, n_steps=64))
    summary = train(cfg, progress=False)
    for f in ("best_model.json", "final_model.json", "checkpoints/env.json"):
        assert json.loads((tmp_path / "s" / f).read_text())["policy_kind"] == "shared_agents", f
    # SB3 counts agent-slot steps: an env step is N = 3 of them
    assert summary["env_steps_per_s"] == pytest.approx(1536 / 3 / summary["wall_s"], rel=1e-9)
    spec = load_sb3_policy(tmp_path / "s" / "final_model.zip")
    rows = run_episodes(SuiteEntry("random"), [VALIDATION_SEED_START], spec)
    assert np.isfinite(rows[0]["primary_cost"])
    with pytest.raises(ValueError, match="--shared-policy False contradicts the checkpoint"):
        train(TrainConfig(out=str(tmp_path / "x"), resume=str(tmp_path / "s" / "final_model.zip"), shared_policy=False,
                          **dict(SMOKE, timesteps=64)), progress=False, given={"shared_policy"})  # fmt: skip


def test_a_shared_policy_on_several_n_trains_once_and_acts_for_every_n(tmp_path):
    """``--shared-robots 3 5``: one run on formations of 3 and 5 robots, every slot padded to 5; the sidecars
    record the padding, scoring runs the same model on N = 3, 4 and 5 (not 6), resuming keeps the formations,
    and the flag is checked before anything is built."""
    from nullspace_formation.rl.observation import padded_agent_obs_size

    cfg = TrainConfig(out=str(tmp_path / "m"), shared_policy=True, shared_robots=(3, 5),
                      **dict(SMOKE, timesteps=2 * 64 * 4 * 8, n_steps=64, eval_every=10**6))  # fmt: skip
    summary = train(cfg, progress=False)
    meta = json.loads((tmp_path / "m" / "final_model.json").read_text())
    assert meta["agent_obs_robots"] == 5 and meta["shared_robots"] == [3, 5]
    assert meta["observation_size"] == padded_agent_obs_size(5, 4)
    # 4 environments of each N: 32 slots, 8 environments; an env step is 4 slot steps on average
    assert summary["env_steps_per_s"] == pytest.approx(cfg.timesteps / 4 / summary["wall_s"], rel=1e-9)
    # the evaluations ran both N on the validation seeds: the baseline's rates are those of both entries
    base = [r for n in (3, 5) for r in run_episodes(SuiteEntry("random", None, n), [VALIDATION_SEED_START,
                                                    VALIDATION_SEED_START + 1], make_policy("baseline"))]  # fmt: skip
    assert summary["final_validation"]["baseline_collision_rate"] == pytest.approx(np.mean([r["collided"] for r in base]))
    assert summary["final_validation"]["baseline_primary_cost"] == pytest.approx(np.mean([r["primary_cost"] for r in base]))
    spec = load_sb3_policy(tmp_path / "m" / "final_model.zip")
    for n in (3, 4, 5):
        rows = run_episodes(SuiteEntry("random", None, n), [VALIDATION_SEED_START], spec)
        assert np.isfinite(rows[0]["primary_cost"]), n
    with pytest.raises(ValueError, match="formations of up to 5 robots, the task has 6"):
        run_episodes(SuiteEntry("random", None, 6), [VALIDATION_SEED_START], spec)
    resumed = tmp_path / "m" / "final_model.zip"
    # resuming keeps the formations (and the flags need not repeat them)
    train(TrainConfig(out=str(tmp_path / "r"), resume=str(resumed), **dict(SMOKE, timesteps=64, eval_every=10**6)),
          progress=False, given={"timesteps"})  # fmt: skip
    assert json.loads((tmp_path / "r" / "final_model.json").read_text())["shared_robots"] == [3, 5]
    with pytest.raises(ValueError, match="give either --n-robots or --shared-robots, not both"):
        train(TrainConfig(out=str(tmp_path / "x"), resume=str(resumed), n_robots=4, allow_env_change=True,
                          **dict(SMOKE, timesteps=64)), progress=False, given={"n_robots"})  # fmt: skip
    with pytest.raises(ValueError, match=r"--shared-robots \[3, 4\] contradicts the checkpoint's \[3, 5\]"):
        train(TrainConfig(out=str(tmp_path / "x"), resume=str(resumed), shared_policy=True, shared_robots=(3, 4),
                          **dict(SMOKE, timesteps=64)), progress=False, given={"shared_robots"})  # fmt: skip
    for bad, match in [({"shared_robots": (3, 5)}, "add --shared-policy true"),
                       ({"shared_policy": True, "shared_robots": (3, 7)}, "--shared-robots must be an integer from 3 to 6, got 7"),
                       ({"shared_policy": True, "shared_robots": (4, 4)}, "different integers"),
                       ({"shared_policy": True, "shared_robots": (3, 5), "n_robots": 4}, "not both")]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            TrainConfig(out=str(tmp_path / "y"), **bad).validate()


def test_resume_reads_and_writes_the_controller_fields_of_the_sidecar(tmp_path):
    """``inter_robot_avoidance`` and ``obstacle_track`` ride in the sidecar's ``controller`` table: a resumed
    run takes both from it, a flag that contradicts one is an error naming it, and an allowed change writes
    the new value there (the default value leaves the table)."""
    model = tmp_path / "m.zip"
    model.write_bytes(b"")
    saved = {"scenario": "realistic", "controller": {"inter_robot_avoidance": True, "obstacle_track": 10}}
    (tmp_path / "m.json").write_text(json.dumps({"env_kwargs": saved}))
    cfg, kw = resume_config(TrainConfig(resume=str(model), **RESIDUAL), given=set())
    assert cfg.inter_robot_avoidance is True and cfg.obstacle_track == 10 and kw["controller"] == saved["controller"]
    assert cfg.env_kwargs()["controller"] == saved["controller"]
    with pytest.raises(ValueError, match=r"--obstacle-track 5 \(the checkpoint has 10\)"):
        resume_config(TrainConfig(resume=str(model), obstacle_track=5, **RESIDUAL), given={"obstacle_track"})
    cfg, kw = resume_config(TrainConfig(resume=str(model), obstacle_track=2, allow_env_change=True, **RESIDUAL),
                            given={"obstacle_track"})  # fmt: skip
    assert cfg.obstacle_track == 2 and kw["controller"] == {"inter_robot_avoidance": True}
    # a sidecar written before these fields (no controller table) resumes on the scenario's own controller
    (tmp_path / "m.json").write_text(json.dumps({"env_kwargs": {"scenario": "realistic"}}))
    cfg, kw = resume_config(TrainConfig(resume=str(model), **RESIDUAL), given=set())
    assert cfg.inter_robot_avoidance is False and cfg.obstacle_track == 2 and "controller" not in cfg.env_kwargs()
