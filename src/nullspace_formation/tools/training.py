"""Residual PPO training (stable-baselines3) on the SB3 adapter: ``train.py`` and ``nsf train``.

PPO runs on :func:`nullspace_formation.frontends.sb3.make_vec_env` (all environments in one batched core) under
``VecNormalize`` and ``VecMonitor``. The policy starts as the analytical baseline: in residual mode a zero
action is the paper's controller, SB3's orthogonal init already gives the action head a gain of 0.01, this
module also zeroes its bias and scales its weights by ``head_scale``, and the log-std starts at
``log_std_init`` (default -2.0, std 0.14). Callbacks: :class:`AtomicCheckpoints` (with the VecNormalize
statistics) and :class:`BaselineEvalCallback`, which scores the current policy against the baseline on the
validation seeds (paired, with a bootstrap CI of the primary cost), logs it to tensorboard and keeps the
best model. Every file is written atomically (a temporary file, then a rename). Resuming takes the env
settings from the checkpoint's sidecar json and refuses flags that contradict them; a run's history is
append-only (every checkpoint has its own sidecar, with the settings history of its lineage, and
``checkpoints/env.json`` only grows). Ctrl-C saves a final checkpoint and the summary.
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import signal
import sys
import tempfile
import time
from collections.abc import Collection, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields, make_dataclass, replace
from pathlib import Path
from typing import Any

from ..rl.reward import DEFAULT_WEIGHTS
from .policy import (
    AGENT_PAD_KEY,
    ALGORITHM_KEY,
    POLICY_KIND_KEY,
    SHARED_AGENTS,
    SHARED_ROBOTS_KEY,
    PolicySpec,
    acting_kwargs,
    check_layout,
    make_policy,
    model_sizes,
    read_meta,
    sidecar_meta,
    write_atomic,
)
from .scoring import (
    SCORING_SEED_START,
    VALIDATION_SEED_START,
    SuiteEntry,
    run_episodes,
    summarize,
)

TRAINING_SEED_LIMIT = VALIDATION_SEED_START
#: The recipe's reward weights, one per term of ``rl/reward.py``'s ``REWARD``: the task's defaults, but a
#: collision costs twice as much and the proximity term is on.
TRAIN_WEIGHTS = {**DEFAULT_WEIGHTS, "w_collision": 20.0, "w_proximity": 5.0}
#: The TrainConfig fields that are env settings: on resume they come from the checkpoint's sidecar.
ENV_FIELDS = ("scenario", "n_robots", "action_mode", "residual_scale", *TRAIN_WEIGHTS, "residual_gate", "n_candidates", "decision_gate", "decision_lookahead",
              "observation_frame",
              "inter_robot_avoidance", "obstacle_track", "terminate_on_collision")  # fmt: skip
#: The TrainConfig fields that exist only in ``action_mode="choice"`` (its env kwargs and its teacher start).
CHOICE_FIELDS = ("n_candidates", "decision_gate", "decision_lookahead", "init_from", "semi_mdp", "teacher_episodes",
                 "dagger_rounds", "dagger_episodes", "teacher_search", "bc_epochs", "bc_learning_rate",
                 "regret_weight", "teacher_temperature", "eval_search")  # fmt: skip
#: The TrainConfig fields that ride in the env kwarg ``controller`` (``[controller]`` fields), with the values
#: that leave them out of it: the scenario keeps its own (off, and the finite difference, in every shipped file).
CONTROLLER_FIELDS = {"inter_robot_avoidance": False, "obstacle_track": 2}
#: PPO settings that a resumed run takes from its flags when they are given (else from the checkpoint).
PPO_FIELDS = ("learning_rate", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "clip_range", "ent_coef")
#: The exit code of a run ended by Ctrl-C (128 + SIGINT, the shell's convention).
EXIT_INTERRUPTED = 130
#: The sidecar key of the settings a model was trained with, step by step: ``[{"from_step": S, "env_kwargs":
#: {...}}, {"from_step": S2, "resumed_from": PATH, "env_kwargs": {...}, "changed": {NAME: [WAS, NOW]}}, ...]``.
SETTINGS_HISTORY = "settings_history"


#: The TrainConfig fields of the reward weights (``--w-collision``, ...), made from :data:`TRAIN_WEIGHTS`.
RewardWeights = make_dataclass("RewardWeights", [(w, "float", field(default=v)) for w, v in TRAIN_WEIGHTS.items()])


@dataclass
class TrainConfig(RewardWeights):
    """Every knob of a training run (TOML keys of ``--config`` and flags of the same names). The defaults are
    the recipe of the shipped choice policy (``baselines/choice_ppo_realistic``, docs/training.md): a student
    of the observed planner (behaviour cloning and three DAgger rounds), then MaskablePPO on the semi-MDP of
    its decisions near obstacles, over ``baseline_plus``."""

    scenario: str = "realistic"
    n_robots: int | None = None
    timesteps: int = 4_000_000
    seed: int = 0
    n_envs: int = 512
    action_mode: str = "choice"
    residual_scale: float = 1.0
    #: the task's ``residual_gate`` (m); 0 is off (no gate)
    residual_gate: float = 0.0
    #: ``action_mode="choice"``: C candidate residuals to pick from (rl/choice.py)
    n_candidates: int = 32
    #: choice: a pick is asked for only where a source comes within this distance (m) of a robot in the next
    #: ``decision_lookahead`` s; 0 is off (every step a decision)
    decision_gate: float = 1.0
    decision_lookahead: float = 2.0
    #: the observation's vectors in the "world" frame or the "reference" velocity's (rl/frames.py)
    observation_frame: str = "world"
    #: choice: PPO on the semi-MDP of the decisions (tools/semi_mdp.py); false: plain GAE over every step
    semi_mdp: bool = True
    #: choice: "planner" starts PPO from a student of the observed planner (behaviour cloning, then DAgger;
    #: tools/teacher.py); "none" starts from scratch
    init_from: str = "planner"
    teacher_episodes: int = 1024
    dagger_rounds: int = 3
    dagger_episodes: int = 512
    #: 0: the teacher costs every candidate; M: in the DAgger rounds it costs the student's M best-ranked picks
    #: (expert iteration: the policy's own search relabels what it visits)
    teacher_search: int = 0
    bc_epochs: int = 20
    bc_learning_rate: float = 1e-3
    regret_weight: float = 1.0
    teacher_temperature: float = 0.05
    #: choice: the validations also score the policy searching its M best-ranked picks (0: not)
    eval_search: int = 4
    #: residual over ``baseline_plus``: the paper's controller with inter-robot avoidance (docs/design.md item 9)
    inter_robot_avoidance: bool = True
    #: the controller's and the observation's obstacles from the least-squares line through this many sensed
    #: positions (``[controller] obstacle_track``); 2 is the scenario's finite difference
    obstacle_track: int = 2
    #: one residual policy shared by every robot, each acting on its own view (the agent slots of
    #: ``frontends/sb3_agents.py``); ``timesteps``, ``n_steps``, ``batch_size`` and the evaluation and checkpoint
    #: periods then count agent-slot steps (N per env step)
    shared_policy: bool = False
    #: with ``shared_policy``: train on formations of these N at once (``n_envs`` environments of each), every
    #: agent observing the layout padded to the largest (``pad_agent_obs``); the policy then acts for any N up to
    #: it. Empty: the scenario's N (or ``n_robots``)
    shared_robots: tuple[int, ...] = ()
    terminate_on_collision: bool = False
    out: str = "runs/train"
    # PPO
    learning_rate: float = 1e-4
    n_steps: int = 64
    batch_size: int = 4096
    n_epochs: int = 4
    gamma: float = 0.98
    gae_lambda: float = 0.95
    clip_range: float = 0.1
    ent_coef: float = 0.0
    net_arch: tuple[int, ...] = (256, 256)
    log_std_init: float = -2.0
    head_scale: float = 0.1
    # evaluation and checkpoints
    eval_every: int = 2_000_000
    eval_episodes: int = 256
    checkpoint_every: int = 2_000_000
    resume: str | None = None
    allow_env_change: bool = False

    @property
    def agent_pad(self) -> int | None:
        """The N a shared policy's observations are padded to: the largest of ``shared_robots`` (None without)."""
        return max(self.shared_robots) if self.shared_robots else None

    def env_kwargs(self) -> dict[str, Any]:
        kw: dict[str, Any] = {"scenario": self.scenario, "action_mode": self.action_mode,
                              "residual_scale": self.residual_scale,
                              **{w: getattr(self, w) for w in TRAIN_WEIGHTS},
                              "terminate_on_collision": self.terminate_on_collision}  # fmt: skip
        if self.residual_gate:
            kw["residual_gate"] = self.residual_gate
        if self.observation_frame != "world":
            kw["observation_frame"] = self.observation_frame
        if self.action_mode == "choice":
            kw["n_candidates"] = self.n_candidates
            kw["decision_lookahead"] = self.decision_lookahead
            if self.decision_gate:
                kw["decision_gate"] = self.decision_gate
        kw.update(controller_kwarg(self))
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
        for name in ("net_arch", "shared_robots"):
            if name in data:
                data[name] = tuple(int(v) for v in data[name])
        return TrainConfig(**data)

    @property
    def teaches(self) -> bool:
        """Whether the run starts with the teacher phase (a choice policy with ``--init-from planner``)."""
        return self.action_mode == "choice" and self.init_from == "planner"

    def validate(self, given: Collection[str] | None = None, resuming: bool = False) -> None:
        """Check every field before any work starts; errors name the field (as its flag). ``given``: the fields
        set explicitly; a choice-mode field given for another action mode is an error. ``resuming``: the
        action mode and what depends on it are the checkpoint's, checked once they are known."""
        from ..rl.validation import check_task_kwargs

        def flag(name: str) -> str:
            return "--" + name.replace("_", "-")

        for f in fields(self):
            v = getattr(self, f.name)
            want = {"int": int, "float": (int, float), "bool": bool, "str": str}.get(f.type)
            if f.type.endswith("| None") and v is None:
                continue
            want = want or {"int | None": int, "str | None": str}.get(f.type)
            if want is not None and (not isinstance(v, want) or (want is not bool and isinstance(v, bool))):
                raise ValueError(f"{flag(f.name)}: expected {f.type}, got {v!r}")
            if f.type == "float" and not math.isfinite(v):
                raise ValueError(f"{flag(f.name)}: expected a finite number, got {v!r}")
        if not 0 <= self.seed < TRAINING_SEED_LIMIT:
            raise ValueError(f"seed must be in [0, {TRAINING_SEED_LIMIT}) (validation and scoring seeds start there)")
        if self.seed + self.n_envs * max(1, len(self.shared_robots)) > TRAINING_SEED_LIMIT:
            raise ValueError("seed + n_envs (times the number of --shared-robots) must stay below the validation seeds")
        if self.shared_robots:
            from ..rl.validation import check_robot_counts

            # (a resumed run takes its policy kind from the checkpoint, then is validated again)
            if not self.shared_policy and not self.resume:
                raise ValueError("--shared-robots trains a shared per-robot policy: add --shared-policy true")
            if self.n_robots is not None:
                raise ValueError("give either --n-robots or --shared-robots, not both")
            check_robot_counts("--shared-robots", self.shared_robots)
        for name in ("timesteps", "n_envs", "n_steps", "batch_size", "n_epochs", "eval_episodes", "eval_every",
                     "checkpoint_every"):  # fmt: skip
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(name)} must be >= 1, got {getattr(self, name)}")
        if VALIDATION_SEED_START + self.eval_episodes > SCORING_SEED_START:
            raise ValueError(f"eval_episodes must be <= {SCORING_SEED_START - VALIDATION_SEED_START} "
                             "(validation seeds must stay below the scoring seeds)")  # fmt: skip
        arch = self.net_arch
        if (not isinstance(arch, tuple) or not arch
                or any(isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in arch)):  # fmt: skip
            raise ValueError(f"--net-arch: expected one or more layer sizes >= 1, got {arch!r}")
        check_task_kwargs({"action_mode": self.action_mode})  # named first: the checks below depend on it
        if self.init_from not in ("none", "planner"):
            raise ValueError(f"--init-from must be planner (the observed planner) or none, got {self.init_from!r}")
        if self.shared_policy and not resuming and (self.action_mode != "residual" or self.observation_frame != "world"):
            raise ValueError("--shared-policy true trains a residual per robot on its own view: add --action-mode "
                             "residual --init-from none (and keep --observation-frame world)")  # fmt: skip
        if not resuming and self.action_mode != "choice":
            named = [flag(n) for n in CHOICE_FIELDS if n in (given or ()) and n != "init_from"]
            if named:
                raise ValueError(f"{', '.join(named)}: settings of --action-mode choice (this run's is {self.action_mode})")
            if self.init_from != "none":
                raise ValueError(f"--init-from {self.init_from} starts a choice policy (--action-mode choice); a "
                                 f"{self.action_mode} policy starts without one: add --init-from none")  # fmt: skip
        if self.teaches and not resuming and not self.decision_gate:
            raise ValueError("--init-from planner labels the decisions: give --decision-gate D (m)")
        for name in ("teacher_episodes", "dagger_episodes", "bc_epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(name)} must be >= 1, got {getattr(self, name)}")
        for name in ("dagger_rounds", "teacher_search", "eval_search"):
            if getattr(self, name) < 0:
                raise ValueError(f"{flag(name)} must be >= 0, got {getattr(self, name)}")
        for name in ("teacher_search", "eval_search"):
            if getattr(self, name) > self.n_candidates:
                raise ValueError(f"{flag(name)} must be at most --n-candidates ({self.n_candidates})")
        if self.teaches and not resuming:
            from .teacher import last_teacher_seed

            if last_teacher_seed(self) > TRAINING_SEED_LIMIT:
                raise ValueError("the teacher's episodes (seed + 200000 + their number) must stay below the "
                                 "validation seeds: a smaller --seed or fewer episodes")  # fmt: skip
        ranges = {"learning_rate": (0.0, False, math.inf), "gamma": (0.0, False, 1.0), "residual_gate": (0.0, True, math.inf),
                  "decision_gate": (0.0, True, math.inf), "bc_learning_rate": (0.0, False, math.inf),
                  "regret_weight": (0.0, True, math.inf), "teacher_temperature": (0.0, False, math.inf),
                  "gae_lambda": (0.0, True, 1.0), "clip_range": (0.0, False, math.inf),
                  "ent_coef": (0.0, True, math.inf), "head_scale": (0.0, True, math.inf)}  # fmt: skip
        for name, (lo, closed, hi) in ranges.items():
            v = getattr(self, name)
            if not ((v >= lo if closed else v > lo) and v <= hi):
                raise ValueError(f"{flag(name)} must be in {'[' if closed else '('}{lo:g}, {hi:g}], got {v!r}")
        if resuming:  # the env settings are the checkpoint's: checked with them, after resume_config
            return
        check_task_kwargs(self.env_kwargs())
        from ..scenarios.family import load_any

        load_any(self.scenario)  # a ScenarioError naming the file, before anything is built
        check_controller_fields(self)


