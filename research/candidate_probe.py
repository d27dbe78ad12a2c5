#!/usr/bin/env python
"""Does a head that scores each candidate from the candidate's own features fit the observed planner better
than one output per candidate? The same labelled decisions, the same fit, the same held-out split, the same
closed-loop validation, for:

- ``default``: the recipe's head (sb3-contrib ``MaskablePPO``'s ``MlpPolicy``, 256 x 256, a linear layer with
  one logit per candidate), as ``train.py`` builds it;
- ``scorer``: :class:`CandidateScorerPolicy`, a ``MaskableActorCriticPolicy`` whose action head is one network
  shared by the C candidates: ``logit_c = g(W_e e + W_f f_c)``, ``e`` the actor's 256-wide embedding of the
  observation, ``f_c`` the features of candidate ``c`` (``--features``: ``residual`` its 2N residual values,
  ``geometry`` those and what they do at the observed state, computed without a simulator: :class:`CandidateFeatures`).
  ``--per-candidate-head`` adds the default head's linear logits to the shared scores.

    python research/candidate_probe.py --head default
    python research/candidate_probe.py --head scorer --features geometry

The pairs are those of the shipped recipe's teacher rounds (``runs/choice_v1/teacher/pairs_K.npz``, over
``baseline_plus``); rounds 0-2 (1,024 teacher-driven episodes and two DAgger rounds of 512) are fitted, round 3
(512 other episodes, driven by the DAgger-2 student) is held out. The fit is the recipe's
(:func:`nullspace_formation.tools.teacher.fit`: cross-entropy to the MPPI weights plus the expected regret,
20 epochs of minibatches of 4,096, lr 1e-3), and the closed loop that of ``research/frame_probe.py``
(validation seeds ``500000:EPISODES``, alone and searching the 4 best-ranked picks as ``train.py``'s
validations do). One JSON line per run is appended to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _keep_freed_memory() -> None:
    """The scorer's (B, C, width) tensors are tens of MB each: glibc would map and unmap them at every step
    (page faults are most of the time); keep freed memory in the heap instead (mallopt, Linux glibc only)."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-1, 1 << 31)  # M_TRIM_THRESHOLD
        libc.mallopt(-2, 1 << 30)  # M_TOP_PAD
        libc.mallopt(-3, 1 << 30)  # M_MMAP_THRESHOLD
    except (OSError, AttributeError):
        pass

import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from torch import nn  # noqa: E402

from nullspace_formation.rl.observation import FORMATION_OBSERVATION, OBS_VEL_SCALE, POS_SCALE, REF_VEL_SCALE  # noqa: E402

try:
    from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
    from stable_baselines3.common.torch_layers import MlpExtractor
except ImportError:  # pragma: no cover - the probe needs them; the module's classes do too
    MaskableActorCriticPolicy, MlpExtractor = object, object

#: The times (s) at which :class:`CandidateFeatures` predicts where each robot is (the teacher's horizon is 2 s).
FEATURE_TIMES = (0.5, 1.0, 1.5, 2.0)
#: Clearances (m) above this are all alike to a pick.
CLEARANCE_CAP = 3.0


