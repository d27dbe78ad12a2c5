"""A learned policy that picks one residual from a fixed table: ``NAME.npz`` (an MLP's weights, its observation
normalisation and the table of residuals) with its sidecar ``NAME.json`` (env kwargs, sizes, ``policy_kind``
and the near gate), as ``research/choice_student.py`` saves them (:func:`.policy.save_choice_policy`).

At every step the MLP maps the normalised observation (B, D) to one logit per residual (B, K), and the policy
acts with the residual (B, 2N) of the largest. The table is the fixed candidates of the planner's ``fixed=1``
(:meth:`.planner.Planner.fixed_candidates`, their first step): the policy is trained to pick what the planner
would pick. With a near gate it acts only where an obstacle or free robot comes within ``distance_m`` of a
robot in the next ``ahead_s`` seconds, as the observation has them (``observation.nearest_source_distance``);
elsewhere its residual is zero, the paper's controller.

Inference is numpy float64, as :func:`.policy.float64_actor` does for SB3 models and for the same reason: the
argmax of float32 logits can flip between CPUs on a near tie, and the closed loop amplifies one flip into
another episode. Torch is not needed to score it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rl.observation import nearest_source_distance
from ..rl.task import FormationTask


@dataclass
class NearGate:
    """Act only where a source comes within ``distance_m`` (m) of a robot in the next ``ahead_s`` (s)."""

    distance_m: float
    ahead_s: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.distance_m) and self.distance_m > 0):
            raise ValueError(f"near gate: distance_m must be a positive number, got {self.distance_m!r}")
        if not (np.isfinite(self.ahead_s) and self.ahead_s >= 0):
            raise ValueError(f"near gate: ahead_s must be a number >= 0, got {self.ahead_s!r}")

    def open(self, obs: np.ndarray, task: FormationTask) -> np.ndarray:
        """(B,) whether the gate lets the policy act on the observations (B, D) of ``task``."""
        return nearest_source_distance(obs, task.n, task.k_obs, self.ahead_s).min(1) < self.distance_m


@dataclass
class ChoicePolicy:
    """``act(obs, task)`` (B, 2N): the residual of the largest logit; zero where the gate (if any) is shut.

    ``layers`` are (D_i, D_i+1) weights and (D_i+1,) biases, tanh between them (not after the last); the
    observation is normalised as ``(obs - obs_mean) / obs_scale`` first; ``candidates`` (K, 2N)."""

    obs_mean: np.ndarray
    obs_scale: np.ndarray
    layers: list[tuple[np.ndarray, np.ndarray]]
    candidates: np.ndarray
    gate: NearGate | None = None

    def __post_init__(self) -> None:
        size = self.obs_mean.shape
        if len(size) != 1 or self.obs_scale.shape != size or not np.all(self.obs_scale > 0):
            raise ValueError(f"obs_mean {self.obs_mean.shape} and obs_scale {self.obs_scale.shape} must be two "
                             "vectors of one size, the scales positive")  # fmt: skip
        if not self.layers:
            raise ValueError("the MLP has no layers")
        width = size[0]
        for i, (w, b) in enumerate(self.layers):
            if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
                raise ValueError(f"layer {i}: weight {w.shape} and bias {b.shape} do not follow {width} inputs")
            width = w.shape[1]
        if self.candidates.ndim != 2 or self.candidates.shape[0] != width:
            raise ValueError(f"candidates {self.candidates.shape}: expected one row per logit ({width})")
        parts = [self.obs_mean, self.obs_scale, self.candidates, *(a for layer in self.layers for a in layer)]
        if not all(np.isfinite(a).all() for a in parts):
            raise ValueError("the weights, normalisation or candidates hold NaN or inf")

    @property
    def observation_size(self) -> int:
        return int(self.obs_mean.shape[0])

    @property
    def action_size(self) -> int:
        return int(self.candidates.shape[1])

    def logits(self, obs: np.ndarray) -> np.ndarray:
        """(B, K) from the observations (B, D), in float64."""
        x = (np.asarray(obs, dtype=np.float64) - self.obs_mean) / self.obs_scale
        for i, (w, b) in enumerate(self.layers):
            x = x @ w + b
            if i < len(self.layers) - 1:
                x = np.tanh(x)
        return x

    def check_sizes(self, obs: np.ndarray, task: FormationTask) -> None:
        """A ``ValueError`` naming both sizes if the observations (B, D) or the task's actions are not this policy's."""
        if obs.shape[1] != self.observation_size or task.action_size != self.action_size:
            raise ValueError(f"the policy observes {self.observation_size} values and acts on {self.action_size}, "
                             f"the task gives {obs.shape[1]} and takes {task.action_size} (another N or "
                             "n_nearest_obstacles?)")  # fmt: skip

    def acting(self, obs: np.ndarray, task: FormationTask) -> np.ndarray:
        """(B,) where the policy acts: where the gate is open, everywhere without one."""
        return np.ones(len(obs), dtype=bool) if self.gate is None else self.gate.open(obs, task)

    def pick(self, obs: np.ndarray, task: FormationTask) -> np.ndarray:
        """(B,) the index of the candidate acted with; -1 where the gate is shut (the zero residual)."""
        self.check_sizes(obs, task)
        return np.where(self.acting(obs, task), self.logits(obs).argmax(1), -1)

    def __call__(self, obs: np.ndarray, task: FormationTask) -> np.ndarray:
        pick = self.pick(obs, task)
        return np.where(pick[:, None] >= 0, self.candidates[np.maximum(pick, 0)], 0.0)

    # ---------------------------------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of a ``.npz``: ``obs_mean``, ``obs_scale``, ``candidates``, ``layer_I_weight``/``_bias``."""
        out = {"obs_mean": self.obs_mean, "obs_scale": self.obs_scale, "candidates": self.candidates}
        for i, (w, b) in enumerate(self.layers):
            out[f"layer_{i}_weight"], out[f"layer_{i}_bias"] = w, b
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], gate: NearGate | None) -> ChoicePolicy:
        """The policy of :meth:`arrays`; missing or inconsistent arrays are a ``ValueError`` naming them."""
        missing = {"obs_mean", "obs_scale", "candidates", "layer_0_weight", "layer_0_bias"} - arrays.keys()
        if missing:
            raise ValueError(f"missing arrays {sorted(missing)}")
        f = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
        layers = []
        while f"layer_{len(layers)}_weight" in f:
            i = len(layers)
            if f"layer_{i}_bias" not in f:
                raise ValueError(f"missing array layer_{i}_bias")
            layers.append((f[f"layer_{i}_weight"], f[f"layer_{i}_bias"]))
        known = {"obs_mean", "obs_scale", "candidates"} | {f"layer_{i}_{p}" for i in range(len(layers)) for p in ("weight", "bias")}
        if set(f) - known:
            raise ValueError(f"arrays {sorted(set(f) - known)} are not of a choice policy (a gap in the layers?)")
        return cls(f["obs_mean"], f["obs_scale"], layers, f["candidates"], gate)
