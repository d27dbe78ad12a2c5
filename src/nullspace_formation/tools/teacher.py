"""A teacher start for a choice policy: behaviour cloning and DAgger of the observed planner on SB3's own policy.

``train.py --init-from planner`` runs this before PPO (:mod:`.training`). The env is ``action_mode="choice"``
(:mod:`nullspace_formation.rl.choice`); the teacher is the planner that plans from what a policy observes
(``planner:samples=C,horizon=20,fixed=1,observed=1``, :mod:`.planner`), which costs every candidate of the env
by a 2 s rollout of the model from the sensed state (:meth:`.planner.Planner.held_costs`). Its cheapest
candidate is its pick. With ``search`` M < C it costs only the student's M best-ranked picks (expert
iteration: the search of the policy itself relabels the states the policy visits), and the cheapest of those
is the label.

1. :func:`collect`: episodes of the training seeds, driven by the teacher (round 0) or by the student (DAgger
   rounds); at every decision (where the env's mask allows more than pick 0) the observation and the costs of
   the candidates are kept, and at every step the observation and the discounted return that followed it.
2. :func:`fit`: the student's logits (the SB3 policy's actor) by cross-entropy to the teacher's MPPI weights
   ``softmax(-(S - min S) / temperature)`` plus ``regret_weight`` times the expected regret of its softmax,
   ``sum_k p_k min(S_k - min S, REGRET_CLIP)`` (a pick that collides above a near tie costs more than one that
   does not); its critic by the squared error to the returns, in the units ``VecNormalize`` gives PPO's
   rewards. The observation and return statistics go into the ``VecNormalize`` PPO then trains with, so that
   PPO starts from the student as it was fitted.

Supervised learning on SB3's policy object, not a new RL algorithm: PPO (sb3-contrib's ``MaskablePPO``) does
the rest. The loop is short and written here because the ``imitation`` library pins gymnasium 0.29 and SB3 2.2.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..frontends.env import seeded_generators
from ..rl.task import FormationTask
from .planner import Planner, PlannerSettings

#: A pick's regret is clipped here in the loss: one step of contact costs collision_weight / horizon = 5.
REGRET_CLIP = 10.0
#: The teacher's horizon (steps of 0.1 s) and the sensed positions its obstacle tracks are fitted to.
TEACHER_HORIZON, TEACHER_TRACK = 20, 10
#: Of the steps that are not decisions, one in this many is kept as a value sample (they are many and alike).
VALUE_SAMPLE_EVERY = 4


@dataclass
class Pairs:
    """What :func:`collect` keeps: at the decisions, observations (P, D) and the teacher's candidate costs
    (P, C; ``inf`` for candidates it did not cost); at the value samples, observations (Q, D) and the
    discounted returns that followed them (Q,); the reward sequences' running discounted sums (for the
    return statistics of ``VecNormalize``), and every visited observation's sum and sum of squares."""

    obs: np.ndarray
    costs: np.ndarray
    value_obs: np.ndarray
    value_returns: np.ndarray
    running_returns: np.ndarray
    obs_count: int
    obs_sum: np.ndarray
    obs_sq: np.ndarray

    @staticmethod
    def join(parts: list[Pairs]) -> Pairs:
        return Pairs(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("obs", "costs", "value_obs",
                                                                                  "value_returns", "running_returns")),
                     sum(p.obs_count for p in parts), sum(p.obs_sum for p in parts), sum(p.obs_sq for p in parts))  # fmt: skip

    def arrays(self) -> dict[str, np.ndarray]:
        return {"obs": self.obs, "costs": self.costs, "value_obs": self.value_obs, "value_returns": self.value_returns,
                "running_returns": self.running_returns, "obs_count": np.array(self.obs_count),
                "obs_sum": self.obs_sum, "obs_sq": self.obs_sq}  # fmt: skip

    @staticmethod
    def from_arrays(a: dict[str, np.ndarray]) -> Pairs:
        return Pairs(a["obs"], a["costs"], a["value_obs"], a["value_returns"], a["running_returns"],
                     int(a["obs_count"]), a["obs_sum"], a["obs_sq"])  # fmt: skip


