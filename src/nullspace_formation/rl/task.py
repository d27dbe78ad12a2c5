"""The RL task over B environments: episodes, actions, observations, rewards and episode ends.

:class:`FormationTask` is the one implementation behind every front end: the gymnasium Env (B = 1), the
native VectorEnv, the SB3 VecEnv adapter and the PettingZoo env. It owns a core :class:`~.core.Batch`, the
:class:`~.core.State` and the :class:`~.core.Evaluation` at that state, and calls only core, family and
observation functions; it never writes physics. Each environment draws its episodes from its own
``numpy.random.Generator``, so environment ``i`` of a task behaves exactly as a task of one environment given
the same generator.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from functools import cached_property, lru_cache
from itertools import accumulate
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces

from ..physics import config as C
from ..scenarios.batching import batch_from_scenarios
from ..scenarios.family import N_UNIFORMS, Family, load_any
from ..scenarios.scenario import Scenario, controller_with
from ..sim import core
from ..sim.core import Evaluation, check_indices
from . import choice
from .frames import to_reference_frame
from .observation import OBS_CLIP, nearest_source_distance, obs_size
from .reward import DEFAULT_WEIGHTS, REWARD_TERMS, reward_weights
from .snapshot import SNAPSHOT_VERSION, TaskSnapshot, check_snapshot, scenario_key
from .streams import Streams
from .transition import Restarts, bind_step, clip_actions, gather_info, restart, step_bound, transition
from .validation import ACTION_MODES, WEIGHTS, check_setting, check_task_kwargs  # noqa: F401 (ACTION_MODES is re-exported)
from .warmup import ensure_path_compiled, path_of

_F32, _F64 = np.dtype(np.float32), np.dtype(np.float64)

#: The info keys of the weighted reward terms, one per entry of ``REWARD_TERMS`` (``reward_shape``, ...): flat
#: numeric keys, so that every RL library can batch the info (no nested dicts).
REWARD_INFO_KEYS = tuple(f"reward_{name}" for name in REWARD_TERMS)


class InfoLayout(NamedTuple):
    """Where each value of an environment's info lies in the array :func:`~.transition.gather_info` fills:
    ``time`` an index of it read flat (a scalar); the (x, y) pairs (``positions``, the obstacles') slices of
    its rows; the other arrays slices of it read flat, ``(k, ...)`` for the 0-d ones (``clearance``, each of
    ``reward_terms``); ``obstacle_active`` and ``collision`` of the flags ``bits`` (a slice of it read flat)
    as bools."""

    time: int
    positions: slice
    headings: slice
    obstacle_positions: slice
    obstacle_velocities: slice
    obstacle_active: slice
    baseline_action: slice
    shape_error: slice
    posture_error: slice
    phi: slice
    clearance: tuple
    collision: tuple
    reward_terms: tuple
    bits: slice


class FormationTask:
    """B environments of the formation task, stepped together by the batched core.

    Args:
        num_envs: B.
        scenario: a name under ``envs/`` (scenario or family), a path, a :class:`Scenario` or a
            :class:`Family`; default ``"random"`` (``envs/random.toml``).
        action_mode: ``"residual"``: ``U = U_c + a * residual_scale * U_max`` (``a = 0`` is the analytical
            controller, bit for bit); ``"direct"``: ``U = a * U_max``; ``"choice"``: ``a`` in ``[0, C)`` picks
            the residual ``candidates[a]`` (:mod:`.choice`; pick 0 is the zero residual). ``U_max = (u_max,
            omega_max)`` of the scenario's robot table. Actions are clipped to ``[-1, 1]``; the actuator
            limits, when on, clip ``U`` in the core.
        residual_scale: fraction of ``U_max`` that a residual of 1 adds.
        residual_gate: ``None`` (default), or a distance ``g`` (m, > 0, residual mode only): robot ``i``'s
            residual is scaled by ``clip(2 - d_i / g, 0, 1)``, ``d_i`` its distance to the nearest obstacle or
            free robot in the observation the action answered (its K slots, as sensed). Full within ``g``, none
            beyond ``2 g``: away from obstacles the robot runs the paper's controller, whatever the action.
        n_candidates: C of ``action_mode="choice"`` (default 32, the observed planner's candidates).
        decision_gate: ``None`` (default: every step is a decision), or a distance (m, > 0, choice mode only):
            a pick is asked for only where an obstacle or free robot comes within it of a robot in the next
            ``decision_lookahead`` seconds (default 2); elsewhere the controller acts whatever the action, and
            :meth:`action_masks` allows pick 0 alone (:mod:`.choice`).
        observation_frame: ``"world"`` (default) or ``"reference"``: the observation's planar vectors turned
            into the frame of the reference velocity (:mod:`.frames`).
        n_robots: N for a family (3-6); for a fixed scenario it must match.
        w_<term>: the weight of each reward term of :data:`.reward.REWARD` (``w_shape``, ``w_collision``, ...),
            finite and >= 0; the others keep their defaults.
        terminate_on_collision: end the episode (terminated) at the first collision.
        n_nearest_obstacles: K obstacle slots in the observation.
        controller: ``[controller]`` fields that override the scenario's or family's (e.g.
            ``{"inter_robot_avoidance": True}``), validated as the TOML table is.
        fresh_outputs: each :meth:`step` writes into new arrays (state, evaluation, ``obs``, ``reward``,
            ``terms``, ``terminated``, ``truncated``, ``inputs``), so that arrays and views handed out after
            earlier steps are never modified and a front end can return them without copying (the native
            vector env does); otherwise the task reuses its buffers (the single env copies what it returns).
            Call :meth:`detach` before a :meth:`reset_envs` outside a step in this mode.
    """

    def __init__(
        self,
        num_envs: int,
        scenario: str | Scenario | Family | None = None,
        *,
        action_mode: str = "residual",
        residual_scale: float = 0.3,
        residual_gate: float | None = None,
        n_candidates: int | None = None,
        decision_gate: float | None = None,
        decision_lookahead: float = choice.DEFAULT_LOOKAHEAD_S,
        observation_frame: str = "world",
        n_robots: int | None = None,
        terminate_on_collision: bool = True,
        n_nearest_obstacles: int = 4,
        controller: dict[str, Any] | None = None,
        fresh_outputs: bool = False,
        **weights: float,
    ) -> None:
        unknown = [k for k in weights if k not in DEFAULT_WEIGHTS]
        if unknown:
            raise TypeError(f"FormationTask got an unexpected keyword argument {unknown[0]!r} (the reward weights "
                            f"are {', '.join(DEFAULT_WEIGHTS)})")  # fmt: skip
        # every argument checked before any work (rl/validation.py): no coercion, documented ranges
        kw = check_task_kwargs({"num_envs": num_envs, "scenario": scenario, "action_mode": action_mode,
                                "residual_scale": residual_scale,
                                "residual_gate": residual_gate, "n_candidates": n_candidates,
                                "decision_gate": decision_gate, "decision_lookahead": decision_lookahead,
                                "observation_frame": observation_frame,
                                "n_robots": n_robots, **{**DEFAULT_WEIGHTS, **weights},
                                "terminate_on_collision": terminate_on_collision,
                                "n_nearest_obstacles": n_nearest_obstacles, "fresh_outputs": fresh_outputs})  # fmt: skip
        num_envs, residual_scale, n_robots = kw["num_envs"], kw["residual_scale"], kw["n_robots"]
        terminate_on_collision, n_nearest_obstacles = kw["terminate_on_collision"], kw["n_nearest_obstacles"]
        weights = reward_weights(**{w: kw[w] for w in WEIGHTS})
        self.num_envs = int(num_envs)
        src = load_any("random" if scenario is None else scenario)
        if controller is not None:
            src = replace(src, controller=controller_with(src.controller, controller))
        if isinstance(src, Family):
            if n_robots is not None:
                src = src.with_robots(int(n_robots))
            self.family: Family | None = src
            self.scenario: Scenario | None = None
            self.batch, self.state = src.empty_batch(self.num_envs)
            self._template = None
        else:
            if n_robots is not None and int(n_robots) != src.n:
                raise ValueError(f"{src.source}: n_robots={n_robots} but the scenario has {src.n} robots")
            self.family = None
            self.scenario = src
            self.batch, self.state = batch_from_scenarios([src] * self.num_envs)
            self._template = self.state.take(slice(0, 1)).copy()
        self.source = src
        # how episodes start: (family parameters, family horizon, fixed start), as transition.restart takes them
        fam = self.family
        self._start = (None, 0.0, self._template) if fam is None else (fam.params(), fam.horizon_s, None)
        self.n = self.batch.n
        self.action_mode = action_mode
        self.u_max = self.batch.cfg[:, [C.U_MAX, C.W_MAX]].copy()  # (B, 2)
        self.residual_scale = float(residual_scale)
        self.residual_gate = kw["residual_gate"]
        # choice mode: the candidate residuals (C, 2N) and where a pick is asked for (rl/choice.py)
        self.candidates = (choice.candidate_table(kw["n_candidates"] or choice.DEFAULT_CANDIDATES, 2 * self.n)
                           if action_mode == "choice" else None)  # fmt: skip
        self.decision_gate = kw["decision_gate"]
        self.decision_lookahead = kw["decision_lookahead"]
        self.observation_frame = observation_frame
        self.weights = weights
        self.terminate_on_collision = bool(terminate_on_collision)
        self.k_obs = int(n_nearest_obstacles)
        self.horizon = self.batch.horizon.copy()
        self.dt = float(self.batch.cfg[0, C.DT])
        self.fresh_outputs = bool(fresh_outputs)
        self._next = self.state.copy()
        self.ev = Evaluation.empty(self.batch)
        self.elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self.obs = np.zeros((self.num_envs, obs_size(self.n, self.k_obs)), dtype=np.float32)
        self.inputs = np.zeros((self.num_envs, self.batch.n_robots, 2))
        self.reward = np.zeros(self.num_envs)
        self.terms = np.zeros((self.num_envs, len(REWARD_TERMS)))
        self.terminated = np.zeros(self.num_envs, dtype=bool)
        self.truncated = np.zeros(self.num_envs, dtype=bool)
        # the serial step's arguments bound once per pair of state buffers (transition.bind_step): the checked
        # actions go to ``_acts``
        self._want = (self.num_envs, self.action_size)
        self._acts = np.zeros(self._want)
        self._bound: list[tuple] = []
        self._step_info: np.ndarray | None = None  # the info numbers of environment 0 the last step gathered
        # the first task of a path compiles its kernels, under the cache's lock (see rl/warmup.py)
        ensure_path_compiled(path_of(self.num_envs), FormationTask, progress=_to_stderr)

    # ---------------------------------------------------------------------------------------------------
    @property
    def residual_scale(self) -> float:
        return self._residual_scale

    @residual_scale.setter
    def residual_scale(self, value: float) -> None:
        value = float(check_setting("residual_scale", value))  # also when set later (SB3's set_attr)
        self._residual_scale = value
        self._scale = self.u_max * (value if self.action_mode != "direct" else 1.0)

    def action_gate(self) -> np.ndarray:
        """(B, N) the factor of each robot's residual under ``residual_gate`` (ones without one), from the
        current observation: the one the policy acts on."""
        if self.residual_gate is None:
            return np.ones((self.num_envs, self.n))
        d = nearest_source_distance(self.obs, self.n, self.k_obs)
        return np.clip(2.0 - d / self.residual_gate, 0.0, 1.0)

    def decisions(self) -> np.ndarray:
        """(B,) whether the current observation asks for a pick (choice mode; everywhere without a
        ``decision_gate``, and in the other modes)."""
        if self.action_mode != "choice":
            return np.ones(self.num_envs, dtype=bool)
        return choice.decisions(self.obs, self.n, self.k_obs, self.decision_gate, self.decision_lookahead)

    def action_masks(self) -> np.ndarray:
        """(B, C) the valid picks at the current observation (choice mode): all C where it asks for a pick,
        pick 0 (the paper's controller) alone elsewhere. The method sb3-contrib's ``MaskablePPO`` calls."""
        if self.candidates is None:
            raise ValueError(f"action masks are of action_mode='choice'; this task's is {self.action_mode!r}")
        return choice.action_masks(self.decisions(), len(self.candidates))

    @property
    def observation_size(self) -> int:
        return self.obs.shape[1]

    @property
    def action_size(self) -> int:
        """2N: the residual (or command) the core applies, in every mode (a pick selects one of 2N values)."""
        return 2 * self.n

    def single_observation_space(self) -> spaces.Box:
        return spaces.Box(-OBS_CLIP, OBS_CLIP, shape=(self.observation_size,), dtype=np.float32)

    def single_action_space(self) -> spaces.Box | spaces.Discrete:
        if self.candidates is not None:
            return spaces.Discrete(len(self.candidates))
        return spaces.Box(-1.0, 1.0, shape=(self.action_size,), dtype=np.float32)

    def residuals_of(self, picks: Any) -> np.ndarray:
        """(B, 2N) the residuals that choice actions ``picks`` (B,) apply: their candidates where the
        observation asks for a pick, the zero residual elsewhere (checked as :meth:`step` checks them)."""
        idx = choice.check_choice_actions(picks, self.num_envs, len(self.candidates))
        return np.where(self.decisions()[:, None], self.candidates[idx], 0.0)

    # ---------------------------------------------------------------------------------------------------
    def reset_envs(self, idx: np.ndarray, rngs: list[np.random.Generator] | Streams) -> None:
        """Start new episodes in environments ``idx``, each drawn from its generator: ``rngs`` is a list of
        generators, one per entry of ``idx``, or the :class:`~.streams.Streams` of all B environments (the
        draws of environment ``idx[q]`` come from stream ``idx[q]``)."""
        idx = check_indices(idx, self.num_envs)
        if idx.size == 0:
            return
        self._step_info = None
        if isinstance(rngs, Streams):
            if len(rngs) != self.num_envs:
                raise ValueError(f"Streams of {len(rngs)} environments for a task of {self.num_envs}")
            u, seeds = rngs.episode_draws(idx)
        else:
            rngs = list(rngs)
            if len(rngs) != idx.size:
                raise ValueError(f"one generator per index needed: {len(rngs)} generators, {idx.size} indices")
            u, seeds = episode_draws(rngs)
        # the family's draw or the fixed start, then seeds, pose history, evaluation and observation of
        # environments idx, in place, in one compiled call (the one a step with restarts makes)
        restart(self.state, self.batch, self.ev, idx, u, seeds, *self._start, self.k_obs, self.obs, self.elapsed,
                self.inputs, self.reward, self.terms, self.terminated, self.truncated)  # fmt: skip
        if self.observation_frame == "reference":
            to_reference_frame(self.obs, self.n, self.k_obs, idx)

    def check_actions(self, actions: Any, out: np.ndarray | None = None) -> np.ndarray:
        """Validate ``actions`` (B, 2N): ValueError naming the expected shape, or the index of a NaN / inf;
        finite values outside ``[-1, 1]`` are clipped. Written into ``out`` (B, 2N) float64 when given (whose
        contents are then undefined if the actions are refused), else into a new array."""
        a = np.asarray(actions)
        want = self._want
        if a.shape != want:
            if a.size == self.num_envs * self.action_size and a.ndim == 1 and self.num_envs == 1:
                a = a.reshape(want)
            else:
                raise ValueError(f"action must have shape {want if self.num_envs > 1 else (self.action_size,)}, "
                                 f"got {a.shape}")  # fmt: skip
        dt = a.dtype
        if dt is not _F32 and dt is not _F64:  # (numpy's own descriptors of native float32 and float64)
            if dt.kind not in "biuf":
                raise ValueError(f"action must be real numbers, got dtype {a.dtype}")
            if dt != np.float32 and dt != np.float64:  # ints, float16, long double: to float64 first
                a = np.asarray(a, dtype=np.float64)  # (a long double beyond float64's range becomes inf here)
        # C-ordered, aligned and writeable (copies only when not): numba compiles one kernel per array type, and
        # read-only or unaligned arrays are types of their own
        if not a.flags.carray:
            a = np.array(a, order="C")
        checked = np.empty(want) if out is None else out
        bad = clip_actions(a, checked)  # one compiled pass: the numbers of np.clip(a as float64, -1, 1)
        if bad >= 0:
            first = divmod(bad, self.action_size)
            where = first[1] if self.num_envs == 1 else first
            raise ValueError(f"action has a non-finite value ({a[first]}) at index {where}")
        return checked

    def detach(self) -> None:
        """Continue on copies of the task's arrays, so that the arrays handed out so far are left as they are
        (``fresh_outputs`` mode, before a :meth:`reset_envs` that is not part of a step)."""
        self._bound.clear()
        self._step_info = None
        self.state = self.state.copy()
        self.ev = Evaluation(*(np.copy(getattr(self.ev, f)) for f in self.ev.__dataclass_fields__))
        for name in ("obs", "inputs", "reward", "terms", "terminated", "truncated"):
            setattr(self, name, getattr(self, name).copy())

    def step(self, actions: Any, restart: np.ndarray | None = None, rngs: Streams | None = None) -> None:
        """Step every environment (validated ``actions`` (B, 2N)); results in ``obs``, ``reward``,
        ``terminated``, ``truncated``, ``terms``, ``inputs``, ``state`` and ``ev``.

        One compiled pass (:func:`~nullspace_formation.rl.transition.transition`): the commands (the baseline
        ``ev.u_base`` plus ``a * residual_scale * U_max``, or ``a * U_max`` in direct mode; free robots keep
        their own), the core step (advance, then evaluate), the observation and the reward.

        ``restart`` (B,) bool: these environments start a new episode instead, drawn from their streams in
        ``rngs``, in the same pass (their actions are checked, then ignored): the same numbers as stepping
        them and then calling :meth:`reset_envs` on them."""
        # a step of the task's own buffers on the calling thread runs its bound arguments (transition.bind_step)
        bound = restart is None and not self.fresh_outputs and self.num_envs < core.PARALLEL_MIN_BATCH
        a = self.check_actions(self.residuals_of(actions) if self.candidates is not None else actions,
                               self._acts if bound else None)  # fmt: skip
        if self.residual_gate is not None:
            a *= np.repeat(self.action_gate(), 2, axis=1)
        restarts = None
        if restart is not None:
            mask = np.ascontiguousarray(restart, dtype=np.bool_)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"restart must be a bool mask of shape ({self.num_envs},), got {mask.shape}")
            idx = np.flatnonzero(mask)
            if idx.size:
                if not isinstance(rngs, Streams) or len(rngs) != self.num_envs:
                    raise ValueError(f"step(restart=...) needs the Streams of the {self.num_envs} environments "
                                     f"(rngs), got {type(rngs).__name__}")  # fmt: skip
                u, seeds = rngs.episode_draws(idx)
                restarts = Restarts(mask, u, seeds, *self._start)
        self._step_info = None
        if bound:
            # a single environment's step also gathers its info (the next infos(0) hands it out)
            self._step_info = step_bound(self._bound_step(), 0 if self.num_envs == 1 else -1)
            if self.observation_frame == "reference":
                to_reference_frame(self.obs, self.n, self.k_obs)
            self.state, self._next = self._next, self.state
            return
        if self.fresh_outputs:
            nxt, ev = self.state.empty_like(), Evaluation.empty(self.batch)
            obs, inputs = np.empty_like(self.obs), np.empty_like(self.inputs)
            rew, terms = np.empty_like(self.reward), np.empty_like(self.terms)
            term, trunc = np.empty_like(self.terminated), np.empty_like(self.truncated)
        else:  # the task's own buffers; the evaluation is updated in place
            nxt, ev = self._next, self.ev
            obs, inputs, rew, terms, term, trunc = (self.obs, self.inputs, self.reward, self.terms,
                                                    self.terminated, self.truncated)  # fmt: skip
        transition(self.state, self.ev, a, self._scale, self.action_mode != "direct", self.batch, self.k_obs,
                   self.weights, self.horizon, self.terminate_on_collision, self.elapsed, nxt, ev, inputs, obs,
                   terms, rew, term, trunc, restarts)  # fmt: skip
        if self.observation_frame == "reference":  # every row is new: the kernel wrote them all
            to_reference_frame(obs, self.n, self.k_obs)
        if not self.fresh_outputs:
            self._next = self.state
        self.state, self.ev = nxt, ev
        self.obs, self.inputs, self.reward, self.terms, self.terminated, self.truncated = (
            obs, inputs, rew, terms, term, trunc)  # fmt: skip

    def _bound_step(self):
        """The bound arguments of a step from ``state`` into ``_next`` (made at the first such step). The state
        buffers alternate: two entries, found by the identity of what they bound."""
        st, nxt, ev, scale = self.state, self._next, self.ev, self._scale
        for entry in self._bound:
            if entry[0] is st and entry[1] is nxt and entry[2] is ev and entry[3] is scale:
                return entry[4]
        if len(self._bound) >= 2:  # more would be stale ones
            self._bound.clear()
        call = bind_step(st, ev, self._acts, scale, self.action_mode != "direct", self.batch, self.k_obs,
                         self.weights, self.horizon, self.terminate_on_collision, self.elapsed, nxt, ev, self.inputs,
                         self.obs, self.terms, self.reward, self.terminated, self.truncated)  # fmt: skip
        self._bound.append((st, nxt, ev, scale, call))
        return call

    def __getstate__(self) -> dict[str, Any]:
        # the bound arguments are numba objects (not picklable) and refer to this task's own arrays: made anew
        return {**self.__dict__, "_bound": [], "_step_info": None}

    # ---------------------------------------------------------------------------------------------------
    def infos(self, i: int | None = None) -> dict[str, Any]:
        """The true state and diagnostics: batched over B, or of environment ``i`` alone.

        Copies, except the batched arrays in ``fresh_outputs`` mode: read-only views of arrays that no later
        step writes (some of them are the state the next step starts from)."""
        if i is not None:
            return self._info_of(int(i))
        n = self.n
        st, ev = self.state, self.ev
        s = slice(None)
        own = _read_only if self.fresh_outputs else np.copy
        ub = ev.u_base[s, :n]
        out = {
            "time": st.k[s] * self.dt,
            "positions": own(st.pos[s, :n]),
            "headings": own(st.psi[s, :n]),
            "obstacle_positions": own(ev.obs_pos[s]),
            "obstacle_velocities": own(ev.obs_vel[s]),
            "obstacle_active": self.batch.obs_kind[s] != 0,
            "baseline_action": own(ub.reshape(ub.shape[:-2] + (2 * n,))),
            "shape_error": own(ev.qf_err[s]),
            "posture_error": own(ev.qp_err[s]),
            "phi": own(ev.phi[s, :n]),
            "clearance": own(ev.clearance[s]),
            "collision": own(ev.collision[s]),
        }
        for j, key in enumerate(REWARD_INFO_KEYS):
            out[key] = own(self.terms[s, j])
        if self.candidates is not None:  # the convention of masked learners: the picks valid at this observation
            out["action_mask"] = self.action_masks()[s]
        if self.batch.n_free:
            out["free_robot_positions"] = own(st.pos[s, n:])
        return out

    def _info_of(self, i: int) -> dict[str, Any]:
        """:meth:`infos` of environment ``i``: the same keys, values and types, as views of a new array that
        one compiled call fills (:func:`~.transition.gather_info`; the bound step of a single environment
        fills them itself): every info owns its arrays, no later step writes them."""
        if not -self.num_envs <= i < self.num_envs:
            raise IndexError(f"environment index {i} is out of range for a task of {self.num_envs}")
        i %= self.num_envs
        n = self.n
        if self._step_info is not None and i == 0:  # filled by the step itself; handed out once
            pairs = self._step_info
            self._step_info = None
        else:
            st, ev = self.state, self.ev
            pairs = gather_info(i, n, self.dt, st.k, st.pos, st.psi, ev.obs_pos, ev.obs_vel, ev.u_base, ev.qf_err,
                                ev.qp_err, ev.phi, ev.clearance, ev.collision, self.batch.obs_kind, self.terms)  # fmt: skip
        lay = self._info_layout
        f = pairs.reshape(-1)  # a view: pairs is new and C-ordered
        bits = f[lay.bits].astype(bool)
        out = {
            "time": f[lay.time],
            "positions": pairs[lay.positions],
            "headings": f[lay.headings],
            "obstacle_positions": pairs[lay.obstacle_positions],
            "obstacle_velocities": pairs[lay.obstacle_velocities],
            "obstacle_active": bits[lay.obstacle_active],
            "baseline_action": f[lay.baseline_action],
            "shape_error": f[lay.shape_error],
            "posture_error": f[lay.posture_error],
            "phi": f[lay.phi],
            "clearance": f[lay.clearance],
            "collision": bits[lay.collision],
        }
        for key, at in zip(REWARD_INFO_KEYS, lay.reward_terms, strict=True):
            out[key] = f[at]
        if self.candidates is not None:  # the convention of masked learners: the picks valid at this observation
            out["action_mask"] = self.action_masks()[i]
        if self.batch.n_free:
            out["free_robot_positions"] = self.state.pos[i, n:].copy()
        return out

    @cached_property
    def _info_layout(self) -> InfoLayout:
        """Where :func:`~.transition.gather_info` puts each info value (:class:`InfoLayout`)."""
        n, o, t = self.n, self.batch.n_obstacles, self.terms.shape[1]
        # the blocks of the array read flat, in the order gather_info writes them
        widths = {"pairs": 2 * (n + 2 * o), "baseline_action": 2 * n, "headings": n, "shape_error": 2 * n - 3,
                  "posture_error": 3, "phi": n, "clearance": 1, "reward_terms": t, "time": 1, "bits": o + 1}  # fmt: skip
        start = dict(zip(widths, accumulate(widths.values(), initial=0), strict=False))  # (the total left over)
        block = {key: slice(start[key], start[key] + w) for key, w in widths.items()}
        return InfoLayout(
            time=start["time"], positions=slice(0, n), headings=block["headings"],
            obstacle_positions=slice(n, n + o), obstacle_velocities=slice(n + o, n + 2 * o),
            obstacle_active=slice(0, o), baseline_action=block["baseline_action"], shape_error=block["shape_error"],
            posture_error=block["posture_error"], phi=block["phi"], clearance=(start["clearance"], ...),
            collision=(o, ...), reward_terms=tuple((start["reward_terms"] + j, ...) for j in range(t)),
            bits=block["bits"],
        )  # fmt: skip

    # ---------------------------------------------------------------------------------------------------
    # snapshots (rl/snapshot.py): the core objects through their take / assign methods only
    _OUTPUTS = ("horizon", "elapsed", "obs", "inputs", "reward", "terms", "terminated", "truncated")

    def _settings(self) -> tuple:
        return (self.action_mode, self.residual_scale, self.residual_gate, tuple(self.weights.tolist()),
                self.terminate_on_collision, self.observation_frame)  # fmt: skip

    def get_residual_state(self, indices: Any = None) -> TaskSnapshot:
        """:meth:`get_state` as the residual task of the same settings would give it: a choice task's state is
        that task's (a pick is one of its residuals), so a model that plans residuals restores it."""
        snap = self.get_state(indices)
        if self.action_mode != "choice":
            return snap
        return replace(snap, settings=("residual", *snap.settings[1:]))

    def get_state(self, indices: Any = None) -> TaskSnapshot:
        """A :class:`~.snapshot.TaskSnapshot` (copies) of environments ``indices`` (default all, in order):
        :meth:`set_state` of it, then the same steps, gives the same numbers bit for bit."""
        idx = np.arange(self.num_envs) if indices is None else check_indices(indices, self.num_envs, "indices")
        return TaskSnapshot(
            version=SNAPSHOT_VERSION, scenario=self.source.name, scenario_key=self._scenario_key, n=self.n,
            n_nearest_obstacles=self.k_obs, settings=self._settings(),
            # an index array (not a slice) makes every array a copy
            state=self.state.take(idx), ev=self.ev.take(idx), batch=self.batch.take(idx),
            **{name: getattr(self, name)[idx] for name in self._OUTPUTS},
        )  # fmt: skip

    def set_state(self, snapshot: TaskSnapshot, indices: Any = None) -> None:
        """Restore environments ``indices`` (default all) from ``snapshot``: one row per index, in order, or
        one row written into every index; the rows may come from other environments of a task like this one.
        ValueError naming the mismatch when the snapshot is of another scenario, N, K, settings, episode
        length or number of environments."""
        check_snapshot(snapshot, TaskSnapshot, "FormationTask")
        if indices is None:
            idx = np.arange(self.num_envs)
            if snapshot.num_envs != self.num_envs:
                raise ValueError(f"the snapshot holds {snapshot.num_envs} environments, this task has "
                                 f"{self.num_envs} (pass indices to restore some of them)")  # fmt: skip
        else:
            idx = check_indices(indices, self.num_envs, "indices")
            if snapshot.num_envs not in (1, idx.size):
                raise ValueError(f"the snapshot holds {snapshot.num_envs} environments, indices select {idx.size} "
                                 "(a snapshot of one environment can be written into any number)")  # fmt: skip
            if np.unique(idx).size != idx.size:
                raise ValueError(f"indices must not repeat, got {idx}")
        self._check_compatible(snapshot)
        self._step_info = None
        if np.any(snapshot.horizon != self.horizon[idx]):
            raise ValueError(f"the snapshot's episode length (horizon {snapshot.horizon} steps) differs from "
                             f"this task's ({self.horizon[idx]})")  # fmt: skip
        if self.fresh_outputs:  # arrays handed out earlier stay as they are
            self.detach()
        self.batch.assign(idx, snapshot.batch)
        self.state.assign(idx, snapshot.state)
        self.ev.assign(idx, snapshot.ev)
        for name in self._OUTPUTS[1:]:
            getattr(self, name)[idx] = getattr(snapshot, name)

    def _check_compatible(self, snapshot: TaskSnapshot) -> None:
        """ValueError naming the first difference between ``snapshot``'s scenario, N, K or settings and this
        task's."""
        if snapshot.n != self.n:
            raise ValueError(f"the snapshot has N = {snapshot.n} robots, this task N = {self.n}")
        if snapshot.n_nearest_obstacles != self.k_obs:
            raise ValueError(f"the snapshot has K = {snapshot.n_nearest_obstacles} observed obstacle slots "
                             f"(n_nearest_obstacles), this task K = {self.k_obs}")  # fmt: skip
        if snapshot.scenario_key != self._scenario_key:
            raise ValueError(f"the snapshot is of scenario {snapshot.scenario!r} ({snapshot.scenario_key}), this "
                             f"task runs {self.source.name!r} ({self._scenario_key})")  # fmt: skip
        names = ("action_mode", "residual_scale", "residual_gate", "reward weights", "terminate_on_collision",
                 "observation_frame")
        for name, theirs, ours in zip(names, snapshot.settings, self._settings(), strict=True):
            if theirs != ours:
                raise ValueError(f"the snapshot has {name} = {theirs!r}, this task {ours!r}")

    @cached_property
    def _scenario_key(self) -> str:
        return scenario_key(self.source)


def _to_stderr(msg: str) -> None:
    print(f"nullspace_formation: {msg}", file=sys.stderr, flush=True)


def episode_draws(rngs: list[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
    """What each generator draws for one episode: ``N_UNIFORMS`` uniforms in [0, 1), then the sensor-noise
    seed; returns ``u`` (len(rngs), N_UNIFORMS) and ``seeds`` (len(rngs),) int64. (:class:`~.streams.Streams`
    draws the same numbers from its streams in compiled code.)"""
    u = np.empty((len(rngs), N_UNIFORMS))
    seeds = np.empty(len(rngs), dtype=np.int64)
    for row, rng in enumerate(rngs):
        u[row] = rng.random(N_UNIFORMS)
        seeds[row] = rng.integers(0, 2**62)  # the episode's sensor-noise seed
    return u, seeds


def _read_only(x: np.ndarray) -> np.ndarray:
    """A read-only view: some batched infos are views of the state the next step starts from."""
    v = x.view()
    v.flags.writeable = False
    return v


def info_at(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """The info of environment ``i`` from batched :meth:`FormationTask.infos`."""
    return {k: v[i] for k, v in infos.items()}


def with_masks(infos: dict[str, Any], num_envs: int, mask: np.ndarray | None = None) -> dict[str, Any]:
    """Gymnasium's vector ``info`` layout: every key beside a ``_key`` boolean mask, the sub-environments that
    report it. ``mask`` None: all of them (one read-only array, shared by the keys and by the steps of an env of
    ``num_envs``); otherwise a read-only copy of ``mask`` (B,), shared by the keys."""
    if mask is None:
        mask = _all_true(num_envs)
    else:
        mask = np.array(mask, dtype=bool)
        mask.flags.writeable = False
    out: dict[str, Any] = {}
    for k, v in infos.items():
        out[k] = v
        out[f"_{k}"] = mask
    return out


@lru_cache(maxsize=16)
def _all_true(num_envs: int) -> np.ndarray:
    """A read-only view of a read-only array: its flag cannot be set back (the mask is shared)."""
    base = np.ones(num_envs, dtype=bool)
    base.flags.writeable = False
    return base.view()
