"""A learning curve from the training episodes themselves: return, collision and success rates as they end.

Any RL library's training loop shows whether the policy improves when the env reports its episodes as they
end. :class:`LearningCurve` keeps, for every environment of a batch, the running return and the last 10 s of
its errors, and at each episode's end records the three numbers the scorer ranks policies by
(:mod:`~nullspace_formation.tools.scoring`):

- ``return``: the sum of the env's rewards (the raw ones: reward wrappers inside the env do not change it);
- ``collided``: 1 if any step of the episode was in collision;
- ``success``: no collision and, over the episode's last 10 s, RMS centroid error and RMS shape distance
  error both below 0.1 m (the scorer's definition; over the whole episode when it is shorter).

The first episode of each environment after a reset is left out unless ``count_first_episodes=True``: with
``stagger_episodes=True`` (docs/env.md, "Autoreset") it is cut short, so that its return and rates are not
comparable with the later episodes'.

Every ``every`` env steps it closes a row (the means over the episodes that ended since the row before) and
prints it; :meth:`LearningCurve.table` is the rows as a Markdown table. Two ways in, both thin:

- a gymnasium vector env (the native one in any autoreset mode, or gymnasium's ``SyncVectorEnv`` of
  ``gym.make`` envs): wrap it in :class:`RecordLearningCurve`, which reads each step's ``info``;
- the SB3 adapter: ``venv.add_step_observer(curve.observe)``, which reads the batched task.

Training episodes are not the scorer's episodes: they come from the training seeds and are played with the
policy's exploration. The curve shows the trend; ``nsf score`` measures a policy.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorWrapper

from ..rl.task import REWARD_INFO_KEYS, FormationTask
from .scoring import success_window, tail_success

#: The columns of a row, in order: env steps so far, episodes in the row, then the row's means.
COLUMNS = ("env_steps", "episodes", "return", "collision_rate", "success_rate")


class LearningCurve:
    """Episode statistics of a batch of ``num_envs`` environments, a row every ``every`` env steps.

    Args:
        every: env steps (counted over all environments) per row.
        dt: the env's step (s), for the 10 s success window; None: the env's, which the front ends
            (:class:`RecordLearningCurve`, :meth:`observe`) give it.
        out: where each row is printed as it closes (None: not printed).
        count_first_episodes: count the first episode of each environment after a reset too.
    """

    def __init__(self, every: int, dt: float | None = None, out: Callable[[str], Any] | None = print,
                 count_first_episodes: bool = False) -> None:  # fmt: skip
        if not isinstance(every, int) or isinstance(every, bool) or every < 1:
            raise ValueError(f"every must be an integer >= 1 (env steps per row), got {every!r}")
        self.every = every
        self.dt: float | None = None
        if dt is not None:
            self.use_dt(dt)
        self.out = out
        self.count_first_episodes = bool(count_first_episodes)
        self.rows: list[dict[str, float]] = []
        self.steps = 0
        self._episodes: list[tuple[float, float, float]] = []  # (return, collided, success) since the last row
        self._b = 0

    def use_dt(self, dt: float) -> None:
        """The env's step (s); ValueError if it differs from the one the curve was given."""
        if isinstance(dt, bool) or not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a number > 0 (s), got {dt!r}")
        if self.dt is not None and not math.isclose(self.dt, dt):
            raise ValueError(f"this curve's dt is {self.dt} s, the env's {dt} s")
        self.dt = float(dt)
        self.window = success_window(self.dt)

    def _ensure(self, b: int) -> None:
        if self._b == b:
            return
        if self._b:
            raise ValueError(f"this curve records {self._b} environments, got a step of {b}")
        if self.dt is None:
            raise ValueError("the env's step is unknown: LearningCurve(dt=...), or record through "
                             "RecordLearningCurve or observe")  # fmt: skip
        if self.every < b:
            raise ValueError(f"every ({self.every}) must be at least the number of environments ({b}): a step "
                             f"of all of them closes one row at most")  # fmt: skip
        self._b = b
        self._ret = np.zeros(b)
        self._collided = np.zeros(b, dtype=bool)
        self._count = np.zeros(b, dtype=np.int64)
        self._cen2 = np.zeros((b, self.window))
        self._sh2 = np.zeros((b, self.window))
        self._first = np.full(b, not self.count_first_episodes)  # the next episode to end is left out

    def record(self, reward: np.ndarray, collision: np.ndarray, shape_error: np.ndarray,
               posture_error: np.ndarray, ended: np.ndarray, live: np.ndarray | None = None) -> None:  # fmt: skip
        """One step of the batch: ``reward`` (B,), ``collision`` (B,) bool, ``shape_error`` (B, 2N-3) and
        ``posture_error`` (B, 3) at the new state, ``ended`` (B,) bool the episodes that ended in this step;
        ``live`` (B,) bool the environments whose step belongs to an episode (False for an autoreset step)."""
        reward = np.asarray(reward, dtype=np.float64).reshape(-1)
        b = reward.shape[0]
        self._ensure(b)
        live = np.ones(b, dtype=bool) if live is None else np.asarray(live, dtype=bool)
        qf = np.asarray(shape_error, dtype=np.float64).reshape(b, -1)
        qp = np.asarray(posture_error, dtype=np.float64).reshape(b, -1)
        n_dist = _distances(qf)
        idx = np.flatnonzero(live)
        slot = self._count[idx] % self.window
        self._cen2[idx, slot] = qp[idx, 0] ** 2 + qp[idx, 1] ** 2
        self._sh2[idx, slot] = (qf[idx, :n_dist] ** 2).mean(axis=1)
        self._ret[idx] += reward[idx]
        self._collided[idx] |= np.asarray(collision, dtype=bool).reshape(-1)[idx]
        self._count[idx] += 1
        for i in np.flatnonzero(np.asarray(ended, dtype=bool) & live):
            k = min(int(self._count[i]), self.window)
            tail_ok = tail_success(float(self._cen2[i, :k].mean()), float(self._sh2[i, :k].mean()))
            collided = bool(self._collided[i])
            if not self._first[i]:
                self._episodes.append((float(self._ret[i]), float(collided), float(tail_ok and not collided)))
            self.discard(np.array([i]))
            self._first[i] = False
        before = self.steps // self.every
        self.steps += int(idx.size)
        if self.steps // self.every > before:
            self._close_row()

    def discard(self, idx: np.ndarray) -> None:
        """Forget the unfinished episodes of environments ``idx`` (a reset that cuts them short)."""
        if self._b:
            self._ret[idx] = 0.0
            self._collided[idx] = False
            self._count[idx] = 0

    def reset(self, idx: np.ndarray | None = None) -> None:
        """Environments ``idx`` (default all) were reset: their unfinished episodes are forgotten, and their next
        episodes are first episodes."""
        if self._b:
            idx = np.arange(self._b) if idx is None else idx
            self.discard(idx)
            self._first[idx] = not self.count_first_episodes

    def observe(self, task: FormationTask, ended: np.ndarray) -> None:
        """The SB3 adapter's step observer (``venv.add_step_observer(curve.observe)``): one step of ``task``."""
        self.use_dt(task.dt)
        ev = task.ev
        self.record(task.reward, ev.collision, ev.qf_err, ev.qp_err, ended)

    def _close_row(self) -> None:
        eps = np.array(self._episodes).reshape(-1, 3)
        mean = eps.mean(axis=0) if len(eps) else np.full(3, np.nan)
        row = dict(zip(COLUMNS, (self.steps, len(eps), *mean.tolist()), strict=True))
        self.rows.append(row)
        self._episodes = []
        if self.out is not None:
            self.out(format_row(row))

    def table(self) -> str:
        """The rows as a Markdown table (:func:`curve_table`)."""
        return curve_table(self.rows)


