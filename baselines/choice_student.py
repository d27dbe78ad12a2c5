#!/usr/bin/env python
"""Where a student of the planner goes wrong: a student that picks one of the planner's candidates, and what
putting it right on a few steps buys.

    python baselines/choice_student.py --out runs/choice_student          # realistic: about 12 min on 2 cores
    python baselines/choice_student.py --episodes 16 --dagger-rounds 1 --eval-episodes 8   # a quick look

The teacher is the planner that plans from what a policy observes (``--teacher``, by default
``planner:samples=32,horizon=20,fixed=1,observed=1``, docs/scoring.md). Its candidates are the same at every
step (the zero residual and 31 constant ones), so at every visited state the script records the observation
and the rollout cost of each candidate (``Planner.candidate_costs``).

1. **The student** maps the normalised observation to one logit per candidate (an MLP, ``--net-arch``, tanh).
   It is fitted to the cross-entropy to the planner's MPPI weights, plus ``--regret-weight`` times the
   expected regret of its softmax, ``sum_k p_k min(S_k - min S, 10)``. That second term prices a pick that
   collides above a near tie. The student acts with the candidate of its largest logit, so it commits to one
   side of an obstacle where a mean-squared-error student (``nsf distill``) averages the two. It is trained
   by behaviour cloning on ``--episodes`` teacher episodes, then ``--dagger-rounds`` rounds of DAgger on
   ``--dagger-episodes`` each, as in ``nsf distill``. Every fit is scored on the validation seeds. With
   ``--near-only`` the student acts only where an obstacle or free robot is near (below), the paper's
   controller elsewhere (the planner too, in the teacher round), and it is trained on those states only.
   The held-out pairs of each fit are whole episodes (one in twenty), so that its held-out figures are not
   those of the neighbouring steps it was trained on.
2. **The last student, put right** on the validation seeds, three ways; "put right" is the planner's best
   candidate (its lowest cost) instead of the student's pick:
   - *where it errs*: wherever the student's pick costs more than ``--regret`` above the best. This needs
     the planner's costs at every step, so it is an analysis, not a policy. It counts the steps that
     decide the episodes.
   - *searching near obstacles*: wherever an obstacle or free robot comes within ``--near-m`` of a robot in
     the next ``--near-s`` seconds, the sources at their observed velocities and the robots at the reference
     velocity (``observation.nearest_source_distance``),
     and the student elsewhere (not with ``--near-only``, where it would be the next row). A policy could
     run this: it needs only the observation and the model;
   - the same with the paper's controller (the zero residual) elsewhere.

It prints a table (success and collision rates, RMS centroid error, the share of steps planned) and writes it
to ``OUT/summary.json``. Training seeds start at ``--seed`` and the validation seeds are ``--seeds``, within
``[VALIDATION_SEED_START, SCORING_SEED_START)``; the scoring seeds are never used.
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
from nullspace_formation.rl.observation import nearest_source_distance
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.scenarios.family import load_any
from nullspace_formation.tools.planner import Planner, parse_planner_spec
from nullspace_formation.tools.policy import PolicySpec, make_policy
from nullspace_formation.tools.scoring import (
    SCORING_SEED_START,
    VALIDATION_SEED_START,
    SuiteEntry,
    parse_seeds,
    run_episodes,
    summarize,
)

#: a pick's regret is clipped here in the loss: one step of collision costs collision_weight / horizon = 5
REGRET_CLIP = 10.0
#: how the last student is put right: where its pick's regret exceeds --regret, or where a source is near
WHERE_IT_ERRS, NEAR_OBSTACLES = "errs", "near"
#: one episode in this many is held out of each fit
HELD_OUT_EVERY = 20


class ChoiceStudent:
    """Logits over the K candidates from the observation; ``pick(obs)`` (B,) the index of the largest."""

    def __init__(self, obs: np.ndarray, k: int, net_arch: list[int]) -> None:
        self.mean, self.scale = obs.mean(0), obs.std(0) + 1e-6
        sizes = [obs.shape[1], *net_arch]
        layers: list[th.nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [th.nn.Linear(a, b), th.nn.Tanh()]
        self.net = th.nn.Sequential(*layers, th.nn.Linear(sizes[-1], k))

    def logits(self, obs: np.ndarray) -> th.Tensor:
        """(B, K) from the observations (B, D), normalised by the statistics of the training pairs."""
        return self.net(th.as_tensor((obs - self.mean) / self.scale, dtype=th.float32))

    def pick(self, obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return self.logits(obs).argmax(1).numpy()


def fit(obs: np.ndarray, costs: np.ndarray, weights: np.ndarray, episode: np.ndarray, args):
    """A new :class:`ChoiceStudent` fitted to the pairs: observations (P, D), candidate costs (P, K), MPPI
    weights (P, K) and each pair's episode seed (P,), the training seeds counted from ``--seed``. Returns it
    and, on the held-out episodes, how often its pick is the planner's best, its mean regret (clipped at
    :data:`REGRET_CLIP`) and how often that exceeds ``--regret``."""
    student = ChoiceStudent(obs, costs.shape[1], args.net_arch)
    x = th.as_tensor((obs - student.mean) / student.scale, dtype=th.float32)
    regret = th.as_tensor(np.minimum(costs - costs.min(1, keepdims=True), REGRET_CLIP), dtype=th.float32)
    target = th.as_tensor(weights, dtype=th.float32)
    rng = np.random.default_rng(args.seed)
    out = (episode - args.seed) % HELD_OUT_EVERY == 0  # the first teacher episode is always held out
    held, train = np.flatnonzero(out), np.flatnonzero(~out)
    if held.size == 0:  # --near-only: those episodes came near nothing; hold out the first that did instead
        out = episode == episode.min()
        held, train = np.flatnonzero(out), np.flatnonzero(~out)
    if train.size == 0:
        raise SystemExit("choice_student.py: too few labelled episodes to fit and hold one out (more --episodes)")
    opt = th.optim.Adam(student.net.parameters(), lr=args.learning_rate)
    for _ in range(args.epochs):
        rng.shuffle(train)
        for i in range(0, len(train), args.batch_size):
            b = train[i : i + args.batch_size]
            logit = student.net(x[b])
            loss = -(target[b] * th.log_softmax(logit, 1)).sum(1).mean()
            loss = loss + args.regret_weight * (th.softmax(logit, 1) * regret[b]).sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with th.no_grad():
        pick = student.net(x[held]).argmax(1)
    r = regret[held].gather(1, pick[:, None])[:, 0]
    return student, {"held_out_best_pick": float((regret[held].argmin(1) == pick).float().mean()),
                     "held_out_mean_regret": float(r.mean()),
                     "held_out_regret_above": float((r > args.regret).float().mean())}  # fmt: skip


def near(obs: np.ndarray, task: FormationTask, args) -> np.ndarray:
    """(B,) whether an obstacle or free robot comes within ``--near-m`` of a robot in the next ``--near-s``
    seconds (``observation.nearest_source_distance``)."""
    return nearest_source_distance(obs, task.n, task.k_obs, args.near_s).min(1) < args.near_m


def choose(student: ChoiceStudent | None, obs: np.ndarray, task: FormationTask, args) -> np.ndarray:
    """(B,) the candidate the policy acts with: the student's pick (with ``--near-only``, only where
    :func:`near`), else candidate 0, the zero residual (the paper's controller)."""
    if student is None:
        return np.zeros(len(obs), dtype=np.int64)
    pick = student.pick(obs)
    return np.where(near(obs, task, args), pick, 0) if args.near_only else pick


def label(source, seeds: list[int], planner: Planner, task_kwargs: dict, student: ChoiceStudent | None, args,
          advance):  # fmt: skip
    """Run the episodes of ``seeds`` under the planner (``student`` None) or the student's picks (:func:`choose`;
    with ``--near-only`` the paper's controller away from obstacles); every visited state's (with
    ``--near-only``, every near state's) observation, candidate costs, MPPI weights and episode seed: (P, D),
    (P, K), (P, K), (P,)."""
    task = FormationTask(len(seeds), source, **task_kwargs)
    task.reset_envs(np.arange(len(seeds)), seeded_generators(seeds, len(seeds)))
    obs, costs, weights, episode = [], [], [], []
    for _ in range(int(task.horizon.max())):
        o = task.obs.copy()
        cand, c = planner.candidate_costs(task)
        w = planner.mppi_weights(c)
        keep = near(o, task, args) if args.near_only else np.ones(len(o), dtype=bool)
        for pairs, value in zip((obs, costs, weights, episode), (o, c, w, np.asarray(seeds)), strict=True):
            pairs.append(value[keep])
        if student is None:
            a = np.einsum("bk,ka->ba", w, cand[:, 0])
            task.step(np.where(keep[:, None], a, 0.0))
        else:
            task.step(cand[choose(student, o, task, args), 0])
        advance(1)
    return np.concatenate(obs), np.concatenate(costs), np.concatenate(weights), np.concatenate(episode)


def put_right(planner: Planner, student: ChoiceStudent | None, where: str, args, counts: list[int]):
    """``act(obs, task)``: the student's pick (the zero residual if ``student`` is None), replaced by the
    planner's best candidate where ``where`` is :data:`WHERE_IT_ERRS` (the pick's regret above ``--regret``)
    or :data:`NEAR_OBSTACLES` (a source within ``--near-m`` in ``--near-s`` s). ``counts`` gets [steps
    replaced, steps]."""

    def act(obs: np.ndarray, task: FormationTask) -> np.ndarray:
        cand, c = planner.candidate_costs(task)  # every step: it keeps the planner's tracks current
        pick = choose(student, obs, task, args)
        replace = near(obs, task, args)
        if where == WHERE_IT_ERRS:  # with --near-only, the student's own (near) steps only
            errs = c[np.arange(len(c)), pick] - c.min(1) > args.regret
            replace = errs & replace if args.near_only else errs
        counts[0] += int(replace.sum())
        counts[1] += len(replace)
        return cand[np.where(replace, c.argmin(1), pick), 0]

    return act


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="realistic")
    ap.add_argument("--teacher", default="planner:samples=32,horizon=20,fixed=1,observed=1",
                    help="a planner spec with fixed=1")  # fmt: skip
    ap.add_argument("--episodes", type=int, default=192, help="teacher episodes")
    ap.add_argument("--dagger-rounds", type=int, default=3)
    ap.add_argument("--dagger-episodes", type=int, default=128)
    ap.add_argument("--net-arch", type=int, nargs="+", default=[256, 256])
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--batch-size", type=int, default=1024)
    ap.add_argument("--learning-rate", type=float, default=1e-3)
    ap.add_argument("--regret-weight", type=float, default=1.0)
    ap.add_argument("--regret", type=float, default=1.0,
                    help=f"where it errs: a pick this far above the best (below {REGRET_CLIP}, the loss's clip)")
    ap.add_argument("--near-m", type=float, default=1.0)
    ap.add_argument("--near-s", type=float, default=2.0)
    ap.add_argument("--near-only", action="store_true",
                    help="the student acts (and is trained) only near obstacles, the paper's controller elsewhere")
    ap.add_argument("--seeds", default=f"{VALIDATION_SEED_START}:128", metavar="START:COUNT", help="validation seeds")
    ap.add_argument("--eval-episodes", type=int, default=None, help="COUNT of --seeds, shorter")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/choice_student")
    args = ap.parse_args()
    try:
        settings = parse_planner_spec(args.teacher)
    except ValueError as exc:
        ap.error(f"--teacher: {exc}")
    if not settings.fixed:
        ap.error(f"--teacher {args.teacher}: the student picks among fixed candidates; add fixed=1")
    for name in ("episodes", "dagger_episodes", "epochs", "batch_size", "eval_episodes"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("dagger_rounds", "seed", "regret_weight", "regret", "near_s"):
        if not getattr(args, name) >= 0:
            ap.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if args.regret >= REGRET_CLIP:
        ap.error(f"--regret must be below {REGRET_CLIP} (the regrets are clipped there), got {args.regret}")
    for name in ("learning_rate", "near_m"):
        if not getattr(args, name) > 0:
            ap.error(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    if min(args.net_arch) < 1:
        ap.error(f"--net-arch: layer sizes must be >= 1, got {args.net_arch}")
    if args.seed + args.episodes + args.dagger_rounds * args.dagger_episodes > VALIDATION_SEED_START:
        ap.error(f"the training seeds [seed, seed + episodes + dagger_rounds * dagger_episodes) must stay below the "
                 f"validation seeds ({VALIDATION_SEED_START})")  # fmt: skip
    try:
        start, count = parse_seeds(args.seeds, 128)
    except ValueError as exc:
        ap.error(str(exc))
    count = min(count, args.eval_episodes or count)
    if start < VALIDATION_SEED_START or start + count > SCORING_SEED_START:
        ap.error(f"--seeds {args.seeds}: validation seeds lie in [{VALIDATION_SEED_START}, {SCORING_SEED_START})")
    th.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    console = Console()
    console.print(f"{args.scenario}: the paper's controller and the planner on {count} validation episodes ...")
    source = load_any(args.scenario)
    planner = Planner(settings)
    task_kwargs = {**planner.env_kwargs(), "terminate_on_collision": False}
    entry, val = SuiteEntry(args.scenario), list(range(start, start + count))
    baseline_rows = run_episodes(entry, val, make_policy("baseline"))
    horizon = int(round(source.horizon_s / source.dt))
    rows: list[dict] = []

    def score(name: str, act, counts: list[int] | None = None, **extra) -> None:
        s = summarize(run_episodes(entry, val, PolicySpec(name, act, task_kwargs)), baseline_rows)
        rows.append({"policy": name, "success": s["success"]["policy"], "collisions": s["collided"]["policy"],
                     "rms_centroid_m": s["rms_centroid_m"]["policy"],
                     "planned": None if counts is None else counts[0] / max(counts[1], 1), **extra})  # fmt: skip
        console.print(f"{name}: success {rows[-1]['success']:.2f}, collisions {rows[-1]['collisions']:.2f}")

    rounds = [("teacher", args.episodes)] + [(f"DAgger {r + 1}", args.dagger_episodes) for r in range(args.dagger_rounds)]
    # measured on 2 cores: labelling 0.5 s per episode; a fit and its validation 0.3 min; a validation with
    # the planner 1.4 min at 128 episodes
    labelled = args.episodes + args.dagger_rounds * args.dagger_episodes
    minutes = labelled * 0.5 / 60 + len(rounds) * 0.3 + 1.4 * 4 * count / 128
    console.print(f"choice student: {len(rounds)} rounds labelled by {args.teacher}, a fit and a validation after "
                  f"each, four validations with the planner: about {minutes:.0f} min on 2 cores")  # fmt: skip
    score("paper's controller", make_policy("baseline").act)
    score("the planner (teacher)", Planner(settings), [1, 1])
    data: list[tuple[np.ndarray, ...]] = []
    student, next_seed, t0 = None, args.seed, time.time()
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console) as prog:  # fmt: skip
        for name, episodes in rounds:
            bar = prog.add_task(f"{name}: {episodes} episodes, the planner costs every candidate", total=horizon)
            seeds = list(range(next_seed, next_seed + episodes))
            next_seed += episodes
            data.append(label(source, seeds, planner, task_kwargs, student, args, lambda k, bar=bar: prog.advance(bar, k)))
            obs, costs, weights, episode = (np.concatenate(d) for d in zip(*data, strict=True))
            student, held = fit(obs, costs, weights, episode, args)
            score(f"student, {name}", lambda o, t, s=student: planner.fixed_candidates(t.action_size)[choose(s, o, t, args), 0],
                  pairs=len(obs), wall_s=time.time() - t0, **held)  # fmt: skip
    put_rights = [(f"student; best candidate where it errs (> {args.regret})", student, WHERE_IT_ERRS),
                  (f"student; best candidate near ({args.near_m} m, {args.near_s} s)", student, NEAR_OBSTACLES),
                  (f"controller; best candidate near ({args.near_m} m, {args.near_s} s)", None, NEAR_OBSTACLES)]  # fmt: skip
    if args.near_only:  # the student acts only near obstacles: put right there, it is the controller's row
        del put_rights[1]
    for name, who, where in put_rights:
        console.print(f"{name} ...")
        counts = [0, 0]
        score(name, put_right(planner, who, where, args, counts), counts)
    table = Table(title=f"choice student on {args.scenario}, validation seeds {start}:{count}")
    for col in ("policy", "success", "collisions", "RMS centroid (m)", "steps planned"):
        table.add_column(col, justify="left" if col == "policy" else "right")
    for r in rows:
        planned = "-" if r["planned"] is None else f"{r['planned']:.3f}"
        table.add_row(r["policy"], f"{r['success']:.2f}", f"{r['collisions']:.2f}", f"{r['rms_centroid_m']:.3f}", planned)
    console.print(table)
    (out / "summary.json").write_text(json.dumps({"args": vars(args), "seeds": [start, count], "rows": rows}, indent=1))
    console.print(f"written: {out / 'summary.json'}")


if __name__ == "__main__":
    main()
