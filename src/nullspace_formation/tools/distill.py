"""Distillation: a residual policy that imitates the privileged planner (behaviour cloning with DAgger).

``nsf distill --scenario realistic --out runs/distill``:

1. **Teacher rollouts.** The planner (:mod:`.planner`: MPPI with the simulator as its model, privileged) acts
   on ``episodes`` training episodes; every visited observation is recorded with the planner's residual.
2. **Fit.** A Stable-Baselines3 ``MlpPolicy`` (the network ``train.py`` builds, ``net_arch``) is fitted to
   those pairs: its deterministic action (the Gaussian's mean) by mean squared error (Adam), on
   observations normalised by their own mean and variance, which are saved as the policy's
   ``VecNormalize`` statistics. The student sees only what any policy sees: the observation. A pair whose
   observation has an obstacle within ``near_m`` of a robot weighs ``1 + near_weight``: most steps are far
   from every obstacle, where the planner's residual is mostly its sampling noise around the paper's
   controller, and the few steps that decide a collision would otherwise drown in them.
3. **DAgger** (Ross et al., 2011), ``dagger_rounds`` times: the student acts on ``dagger_episodes`` new
   training episodes while the planner labels every state the student visits; the fit is repeated on all
   pairs so far. Behaviour cloning alone trains on the teacher's states only, and the student's own
   mistakes lead it to states it never saw labelled.
4. After every fit the student is scored against the paper's controller on the validation seeds; the one
   with the lowest primary cost is ``OUT/best_model.zip``.

With ``shared_policy`` the student is one shared per-robot model (the kind ``train.py --shared-policy true``
trains): every robot's agent observation (its own relative view) is a pair with that robot's two residuals,
so a formation of N robots gives N pairs per step, and the model acts for every robot.

The saved models are ordinary ``train.py`` models (sidecars with the env kwargs and the ``VecNormalize``
statistics): ``nsf score --policy OUT/best_model.zip`` scores one, and ``train.py --resume`` fine-tunes one
with PPO. Training seeds start at ``seed`` (teacher episodes, then each DAgger round's), below the
validation seeds; the scoring seeds are never used.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from .policy import POLICY_KIND_KEY, SHARED_AGENTS, PolicySpec, make_policy, save_policy, write_atomic
from .scoring import VALIDATION_SEED_START, SuiteEntry, run_episodes, summarize


@dataclass
class DistillConfig:
    """Every knob of a distillation run (flags of ``nsf distill`` of the same names)."""

    scenario: str = "realistic"
    n_robots: int | None = None
    #: a planner spec (docs/scoring.md); more samples and a longer horizon than the scoring default give labels
    #: with less sampling noise
    teacher: str = "planner:samples=32,horizon=20"
    #: residuals over ``baseline_plus`` (the planner plans, and the student acts, on that controller)
    inter_robot_avoidance: bool = False
    #: the controller's and the observation's obstacles from the least-squares line through this many sensed
    #: positions (``[controller] obstacle_track``; 2 is the scenario's finite difference), for both
    obstacle_track: int = 2
    #: the task's ``residual_gate`` (m) for the planner and the student; 0 is off
    residual_gate: float = 0.0
    #: a shared per-robot student (``train.py --shared-policy true``'s kind): one model acts for every robot on
    #: that robot's own view, fitted to each robot's two residuals
    shared_policy: bool = False
    episodes: int = 192  #: teacher episodes
    dagger_rounds: int = 4
    dagger_episodes: int = 128  #: student episodes per DAgger round
    near_m: float = 1.5  #: a pair with an obstacle this close (m) to a robot ...
    #: ... or coming this close within the next near_s seconds, at the observed velocities (0: now only) ...
    near_s: float = 0.0
    near_weight: float = 5.0  #: ... weighs 1 + near_weight in the fit
    net_arch: tuple[int, ...] = (256, 256)
    epochs: int = 15
    batch_size: int = 1024
    learning_rate: float = 1e-3
    eval_episodes: int = 128
    seed: int = 0
    out: str = "runs/distill"

    def acting_settings(self) -> dict[str, Any]:
        """The env kwargs of the controller and gate the planner plans on and the student acts on."""
        from .training import controller_kwarg

        kw: dict[str, Any] = controller_kwarg(self)
        if self.residual_gate:
            kw["residual_gate"] = self.residual_gate
        return kw

    def validate(self) -> None:
        from ..rl.validation import check_task_kwargs
        from .planner import parse_planner_spec
        from .training import TRAINING_SEED_LIMIT, check_controller_fields

        for name in ("episodes", "dagger_episodes", "epochs", "batch_size", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.dagger_rounds < 0:
            raise ValueError(f"--dagger-rounds must be >= 0, got {self.dagger_rounds}")
        if not self.net_arch or any(w < 1 for w in self.net_arch):
            raise ValueError(f"--net-arch: expected one or more layer sizes >= 1, got {self.net_arch!r}")
        for name in ("learning_rate", "near_m"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"--{name.replace('_', '-')} must be finite and > 0, got {v}")
        for name in ("near_weight", "residual_gate", "near_s"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"--{name.replace('_', '-')} must be finite and >= 0, got {v}")
        if self.seed < 0 or self.seed + self.episodes + self.dagger_rounds * self.dagger_episodes > TRAINING_SEED_LIMIT:
            raise ValueError(f"the training seeds [seed, seed + episodes + dagger_rounds * dagger_episodes) must lie in "
                             f"[0, {TRAINING_SEED_LIMIT}) (validation and scoring seeds start there)")  # fmt: skip
        if not (self.teacher == "planner" or self.teacher.startswith("planner:")):
            raise ValueError(f"--teacher must be a planner spec (planner or planner:NAME=VALUE,...), got {self.teacher!r}")
        parse_planner_spec(self.teacher)
        check_task_kwargs({"n_robots": self.n_robots, **self.acting_settings()})
        from ..scenarios.family import load_any

        load_any(self.scenario)
        check_controller_fields(self)


def rollout_pairs(task, actor: PolicySpec, teacher: PolicySpec, shared: bool = False, ahead_s: float = 0.0,
                  progress=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Run ``task``'s episodes to their horizon under ``actor`` (with ``actor`` the teacher, its own actions).
    Returns, for every visited state, the observation, the ``teacher``'s residual there and the distance of
    the nearest obstacle to a robot (its closest approach within ``ahead_s`` seconds:
    ``nearest_source_distance``): (T * B, D), (T * B, 2N), (T * B,); with ``shared``, per robot: its agent
    observation, its two residuals and the same distance, (T * B * N, D_agent), (T * B * N, 2), (T * B * N,)."""
    from ..frontends.sb3_agents import slot_observations
    from ..rl.observation import nearest_source_distance

    steps = int(task.horizon.max())
    obs, labels, nearest = [], [], []
    for _ in range(steps):
        o = task.obs.copy()
        label = np.asarray(teacher.act(o, task), dtype=np.float32)
        near = nearest_source_distance(o, task.n, task.k_obs, ahead_s).min(axis=1)
        if shared:
            obs.append(slot_observations(task))
            labels.append(label.reshape(-1, 2))
            nearest.append(np.repeat(near, task.n))
        else:
            obs.append(o)
            labels.append(label.copy())
            nearest.append(near)
        task.step(label if actor is teacher else actor.act(o, task))
        if progress is not None:
            progress(1)
    return np.concatenate(obs), np.concatenate(labels), np.concatenate(nearest)


