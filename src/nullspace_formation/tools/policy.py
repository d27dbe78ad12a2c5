"""Trained policies on disk: an SB3 model ``NAME.zip``, its env kwargs ``NAME.json`` and its observation
normalisation ``NAME.vecnormalize.pkl`` (SB3's ``VecNormalize`` statistics), as ``train.py`` saves them."""

from __future__ import annotations

import json
import os
import re
import secrets
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..rl.layout import Layout
from ..rl.observation import AGENT_OBSERVATION, FORMATION_OBSERVATION, PADDED_AGENT_OBSERVATION
from ..rl.task import FormationTask
from ..scenarios.scenario import Controller, controller_with
from .choice_policy import ChoicePolicy, NearGate
from .choice_search import (
    ChoiceSearch,
    SearchSettings,
    TaskChoiceRanker,
    parse_search_options,
    split_search_spec,
)
from .planner import Planner, parse_planner_spec

#: ``act(obs, task)``: the actions (B, 2N) of the task's B environments.
Policy = Callable[[np.ndarray, FormationTask], np.ndarray]


@dataclass
class PolicySpec:
    """What to run: a name for the table, how to act, and the env kwargs its actions and observations need."""

    name: str
    act: Policy
    env_kwargs: dict[str, Any]


#: The sidecar key and value that mark a shared per-robot policy (one model acting for every robot on its own
#: view; ``train.py --shared-policy true`` and ``nsf distill --shared-policy true`` write them).
POLICY_KIND_KEY, SHARED_AGENTS = "policy_kind", "shared_agents"
#: The sidecar's :data:`POLICY_KIND_KEY` of a choice policy (:mod:`.choice_policy`), and its key for the gate.
CANDIDATE_CHOICE, NEAR_GATE_KEY = "candidate_choice", "near_gate"

#: The env kwargs a saved policy's actions and observations depend on; the suite gives the scenario, the scorer
#: the rewards. ``controller`` carries ``inter_robot_avoidance`` for a residual trained over ``baseline_plus``;
#: ``residual_gate`` fades the residual out away from obstacles.
ACTING_KWARGS = ("action_mode", "residual_scale", "residual_gate", "n_candidates", "decision_gate",
                 "decision_lookahead", "observation_frame", "n_nearest_obstacles", "controller")
#: The sidecar key naming the SB3 algorithm that saved a model: ``PPO`` (also when absent) or ``MaskablePPO``
#: (sb3-contrib: a choice policy trained with action masks).
ALGORITHM_KEY = "algorithm"
#: The sidecar key of the observation a policy was trained on: ``{"block.part": values, ...}`` in order
#: (:meth:`.layout.Layout.fields`), checked against the package's layout when the policy is loaded.
OBSERVATION_FIELDS_KEY = "observation_fields"


