"""Tianshou adapter: the native vector env with the interface of a Tianshou vector env.

Tianshou's ``Collector`` takes a vector env that has a length, steps a subset of its environments
(``step(action, id)``), resets chosen ones (``reset(env_id)``) and returns one info dict per environment.
:class:`TianshouVectorEnv` gives the native :class:`~nullspace_formation.frontends.vector.NullSpaceFormationVectorEnv`
that interface; it imports nothing from Tianshou (the collector only calls these methods)::

    import gymnasium as gym
    from nullspace_formation.frontends.tianshou import TianshouVectorEnv
    venv = TianshouVectorEnv(gym.make_vec("nullspace_formation:NullSpaceFormation-v0", num_envs=16,
                                          vectorization_mode="vector_entry_point"))
    collector = tianshou.data.Collector(algorithm, venv, tianshou.data.VectorReplayBuffer(4096, len(venv)))

The collector resets every environment that ended, in the step it ended, through ``reset(env_id)``: that
clears the native env's pending autoreset of those environments, so each environment's episodes are the ones
a single env seeded ``seed + i`` plays, and no reset step is ever collected as a transition. All environments
advance in one batched call; the ones the collector leaves out of a step (it does so when it has enough
episodes in hand) advance on a zero action and their results are dropped; the collector resets them all
before it uses them again.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .vector import NullSpaceFormationVectorEnv


class TianshouVectorEnv:
    """A native vector env as a Tianshou (synchronous) vector env; see the module docstring.

    Args:
        venv: a :class:`~nullspace_formation.frontends.vector.NullSpaceFormationVectorEnv`, as
            ``gym.make_vec(..., vectorization_mode="vector_entry_point")`` returns it (wrappers allowed).
    """

    is_async = False  #: Tianshou's ``Collector`` (not its ``AsyncCollector``)

    def __init__(self, venv: Any) -> None:
        if not isinstance(getattr(venv, "unwrapped", None), NullSpaceFormationVectorEnv):
            raise TypeError(
                "TianshouVectorEnv wraps the native vector env: gym.make_vec('NullSpaceFormation-v0', "
                f"num_envs=B, vectorization_mode='vector_entry_point'); got {type(venv).__name__}"
            )
        self.venv = venv
        self.env_num = venv.num_envs
        self.observation_space = venv.single_observation_space
        self.action_space = venv.single_action_space
        self.waiting_id: list[int] = []
        self._seed: int | list[int] | None = None

    def __len__(self) -> int:
        return self.env_num

    def _ids(self, ids: Any) -> np.ndarray:
        if ids is None:
            return np.arange(self.env_num)
        out = np.atleast_1d(np.asarray(ids, dtype=np.int64))
        if out.size and (out.min() < 0 or out.max() >= self.env_num):
            raise IndexError(f"environment ids must lie in [0, {self.env_num}), got {out.tolist()}")
        return out

    def seed(self, seed: int | list[int] | None = None) -> list[int | None]:
        """Seed the next reset of all environments (environment ``i`` as a single env seeded ``seed + i``)."""
        self._seed = seed
        if seed is None or isinstance(seed, (list, tuple)):
            return list(seed) if seed is not None else [None] * self.env_num
        return [int(seed) + i for i in range(self.env_num)]

    def reset(self, env_id: Any = None, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
        ids = self._ids(env_id)
        if env_id is None:
            seed = kwargs.pop("seed", self._seed)
            self._seed = None
            obs, info = self.venv.reset(seed=seed, **kwargs)
        else:
            if kwargs.get("seed") is not None:
                raise ValueError("seed= applies to a reset of all environments (env_id=None)")
            mask = np.zeros(self.env_num, dtype=bool)
            mask[ids] = True
            obs, info = self.venv.reset(options={"reset_mask": mask})
        return obs[ids], _per_env(info, ids)

    def step(self, action: Any, id: Any = None):  # noqa: A002  (Tianshou's name)
        ids = self._ids(id)
        if action is None:
            raise ValueError("TianshouVectorEnv is synchronous: step() needs an action")
        action = np.asarray(action)
        if len(action) != len(ids):
            raise ValueError(f"{len(action)} actions for {len(ids)} environment ids")
        full = np.zeros(self.venv.action_space.shape, dtype=self.venv.action_space.dtype)
        full[ids] = action
        obs, reward, terminated, truncated, info = self.venv.step(full)
        return obs[ids], reward[ids], terminated[ids], truncated[ids], _per_env(info, ids)

    def render(self, **kwargs: Any) -> list[Any]:
        return [self.venv.render()]

    def close(self) -> None:
        self.venv.close()


def _per_env(info: dict[str, Any], ids: np.ndarray) -> np.ndarray:
    """Gymnasium's batched info dict as Tianshou's array of one dict per environment (the ``_key`` masks
    dropped, ``env_id`` added as Tianshou's own vector envs do)."""
    out = np.empty(len(ids), dtype=object)
    for j, i in enumerate(ids):
        d = _take(info, int(i))
        d["env_id"] = int(i)
        out[j] = d
    return out


def _take(info: dict[str, Any], i: int) -> dict[str, Any]:
    return {k: _take(v, i) if isinstance(v, dict) else v[i] for k, v in info.items() if not k.startswith("_")}