class CandidateFeatures(nn.Module):
    """(B, C, F) features of the C candidates at raw observations (B, D), without a simulator.

    ``residual``: the candidate's 2N residual values (the table's row). ``geometry``: those, plus what the
    command ``clip(baseline + residual)`` would do held from the observed pose: each robot driven on the arc of
    that (u, omega) from its observed heading, each observed obstacle slot on its observed velocity, at the
    :data:`FEATURE_TIMES`: every robot's distance to its nearest obstacle (N x T), every robot's closing speed to
    its nearest obstacle now (N), the smallest distance between two robots (T), and the centroid's displacement
    at the last time less the reference's (2)."""

    def __init__(self, table: np.ndarray, n: int, k: int, u_max: float, w_max: float, kind: str) -> None:
        super().__init__()
        if kind not in ("residual", "geometry"):
            raise ValueError(f"features {kind!r}: residual or geometry")
        self.n, self.k, self.kind = n, k, kind
        self.u_max, self.w_max = float(u_max), float(w_max)
        self.register_buffer("table", th.as_tensor(np.asarray(table), dtype=th.float32))
        self.register_buffer("times", th.as_tensor(FEATURE_TIMES, dtype=th.float32))
        lay = FORMATION_OBSERVATION
        self.robot_at, self.robot_w = lay.start("robot")(n, k), lay.block("robot").width
        self.slot_at, self.slot_w = lay.start("slot")(n, k), lay.block("slot").width
        self.ref_at = lay.start("posture")(n, k) + lay.block("posture").at("reference_velocity")
        rb, sb = lay.block("robot"), lay.block("slot")
        self.p_pos, self.p_head, self.p_base = rb.at("position"), rb.at("heading"), rb.at("baseline")
        self.s_present, self.s_pos, self.s_vel = sb.at("present"), sb.at("position"), sb.at("velocity")
        t = len(FEATURE_TIMES)
        self.size = 2 * n if kind == "residual" else 2 * n + n * t + n + t + 2

    def forward(self, raw: th.Tensor) -> th.Tensor:
        b, (c, a) = raw.shape[0], self.table.shape
        cand = self.table.expand(b, c, a)
        if self.kind == "residual":
            return cand
        n, k = self.n, self.k
        robot = raw[:, self.robot_at : self.robot_at + n * self.robot_w].reshape(b, n, self.robot_w)
        pos = robot[..., self.p_pos : self.p_pos + 2] * POS_SCALE  # (B, N, 2) m, from the centroid
        head = robot[..., self.p_head : self.p_head + 2]
        base = robot[..., self.p_base : self.p_base + 2]  # (u / u_max, omega / omega_max)
        cmd = th.clamp(base[:, None] + cand.reshape(b, c, n, 2), -1.0, 1.0)  # (B, C, N, 2)
        u, w = cmd[..., 0] * self.u_max, cmd[..., 1] * self.w_max  # (B, C, N)
        psi = th.atan2(head[..., 1], head[..., 0])[:, None, :, None]  # (B, 1, N, 1)
        t = self.times  # (T,)
        half = w[..., None] * t / 2  # (B, C, N, T)
        chord = u[..., None] * t * th.sinc(half / math.pi)  # the arc's chord: u t sin(h) / h
        ang = psi + half
        rx = pos[:, None, :, None, 0] + chord * th.cos(ang)  # (B, C, N, T)
        ry = pos[:, None, :, None, 1] + chord * th.sin(ang)
        slots = raw[:, self.slot_at : self.slot_at + k * self.slot_w].reshape(b, k, self.slot_w)
        present = slots[..., self.s_present] > 0.5  # (B, K)
        spos = slots[..., self.s_pos : self.s_pos + 2] * POS_SCALE
        svel = slots[..., self.s_vel : self.s_vel + 2] * OBS_VEL_SCALE
        ox = (spos[..., 0:1] + svel[..., 0:1] * t)[:, None, None]  # (B, 1, 1, K, T)
        oy = (spos[..., 1:2] + svel[..., 1:2] * t)[:, None, None]
        far = (~present).float()[:, None, None, :, None] * CLEARANCE_CAP**2  # an empty slot is far
        d2 = th.full_like(rx, CLEARANCE_CAP**2)
        for q in range(k):  # the nearest slot's squared distance, slot by slot: (B, C, N, T)
            dq = (rx - ox[:, :, :, q]).square_().add_((ry - oy[:, :, :, q]).square_()).add_(far[:, :, :, q])
            d2 = th.minimum(d2, dq)
        clear = d2.sqrt_()  # (B, C, N, T), at most CLEARANCE_CAP
        # closing speed to the nearest obstacle now: its velocity less the robot's, along the line between them
        r = spos[:, None] - pos[:, :, None]  # (B, N, K, 2)
        dist = th.linalg.vector_norm(r, dim=-1).masked_fill(~present[:, None], 1e6)  # (B, N, K)
        near = dist.argmin(-1)  # (B, N)
        r_near = th.gather(r, 2, near[..., None, None].expand(b, n, 1, 2))[:, :, 0]  # (B, N, 2)
        v_near = th.gather(svel[:, None].expand(b, n, k, 2), 2, near[..., None, None].expand(b, n, 1, 2))[:, :, 0]
        v_rob = u[..., None] * th.stack([th.cos(psi[..., 0]), th.sin(psi[..., 0])], -1)  # (B, C, N, 2)
        rel = v_near[:, None] - v_rob
        unit = r_near / th.clamp(th.linalg.vector_norm(r_near, dim=-1, keepdim=True), min=1e-3)
        closing = -(rel * unit[:, None]).sum(-1) * present.any(1)[:, None, None]  # (B, C, N)
        # the two robots nearest each other, at each time
        i, j = th.triu_indices(n, n, 1)
        pair = ((rx[:, :, i] - rx[:, :, j]).square() + (ry[:, :, i] - ry[:, :, j]).square()).min(dim=2).values.sqrt()
        v_ref = raw[:, self.ref_at : self.ref_at + 2] * REF_VEL_SCALE  # (B, 2)
        end = th.stack([rx[..., -1].mean(2), ry[..., -1].mean(2)], -1)  # (B, C, 2) the centroid at the last time
        drift = (end - pos.mean(1)[:, None]) - v_ref[:, None] * t[-1]
        return th.cat([cand, clear.flatten(2), closing, pair, drift], dim=-1)


