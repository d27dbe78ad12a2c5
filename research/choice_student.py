#!/usr/bin/env python
"""Where a student of the planner goes wrong: a student that picks one of the planner's candidates, and what
putting it right on a few steps buys.

    python research/choice_student.py --out runs/choice_student          # realistic: about 12 min on 2 cores
    python research/choice_student.py --episodes 16 --dagger-rounds 1 --eval-episodes 8   # a quick look
    python research/choice_student.py --resume runs/choice_student/pairs.npz --dagger-rounds 0 --epochs 40 --no-planner-rows --out runs/refit

The teacher is the planner that plans from what a policy observes (``--teacher``, by default
``planner:samples=32,horizon=20,fixed=1,observed=1``, docs/scoring.md). Its candidates are the same at every
step (the zero residual and 31 constant ones), so at every visited state the script records the observation
and the rollout cost of each candidate (``Planner.candidate_costs``).

1. **The student** maps the normalised observation to one logit per candidate (an MLP, ``--net-arch``, tanh).
   It is fitted to the cross-entropy to the planner's MPPI weights, plus ``--regret-weight`` times the
   expected regret of its softmax, ``sum_k p_k min(S_k - min S, 10)``. That second term prices a pick that
   collides above a near tie. The student acts with the candidate of its largest logit, so it commits to one
   side of an obstacle where a mean-squared-error student (``nsf distill``) averages the two. With
   ``--ensemble M`` it is M such MLPs, acting on the mean of their logits (saved as one MLP M times as wide:
   ``mean_of``). It is trained by behaviour cloning on ``--episodes`` teacher episodes, then
   ``--dagger-rounds`` rounds of DAgger on ``--dagger-episodes`` each, as in ``nsf distill``. Every fit is
   scored on the validation seeds. With ``--near-only`` the student acts only where an obstacle or free
   robot is near (below), the paper's controller elsewhere (the planner too, in the teacher round), and it
   is trained on those states only.
   The held-out pairs of each fit are whole episodes (one in twenty), so that its held-out figures are not
   those of the neighbouring steps it was trained on.
2. **The selected student, put right** (the round's student with the largest success minus collisions on the
   validation seeds, below) on the validation seeds, three ways; "put right" is the planner's best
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

**What it saves.** ``OUT/students/ROUND.npz`` (with its sidecar ``.json``) is each round's student, and
``OUT/choice_student.npz`` the one with the largest success minus collisions on the validation seeds; ``nsf score --policy OUT/choice_student.npz`` scores
it (a choice policy: ``tools/choice_policy.py``, docs/scoring.md). ``OUT/pairs.npz`` keeps every labelled pair
and the next training seed: ``--resume OUT/pairs.npz`` fits on them and goes on with ``--dagger-rounds`` more
rounds (0: only a new fit, e.g. with another ``--net-arch``), labelling costs 0.5 s per episode that a refit
does not pay again. ``--no-planner-rows`` skips the validations with the planner (its row and the put-right
rows).
"""

from __future__ import annotations

import argparse
import json
import time
import zipfile
from pathlib import Path

import numpy as np
import torch as th
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from nullspace_formation.frontends.env import seeded_generators
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.scenarios.family import load_any
from nullspace_formation.tools.choice_policy import ChoicePolicy, NearGate
from nullspace_formation.tools.planner import Planner, parse_planner_spec
from nullspace_formation.tools.policy import (
    PolicySpec,
    acting_kwargs,
    make_policy,
    read_choice_policy,
    save_choice_policy,
    write_atomic,
)
from nullspace_formation.tools.scoring import (
    VALIDATION_SEED_START,
    SuiteEntry,
    parse_validation_seeds,
    run_episodes,
    summarize,
)
from nullspace_formation.tools.training import check_controller_fields