def acting_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The :data:`ACTING_KWARGS` among ``env_kwargs``."""
    return {k: v for k, v in env_kwargs.items() if k in ACTING_KWARGS}


def _fields(spec: str, opts: str) -> dict[str, Any]:
    """``NAME=VALUE,...`` of ``[controller]`` fields: numbers, or ``true`` / ``false``."""
    table: dict[str, Any] = {}
    for item in opts.split(","):
        name, eq, value = (t.strip() for t in item.partition("="))
        if not eq or not name or not value:
            raise ValueError(f"--policy {spec!r}: expected NAME=VALUE,... of [controller] fields, got {item!r}")
        if name in table:
            raise ValueError(f"--policy {spec!r}: {name} is given twice")
        if value.lower() in ("true", "false"):
            table[name] = value.lower() == "true"
            continue
        try:
            table[name] = int(value) if re.fullmatch(r"[+-]?\d+", value) else float(value)
        except ValueError as exc:
            raise ValueError(f"--policy {spec!r}: {name}={value!r} is not a number or true/false") from exc
    checked = controller_with(Controller(), table, source=f"--policy {spec}")  # unknown fields, bad values: named
    return {name: getattr(checked, name) for name in table}


def zero_policy(obs: np.ndarray, task: FormationTask) -> np.ndarray:
    return np.zeros((task.num_envs, task.action_size))


def make_policy(spec: str, seed: int = 0) -> PolicySpec:
    """``baseline``, ``baseline_plus``, ``zero``, ``random``, ``planner`` (or ``planner:NAME=VALUE,...``, see
    :mod:`.planner`), the path of an SB3 ``.zip`` saved by ``train.py`` or of a choice policy ``.npz`` saved by
    ``research/choice_student.py`` (:mod:`.choice_policy`); ``PATH.npz:search=M`` (or ``search=M,horizon=H,track=T``)
    is that choice policy searching its M best-ranked candidates with a model (:mod:`.choice_search`).

    ``baseline_plus`` is the analytical controller with inter-robot avoidance (zero residuals on the task with
    ``controller={"inter_robot_avoidance": True}``; docs/design.md). ``baseline:NAME=VALUE,...`` (and
    ``baseline_plus:...``) is that controller with ``[controller]`` fields changed, e.g.
    ``baseline:obstacle_track=10``; the task validates them as it does the env kwarg ``controller``."""
    if spec == "baseline":
        return PolicySpec("baseline", zero_policy, {"action_mode": "residual"})
    if spec == "baseline_plus":
        return PolicySpec("baseline_plus", zero_policy,
                          {"action_mode": "residual", "controller": {"inter_robot_avoidance": True}})  # fmt: skip
    if spec.startswith(("baseline:", "baseline_plus:")):
        head, _, opts = spec.partition(":")
        table = {"inter_robot_avoidance": True} if head == "baseline_plus" else {}
        return PolicySpec(spec, zero_policy, {"action_mode": "residual", "controller": {**table, **_fields(spec, opts)}})
    if spec == "zero":
        return PolicySpec("zero", zero_policy, {})
    if spec == "random":
        rng = np.random.default_rng(seed)

        def act(obs, task):
            return rng.uniform(-1.0, 1.0, size=(task.num_envs, task.action_size))

        return PolicySpec("random", act, {})
    if spec == "planner" or spec.startswith("planner:"):
        planner = Planner(parse_planner_spec(spec))
        return PolicySpec("planner", planner, planner.env_kwargs())  # act is the Planner: its settings, stats
    file, opts = split_search_spec(spec)
    path = Path(file)
    if path.suffix not in (".zip", ".npz"):
        raise ValueError(f"--policy must be baseline, baseline_plus, zero, random, planner, a PATH.zip, a PATH.npz, "
                         f"PATH.npz:search=M or PATH.zip:search=M (a choice policy searching), got {spec!r}")  # fmt: skip
    search = None if opts is None else parse_search_options(opts)  # a bad option is named even for a missing file
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such policy file")
    if path.suffix == ".npz":
        return load_choice_policy(path, search)
    return load_sb3_policy(path, search)

#: The sidecar key of a shared per-robot policy trained on padded agent observations: the N they are padded to
#: (``frontends/sb3_agents.py``); the policy then acts in formations of any N up to it.
AGENT_PAD_KEY = "agent_obs_robots"
#: The sidecar key of the formation sizes such a policy was trained on (``train.py --shared-robots``).
SHARED_ROBOTS_KEY = "shared_robots"

#: Written by ``train.py`` beside its checkpoints: the run's first env kwargs and the history of its settings;
#: the sidecar of a checkpoint that has none of its own (written before each checkpoint had one).
RUN_META = "env.json"


def sidecars(path: str | Path) -> tuple[Path, Path]:
    """The ``.json`` (env kwargs) and ``.vecnormalize.pkl`` files that go with ``path`` (a ``.zip``).

    For SB3's ``CheckpointCallback`` files ``PREFIX_N_steps.zip`` without a ``PREFIX_N_steps.json`` of their
    own they are the run's ``env.json`` in the same folder, and ``PREFIX_vecnormalize_N_steps.pkl``."""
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