def curve_table(rows: list[dict[str, float]]) -> str:
    """Rows of :data:`COLUMNS` as a Markdown table, and a last line comparing the first row with episodes to
    the last."""
    lines = ["| env steps | episodes | return | collision rate | success rate |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['env_steps']:,} | {r['episodes']} | " + " | ".join(
            _fmt(r[k], d) for k, d in (("return", 1), ("collision_rate", 3), ("success_rate", 3))) + " |")
    done = [r for r in rows if r["episodes"]]
    if len(done) >= 2:
        a, z = done[0], done[-1]
        lines.append(f"\nfirst -> last row: return {a['return']:.1f} -> {z['return']:.1f}, collision rate "
                     f"{a['collision_rate']:.3f} -> {z['collision_rate']:.3f}, success rate "
                     f"{a['success_rate']:.3f} -> {z['success_rate']:.3f}")  # fmt: skip
    return "\n".join(lines)


def episode_outcome(collision: np.ndarray, shape_error: np.ndarray, posture_error: np.ndarray,
                    dt: float = 0.1) -> tuple[bool, bool]:  # fmt: skip
    """``(collided, success)`` of one finished episode from its steps' info values, stacked over its T steps:
    ``collision`` (T,), ``shape_error`` (T, 2N-3), ``posture_error`` (T, 3); for a library that hands over
    whole episodes (RLlib's ``on_episode_end``). The definition of :meth:`LearningCurve.record`."""
    t = len(collision)
    k = success_window(dt)
    qf = np.asarray(shape_error, dtype=np.float64).reshape(t, -1)[-k:]
    qp = np.asarray(posture_error, dtype=np.float64).reshape(t, -1)[-k:]
    n_dist = _distances(qf)
    collided = bool(np.any(collision))
    ok = tail_success(float((qp[:, 0] ** 2 + qp[:, 1] ** 2).mean()), float((qf[:, :n_dist] ** 2).mean()))
    return collided, ok and not collided