class CandidateScorer(nn.Module):
    """The action head: ``logit_c = out(act(L2(act(W_e e + W_f f_c))))`` for every candidate ``c``, one network
    shared by all; ``f_c`` (:class:`CandidateFeatures`) of the raw observation, standardised. Its input is the
    extractor's latent ``[e, normalised observation]`` (:class:`CandidateExtractor`); the raw observation comes
    back through ``obs_mean``/``obs_std`` (VecNormalize's, set by :meth:`set_obs_stats`)."""

    def __init__(self, emb_dim: int, obs_dim: int, features: CandidateFeatures, arch: tuple[int, ...],
                 per_candidate_head: bool) -> None:  # fmt: skip
        super().__init__()
        self.emb_dim, self.features = emb_dim, features
        h = arch[0]
        self.w_e = nn.Linear(emb_dim, h)
        self.w_f = nn.Linear(features.size, h, bias=False)
        layers: list[nn.Module] = [nn.ReLU()]
        for a, z in zip(arch[:-1], arch[1:], strict=True):
            layers += [nn.Linear(a, z), nn.ReLU()]
        layers.append(nn.Linear(arch[-1], 1))
        self.tail = nn.Sequential(*layers)
        self.head = nn.Linear(emb_dim, features.table.shape[0]) if per_candidate_head else None
        if self.head is not None:
            nn.init.orthogonal_(self.head.weight, gain=0.01)
            nn.init.zeros_(self.head.bias)
        self.register_buffer("obs_mean", th.zeros(obs_dim))
        self.register_buffer("obs_std", th.ones(obs_dim))
        self.register_buffer("f_mean", th.zeros(features.size))
        self.register_buffer("f_std", th.ones(features.size))

    def set_obs_stats(self, mean: np.ndarray, var: np.ndarray, epsilon: float) -> None:
        self.obs_mean.copy_(th.as_tensor(mean, dtype=th.float32))
        self.obs_std.copy_(th.as_tensor(np.sqrt(var + epsilon), dtype=th.float32))

    def raw_features(self, latent: th.Tensor) -> th.Tensor:
        with th.no_grad():  # a function of the observation alone: nothing to learn through it
            raw = latent[:, self.emb_dim :] * self.obs_std + self.obs_mean
            return self.features(raw)

    def set_feature_stats(self, latent: th.Tensor) -> None:
        with th.no_grad():
            f = self.raw_features(latent).reshape(-1, self.features.size)
            self.f_mean.copy_(f.mean(0))
            self.f_std.copy_(th.clamp(f.std(0), min=1e-3))

    def forward(self, latent: th.Tensor) -> th.Tensor:
        e = latent[:, : self.emb_dim]
        f = (self.raw_features(latent) - self.f_mean) / self.f_std  # (B, C, F)
        logits = self.tail(self.w_e(e)[:, None] + self.w_f(f))[..., 0]  # (B, C)
        if self.head is not None:
            logits = logits + self.head(e)
        return logits