#: a pick's regret is clipped here in the loss: one step of collision costs collision_weight / horizon = 5
REGRET_CLIP = 10.0
#: how the selected student is put right: where its pick's regret exceeds --regret, or where a source is near
WHERE_IT_ERRS, NEAR_OBSTACLES = "errs", "near"
#: one episode in this many is held out of each fit
HELD_OUT_EVERY = 20
#: the student saved in OUT (the best on the validation seeds), and the arrays of OUT/pairs.npz
STUDENT, PAIRS = "choice_student.npz", ("obs", "costs", "weights", "episode")
#: the settings the pairs depend on: --resume takes pairs labelled with the same
RESUME_SAME = ("scenario", "teacher", "near_only", "near_m", "near_s", "obstacle_track", "seed")


def fit(obs: np.ndarray, costs: np.ndarray, weights: np.ndarray, episode: np.ndarray, candidates: np.ndarray, args,
        advance):  # fmt: skip
    """A new student (:class:`ChoicePolicy`) fitted to the pairs: observations (P, D), candidate costs (P, K),
    MPPI weights (P, K) and each pair's episode seed (P,), the training seeds counted from ``--seed``; it acts
    with ``candidates`` (K, 2N); ``advance(1)`` after each epoch of each member. Returns it and, on the
    held-out episodes, how often its pick is the planner's best, its mean regret (clipped at
    :data:`REGRET_CLIP`) and how often that exceeds ``--regret``."""
    mean, scale = obs.mean(0, dtype=np.float64), obs.std(0, dtype=np.float64) + 1e-6
    x = th.as_tensor((obs - mean) / scale, dtype=th.float32)
    regret = np.minimum(costs - costs.min(1, keepdims=True), REGRET_CLIP)
    out = (episode - args.seed) % HELD_OUT_EVERY == 0  # the first teacher episode is always held out
    held, train = np.flatnonzero(out), np.flatnonzero(~out)
    if held.size == 0:  # --near-only: those episodes came near nothing; hold out the first that did instead
        out = episode == episode.min()
        held, train = np.flatnonzero(out), np.flatnonzero(~out)
    if train.size == 0:
        raise SystemExit("choice_student.py: too few labelled episodes to fit and hold one out (more --episodes)")
    members = []
    for j in range(args.ensemble):
        net = fit_one(x, th.as_tensor(regret, dtype=th.float32), th.as_tensor(weights, dtype=th.float32), train,
                      costs.shape[1], args, np.random.default_rng(args.seed + j), advance)  # fmt: skip
        members.append([(m.weight.detach().double().numpy().T.copy(), m.bias.detach().double().numpy())
                        for m in net if isinstance(m, th.nn.Linear)])  # fmt: skip
    layers = members[0] if len(members) == 1 else mean_of(members)
    student = ChoicePolicy(mean, scale, layers, candidates, NearGate(args.near_m, args.near_s) if args.near_only else None)
    pick = student.logits(obs[held]).argmax(1)
    r = regret[held, pick]
    return student, {"held_out_best_pick": float((regret[held].argmin(1) == pick).mean()),
                     "held_out_mean_regret": float(r.mean()),
                     "held_out_regret_above": float((r > args.regret).mean())}  # fmt: skip


