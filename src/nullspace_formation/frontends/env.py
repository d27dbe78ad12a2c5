"""``NullSpaceFormation-v0``: the gymnasium environment (a thin front end over the batched core)."""

from __future__ import annotations

import numbers
import warnings
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding

from ..rl.snapshot import SNAPSHOT_VERSION, EnvSnapshot, check_snapshot
from ..rl.task import FormationTask
from ..rl.validation import check_bool

#: The keys ``reset(options=...)`` accepts: none (gymnasium passes ``options={}`` or None).
RESET_OPTIONS: tuple[str, ...] = ()


class NullSpaceFormationEnv(gym.Env):
    r"""
    ## Description

    A formation of N unicycle robots (N = 3 by default, 3-6 supported) keeps its shape and follows a
    reference trajectory among static and moving obstacles. The analytical baseline is the null-space
    controller of Leica et al. (primary task: shape and obstacle avoidance through a fictitious potential
    and its time derivative; secondary task, in the null space of the shape Jacobian: posture and trajectory
    tracking). In the default ``residual`` action mode a zero action *is* that controller, bit for bit, and
    a policy learns a correction on top of it. Equations and conventions: the project's ``docs/design.md`` and
    ``docs/reproduction.md``.

    ## Action Space

    ``Box(-1, 1, (2N,), float32)``: ``(a_u, a_omega)`` per robot, robot 1 first.

    - ``action_mode="residual"`` (default): ``U_i = U_c,i + a_i * residual_scale * (u_max, omega_max)``.
    - ``action_mode="direct"``: ``U_i = a_i * (u_max, omega_max)``.
    - ``residual_gate=g`` (m, residual mode; default ``None``): robot i's residual is scaled by
      ``clip(2 - d_i / g, 0, 1)``, ``d_i`` its distance to the nearest observed obstacle or free robot: away
      from obstacles the robot runs the paper's controller whatever the action.
    - ``action_mode="choice"``: ``Discrete(C)`` (``n_candidates``, default 32), a pick among fixed candidate
      residuals (``task.candidates``; pick 0 is the zero residual, the others the observed planner's fixed
      candidates). With ``decision_gate=D`` (m) a pick is asked for only where a source comes within ``D`` of a
      robot in the next ``decision_lookahead`` s (default 2); elsewhere pick 0 acts whatever the action, and
      :meth:`action_masks` (also ``info["action_mask"]``) allows pick 0 alone (sb3-contrib's ``MaskablePPO``).

    ``u_max = 0.75 m/s``, ``omega_max = 1.75 rad/s`` unless the scenario's ``[robot]`` table says otherwise.
    A finite action outside the box is clipped to it; an action of the wrong shape raises ``ValueError``
    naming the expected shape; a NaN or inf raises ``ValueError`` naming its index. The actuator limits
    (when the scenario turns them on) clip ``U`` after this. Robots outside the formation (the paper's
    Experiment 2) are not controlled by the action; they run their own avoidance.

    ## Observation Space

    ``Box(-100, 100, (D,), float32)`` with ``D = (2N - 3) + 5 + 9N + 5K`` (55 for N = 3, K = 4); every entry
    is scaled to O(1) and clipped to +-100, so it is always finite. ``m = 2N - 3``.

    | index                | observation                                                   | unit       | scale   |
    |----------------------|---------------------------------------------------------------|------------|---------|
    | 0 .. N-2             | shape errors ``rho~_2 .. rho~_N`` (``q_fd - q_f``)            | m          | 1       |
    | N-1 .. m-1           | shape errors ``beta~_3 .. beta~_N``                           | rad        | pi      |
    | m, m+1               | posture errors ``x~_c, y~_c``                                 | m          | 2       |
    | m+2                  | posture error ``theta~``                                      | rad        | pi      |
    | m+3, m+4             | reference velocity ``dx_d, dy_d``                             | m/s        | 0.5     |
    | m+5+9i + 0, 1        | robot i's position relative to the formation centroid        | m          | 2       |
    | m+5+9i + 2, 3        | ``cos psi_i``, ``sin psi_i``                                  | -          | 1       |
    | m+5+9i + 4, 5        | robot i's velocity ``(u, omega)`` over the last step          | m/s, rad/s | u_max, omega_max |
    | m+5+9i + 6, 7        | baseline command ``(u_c, omega_c)`` of robot i                | m/s, rad/s | u_max, omega_max |
    | m+5+9i + 8           | robot i's potential ``phi_i``                                 | -          | 1       |
    | m+5+9N+5j + 0        | 1 if obstacle slot j is filled, else 0                        | -          | 1       |
    | m+5+9N+5j + 1, 2     | obstacle j's position relative to the formation centroid      | m          | 2       |
    | m+5+9N+5j + 3, 4     | obstacle j's velocity                                         | m/s        | 1       |

    The K slots (``n_nearest_obstacles``, default 4) hold the obstacles and free robots nearest the
    centroid, nearest first, zero-padded.

    ## Rewards

    Per step, with the errors at the new state and the commands ``U`` applied:

    ``r = -(w_shape * |q~_f|^2 + w_posture * (x~_c^2 + y~_c^2 + theta~^2)
    + w_effort * mean_i((u_i/u_max)^2 + (omega_i/omega_max)^2) + w_collision * [collision]
    + w_proximity * max(0, 1 - clearance / 0.2 m) + w_residual * mean_i(a_2i^2 + a_2i+1^2))``

    with defaults ``w_shape = 1``, ``w_posture = 1``, ``w_effort = 0.01``, ``w_collision = 10``,
    ``w_proximity = 0``, ``w_residual = 0`` (distances in m, angles in rad; ``a`` the action, in residual mode
    the correction to the paper's controller). ``info["reward_shape"]``, ``info["reward_posture"]``,
    ``info["reward_effort"]``, ``info["reward_collision"]``, ``info["reward_proximity"]`` and
    ``info["reward_residual"]`` hold the six weighted terms (their sum is the reward). The rewards are costs (<= 0): with ``terminate_on_collision=True`` an
    early end also ends the costs, so a learner can find ending the episode attractive; ``train.py`` trains
    with ``terminate_on_collision=False`` and the collision penalty on every step in contact.

    ## Starting State

    With the default family (``envs/random.toml``): a reference trajectory (sinusoid, line, circle,
    lemniscate or waypoints) with random size, frequency and speed (0.2-0.4 m/s), the robots scattered up to
    0.3 m around the desired formation at the reference start, headings within +-60 deg of the reference
    direction, and 0-4 obstacles near the path, half of them moving at 0.1-0.6 m/s. A fixed scenario (for
    example ``scenario="paper_exp1"``) starts every episode identically.

    ## Episode End

    - Termination: a collision (a robot's control point closer than 0.35 m to an obstacle centre, or two
      robots closer than 0.4 m), when ``terminate_on_collision`` (default True).
    - Truncation: the scenario's horizon (``horizon_s / dt`` steps: 500 steps of 0.1 s for the default
      family), by the env itself: the env is registered without ``max_episode_steps``, so ``gym.make`` adds
      no ``TimeLimit`` unless you pass ``max_episode_steps=`` (a shorter limit). A collision on the last step
      sets both flags (as gymnasium's ``TimeLimit`` does).

    ## Info

    At reset and at every step: ``time`` (s), ``positions`` (N, 2), ``headings`` (N,),
    ``obstacle_positions`` (O, 2), ``obstacle_velocities`` (O, 2), ``obstacle_active`` (O,) (O obstacle slots;
    empty slots are False), ``baseline_action`` (2N,) the analytical controller's command
    ``(u_1, omega_1, ...)`` in m/s and rad/s, ``shape_error`` (2N-3,), ``posture_error`` (3,), ``phi`` (N,)
    each robot's potential, ``clearance`` (m, smallest distance minus its collision threshold),
    ``collision`` (bool), the weighted reward terms ``reward_shape``, ``reward_posture``, ``reward_effort``,
    ``reward_collision``, ``reward_proximity`` (all 0 at reset), and ``free_robot_positions`` (M, 2) when the
    scenario has free robots. Every value is a number or a numeric array (no nested dicts), so that any
    RL library can batch it.

    ## Arguments

    ```python
    import gymnasium as gym, nullspace_formation
    env = gym.make("NullSpaceFormation-v0", scenario=None, action_mode="residual", residual_scale=0.3,
                   residual_gate=None, n_candidates=None, decision_gate=None, decision_lookahead=2.0, n_robots=None, w_shape=1.0, w_posture=1.0, w_effort=0.01, w_collision=10.0,
                   w_proximity=0.0, w_residual=0.0, terminate_on_collision=True, stagger_episodes=False,
                   n_nearest_obstacles=4, render_mode=None)
    ```

    - ``scenario``: a name under ``envs/`` (``"random"``, ``"paper_exp1"``, ...), a path to a TOML file, or
      a :class:`~nullspace_formation.scenarios.scenario.Scenario` / :class:`~nullspace_formation.scenarios.family.Family`.
    - ``n_robots``: N for a family (3-6); a fixed scenario has its own N.
    - ``stagger_episodes``: the first episode after a seeded (or the first) reset ends after a number of steps
      drawn from the seed, 1 to the horizon (:class:`EpisodeStagger`); the episodes after it run the horizon.
    - ``render_mode``: ``"rgb_array"`` (uint8 H x W x 3) or ``"human"`` (a matplotlib window).

    ## Version History

    - v0: initial version (core: DESIGN §1-§6; interface: DESIGN §7). Later in v0, without changing a
      number: the native vector env returns its arrays without copying, and its ``info`` arrays are
      read-only views; the reward terms are flat info keys (``reward_shape``, ...) instead of the nested
      ``reward_terms`` dict; the native vector env takes ``autoreset_mode``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, scenario: Any = None, render_mode: str | None = None, stagger_episodes: bool = False,
                 **kwargs: Any) -> None:  # fmt: skip
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.stagger_episodes = check_bool("stagger_episodes", stagger_episodes)
        self.task = FormationTask(1, scenario, **kwargs)
        self._stagger = EpisodeStagger(1) if self.stagger_episodes else None
        self._first_reset = True
        self.render_mode = render_mode
        self.observation_space = self.task.single_observation_space()
        self.action_space = self.task.single_action_space()
        self.metadata = dict(self.metadata, render_fps=round(1.0 / self.task.dt))
        self._renderer = None
        self._viewer = None
        self._closed = False
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if self._closed:
            raise RuntimeError("NullSpaceFormationEnv: reset() called on a closed environment")
        check_reset_options(options, RESET_OPTIONS, "NullSpaceFormationEnv")
        seed = check_seed(seed)
        super().reset(seed=seed)
        self.task.reset_envs(np.zeros(1, dtype=np.int64), [self.np_random])
        # a single env cannot tell its first reset from an autoreset of a SyncVectorEnv: it cuts the episode of
        # a seeded reset, and of the first one
        if self._stagger is not None and (seed is not None or self._first_reset):
            self._stagger.seed(0, seed)
            self._stagger.cut(self.task, np.zeros(1, dtype=np.int64))
        self._first_reset = False
        self._needs_reset = False
        if self.render_mode == "human":
            self.render()
        return self.task.obs[0].copy(), self._info()

    def step(self, action: Any):
        if self._closed:
            raise RuntimeError("NullSpaceFormationEnv: step() called on a closed environment")
        if self._needs_reset:
            raise RuntimeError("NullSpaceFormationEnv: call reset() before step()")
        a = np.asarray(action)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        t = self.task
        t.step(a[None])
        terminated = bool(t.terminated[0])
        truncated = bool(t.truncated[0])
        self._needs_reset = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return t.obs[0].copy(), float(t.reward[0]), terminated, truncated, self._info()

    def _info(self) -> dict[str, Any]:
        return self.task.infos(0)

    def action_masks(self) -> np.ndarray:
        """(C,) bool, ``action_mode="choice"``: the picks valid at the current observation (all of them where it
        asks for a pick, pick 0 alone elsewhere; ``decision_gate``). sb3-contrib's ``MaskablePPO`` calls it."""
        return self.task.action_masks()[0]

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'.")
            return None
        from .render import FrameRenderer, HumanViewer

        if self._renderer is None:
            self._renderer = FrameRenderer()
        frame = self._renderer.frame(self.task, 0)
        if self.render_mode == "human":
            if self._viewer is None:
                self._viewer = HumanViewer(self.metadata["render_fps"])
            self._viewer.show(frame)
            return None
        return frame

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self._renderer = None
        self._closed = True

    # ---------------------------------------------------------------------------------------------------
    # snapshots (rl/snapshot.py); copy.deepcopy and pickle
    def get_state(self) -> EnvSnapshot:
        """An :class:`~nullspace_formation.rl.snapshot.EnvSnapshot` of everything that determines what the env
        does next (copies): :meth:`set_state` of it, then the same actions, gives the same observations,
        rewards, flags and info bit for bit, also across ``reset()`` (the snapshot holds ``np_random``)."""
        return EnvSnapshot(SNAPSHOT_VERSION, self.task.get_state(), self.np_random.bit_generator.state,
                           self.np_random_seed, self._needs_reset)  # fmt: skip

    def set_state(self, snapshot: EnvSnapshot) -> None:
        """Continue from ``snapshot`` (:meth:`get_state` of this env or of one with the same scenario and
        arguments); ValueError naming the mismatch otherwise (scenario, N, K, settings, episode length)."""
        if self._closed:
            raise RuntimeError("NullSpaceFormationEnv: set_state() called on a closed environment")
        check_snapshot(snapshot, EnvSnapshot, "NullSpaceFormationEnv")
        self.task.set_state(snapshot.task)
        state = snapshot.np_random_state
        bit_generator = getattr(np.random, state["bit_generator"])()
        bit_generator.state = state
        self.np_random = np.random.Generator(bit_generator)  # (gymnasium then reports np_random_seed as -1)
        self._needs_reset = snapshot.needs_reset
        self._first_reset = False  # the snapshot's env had been reset: the next unseeded reset is not cut

    def __getstate__(self) -> dict[str, Any]:
        # the renderer's matplotlib figure and the human window are not state: the next render() makes them
        return {**self.__dict__, "_renderer": None, "_viewer": None}


