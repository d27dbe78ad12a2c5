"""A privileged sampling planner: MPPI over a receding horizon, with the simulator as its model.

It is a *reference* for what is achievable in an episode, not a real-time policy. It sees what no sensor
gives: the true state and the obstacles' future motion (unless ``observed=1``, below). Its model is the task itself: a rollout
:class:`~nullspace_formation.rl.task.FormationTask` of ``B * K`` environments (``B`` scored episodes, ``K``
candidates each) restored from the scored task's snapshot (:meth:`FormationTask.get_state` /
:meth:`~FormationTask.set_state`), so a candidate's rollout is the exact future that candidate would have,
obstacle motion, delays and sensor-noise draws included.

At every control step, for each scored episode:

1. candidates ``V_k = clip(U + eps_k, -1, 1)`` over ``H`` steps around the nominal sequence ``U`` (``H`` x 2N
   residuals), ``eps_k ~ N(0, noise^2)``; candidate 0 is the zero sequence (the paper's controller, eq. 21,
   unchanged) and candidate 1 the nominal sequence itself;
2. all ``B * K`` candidates are rolled out ``H`` steps in one batched task;
3. the cost of a candidate is the mean over its ``H`` steps of what the scorer measures
   (:mod:`.scoring`): ``collision_weight`` per step in collision, then the squared tracking errors whose RMS
   the scorecard reports (shape distances and angles ``q~_f``, centroid ``x~_c, y~_c``, heading
   ``theta~``), plus a clearance shaping ``clearance_weight * max(0, 1 - clearance / clearance_margin)^2``
   that steers away from contact before it happens;
4. MPPI weights ``w_k = exp(-(S_k - min S) / temperature)``; the new nominal ``U = sum w_k V_k / sum w_k``
   (``iterations`` > 1 samples again around it within the same step);
5. the first step of ``U`` is applied; ``U`` is shifted by one step (warm start), its last step zero.

Compute per control step: ``B * K * H * iterations`` simulated environment steps (plus one restore).

With ``fixed=1`` the candidates are the same at every control step: the zero sequence and ``K - 1``
residuals drawn once from ``seed`` (``N(0, noise^2)``, clipped), each held constant over the horizon; there is
no warm start, and the action is the MPPI-weighted mean of their first steps. The action is then a function of
the (privileged) state alone. MPPI's action also depends on its random draws: two MPPI planners of different
seeds label the same states with a correlation of about 0.2 (0.4 near obstacles), so a student that imitates
it can fit little more than that; the fixed planner's labels carry no such noise (``nsf distill --teacher
planner:samples=32,horizon=20,fixed=1``). :meth:`Planner.candidate_costs` gives the candidates and their costs
(a student that picks one of them: ``research/choice_student.py``).

With ``observed=1`` the planner plans from what is sensed instead of the truth: its rollouts start from the
sensed (noisy, delayed) poses taken as the current ones, as the controller takes them, with a history at rest
there, and move every obstacle in the straight line fitted by least squares to its last ``track`` sensed
positions at their measurement times (the positions a policy observes, for the obstacles in its K slots); the
rollouts' sensor noise is drawn from other seeds than the scored episode's. What it still has that a policy
has not is the model (the simulator) and the search. It measures how much of the privileged planner's lead
comes from knowing the truth and the future. The tracks follow each episode's step counter: a call in the
same state adds nothing, and a step counter that does not follow the last one starts the tracks anew.

The policy plans residuals (``action_mode = "residual"``, ``U = U_c + a * residual_scale * U_max``): a
residual scale of 1 lets it command anything within the actuator limits, the zero residual is the paper's
controller, so the planner starts from the baseline and departs from it only where its rollouts pay.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

from ..physics import config as C
from ..physics.elementary import cos_sin
from ..physics.trajectory import OBS_LINEAR, OBS_OFF, OBS_X0, OBS_X1, OBS_Y0, OBS_Y1
from ..rl.choice import candidate_table
from ..rl.reward import REWARD_TERMS
from ..rl.task import FormationTask
from .options import option_values


@dataclass(frozen=True)
class PlannerSettings:
    """The planner's settings (defaults chosen on validation seeds by ``research/tune_planner.py``)."""

    samples: int = 16  #: K candidates per episode, including the zero and the nominal sequence
    horizon: int = 15  #: H steps looked ahead (dt = 0.1 s in every suite)
    iterations: int = 1  #: MPPI updates per control step
    noise: float = 0.5  #: standard deviation of the residual perturbations (actions are in [-1, 1])
    temperature: float = 0.05  #: MPPI temperature, in cost units
    residual_scale: float = 1.0  #: the env's residual scale the planner acts in (fraction of U_max)
    collision_weight: float = 100.0  #: cost of a step in collision (tracking costs are O(0.01-1))
    clearance_margin: float = 0.2  #: m; clearance below it is shaped
    clearance_weight: float = 1.0
    seed: int = 0  #: of the perturbations
    #: 1: the same K candidates (constant residuals) at every control step and no warm start (module docstring)
    fixed: int = 0
    #: 1: plan from the sensed state and straight-line obstacle tracks (module docstring)
    observed: int = 0
    #: sensed positions per obstacle that ``observed=1`` fits its straight lines to
    track: int = 10

    def __post_init__(self) -> None:
        for name in ("fixed", "observed"):
            v = getattr(self, name)
            if v not in (0, 1) or isinstance(v, bool):
                raise ValueError(f"planner {name} must be 0 or 1, got {v!r}")
        if self.fixed and self.iterations != 1:
            raise ValueError(f"planner fixed=1 has one set of candidates: iterations must be 1, got {self.iterations}")
        for name in ("samples", "horizon", "iterations", "track"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"planner {name} must be an integer >= 1, got {v!r}")
        for name in ("noise", "residual_scale", "collision_weight", "clearance_weight"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"planner {name} must be finite and >= 0, got {v!r}")
        for name in ("temperature", "clearance_margin"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"planner {name} must be finite and > 0, got {v!r}")

    @property
    def env_steps_per_control_step(self) -> int:
        """Simulated environment steps per control step and scored episode."""
        return self.samples * self.horizon * self.iterations


