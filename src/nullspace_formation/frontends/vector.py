"""The native vector env: B environments stepped by one batched call of the core.

``gym.make_vec("NullSpaceFormation-v0", num_envs=B, vectorization_mode="vector_entry_point")`` returns a
:class:`NullSpaceFormationVectorEnv`. It autoresets in gymnasium's default mode, ``NEXT_STEP``: the step
after a sub-environment terminates or truncates resets it (ignoring its action) and returns its first
observation with reward 0 and ``terminated = truncated = False``; those new episodes start inside the same
compiled pass as the other sub-environments' step (:class:`~nullspace_formation.rl.transition.Restarts`). Each
sub-environment draws its episodes from its own generator, kept as a row of one
:class:`~nullspace_formation.rl.streams.Streams` array. Sub-environment ``i`` of an env seeded ``s`` behaves bit
for bit as a single ``NullSpaceFormation-v0`` seeded ``s + i``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..rl.streams import Streams
from ..rl.task import FormationTask, with_masks
from .env import seeded_generators


class NullSpaceFormationVectorEnv(VectorEnv):
    """B sub-environments of ``NullSpaceFormation-v0`` in one batched core (see the module docstring).

    Args:
        num_envs: B.
        max_episode_steps: truncation length; default the scenario's horizon (``gym.make_vec`` passes it
            only when you give it).
        render_mode: ``"rgb_array"`` renders sub-environment 0 (``render_env`` picks another).
        **kwargs: as :class:`~nullspace_formation.frontends.env.NullSpaceFormationEnv`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, render_mode: str | None = None,
                 scenario: Any = None, **kwargs: Any) -> None:  # fmt: skip
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        # fresh arrays every step: what step() returns is never written again, so it is returned without copies
        self.task = FormationTask(num_envs, scenario, fresh_outputs=True, **kwargs)
        if max_episode_steps is not None:
            if int(max_episode_steps) < 1:
                raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
            self.task.horizon[:] = int(max_episode_steps)
        self.num_envs = self.task.num_envs
        self.render_mode = render_mode
        self.render_env = 0
        self.single_observation_space = self.task.single_observation_space()
        self.single_action_space = self.task.single_action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = dict(self.metadata, render_fps=round(1.0 / self.task.dt))
        self._streams = Streams(seeded_generators(None, self.num_envs))  # one generator per sub-environment
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._needs_reset = True
        self._renderer = None
        self.closed = False

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        if self.closed:
            raise RuntimeError("NullSpaceFormationVectorEnv: reset() called on a closed environment")
        if seed is not None:
            self._streams = Streams(seeded_generators(seed, self.num_envs))
        idx = np.arange(self.num_envs)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},), got {mask.shape}")
            idx = idx[mask]
        self.task.detach()  # leave the arrays returned by earlier calls as they were
        self.task.reset_envs(idx, self._streams)
        self._autoreset[idx] = False
        self._needs_reset = False
        return self.task.obs, with_masks(self.task.infos(), self.num_envs)

    def step(self, actions: Any):
        if self.closed:
            raise RuntimeError("NullSpaceFormationVectorEnv: step() called on a closed environment")
        if self._needs_reset:
            raise RuntimeError("NullSpaceFormationVectorEnv: call reset() before step()")
        a = np.asarray(actions)
        if a.shape != self.action_space.shape:  # the task names (2N,) for B = 1, and would accept it
            raise ValueError(f"actions must have shape {self.action_space.shape}, got {a.shape}")
        t = self.task
        # NEXT_STEP autoreset: the sub-environments that ended last step start their new episode in this step,
        # in the same compiled pass
        t.step(a, restart=self._autoreset, rngs=self._streams)
        self._autoreset = t.terminated | t.truncated
        return t.obs, t.reward, t.terminated, t.truncated, with_masks(t.infos(), self.num_envs)

    def render(self):
        if self.render_mode is None:
            return None
        from .render import FrameRenderer

        if self._renderer is None:
            self._renderer = FrameRenderer()
        return self._renderer.frame(self.task, self.render_env)

    def close_extras(self, **kwargs: Any) -> None:
        self._renderer = None
