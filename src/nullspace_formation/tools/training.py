"""Residual PPO training (stable-baselines3) on the SB3 adapter: ``train.py`` and ``nsf train``.

PPO runs on :func:`nullspace_formation.frontends.sb3.make_vec_env` (all environments in one batched core) under
``VecNormalize`` and ``VecMonitor``. The policy starts as the analytical baseline: in residual mode a zero
action is the paper's controller, SB3's orthogonal init already gives the action head a gain of 0.01, this
module also zeroes its bias and scales its weights by ``head_scale``, and the log-std starts at
``log_std_init`` (default -2.0, std 0.14). Callbacks: SB3's ``CheckpointCallback`` (with the VecNormalize
statistics) and :class:`BaselineEvalCallback`, which scores the current policy against the baseline on the
validation seeds (paired, with a bootstrap CI of the primary cost), logs it to tensorboard and keeps the
best model. Resuming from a checkpoint checks its observation and action sizes first.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from .policy import PolicySpec, make_policy
from .scoring import (
    SCORING_SEED_START,
    VALIDATION_SEED_START,
    SuiteEntry,
    run_episodes,
    summarize,
)

TRAINING_SEED_LIMIT = VALIDATION_SEED_START


@dataclass
class TrainConfig:
    """Every knob of a training run (TOML keys of ``--config`` and flags of the same names)."""

    scenario: str = "realistic"
    n_robots: int | None = None
    timesteps: int = 200_000
    seed: int = 0
    n_envs: int = 16
    action_mode: str = "residual"
    residual_scale: float = 0.3
    w_shape: float = 1.0
    w_posture: float = 1.0
    w_collision: float = 10.0
    w_proximity: float = 1.0
    terminate_on_collision: bool = False
    out: str = "runs/train"
    # PPO
    learning_rate: float = 3e-4
    n_steps: int = 256
    batch_size: int = 1024
    n_epochs: int = 5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    net_arch: tuple[int, ...] = (128, 128)
    log_std_init: float = -2.0
    head_scale: float = 0.1
    # evaluation and checkpoints
    eval_every: int = 25_000
    eval_episodes: int = 32
    checkpoint_every: int = 50_000
    resume: str | None = None

    def env_kwargs(self) -> dict[str, Any]:
        kw: dict[str, Any] = {"scenario": self.scenario, "action_mode": self.action_mode,
                              "residual_scale": self.residual_scale, "w_shape": self.w_shape,
                              "w_posture": self.w_posture, "w_collision": self.w_collision,
                              "w_proximity": self.w_proximity, "terminate_on_collision": self.terminate_on_collision}  # fmt: skip
        if self.n_robots is not None:
            kw["n_robots"] = self.n_robots
        return kw

    @staticmethod
    def from_toml(path: str | Path, **overrides: Any) -> TrainConfig:
        from ..scenarios.scenario import ScenarioError, tomllib

        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ScenarioError(f"{p}: cannot read the training config: {exc}") from exc
        names = {f.name for f in fields(TrainConfig)}
        for k in data:
            if k not in names:
                raise ScenarioError(f"{p}: {k}: unknown field (expected one of {sorted(names)})")
        types = {f.name: f.type for f in fields(TrainConfig)}
        for k, v in data.items():
            want = types[k]
            ok = {
                "int": isinstance(v, int) and not isinstance(v, bool),
                "int | None": v is None or (isinstance(v, int) and not isinstance(v, bool)),
                "float": isinstance(v, (int, float)) and not isinstance(v, bool),
                "bool": isinstance(v, bool),
                "str": isinstance(v, str),
                "str | None": v is None or isinstance(v, str),
                "tuple[int, ...]": isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in v),
            }.get(want, True)
            if not ok:
                raise ScenarioError(f"{p}: {k}: expected {want}, got {v!r}")
        data.update({k: v for k, v in overrides.items() if v is not None})
        if "net_arch" in data:
            data["net_arch"] = tuple(int(v) for v in data["net_arch"])
        return TrainConfig(**data)

    def validate(self) -> None:
        if not 0 <= self.seed < TRAINING_SEED_LIMIT:
            raise ValueError(f"seed must be in [0, {TRAINING_SEED_LIMIT}) (validation and scoring seeds start there)")
        if self.seed + self.n_envs > TRAINING_SEED_LIMIT:
            raise ValueError("seed + n_envs must stay below the validation seeds")
        for name in ("timesteps", "n_envs", "n_steps", "batch_size", "n_epochs", "eval_episodes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if VALIDATION_SEED_START + self.eval_episodes > SCORING_SEED_START:
            raise ValueError(f"eval_episodes must be <= {SCORING_SEED_START - VALIDATION_SEED_START} "
                             "(validation seeds must stay below the scoring seeds)")  # fmt: skip


def init_residual_head(model, head_scale: float) -> float:
    """Make the untrained policy output about zero: zero the action head's bias, scale its weights.

    Returns the largest |mean action| over a batch of random normalised observations."""
    import torch as th

    net = model.policy.action_net
    with th.no_grad():
        net.weight.mul_(head_scale)
        net.bias.zero_()
        obs = th.randn(256, *model.observation_space.shape)
        mean = model.policy.get_distribution(obs).distribution.mean
    return float(mean.abs().max())


class BaselineEvalCallback:
    """Factory of an SB3 callback that scores the policy against the baseline every ``every`` steps."""

    def __new__(cls, cfg: TrainConfig, out: Path, env_kwargs: dict[str, Any], console=None):
        from stable_baselines3.common.callbacks import BaseCallback

        from .policy import save_policy

        entry = SuiteEntry(cfg.scenario, None, cfg.n_robots)
        seeds = list(range(VALIDATION_SEED_START, VALIDATION_SEED_START + cfg.eval_episodes))
        policy_kwargs = {k: v for k, v in env_kwargs.items() if k in ("action_mode", "residual_scale", "n_nearest_obstacles")}

        class _Callback(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.best = math.inf
                self.history: list[dict[str, Any]] = []
                self.t0 = time.time()
                self.first_beat_s: float | None = None
                self.baseline_rows = run_episodes(entry, seeds, make_policy("baseline"))
                self._last = 0

            def _on_step(self) -> bool:
                if self.num_timesteps - self._last >= cfg.eval_every:
                    self._last = self.num_timesteps
                    self.evaluate()
                return True

            def evaluate(self) -> dict[str, Any]:
                venv = self.training_env

                def act(obs, task):
                    a, _ = self.model.predict(venv.normalize_obs(obs), deterministic=True)
                    return a

                rows = run_episodes(entry, seeds, PolicySpec("ppo", act, policy_kwargs))
                s = summarize(rows, self.baseline_rows)
                pc = s["primary_cost"]
                rec = {"timesteps": int(self.num_timesteps), "wall_s": time.time() - self.t0,
                       "primary_cost": pc["policy"], "baseline_primary_cost": pc["baseline"],
                       "diff": pc["diff"], "ci95": pc["ci95"], "verdict": pc["verdict"],
                       "collision_rate": s["collided"]["policy"], "baseline_collision_rate": s["collided"]["baseline"]}  # fmt: skip
                self.history.append(rec)
                for k in ("primary_cost", "diff", "collision_rate"):
                    self.logger.record(f"eval/{k}", rec[k])
                self.logger.record("eval/baseline_primary_cost", rec["baseline_primary_cost"])
                if pc["verdict"] == "better" and self.first_beat_s is None:
                    self.first_beat_s = rec["wall_s"]
                    rec["first_beat"] = True
                if pc["policy"] < self.best:
                    self.best = pc["policy"]
                    save_policy(self.model, venv, out / "best_model.zip", env_kwargs,
                                {"timesteps": rec["timesteps"], "validation": rec, "config": asdict(cfg)})  # fmt: skip
                (out / "eval_log.json").write_text(json.dumps({"history": self.history,
                                                               "first_beat_wall_s": self.first_beat_s}, indent=1))  # fmt: skip
                if console is not None:
                    console.print(f"[eval] {rec['timesteps']:>8d} steps  primary cost {pc['policy']:.4f} vs "
                                  f"baseline {pc['baseline']:.4f}  diff {pc['diff']:+.4f} "
                                  f"CI [{pc['ci95'][0]:+.4f}, {pc['ci95'][1]:+.4f}]  {pc['verdict']}")  # fmt: skip
                return rec

        return _Callback()


def train(cfg: TrainConfig, progress: bool = True) -> dict[str, Any]:
    """Train a residual PPO policy; returns a summary (also written to ``OUT/summary.json``)."""
    from rich.console import Console
    from rich.table import Table
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from ..frontends.sb3 import make_vec_env
    from .policy import save_policy, sidecars

    cfg.validate()
    console = Console()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = cfg.env_kwargs()
    base = VecMonitor(make_vec_env(cfg.n_envs, seed=cfg.seed, **env_kwargs))
    if cfg.resume:
        model_path = Path(cfg.resume)
        if not model_path.is_file():
            raise FileNotFoundError(f"{model_path}: no such checkpoint")
        meta_path, norm_path = sidecars(model_path)  # also finds CheckpointCallback's file names
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        want_obs = int(base.observation_space.shape[0])
        want_act = int(base.action_space.shape[0])
        got_obs = meta.get("observation_size")
        got_act = meta.get("action_size")
        model = PPO.load(model_path, device="cpu")
        got_obs = int(model.observation_space.shape[0]) if got_obs is None else got_obs
        got_act = int(model.action_space.shape[0]) if got_act is None else got_act
        if (got_obs, got_act) != (want_obs, want_act):
            raise ValueError(
                f"{model_path}: checkpoint observes {got_obs} values and acts on {got_act}, this run's env has "
                f"{want_obs} and {want_act} (N = {want_act // 2}); resume with the checkpoint's n_robots and "
                f"n_nearest_obstacles"
            )
        venv = VecNormalize.load(str(norm_path), base) if norm_path.exists() else VecNormalize(base)
        venv.training = True
        model = PPO.load(model_path, env=venv, device="cpu", tensorboard_log=str(out / "tb"))
        reset = False
    else:
        venv = VecNormalize(base, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=cfg.gamma)
        model = PPO(
            "MlpPolicy", venv, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
            ent_coef=cfg.ent_coef, seed=cfg.seed, device="cpu", verbose=0, tensorboard_log=str(out / "tb"),
            policy_kwargs={"net_arch": list(cfg.net_arch), "log_std_init": cfg.log_std_init},
        )  # fmt: skip
        init_residual_head(model, cfg.head_scale)
        reset = True
    from .policy import RUN_META

    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    (out / "checkpoints" / RUN_META).write_text(json.dumps({
        "env_kwargs": env_kwargs, "observation_size": int(base.observation_space.shape[0]),
        "action_size": int(base.action_space.shape[0])}, indent=1))  # fmt: skip
    evalcb = BaselineEvalCallback(cfg, out, env_kwargs, console=console if progress else None)
    ckpt = CheckpointCallback(save_freq=max(1, cfg.checkpoint_every // cfg.n_envs), save_path=str(out / "checkpoints"),
                              name_prefix="ppo", save_vecnormalize=True)  # fmt: skip
    t0 = time.time()
    model.learn(cfg.timesteps, callback=CallbackList([ckpt, evalcb]), progress_bar=progress,
                reset_num_timesteps=reset, tb_log_name="ppo")  # fmt: skip
    wall = time.time() - t0
    final = evalcb.evaluate()
    save_policy(model, venv, out / "final_model.zip", env_kwargs, {"timesteps": int(model.num_timesteps),
                                                                  "config": asdict(cfg)})  # fmt: skip
    summary = {"config": asdict(cfg), "timesteps": int(model.num_timesteps), "wall_s": wall,
               "env_steps_per_s": cfg.timesteps / wall if wall > 0 else None, "final_validation": final,
               "best_validation_primary_cost": evalcb.best, "first_beat_wall_s": evalcb.first_beat_s,
               "best_model": str(out / "best_model.zip"), "final_model": str(out / "final_model.zip")}  # fmt: skip
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    t = Table(title=f"residual PPO on {cfg.scenario} - validation seeds {VALIDATION_SEED_START}:{cfg.eval_episodes}")
    for c in ("timesteps", "wall (s)", "env steps/s", "policy cost", "baseline cost", "diff [95% CI]", "verdict"):
        t.add_column(c, justify="right")
    t.add_row(f"{summary['timesteps']:,}", f"{wall:.0f}", f"{summary['env_steps_per_s']:.0f}",
              f"{final['primary_cost']:.4f}", f"{final['baseline_primary_cost']:.4f}",
              f"{final['diff']:+.4f} [{final['ci95'][0]:+.4f}, {final['ci95'][1]:+.4f}]", final["verdict"])  # fmt: skip
    if progress:
        console.print(t)
        console.print(f"best model: {out / 'best_model.zip'}   final model: {out / 'final_model.zip'}")
    return summary


def add_arguments(parser) -> None:
    """The flags of ``train.py`` / ``nsf train``: ``--config FILE.toml`` and one flag per config field."""
    parser.add_argument("--config", help="a TOML file with TrainConfig fields (flags override it)")
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.name == "net_arch":
            parser.add_argument(flag, type=int, nargs="+", default=None, help="hidden layer sizes")
        elif f.type == "bool":
            parser.add_argument(flag, type=lambda s: s.lower() in ("1", "true", "yes"), default=None,
                                help=f"true/false, default {f.default}")
        elif f.type in ("int", "int | None"):
            parser.add_argument(flag, type=int, default=None, help=f"default {f.default}")
        elif f.type == "float":
            parser.add_argument(flag, type=float, default=None, help=f"default {f.default}")
        else:
            parser.add_argument(flag, type=str, default=None, help=f"default {f.default}")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args) -> TrainConfig:
    overrides = {f.name: getattr(args, f.name) for f in fields(TrainConfig)}
    if overrides.get("net_arch") is not None:
        overrides["net_arch"] = tuple(overrides["net_arch"])
    if args.config:
        return TrainConfig.from_toml(args.config, **overrides)
    return TrainConfig(**{k: v for k, v in overrides.items() if v is not None})