def teacher_planner(task: FormationTask, search: int | None) -> Planner:
    """The observed planner that costs ``search`` (or all C) candidates of ``task`` per decision."""
    count = len(task.candidates) if search is None else search
    return Planner(PlannerSettings(samples=count, horizon=TEACHER_HORIZON, fixed=1, observed=1, track=TEACHER_TRACK,
                                   residual_scale=task.residual_scale))  # fmt: skip


def collect(env_kwargs: dict, seeds: list[int], gamma: float, student: Callable[[np.ndarray], np.ndarray] | None,
            search: int | None = None, progress: Callable[[int], None] | None = None) -> tuple[Pairs, dict]:  # fmt: skip
    """One episode per seed of the choice env ``env_kwargs``, all in one batch. ``student``: None (the teacher
    drives) or the student's logits (B, C) of raw observations; it then drives with its best valid pick, and
    with ``search`` M the teacher costs only its M best-ranked candidates. ``progress(f)`` after each step, ``f``
    the share of the episodes' length it was.
    Returns the pairs and the episodes' collision and success counts under that driver."""
    task = FormationTask(len(seeds), **env_kwargs)
    if task.candidates is None or task.decision_gate is None:
        raise ValueError("the teacher start needs action_mode='choice' with a decision_gate")
    task.reset_envs(np.arange(len(seeds)), seeded_generators(list(seeds), len(seeds)))
    planner = teacher_planner(task, search)
    b, c = task.num_envs, len(task.candidates)
    steps = int(task.horizon.max())
    rows = np.arange(b)
    obs_keep, cost_keep, value_obs, value_at = [], [], [], []
    rewards = np.zeros((steps, b))
    lived = np.zeros((steps, b), dtype=bool)
    cut_at = np.full(b, steps + 1)  # the step an episode was cut at its time limit (its return to go is cut too)
    alive = np.ones(b, dtype=bool)
    collided = np.zeros(b, dtype=bool)
    obs_sum, obs_sq, obs_count = np.zeros(task.observation_size), np.zeros(task.observation_size), 0
    for k in range(steps):
        obs = task.obs.copy()
        masks = task.action_masks()  # (B, C): the gate's reading, once per step
        decide = masks[:, 1:].any(axis=1) & alive
        if student is None:
            ranked = np.repeat(np.arange(c)[None], b, axis=0)
        else:
            logits = np.where(masks, student(obs), -np.inf)
            ranked = np.argsort(-logits, axis=1, kind="stable")
        chosen = ranked[:, : planner.settings.samples]
        # the decisions alone are rolled out; the planner is called at every step for its obstacle tracks
        at = np.flatnonzero(decide)
        costs = np.full(chosen.shape, np.inf)
        costs[at] = planner.held_costs(task, task.candidates[chosen[at]], envs=at)
        full = np.full((b, c), np.inf)
        full[rows[:, None], chosen] = costs
        obs_keep.append(obs[decide])
        cost_keep.append(full[decide])
        keep_value = alive & (decide | ((k + rows) % VALUE_SAMPLE_EVERY == 0))
        value_obs.append(obs[keep_value])
        value_at.append(np.stack([np.full(int(keep_value.sum()), k), rows[keep_value]], axis=1))
        live = obs[alive]
        obs_sum += live.sum(0)
        obs_sq += (live.astype(np.float64) ** 2).sum(0)
        obs_count += len(live)
        pick = chosen[rows, costs.argmin(axis=1)] if student is None else ranked[:, 0]
        task.step(np.where(decide, pick, 0))
        rewards[k] = np.where(alive, task.reward, 0.0)
        lived[k] = alive
        collided |= alive & task.ev.collision
        cut_at[alive & task.truncated & ~task.terminated] = k
        alive &= ~(task.terminated | task.truncated)
        if progress is not None:
            progress(1.0 / steps)
        if not alive.any():
            break
    # discounted returns to go (value targets), and the running sums VecNormalize scales rewards by
    to_go = np.zeros_like(rewards)
    run = np.zeros_like(rewards)
    acc = np.zeros(b)
    for k in reversed(range(steps)):
        acc = rewards[k] + gamma * acc
        to_go[k] = acc
    acc = np.zeros(b)
    for k in range(steps):
        acc = acc * gamma + rewards[k]
        run[k] = acc
    # a return to go that a time limit cut short is not the state's value (PPO bootstraps there; the observation
    # has no clock): the value samples of the last 3 / (1 - gamma) steps before a cut are left out
    at = np.concatenate(value_at)
    horizon_of_credit = int(3.0 / max(1e-6, 1.0 - gamma))
    whole = at[:, 0] < cut_at[at[:, 1]] - horizon_of_credit
    pairs = Pairs(np.concatenate(obs_keep), np.concatenate(cost_keep), np.concatenate(value_obs)[whole],
                  to_go[at[whole, 0], at[whole, 1]], run[lived], obs_count, obs_sum, obs_sq)  # fmt: skip
    return pairs, {"episodes": b, "collided": int(collided.sum())}