def mean_of(members: list[list[tuple[np.ndarray, np.ndarray]]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """One MLP whose logits are the mean of the logits of M MLPs of one architecture (``members``, each a list
    of layers): their hidden layers side by side (the first layer's weights joined by columns, the later ones
    block-diagonal), the last layer's weights stacked by rows and divided by M. Exact, as tanh acts on each
    unit alone."""
    m, depth = len(members), len(members[0])
    out = []
    for i in range(depth):
        ws, bs = [layer[i][0] for layer in members], [layer[i][1] for layer in members]
        if i == 0 and depth > 1:
            w, b = np.concatenate(ws, axis=1), np.concatenate(bs)
        elif i < depth - 1:
            w = np.zeros((sum(x.shape[0] for x in ws), sum(x.shape[1] for x in ws)))
            r = c = 0
            for x in ws:
                w[r : r + x.shape[0], c : c + x.shape[1]] = x
                r, c = r + x.shape[0], c + x.shape[1]
            b = np.concatenate(bs)
        else:
            w = np.concatenate(ws, axis=0) / m if depth > 1 else sum(ws) / m
            b = sum(bs) / m
        out.append((w, b))
    return out


def fit_one(x: th.Tensor, regret: th.Tensor, target: th.Tensor, train: np.ndarray, k: int, args, rng,
            advance) -> th.nn.Module:  # fmt: skip
    """One MLP (``--net-arch``, tanh) of K logits fitted on the rows ``train`` of the normalised observations
    ``x`` (P, D): cross-entropy to the MPPI weights ``target`` (P, K) plus ``--regret-weight`` times the
    expected clipped ``regret`` (P, K) of its softmax."""
    sizes = [x.shape[1], *args.net_arch]
    layers: list[th.nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [th.nn.Linear(a, b), th.nn.Tanh()]
    net = th.nn.Sequential(*layers, th.nn.Linear(sizes[-1], k))
    opt = th.optim.Adam(net.parameters(), lr=args.learning_rate)
    train = train.copy()
    for _ in range(args.epochs):
        rng.shuffle(train)
        for i in range(0, len(train), args.batch_size):
            b = train[i : i + args.batch_size]
            logit = net(x[b])
            loss = -(target[b] * th.log_softmax(logit, 1)).sum(1).mean()
            loss = loss + args.regret_weight * (th.softmax(logit, 1) * regret[b]).sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        advance(1)
    return net


def choose(student: ChoicePolicy | None, obs: np.ndarray, task: FormationTask) -> np.ndarray:
    """(B,) the candidate the policy acts with: the student's pick (with ``--near-only``, only where an obstacle
    is near: its gate), else candidate 0, the zero residual (the paper's controller)."""
    if student is None:
        return np.zeros(len(obs), dtype=np.int64)
    return np.maximum(student.pick(obs, task), 0)  # -1, the shut gate, is the zero residual


def label(source, seeds: list[int], planner: Planner, task_kwargs: dict, student: ChoicePolicy | None, args,
          advance):  # fmt: skip
    """Run the episodes of ``seeds`` under the planner (``student`` None) or the student's picks (:func:`choose`;
    with ``--near-only`` the paper's controller away from obstacles); every visited state's (with
    ``--near-only``, every near state's: :class:`NearGate`) observation, candidate costs, MPPI weights and
    episode seed: (P, D), (P, K), (P, K), (P,)."""
    gate = NearGate(args.near_m, args.near_s)
    task = FormationTask(len(seeds), source, **task_kwargs)
    task.reset_envs(np.arange(len(seeds)), seeded_generators(seeds, len(seeds)))
    obs, costs, weights, episode = [], [], [], []
    for _ in range(int(task.horizon.max())):
        o = task.obs.copy()
        cand, c = planner.candidate_costs(task)
        w = planner.mppi_weights(c)
        keep = gate.open(o, task) if args.near_only else np.ones(len(o), dtype=bool)
        for pairs, value in zip((obs, costs, weights), (o, c, w), strict=True):
            pairs.append(value[keep].astype(np.float32))  # as OUT/pairs.npz keeps them
        episode.append(np.asarray(seeds)[keep])
        if student is None:
            a = np.einsum("bk,ka->ba", w, cand[:, 0])
            task.step(np.where(keep[:, None], a, 0.0))
        else:
            task.step(cand[choose(student, o, task), 0])
        advance(1)
    return np.concatenate(obs), np.concatenate(costs), np.concatenate(weights), np.concatenate(episode)


def put_right(planner: Planner, student: ChoicePolicy | None, where: str, args, counts: list[int]):
    """``act(obs, task)``: the student's pick (the zero residual if ``student`` is None), replaced by the
    planner's best candidate where ``where`` is :data:`WHERE_IT_ERRS` (the pick's regret above ``--regret``)
    or :data:`NEAR_OBSTACLES` (a source within ``--near-m`` in ``--near-s`` s). ``counts`` gets [steps
    replaced, steps]."""
    gate = NearGate(args.near_m, args.near_s)

    def act(obs: np.ndarray, task: FormationTask) -> np.ndarray:
        cand, c = planner.candidate_costs(task)  # every step: it keeps the planner's tracks current
        pick = choose(student, obs, task)
        replace = gate.open(obs, task)
        if where == WHERE_IT_ERRS:  # with --near-only, the student's own (near) steps only
            errs = c[np.arange(len(c)), pick] - c.min(1) > args.regret
            replace = errs & replace if args.near_only else errs
        counts[0] += int(replace.sum())
        counts[1] += len(replace)
        return cand[np.where(replace, c.argmin(1), pick), 0]

    return act


def keep_if_best(student: ChoicePolicy, row: dict, rows: list[dict], out: Path, env_kwargs: dict) -> None:
    """Save ``student`` as ``OUT/`` :data:`STUDENT` if its validation ``row`` has the largest success minus
    collisions of the students in ``rows`` (model selection on the validation seeds only); mark the row."""
    row["selection_score"] = row["success"] - row["collisions"]
    name = row["policy"].removeprefix("student, ").replace(" ", "_").lower()
    save_choice_policy(student, out / "students" / f"{name}.npz", acting_kwargs(env_kwargs), {"trained": row["policy"]})
    best = [r for r in rows if r.get("selected")]
    if best and best[0]["selection_score"] >= row["selection_score"]:
        return
    for r in best:
        r["selected"] = False
    row["selected"] = True
    save_choice_policy(student, out / STUDENT, acting_kwargs(env_kwargs), {"trained": row["policy"]})


def save_pairs(path: Path, pairs: tuple[np.ndarray, ...], next_seed: int, args) -> None:
    """The labelled pairs (observations, candidate costs, MPPI weights, episode seeds), the next training seed
    and the settings they depend on, for ``--resume``; atomically."""
    same = {k: getattr(args, k) for k in RESUME_SAME}

    def write(t: Path) -> None:
        with open(t, "wb") as f:
            np.savez(f, **dict(zip(PAIRS, pairs, strict=True)), next_seed=next_seed, settings=json.dumps(same))

    write_atomic(path, write)


def load_pairs(path: Path, args) -> tuple[tuple[np.ndarray, ...], int]:
    """The pairs and next seed :func:`save_pairs` wrote; settings other than this run's are an error."""
    with np.load(path, allow_pickle=False) as f:  # a .npy renamed .npz loads as an array: TypeError here
        same = json.loads(str(f["settings"]))
        differ = {k: (same.get(k), getattr(args, k)) for k in RESUME_SAME if same.get(k) != getattr(args, k)}
        if differ:
            raise ValueError("labelled with other settings (saved, given): "
                             + ", ".join(f"--{k.replace('_', '-')} {v[0]!r}, {v[1]!r}" for k, v in differ.items()))
        pairs = tuple(f[k] for k in PAIRS)
        if len({len(a) for a in pairs}) != 1:
            raise ValueError(f"its arrays {PAIRS} differ in length")
        return pairs, int(f["next_seed"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="realistic")
    ap.add_argument("--teacher", default="planner:samples=32,horizon=20,fixed=1,observed=1",
                    help="a planner spec with fixed=1")  # fmt: skip
    ap.add_argument("--episodes", type=int, default=192, help="teacher episodes")
    ap.add_argument("--dagger-rounds", type=int, default=3)
    ap.add_argument("--dagger-episodes", type=int, default=128)
    ap.add_argument("--net-arch", type=int, nargs="+", default=[256, 256])
    ap.add_argument("--ensemble", type=int, default=1,
                    help="fit this many MLPs (other initial weights and batches) and act on the mean of their "
                    "logits, saved as one MLP of M times the width")  # fmt: skip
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
    ap.add_argument("--obstacle-track", type=int, default=2,
                    help="the controller's and the observation's obstacles from the least-squares line through this "
                    "many sensed positions ([controller] obstacle_track; 2, the finite difference)")  # fmt: skip
    ap.add_argument("--seeds", default=f"{VALIDATION_SEED_START}:128", metavar="START:COUNT", help="validation seeds")
    ap.add_argument("--eval-episodes", type=int, default=None, help="COUNT of --seeds, shorter")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--planner-rows", action=argparse.BooleanOptionalAction, default=True,
                    help="the planner's row and the selected student's put right by the planner (validations with "
                    "the planner: 1.4 min each at 128 episodes)")  # fmt: skip
    ap.add_argument("--resume", metavar="PAIRS.npz", default=None,
                    help="OUT/pairs.npz of an earlier run: its pairs instead of the teacher round, then more rounds")
    ap.add_argument("--out", default="runs/choice_student")
    args = ap.parse_args()
    try:
        settings = parse_planner_spec(args.teacher)
    except ValueError as exc:
        ap.error(f"--teacher: {exc}")
    if not settings.fixed:
        ap.error(f"--teacher {args.teacher}: the student picks among fixed candidates; add fixed=1")
    for name in ("episodes", "dagger_episodes", "epochs", "batch_size", "eval_episodes", "ensemble"):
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
    try:
        check_controller_fields(args)
    except ValueError as exc:
        ap.error(str(exc))
    if min(args.net_arch) < 1:
        ap.error(f"--net-arch: layer sizes must be >= 1, got {args.net_arch}")
    resumed = None
    if args.resume:
        try:
            resumed = load_pairs(Path(args.resume), args)
        except (OSError, ValueError, KeyError, TypeError, AttributeError, EOFError, zipfile.BadZipFile) as exc:
            ap.error(f"--resume {args.resume}: not pairs.npz of this script ({type(exc).__name__}: {exc})")
        if Path(args.resume).resolve().parent == Path(args.out).resolve():
            ap.error(f"--out {args.out}: the folder of --resume; give a new one (its student and pairs would be "
                     "overwritten)")  # fmt: skip
    labelled_from = args.seed + args.episodes if resumed is None else resumed[1]  # where the DAgger rounds start
    if labelled_from + args.dagger_rounds * args.dagger_episodes > VALIDATION_SEED_START:
        ap.error(f"the training seeds (from --seed, or --resume's next seed, to the last DAgger round's) must stay "
                 f"below the validation seeds ({VALIDATION_SEED_START})")  # fmt: skip
    try:
        start, count = parse_validation_seeds(args.seeds, 128, args.eval_episodes)
    except ValueError as exc:
        ap.error(str(exc))
    th.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    console = Console()
    console.print(f"{args.scenario}: the paper's controller and the planner on {count} validation episodes ...")
    source = load_any(args.scenario)
    planner = Planner(settings)
    task_kwargs = {**planner.env_kwargs(), "terminate_on_collision": False}
    if args.obstacle_track != 2:  # the student acts on that controller, and the planner plans on it
        task_kwargs["controller"] = {"obstacle_track": args.obstacle_track}
    entry, val = SuiteEntry(args.scenario), list(range(start, start + count))
    baseline_rows = run_episodes(entry, val, make_policy("baseline"))
    horizon = int(round(source.horizon_s / source.dt))
    rows: list[dict] = []

    def score(name: str, act, counts: list[int] | None = None, kwargs: dict | None = None, **extra) -> None:
        s = summarize(run_episodes(entry, val, PolicySpec(name, act, task_kwargs if kwargs is None else kwargs)),
                      baseline_rows)  # fmt: skip
        rows.append({"policy": name, "success": s["success"]["policy"], "collisions": s["collided"]["policy"],
                     "rms_centroid_m": s["rms_centroid_m"]["policy"],
                     "planned": None if counts is None else counts[0] / max(counts[1], 1), **extra})  # fmt: skip
        console.print(f"{name}: success {rows[-1]['success']:.2f}, collisions {rows[-1]['collisions']:.2f}")

    rounds = [(f"DAgger {r + 1}", args.dagger_episodes) for r in range(args.dagger_rounds)]
    if resumed is None:
        rounds.insert(0, ("teacher", args.episodes))
    # measured on 2 cores (realistic): labelling 0.5 s per episode, which gives 150 near-obstacle pairs (500 in
    # all); a fit 0.25 min per 100 k pairs and member; a validation with the planner 1.4 min at 128 episodes
    labelled = sum(e for _, e in rounds)
    planner_rows = (1 + (2 if args.near_only else 3)) if args.planner_rows else 0  # its row and the put-right ones
    pairs, fitted = 0 if resumed is None else len(resumed[0][0]), []
    for _, episodes in [("resumed", 0)] * (resumed is not None) + rounds:
        pairs += episodes * (150 if args.near_only else 500)
        fitted.append(pairs)
    minutes = labelled * 0.5 / 60 + sum(fitted) / 1e5 * 0.25 * args.ensemble + 1.4 * planner_rows * count / 128
    console.print(f"choice student: {len(rounds)} rounds labelled by {args.teacher}, {len(fitted)} fits and a "
                  f"validation after each, validations with the planner: about {minutes:.0f} min on 2 cores")  # fmt: skip
    baseline = make_policy("baseline")
    score("paper's controller", baseline.act, kwargs={**baseline.env_kwargs, "terminate_on_collision": False})
    if args.obstacle_track != 2:  # the controller the student acts on, with the zero residual
        score(f"the controller on obstacle_track={args.obstacle_track}", baseline.act)
    if args.planner_rows:
        score("the planner (teacher)", Planner(settings), [1, 1])
    candidates = planner.fixed_candidates(FormationTask(1, source, **task_kwargs).action_size)[:, 0]
    data: list[tuple[np.ndarray, ...]] = []
    student, next_seed, t0 = None, args.seed, time.time()
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console) as prog:  # fmt: skip

        def fitting(name: str, pairs: int):
            bar = prog.add_task(f"{name}: fitting on {pairs} pairs", total=args.epochs * args.ensemble)
            return lambda k: prog.advance(bar, k)

        if resumed is not None:
            data.append(resumed[0])
            next_seed = resumed[1]
            save_pairs(out / "pairs.npz", resumed[0], next_seed, args)  # OUT has every pair its student saw
            student, held = fit(*resumed[0], candidates, args, fitting("resumed pairs", len(resumed[0][0])))
            score("student, resumed pairs", student, pairs=len(resumed[0][0]), wall_s=time.time() - t0, **held)
            keep_if_best(student, rows[-1], rows, out, task_kwargs)
        for name, episodes in rounds:
            bar = prog.add_task(f"{name}: {episodes} episodes, the planner costs every candidate", total=horizon)
            seeds = list(range(next_seed, next_seed + episodes))
            next_seed += episodes
            data.append(label(source, seeds, planner, task_kwargs, student, args, lambda k, bar=bar: prog.advance(bar, k)))
            obs, costs, weights, episode = (np.concatenate(d) for d in zip(*data, strict=True))
            save_pairs(out / "pairs.npz", (obs, costs, weights, episode), next_seed, args)
            student, held = fit(obs, costs, weights, episode, candidates, args, fitting(name, len(obs)))
            score(f"student, {name}", student, pairs=len(obs), wall_s=time.time() - t0, **held)
            keep_if_best(student, rows[-1], rows, out, task_kwargs)
    student = read_choice_policy(out / STUDENT)[0]  # the best on the validation seeds
    put_rights = [(f"student; best candidate where it errs (> {args.regret})", student, WHERE_IT_ERRS),
                  (f"student; best candidate near ({args.near_m} m, {args.near_s} s)", student, NEAR_OBSTACLES),
                  (f"controller; best candidate near ({args.near_m} m, {args.near_s} s)", None, NEAR_OBSTACLES)]  # fmt: skip
    if not args.planner_rows:
        put_rights = []
    if args.near_only and put_rights:  # the student acts only near obstacles: put right there, the controller's row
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
    selected = next(r["policy"] for r in rows if r.get("selected"))
    (out / "summary.json").write_text(json.dumps({"args": vars(args), "seeds": [start, count], "rows": rows,
                                                  "selected": selected}, indent=1))  # fmt: skip
    console.print(f"the student of round {selected.removeprefix('student, ')} (the best on the validation seeds, "
                  "success - collisions): "
                  f"{out / STUDENT}; score it with nsf score --policy {out / STUDENT} --suite {args.scenario}")
    console.print(f"written: {out / 'summary.json'}, {out / 'pairs.npz'} (the pairs, for --resume)")


if __name__ == "__main__":
    main()