class CandidateExtractor(nn.Module):
    """SB3's ``MlpExtractor`` whose actor latent carries the (normalised) observation too, for the scorer."""

    def __init__(self, feature_dim: int, net_arch, activation_fn, device) -> None:
        super().__init__()
        self.inner = MlpExtractor(feature_dim, net_arch=net_arch, activation_fn=activation_fn, device=device)
        self.embedding_dim = self.inner.latent_dim_pi
        self.latent_dim_pi = self.inner.latent_dim_pi + feature_dim
        self.latent_dim_vf = self.inner.latent_dim_vf

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        return th.cat([self.inner.forward_actor(features), features], dim=1)

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        return self.inner.forward_critic(features)


class CandidateScorerPolicy(MaskableActorCriticPolicy):
    """``MaskableActorCriticPolicy`` whose action head is a :class:`CandidateScorer`: ``MaskablePPO(
    CandidateScorerPolicy, venv, policy_kwargs={"candidate_table": ..., ...})`` trains it unchanged."""

    def __init__(self, *args, candidate_table=None, n_robots: int = 3, n_slots: int = 4, u_max: float = 0.75,
                 w_max: float = 1.75, candidate_features: str = "geometry", scorer_arch=(128, 64),
                 per_candidate_head: bool = False, **kwargs) -> None:  # fmt: skip
        if candidate_table is None:
            raise ValueError("CandidateScorerPolicy needs candidate_table (C, 2N)")
        self.scorer_kwargs = dict(candidate_table=np.asarray(candidate_table).tolist(), n_robots=n_robots,
                                  n_slots=n_slots, u_max=u_max, w_max=w_max, candidate_features=candidate_features,
                                  scorer_arch=tuple(scorer_arch), per_candidate_head=per_candidate_head)  # fmt: skip
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = CandidateExtractor(self.features_dim, self.net_arch, self.activation_fn, self.device)

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        kw = self.scorer_kwargs
        feats = CandidateFeatures(np.asarray(kw["candidate_table"]), kw["n_robots"], kw["n_slots"], kw["u_max"],
                                  kw["w_max"], kw["candidate_features"])  # fmt: skip
        self.action_net = CandidateScorer(self.mlp_extractor.embedding_dim, self.features_dim, feats,
                                          tuple(kw["scorer_arch"]), kw["per_candidate_head"])  # fmt: skip
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self):
        return {**super()._get_constructor_parameters(), **self.scorer_kwargs}


# ------------------------------------------------------------------------------------------------------------
# the probe
# ------------------------------------------------------------------------------------------------------------
def load_pairs(files):
    from nullspace_formation.tools.teacher import Pairs

    parts = []
    for f in files:
        with np.load(f) as z:
            parts.append(Pairs.from_arrays({k: z[k] for k in z.files}))
    return Pairs.join(parts)