def write_atomic(path: str | Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``.

    ``os.replace`` within one directory is atomic: an interrupted save leaves the previous file (or none),
    never a truncated one. The temporary name ends like ``path`` (SB3 appends ``.zip`` to names without it).
    The file gets the mode any other new file of this process gets (``0o666`` less the umask), which
    ``tempfile.mkstemp``'s private ``0o600`` would not give: a shared run folder stays readable by others."""
    p = Path(path)
    tmp = _new_file_beside(p)
    try:
        write(tmp)
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _new_file_beside(p: Path) -> Path:
    """An empty file of a new random name ``.STEM.XXXXXXXX.SUFFIXES`` in ``p``'s folder, created (as ``open``
    creates files) with mode ``0o666`` less the umask."""
    suffix = "".join(p.suffixes) or ".tmp"
    for _ in range(100):
        tmp = p.parent / f".{p.stem}.{secrets.token_hex(4)}{suffix}"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(f"{p.parent}: no free temporary name for {p.name}")


def save_policy(model, vecnorm, path: str | Path, env_kwargs: dict[str, Any], extra: dict[str, Any] | None = None) -> None:
    """Save ``model`` to ``path`` with its env kwargs and (if any) the VecNormalize statistics.

    Each file is written atomically (:func:`write_atomic`); the model last, so that a ``.zip`` on disk always
    has its sidecars."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    meta_path, norm_path = sidecars(p)
    algo = {ALGORITHM_KEY: type(model).__name__} if type(model).__name__ != "PPO" else {}
    write_sidecar(meta_path, env_kwargs, model_sizes(model), {"vecnormalize": vecnorm is not None, **algo, **(extra or {})})
    if vecnorm is not None:
        write_atomic(norm_path, lambda t: vecnorm.save(str(t)))
    write_atomic(p, lambda t: model.save(t))


def write_sidecar(meta_path: Path, env_kwargs: dict[str, Any], sizes: tuple[int, int], extra: dict[str, Any]) -> None:
    """The sidecar json of :func:`sidecar_meta`, atomically."""
    meta = sidecar_meta(env_kwargs, sizes, extra)
    write_atomic(meta_path, lambda t: t.write_text(json.dumps(meta, indent=1, default=str)))


def sidecar_meta(env_kwargs: dict[str, Any], sizes: tuple[int, int], extra: dict[str, Any]) -> dict[str, Any]:
    """A sidecar's content: env kwargs, observation and action sizes, the observation's fields
    (:data:`OBSERVATION_FIELDS_KEY`) and ``extra``."""
    meta = {"env_kwargs": env_kwargs, "observation_size": sizes[0], "action_size": sizes[1], **extra}
    layout, n, k = observation_layout(env_kwargs, meta)
    recorded = layout.fields(n, k)
    if sum(recorded.values()) == sizes[0]:  # a model of another observation records none
        meta[OBSERVATION_FIELDS_KEY] = recorded
    return meta


def observation_layout(env_kwargs: dict[str, Any], meta: dict[str, Any]) -> tuple[Layout, int, int]:
    """The layout a policy of sidecar ``meta`` observes on the env of ``env_kwargs``, with its N and K: the
    formation's observation, an agent's, or an agent's padded to :data:`AGENT_PAD_KEY` robots."""
    from ..scenarios.family import Family, load_any

    k = int(env_kwargs.get("n_nearest_obstacles", 4))
    n = env_kwargs.get("n_robots")
    if n is None:
        src = load_any(env_kwargs.get("scenario") or "random")
        n = src.n_robots if isinstance(src, Family) else src.n
    if meta.get(POLICY_KIND_KEY) != SHARED_AGENTS:
        return FORMATION_OBSERVATION, int(n), k
    pad = meta.get(AGENT_PAD_KEY)
    return (AGENT_OBSERVATION, int(n), k) if pad is None else (PADDED_AGENT_OBSERVATION, int(pad), k)


def layout_note(meta: dict[str, Any], n: int, k: int) -> str:
    """Why a policy of sidecar ``meta`` does not fit a task of ``n`` robots and ``k`` slots: the fields that
    differ, where the sidecar records them."""
    recorded = meta.get(OBSERVATION_FIELDS_KEY)
    if recorded is None:
        return "another N or n_nearest_obstacles?"
    layout, *_ = observation_layout(meta["env_kwargs"], meta)
    return f"N = {n}, K = {k} differs in " + "; ".join(layout.differences(recorded, n, k))


def check_layout(meta: dict[str, Any], meta_path: Path, n: int | None = None, k: int | None = None) -> None:
    """The observation fields ``meta`` records (where it has them) are those the package's layout gives for the
    sidecar's env (or for ``n`` robots and ``k`` slots): else a ValueError naming every field that differs."""
    recorded = meta.get(OBSERVATION_FIELDS_KEY)
    if recorded is None:  # written before the key: its sizes are checked
        return
    layout, n0, k0 = observation_layout(meta["env_kwargs"], meta)
    n, k = n0 if n is None else n, k0 if k is None else k
    try:
        diff = layout.differences(recorded, n, k)
    except (AttributeError, TypeError, ValueError) as exc:
        raise ValueError(f"{meta_path}: {OBSERVATION_FIELDS_KEY}: expected {{name: values, ...}}, got {recorded!r}") from exc
    if diff:
        raise ValueError(f"{meta_path}: the policy was trained on another observation than the {layout.name} "
                         f"of this version for N = {n}, K = {k}: {'; '.join(diff)}")  # fmt: skip


def check_sizes(meta: dict[str, Any], meta_path: Path, model_path: Path, got: tuple[int, int]) -> None:
    """The observation and action sizes ``meta`` claims (where it has them) are those of the model, ``got``."""
    claimed = (meta.get("observation_size", got[0]), meta.get("action_size", got[1]))
    if claimed != got:
        raise ValueError(f"{meta_path}: claims {claimed[0]} observations and {claimed[1]} actions, but "
                         f"{model_path.name} observes {got[0]} and acts on {got[1]} (a sidecar of another N?)")  # fmt: skip


def read_meta(meta_path: Path, model_path: Path, writer: str = "train.py") -> dict[str, Any]:
    """The sidecar json of ``model_path``: its env kwargs and sizes; errors name the file and the problem."""
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path}: missing ({writer} writes it beside {model_path.name}: the env kwargs)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{meta_path}: not a readable sidecar json ({exc})") from exc
    if not isinstance(meta, dict) or not isinstance(meta.get("env_kwargs"), dict):
        raise ValueError(f"{meta_path}: expected a json object with an 'env_kwargs' object")
    for key in ("observation_size", "action_size"):
        v = meta.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise ValueError(f"{meta_path}: {key}: expected a positive integer, got {v!r}")
    return meta


