"""The batched multi-agent form: B environments x N agents as one SB3 ``VecEnv`` with a slot per agent.

For parameter sharing: one policy acts for every robot of every environment. Slot ``b * N + i`` is agent
``robot_i`` of environment ``b``; its observation is the PettingZoo env's (:mod:`nullspace_formation.frontends.pettingzoo_env`)
and its action ``Box(-1, 1, (2,))``. Every slot of an environment receives the team reward and ends when the
environment ends; environments reset on the same step (SB3 convention, ``terminal_observation`` in each
slot's info). One batched core call steps all B environments.

With ``pad_to=M`` every slot observes :func:`~nullspace_formation.rl.observation.pad_agent_obs`'s layout for
``M`` robots, whatever the formation's N: :class:`MixedAgentSlotsVecEnv` (``make_agent_vec_env(..., n_robots=(3,
4, 5, 6))``) then trains one policy on formations of several N at once, and the policy acts on any of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from ..rl.observation import OBS_CLIP, agent_obs_size, agent_observe, pad_agent_obs, padded_agent_obs_size
from ..rl.streams import Streams
from ..rl.task import FormationTask
from ..rl.validation import check_robot_counts, check_setting
from ..scenarios.family import MAX_ROBOTS
from .env import RESET_OPTIONS, check_reset_options, check_seed, seeded_generators


class _SlotsVecEnv(VecEnv):
    """What every slot shares: the attributes and methods are the whole env's (one batched task or several),
    not a sub-environment's."""

    def close(self) -> None:
        pass

    def _check_options(self) -> None:
        """The options of ``VecEnv.set_options``: none is accepted (an unknown one is an error, not ignored)."""
        for opts in self._options:
            check_reset_options(opts, RESET_OPTIONS, type(self).__name__)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError("agent slots share batched tasks; set their options when you build the env")

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


class AgentSlotsVecEnv(_SlotsVecEnv):
    """``num_envs * N`` agent slots over ``num_envs`` batched environments (see the module docstring)."""

    def __init__(self, num_envs: int, seed: int | None = None, max_episode_steps: int | None = None,
                 pad_to: int | None = None, **env_kwargs: Any) -> None:  # fmt: skip
        steps = check_setting("max_episode_steps", max_episode_steps)
        self.task = FormationTask(num_envs, **env_kwargs)
        if pad_to is not None and not (isinstance(pad_to, int) and self.task.n <= pad_to <= MAX_ROBOTS):
            raise ValueError(f"pad_to must be an integer in [N, {MAX_ROBOTS}] = [{self.task.n}, {MAX_ROBOTS}], "
                             f"got {pad_to!r}")  # fmt: skip
        self.pad_to = pad_to
        if steps is not None:
            self.task.horizon[:] = steps
        self.n_agents = self.task.n
        self.n_envs = self.task.num_envs
        self.render_mode = None
        self._obs = np.zeros((self.n_envs, self.n_agents, agent_obs_size(self.n_agents, self.task.k_obs)),
                             dtype=np.float32)  # fmt: skip
        k = self.task.k_obs
        size = self._obs.shape[2] if pad_to is None else padded_agent_obs_size(pad_to, k)
        self._rngs = Streams(seeded_generators(None, self.n_envs))  # one stream per environment
        self._actions: np.ndarray | None = None
        super().__init__(self.n_envs * self.n_agents, spaces.Box(-OBS_CLIP, OBS_CLIP, (size,), np.float32),
                         spaces.Box(-1.0, 1.0, (2,), np.float32))  # fmt: skip
        if seed is not None:
            self.seed(seed)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds the B environments with ``seed + b`` at the next reset (one seed per environment, not slot)."""
        seed = check_seed(seed)
        if seed is None:
            return [None] * self.num_envs
        self._env_seeds = [seed + b for b in range(self.n_envs)]
        return [seed + b for b in range(self.n_envs) for _ in range(self.n_agents)]

    def reset(self):
        self._check_options()
        seeds = getattr(self, "_env_seeds", None)
        if seeds is not None:
            self._rngs = Streams(seeded_generators(seeds, self.n_envs))
            self._env_seeds = None
        self.task.reset_envs(np.arange(self.n_envs), self._rngs)
        t = self.task
        agent_observe(t.state, t.ev, t.batch, t.k_obs, out=self._obs)
        return self._slots()

    def _slots(self) -> np.ndarray:
        """(B * N, D) the slots' observations (padded with ``pad_to``), a new array."""
        obs = self._obs if self.pad_to is None else pad_agent_obs(self._obs, self.task.k_obs, self.pad_to)
        return obs.reshape(self.num_envs, -1).copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        t = self.task
        a = np.asarray(self._actions)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2) (one row per agent slot), got {a.shape}")
        t.step(a.reshape(self.n_envs, 2 * self.n_agents))
        agent_observe(t.state, t.ev, t.batch, t.k_obs, out=self._obs)
        obs = self._slots()
        done_env = t.terminated | t.truncated
        rew = np.repeat(t.reward, self.n_agents).astype(np.float32)
        dones = np.repeat(done_env, self.n_agents)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        ended = np.flatnonzero(done_env)
        if ended.size:
            for b in ended:
                for i in range(self.n_agents):
                    s = b * self.n_agents + i
                    infos[s]["terminal_observation"] = obs[s].copy()
                    infos[s]["TimeLimit.truncated"] = bool(t.truncated[b] and not t.terminated[b])  # as SB3
            t.reset_envs(ended, self._rngs)
            agent_observe(t.state, t.ev, t.batch, t.k_obs, out=self._obs, idx=ended)
            fresh = self._slots()
            slots = (ended[:, None] * self.n_agents + np.arange(self.n_agents)).ravel()
            obs[slots] = fresh[slots]
        return obs, rew, dones, infos

    def joint_actions(self, slot_actions: np.ndarray) -> np.ndarray:
        """(B * N, 2) slot actions as the gymnasium env's joint actions (B, 2N)."""
        return np.asarray(slot_actions).reshape(self.n_envs, 2 * self.n_agents)