def check_out_dir(out: str | Path) -> None:
    """``--out``: a directory that exists or can be made, and that this process can write into."""
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise ValueError(f"--out {p}: exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"--out {p}: not writable ({exc.strerror or exc})") from exc


def given_fields(args) -> set[str]:
    """The TrainConfig fields set explicitly, by a flag or by a key of ``--config``."""
    given = {f.name for f in fields(TrainConfig) if getattr(args, f.name, None) is not None}
    if getattr(args, "config", None):
        from ..scenarios.scenario import tomllib

        given |= set(tomllib.loads(Path(args.config).read_text()))
    return given


def resume_config(cfg: TrainConfig, given: Collection[str] | None = None) -> tuple[TrainConfig, dict[str, Any]]:
    """The run ``cfg`` resumes: its env settings are the checkpoint's (its sidecar json), and an explicitly
    ``given`` field that contradicts them is an error naming every such flag. ``given`` defaults to the fields
    that differ from their defaults; with ``allow_env_change`` the given values win instead. Returns the
    config and the env kwargs to train on (the checkpoint's, with the allowed changes)."""
    from .policy import sidecars

    model_path = Path(cfg.resume)
    if not model_path.is_file():
        raise FileNotFoundError(f"{model_path}: no such checkpoint")
    meta_path, _ = sidecars(model_path)
    meta = read_meta(meta_path, model_path)
    saved = dict(meta["env_kwargs"])
    if given is None:
        given = {f.name for f in fields(TrainConfig) if getattr(cfg, f.name) != f.default}
    defaults = {f.name: f.default for f in fields(TrainConfig)}
    wrong, updates = [], {}
    for name in ENV_FIELDS:
        theirs = _saved_setting(saved, name, defaults)
        mine = getattr(cfg, name)
        if name in given and mine != theirs:
            wrong.append(f"--{name.replace('_', '-')} {mine!r} (the checkpoint has {theirs!r})")
            if cfg.allow_env_change:
                _save_setting(saved, name, mine)
                continue
        updates[name] = theirs
    shared = meta.get(POLICY_KIND_KEY) == SHARED_AGENTS  # the policy's kind is the checkpoint's, always
    if "shared_policy" in given and cfg.shared_policy != shared:
        raise ValueError(f"{model_path}: --shared-policy {cfg.shared_policy!r} contradicts the checkpoint "
                         f"({'a shared per-robot policy' if shared else 'one policy for the formation'}; {meta_path})")  # fmt: skip
    updates["shared_policy"] = shared
    robots = tuple(meta.get(SHARED_ROBOTS_KEY, ()))  # the checkpoint's formations, as its kind
    if "shared_robots" in given and tuple(cfg.shared_robots) != robots:
        raise ValueError(f"{model_path}: --shared-robots {list(cfg.shared_robots)} contradicts the checkpoint's "
                         f"{list(robots)} ({meta_path})")  # fmt: skip
    updates["shared_robots"] = robots
    if "init_from" in given and cfg.init_from != "none":
        raise ValueError(f"--init-from {cfg.init_from} starts a new run; a resumed run continues the checkpoint's PPO")
    updates["init_from"] = "none"  # the teacher phase is a new run's start
    if wrong and not cfg.allow_env_change:
        raise ValueError(f"{model_path}: resuming keeps the checkpoint's env settings ({meta_path}); these flags "
                         f"contradict them: {', '.join(wrong)}. Drop them, or add --allow-env-change true to "
                         "continue on the changed env (e.g. fine-tuning with other reward weights)")  # fmt: skip
    return replace(cfg, **updates), saved


def policy_kind(cfg: TrainConfig) -> dict[str, Any]:
    """The sidecar keys that mark a shared per-robot policy (``load_sb3_policy`` then acts robot by robot) and,
    trained on several N, the N its observations are padded to."""
    if not cfg.shared_policy:
        return {}
    if not cfg.shared_robots:
        return {POLICY_KIND_KEY: SHARED_AGENTS}
    return {POLICY_KIND_KEY: SHARED_AGENTS, AGENT_PAD_KEY: cfg.agent_pad, SHARED_ROBOTS_KEY: list(cfg.shared_robots)}


def controller_kwarg(cfg: Any) -> dict[str, Any]:
    """``{"controller": {...}}``: the :data:`CONTROLLER_FIELDS` of ``cfg`` (a TrainConfig or DistillConfig) that
    differ from the scenario's own, or ``{}``."""
    table = {k: getattr(cfg, k) for k, off in CONTROLLER_FIELDS.items() if getattr(cfg, k) != off}
    return {"controller": table} if table else {}


def check_controller_fields(cfg: Any) -> None:
    """``cfg.obstacle_track`` (a TrainConfig or DistillConfig; ``inter_robot_avoidance`` is a checked bool) in
    the ``[controller]`` table's range, and not where it would change nothing: on a scenario whose obstacle
    positions are sensed without noise. Errors name the flag."""
    from ..scenarios.family import load_any
    from ..scenarios.scenario import RANGES

    lo, hi = RANGES["controller.obstacle_track"]
    v = cfg.obstacle_track
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ValueError(f"--obstacle-track must be an integer in [{lo}, {hi}], got {v!r}")
    if v > 2 and load_any(cfg.scenario).sensing.obstacle_position_std == 0:
        raise ValueError(f"--obstacle-track {v} changes nothing on {cfg.scenario!r}: its obstacle positions are "
                         "sensed without noise (sensing.obstacle_position_std = 0), so the controller uses their "
                         "true velocities")  # fmt: skip


def _saved_setting(saved: dict[str, Any], name: str, defaults: dict[str, Any]) -> Any:
    """The TrainConfig field ``name`` as the env kwargs ``saved`` hold it (:data:`CONTROLLER_FIELDS` ride in
    ``controller``); a field absent from an older sidecar has its default."""
    if name in CONTROLLER_FIELDS:
        return type(defaults[name])(saved.get("controller", {}).get(name, CONTROLLER_FIELDS[name]))
    if name in ("residual_gate", "decision_gate"):
        return saved.get(name) or 0.0
    return saved.get(name, None if name == "n_robots" else defaults[name])


def _save_setting(saved: dict[str, Any], name: str, value: Any) -> None:
    if name in ("residual_gate", "decision_gate"):
        saved.pop(name, None)
        if value:
            saved[name] = value
    elif name not in CONTROLLER_FIELDS:
        saved[name] = value
    elif value != CONTROLLER_FIELDS[name]:
        saved["controller"] = {**saved.get("controller", {}), name: value}
    elif name in saved.get("controller", {}):
        saved["controller"] = {k: v for k, v in saved["controller"].items() if k != name}
        if not saved["controller"]:
            del saved["controller"]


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

    def __new__(cls, cfg: TrainConfig, out: Path, env_kwargs: dict[str, Any], console=None,
                extra_meta: dict[str, Any] | None = None, command: str | None = None):  # fmt: skip
        from stable_baselines3.common.callbacks import BaseCallback

        from ..frontends.sb3_agents import slot_observations
        from .policy import save_policy

        entries = [SuiteEntry(cfg.scenario, None, n) for n in (cfg.shared_robots or (cfg.n_robots,))]
        seeds = list(range(VALIDATION_SEED_START, VALIDATION_SEED_START + cfg.eval_episodes))
        policy_kwargs = acting_kwargs(env_kwargs)

        class _Callback(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.best = math.inf
                self.history: list[dict[str, Any]] = []
                self.t0 = time.time()
                self.first_beat_s: float | None = None
                self.eval_s = 0.0  # wall time spent in evaluate()
                self.baseline_rows = [r for e in entries for r in run_episodes(e, seeds, make_policy("baseline"))]
                self._last = 0

            def _on_training_start(self) -> None:
                self._last = self.num_timesteps  # a resumed run evaluates eval_every new steps in, not at once

            def _on_step(self) -> bool:
                if self.num_timesteps - self._last >= cfg.eval_every:
                    self._last = self.num_timesteps
                    self.evaluate()
                return True

            def evaluate(self) -> dict[str, Any]:
                t_eval = time.perf_counter()
                venv = self.training_env

                def act(obs, task):
                    if cfg.action_mode == "choice":
                        a, _ = self.model.predict(venv.normalize_obs(obs), deterministic=True,
                                                  action_masks=task.action_masks())  # fmt: skip
                        return a
                    if not cfg.shared_policy:
                        a, _ = self.model.predict(venv.normalize_obs(obs), deterministic=True)
                        return a
                    x = slot_observations(task, cfg.agent_pad)  # (B * N, D)
                    a, _ = self.model.predict(venv.normalize_obs(x), deterministic=True)
                    return a.reshape(task.num_envs, 2 * task.n)

                rows = [r for e in entries for r in run_episodes(e, seeds, PolicySpec("ppo", act, policy_kwargs))]
                s = summarize(rows, self.baseline_rows)
                pc = s["primary_cost"]
                rec = {"timesteps": int(self.num_timesteps), "wall_s": time.time() - self.t0,
                       "primary_cost": pc["policy"], "baseline_primary_cost": pc["baseline"],
                       "diff": pc["diff"], "ci95": pc["ci95"], "verdict": pc["verdict"],
                       "collision_rate": s["collided"]["policy"], "baseline_collision_rate": s["collided"]["baseline"],
                       "success_rate": s["success"]["policy"], "baseline_success_rate": s["success"]["baseline"]}  # fmt: skip
                if cfg.action_mode == "choice" and cfg.eval_search:
                    rec.update(search_validation(self.model, venv, entries, seeds, policy_kwargs, cfg.eval_search))
                self.history.append(rec)
                try:  # the teacher start validates before learn() has configured SB3's logger
                    logger = self.logger
                except AttributeError:
                    logger = None
                if logger is not None:
                    for k in ("primary_cost", "diff", "collision_rate", "success_rate"):
                        logger.record(f"eval/{k}", rec[k])
                    logger.record("eval/baseline_primary_cost", rec["baseline_primary_cost"])
                if pc["verdict"] == "better" and self.first_beat_s is None:
                    self.first_beat_s = rec["wall_s"]
                    rec["first_beat"] = True
                if pc["policy"] < self.best:
                    self.best = pc["policy"]
                    save_policy(self.model, venv, out / "best_model.zip", env_kwargs,
                                {"timesteps": rec["timesteps"], "validation": rec, "config": asdict(cfg),
                                 "command": command, **policy_kind(cfg), **(extra_meta or {})})  # fmt: skip
                _write_json(out / "eval_log.json", {"history": self.history, "first_beat_wall_s": self.first_beat_s})
                if console is not None:
                    console.print(f"[eval] {rec['timesteps']:>8d} steps  success {rec['success_rate']:.2f} vs "
                                  f"{rec['baseline_success_rate']:.2f}  collisions {rec['collision_rate']:.2f} vs "
                                  f"{rec['baseline_collision_rate']:.2f}{search_note(rec)}  primary cost {pc['policy']:.4f} vs "
                                  f"baseline {pc['baseline']:.4f}  diff {pc['diff']:+.4f} "
                                  f"CI [{pc['ci95'][0]:+.4f}, {pc['ci95'][1]:+.4f}]  {pc['verdict']}")  # fmt: skip
                self.eval_s += time.perf_counter() - t_eval
                return rec

        return _Callback()


def search_validation(model, venv, entries, seeds, policy_kwargs, m: int) -> dict[str, Any]:
    """The choice policy searching its ``m`` best-ranked picks with the observed planner's model
    (:mod:`.choice_search`) on the validation episodes: its success and collision rates, for the curve of the
    policy alone beside the policy that searches."""
    import torch as th

    from .choice_search import ChoiceSearch, SearchSettings, TaskChoiceRanker

    def logits(obs):
        with th.no_grad():
            t = th.as_tensor(venv.normalize_obs(obs), dtype=th.float32)
            p = model.policy
            return p.action_net(p.mlp_extractor.forward_actor(p.extract_features(t))).double().numpy()

    search = ChoiceSearch(TaskChoiceRanker(logits, int(venv.observation_space.shape[0]), "the policy"), SearchSettings(m))
    rows = [r for e in entries for r in run_episodes(e, seeds, PolicySpec("search", search, policy_kwargs))]
    s = summarize(rows, rows)
    return {"search_m": m, "search_success_rate": s["success"]["policy"], "search_collision_rate": s["collided"]["policy"]}


def search_note(rec: dict[str, Any]) -> str:
    if "search_m" not in rec:
        return ""
    return (f"  (searching {rec['search_m']}: success {rec['search_success_rate']:.2f}, collisions "
            f"{rec['search_collision_rate']:.2f})")  # fmt: skip


class RolloutTimer:
    """Factory of an SB3 callback that adds up the wall time PPO spends in its rollouts (``rollout_s``: policy
    inference, env steps, the buffer, and the callbacks that run on a step, i.e. evaluations and
    checkpoints); the rest of ``learn`` is the gradient updates."""

    def __new__(cls):
        from stable_baselines3.common.callbacks import BaseCallback

        class _Callback(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.rollout_s = 0.0
                self._t = 0.0

            def _on_rollout_start(self) -> None:
                self._t = time.perf_counter()

            def _on_step(self) -> bool:
                return True

            def _on_rollout_end(self) -> None:
                self.rollout_s += time.perf_counter() - self._t

        return _Callback()


class AtomicCheckpoints:
    """Factory of an SB3 callback that saves ``PREFIX_N_steps.zip`` and ``PREFIX_vecnormalize_N_steps.pkl``
    every ``every`` new steps (the names of SB3's ``CheckpointCallback``) and, given ``meta``, the checkpoint's
    own sidecar ``PREFIX_N_steps.json`` (``meta`` and ``timesteps``): what this checkpoint was trained with,
    which a later resume into the same folder cannot relabel. Each file is written atomically, the sidecars
    first: a checkpoint's ``.zip`` on disk always has them. The first checkpoint comes ``every`` steps after
    the step the run starts at (a resumed run's too), and none is written before a new step."""

    def __new__(cls, folder: Path, every: int, prefix: str = "ppo", meta: dict[str, Any] | None = None):
        from stable_baselines3.common.callbacks import BaseCallback

        class _Callback(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self._start: int | None = None  # the step learning started at
                self._last = 0
                self.save_s = 0.0  # wall time spent saving

            def _on_training_start(self) -> None:
                self._start = self._last = self.num_timesteps

            def _on_step(self) -> bool:
                if self.num_timesteps - self._last >= every:
                    self._last = self.num_timesteps
                    self.save()
                return True

            def save(self, model=None) -> Path | None:
                """The checkpoint of the steps so far; None (and nothing written) before the first new step:
                the model is then the one the run started from, which has its own files."""
                t_save = time.perf_counter()
                model = self.model if model is None else model
                steps = model.num_timesteps
                if self._start is None or steps <= self._start:
                    return None
                path = folder / f"{prefix}_{steps}_steps.zip"
                if meta is not None:
                    _write_json(path.with_suffix(".json"), {**meta, "timesteps": int(steps)})
                venv = model.get_vec_normalize_env()
                if venv is not None:
                    write_atomic(folder / f"{prefix}_vecnormalize_{steps}_steps.pkl", lambda t: venv.save(str(t)))
                write_atomic(path, lambda t: model.save(t))
                self.save_s += time.perf_counter() - t_save
                return path

        return _Callback()


def settings_history(env_kwargs: dict[str, Any], parent: dict[str, Any] | None = None,
                     parent_path: Path | None = None, start: int = 0) -> list[dict[str, Any]]:  # fmt: skip
    """The :data:`SETTINGS_HISTORY` of a run on ``env_kwargs``: from step 0 for a new run; for a run resumed
    at step ``start`` from the model at ``parent_path`` (its sidecar ``parent``), that model's history (none
    in sidecars written before it was kept) and an entry for the resume, with the settings it changed."""
    now = _plain(env_kwargs)
    if parent is None:
        return [{"from_step": 0, "env_kwargs": now}]
    was = _plain(parent["env_kwargs"])
    changed = {k: [was.get(k), now.get(k)] for k in sorted(set(was) | set(now)) if was.get(k) != now.get(k)}
    return [*parent.get(SETTINGS_HISTORY, []),
            {"from_step": int(start), "resumed_from": str(parent_path), "env_kwargs": now, "changed": changed}]  # fmt: skip


def _plain(data: Any) -> Any:
    """``data`` as its json round trip (tuples as lists...): history entries compare equal to the stored ones."""
    return json.loads(json.dumps(data, default=str))


def record_run_meta(folder: Path, meta: dict[str, Any], resumed: bool) -> None:
    """Write the run's ``env.json`` (:data:`~.policy.RUN_META`) in the checkpoint folder. A resumed run appends
    its entries to the :data:`SETTINGS_HISTORY` of the one there and changes nothing else of it: that file is
    the sidecar of the checkpoints written before each had its own, which must keep reading what they were
    trained with."""
    from .policy import RUN_META

    path = folder / RUN_META
    if not (resumed and path.is_file()):
        _write_json(path, meta)
        return
    old = read_meta(path, path)
    known = old.get(SETTINGS_HISTORY, [])
    _write_json(path, {**old, SETTINGS_HISTORY: known + [e for e in meta[SETTINGS_HISTORY] if e not in known]})


def check_no_later_checkpoints(folder: Path, start: int, resume: Path, prefix: str = "ppo") -> None:
    """A run resumed at step ``start`` into ``folder`` would overwrite its checkpoints of later steps (those of
    another lineage): an error naming them, before anything is written."""
    later = sorted((int(m[1]), p.name) for p in folder.glob(f"{prefix}_*_steps.zip")
                   if (m := re.fullmatch(rf"{re.escape(prefix)}_(\d+)_steps", p.stem)) and int(m[1]) > start)  # fmt: skip
    if later:
        names = ", ".join(name for _, name in later[:3]) + (", ..." if len(later) > 3 else "")
        raise ValueError(f"{resume}: resuming at step {start} into {folder.parent} would overwrite its checkpoints "
                         f"of later steps ({names}); resume into another --out")  # fmt: skip


@contextmanager
def _no_interrupts() -> Iterator[None]:
    """Defer Ctrl-C while the final files are written (a second Ctrl-C then cannot cut the save short)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _write_json(path: Path, data: Any) -> None:
    write_atomic(path, lambda t: t.write_text(json.dumps(data, indent=1, default=str)))


def run_command(cfg: TrainConfig, args, prog: str) -> int:
    """:func:`train` as the command ``prog`` (``train.py``, ``nsf train``) runs it: an error is one line on
    stderr and exit code 2; Ctrl-C (after the checkpoint and summary are saved) exit code 130."""
    try:
        command = " ".join([prog, *(shlex.quote(a) for a in sys.argv[1:])])
        summary = train(cfg, progress=not args.no_progress, given=given_fields(args), command=command)
    except (ValueError, TypeError, FileNotFoundError) as exc:  # a ScenarioError is a ValueError
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # before learning started: nothing to save
        print(f"{prog}: interrupted before training started", file=sys.stderr)
        return EXIT_INTERRUPTED
    if summary["interrupted"]:
        print(f"{prog}: interrupted at {summary['timesteps']} steps; saved {summary['last_checkpoint']}",
              file=sys.stderr)  # fmt: skip
        return EXIT_INTERRUPTED
    return 0


def new_model(cfg: TrainConfig, venv, out: Path):
    """PPO on the residual (its head starting at the paper's controller: :func:`init_residual_head`), or
    sb3-contrib's ``MaskablePPO`` on the picks of ``action_mode="choice"``, on the semi-MDP of the decisions with
    ``cfg.semi_mdp`` (:mod:`.semi_mdp`)."""
    common = dict(learning_rate=cfg.learning_rate, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
                  n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
                  ent_coef=cfg.ent_coef, seed=cfg.seed, device="cpu", verbose=0, tensorboard_log=str(out / "tb"))  # fmt: skip
    if cfg.action_mode == "choice":
        from sb3_contrib import MaskablePPO

        from .semi_mdp import DecisionRolloutBuffer

        semi = {"rollout_buffer_class": DecisionRolloutBuffer, "normalize_advantage": False} if cfg.semi_mdp else {}
        return MaskablePPO("MlpPolicy", venv, policy_kwargs={"net_arch": list(cfg.net_arch)}, **semi, **common)
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", venv, policy_kwargs={"net_arch": list(cfg.net_arch), "log_std_init": cfg.log_std_init},
                **common)  # fmt: skip
    init_residual_head(model, cfg.head_scale)
    return model


def train(cfg: TrainConfig, progress: bool = True, given: Collection[str] | None = None,
          command: str | None = None) -> dict[str, Any]:  # fmt: skip
    """Train a PPO policy (residual, or a choice policy with its teacher start); returns a summary (also
    written to ``OUT/summary.json``). ``command``: the command line that runs it, kept in every sidecar.

    ``given``: the fields set explicitly (see :func:`resume_config`; by default those that differ from
    their defaults). Ctrl-C ends the run early: the model so far is saved as a checkpoint and as
    ``final_model.zip``, and the summary has ``"interrupted": true``."""
    from rich.console import Console
    from rich.table import Table
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from ..frontends.sb3 import make_vec_env
    from .policy import load_model, load_vecnormalize, save_policy, sidecars

    cfg.validate(given, resuming=bool(cfg.resume))
    saved_env: dict[str, Any] = {}
    if cfg.resume:
        cfg, saved_env = resume_config(cfg, given)
        cfg.validate()  # the checkpoint's settings with the flags given, e.g. its formations with --n-robots
        given = set(given) if given is not None else {f.name for f in fields(TrainConfig)
                                                      if getattr(cfg, f.name) != f.default}  # fmt: skip
    check_out_dir(cfg.out)
    console = Console()
    out = Path(cfg.out)
    env_kwargs = {**saved_env, **cfg.env_kwargs()}
    if cfg.shared_policy:
        from ..frontends.sb3_agents import make_agent_vec_env

        mixed = {"n_robots": cfg.shared_robots} if cfg.shared_robots else {}
        base = VecMonitor(make_agent_vec_env(cfg.n_envs, seed=cfg.seed, **mixed, **env_kwargs))
    else:
        base = VecMonitor(make_vec_env(cfg.n_envs, seed=cfg.seed, **env_kwargs))
    parent: dict[str, Any] | None = None  # the resumed model's sidecar
    if cfg.resume:
        model_path = Path(cfg.resume)
        meta_path, norm_path = sidecars(model_path)  # also finds CheckpointCallback's file names
        meta = parent = read_meta(meta_path, model_path)
        check_layout(meta, meta_path)
        model = load_model(model_path, meta_path, meta)
        check_no_later_checkpoints(out / "checkpoints", int(model.num_timesteps), model_path)
        want_obs, want_act = model_sizes(base)
        got_obs, got_act = model_sizes(model)
        if (got_obs, got_act) != (want_obs, want_act):
            raise ValueError(
                f"{model_path}: checkpoint observes {got_obs} values and acts on {got_act}, this run's env has "
                f"{want_obs} and {want_act} (N = {want_act // 2}); resume with the checkpoint's n_robots and "
                f"n_nearest_obstacles"
            )
        arch = model.policy_kwargs.get("net_arch")
        if "net_arch" in given and arch is not None and list(arch) != list(cfg.net_arch):
            raise ValueError(f"{model_path}: --net-arch {list(cfg.net_arch)} contradicts the checkpoint's {arch}")
        venv = load_vecnormalize(norm_path, base)
        venv.training = True
        ppo = {k: getattr(cfg, k) for k in PPO_FIELDS if k in given}  # the flags given win over the saved values
        model = load_model(model_path, meta_path, meta, env=venv, tensorboard_log=str(out / "tb"), **ppo)
        reset = False
    else:
        venv = VecNormalize(base, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=cfg.gamma)
        model = new_model(cfg, venv, out)
        reset = True

    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    history = {SETTINGS_HISTORY: settings_history(env_kwargs, parent, Path(cfg.resume) if cfg.resume else None,
                                                  int(model.num_timesteps))}  # fmt: skip
    obs_size, act_size = model_sizes(model)
    algo = {ALGORITHM_KEY: type(model).__name__} if type(model).__name__ != "PPO" else {}
    run_meta = sidecar_meta(env_kwargs, (obs_size, act_size),
                            {"vecnormalize": True, **algo, **policy_kind(cfg), "command": command, **history})
    record_run_meta(ckpt_dir, run_meta, resumed=parent is not None)
    evalcb = BaselineEvalCallback(cfg, out, env_kwargs, console=console if progress else None, extra_meta=history,
                                  command=command)  # fmt: skip
    teacher_log: list[dict[str, Any]] = []
    teacher_s = 0.0
    if cfg.teaches and not cfg.resume:
        from .teacher import run_teacher_start

        t_teacher = time.time()
        evalcb.init_callback(model)  # the validations of the teacher rounds use the callback's episodes

        def validate() -> dict[str, Any]:
            rec = evalcb.evaluate()
            return {k: rec[k] for k in rec if k != "timesteps"}

        def save(m, name: str) -> None:
            save_policy(m, venv, out / "teacher" / f"{name}.zip", env_kwargs,
                        {"config": asdict(cfg), "command": command, **history})  # fmt: skip

        teacher_log = run_teacher_start(cfg, model, venv, env_kwargs, out / "teacher", validate,
                                        console if progress else None, progress, save)  # fmt: skip
        teacher_s = time.time() - t_teacher
        evalcb.eval_s = 0.0  # the teacher rounds' validations are the teacher phase's time
    ckpt = AtomicCheckpoints(ckpt_dir, cfg.checkpoint_every, meta=run_meta)
    timer = RolloutTimer()
    # agent slots per environment: N for a shared policy (their mean over --shared-robots), else 1
    n_slots = base.num_envs / (cfg.n_envs * max(1, len(cfg.shared_robots)))
    t0 = time.time()
    interrupted = False
    try:
        model.learn(cfg.timesteps, callback=CallbackList([timer, ckpt, evalcb]), progress_bar=progress,
                    reset_num_timesteps=reset, tb_log_name="ppo")  # fmt: skip
    except KeyboardInterrupt:
        interrupted = True
    wall = time.time() - t0
    # where learn's wall time went: collecting rollouts, updating, evaluating and checkpointing (both of which
    # run inside a rollout's steps)
    side_s = evalcb.eval_s + ckpt.save_s
    timing = {"rollout_s": timer.rollout_s - side_s, "update_s": wall - timer.rollout_s, "eval_and_checkpoint_s": side_s}
    with _no_interrupts():
        if interrupted:  # no final evaluation: the user asked to stop; keep what was learnt
            final = evalcb.history[-1] if evalcb.history else None
            saved = ckpt.save(model)  # None before the first new step: the resumed checkpoint is the last one
            last_ckpt = str(saved) if saved is not None else cfg.resume
        else:
            final = evalcb.evaluate()
            last_ckpt = None
        save_policy(model, venv, out / "final_model.zip", env_kwargs, {"timesteps": int(model.num_timesteps),
                                                                      "config": asdict(cfg), "command": command,
                                                                      **policy_kind(cfg), **history})  # fmt: skip
        summary = {"config": asdict(cfg), "timesteps": int(model.num_timesteps), "wall_s": wall,
                   "env_steps_per_s": cfg.timesteps / n_slots / wall if wall > 0 and not interrupted else None,
                   "timing": {**timing, "teacher_s": teacher_s}, "teacher_rounds": teacher_log, "command": command,
                   "interrupted": interrupted, "final_validation": final,
                   "best_validation_primary_cost": evalcb.best, "first_beat_wall_s": evalcb.first_beat_s,
                   "best_model": str(out / "best_model.zip") if (out / "best_model.zip").exists() else None,
                   "final_model": str(out / "final_model.zip"), "last_checkpoint": last_ckpt}  # fmt: skip
        _write_json(out / "summary.json", summary)
    if progress:
        if interrupted:
            console.print(f"[yellow]interrupted[/] at {summary['timesteps']:,} steps: saved {last_ckpt} and "
                          f"{out / 'final_model.zip'}; resume with --resume {last_ckpt}")  # fmt: skip
        elif final is not None:
            t = Table(title=f"{cfg.action_mode} PPO on {cfg.scenario} - validation seeds {VALIDATION_SEED_START}:{cfg.eval_episodes}")
            for c in ("timesteps", "wall (s)", "rollouts / updates / evals (s)", "env steps/s", "success",
                      "baseline success", "collisions", "baseline collisions", "primary cost diff [95% CI]", "verdict"):  # fmt: skip
                t.add_column(c, justify="right")
            t.add_row(f"{summary['timesteps']:,}", f"{wall:.0f}",
                      f"{timing['rollout_s']:.0f} / {timing['update_s']:.0f} / {timing['eval_and_checkpoint_s']:.0f}",
                      f"{summary['env_steps_per_s']:.0f}", f"{final['success_rate']:.2f}",
                      f"{final['baseline_success_rate']:.2f}", f"{final['collision_rate']:.2f}",
                      f"{final['baseline_collision_rate']:.2f}",
                      f"{final['diff']:+.4f} [{final['ci95'][0]:+.4f}, {final['ci95'][1]:+.4f}]", final["verdict"])  # fmt: skip
            console.print(t)
            console.print(f"best model: {out / 'best_model.zip'}   final model: {out / 'final_model.zip'}")
    return summary


def add_arguments(parser) -> None:
    """The flags of ``train.py`` / ``nsf train``: ``--config FILE.toml`` and one flag per config field."""
    parser.add_argument("--config", help="a TOML file with TrainConfig fields (flags override it)")
    add_config_flags(parser, TrainConfig)


def add_config_flags(parser, config_type) -> None:
    """One flag ``--field-name`` per field of the dataclass ``config_type`` (default None: not given), typed as
    the field, and ``--no-progress``."""
    for f in fields(config_type):
        flag = "--" + f.name.replace("_", "-")
        if f.name == "net_arch":
            parser.add_argument(flag, type=int, nargs="+", default=None, help="hidden layer sizes")
        elif f.type == "tuple[int, ...]":
            parser.add_argument(flag, type=int, nargs="+", default=None, help=f"one or more integers, default {f.default}")
        elif f.type == "bool":
            parser.add_argument(flag, type=parse_bool, default=None, help=f"true/false, default {f.default}")
        elif f.type in ("int", "int | None"):
            parser.add_argument(flag, type=int, default=None, help=f"default {f.default}")
        elif f.type == "float":
            parser.add_argument(flag, type=float, default=None, help=f"default {f.default}")
        else:
            parser.add_argument(flag, type=str, default=None, help=f"default {f.default}")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def parse_bool(text: str) -> bool:
    """``true/false`` (also ``1/0``, ``yes/no``); anything else is an error, never a silent False."""
    import argparse

    v = text.strip().lower()
    if v in ("1", "true", "yes"):
        return True
    if v in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def config_from_args(args) -> TrainConfig:
    overrides = {f.name: getattr(args, f.name) for f in fields(TrainConfig)}
    for name in ("net_arch", "shared_robots"):
        if overrides.get(name) is not None:
            overrides[name] = tuple(overrides[name])
    if args.config:
        return TrainConfig.from_toml(args.config, **overrides)
    return TrainConfig(**{k: v for k, v in overrides.items() if v is not None})