def algorithm_class(meta: dict[str, Any] | None, path: Path):
    """The SB3 algorithm class the sidecar ``meta`` names (:data:`ALGORITHM_KEY`; PPO when absent)."""
    name = "PPO" if meta is None else meta.get(ALGORITHM_KEY, "PPO")
    if name == "PPO":
        from stable_baselines3 import PPO

        return PPO
    if name == "MaskablePPO":
        try:
            from sb3_contrib import MaskablePPO
        except ImportError as exc:
            raise ValueError(f"{path}: a MaskablePPO model needs sb3-contrib (pip install "
                             "'nullspace-formation[train]')") from exc  # fmt: skip
        return MaskablePPO
    raise ValueError(f"{path}: {ALGORITHM_KEY} {name!r} in its sidecar: expected PPO or MaskablePPO")


def load_model(path: Path, meta_path: Path | None = None, meta: dict[str, Any] | None = None, **kwargs):
    """``PPO.load(path)`` (or the algorithm its sidecar names); a file that is not an SB3 zip, or whose spaces
    contradict its sidecar, is an error naming it."""
    algo = algorithm_class(meta, path)
    try:
        model = algo.load(path, device="cpu", **kwargs)
    except Exception as exc:  # a truncated or foreign zip fails deep inside SB3 / zipfile / torch
        raise ValueError(f"{path}: cannot load the SB3 model ({type(exc).__name__}: {exc})") from exc
    if meta is not None:
        check_sizes(meta, meta_path, path, model_sizes(model))
    return model


def model_sizes(model) -> tuple[int, int]:
    """(observation size, action size) of an SB3 model: a Discrete action (a pick) counts its C choices."""
    from gymnasium import spaces

    act = model.action_space
    n_act = int(act.n) if isinstance(act, spaces.Discrete) else int(np.prod(act.shape))
    return int(np.prod(model.observation_space.shape)), n_act


def load_vecnormalize(norm_path: Path, venv):
    """``VecNormalize.load``; a missing or unreadable file is an error naming it."""
    from stable_baselines3.common.vec_env import VecNormalize

    if not norm_path.is_file():
        raise FileNotFoundError(f"{norm_path}: missing (the model's observation normalisation; train.py "
                                "saves it beside every model and checkpoint)")  # fmt: skip
    try:
        return VecNormalize.load(str(norm_path), venv)
    except Exception as exc:  # pickle raises EOFError, UnpicklingError, ValueError... on a bad file
        raise ValueError(f"{norm_path}: cannot load the VecNormalize statistics ({type(exc).__name__}: {exc})") from exc


