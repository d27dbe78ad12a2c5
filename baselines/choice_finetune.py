#!/usr/bin/env python
"""A choice student fine-tuned on the episodes' outcome: PPO on its picks near obstacles.

    python baselines/choice_finetune.py --out runs/choice_finetune                  # realistic: about 30 min
    python baselines/choice_finetune.py --iterations 2 --envs 32 --eval-episodes 16 --out runs/quick  # a look

A student of the planner (``baselines/choice_student.py``) imitates its picks, and the imitation stalls: it
picks the planner's best candidate at under half of the held-out near-obstacle states. This script starts from
such a student (``--student``, by default the committed ``baselines/choice_realistic``) and improves what is
scored instead of what the planner would do. Its picks are a categorical policy over the same candidate table,
acting at the same steps (where the student's near gate is open; the paper's controller elsewhere):

- **Rollouts**: ``--envs`` training episodes per iteration (new seeds from ``--seed``, below the validation
  seeds), each pick sampled from the softmax of the student's logits over ``--temperature``. With
  ``--replay-share S`` up to ``floor(S * --envs)`` of them re-run training seeds that collided in their last
  rollout (the newest ``REPLAY_POOL * --envs`` such seeds are kept; fresh seeds fill the rest), so that more
  of each batch is spent where the picks decide; the sampled rates shown and saved count the fresh seeds only.
- **Reward** (per environment step, the scorer's success and collision): ``-1`` at the step an episode first
  collides; ``+1`` at its last step if it succeeded (no collision, the last ``SUCCESS_WINDOW_S`` within
  ``SUCCESS_TOL_M``); and ``-(--track-weight)`` times the mean over that window of ``(centroid error^2 +
  shape distance error^2) / SUCCESS_TOL_M^2``, each capped at ``TRACK_CAP``: a graded form of the success test;
  at every step ``-(--proximity-weight) * clip(1 - clearance / --proximity-m, 0, 1)``, a warning before a
  collision that makes the signal denser (collisions are one event per episode at most); and at every step
  ``-(--track-step-weight)`` times the same capped tracking terms at that step (0 by default).
  The success and window terms are paid at the last step, so with ``--gamma 0.98`` (a horizon of about 5 s)
  they reach the picks of the last 10 s or so only: what the picks mostly learn is the collision and
  clearance terms, and the tracking they give up for it is not priced unless ``--track-step-weight`` is.
- **Credit**: GAE (``--gamma`` per step, ``--gae-lambda``) over every step of the episode, with a learned value
  of the observation and the elapsed time (a new MLP, fitted on every step, picks or not); the policy's loss
  takes the advantages at the picks only.
- **Update**: the clipped PPO objective over the picks (``--clip``, ``--ppo-epochs``, an entropy bonus
  ``--entropy``), the actor's learning rate small (``--learning-rate``) because it starts from a good policy;
  the first ``--critic-warmup`` iterations fit the value only.

Every ``--eval-every`` iterations the greedy policy (the largest logit, as ``nsf score`` acts) is scored on the
validation seeds ``--seeds``; the one with the largest success minus collisions there is saved as
``OUT/choice_finetuned.npz`` (a choice policy, the student's gate and sidecar kwargs: ``nsf score --policy
OUT/choice_finetuned.npz`` scores it), each scored one under ``OUT/iterations/``. It prints a table of the
validations and writes it to ``OUT/summary.json``. The scoring seeds are never used.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.scenarios.family import load_any
from nullspace_formation.tools.choice_policy import ChoicePolicy
from nullspace_formation.tools.policy import (
    PolicySpec,
    acting_kwargs,
    make_policy,
    read_choice_policy,
    save_choice_policy,
)
from nullspace_formation.tools.scoring import (
    SUCCESS_TOL_M,
    SUCCESS_WINDOW_S,
    VALIDATION_SEED_START,
    SuiteEntry,
    parse_validation_seeds,
    run_episodes,
    summarize,
)

#: the policy saved in OUT: the best greedy validation
FINETUNED = "choice_finetuned.npz"
#: each tracking term of the reward, (error / SUCCESS_TOL_M)^2, is capped here (an RMS of twice the tolerance),
#: so that a formation far off its reference (after a collision) does not swamp the returns
TRACK_CAP = 4.0
#: --replay-share draws from the newest REPLAY_POOL * --envs training seeds whose last rollout collided
REPLAY_POOL = 4


def actor_of(student: ChoicePolicy) -> th.nn.Sequential:
    """The student's MLP in torch (float32, trainable): normalised observation (B, D) to logits (B, K)."""
    mods: list[th.nn.Module] = []
    for i, (w, b) in enumerate(student.layers):
        lin = th.nn.Linear(*w.shape)
        with th.no_grad():
            lin.weight.copy_(th.as_tensor(w.T))
            lin.bias.copy_(th.as_tensor(b))
        mods += [lin] + ([th.nn.Tanh()] if i < len(student.layers) - 1 else [])
    return th.nn.Sequential(*mods)


