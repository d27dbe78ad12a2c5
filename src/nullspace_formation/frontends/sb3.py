"""Stable-Baselines3 adapter: an SB3 ``VecEnv`` over the native batched task (no per-env Python objects).

``make_vec_env(num_envs, seed=None, **env_kwargs)`` returns a :class:`NullSpaceFormationSB3VecEnv` that
steps all environments in one batched core call and follows SB3's conventions: same-step reset of a
finished environment with its last observation in ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]``; ``seed``, ``render``, ``get_attr``, ``set_attr``, ``env_method`` and
``env_is_wrapped``. It works under ``VecNormalize`` and ``VecMonitor``. Requires the ``train`` extra.

SB3's infos hold only what SB3 reads (the terminal observation and the truncation flag); the rest of each
step is in the batched task (``venv.task``). :meth:`NullSpaceFormationSB3VecEnv.add_step_observer` calls a
function with the task after every step, before the environments that ended restart, for statistics of the
episodes as they end (:class:`~nullspace_formation.tools.curve.LearningCurve` prints a learning curve so).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from ..rl.streams import Streams
from ..rl.task import FormationTask
from ..rl.validation import check_bool, check_setting
from .env import RESET_OPTIONS, EpisodeStagger, check_reset_options, check_seed, seeded_generators

#: ``observer(task, ended)`` after a step: the task's arrays hold the step's results, ``ended`` (B,) bool.
StepObserver = Callable[[FormationTask, np.ndarray], None]

#: Attributes every sub-environment shares (they belong to the one batched task).
SHARED_ATTRS = ("action_mode", "residual_scale", "weights", "terminate_on_collision", "k_obs", "dt", "n",
                "scenario", "family", "source")  # fmt: skip
#: At most this many sub-environments are drawn by ``render`` / ``get_images``.
MAX_RENDERED = 16


class _SubEnv:
    """What ``get_attr`` / ``env_method`` see of sub-environment ``i``."""

    def __init__(self, vec: NullSpaceFormationSB3VecEnv, i: int) -> None:
        self._vec = vec
        self._i = i

    @property
    def render_mode(self) -> str | None:
        return self._vec.render_mode

    @property
    def observation_space(self):
        return self._vec.observation_space

    @property
    def action_space(self):
        return self._vec.action_space

    def info(self) -> dict[str, Any]:
        """The true state and diagnostics of this sub-environment (as the gymnasium env's ``info``)."""
        return self._vec.task.infos(self._i)

    def render(self) -> np.ndarray:
        return self._vec.frame(self._i)

    def action_masks(self) -> np.ndarray:
        """(C,) the valid picks of ``action_mode="choice"`` (sb3-contrib's ``MaskablePPO`` asks each one)."""
        return self._vec.masks()[self._i]

    def __getattr__(self, name: str) -> Any:
        if name in SHARED_ATTRS:
            return getattr(self._vec.task, name)
        raise AttributeError(f"sub-environment has no attribute {name!r}")


class NullSpaceFormationSB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` of ``num_envs`` formation environments (see the module docstring).

    Args:
        num_envs: number of environments.
        seed: seeds the environments with ``seed + i`` at the first reset (as ``VecEnv.seed`` does).
        render_mode: ``"rgb_array"`` or None.
        max_episode_steps: truncation length; default the scenario's horizon.
        stagger_episodes: the episode that ``reset()`` starts in each environment ends after a number of
            steps drawn from its seed, 1 to the horizon
            (:class:`~nullspace_formation.frontends.env.EpisodeStagger`).
        **env_kwargs: as :class:`~nullspace_formation.frontends.env.NullSpaceFormationEnv`.
    """

    def __init__(self, num_envs: int, seed: int | None = None, render_mode: str | None = None,
                 max_episode_steps: int | None = None, stagger_episodes: bool = False,
                 **env_kwargs: Any) -> None:  # fmt: skip
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        steps = check_setting("max_episode_steps", max_episode_steps)
        self.stagger_episodes = check_bool("stagger_episodes", stagger_episodes)
        self._observers: list[StepObserver] = []
        self._on_reset: list[Callable[[], None]] = []
        self.task = FormationTask(num_envs, **env_kwargs)
        self._stagger = EpisodeStagger(self.task.num_envs) if self.stagger_episodes else None
        if steps is not None:
            self.task.horizon[:] = steps
        self.render_mode = render_mode
        self._views = [_SubEnv(self, i) for i in range(self.task.num_envs)]
        self._streams = Streams(seeded_generators(None, self.task.num_envs))  # one generator per environment
        self._actions: np.ndarray | None = None
        self._masks: np.ndarray | None = None
        self._renderer = None
        self._closed = False
        super().__init__(self.task.num_envs, self.task.single_observation_space(), self.task.single_action_space())
        if seed is not None:
            self.seed(seed)

    # ---- stepping
    def reset(self):
        if self._closed:
            raise RuntimeError("NullSpaceFormationSB3VecEnv: reset() called on a closed environment")
        for opts in self._options:  # VecEnv.set_options, checked before anything changes
            check_reset_options(opts, RESET_OPTIONS, "NullSpaceFormationSB3VecEnv")
        for i, s in enumerate(self._seeds):
            if s is not None:
                self._streams.set(i, seeded_generators([s], 1)[0])
        seeds = list(self._seeds)
        self._reset_seeds()
        self._reset_options()
        self.task.reset_envs(np.arange(self.num_envs), self._streams)
        if self._stagger is not None:
            for i, s in enumerate(seeds):
                if s is not None:
                    self._stagger.seed(i, s)
            self._stagger.cut(self.task, np.arange(self.num_envs))
        for on_reset in self._on_reset:
            on_reset()
        self._masks = None
        return self.task.obs.copy()

    def masks(self) -> np.ndarray:
        """(B, C) the valid picks at the current observations, computed once per step for the B sub-environments
        that ``MaskablePPO`` asks one by one (``env_method("action_masks")``)."""
        if self._masks is None:
            self._masks = self.task.action_masks()
        return self._masks

    def add_step_observer(self, observer: StepObserver, on_reset: Callable[[], None] | None = None) -> None:
        """Call ``observer(task, ended)`` after every step, before the environments that ended restart: the
        task's arrays (``reward``, ``ev``, ``terminated``, ...) hold the step's results, ``ended`` (B,) bool
        marks the episodes that ended in it. ``on_reset()`` after every ``reset()``, which cuts the episodes
        short (SB3 resets at the start of each ``learn``)."""
        if not callable(observer):
            raise TypeError(f"observer must be callable, got {observer!r}")
        if on_reset is not None and not callable(on_reset):
            raise TypeError(f"on_reset must be callable or None, got {on_reset!r}")
        self._observers.append(observer)
        if on_reset is not None:
            self._on_reset.append(on_reset)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        return super().seed(check_seed(seed))

    def step_async(self, actions: np.ndarray) -> None:
        if self._closed:
            raise RuntimeError("NullSpaceFormationSB3VecEnv: step() called on a closed environment")
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        t = self.task
        t.step(self._actions)
        self._masks = None
        obs = t.obs.copy()
        rew = t.reward.astype(np.float32)
        dones = t.terminated | t.truncated
        for observer in self._observers:
            observer(t, dones)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        done = np.flatnonzero(dones)
        if done.size:
            for i in done:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(t.truncated[i] and not t.terminated[i])  # as SB3
            t.reset_envs(done, self._streams)
            obs[done] = t.obs[done]
        return obs, rew, dones, infos

    def close(self) -> None:
        self._renderer = None
        self._closed = True

    # ---- rendering
    def frame(self, i: int) -> np.ndarray:
        from .render import FrameRenderer

        if self._renderer is None:
            self._renderer = FrameRenderer(width=320, height=320)
        return self._renderer.frame(self.task, i)

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None for _ in range(self.num_envs)]
        return [self.frame(i) for i in range(min(self.num_envs, MAX_RENDERED))]

    # ---- attributes and methods
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self._views[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        idx = list(self._get_indices(indices))
        if attr_name == "render_mode":
            self.render_mode = value
            return
        if attr_name not in SHARED_ATTRS or not hasattr(self.task, attr_name):
            raise AttributeError(f"cannot set {attr_name!r}: settable attributes are {list(SHARED_ATTRS)}")
        if sorted(idx) != list(range(self.num_envs)):
            raise ValueError(f"{attr_name!r} is shared by all sub-environments of the batched core; set it for all")
        setattr(self.task, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return [getattr(self._views[i], method_name)(*method_args, **method_kwargs) for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def make_vec_env(num_envs: int, seed: int | None = None, **env_kwargs: Any) -> NullSpaceFormationSB3VecEnv:
    """An SB3 ``VecEnv`` of ``num_envs`` batched formation environments (``env_kwargs`` as ``gym.make``)."""
    return NullSpaceFormationSB3VecEnv(num_envs, seed=seed, **env_kwargs)
