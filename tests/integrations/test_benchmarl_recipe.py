"""BenchMARL: the package's task (``frontends.benchmarl_task``) and the recipe ``examples/benchmarl_mappo.py``
(docs/integrations.md, "BenchMARL"): BenchMARL's ``Experiment`` runs IPPO and MAPPO on the batched multi-agent
TorchRL env for a few iterations. Runs where BenchMARL is installed (the CI job ``benchmarl``)."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import pytest
from docblocks import recipe
from example_scripts import load_example

pytest.importorskip("benchmarl", reason="the CI job 'benchmarl' installs BenchMARL")

from nullspace_formation.frontends.benchmarl_task import NullSpaceFormationTask, TaskConfig  # noqa: E402
from nullspace_formation.frontends.torchrl_env import NullSpaceFormationTorchRLEnv  # noqa: E402

HORIZON = 16


def test_the_task_makes_the_batched_env_and_names_its_specs():
    task = NullSpaceFormationTask.RANDOM.get_task({"max_episode_steps": HORIZON, "n_robots": 4})
    assert task.config == {**TaskConfig().__dict__, "max_episode_steps": HORIZON, "n_robots": 4}
    assert pickle.loads(pickle.dumps(task)) == task  # BenchMARL pickles it into the experiment's folder
    env = task.get_env_fun(num_envs=8, continuous_actions=True, seed=0, device="cpu")()
    assert isinstance(env, NullSpaceFormationTorchRLEnv) and env.batch_size == (8,) and env.task.n == 4
    assert task.group_map(env) == {"agents": [f"robot_{i}" for i in range(4)]} and task.max_steps(env) == HORIZON
    assert set(task.observation_spec(env).keys(True, True)) == {("agents", "observation")}
    assert task.observation_spec(env)["agents", "observation"].shape == (4, env.observation_spec["agents",
                                                                                                   "observation"].shape[-1])  # fmt: skip
    assert list(task.state_spec(env).keys()) == ["state"] and task.action_spec(env)["agents", "action"].shape == (4, 2)
    assert task.info_spec(env) is None and task.action_mask_spec(env) is None
    assert not task.supports_discrete_actions() and task.env_name() == "nullspace_formation"


def test_the_config_is_checked_and_read_from_yaml(tmp_path):
    with pytest.raises(TypeError, match="unknown key 'horizon' in the NullSpaceFormation task's config"):
        NullSpaceFormationTask.RANDOM.get_task({"horizon": 5})
    with pytest.raises(ValueError, match="continuous actions only"):
        NullSpaceFormationTask.RANDOM.get_task().get_env_fun(2, continuous_actions=False, seed=0, device="cpu")
    path = tmp_path / "realistic.yaml"
    path.write_text("max_episode_steps: 40\nterminate_on_collision: false\nenv_kwargs: {w_effort: 0.5}\n")
    task = NullSpaceFormationTask.REALISTIC.get_from_yaml(str(path))
    assert task.name == "REALISTIC" and task.config["max_episode_steps"] == 40
    env = task.get_env_fun(2, continuous_actions=True, seed=1, device="cpu")()
    assert env.task.source.name == "realistic" and not env.task.terminate_on_collision
    assert NullSpaceFormationTask.RANDOM.get_from_yaml().config == TaskConfig().__dict__


@pytest.mark.parametrize("algorithm", ["ippo", "mappo"])
def test_benchmarl_runs_ippo_and_mappo(algorithm, tmp_path):
    example = load_example("benchmarl_mappo")
    out = example.train(algorithm, iterations=3, num_envs=8, frames_per_batch=256, max_episode_steps=HORIZON,
                        minibatch=128, epochs=1, seed=0, out=str(tmp_path), evaluation=True)  # fmt: skip
    assert out["iterations"] == 3 and out["frames"] == 3 * 256
    # staggered first episodes: some end in every iteration, each with a finite (negative: costs) return
    assert len(out["returns"]) == 3 and all(math.isfinite(r) and r < 0 for r in out["returns"])
    logged = {p.stem for p in (Path(out["folder"]) / "scalars").glob("*.csv")}
    assert {"collection_agents_reward_episode_reward_mean", "eval_reward_episode_reward_mean",
            "train_agents_loss_critic"} <= logged  # fmt: skip


def test_the_recipe_block_runs_ippo_and_mappo(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # BenchMARL logs into the working directory
    ns: dict = {}
    exec(compile(recipe("benchmarl"), "docs/integrations.md", "exec"), ns)
    runs = ns["experiments"]
    assert sorted(runs) == ["IppoConfig", "MappoConfig"]
    for experiment in runs.values():
        assert experiment.n_iters_performed == 3 and experiment.total_frames == 3 * 32 * 64
        assert math.isfinite(experiment.mean_return)
    assert len(list(tmp_path.glob("ippo_random_mlp_*"))) == 1 and len(list(tmp_path.glob("mappo_random_mlp_*"))) == 1