#: Mixed into a reset's seed for the lengths of staggered first episodes: a stream apart from the episodes'
#: own draws, so that staggering shortens a first episode and changes nothing in it.
STAGGER_KEY = 0x57A6_6E12


class EpisodeStagger:
    """``stagger_episodes=True``: cuts the episode that a reset starts, in each of ``num_envs`` environments,
    after L steps, L drawn uniformly from 1 to the horizon.

    The episode is the one the reset drew, ended early by truncation (as a time limit ends one); the step
    counter starts at ``horizon - L``, so the episodes after it run the whole horizon. Environment i draws its
    lengths from a generator of its own, seeded by :meth:`seed` from its reset's seed (fresh entropy before
    any seed): a vector env's sub-environment i reset with ``seed=s`` cuts the same first episode as the single
    env reset with ``seed=s + i``. A vector env whose episodes all start together then has them end at
    different steps from the first iterations on (docs/env.md, "Staggered first episodes")."""

    def __init__(self, num_envs: int) -> None:
        self._rngs: list[np.random.Generator | None] = [None] * num_envs

    def seed(self, i: int, seed: int | None) -> None:
        """Environment ``i``'s lengths from ``seed`` on (None: fresh entropy)."""
        self._rngs[i] = np.random.default_rng(None if seed is None else [STAGGER_KEY, seed])

    def cut(self, task: FormationTask, idx: np.ndarray) -> None:
        """Cut the episodes just started in environments ``idx`` of ``task``."""
        for i in idx:
            if self._rngs[i] is None:
                self.seed(int(i), None)
            horizon = int(task.horizon[i])
            task.elapsed[i] = horizon - int(self._rngs[i].integers(1, horizon, endpoint=True))