class MixedAgentSlotsVecEnv(_SlotsVecEnv):
    """Agent slots of formations of several N side by side: ``num_envs`` environments of each N in
    ``n_robots`` (one :class:`AgentSlotsVecEnv` each, every slot padded to ``max(n_robots)`` robots), their slots
    concatenated in the order of ``n_robots``. Environment ``b`` of the j-th N is seeded ``seed + j * num_envs
    + b``."""

    def __init__(self, num_envs: int, n_robots: Sequence[int], seed: int | None = None,
                 max_episode_steps: int | None = None, **env_kwargs: Any) -> None:  # fmt: skip
        ns = list(check_robot_counts("n_robots", n_robots))
        pad = max(ns)
        self.parts = [AgentSlotsVecEnv(num_envs, max_episode_steps=max_episode_steps, pad_to=pad, n_robots=n,
                                       **env_kwargs) for n in ns]  # fmt: skip
        self.n_robots = ns
        self.pad_to = pad
        self._bounds = np.cumsum([0] + [p.num_envs for p in self.parts])
        first = self.parts[0]
        self.render_mode = None
        super().__init__(int(self._bounds[-1]), first.observation_space, first.action_space)
        if seed is not None:
            self.seed(seed)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        seed = check_seed(seed)
        out: list[int | None] = []
        for j, part in enumerate(self.parts):
            out += part.seed(None if seed is None else seed + j * part.n_envs)
        return out

    def reset(self):
        self._check_options()
        return np.concatenate([p.reset() for p in self.parts])

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2) (one row per agent slot), got {a.shape}")
        for j, part in enumerate(self.parts):
            part.step_async(a[self._bounds[j] : self._bounds[j + 1]])

    def step_wait(self) -> VecEnvStepReturn:
        results = [p.step_wait() for p in self.parts]
        infos: list[dict[str, Any]] = []
        for r in results:
            infos += r[3]
        return (np.concatenate([r[0] for r in results]), np.concatenate([r[1] for r in results]),
                np.concatenate([r[2] for r in results]), infos)  # fmt: skip


def slot_observations(task: FormationTask, pad_to: int | None = None) -> np.ndarray:
    """(B * N, D) the agent observations of ``task``'s B environments, slot ``b * N + i`` for robot ``i`` of
    environment ``b`` (padded to ``pad_to`` robots when given): what a shared policy acts on."""
    aobs = agent_observe(task.state, task.ev, task.batch, task.k_obs)
    if pad_to is not None:
        aobs = pad_agent_obs(aobs, task.k_obs, pad_to)
    return aobs.reshape(task.num_envs * task.n, aobs.shape[2])


def make_agent_vec_env(num_envs: int, seed: int | None = None, n_robots: int | Sequence[int] | None = None,
                       **env_kwargs: Any) -> AgentSlotsVecEnv | MixedAgentSlotsVecEnv:  # fmt: skip
    """An SB3 ``VecEnv`` with one slot per agent over ``num_envs`` batched environments; with a sequence of
    ``n_robots``, ``num_envs`` environments of each N (:class:`MixedAgentSlotsVecEnv`, padded slots)."""
    if isinstance(n_robots, (list, tuple)):
        return MixedAgentSlotsVecEnv(num_envs, n_robots, seed=seed, **env_kwargs)
    if n_robots is not None:
        env_kwargs["n_robots"] = n_robots
    return AgentSlotsVecEnv(num_envs, seed=seed, **env_kwargs)