def fit_student(model, obs: np.ndarray, labels: np.ndarray, weights: np.ndarray, epochs: int, batch_size: int,
                learning_rate: float, seed: int) -> dict[str, float]:  # fmt: skip
    """Fit the deterministic action of SB3 ``model``'s policy to ``labels`` (P, 2N) on the normalised ``obs``
    (P, D): weighted mean squared error (``weights`` (P,)), Adam. Returns the (unweighted) mean squared errors on
    a held-out 5% before and after, and that of the zero action."""
    import torch as th

    policy = model.policy
    x = th.as_tensor(obs, dtype=th.float32)
    y = th.as_tensor(labels, dtype=th.float32)
    w = th.as_tensor(weights, dtype=th.float32)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(x))
    held, train = order[: max(1, len(x) // 20)], order[max(1, len(x) // 20) :]
    opt = th.optim.Adam(policy.parameters(), lr=learning_rate)

    def mean_action(batch):
        features = policy.extract_features(batch, policy.pi_features_extractor)
        return policy.action_net(policy.mlp_extractor.forward_actor(features))

    def held_mse() -> float:
        with th.no_grad():
            return float(((mean_action(x[held]) - y[held]) ** 2).mean())

    before = held_mse()
    for _ in range(epochs):
        rng.shuffle(train)
        for i in range(0, len(train), batch_size):
            b = train[i : i + batch_size]
            loss = (w[b, None] * (mean_action(x[b]) - y[b]) ** 2).sum() / (w[b].sum() * y.shape[1])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return {"held_out_mse_before": before, "held_out_mse": held_mse(),
            "held_out_mse_zero_action": float((y[held] ** 2).mean())}  # fmt: skip


def distill(cfg: DistillConfig, progress: bool = True) -> dict[str, Any]:
    """Run the distillation of the module docstring; returns its summary (also ``OUT/summary.json``)."""
    import torch as th
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from ..frontends.env import seeded_generators
    from ..frontends.sb3 import make_vec_env
    from ..frontends.sb3_agents import make_agent_vec_env, slot_observations
    from ..rl.task import FormationTask
    from ..scenarios.family import load_any

    cfg.validate()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    console = Console()
    th.manual_seed(cfg.seed)
    teacher = make_policy(cfg.teacher, seed=cfg.seed)
    env_kwargs: dict[str, Any] = {"scenario": cfg.scenario, **teacher.env_kwargs, **cfg.acting_settings(),
                                  "terminate_on_collision": False}  # fmt: skip
    if cfg.n_robots is not None:
        env_kwargs["n_robots"] = cfg.n_robots
    source = load_any(cfg.scenario)
    task_kwargs = {k: v for k, v in env_kwargs.items() if k != "scenario"}
    entry = SuiteEntry(cfg.scenario, None, cfg.n_robots)
    val_seeds = list(range(VALIDATION_SEED_START, VALIDATION_SEED_START + cfg.eval_episodes))
    baseline_rows = run_episodes(entry, val_seeds, make_policy("baseline"))
    student_env = (make_agent_vec_env if cfg.shared_policy else make_vec_env)(1, seed=cfg.seed, **env_kwargs)
    venv = VecNormalize(student_env, norm_obs=True, norm_reward=False, clip_obs=10.0)

    def new_student():
        return PPO("MlpPolicy", venv, device="cpu", seed=cfg.seed, verbose=0,
                   policy_kwargs={"net_arch": list(cfg.net_arch), "log_std_init": -2.0})  # fmt: skip

    def student_spec(model) -> PolicySpec:
        def act(obs, task):
            if cfg.shared_policy:
                a, _ = model.predict(venv.normalize_obs(slot_observations(task)), deterministic=True)
                return a.reshape(task.num_envs, 2 * task.n)
            a, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
            return a

        return PolicySpec("student", act, task_kwargs)

    kind = {POLICY_KIND_KEY: SHARED_AGENTS} if cfg.shared_policy else {}
    rounds = [("teacher", cfg.episodes)] + [(f"DAgger {r + 1}", cfg.dagger_episodes) for r in range(cfg.dagger_rounds)]
    horizon = int(round(source.horizon_s / source.dt))
    obs_all: list[np.ndarray] = []
    lab_all: list[np.ndarray] = []
    near_all: list[np.ndarray] = []
    history: list[dict[str, Any]] = []
    best, model, next_seed = math.inf, None, cfg.seed
    # about 1.2 s per episode at the default teacher's 640 simulated steps per control step (2 cores, measured)
    total = cfg.episodes + cfg.dagger_rounds * cfg.dagger_episodes
    minutes = total * 1.2 * max(0.5, teacher.act.settings.env_steps_per_control_step / 640) / 60
    if progress:
        console.print(f"nsf distill: {len(rounds)} rounds, {total} episodes labelled by {cfg.teacher}, a fit and a "
                      f"validation after each: about {minutes:.0f} min on 2 cores")  # fmt: skip
    t0 = time.time()
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, disable=not progress) as prog:  # fmt: skip
        for name, count in rounds:
            bar = prog.add_task(f"{name}: {count} episodes, the planner labels every step", total=horizon)
            task = FormationTask(count, source, **task_kwargs)
            seeds = list(range(next_seed, next_seed + count))
            next_seed += count
            task.reset_envs(np.arange(count), seeded_generators(seeds, count))
            actor = teacher if model is None else student_spec(model)
            o, y, d = rollout_pairs(task, actor, teacher, cfg.shared_policy, cfg.near_s,
                                    lambda k, bar=bar: prog.advance(bar, k))  # fmt: skip
            obs_all.append(o)
            lab_all.append(y)
            near_all.append(d)
            obs = np.concatenate(obs_all).astype(np.float64)
            labels = np.concatenate(lab_all)
            venv.obs_rms.mean, venv.obs_rms.var, venv.obs_rms.count = obs.mean(0), obs.var(0), float(len(obs))
            near = np.concatenate(near_all) < cfg.near_m
            model = new_student()
            fit = fit_student(model, venv.normalize_obs(obs), labels, 1.0 + cfg.near_weight * near, cfg.epochs,
                              cfg.batch_size, cfg.learning_rate, cfg.seed)  # fmt: skip
            fit["near_share"] = float(near.mean())
            s = summarize(run_episodes(entry, val_seeds, student_spec(model)), baseline_rows)
            rec = {"round": name, "pairs": int(len(obs)), "seeds": [seeds[0], count], "wall_s": time.time() - t0, **fit,
                   **{k: s[m][w] for k, m, w in (("success_rate", "success", "policy"),
                                                 ("baseline_success_rate", "success", "baseline"),
                                                 ("collision_rate", "collided", "policy"),
                                                 ("baseline_collision_rate", "collided", "baseline"),
                                                 ("primary_cost", "primary_cost", "policy"),
                                                 ("baseline_primary_cost", "primary_cost", "baseline"))}}  # fmt: skip
            history.append(rec)
            console.print(f"[{name}] {rec['pairs']:,} pairs  held-out MSE {fit['held_out_mse']:.4f} (zero action "
                          f"{fit['held_out_mse_zero_action']:.4f})  validation: success {rec['success_rate']:.2f} vs "
                          f"{rec['baseline_success_rate']:.2f}, collisions {rec['collision_rate']:.2f} vs "
                          f"{rec['baseline_collision_rate']:.2f}")  # fmt: skip
            meta = {"config": asdict(cfg), "validation": rec, "trained_by": "nsf distill", **kind}
            if rec["primary_cost"] < best:
                best = rec["primary_cost"]
                save_policy(model, venv, out / "best_model.zip", env_kwargs, meta)
    save_policy(model, venv, out / "final_model.zip", env_kwargs,
                {"config": asdict(cfg), "trained_by": "nsf distill", **kind})  # fmt: skip
    summary = {"config": asdict(cfg), "wall_s": time.time() - t0, "env_kwargs": env_kwargs, "history": history,
               "best_model": str(out / "best_model.zip"), "final_model": str(out / "final_model.zip")}  # fmt: skip
    write_atomic(out / "summary.json", lambda t: t.write_text(json.dumps(summary, indent=1, default=str)))
    if progress:
        t = Table(title=f"distillation on {cfg.scenario} - validation seeds {VALIDATION_SEED_START}:{cfg.eval_episodes}")
        for c in ("round", "pairs", "wall (s)", "held-out MSE", "success", "baseline success", "collisions",
                  "baseline collisions"):  # fmt: skip
            t.add_column(c, justify="right")
        for r in history:
            t.add_row(r["round"], f"{r['pairs']:,}", f"{r['wall_s']:.0f}", f"{r['held_out_mse']:.4f}",
                      f"{r['success_rate']:.2f}", f"{r['baseline_success_rate']:.2f}", f"{r['collision_rate']:.2f}",
                      f"{r['baseline_collision_rate']:.2f}")  # fmt: skip
        console.print(t)
        console.print(f"best model: {out / 'best_model.zip'}   final model: {out / 'final_model.zip'}")
    return summary


def add_arguments(parser) -> None:
    """The flags of ``nsf distill``: one per :class:`DistillConfig` field."""
    from .training import add_config_flags

    add_config_flags(parser, DistillConfig)


def config_from_args(args) -> DistillConfig:
    given = {f.name: getattr(args, f.name) for f in fields(DistillConfig) if getattr(args, f.name) is not None}
    if "net_arch" in given:
        given["net_arch"] = tuple(given["net_arch"])
    return DistillConfig(**given)
