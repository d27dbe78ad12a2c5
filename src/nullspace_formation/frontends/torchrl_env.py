"""TorchRL: B formations as one batched multi-agent ``EnvBase``, the robots of each one group ``"agents"``.

A thin front end over :class:`~nullspace_formation.rl.task.FormationTask` (one batched core call steps all B
environments; no physics here). Imports torch and TorchRL, which the rest of the package never needs::

    from nullspace_formation.frontends.torchrl_env import NullSpaceFormationTorchRLEnv
    env = NullSpaceFormationTorchRLEnv(1024, seed=0, scenario="random")   # batch_size [1024]
    data = env.rollout(100, break_when_any_done=False)                    # TorchRL resets ended formations

Keys and shapes (B environments, N robots, D = ``agent_obs_size(N, K)``, S = ``obs_size(N, K)``):

- ``("agents", "observation")`` (B, N, D) float32: each robot's own observation, the PettingZoo env's
  (:data:`~nullspace_formation.rl.observation.AGENT_OBSERVATION`);
- ``"state"`` (B, S) float32: the whole formation's observation, the gymnasium env's
  (:data:`~nullspace_formation.rl.observation.FORMATION_OBSERVATION`), for centralised critics;
- ``("agents", "action")`` (B, N, 2) in [-1, 1]: each robot's ``(a_u, a_omega)``, residual or direct;
- ``("agents", "reward")`` (B, N, 1) float32: the team reward, the same for every robot;
- ``"done"``, ``"terminated"``, ``"truncated"`` (B, 1) bool, and the same per robot under ``"agents"``
  (B, N, 1): a collision terminates every robot, the horizon truncates every robot.

A reset with ``"_reset"`` masks (TorchRL's partial resets, as its collectors and ``rollout`` make them) starts
new episodes in the masked environments only. Environment ``i`` of an env seeded ``s`` (``seed=`` or
:meth:`set_seed`) plays the episodes of the native vector env's sub-environment ``i`` seeded ``s``, and so of
a single env seeded ``s + i``, bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..rl.observation import OBS_CLIP, agent_observe
from ..rl.streams import Streams
from ..rl.task import FormationTask
from ..rl.validation import check_bool, check_setting
from .env import EpisodeStagger, check_seed, seeded_generators, sub_env_seeds

GROUP = "agents"  #: the name of the robots' group (BenchMARL's and TorchRL's multi-agent convention)
_FLAGS = ("done", "terminated", "truncated")


class NullSpaceFormationTorchRLEnv(EnvBase):
    """B environments of the formation task as a batched TorchRL env (see the module docstring).

    Args:
        num_envs: B, the env's ``batch_size``.
        seed: seeds the environments (``i`` gets ``seed + i``); None: fresh entropy until :meth:`set_seed`.
        max_episode_steps: truncation length; default the scenario's horizon.
        stagger_episodes: the first episode after a reset of every environment ends after a number of steps
            drawn from the environment's seed (as the native vector env's option).
        device: where the tensors go (the task itself runs on the CPU).
        **task_kwargs: as :class:`~nullspace_formation.rl.task.FormationTask` (``scenario``, ``n_robots``,
            ``action_mode`` ``"residual"`` or ``"direct"``, reward weights, ...).
    """

    def __init__(self, num_envs: int = 1, *, seed: int | None = None, max_episode_steps: int | None = None,
                 stagger_episodes: bool = False, device: Any = "cpu", **task_kwargs: Any) -> None:  # fmt: skip
        if task_kwargs.get("action_mode") == "choice":
            raise ValueError("NullSpaceFormationTorchRLEnv takes action_mode 'residual' or 'direct': a choice "
                             "is one pick per formation, not an action per robot")  # fmt: skip
        if task_kwargs.get("fresh_outputs"):
            raise ValueError("fresh_outputs is the env's own business: it copies what it hands out")
        steps = check_setting("max_episode_steps", max_episode_steps)
        self._stagger_on = check_bool("stagger_episodes", stagger_episodes)
        self.task = FormationTask(num_envs, **task_kwargs)
        if steps is not None:
            self.task.horizon[:] = steps
        b, n = self.task.num_envs, self.task.n
        super().__init__(device=device, batch_size=torch.Size([b]))
        self.n_agents = n
        self._streams = Streams(seeded_generators(None, b))
        self._stagger = EpisodeStagger(b) if self._stagger_on else None
        self._aobs = agent_observe(self.task.state, self.task.ev, self.task.batch, self.task.k_obs)  # (B, N, D)
        self._on_cpu = self.device is None or self.device == torch.device("cpu")
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    def _make_specs(self) -> None:
        b, n, d = self._aobs.shape
        dev = self.device

        def box(lo: float, hi: float, *shape: int) -> Bounded:
            return Bounded(lo, hi, shape=torch.Size(shape), dtype=torch.float32, device=dev)

        def flags(*shape: int) -> dict[str, Categorical]:
            return {k: Categorical(2, shape=torch.Size(shape), dtype=torch.bool, device=dev) for k in _FLAGS}

        def group(**specs: Any) -> Composite:
            return Composite(specs, shape=torch.Size([b, n]), device=dev)

        self.observation_spec = Composite(
            {GROUP: group(observation=box(-OBS_CLIP, OBS_CLIP, b, n, d)),
             "state": box(-OBS_CLIP, OBS_CLIP, b, self.task.observation_size)}, shape=self.batch_size, device=dev)  # fmt: skip
        self.action_spec = Composite({GROUP: group(action=box(-1.0, 1.0, b, n, 2))}, shape=self.batch_size, device=dev)
        self.reward_spec = Composite({GROUP: group(reward=Unbounded(shape=torch.Size([b, n, 1]), device=dev))},
                                     shape=self.batch_size, device=dev)  # fmt: skip
        self.done_spec = Composite({**flags(b, 1), GROUP: group(**flags(b, n, 1))}, shape=self.batch_size, device=dev)

    @property
    def group_map(self) -> dict[str, list[str]]:
        """TorchRL's (and BenchMARL's) group map: the one group and its agents ``robot_0 .. robot_{N-1}``."""
        return {GROUP: [f"robot_{i}" for i in range(self.n_agents)]}

    # ---------------------------------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        """Environment ``i`` draws its next episodes from ``seed + i`` (the next reset starts them)."""
        seeds = sub_env_seeds(check_seed(seed), self.task.num_envs)
        self._streams = Streams(seeded_generators(seeds, self.task.num_envs))
        if self._stagger is not None:
            for i, s in enumerate(seeds):
                self._stagger.seed(i, s)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        t = self.task
        idx = None if tensordict is None else self._reset_indices(tensordict)
        t.reset_envs(np.arange(t.num_envs) if idx is None else idx, self._streams)
        if self._stagger is not None and idx is None:  # as the native env: a reset of all, not a masked one
            self._stagger.cut(t, np.arange(t.num_envs))
        aobs = self._aobs.copy()  # the last array stays as it was handed out
        self._aobs = agent_observe(t.state, t.ev, t.batch, t.k_obs, out=aobs, idx=idx)  # idx None: all rows
        return self._out(t.obs.copy())

    def _reset_indices(self, tensordict: TensorDictBase) -> np.ndarray | None:
        """(k,) the environments that ``tensordict``'s ``"_reset"`` masks select; None without a mask (all)."""
        mask = None
        for key, shape in (("_reset", (self.task.num_envs, 1)), ((GROUP, "_reset"), self._aobs.shape[:2] + (1,))):
            m = tensordict.get(key, None)
            if m is None:
                continue
            if tuple(m.shape) != shape or m.dtype != torch.bool:
                raise ValueError(f"reset: {key!r} must be a bool mask of shape {shape}, got {m.dtype} {tuple(m.shape)}")
            m = m.reshape(shape[0], -1).any(-1).cpu().numpy()
            mask = m if mask is None else mask | m
        return None if mask is None else np.flatnonzero(mask)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        t = self.task
        a = tensordict.get((GROUP, "action"))
        want = (t.num_envs, self.n_agents, 2)
        if tuple(a.shape) != want:
            raise ValueError(f"('{GROUP}', 'action') must have shape {want}, got {tuple(a.shape)}")
        t.step(a.detach().cpu().numpy().reshape(t.num_envs, 2 * self.n_agents))
        self._aobs = agent_observe(t.state, t.ev, t.batch, t.k_obs)
        reward = np.repeat(t.reward.astype(np.float32)[:, None, None], self.n_agents, axis=1)  # (B, N, 1)
        return self._out(t.obs.copy(), reward)

    def _out(self, state: np.ndarray, reward: np.ndarray | None = None) -> TensorDictBase:
        """The tensordict of the current observations and flags (and ``reward`` (B, N, 1) after a step)."""
        t = self.task
        flags = np.empty((3, t.num_envs, 1), dtype=bool)  # done, terminated, truncated: (B, 1) each
        np.logical_or(t.terminated, t.truncated, out=flags[0, :, 0])
        flags[1, :, 0], flags[2, :, 0] = t.terminated, t.truncated
        per_agent = np.repeat(flags[:, :, None], self.n_agents, axis=2)  # (3, B, N, 1)
        agents = {"observation": torch.from_numpy(self._aobs)}
        for j, k in enumerate(_FLAGS):
            agents[k] = torch.from_numpy(per_agent[j])
        if reward is not None:
            agents["reward"] = torch.from_numpy(reward)
        tensors: dict[str, Any] = {k: torch.from_numpy(flags[j]) for j, k in enumerate(_FLAGS)}
        tensors[GROUP] = TensorDict(agents, batch_size=self._aobs.shape[:2])
        tensors["state"] = torch.from_numpy(state)
        out = TensorDict(tensors, batch_size=self.batch_size)
        return out if self._on_cpu else out.to(self.device)
