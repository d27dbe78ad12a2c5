"""The native vector env: B environments stepped by one batched call of the core.

``gym.make_vec("NullSpaceFormation-v0", num_envs=B, vectorization_mode="vector_entry_point")`` returns a
:class:`NullSpaceFormationVectorEnv`. Each sub-environment draws its episodes from its own generator, kept as a
row of one :class:`~nullspace_formation.rl.streams.Streams` array. Sub-environment ``i`` of an env seeded ``s``
behaves bit for bit as a single ``NullSpaceFormation-v0`` seeded ``s + i`` under gymnasium's ``SyncVectorEnv``
with the same autoreset mode (``autoreset_mode=`` of ``gym.make_vec``, one of gymnasium's ``AutoresetMode``):

- ``NEXT_STEP`` (default): the step after a sub-environment terminates or truncates resets it (ignoring its
  action) and returns its first observation with reward 0 and ``terminated = truncated = False``; those new
  episodes start inside the same compiled pass as the other sub-environments' step
  (:class:`~nullspace_formation.rl.transition.Restarts`).
- ``SAME_STEP``: the step that ends an episode resets the sub-environment and returns the new episode's first
  observation and info, with the last ones in ``info["final_obs"]`` (an object array, None where no episode
  ended) and ``info["final_info"]`` (batched, zeros where no episode ended), masked by ``info["_final_obs"]``
  and ``info["_final_info"]``; the reward and flags are the ending step's.
- ``DISABLED``: no reset in ``step``; reset the sub-environments that ended with
  ``reset(options={"reset_mask": mask})`` before stepping them again.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..rl.snapshot import SNAPSHOT_VERSION, VectorEnvSnapshot, check_snapshot
from ..rl.streams import Streams
from ..rl.task import FormationTask, with_masks
from ..rl.validation import check_bool, check_setting
from ..sim.core import check_indices
from .env import EpisodeStagger, check_reset_options, seeded_generators, sub_env_seeds

#: The keys ``reset(options=...)`` accepts (docs/env.md, "Autoreset").
RESET_OPTIONS = ("reset_mask",)


class NullSpaceFormationVectorEnv(VectorEnv):
    """B sub-environments of ``NullSpaceFormation-v0`` in one batched core (see the module docstring).

    Args:
        num_envs: B.
        max_episode_steps: truncation length; default the scenario's horizon (``gym.make_vec`` passes it
            only when you give it).
        render_mode: ``"rgb_array"`` renders sub-environment 0 (``render_env`` picks another).
        autoreset_mode: an ``AutoresetMode`` or its value (``"NextStep"``, ``"SameStep"``, ``"Disabled"``);
            the env's ``autoreset_mode`` and ``metadata["autoreset_mode"]``.
        stagger_episodes: the episode that a reset of all sub-environments (or a seeded one) starts ends
            after a number of steps drawn from the sub-environment's seed, 1 to the horizon, so that the
            sub-environments' episodes end at different steps from the start
            (:class:`~nullspace_formation.frontends.env.EpisodeStagger`); masked resets are not cut.
        **kwargs: as :class:`~nullspace_formation.frontends.env.NullSpaceFormationEnv`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, render_mode: str | None = None,
                 scenario: Any = None, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 stagger_episodes: bool = False, **kwargs: Any) -> None:  # fmt: skip
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.stagger_episodes = check_bool("stagger_episodes", stagger_episodes)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        steps = check_setting("max_episode_steps", max_episode_steps)
        # fresh arrays every step: what step() returns is never written again, so it is returned without copies
        self.task = FormationTask(num_envs, scenario, fresh_outputs=True, **kwargs)
        if steps is not None:
            self.task.horizon[:] = steps
        self.num_envs = self.task.num_envs
        self._stagger = EpisodeStagger(self.num_envs) if self.stagger_episodes else None
        self.render_mode = render_mode
        self.render_env = 0
        self.single_observation_space = self.task.single_observation_space()
        self.single_action_space = self.task.single_action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = dict(self.metadata, render_fps=round(1.0 / self.task.dt), autoreset_mode=self.autoreset_mode)
        self._streams = Streams(seeded_generators(None, self.num_envs))  # one generator per sub-environment
        self._autoreset = np.zeros(self.num_envs, dtype=bool)  # NEXT_STEP: to restart; DISABLED: to be reset
        self._needs_reset = True
        self._renderer = None
        self.closed = False

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        if self.closed:
            raise RuntimeError("NullSpaceFormationVectorEnv: reset() called on a closed environment")
        options = check_reset_options(options, RESET_OPTIONS, "NullSpaceFormationVectorEnv")
        mask = None
        if "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got "
                                 f"{mask.dtype} {mask.shape}")  # fmt: skip
            idx = np.flatnonzero(mask)
        else:
            idx = np.arange(self.num_envs)
        seeds = sub_env_seeds(seed, self.num_envs)
        if seed is not None:
            gens = seeded_generators(seeds, self.num_envs)
            if mask is None:
                self._streams = Streams(gens)
            else:  # as SyncVectorEnv: only the masked sub-environments take their seeds
                for i in idx:
                    self._streams.set(int(i), gens[i])
        self.task.detach()  # leave the arrays returned by earlier calls as they were
        self.task.reset_envs(idx, self._streams)
        if self._stagger is not None and (seed is not None or mask is None):
            # every sub-environment restarts at once: cut the episodes (a masked reset restarts ended ones)
            if seed is not None:
                for i in idx:
                    self._stagger.seed(int(i), seeds[i])
            self._stagger.cut(self.task, idx)
        self._autoreset[idx] = False
        self._needs_reset = False
        # the info of the sub-environments reset (gymnasium's masks); the other rows hold their current values
        return self.task.obs, with_masks(self.task.infos(), self.num_envs, mask)

    def step(self, actions: Any):
        if self.closed:
            raise RuntimeError("NullSpaceFormationVectorEnv: step() called on a closed environment")
        if self._needs_reset:
            raise RuntimeError("NullSpaceFormationVectorEnv: call reset() before step()")
        a = np.asarray(actions)
        if a.shape != self.action_space.shape:  # the task names (2N,) for B = 1, and would accept it
            raise ValueError(f"actions must have shape {self.action_space.shape}, got {a.shape}")
        t = self.task
        mode = self.autoreset_mode
        if mode is AutoresetMode.NEXT_STEP:
            # the sub-environments that ended last step start their new episode in this step, in the same
            # compiled pass
            t.step(a, restart=self._autoreset, rngs=self._streams)
            self._autoreset = t.terminated | t.truncated
            return t.obs, t.reward, t.terminated, t.truncated, with_masks(t.infos(), self.num_envs)
        if mode is AutoresetMode.DISABLED:
            if self._autoreset.any():
                raise RuntimeError(f"NullSpaceFormationVectorEnv (autoreset_mode=DISABLED): sub-environments "
                                   f"{np.flatnonzero(self._autoreset).tolist()} ended; reset them with "
                                   f"reset(options={{'reset_mask': mask}}) before stepping")  # fmt: skip
            t.step(a)
            self._autoreset = t.terminated | t.truncated
            return t.obs, t.reward, t.terminated, t.truncated, with_masks(t.infos(), self.num_envs)
        return self._step_same(a)

    def _step_same(self, a: np.ndarray):
        """SAME_STEP: step, keep the last observation and info of the episodes that ended, restart them."""
        t = self.task
        t.step(a)
        reward, terminated, truncated = t.reward, t.terminated, t.truncated
        done = terminated | truncated
        idx = np.flatnonzero(done)
        if idx.size == 0:
            return t.obs, reward, terminated, truncated, with_masks(t.infos(), self.num_envs)
        # This step's arrays are new (fresh_outputs) and not handed out yet, so the restart may write into them
        # in place once the ended rows are copied out: the final observation and info (in gymnasium's layout,
        # zeros where no episode ended), and the reward and flags, which the restart sets to 0 and False.
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i in idx:
            final_obs[i] = t.obs[i].copy()
        final_info = {}
        for k, v in t.infos().items():
            z = np.zeros_like(v)
            z[idx] = v[idx]
            final_info[k] = z
        t.reward, t.terminated, t.truncated = reward.copy(), terminated.copy(), truncated.copy()
        t.reset_envs(idx, self._streams)
        info = with_masks(t.infos(), self.num_envs)
        mask = np.array(done)
        mask.flags.writeable = False
        info["final_obs"], info["_final_obs"] = final_obs, mask
        info["final_info"], info["_final_info"] = with_masks(final_info, self.num_envs, done), mask
        return t.obs, reward, terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        """(B, C) bool, ``action_mode="choice"``: the picks valid at the current observations (as
        ``info["action_mask"]``)."""
        return self.task.action_masks()

    def render(self):
        if self.render_mode is None:
            return None
        from .render import FrameRenderer

        if self._renderer is None:
            self._renderer = FrameRenderer()
        return self._renderer.frame(self.task, self.render_env)

    def close_extras(self, **kwargs: Any) -> None:
        self._renderer = None

    # ---------------------------------------------------------------------------------------------------
    # snapshots (rl/snapshot.py); copy.deepcopy and pickle
    def get_state(self, indices: Any = None) -> VectorEnvSnapshot:
        """A :class:`~nullspace_formation.rl.snapshot.VectorEnvSnapshot` (copies) of sub-environments
        ``indices`` (default all, in order): their task rows, their random streams and their pending
        autoresets. :meth:`set_state` of it, then the same actions, gives the same numbers bit for bit."""
        idx = np.arange(self.num_envs) if indices is None else check_indices(indices, self.num_envs, "indices")
        return VectorEnvSnapshot(SNAPSHOT_VERSION, self.task.get_state(idx), self._streams.get_state(idx),
                                 self._autoreset[idx], self._needs_reset)  # fmt: skip

    def set_state(self, snapshot: VectorEnvSnapshot, indices: Any = None) -> None:
        """Restore sub-environments ``indices`` (default all) from ``snapshot``: one row per index, in order,
        or one row written into every index (to branch many copies off one state). ValueError naming the
        mismatch when the snapshot is of another scenario, N, K, settings, episode length or number of
        sub-environments. Restoring every sub-environment also restores whether the env needs a ``reset()``."""
        if self.closed:
            raise RuntimeError("NullSpaceFormationVectorEnv: set_state() called on a closed environment")
        check_snapshot(snapshot, VectorEnvSnapshot, "NullSpaceFormationVectorEnv")
        self.task.set_state(snapshot.task, indices)  # checks the indices and the snapshot first
        idx = np.arange(self.num_envs) if indices is None else check_indices(indices, self.num_envs, "indices")
        self._streams.set_state(np.broadcast_to(snapshot.streams, (idx.size, 4)), idx)
        self._autoreset[idx] = snapshot.autoreset
        if idx.size == self.num_envs:
            self._needs_reset = snapshot.needs_reset

    def __getstate__(self) -> dict[str, Any]:
        # the renderer's matplotlib figure is not state: the next render() makes it
        return {**self.__dict__, "_renderer": None}


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """``mode`` as an ``AutoresetMode``: the enum, its value (``"SameStep"``) or its name (``"SAME_STEP"``)."""
    if isinstance(mode, AutoresetMode):
        return mode
    for m in AutoresetMode:
        if mode in (m.value, m.name):
            return m
    raise ValueError(f"autoreset_mode must be one of {[m.value for m in AutoresetMode]} (gymnasium's "
                     f"AutoresetMode), got {mode!r}")  # fmt: skip