def float64_actor(model, path: Path) -> Callable[[np.ndarray], np.ndarray]:
    """The deterministic actions of ``model`` (an SB3 ``ActorCriticPolicy`` with a Gaussian head, e.g. PPO's
    ``MlpPolicy``), computed in float64 on a float64 copy of its network.

    Why: float32 matrix products round differently on different CPUs (MKL picks another kernel on AVX2 and
    AVX-512 machines, summing in another order), by up to 2.4e-7 in the first action; the closed loop then
    amplifies that to 1e-3 relative in an episode's metrics. In float64 the same kernels differ by ~1e-15,
    which stays ~1e-12 after an episode (docs/scoring.md, "Reproducibility"). The result is what
    ``model.predict(x, deterministic=True)`` returns (the Gaussian's mean clipped to the action box) up to
    float32 rounding."""
    import copy

    import torch as th
    from gymnasium import spaces
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy

    pol = model.policy
    ok = (isinstance(pol, ActorCriticPolicy) and isinstance(pol.action_dist, DiagGaussianDistribution)
          and not pol.squash_output and isinstance(pol.observation_space, spaces.Box)
          and isinstance(pol.action_space, spaces.Box))  # fmt: skip
    if not ok:
        raise ValueError(f"{path}: scoring supports SB3 actor-critic policies with a Gaussian action head on Box "
                         f"spaces (PPO/A2C MlpPolicy), got {type(pol).__name__}")  # fmt: skip
    net = copy.deepcopy(pol).double().eval()
    shape = pol.observation_space.shape
    low = pol.action_space.low.astype(np.float64)
    high = pol.action_space.high.astype(np.float64)

    def actions(x: np.ndarray) -> np.ndarray:
        with th.no_grad():
            t = th.as_tensor(np.asarray(x, dtype=np.float64).reshape(-1, *shape))
            # for a Box observation SB3's preprocessing is only a cast to float32, which is the point to skip
            latent = net.mlp_extractor.forward_actor(net.pi_features_extractor(t))
            mean = net.action_net(latent).numpy()
        return np.clip(mean, low, high)

    return actions


def float64_normaliser(norm) -> Callable[[np.ndarray], np.ndarray]:
    """``norm.normalize_obs`` (SB3 ``VecNormalize``) without its final cast to float32: the same formula,
    ``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)``, in float64 (elementwise IEEE
    operations, the same on every CPU)."""
    if norm is None or not norm.norm_obs:
        return lambda x: np.asarray(x, dtype=np.float64)
    mean = np.asarray(norm.obs_rms.mean, dtype=np.float64)
    scale = np.sqrt(np.asarray(norm.obs_rms.var, dtype=np.float64) + norm.epsilon)
    clip = float(norm.clip_obs)
    return lambda x: np.clip((np.asarray(x, dtype=np.float64) - mean) / scale, -clip, clip)


def load_sb3_policy(path: str | Path, search: SearchSettings | None = None):
    """A :class:`PolicySpec` acting with the SB3 model at ``path`` (float64 inference: :func:`float64_actor`,
    or :func:`float64_logits` for a choice policy, which may search its ``search.candidates`` best-ranked
    picks: :mod:`.choice_search`)."""
    from ..frontends.sb3 import make_vec_env

    p = Path(path)
    meta_path, norm_path = sidecars(p)
    meta = read_meta(meta_path, p)
    check_layout(meta, meta_path)
    env_kwargs = dict(meta["env_kwargs"])
    model = load_model(p, meta_path, meta)
    norm = None
    if meta.get("vecnormalize", True):  # absent in files written before the key: train.py always saved one
        if meta.get(POLICY_KIND_KEY) == SHARED_AGENTS:
            from ..frontends.sb3_agents import make_agent_vec_env

            dummy = make_agent_vec_env(1, pad_to=meta.get(AGENT_PAD_KEY), **env_kwargs)
        else:
            dummy = make_vec_env(1, **env_kwargs)
        norm = load_vecnormalize(norm_path, dummy)
        norm.training = False
        norm.norm_reward = False
    want = int(np.prod(model.observation_space.shape))
    normalise = float64_normaliser(norm)
    if env_kwargs.get("action_mode") == "choice":
        return _choice_spec(p, float64_logits(model, p), normalise, env_kwargs, want, search)
    if search is not None:
        raise ValueError(f"{p}: search=M searches the picks of a choice policy; this model acts in "
                         f"{env_kwargs.get('action_mode', 'residual')!r} mode")  # fmt: skip
    actor = float64_actor(model, p)
    if meta.get(POLICY_KIND_KEY) == SHARED_AGENTS:
        return _shared_agent_spec(p, actor, normalise, meta, want)

    def act(obs: np.ndarray, task: FormationTask) -> np.ndarray:
        if obs.shape[1] != want:
            raise ValueError(f"{p}: the policy observes {want} values, the task gives {obs.shape[1]} "
                             f"({layout_note(meta, task.n, task.k_obs)})")  # fmt: skip
        return actor(normalise(obs))

    return PolicySpec(p.stem, act, acting_kwargs(env_kwargs))


