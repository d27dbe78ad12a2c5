"""Trained policies on disk: an SB3 model ``NAME.zip``, its env kwargs ``NAME.json`` and its observation
normalisation ``NAME.vecnormalize.pkl`` (SB3's ``VecNormalize`` statistics), as ``train.py`` saves them."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..rl.task import FormationTask

#: ``act(obs, task)``: the actions (B, 2N) of the task's B environments.
Policy = Callable[[np.ndarray, FormationTask], np.ndarray]


@dataclass
class PolicySpec:
    """What to run: a name for the table, how to act, and the env kwargs its actions and observations need."""

    name: str
    act: Policy
    env_kwargs: dict[str, Any]


def zero_policy(obs: np.ndarray, task: FormationTask) -> np.ndarray:
    return np.zeros((task.num_envs, task.action_size))


def make_policy(spec: str, seed: int = 0) -> PolicySpec:
    """``baseline``, ``zero``, ``random``, ``planner`` (or ``planner:NAME=VALUE,...``, see
    :mod:`.planner`) or the path of an SB3 ``.zip`` saved by ``train.py``."""
    if spec == "baseline":
        return PolicySpec("baseline", zero_policy, {"action_mode": "residual"})
    if spec == "zero":
        return PolicySpec("zero", zero_policy, {})
    if spec == "random":
        rng = np.random.default_rng(seed)

        def act(obs, task):
            return rng.uniform(-1.0, 1.0, size=(task.num_envs, task.action_size))

        return PolicySpec("random", act, {})
    if spec == "planner" or spec.startswith("planner:"):
        from .planner import Planner, parse_planner_spec

        planner = Planner(parse_planner_spec(spec))
        return PolicySpec("planner", planner, planner.env_kwargs())  # act is the Planner: its settings, stats
    path = Path(spec)
    if path.suffix != ".zip":
        raise ValueError(f"--policy must be baseline, zero, random, planner or a PATH.zip, got {spec!r}")
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such policy file")
    return load_sb3_policy(path)

#: Written by ``train.py`` beside its checkpoints: the env kwargs every checkpoint of the run shares.
RUN_META = "env.json"


def sidecars(path: str | Path) -> tuple[Path, Path]:
    """The ``.json`` (env kwargs) and ``.vecnormalize.pkl`` files that go with ``path`` (a ``.zip``).

    For SB3's ``CheckpointCallback`` files ``PREFIX_N_steps.zip`` they are the run's ``env.json`` in the same
    folder and ``PREFIX_vecnormalize_N_steps.pkl``."""
    p = Path(path)
    stem = p.with_suffix("")
    meta, norm = stem.with_suffix(".json"), Path(str(stem) + ".vecnormalize.pkl")
    ckpt = re.fullmatch(r"(.+)_(\d+)_steps", p.stem)
    if ckpt:
        if not meta.exists():
            meta = p.with_name(RUN_META)
        if not norm.exists():
            norm = p.with_name(f"{ckpt[1]}_vecnormalize_{ckpt[2]}_steps.pkl")
    return meta, norm


def save_policy(model, vecnorm, path: str | Path, env_kwargs: dict[str, Any], extra: dict[str, Any] | None = None) -> None:
    """Save ``model`` to ``path`` with its env kwargs and (if any) the VecNormalize statistics."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    model.save(p)
    meta_path, norm_path = sidecars(p)
    obs_size = int(np.prod(model.observation_space.shape))
    meta = {"env_kwargs": env_kwargs, "observation_size": obs_size,
            "action_size": int(np.prod(model.action_space.shape)), **(extra or {})}  # fmt: skip
    meta_path.write_text(json.dumps(meta, indent=1, default=str))
    if vecnorm is not None:
        vecnorm.save(str(norm_path))


def load_sb3_policy(path: str | Path):
    """A :class:`PolicySpec` acting with the SB3 model at ``path``."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from ..frontends.sb3 import make_vec_env

    p = Path(path)
    meta_path, norm_path = sidecars(p)
    if not meta_path.exists():
        raise FileNotFoundError(f"{meta_path}: missing (train.py writes it beside {p.name}: the env kwargs)")
    meta = json.loads(meta_path.read_text())
    env_kwargs = dict(meta["env_kwargs"])
    model = PPO.load(p, device="cpu")
    norm = None
    if norm_path.exists():
        if meta.get("policy_kind") == "shared_agents":
            from ..frontends.sb3_agents import make_agent_vec_env

            dummy = make_agent_vec_env(1, **env_kwargs)
        else:
            dummy = make_vec_env(1, **env_kwargs)
        norm = VecNormalize.load(str(norm_path), dummy)
        norm.training = False
        norm.norm_reward = False
    want = int(np.prod(model.observation_space.shape))
    if meta.get("policy_kind") == "shared_agents":
        return _shared_agent_spec(p, model, env_kwargs, norm, want)

    def act(obs: np.ndarray, task: FormationTask) -> np.ndarray:
        if obs.shape[1] != want:
            raise ValueError(f"{p}: the policy observes {want} values, the task gives {obs.shape[1]} "
                             f"(another N or n_nearest_obstacles?)")  # fmt: skip
        x = norm.normalize_obs(obs) if norm is not None else obs
        a, _ = model.predict(x, deterministic=True)
        return a

    # what the policy's actions and observations depend on; the suite gives the scenario, the scorer the rewards
    acting = {k: v for k, v in env_kwargs.items() if k in ("action_mode", "residual_scale", "n_nearest_obstacles")}
    return PolicySpec(p.stem, act, acting)


def _shared_agent_spec(p: Path, model, env_kwargs: dict[str, Any], norm, want: int):
    """A shared-parameter policy over agents (``examples/shared_policy_ppo.py``): one model acts for every robot."""
    from ..rl.observation import agent_observe

    def act(obs: np.ndarray, task: FormationTask) -> np.ndarray:
        aobs = agent_observe(task.state, task.ev, task.batch, task.k_obs)
        b, n, d = aobs.shape
        if d != want:
            raise ValueError(f"{p}: the policy observes {want} values per agent, the task gives {d}")
        x = aobs.reshape(b * n, d)
        x = norm.normalize_obs(x) if norm is not None else x
        a, _ = model.predict(x, deterministic=True)
        return a.reshape(b, 2 * n)

    acting = {k: v for k, v in env_kwargs.items() if k in ("action_mode", "residual_scale", "n_nearest_obstacles")}
    return PolicySpec(p.stem, act, acting)
