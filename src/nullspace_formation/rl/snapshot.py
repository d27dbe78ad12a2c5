"""Snapshots: everything that determines the future of some environments, as a plain picklable object.

:meth:`~nullspace_formation.rl.task.FormationTask.get_state` returns a :class:`TaskSnapshot` of some of the
task's environments; :meth:`~nullspace_formation.rl.task.FormationTask.set_state` writes one back into the
same or other environments of a task of the same scenario and settings. The front ends wrap it with their own
random streams and flags (:class:`EnvSnapshot`, :class:`VectorEnvSnapshot`). Restoring a snapshot and
stepping gives the numbers the original continuation gave, bit for bit: the snapshot holds the evaluation
the next step starts from (``ev``: the next step adds the residual to ``ev.u_base`` and starts its
integration from ``ev.cs``) instead of evaluating the state again, and the random streams as their raw
PCG64 states.

A snapshot holds copies: stepping the env afterwards does not change it, and it can be restored any number
of times.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, fields, is_dataclass, replace
from typing import Any

import numpy as np

from ..sim.core import Batch, Evaluation, State

#: The layout of the snapshots below; a snapshot of another version is refused.
SNAPSHOT_VERSION = 2


def scenario_key(source: Any) -> str:
    """A digest of a scenario's or family's definition (its frozen dataclass ``repr``, which lists every
    option exactly) without the path it was loaded from: the same file from two checkouts has the same key."""
    if is_dataclass(source) and any(f.name == "source" for f in fields(source)):
        source = replace(source, source="")
    return hashlib.sha256(repr(source).encode()).hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class TaskSnapshot:
    """The state of ``num_envs`` environments of a :class:`~nullspace_formation.rl.task.FormationTask`.

    Attributes:
        version: :data:`SNAPSHOT_VERSION`.
        scenario: the scenario's or family's name (for messages); scenario_key: :func:`scenario_key` of it.
        n: formation robots N; n_nearest_obstacles: K.
        settings: the task's settings that change its numbers: action mode, residual scale and gate, the six reward
            weights, ``terminate_on_collision``, the observation's frame (version 2 added it).
        state: the core :class:`~nullspace_formation.sim.core.State` (step counter ``k``: the reference's and
            the obstacles' phase; poses; the dynamic model's velocities; the pose history of the measurement
            delay; the sensor-noise seed).
        ev: the :class:`~nullspace_formation.sim.core.Evaluation` the next step starts from.
        batch: the per-episode constants (:class:`~nullspace_formation.sim.core.Batch` rows: a family draws
            the reference, the obstacles and the shape for each episode).
        horizon, elapsed: (num_envs,) the episode length and the steps taken in the episode.
        obs, inputs, reward, terms, terminated, truncated: the last step's outputs (``inputs`` the commands
            applied, ``terms`` the weighted reward terms).
    """

    version: int
    scenario: str
    scenario_key: str
    n: int
    n_nearest_obstacles: int
    settings: tuple
    state: State
    ev: Evaluation
    batch: Batch
    horizon: np.ndarray
    elapsed: np.ndarray
    obs: np.ndarray
    inputs: np.ndarray
    reward: np.ndarray
    terms: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray

    @property
    def num_envs(self) -> int:
        return int(self.elapsed.shape[0])


@dataclass(frozen=True, eq=False)
class EnvSnapshot:
    """The state of a single :class:`~nullspace_formation.frontends.env.NullSpaceFormationEnv`: its task's
    snapshot, its ``np_random`` (the ``bit_generator.state`` dict and the seed it was made from) and whether
    it needs a ``reset()`` before the next ``step()``."""

    version: int
    task: TaskSnapshot
    np_random_state: dict
    np_random_seed: int | None
    needs_reset: bool


@dataclass(frozen=True, eq=False)
class VectorEnvSnapshot:
    """The state of some sub-environments of a
    :class:`~nullspace_formation.frontends.vector.NullSpaceFormationVectorEnv`: their task's snapshot, their
    random streams ((num_envs, 4) uint64 PCG64 states, :meth:`~.streams.Streams.get_state`), which of them
    reset at the next step (the NEXT_STEP autoreset) and whether the env needs a ``reset()``."""

    version: int
    task: TaskSnapshot
    streams: np.ndarray
    autoreset: np.ndarray
    needs_reset: bool

    @property
    def num_envs(self) -> int:
        return self.task.num_envs


def check_snapshot(snapshot: Any, cls: type, owner: str) -> None:
    """TypeError unless ``snapshot`` is a ``cls``; ValueError naming the versions unless it has this one."""
    if not isinstance(snapshot, cls):
        raise TypeError(f"{owner}.set_state needs a {cls.__name__} (from {owner}.get_state), got "
                        f"{type(snapshot).__name__}")  # fmt: skip
    if snapshot.version != SNAPSHOT_VERSION:
        raise ValueError(f"snapshot version {snapshot.version}, but this {owner} reads version {SNAPSHOT_VERSION}")
