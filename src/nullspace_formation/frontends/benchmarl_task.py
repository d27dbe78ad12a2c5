"""BenchMARL: the formation as a task of BenchMARL's Python ``Experiment`` API (its ``TaskClass`` and ``Task``).

The env is :class:`~nullspace_formation.frontends.torchrl_env.NullSpaceFormationTorchRLEnv`, batched: BenchMARL's
``on_policy_n_envs_per_worker`` formations step in one core call, each robot an agent of the group ``"agents"``,
``"state"`` (the whole formation's observation) the centralised critic's input (MAPPO, MADDPG, ...)::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from nullspace_formation.frontends.benchmarl_task import NullSpaceFormationTask

    task = NullSpaceFormationTask.RANDOM.get_task({"max_episode_steps": 200})
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
               seed=0, config=ExperimentConfig.get_from_yaml()).run()

BenchMARL's ``run.py task=...`` knows only the tasks of its own registry (its ``conf/task`` folder); this task is
for the Python API. Its config is :class:`TaskConfig` (``get_task()`` without a config takes its defaults;
``get_from_yaml(path)`` reads a YAML file of its fields). Continuous actions only (residual or direct).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from benchmarl.environments.common import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

from .torchrl_env import NullSpaceFormationTorchRLEnv


@dataclass
class TaskConfig:
    """The task's config: the env's arguments (:class:`~.torchrl_env.NullSpaceFormationTorchRLEnv`), the
    scenario aside (the task's name). ``max_episode_steps`` None: the scenario's horizon; it is also BenchMARL's
    ``max_steps``, the length of its evaluation rollouts. ``env_kwargs``: any other argument of
    :class:`~nullspace_formation.rl.task.FormationTask` (reward weights, ``controller``, ...)."""

    max_episode_steps: int | None = None
    n_robots: int | None = None
    action_mode: str = "residual"
    residual_scale: float = 0.3
    terminate_on_collision: bool = True
    stagger_episodes: bool = False
    env_kwargs: dict[str, Any] = field(default_factory=dict)


def task_config(config: dict[str, Any] | None) -> dict[str, Any]:
    """``config`` checked against :class:`TaskConfig` (a TypeError names an unknown key), defaults filled in."""
    config = dict(config or {})
    unknown = [k for k in config if k not in {f.name for f in fields(TaskConfig)}]
    if unknown:
        raise TypeError(f"unknown key {unknown[0]!r} in the NullSpaceFormation task's config (its keys: "
                        f"{', '.join(f.name for f in fields(TaskConfig))})")  # fmt: skip
    return asdict(TaskConfig(**config))


def _base(env: EnvBase) -> NullSpaceFormationTorchRLEnv:
    """The formation env under BenchMARL's ``TransformedEnv`` wrappers."""
    while not isinstance(env, NullSpaceFormationTorchRLEnv):
        env = env.base_env
    return env


class NullSpaceFormationTaskClass(TaskClass):
    """How BenchMARL makes and reads the env of a :class:`NullSpaceFormationTask` (``name``: the scenario)."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:  # fmt: skip
        if not continuous_actions:
            raise ValueError("the NullSpaceFormation task has continuous actions only (residual or direct)")
        cfg = task_config(self.config)
        kwargs = {**cfg.pop("env_kwargs"), **cfg}
        scenario = self.name.lower()
        return lambda: NullSpaceFormationTorchRLEnv(num_envs, seed=seed, device=device, scenario=scenario, **kwargs)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(_base(env).task.horizon.max())

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return _base(env).group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        del spec["state"]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        return None

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched.clone()

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return "nullspace_formation"


class NullSpaceFormationTask(Task):
    """The tasks: one per training scenario (the default family ``random`` and the sensing family
    ``realistic``, ``envs/``)."""

    RANDOM = None
    REALISTIC = None

    @staticmethod
    def associated_class() -> type[NullSpaceFormationTaskClass]:
        return NullSpaceFormationTaskClass

    def get_task(self, config: dict[str, Any] | None = None) -> NullSpaceFormationTaskClass:
        """The task with ``config`` (:class:`TaskConfig`'s fields; its defaults without one)."""
        return NullSpaceFormationTaskClass(name=self.name, config=task_config(config))

    def get_from_yaml(self, path: str | None = None) -> NullSpaceFormationTaskClass:
        """The task with the config of the YAML file ``path`` (:class:`TaskConfig`'s defaults without one: the
        package ships no file in BenchMARL's ``conf/task`` folder)."""
        if path is None:
            return self.get_task()
        import yaml  # (BenchMARL's hydra brings PyYAML)

        with open(path) as f:
            return self.get_task(yaml.safe_load(f) or {})