def parse_planner_spec(spec: str) -> PlannerSettings:
    """``planner`` or ``planner:samples=32,horizon=20,noise=0.4`` -> :class:`PlannerSettings`."""
    if spec == "planner":
        return PlannerSettings()
    head, _, opts = spec.partition(":")
    if head != "planner" or not opts:
        raise ValueError(f"expected planner or planner:NAME=VALUE,..., got {spec!r}")
    types = {f.name: f.type for f in fields(PlannerSettings)}
    return replace(PlannerSettings(), **option_values(opts, types, "planner"))



#: observed=1: added to the rollouts' sensor-noise seeds, so that they do not draw the scored episode's noise
OBSERVED_NOISE_SEED_OFFSET = 0x5EED


def measurement_step(task: FormationTask) -> np.ndarray:
    """(B,) the step whose poses the task's environments sense now: ``k`` less the measurement delay (at rest
    before 0), as ``sim.core._sense_1`` measures; ``k`` without sensing."""
    cfg = task.batch.cfg
    delay = np.minimum(cfg[:, C.DELAY].astype(np.int64), task.state.hist_pos.shape[1])
    delay = np.where(cfg[:, C.SENSING_ON] > 0.5, delay, 0)
    return np.maximum(task.state.k - delay, 0).astype(float)