def _distances(shape_error: np.ndarray) -> int:
    """N - 1: the distance components lead the 2N - 3 shape errors (the rest are angles)."""
    return (shape_error.shape[1] + 1) // 2


def _fmt(v: float, digits: int) -> str:
    return "-" if math.isnan(v) else f"{v:.{digits}f}"


def format_row(row: dict[str, float]) -> str:
    """One row on one line, as :class:`LearningCurve` prints it."""
    if not row["episodes"]:
        return f"env steps {row['env_steps']:>10,} | no episode ended"
    return (f"env steps {row['env_steps']:>10,} | episodes {row['episodes']:>5} | return {row['return']:9.1f} | "
            f"collision rate {row['collision_rate']:.3f} | success rate {row['success_rate']:.3f}")  # fmt: skip


def _rows(value: Any, b: int) -> np.ndarray:
    return np.asarray(value).reshape(b, -1)


class RecordLearningCurve(VectorWrapper):
    """A gymnasium vector env that feeds :class:`LearningCurve` ``curve`` from each step's ``info``.

    Works in the three autoreset modes (the env's ``metadata["autoreset_mode"]``): the reset steps of
    ``NEXT_STEP`` are not counted, the ending step of ``SAME_STEP`` is read from ``info["final_info"]``, and
    a masked reset (``DISABLED``) forgets what it cuts short. The return sums the info's reward terms, so
    that reward wrappers inside a ``SyncVectorEnv``'s envs (normalisation, clipping) leave it the env's.
    ``autoreset_mode`` is the wrapped env's (TorchRL's ``GymWrapper`` reads it to choose how it resets)."""

    def __init__(self, env: gym.vector.VectorEnv, curve: LearningCurve) -> None:
        super().__init__(env)
        curve.use_dt(_env_dt(env))
        self.curve = curve
        self.autoreset_mode = AutoresetMode(env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        self._pending = np.zeros(env.num_envs, dtype=bool)

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None):
        out = self.env.reset(seed=seed, options=options)  # it checks the options first
        mask = None if options is None else options.get("reset_mask")
        idx = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        # a seeded reset (or a full one) starts first episodes; a masked reset of ended ones (DISABLED) continues.
        # (A SyncVectorEnv's single envs cut only seeded episodes: an unseeded full reset of one leaves out a
        # whole episode per env.)
        if seed is not None or mask is None:
            self.curve.reset(idx)
        else:
            self.curve.discard(idx)
        self._pending[idx] = False
        return out

    def step(self, actions: Any):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        b = self.num_envs
        ended = np.asarray(terminated) | np.asarray(truncated)
        live = ~self._pending if self.autoreset_mode is AutoresetMode.NEXT_STEP else np.ones(b, dtype=bool)
        values = {k: _rows(info[k], b) for k in ("collision", "shape_error", "posture_error", *REWARD_INFO_KEYS)}
        if self.autoreset_mode is AutoresetMode.SAME_STEP and ended.any():
            final, idx = info["final_info"], np.flatnonzero(ended)
            for k, v in values.items():
                v = v.astype(np.float64)
                v[idx] = _rows(final[k], b)[idx]
                values[k] = v
        rew = sum(values[k][:, 0] for k in REWARD_INFO_KEYS)
        self.curve.record(rew, values["collision"][:, 0], values["shape_error"], values["posture_error"], ended, live)
        if self.autoreset_mode is AutoresetMode.NEXT_STEP:
            self._pending = ended.copy()
        return obs, reward, terminated, truncated, info


def _env_dt(env: gym.vector.VectorEnv) -> float:
    """The step (s) of a native vector env, or of the first env of a ``SyncVectorEnv`` of ``gym.make`` envs."""
    inner = env.unwrapped
    task = getattr(inner, "task", None)
    if task is None and getattr(inner, "envs", None):
        task = getattr(inner.envs[0].unwrapped, "task", None)
    if task is None:
        raise TypeError(f"RecordLearningCurve records NullSpaceFormation vector envs (the native one, or a "
                        f"SyncVectorEnv of gym.make envs); got {type(inner).__name__}")  # fmt: skip
    return float(task.dt)