def check_seed(seed: Any, name: str = "seed") -> int | None:
    """None or an integer >= 0 (Python or numpy: gymnasium's seeding takes Python ints only), as an int."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"{name} must be None or an integer >= 0, got {seed!r} ({type(seed).__name__})")
    if seed < 0:
        raise ValueError(f"{name} must be None or an integer >= 0, got {seed}")
    return int(seed)


def check_reset_options(options: Any, allowed: tuple[str, ...], owner: str, refuse: bool = True) -> dict[str, Any]:
    """``reset``'s ``options``: None or a dict whose keys are among ``allowed``. An unknown key is an error
    naming it, never ignored in silence: a misspelt option would otherwise change nothing. With ``refuse``
    off it is a warning instead (PettingZoo's API test resets with ``options={"options": 1}``)."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise TypeError(f"options must be None or a dict, got {options!r} ({type(options).__name__})")
    unknown = [k for k in options if k not in allowed]
    if unknown:
        takes = f"it takes only {list(allowed)}" if allowed else "it takes none"
        message = f"{owner}.reset: unknown options {unknown} ({takes})"
        if refuse:
            raise ValueError(message)
        warnings.warn(message + "; ignored", UserWarning, stacklevel=3)
    return {k: v for k, v in options.items() if k in allowed}


def seeded_generators(seed: Any, num_envs: int) -> list[np.random.Generator]:
    """Generators of ``num_envs`` sub-environments as gymnasium seeds them: ``seed + i`` for an int,
    one seed each for a list (or tuple, or array), fresh entropy for None."""
    return [seeding.np_random(s)[0] for s in sub_env_seeds(seed, num_envs)]


def sub_env_seeds(seed: Any, num_envs: int) -> list[int | None]:
    """The seeds of ``num_envs`` sub-environments as gymnasium gives them: ``seed + i`` for an int, one seed
    each for a list (or tuple, or array), None each for None (fresh entropy)."""
    if seed is None or (isinstance(seed, numbers.Integral) and not isinstance(seed, bool)):
        first = check_seed(seed)
        seeds: list[int | None] = [None if first is None else first + i for i in range(num_envs)]
    elif isinstance(seed, (list, tuple, np.ndarray)):
        seeds = [check_seed(s, f"seed[{i}]") for i, s in enumerate(seed)]
        if len(seeds) != num_envs:
            raise ValueError(f"seed: a list of seeds must have {num_envs} entries (one per sub-environment), "
                             f"got {len(seeds)}")  # fmt: skip
    else:
        raise TypeError(f"seed must be None, an integer >= 0 or a list of {num_envs} of them (one per "
                        f"sub-environment), got {seed!r} ({type(seed).__name__})")  # fmt: skip
    return seeds
