"""The batched multi-agent form: B environments x N agents as one SB3 ``VecEnv`` with a slot per agent.

For parameter sharing: one policy acts for every robot of every environment. Slot ``b * N + i`` is agent
``robot_i`` of environment ``b``; its observation is the PettingZoo env's (:mod:`nullspace_formation.frontends.pettingzoo_env`)
and its action ``Box(-1, 1, (2,))``. Every slot of an environment receives the team reward and ends when the
environment ends; environments reset on the same step (SB3 convention, ``terminal_observation`` in each
slot's info). One batched core call steps all B environments.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from ..rl.observation import OBS_CLIP, agent_obs_size, agent_observe
from ..rl.streams import Streams
from ..rl.task import FormationTask
from .env import seeded_generators


class AgentSlotsVecEnv(VecEnv):
    """``num_envs * N`` agent slots over ``num_envs`` batched environments (see the module docstring)."""

    def __init__(self, num_envs: int, seed: int | None = None, max_episode_steps: int | None = None,
                 **env_kwargs: Any) -> None:  # fmt: skip
        self.task = FormationTask(num_envs, **env_kwargs)
        if max_episode_steps is not None:
            self.task.horizon[:] = int(max_episode_steps)
        self.n_agents = self.task.n
        self.n_envs = self.task.num_envs
        self.render_mode = None
        size = agent_obs_size(self.n_agents, self.task.k_obs)
        self._obs = np.zeros((self.n_envs, self.n_agents, size), dtype=np.float32)
        self._rngs = Streams(seeded_generators(None, self.n_envs))  # one stream per environment
        self._actions: np.ndarray | None = None
        super().__init__(self.n_envs * self.n_agents, spaces.Box(-OBS_CLIP, OBS_CLIP, (size,), np.float32),
                         spaces.Box(-1.0, 1.0, (2,), np.float32))  # fmt: skip
        if seed is not None:
            self.seed(seed)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds the B environments with ``seed + b`` at the next reset (one seed per environment, not slot)."""
        if seed is None:
            return [None] * self.num_envs
        self._env_seeds = [seed + b for b in range(self.n_envs)]
        return [seed + b for b in range(self.n_envs) for _ in range(self.n_agents)]

    def reset(self):
        seeds = getattr(self, "_env_seeds", None)
        if seeds is not None:
            self._rngs = Streams(seeded_generators(seeds, self.n_envs))
            self._env_seeds = None
        self.task.reset_envs(np.arange(self.n_envs), self._rngs)
        t = self.task
        agent_observe(t.state, t.ev, t.batch, t.k_obs, out=self._obs)
        return self._obs.reshape(self.num_envs, -1).copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        t = self.task
        a = np.asarray(self._actions)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2) (one row per agent slot), got {a.shape}")
        t.step(a.reshape(self.n_envs, 2 * self.n_agents))
        agent_observe(t.state, t.ev, t.batch, t.k_obs, out=self._obs)
        obs = self._obs.reshape(self.num_envs, -1).copy()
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
            fresh = self._obs.reshape(self.num_envs, -1)
            slots = (ended[:, None] * self.n_agents + np.arange(self.n_agents)).ravel()
            obs[slots] = fresh[slots]
        return obs, rew, dones, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError("agent slots share one batched task; set its options when you build the env")

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def joint_actions(self, slot_actions: np.ndarray) -> np.ndarray:
        """(B * N, 2) slot actions as the gymnasium env's joint actions (B, 2N)."""
        return np.asarray(slot_actions).reshape(self.n_envs, 2 * self.n_agents)


def make_agent_vec_env(num_envs: int, seed: int | None = None, **env_kwargs: Any) -> AgentSlotsVecEnv:
    """An SB3 ``VecEnv`` with one slot per agent over ``num_envs`` batched environments."""
    return AgentSlotsVecEnv(num_envs, seed=seed, **env_kwargs)