def pick_stats(logits: np.ndarray, costs: np.ndarray) -> dict[str, float]:
    """How the argmax picks of ``logits`` (P, C) fare against the teacher's ``costs`` (P, C)."""
    from nullspace_formation.tools.teacher import REGRET_CLIP

    best = costs.min(1)
    pick = logits.argmax(1)
    regret = costs[np.arange(len(costs)), pick] - best
    top4 = np.argsort(-logits, axis=1, kind="stable")[:, :4]
    return {"best_pick_share": float((regret <= 0).mean()),
            "best_in_top4": float((costs[np.arange(len(costs))[:, None], top4].min(1) <= best).mean()),
            "mean_regret": float(regret.mean()), "mean_regret_clipped": float(np.minimum(regret, REGRET_CLIP).mean()),
            "regret_over_1": float((regret > 1.0).mean()), "pick_0_share": float((pick == 0).mean())}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--head", choices=("default", "scorer"), required=True)
    ap.add_argument("--features", choices=("residual", "geometry"), default="geometry")
    ap.add_argument("--scorer-arch", type=int, nargs="+", default=[128, 64])
    ap.add_argument("--per-candidate-head", action="store_true")
    ap.add_argument("--teacher", default="runs/choice_v1/teacher", help="the shipped run's OUT/teacher: its pairs_K.npz")
    ap.add_argument("--train-rounds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--heldout-rounds", type=int, nargs="+", default=[3])
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--extra-episodes", type=int, default=512, help="also validate alone on 500000:EXTRA (0: not)")
    ap.add_argument("--search", type=int, default=4, help="0: no closed loop with the search")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--batch-size", type=int, default=4096)
    ap.add_argument("--net-arch", type=int, nargs="+", default=[256, 256])
    ap.add_argument("--limit", type=int, default=0, help="fit only the first LIMIT decisions (a smoke test)")
    ap.add_argument("--no-closed-loop", action="store_true")
    ap.add_argument("--out", default="runs/candidate_probe/results.jsonl")
    args = ap.parse_args()
    th.set_num_threads(1)
    _keep_freed_memory()
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import VecNormalize

    from nullspace_formation.frontends.sb3 import make_vec_env
    from nullspace_formation.rl.choice import candidate_table
    from nullspace_formation.tools.choice_search import ChoiceSearch, SearchSettings, TaskChoiceRanker
    from nullspace_formation.tools.policy import PolicySpec
    from nullspace_formation.tools.scoring import VALIDATION_SEED_START, SuiteEntry, run_episodes, summarize
    from nullspace_formation.tools.teacher import Pairs, fit, student_logits

    t_load = time.time()
    train = load_pairs([f"{args.teacher}/pairs_{r}.npz" for r in args.train_rounds])
    held = load_pairs([f"{args.teacher}/pairs_{r}.npz" for r in args.heldout_rounds])
    if args.limit:
        train = Pairs(train.obs[: args.limit], train.costs[: args.limit], train.value_obs[: args.limit],
                      train.value_returns[: args.limit], train.running_returns, train.obs_count, train.obs_sum,
                      train.obs_sq)  # fmt: skip
    print(f"pairs: {len(train.obs):,} fitted, {len(held.obs):,} held out ({time.time() - t_load:.0f} s)", flush=True)
    kw = {"scenario": "realistic", "action_mode": "choice", "residual_scale": 1.0, "decision_gate": 1.0,
          "controller": {"inter_robot_avoidance": True}}  # fmt: skip
    venv = VecNormalize(make_vec_env(2, seed=0, **kw), gamma=0.98)
    n, k = 3, 4
    if args.head == "default":
        model = MaskablePPO("MlpPolicy", venv, policy_kwargs={"net_arch": list(args.net_arch)}, seed=0, device="cpu")
        label = "default"
    else:
        table = candidate_table(32, 2 * n)
        pk = {"net_arch": list(args.net_arch), "candidate_table": table, "n_robots": n, "n_slots": k, "u_max": 0.75,
              "w_max": 1.75, "candidate_features": args.features, "scorer_arch": tuple(args.scorer_arch),
              "per_candidate_head": args.per_candidate_head}  # fmt: skip
        model = MaskablePPO(CandidateScorerPolicy, venv, policy_kwargs=pk, seed=0, device="cpu")
        label = f"scorer/{args.features}/{'x'.join(map(str, args.scorer_arch))}" + ("+head" if args.per_candidate_head else "")
        # the observation statistics fit() gives VecNormalize, so that the scorer sees the raw observation
        scorer = model.policy.action_net
        mean = train.obs_sum / train.obs_count
        var = np.maximum(train.obs_sq / train.obs_count - mean**2, 0.0)
        scorer.set_obs_stats(mean, var, venv.epsilon)
        sample = np.random.default_rng(0).choice(len(train.obs), size=min(20000, len(train.obs)), replace=False)
        x = np.clip((train.obs[sample] - mean) / np.sqrt(var + venv.epsilon), -venv.clip_obs, venv.clip_obs)
        scorer.set_feature_stats(model.policy.mlp_extractor.forward_actor(th.as_tensor(x, dtype=th.float32)))
    n_params = sum(p.numel() for p in model.policy.parameters())
    print(f"{label}: {n_params:,} parameters", flush=True)
    t0 = time.time()
    losses = fit(model, train, venv, epochs=args.epochs, batch_size=args.batch_size, learning_rate=1e-3,
                 regret_weight=1.0, temperature=0.05, seed=0)  # fmt: skip
    fit_s = time.time() - t0
    print(f"{label}: fitted in {fit_s:.0f} s, losses {losses}", flush=True)
    logits = student_logits(model, venv)
    rec: dict = {"head": label, "decisions": len(train.obs), "heldout_decisions": len(held.obs), "params": n_params,
                 "fit_s": round(fit_s, 1), "epochs": args.epochs, "batch_size": args.batch_size, **{f"loss_{k}": v for k, v in losses.items()}}  # fmt: skip

    def batched(obs):
        return np.concatenate([logits(obs[i : i + 8192]) for i in range(0, len(obs), 8192)])

    rec["train"] = pick_stats(batched(train.obs), train.costs)
    rec["heldout"] = pick_stats(batched(held.obs), held.costs)
    print(f"{label}: train {rec['train']}\n{label}: held out {rec['heldout']}", flush=True)
    if not args.no_closed_loop:
        seeds = list(range(VALIDATION_SEED_START, VALIDATION_SEED_START + args.episodes))
        acting = {kk: v for kk, v in kw.items() if kk != "scenario"}
        entry = SuiteEntry("realistic", None, None)

        def lg(o):
            return logits(o).astype(np.float64)

        runs = [(1, seeds, "alone")] + ([(args.search, seeds, f"search_{args.search}")] if args.search > 1 else [])
        if args.extra_episodes:
            runs.append((1, list(range(VALIDATION_SEED_START, VALIDATION_SEED_START + args.extra_episodes)),
                         f"alone_{args.extra_episodes}"))  # fmt: skip
        for m, seeds_m, key in runs:
            t1 = time.time()
            ranker = TaskChoiceRanker(lg, train.obs.shape[1], label)
            act = ranker if m == 1 else ChoiceSearch(ranker, SearchSettings(m))
            res = run_episodes(entry, seeds_m, PolicySpec(label, act, acting))
            s = summarize(res, res)
            rec[key] = {"success": s["success"]["policy"], "collisions": s["collided"]["policy"],
                        "rms_centroid_m": float(np.mean([r["rms_centroid_m"] for r in res])), "wall_s": round(time.time() - t1, 1)}  # fmt: skip
            print(f"{label}: {key} {rec[key]}", flush=True)
    rec["command"] = "python research/candidate_probe.py " + " ".join(sys.argv[1:])
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "a") as f:
        f.write(json.dumps(rec) + "\n")


if __name__ == "__main__":
    main()
