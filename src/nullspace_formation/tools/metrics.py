"""Metrics of batched rollouts: pair distances, collision events, clearance, phi windows, error statistics.

Pure numpy over a :class:`nullspace_formation.sim.core.Log` (leading time axis ``T + 1``, then the batch axis
``B``); no physics is recomputed here, only distances between the logged positions and statistics of the
logged errors. The reproduction (:mod:`nullspace_formation.tools.reproduce`) and the scorer use these functions.

Definitions (DESIGN §5; thresholds from each scenario's ``[collision]`` table, stored in ``batch.cfg``):

* **pairs**: every robot with every obstacle slot that exists (``Log.obs_on``) and every unordered pair of
  robots (formation and free robots alike), the same pairs as the core's ``clearance``. Robots are named
  ``R1 .. R{N+M}`` (the paper's numbering: R1 is the apex, R4.. are the free robots), obstacles ``O1 ..``.
* **in collision**: a pair's distance strictly below its threshold (``collision.obstacle_distance`` for a
  robot and an obstacle centre, ``collision.robot_distance`` for two robots), as ``core.evaluate``.
* **collision event**: a rising edge of one pair's in-collision flag, i.e. the pair *entering* collision;
  a pair already in collision at ``t = 0`` counts as one event. A pair that stays in collision for several
  samples is one event; leaving and re-entering is two.
* **distance** of a pair and **clearance**: the core's (:func:`~nullspace_formation.sim.core.pair_distance`,
  its thresholds :func:`~nullspace_formation.sim.core.collision_thresholds`): distance minus threshold;
  ``min_clearance`` its minimum over pairs and samples, the smallest of the core's ``clearance``.
* **phi windows**: maximal runs of consecutive samples with the formation's potential
  ``phi = sum_i phi_i > 0`` (robots 1..N); reported as ``[t_first, t_last]`` of the samples in the run.
* **error statistics** per variable: ``peak`` = max ``|e|`` over the samples with ``t >= t_from``,
  ``final`` = ``e`` at the last sample (signed), ``rms`` = ``sqrt(mean(e^2))`` over the samples with
  ``t >= t_from``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..sim.core import Batch, Log, collision_thresholds, distances, in_collision

#: Pair kinds.
ROBOT_OBSTACLE, ROBOT_ROBOT = 0, 1


def _t(x) -> float:
    """A sample time as a clean float (``k * dt`` rounded to 1e-9 s: 5.6, not 5.6000000000000005)."""
    return round(float(x), 9)


@dataclass
class Pairs:
    """Distances of every robot-obstacle and robot-robot pair of B environments.

    Attributes (P pairs): labels (P,) ``"R2-O3"`` / ``"R1-R4"``; kind (P,) :data:`ROBOT_OBSTACLE` or
    :data:`ROBOT_ROBOT`; a, b (P,) the robot index and the obstacle (or second robot) index, 0-based;
    distance (T+1, B, P) in m; threshold (B, P) in m; valid (B, P) bool (padding obstacle slots are not).
    """

    labels: list[str]
    kind: np.ndarray
    a: np.ndarray
    b: np.ndarray
    distance: np.ndarray
    threshold: np.ndarray
    valid: np.ndarray

    @property
    def clearance(self) -> np.ndarray:
        """(T+1, B, P) distance minus threshold; +inf for invalid pairs."""
        c = self.distance - self.threshold[None]
        return np.where(self.valid[None], c, np.inf)

    @property
    def inside(self) -> np.ndarray:
        """(T+1, B, P) bool: the pair is in collision (as the core: clearance < 0) and valid."""
        return in_collision(self.clearance) & self.valid[None]

    def index(self, label: str) -> int:
        return self.labels.index(label)


def thresholds(batch: Batch) -> tuple[np.ndarray, np.ndarray]:
    """Per-environment collision thresholds ``(robot-obstacle, robot-robot)``, each (B,) in m."""
    return collision_thresholds(batch.cfg)


def pair_distances(log: Log, obstacle_distance, robot_distance) -> Pairs:
    """Distances of every pair over time; thresholds are scalars or (B,) arrays."""
    t1, bsz, r, _ = log.pos.shape
    o = log.obs_pos.shape[2]
    thr_o = np.broadcast_to(np.asarray(obstacle_distance, dtype=float), (bsz,))
    thr_r = np.broadcast_to(np.asarray(robot_distance, dtype=float), (bsz,))
    labels, kind, ia, ib = [], [], [], []
    for i in range(r):
        for j in range(o):
            labels.append(f"R{i + 1}-O{j + 1}")
            kind.append(ROBOT_OBSTACLE)
            ia.append(i)
            ib.append(j)
    for i in range(r):
        for j in range(i + 1, r):
            labels.append(f"R{i + 1}-R{j + 1}")
            kind.append(ROBOT_ROBOT)
            ia.append(i)
            ib.append(j)
    kind_a = np.asarray(kind, dtype=np.int64)
    ia_a = np.asarray(ia, dtype=np.int64)
    ib_a = np.asarray(ib, dtype=np.int64)
    p = len(labels)
    dist = np.empty((t1, bsz, p))
    thr = np.empty((bsz, p))
    valid = np.ones((bsz, p), dtype=bool)
    ro = kind_a == ROBOT_OBSTACLE
    rr = ~ro
    if ro.any():
        d = log.pos[:, :, ia_a[ro], :] - log.obs_pos[:, :, ib_a[ro], :]
        dist[:, :, ro] = distances(d[..., 0], d[..., 1])
        thr[:, ro] = thr_o[:, None]
        valid[:, ro] = log.obs_on[:, ib_a[ro]]
    if rr.any():
        d = log.pos[:, :, ia_a[rr], :] - log.pos[:, :, ib_a[rr], :]
        dist[:, :, rr] = distances(d[..., 0], d[..., 1])
        thr[:, rr] = thr_r[:, None]
    return Pairs(labels, kind_a, ia_a, ib_a, dist, thr, valid)


def batch_pairs(log: Log, batch: Batch) -> Pairs:
    """:func:`pair_distances` with the thresholds of ``batch`` (each scenario's ``[collision]`` table)."""
    return pair_distances(log, *thresholds(batch))


def rising_edges(flag: np.ndarray) -> np.ndarray:
    """Bool mask (same shape) of samples where ``flag`` (time on axis 0) turns on; on at sample 0 counts."""
    flag = np.asarray(flag, dtype=bool)
    edge = flag.copy()
    edge[1:] &= ~flag[:-1]
    return edge


def collision_counts(pairs: Pairs) -> np.ndarray:
    """(B,) number of collision events (pairs entering collision) per environment."""
    return rising_edges(pairs.inside).sum(axis=(0, 2))


@dataclass
class CollisionEvent:
    """One pair entering collision: ``t_start`` (s) the first sample inside, ``t_end`` the last one,
    ``min_distance`` (m) the smallest distance during the event at ``t_min``, ``threshold`` (m)."""

    pair: str
    t_start: float
    t_end: float
    t_min: float
    min_distance: float
    threshold: float

    def as_dict(self) -> dict:
        return {
            "pair": self.pair, "t_start_s": self.t_start, "t_end_s": self.t_end, "t_min_s": self.t_min,
            "min_distance_m": self.min_distance, "threshold_m": self.threshold,
            "depth_m": self.threshold - self.min_distance,
        }  # fmt: skip


def collision_events(pairs: Pairs, t: np.ndarray, env: int) -> list[CollisionEvent]:
    """The collision events of environment ``env`` in time order; ``t`` (T+1,) or (T+1, B) in s."""
    tt = t[:, env] if t.ndim == 2 else t
    out = []
    inside = pairs.inside[:, env]
    for p in range(len(pairs.labels)):
        for s, e in runs(inside[:, p]):
            seg = pairs.distance[s : e + 1, env, p]
            k = s + int(np.argmin(seg))
            out.append(CollisionEvent(pairs.labels[p], _t(tt[s]), _t(tt[e]), _t(tt[k]),
                                      float(pairs.distance[k, env, p]), float(pairs.threshold[env, p])))  # fmt: skip
    out.sort(key=lambda ev: (ev.t_start, ev.pair))
    return out


def min_clearance(pairs: Pairs) -> np.ndarray:
    """(B,) the smallest distance minus threshold over pairs and samples (m); +inf without pairs."""
    c = pairs.clearance
    if c.shape[2] == 0:
        return np.full(c.shape[1], np.inf)
    return c.min(axis=(0, 2))


def closest_approach(pairs: Pairs, t: np.ndarray, env: int, label: str | None = None) -> dict:
    """Where the clearance of environment ``env`` is smallest (over all pairs, or the pair ``label``):
    ``{"pair", "t_s", "distance_m", "clearance_m"}``."""
    tt = t[:, env] if t.ndim == 2 else t
    c = pairs.clearance[:, env]
    if label is not None:
        p = pairs.index(label)
        k = int(np.argmin(c[:, p]))
    else:
        k, p = np.unravel_index(int(np.argmin(c)), c.shape)
        k, p = int(k), int(p)
    return {"pair": pairs.labels[p], "t_s": _t(tt[k]), "distance_m": float(pairs.distance[k, env, p]),
            "clearance_m": float(c[k, p])}  # fmt: skip


def runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True in a 1-D bool array, as inclusive ``(first, last)`` sample indices."""
    f = np.asarray(flag, dtype=bool).astype(np.int8)
    if f.size == 0:
        return []
    d = np.diff(np.concatenate(([0], f, [0])))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def windows(flag: np.ndarray, t: np.ndarray) -> list[list[float]]:
    """Maximal runs of True in ``flag`` (T+1,) as ``[t_first, t_last]`` times (s)."""
    return [[_t(t[s]), _t(t[e])] for s, e in runs(flag)]


def formation_phi(log: Log, n: int) -> np.ndarray:
    """(T+1, B) the formation's potential ``phi = sum_{i <= N} phi_i``."""
    return log.phi[:, :, :n].sum(axis=2)


def phi_windows(log: Log, n: int, env: int) -> list[list[float]]:
    """``[start, end]`` times (s) of the runs of samples where the formation's ``phi > 0``."""
    return windows(formation_phi(log, n)[:, env] > 0.0, log.t[:, env])


def robot_phi_windows(log: Log, env: int) -> list[list[list[float]]]:
    """Per robot (formation and free), the windows where its own ``phi_i > 0``."""
    return [windows(log.phi[:, env, i] > 0.0, log.t[:, env]) for i in range(log.phi.shape[2])]


def peak_abs(err: np.ndarray, t: np.ndarray, t_from: float = 0.0) -> np.ndarray:
    """Max ``|err|`` over samples with ``t >= t_from``. ``err`` (T+1, B, m), ``t`` (T+1, B) -> (B, m)."""
    sel = (t >= t_from - 1e-9)[..., None]
    return np.where(sel, np.abs(err), -np.inf).max(axis=0)


def argpeak_abs(err: np.ndarray, t: np.ndarray, t_from: float = 0.0) -> np.ndarray:
    """Times (s) of :func:`peak_abs`, (B, m)."""
    sel = (t >= t_from - 1e-9)[..., None]
    k = np.where(sel, np.abs(err), -np.inf).argmax(axis=0)
    return np.round(t[k, np.arange(t.shape[1])[:, None]], 9)


def rms(err: np.ndarray, t: np.ndarray | None = None, t_from: float = 0.0) -> np.ndarray:
    """Root mean square over time (axis 0) of the samples with ``t >= t_from``; (T+1, B, m) -> (B, m)."""
    if t is None:
        return np.sqrt(np.mean(np.square(err), axis=0))
    sel = (t >= t_from - 1e-9)[..., None]
    cnt = np.maximum(sel.sum(axis=0), 1)
    return np.sqrt(np.where(sel, np.square(err), 0.0).sum(axis=0) / cnt)


def final(err: np.ndarray) -> np.ndarray:
    """The last sample (signed), (T+1, B, m) -> (B, m)."""
    return err[-1].copy()


def max_growth_outside(err: np.ndarray, active: np.ndarray, t: np.ndarray, t_from: float = 0.0,
                       grace_steps: int = 1) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """How much ``|err|`` grows where no potential acts: over every run of samples with ``active`` off
    (not counting the ``grace_steps`` samples right after it was on) and ``t >= t_from``, the largest
    ``|e(k)| - min_{j <= k in the run} |e(j)|``.

    ``err`` (T+1, B, m), ``active`` (T+1, B) bool, ``t`` (T+1, B) -> ``(growth (B, m), t_end (B, m))``: the
    growth (0 when the errors only decay outside ``active``) and the time (s) where it is reached.
    """
    a = np.abs(err)
    near = active.copy()
    for g in range(1, grace_steps + 1):
        near[g:] |= active[:-g]
    ok = (~near) & (t >= t_from - 1e-9)
    bsz, m = a.shape[1], a.shape[2]
    growth = np.zeros((bsz, m))
    when = np.zeros((bsz, m))
    for b in range(bsz):
        for s, e in runs(ok[:, b]):
            seg = a[s : e + 1, b]
            g = seg - np.minimum.accumulate(seg, axis=0)
            k = g.argmax(axis=0)
            gk = g[k, np.arange(m)]
            better = gk > growth[b]
            growth[b] = np.where(better, gk, growth[b])
            when[b] = np.where(better, t[s + k, b], when[b])
    return growth, np.round(when, 9)


def take_log(log: Log, idx) -> Log:
    """The sub-log of environments ``idx`` (a slice or index array; use ``slice(b, b + 1)`` to keep B = 1).

    Every field is time-major (batch on axis 1) except ``obs_on`` (B, O); fields that are None stay None."""
    kw = {}
    for f in fields(log):
        v = getattr(log, f.name)
        if v is None:
            kw[f.name] = None
        elif f.name == "obs_on":
            kw[f.name] = v[idx]
        else:
            kw[f.name] = v[:, idx]
    return Log(**kw)


def wrap(x: np.ndarray) -> np.ndarray:
    """Wrap angles to ``(-pi, pi]`` (element-wise)."""
    w = np.mod(np.asarray(x) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w <= -np.pi, w + 2.0 * np.pi, w)