def float64_logits(model, path: Path) -> Callable[[np.ndarray], np.ndarray]:
    """(B, C) the logits of a choice policy (an SB3 actor-critic with a categorical head over ``Discrete(C)``,
    e.g. ``MaskablePPO``'s), in float64 on a float64 copy of its network, for the reason of
    :func:`float64_actor`: an argmax of float32 logits can flip between CPUs on a near tie."""
    import copy

    import torch as th
    from gymnasium import spaces

    pol = model.policy
    # sb3-contrib's MaskableActorCriticPolicy is no subclass of SB3's ActorCriticPolicy: what is read is the parts
    # both have (the features extractor, the actor's MLP, the head over Discrete picks)
    ok = (all(hasattr(pol, a) for a in ("pi_features_extractor", "mlp_extractor", "action_net"))
          and isinstance(pol.observation_space, spaces.Box) and isinstance(pol.action_space, spaces.Discrete))  # fmt: skip
    if not ok:
        raise ValueError(f"{path}: a choice policy is an SB3 actor-critic with a head over Discrete picks "
                         f"(MaskablePPO or PPO MlpPolicy), got {type(pol).__name__}")  # fmt: skip
    net = copy.deepcopy(pol).double().eval()
    shape = pol.observation_space.shape

    def logits(x: np.ndarray) -> np.ndarray:
        with th.no_grad():
            t = th.as_tensor(np.asarray(x, dtype=np.float64).reshape(-1, *shape))
            return net.action_net(net.mlp_extractor.forward_actor(net.pi_features_extractor(t))).numpy()

    return logits


def _choice_spec(p: Path, logits, normalise, env_kwargs: dict[str, Any], want: int, search: SearchSettings | None):
    """A choice policy of SB3 (``action_mode="choice"``): at each step the valid pick of the largest logit (the
    task's action masks; the lowest index among equal ones), or with ``search`` the cheapest of its M
    best-ranked under the observed planner's model (:class:`.choice_search.ChoiceSearch`)."""
    ranker = TaskChoiceRanker(lambda obs: logits(normalise(obs)), want, str(p))
    act: Policy = ranker
    name = p.stem
    if search is not None:
        act = ChoiceSearch(ranker, search)
        name = f"{p.stem}:{search.spec()}"
    return PolicySpec(name, act, acting_kwargs(env_kwargs))


def _shared_agent_spec(p: Path, actor, normalise, meta: dict[str, Any], want: int):
    """A shared-parameter policy over agents (``examples/shared_policy_ppo.py``): one model acts for every robot;
    with ``pad_to`` (the sidecar's :data:`AGENT_PAD_KEY`) on the padded observation, for any N up to it."""
    from ..frontends.sb3_agents import slot_observations

    env_kwargs, pad_to = meta["env_kwargs"], meta.get(AGENT_PAD_KEY)

    def act(obs: np.ndarray, task: FormationTask) -> np.ndarray:
        if pad_to is not None and task.n > pad_to:
            raise ValueError(f"{p}: the policy acts in formations of up to {pad_to} robots, the task has {task.n}")
        x = slot_observations(task, pad_to)
        if x.shape[1] != want:
            raise ValueError(f"{p}: the policy observes {want} values per agent, the task gives {x.shape[1]} "
                             f"({layout_note(meta, task.n if pad_to is None else pad_to, task.k_obs)})")  # fmt: skip
        return actor(normalise(x)).reshape(task.num_envs, 2 * task.n)

    return PolicySpec(p.stem, act, acting_kwargs(env_kwargs))