class Planner:
    """The MPPI planner as a policy ``act(obs, task)`` (``make_policy("planner")`` wraps it): the residuals (B, 2N) of the scored task's B
    environments. Keeps one nominal sequence per environment (reset when an episode starts), with
    ``observed=1`` its obstacle tracks, and one rollout task per scored task shape. ``stats`` counts control steps, simulated environment steps and wall time."""

    def __init__(self, settings: PlannerSettings | None = None) -> None:
        self.settings = settings or PlannerSettings()
        self.rng = np.random.default_rng(self.settings.seed)
        self._key: tuple | None = None
        self._rollouts: dict[int, FormationTask] = {}  # rollout tasks by their number of environments
        self._rollout_kwargs: dict[str, Any] = {}
        self._nominal: np.ndarray | None = None
        self.stats = {"control_steps": 0, "env_steps": 0, "wall_s": 0.0}
        self._fixed: dict[int, np.ndarray] = {}  # fixed=1's candidates per action size
        # observed=1: per scored environment, the last `track` sensed obstacle positions (B, track, O, 2) and
        # their measurement times in steps (B, track), newest last; how many are this episode's (B,); and the
        # step counter of the newest (B,)
        self._tracks: np.ndarray | None = None
        self._track_t: np.ndarray | None = None
        self._tracked: np.ndarray | None = None
        self._track_k: np.ndarray | None = None

    def env_kwargs(self) -> dict[str, Any]:
        return {"action_mode": "residual", "residual_scale": self.settings.residual_scale}

    # ---------------------------------------------------------------------------------------------------
    def _prepare(self, task: FormationTask) -> None:
        if task.action_mode == "direct":
            raise ValueError("the planner plans residuals; the task's action_mode is 'direct'")
        s = self.settings
        key = (task._scenario_key, task.n, task.num_envs, task.residual_scale, task.residual_gate,
               task.terminate_on_collision, task.k_obs, tuple(task.weights.tolist()), task.observation_frame)  # fmt: skip
        if key != self._key:
            # same source (its controller included) and settings (the residual gate included) as the scored
            # task, so that its snapshot rows restore into this one and a candidate's residual acts as it would
            weights = {f"w_{name}": float(w) for name, w in zip(REWARD_TERMS, task.weights, strict=True)}
            self._rollout_kwargs = dict(scenario=task.source, action_mode="residual", residual_scale=task.residual_scale,
                                        residual_gate=task.residual_gate, n_nearest_obstacles=task.k_obs,
                                        observation_frame=task.observation_frame,
                                        terminate_on_collision=task.terminate_on_collision, **weights)  # fmt: skip
            self._rollouts = {}
            self._key = key
            self._nominal = np.zeros((task.num_envs, s.horizon, task.action_size))
            self._tracks = np.zeros((task.num_envs, s.track, task.batch.n_obstacles, 2))
            self._track_t = np.zeros((task.num_envs, s.track))
            self._tracked = np.zeros(task.num_envs, dtype=np.int64)
            self._track_k = np.full(task.num_envs, -2, dtype=np.int64)
        # a new episode starts from the paper's controller
        self._nominal[task.elapsed == 0] = 0.0
        if s.observed:
            self._extend_tracks(task)

    def _extend_tracks(self, task: FormationTask) -> None:
        """observed=1: add the obstacle positions sensed at this step to the tracks (see the module docstring)."""
        k = task.state.k
        push = (k != self._track_k) | (task.elapsed == 0)
        fresh = push & ((k != self._track_k + 1) | (task.elapsed == 0))
        self._tracked[fresh] = 0
        self._tracks[push, :-1] = self._tracks[push, 1:]
        self._track_t[push, :-1] = self._track_t[push, 1:]
        self._tracks[push, -1] = task.ev.s_obs_pos[push]
        self._track_t[push, -1] = measurement_step(task)[push]
        self._tracked[push] = np.minimum(self._tracked[push] + 1, self.settings.track)
        self._track_k[:] = k

    def _obstacle_lines(self, task: FormationTask) -> tuple[np.ndarray, np.ndarray]:
        """observed=1: each obstacle's straight line, fitted by least squares to its last sensed positions:
        its velocity (B, O, 2) and its position (B, O, 2) at the time of the newest measurement."""
        m = self._tracked  # (B,) samples of this episode: the newest m of the track
        steps = self._track_t - self._track_t[:, -1:]  # (B, track) their times in steps, the newest at 0
        track = self.settings.track
        w = (np.arange(track)[None, :] >= track - m[:, None]).astype(float)  # (B, track): this episode's samples
        t_mean = (w * steps).sum(1) / m
        p_mean = np.einsum("bt,btoj->boj", w, self._tracks) / m[:, None, None]
        dev = (steps - t_mean[:, None]) * w  # (B, track)
        var = (dev**2).sum(1)
        cov = np.einsum("bt,btoj->boj", dev, self._tracks - p_mean[:, None])
        slope = np.divide(cov, var[:, None, None], out=np.zeros_like(cov), where=var[:, None, None] > 0)
        return slope / task.dt, p_mean - slope * t_mean[:, None, None]

    def _believe_observed(self, task: FormationTask, ro: FormationTask, rows: np.ndarray) -> None:
        """observed=1: replace the truth in the rollout task (its environments restored from the scored task's
        environments ``rows``) by what a policy observes (module docstring)."""
        ev, st, bt = task.ev, ro.state, ro.batch
        st.pos[:] = ev.s_pos[rows]
        st.psi[:] = ev.s_psi[rows]
        st.restart_history()
        st.noise_seed[:] = st.noise_seed + OBSERVED_NOISE_SEED_OFFSET
        ro.ev.cs[:] = cos_sin(st.psi)  # the integration starts from these, as the kernels compute them
        vel, pos = self._obstacle_lines(task)
        t_seen = self._track_t[rows, -1] * task.dt  # the time of the newest measurement
        on = bt.obs_kind != OBS_OFF
        start = pos[rows] - vel[rows] * t_seen[:, None, None]
        par = bt.obs_par
        par[..., OBS_X0] = np.where(on, start[..., 0], par[..., OBS_X0])
        par[..., OBS_Y0] = np.where(on, start[..., 1], par[..., OBS_Y0])
        par[..., OBS_X1] = np.where(on, vel[rows][..., 0], par[..., OBS_X1])
        par[..., OBS_Y1] = np.where(on, vel[rows][..., 1], par[..., OBS_Y1])
        bt.obs_kind[:] = np.where(on, OBS_LINEAR, OBS_OFF)

    def _rollout_task(self, num_envs: int) -> FormationTask:
        if num_envs not in self._rollouts:
            self._rollouts[num_envs] = FormationTask(num_envs, **self._rollout_kwargs)
        return self._rollouts[num_envs]

    def rollout_costs(self, task: FormationTask, candidates: np.ndarray, envs: np.ndarray | None = None) -> np.ndarray:
        """Roll ``candidates`` (B, K, H, 2N) out from the scored task's current state; their costs (B, K).
        ``envs`` (B',): only those environments of the task, ``candidates`` then (B', K, H, 2N); they are rolled
        out in a task of the next power of two of B' rows (the rest repeat the first), so that a few sizes of
        rollout tasks serve every count."""
        s = self.settings
        b, k, h, a = candidates.shape
        n = task.n
        if envs is None:
            ro, source, pad = self._rollout_task(b * k), np.arange(b), 0
        else:
            rows_b = 1 << max(0, int(b - 1).bit_length())
            ro, pad = self._rollout_task(rows_b * k), rows_b - b
            source = np.concatenate([envs, np.repeat(envs[:1], pad)])
            candidates = np.concatenate([candidates, np.repeat(candidates[:1], pad, axis=0)])
            b = rows_b
        rows = np.repeat(source, k)
        ro.set_state(task.get_residual_state(rows))  # a choice task's picks are residuals of the same task
        if s.observed:
            self._believe_observed(task, ro, rows)
        cost = np.zeros(b * k)
        flat = candidates.reshape(b * k, h, a)
        for j in range(h):
            ro.step(flat[:, j])
            ev = ro.ev
            qf, qp = ev.qf_err, ev.qp_err
            track = ((qf[:, : n - 1] ** 2).mean(axis=1) + (qf[:, n - 1 :] ** 2).mean(axis=1)
                     + qp[:, 0] ** 2 + qp[:, 1] ** 2 + qp[:, 2] ** 2)  # fmt: skip
            near = np.maximum(0.0, 1.0 - ev.clearance / s.clearance_margin)
            cost += s.collision_weight * ev.collision + track + s.clearance_weight * near**2
        self.stats["env_steps"] += b * k * h
        return (cost / h).reshape(b, k)[: b - pad]

    def fixed_candidates(self, action_size: int) -> np.ndarray:
        """(K, H, 2N) the candidates of ``fixed=1``: the zero sequence, then K - 1 residuals of ``seed`` (the
        first step of MPPI's first perturbations), each held over the horizon."""
        if action_size in self._fixed:
            return self._fixed[action_size]
        s = self.settings
        # the env's choice candidates are drawn the same way (rl/choice.py): with C = samples and the horizon's
        # draw, a pick of action_mode="choice" is one of these
        table = candidate_table(s.samples, action_size, noise=s.noise, seed=s.seed, draw_steps=s.horizon)
        cand = np.repeat(table[:, None], s.horizon, axis=1)
        self._fixed[action_size] = cand
        return cand

    def candidate_costs(self, task: FormationTask) -> tuple[np.ndarray, np.ndarray]:
        """``fixed=1``: the candidates (K, H, 2N) and their rollout costs (B, K) from the task's current state,
        as a call would plan them. Like a call it keeps state: with ``observed=1`` it extends the obstacle
        tracks by this step, so it is called at every step of the episodes, in order, as the planner is."""
        if not self.settings.fixed:
            raise ValueError("candidate_costs needs the fixed planner (fixed=1): MPPI's candidates change every call")
        cand = self.fixed_candidates(task.action_size)
        return cand, self.held_costs(task, np.repeat(cand[None, :, 0], task.num_envs, axis=0))

    def held_costs(self, task: FormationTask, residuals: np.ndarray, envs: np.ndarray | None = None) -> np.ndarray:
        """(B, K) the rollout costs of each environment's own K residuals (B, K, 2N), each held over the horizon
        (K = ``samples``), from the task's current state. Like a call of the planner it first adds this step
        to the obstacle tracks of ``observed=1``, so it is called at every step of the episodes, in order.
        ``envs`` (B',): cost only those environments (``residuals`` (B', K, 2N)); the tracks of all are kept."""
        s = self.settings
        count = task.num_envs if envs is None else len(envs)
        want = (count, s.samples, task.action_size)
        if residuals.shape != want:
            raise ValueError(f"held_costs: residuals {residuals.shape}, expected (envs, samples, action size) = {want}")
        self._prepare(task)
        if count == 0:
            return np.zeros((0, s.samples))
        held = np.repeat(residuals[:, :, None], s.horizon, axis=2)
        return self.rollout_costs(task, held, None if envs is None else np.asarray(envs, dtype=np.int64))

    def mppi_weights(self, cost: np.ndarray) -> np.ndarray:
        """(B, K) ``w_k = exp(-(S_k - min S) / temperature)`` of the costs (B, K), normalised per row."""
        w = np.exp(-(cost - cost.min(axis=1, keepdims=True)) / self.settings.temperature)
        return w / w.sum(axis=1, keepdims=True)

    def __call__(self, obs: np.ndarray, task: FormationTask) -> np.ndarray:
        t0 = time.perf_counter()
        s = self.settings
        if s.fixed:
            cand, cost = self.candidate_costs(task)
            first = np.einsum("bk,ka->ba", self.mppi_weights(cost), cand[:, 0])
            self.stats["control_steps"] += 1
            self.stats["wall_s"] += time.perf_counter() - t0
            return first
        self._prepare(task)
        b, a = task.num_envs, task.action_size
        nominal = self._nominal
        for _ in range(s.iterations):
            eps = self.rng.normal(0.0, s.noise, size=(b, s.samples, s.horizon, a))
            cand = np.clip(nominal[:, None] + eps, -1.0, 1.0)
            cand[:, 0] = 0.0  # the paper's controller
            if s.samples > 1:
                cand[:, 1] = nominal  # the warm-started plan itself
            nominal = np.einsum("bk,bkha->bha", self.mppi_weights(self.rollout_costs(task, cand)), cand)
        first = nominal[:, 0].copy()
        self._nominal = np.concatenate([nominal[:, 1:], np.zeros((b, 1, a))], axis=1)
        self.stats["control_steps"] += 1
        self.stats["wall_s"] += time.perf_counter() - t0
        return first


def describe(settings: PlannerSettings) -> dict[str, Any]:
    return {**asdict(settings), "env_steps_per_control_step_per_episode": settings.env_steps_per_control_step}