def teacher_targets(costs: np.ndarray, temperature: float) -> tuple[np.ndarray, np.ndarray]:
    """The MPPI weights (P, C) of the costs (``inf`` for candidates not costed: weight 0) and the regrets
    ``min(S - min S, REGRET_CLIP)`` (P, C; the clip for those not costed)."""
    best = costs.min(axis=1, keepdims=True)
    gap = costs - best
    w = np.exp(-gap / temperature)  # exp(-inf) = 0
    return w / w.sum(axis=1, keepdims=True), np.minimum(gap, REGRET_CLIP)


def fit(model, pairs: Pairs, vecnorm, *, epochs: int, batch_size: int, learning_rate: float, regret_weight: float,
        temperature: float, seed: int, advance: Callable[[int], None] | None = None) -> dict[str, float]:  # fmt: skip
    """Fit ``model``'s policy (an SB3 ``MaskablePPO``) to ``pairs`` in place, after setting ``vecnorm``'s
    observation and return statistics from them (module docstring). Returns the fit's last losses and how
    often the student's pick is the teacher's best on the pairs."""
    import torch as th

    mean = pairs.obs_sum / pairs.obs_count
    var = np.maximum(pairs.obs_sq / pairs.obs_count - mean**2, 0.0)
    vecnorm.obs_rms.mean, vecnorm.obs_rms.var, vecnorm.obs_rms.count = mean, var, float(pairs.obs_count)
    ret = pairs.running_returns
    vecnorm.ret_rms.mean, vecnorm.ret_rms.var, vecnorm.ret_rms.count = float(ret.mean()), float(ret.var()), float(ret.size)
    ret_scale = float(np.sqrt(ret.var() + vecnorm.epsilon))
    policy = model.policy
    policy.set_training_mode(True)
    x = th.as_tensor(vecnorm.normalize_obs(pairs.obs), dtype=th.float32)
    w, regret = (th.as_tensor(a, dtype=th.float32) for a in teacher_targets(pairs.costs, temperature))
    xv = th.as_tensor(vecnorm.normalize_obs(pairs.value_obs), dtype=th.float32)
    yv = th.as_tensor(pairs.value_returns / ret_scale, dtype=th.float32)
    opt = th.optim.Adam(policy.parameters(), lr=learning_rate)
    gen = th.Generator().manual_seed(seed)
    losses = {"cross_entropy": 0.0, "regret": 0.0, "value": 0.0}
    for _ in range(epochs):
        order = th.randperm(len(x), generator=gen)
        vorder = th.randperm(len(xv), generator=gen)
        n_batches = max(1, (len(x) + batch_size - 1) // batch_size)
        vsize = max(1, (len(xv) + n_batches - 1) // n_batches)
        for j in range(n_batches):
            idx = order[j * batch_size : (j + 1) * batch_size]
            vidx = vorder[j * vsize : (j + 1) * vsize]
            logits = policy.action_net(policy.mlp_extractor.forward_actor(policy.extract_features(x[idx])))
            logp = th.log_softmax(logits, dim=1)
            ce = -(w[idx] * logp).sum(1).mean()
            reg = (logp.exp() * regret[idx]).sum(1).mean()
            values = policy.value_net(policy.mlp_extractor.forward_critic(policy.extract_features(xv[vidx]))).flatten()
            vloss = ((values - yv[vidx]) ** 2).mean()
            loss = ce + regret_weight * reg + 0.5 * vloss
            opt.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            opt.step()
            losses = {"cross_entropy": ce.item(), "regret": reg.item(), "value": vloss.item()}
        if advance is not None:
            advance(1)
    policy.set_training_mode(False)
    with th.no_grad():
        logits = policy.action_net(policy.mlp_extractor.forward_actor(policy.extract_features(x)))
    best = np.asarray(pairs.costs).argmin(1)
    losses["best_pick_share"] = float((logits.argmax(1).numpy() == best).mean())
    return losses


def student_logits(model, vecnorm) -> Callable[[np.ndarray], np.ndarray]:
    """The student's logits (B, C) of raw observations (B, D): ``vecnorm``'s normalisation, then its actor."""
    import torch as th

    policy = model.policy

    def logits(obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            t = th.as_tensor(vecnorm.normalize_obs(obs), dtype=th.float32)
            return policy.action_net(policy.mlp_extractor.forward_actor(policy.extract_features(t))).numpy()

    return logits


# ------------------------------------------------------------------------------------------------------------
# the phase as train.py runs it
# ------------------------------------------------------------------------------------------------------------
#: The teacher's episodes draw their seeds from here on (below the validation seeds; the PPO phase's
#: environments are seeded from ``--seed``).
TEACHER_SEED_OFFSET = 200_000
#: Episodes labelled in one batch (the teacher's rollouts hold C times as many environments).
COLLECT_BATCH = 128


def teacher_seeds(cfg, round_: int) -> list[int]:
    """The training seeds of round ``round_`` (0: the teacher's episodes; then the DAgger rounds')."""
    start = cfg.seed + TEACHER_SEED_OFFSET
    if round_ == 0:
        return list(range(start, start + cfg.teacher_episodes))
    first = start + cfg.teacher_episodes + (round_ - 1) * cfg.dagger_episodes
    return list(range(first, first + cfg.dagger_episodes))


def last_teacher_seed(cfg) -> int:
    return cfg.seed + TEACHER_SEED_OFFSET + cfg.teacher_episodes + cfg.dagger_rounds * cfg.dagger_episodes


def run_teacher_start(cfg, model, vecnorm, env_kwargs: dict, folder, validate, console, progress: bool,
                      save: Callable[[object, str], None]) -> list[dict]:  # fmt: skip
    """Behaviour cloning on the teacher's episodes, then ``cfg.dagger_rounds`` rounds in which the student drives
    and the teacher (or, with ``cfg.teacher_search`` M, the search of the student's M best-ranked picks) labels
    what it visits; a fit on all pairs after each round. ``validate()`` scores the student after each fit
    (alone and searching); ``save(model, name)`` keeps each round's student (``folder/round_K.zip``).

    Resumes: a round whose student and pairs are in ``folder`` from a run of the same settings is loaded, not
    redone. Returns one log entry per round."""
    import json
    from pathlib import Path

    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    settings = {k: getattr(cfg, k) for k in TEACHER_FIELDS} | {"env_kwargs": env_kwargs, "seed": cfg.seed}
    log_path = folder / "log.json"
    log: list[dict] = []
    if log_path.exists():
        saved = json.loads(log_path.read_text())
        if saved.get("settings") == json.loads(json.dumps(settings, default=str)):
            log = saved["rounds"]
    # the rounds kept are those up to the first whose files are missing: every later one was fitted on it
    kept = 0
    while kept < len(log) and (folder / f"pairs_{kept}.npz").exists() and (folder / f"round_{kept}.zip").exists():
        kept += 1
    log = log[:kept]
    parts: list[Pairs] = []
    search = cfg.teacher_search or None
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TimeRemainingColumn(), disable=not progress, transient=True) as prog:  # fmt: skip
        for r in range(cfg.dagger_rounds + 1):
            pairs_file = folder / f"pairs_{r}.npz"
            if r < kept:
                with np.load(pairs_file) as f:
                    parts.append(Pairs.from_arrays({k: f[k] for k in f.files}))
                if r == kept - 1:  # the student the next round starts from
                    from .policy import load_model, load_vecnormalize, read_meta, sidecars

                    saved_zip = folder / f"round_{r}.zip"
                    meta_path, norm = sidecars(saved_zip)
                    loaded = load_model(saved_zip, meta_path, read_meta(meta_path, saved_zip))
                    model.policy.load_state_dict(loaded.policy.state_dict())
                    saved_norm = load_vecnormalize(norm, vecnorm.venv)
                    vecnorm.obs_rms, vecnorm.ret_rms = saved_norm.obs_rms, saved_norm.ret_rms
                if console is not None:
                    console.print(f"[teacher] round {r}: loaded from {folder}")
                continue
            seeds = teacher_seeds(cfg, r)
            who = "the teacher drives" if r == 0 else "the student drives"
            bar = prog.add_task(f"teacher round {r} ({who}): {len(seeds)} episodes", total=len(seeds))
            driver = None if r == 0 else student_logits(model, vecnorm)
            t_round = time.time()
            got, stats = [], {"episodes": 0, "collided": 0}
            for j in range(0, len(seeds), COLLECT_BATCH):
                batch = seeds[j : j + COLLECT_BATCH]
                size = len(batch)
                p, st = collect(env_kwargs, batch, cfg.gamma, driver, search=None if r == 0 else search,
                                progress=lambda f, n=size, bar=bar: prog.advance(bar, f * n))  # fmt: skip
                got.append(p)
                stats = {k: stats[k] + st[k] for k in stats}
                if console is not None and not console.is_terminal:  # a log file gets a line per batch instead of the bar
                    console.print(f"[teacher] round {r}: {j + size} of {len(seeds)} episodes labelled, "
                                  f"{time.time() - t_round:.0f} s")  # fmt: skip
            prog.remove_task(bar)
            part = Pairs.join(got)
            np.savez(pairs_file, **part.arrays())
            parts.append(part)
            allp = Pairs.join(parts)
            fbar = prog.add_task(f"teacher round {r}: fitting {len(allp.obs):,} decisions", total=cfg.bc_epochs)
            losses = fit(model, allp, vecnorm, epochs=cfg.bc_epochs, batch_size=cfg.batch_size,
                         learning_rate=cfg.bc_learning_rate, regret_weight=cfg.regret_weight,
                         temperature=cfg.teacher_temperature, seed=cfg.seed + r, advance=lambda k, fbar=fbar: prog.advance(fbar, k))  # fmt: skip
            prog.remove_task(fbar)
            save(model, f"round_{r}")
            entry = {"round": r, "driver": who, "episodes": stats["episodes"],
                     "driver_collision_rate": stats["collided"] / max(1, stats["episodes"]),
                     "decisions": int(len(allp.obs)), **losses, **validate()}  # fmt: skip
            log.append(entry)
            _write(log_path, {"settings": settings, "rounds": log})
    return log


def _write(path, data) -> None:
    import json

    from .policy import write_atomic

    write_atomic(path, lambda t: t.write_text(json.dumps(data, indent=1, default=str)))


#: The TrainConfig fields of the teacher phase: a saved round is reused only by a run with the same values.
TEACHER_FIELDS = ("init_from", "teacher_episodes", "dagger_rounds", "dagger_episodes", "teacher_search", "bc_epochs",
                  "bc_learning_rate", "regret_weight", "teacher_temperature", "gamma", "batch_size", "net_arch")  # fmt: skip