def save_choice_policy(policy: ChoicePolicy, path: str | Path, env_kwargs: dict[str, Any],
                       extra: dict[str, Any] | None = None) -> None:  # fmt: skip
    """``path`` (``NAME.npz``: :meth:`.choice_policy.ChoicePolicy.arrays`) and its sidecar ``NAME.json`` (env
    kwargs, sizes, :data:`CANDIDATE_CHOICE`, the gate), each atomically, the sidecar first (as
    :func:`save_policy`)."""
    p = Path(path)
    if p.suffix != ".npz":
        raise ValueError(f"{p}: a choice policy is saved as NAME.npz")
    p.parent.mkdir(parents=True, exist_ok=True)
    gate = None if policy.gate is None else {"distance_m": policy.gate.distance_m, "ahead_s": policy.gate.ahead_s}
    write_sidecar(p.with_suffix(".json"), env_kwargs, (policy.observation_size, policy.action_size),
                  {POLICY_KIND_KEY: CANDIDATE_CHOICE, NEAR_GATE_KEY: gate, **(extra or {})})  # fmt: skip

    def write(t: Path) -> None:
        with open(t, "wb") as f:
            np.savez(f, **policy.arrays())

    write_atomic(p, write)


def read_choice_policy(path: str | Path) -> tuple[ChoicePolicy, dict[str, Any]]:
    """The choice policy at ``path`` and its sidecar; a missing, foreign or inconsistent file is an error
    naming it."""
    p = Path(path)
    meta_path = p.with_suffix(".json")
    meta = read_meta(meta_path, p, writer="research/choice_student.py")
    if meta.get(POLICY_KIND_KEY) != CANDIDATE_CHOICE:
        raise ValueError(f"{meta_path}: {POLICY_KIND_KEY} is {meta.get(POLICY_KIND_KEY)!r}, expected "
                         f"{CANDIDATE_CHOICE!r} (a .npz policy is a choice policy)")  # fmt: skip
    if NEAR_GATE_KEY not in meta:
        raise ValueError(f"{meta_path}: no {NEAR_GATE_KEY!r} (null, or {{distance_m, ahead_s}})")
    gate = meta[NEAR_GATE_KEY]
    try:
        with np.load(p, allow_pickle=False) as f:  # a .npy renamed .npz loads as an array: no context manager
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError, TypeError, AttributeError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{p}: not a readable .npz of a choice policy ({type(exc).__name__}: {exc})") from exc
    try:
        ok = isinstance(gate, dict) and all(isinstance(gate.get(k), (int, float)) and not isinstance(gate.get(k), bool)
                                            for k in ("distance_m", "ahead_s"))  # fmt: skip
        if gate is not None and not ok:
            raise ValueError(f"expected null or {{distance_m, ahead_s}} numbers, got {gate!r}")
        near = None if gate is None else NearGate(float(gate["distance_m"]), float(gate["ahead_s"]))
    except ValueError as exc:
        raise ValueError(f"{meta_path}: {NEAR_GATE_KEY}: {exc}") from exc
    try:
        policy = ChoicePolicy.from_arrays(arrays, near)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from exc
    check_layout(meta, meta_path)
    check_sizes(meta, meta_path, p, (policy.observation_size, policy.action_size))
    return policy, meta


def load_choice_policy(path: str | Path, search: SearchSettings | None = None) -> PolicySpec:
    """A :class:`PolicySpec` acting with the choice policy at ``path`` (:func:`read_choice_policy`), searching
    its ``search.candidates`` best-ranked candidates if given (:mod:`.choice_search`; the name is then
    ``STEM:search=M``, with the options that are not the defaults); a task of other sizes is an error naming the file."""
    p = Path(path)
    policy, meta = read_choice_policy(p)
    name = p.stem
    if search is not None:
        try:
            policy = ChoiceSearch(policy, search)
        except ValueError as exc:
            raise ValueError(f"{p}: {exc}") from exc
        name = f"{p.stem}:{search.spec()}"

    def act(obs: np.ndarray, task: FormationTask) -> np.ndarray:
        try:
            return policy(obs, task)
        except ValueError as exc:
            raise ValueError(f"{p}: {exc}") from exc

    return PolicySpec(name, act, acting_kwargs(meta["env_kwargs"]))