def policy_of(actor: th.nn.Sequential, student: ChoicePolicy) -> ChoicePolicy:
    """The greedy choice policy of ``actor``, with the student's normalisation, candidates and gate (float64)."""
    layers = [(m.weight.detach().double().numpy().T.copy(), m.bias.detach().double().numpy().copy())
              for m in actor if isinstance(m, th.nn.Linear)]  # fmt: skip
    return ChoicePolicy(student.obs_mean, student.obs_scale, layers, student.candidates, student.gate)


def critic_of(d: int, hidden: list[int]) -> th.nn.Sequential:
    """A value MLP of the normalised observation and the elapsed fraction of the episode: (B, D + 1) to (B, 1)."""
    sizes = [d + 1, *hidden]
    mods: list[th.nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        mods += [th.nn.Linear(a, b), th.nn.Tanh()]
    return th.nn.Sequential(*mods, th.nn.Linear(sizes[-1], 1))


def rollout(source, seeds: list[int], task_kwargs: dict, student: ChoicePolicy, actor: th.nn.Module, args,
            advance) -> dict[str, np.ndarray]:  # fmt: skip
    """Run the episodes of ``seeds`` (B) over their T steps with sampled picks where the gate is open (the zero
    residual elsewhere). Returns, per environment and step, the normalised observation (B, T, D), the elapsed
    fraction (B, T), the pick (B, T; -1 where the gate was shut), its log-prob (B, T) and the reward (B, T);
    and each episode's ``collided`` and ``success`` (B,)."""
    task = FormationTask(len(seeds), source, **task_kwargs)
    task.reset_envs(np.arange(len(seeds)), seeded_generators(seeds, len(seeds)))
    b, n, steps = task.num_envs, task.n, int(task.horizon.max())
    window = max(1, int(round(SUCCESS_WINDOW_S / task.dt)))
    out = {"x": np.zeros((b, steps, student.observation_size), dtype=np.float32), "t": np.zeros((b, steps)),
           "a": np.full((b, steps), -1), "logp": np.zeros((b, steps)), "reward": np.zeros((b, steps))}  # fmt: skip
    collided = np.zeros(b, dtype=bool)
    tail = np.zeros((b, 2))  # the window's sums of centroid and shape-distance errors squared
    for k in range(steps):
        obs = task.obs
        x = ((obs - student.obs_mean) / student.obs_scale).astype(np.float32)
        out["x"][:, k], out["t"][:, k] = x, task.elapsed / steps
        gate = np.flatnonzero(student.gate.open(obs, task)) if student.gate is not None else np.arange(b)
        act = np.zeros((b, task.action_size))
        if gate.size:
            with th.no_grad():
                dist = th.distributions.Categorical(logits=actor(th.as_tensor(x[gate])) / args.temperature)
                pick = dist.sample()
                out["logp"][gate, k] = dist.log_prob(pick).numpy()
            out["a"][gate, k] = pick.numpy()
            act[gate] = student.candidates[pick.numpy()]
        task.step(act)
        ev = task.ev
        out["reward"][ev.collision & ~collided, k] -= 1.0
        out["reward"][:, k] -= args.proximity_weight * np.clip(1.0 - ev.clearance / args.proximity_m, 0.0, 1.0)
        collided |= ev.collision
        errors = np.stack([ev.qp_err[:, 0] ** 2 + ev.qp_err[:, 1] ** 2, (ev.qf_err[:, : n - 1] ** 2).mean(axis=1)], 1)
        out["reward"][:, k] -= args.track_step_weight * np.minimum(errors / SUCCESS_TOL_M**2, TRACK_CAP).sum(axis=1)
        if k >= steps - window:
            tail += errors
        advance(1)
    rms = np.sqrt(tail / window)
    success = ~collided & (rms < SUCCESS_TOL_M).all(axis=1)
    out["reward"][:, -1] += success - args.track_weight * np.minimum((rms / SUCCESS_TOL_M) ** 2, TRACK_CAP).sum(axis=1)
    out["collided"], out["success"] = collided, success
    return out


def draw_seeds(pool: list[int], next_seed: int, envs: int, replay_share: float) -> tuple[list[int], int]:
    """An iteration's ``envs`` training seeds: the newest ``floor(replay_share * envs)`` of ``pool`` (seeds whose
    last rollout collided, the newest last; taken out of it), then fresh ones from ``next_seed``. Returns the
    seeds and the next fresh seed."""
    take = min(len(pool), int(replay_share * envs))
    replay = pool[len(pool) - take :]
    del pool[len(pool) - take :]
    return replay + list(range(next_seed, next_seed + envs - take)), next_seed + envs - take


def remember_collided(pool: list[int], seeds: list[int], collided: np.ndarray, size: int) -> None:
    """Add the ``seeds`` whose rollout ``collided`` (B,) to ``pool``, the newest last; keep its newest ``size``."""
    pool += [s for s, c in zip(seeds, collided, strict=True) if c]
    del pool[: max(len(pool) - size, 0)]


def advantages(critic: th.nn.Module, data: dict[str, np.ndarray], args) -> tuple[np.ndarray, np.ndarray]:
    """GAE(``--gamma``, ``--gae-lambda``) over every step of :func:`rollout`'s episodes, the value 0 after the
    last (the horizon is the episode's end): the advantages and the value targets, (B, T) each."""
    b, steps, d = data["x"].shape
    with th.no_grad():
        value = critic(th.as_tensor(critic_input(data["x"].reshape(-1, d), data["t"].reshape(-1))))[:, 0]
    value = value.numpy().reshape(b, steps)
    adv = np.zeros((b, steps))
    acc, after = np.zeros(b), np.zeros(b)
    for k in range(steps - 1, -1, -1):
        delta = data["reward"][:, k] + args.gamma * after - value[:, k]
        acc = delta + args.gamma * args.gae_lambda * acc
        adv[:, k], after = acc, value[:, k]
    return adv, adv + value


def critic_input(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(P, D + 1): the normalised observations (P, D) and the elapsed fractions (P,)."""
    return np.concatenate([x, t[:, None].astype(np.float32)], axis=1)


def update(actor: th.nn.Module, critic: th.nn.Module, opts: tuple, data: dict[str, np.ndarray], args,
           actor_too: bool, rng: np.random.Generator) -> dict[str, float]:  # fmt: skip
    """The critic's regression to the GAE value targets at every step, and (``actor_too``) the clipped PPO step
    on the picks (the steps with an open gate), their advantages normalised."""
    adv, target = advantages(critic, data, args)
    d = data["x"].shape[2]
    xt = th.as_tensor(critic_input(data["x"].reshape(-1, d), data["t"].reshape(-1)))
    target = th.as_tensor(target.reshape(-1), dtype=th.float32)
    picked = np.flatnonzero(data["a"].reshape(-1) >= 0)
    x = th.as_tensor(data["x"].reshape(-1, d)[picked])
    a = th.as_tensor(data["a"].reshape(-1)[picked], dtype=th.int64)
    logp_old = th.as_tensor(data["logp"].reshape(-1)[picked], dtype=th.float32)
    adv = adv.reshape(-1)[picked]
    adv = th.as_tensor((adv - adv.mean()) / (adv.std() + 1e-8), dtype=th.float32)
    stats = {"value_loss": 0.0, "clip_fraction": 0.0, "entropy": 0.0}
    counts = [0, 0]
    for _ in range(args.ppo_epochs):
        order = rng.permutation(len(xt))
        for i in range(0, len(order), args.critic_batch_size):
            idx = th.as_tensor(order[i : i + args.critic_batch_size])
            value_loss = ((critic(xt[idx])[:, 0] - target[idx]) ** 2).mean()
            opts[1].zero_grad()
            value_loss.backward()
            opts[1].step()
            stats["value_loss"] += value_loss.item()
            counts[0] += 1
        if not actor_too:
            continue
        order = rng.permutation(len(x))
        for i in range(0, len(order), args.batch_size):
            idx = th.as_tensor(order[i : i + args.batch_size])
            dist = th.distributions.Categorical(logits=actor(x[idx]) / args.temperature)
            ratio = th.exp(dist.log_prob(a[idx]) - logp_old[idx])
            gain = th.min(ratio * adv[idx], th.clamp(ratio, 1 - args.clip, 1 + args.clip) * adv[idx])
            entropy = dist.entropy().mean()
            loss = -gain.mean() - args.entropy * entropy
            opts[0].zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(actor.parameters(), 0.5)
            opts[0].step()
            stats["clip_fraction"] += ((ratio - 1).abs() > args.clip).float().mean().item()
            stats["entropy"] += entropy.item()
            counts[1] += 1
    return {"value_loss": stats["value_loss"] / max(counts[0], 1), "clip_fraction": stats["clip_fraction"] / max(counts[1], 1),
            "entropy": stats["entropy"] / max(counts[1], 1)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--student", default="baselines/choice_realistic/choice_realistic.npz",
                    help="a choice policy (NAME.npz) to start from")  # fmt: skip
    ap.add_argument("--scenario", default="realistic")
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--envs", type=int, default=256, help="training episodes per iteration")
    ap.add_argument("--temperature", type=float, default=0.5, help="the picks are sampled from softmax(logits / T)")
    ap.add_argument("--gamma", type=float, default=0.98, help="discount per environment step (0.1 s)")
    ap.add_argument("--gae-lambda", type=float, default=0.95)
    ap.add_argument("--track-weight", type=float, default=0.25)
    ap.add_argument("--track-step-weight", type=float, default=0.0, help="the tracking terms at every step")
    ap.add_argument("--proximity-weight", type=float, default=0.05, help="per step, at zero clearance")
    ap.add_argument("--proximity-m", type=float, default=0.3, help="clearance (m) below which it is paid")
    ap.add_argument("--learning-rate", type=float, default=1e-4, help="the actor's")
    ap.add_argument("--critic-learning-rate", type=float, default=1e-3)
    ap.add_argument("--critic-arch", type=int, nargs="+", default=[256, 256])
    ap.add_argument("--critic-warmup", type=int, default=3, help="iterations that fit the value only")
    ap.add_argument("--ppo-epochs", type=int, default=4)
    ap.add_argument("--batch-size", type=int, default=2048)
    ap.add_argument("--critic-batch-size", type=int, default=8192, help="the value is fitted at every step")
    ap.add_argument("--clip", type=float, default=0.2)
    ap.add_argument("--entropy", type=float, default=1e-3)
    ap.add_argument("--replay-share", type=float, default=0.0,
                    help="share of each iteration's episodes re-run from training seeds that collided before")  # fmt: skip
    ap.add_argument("--eval-every", type=int, default=10)
    ap.add_argument("--seeds", default=f"{VALIDATION_SEED_START}:256", metavar="START:COUNT", help="validation seeds")
    ap.add_argument("--eval-episodes", type=int, default=None, help="COUNT of --seeds, shorter")
    ap.add_argument("--seed", type=int, default=100_000, help="the first training seed")
    ap.add_argument("--out", default="runs/choice_finetune")
    args = ap.parse_args()
    for name in ("iterations", "envs", "ppo_epochs", "batch_size", "eval_every", "eval_episodes", "learning_rate",
                 "critic_learning_rate", "clip", "temperature", "critic_batch_size", "proximity_m"):  # fmt: skip
        v = getattr(args, name)
        if v is not None and not v > 0:
            ap.error(f"--{name.replace('_', '-')} must be > 0, got {v}")
    for name in ("critic_warmup", "seed", "track_weight", "entropy", "proximity_weight", "track_step_weight"):
        if not getattr(args, name) >= 0:
            ap.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if not 0 <= args.replay_share < 1:
        ap.error(f"--replay-share must be in [0, 1), got {args.replay_share}")
    for name in ("gamma", "gae_lambda"):
        if not 0 < getattr(args, name) <= 1:
            ap.error(f"--{name.replace('_', '-')} must be in (0, 1], got {getattr(args, name)}")
    if min(args.critic_arch) < 1:
        ap.error(f"--critic-arch: layer sizes must be >= 1, got {args.critic_arch}")
    if args.seed + args.iterations * args.envs > VALIDATION_SEED_START:
        ap.error(f"the training seeds (--seed to the last iteration's) must stay below the validation seeds "
                 f"({VALIDATION_SEED_START})")  # fmt: skip
    try:
        start, count = parse_validation_seeds(args.seeds, 256, args.eval_episodes)
    except ValueError as exc:
        ap.error(str(exc))
    try:
        student, meta = read_choice_policy(args.student)
    except (OSError, ValueError) as exc:
        ap.error(f"--student: {exc}")
    try:
        source = load_any(args.scenario)
    except (OSError, ValueError, KeyError) as exc:
        ap.error(f"--scenario {args.scenario}: {exc}")
    env_kwargs = acting_kwargs(meta["env_kwargs"])
    task_kwargs = {**env_kwargs, "terminate_on_collision": False}
    probe = FormationTask(1, source, **task_kwargs)
    if (probe.observation_size, probe.action_size) != (student.observation_size, student.action_size):
        ap.error(f"--student {args.student} observes {student.observation_size} values and acts on "
                 f"{student.action_size}; --scenario {args.scenario} gives {probe.observation_size} and takes "
                 f"{probe.action_size} (another N?)")  # fmt: skip
    th.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    console = Console()
    entry, val = SuiteEntry(args.scenario), list(range(start, start + count))
    console.print(f"{args.scenario}: the paper's controller on {count} validation episodes ...")
    baseline_rows = run_episodes(entry, val, make_policy("baseline"))
    rows: list[dict] = []

    def validate(name: str, policy: ChoicePolicy, **extra) -> dict:
        s = summarize(run_episodes(entry, val, PolicySpec(name, policy, task_kwargs)), baseline_rows)
        rows.append({"policy": name, "success": s["success"]["policy"], "collisions": s["collided"]["policy"],
                     "rms_centroid_m": s["rms_centroid_m"]["policy"], **extra})  # fmt: skip
        rows[-1]["selection_score"] = rows[-1]["success"] - rows[-1]["collisions"]
        console.print(f"{name}: success {rows[-1]['success']:.2f}, collisions {rows[-1]['collisions']:.2f}")
        return rows[-1]

    rows.append({"policy": "paper's controller", "success": float(np.mean([r["success"] for r in baseline_rows])),
                 "collisions": float(np.mean([r["collided"] for r in baseline_rows])),
                 "rms_centroid_m": float(np.mean([r["rms_centroid_m"] for r in baseline_rows]))})  # fmt: skip
    best = validate("student (start)", student, iteration=0)
    best["selected"] = True
    save_choice_policy(student, out / FINETUNED, env_kwargs, {"trained": f"{args.student}, not fine-tuned"})
    actor, critic = actor_of(student), critic_of(student.observation_size, args.critic_arch)
    opts = (th.optim.Adam(actor.parameters(), lr=args.learning_rate),
            th.optim.Adam(critic.parameters(), lr=args.critic_learning_rate))  # fmt: skip
    steps = int(round(source.horizon_s / source.dt))
    # measured on 2 cores (realistic, 500 steps): 0.02 s per training episode with its update, 0.012 s per
    # validation episode
    minutes = (args.iterations * args.envs * 0.02 + args.iterations / args.eval_every * count * 0.012) / 60
    console.print(f"fine-tuning: {args.iterations} iterations of {args.envs} episodes ({steps} steps each), a "
                  f"validation every {args.eval_every}: about {minutes:.0f} min on 2 cores")  # fmt: skip
    next_seed, t0 = args.seed, time.time()
    collided_seeds: list[int] = []  # training seeds whose last rollout collided, the newest last
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console) as prog:  # fmt: skip
        overall = prog.add_task("fine-tuning", total=args.iterations)
        episode = prog.add_task(f"iteration 1: {args.envs} episodes", total=steps)
        for it in range(1, args.iterations + 1):
            prog.reset(episode, description=f"iteration {it}: {args.envs} episodes")
            seeds, fresh_from = draw_seeds(collided_seeds, next_seed, args.envs, args.replay_share)
            fresh, next_seed = np.asarray(seeds) >= next_seed, fresh_from  # replayed seeds are older
            data = rollout(source, seeds, task_kwargs, student, actor, args, lambda k: prog.advance(episode, k))
            stats = update(actor, critic, opts, data, args, it > args.critic_warmup, rng)
            remember_collided(collided_seeds, seeds, data["collided"], REPLAY_POOL * args.envs)
            sampled_success, sampled_collisions = data["success"][fresh].mean(), data["collided"][fresh].mean()
            prog.update(overall, advance=1, description=f"fine-tuning, last sampled: success {sampled_success:.2f}, "
                        f"collisions {sampled_collisions:.2f}, {int((data['a'] >= 0).sum())} picks")  # fmt: skip
            if it % args.eval_every == 0 or it == args.iterations:
                policy = policy_of(actor, student)
                row = validate(f"iteration {it}", policy, iteration=it, wall_s=time.time() - t0,
                               sampled_success=float(sampled_success), sampled_collisions=float(sampled_collisions),
                               **stats)  # fmt: skip
                extra = {"trained": f"{args.student}, fine-tuned {it} iterations"}
                save_choice_policy(policy, out / "iterations" / f"{it}.npz", env_kwargs, extra)
                if row["selection_score"] > best["selection_score"]:
                    best["selected"], row["selected"], best = False, True, row
                    save_choice_policy(policy, out / FINETUNED, env_kwargs, extra)
    table = Table(title=f"choice student fine-tuned on {args.scenario}, validation seeds {start}:{count}")
    for col in ("policy", "success", "collisions", "RMS centroid (m)", "selected"):
        table.add_column(col, justify="left" if col == "policy" else "right")
    for r in rows:
        table.add_row(r["policy"], f"{r['success']:.2f}", f"{r['collisions']:.2f}", f"{r['rms_centroid_m']:.3f}",
                      "yes" if r.get("selected") else "")  # fmt: skip
    console.print(table)
    (out / "summary.json").write_text(json.dumps({"args": vars(args), "seeds": [start, count], "rows": rows,
                                                  "selected": best["policy"]}, indent=1))  # fmt: skip
    console.print(f"selected: {best['policy']} -> {out / FINETUNED}; score it with nsf score --policy "
                  f"{out / FINETUNED} --suite {args.scenario}")  # fmt: skip


if __name__ == "__main__":
    main()
