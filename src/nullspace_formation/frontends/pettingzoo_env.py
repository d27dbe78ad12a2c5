"""PettingZoo ``ParallelEnv``: each formation robot is an agent (a thin front end over the batched task).

``nullspace_formation.parallel_env(**kwargs)`` takes the gymnasium env's kwargs (``scenario``,
``action_mode``, ``residual_scale``, ``n_robots``, reward weights, ``terminate_on_collision``,
``n_nearest_obstacles``, ``render_mode``) and runs the same :class:`~nullspace_formation.rl.task.FormationTask`:
joint zero residual actions are the analytical controller, and the trajectory is the gymnasium env's on the
same seed, bit for bit.

Agents ``robot_0 .. robot_{N-1}`` (robot_0 is the paper's R1, the apex). Each agent's action is its own
``Box(-1, 1, (2,))`` ``(a_u, a_omega)``: a residual on its baseline command, or a direct command, as in the
gymnasium env. Each agent observes ``agent_obs_size(N, K) = (2N - 3) + 5 + N + 9 + 5K + 4(N - 1)`` values
(48 for N = 3, K = 4), float32, clipped to +-100:

==============================  ==========================================================  ============
index (offsets)                 meaning                                                     scale
==============================  ==========================================================  ============
``0 .. m-1``                    shared shape errors (rho~ in m, beta~ in rad)               1, pi
``m .. m+2``                    shared posture errors ``x~_c, y~_c`` (m), ``theta~`` (rad)  2, 2, pi
``m+3, m+4``                    reference velocity (m/s)                                    0.5
``m+5 .. m+4+N``                one-hot agent index (robot_0 is the apex)                   1
``o+0, 1``  (``o = m+5+N``)     own position relative to the formation centroid (m)         2
``o+2, 3``                      own ``cos psi``, ``sin psi``                                1
``o+4, 5``                      own velocity ``(u, omega)`` of the last step                u_max, omega_max
``o+6, 7``                      own baseline command ``(u_c, omega_c)``                     u_max, omega_max
``o+8``                         own potential ``phi_i``                                     1
``o+9+5j .. +4``                obstacle slot j (nearest to the agent): present, dx, dy     1, 2, 2, 1, 1
                                relative to the agent, world vx, vy (free robots count)
``o+9+5K+4t .. +3``             teammate t (nearest first): dx, dy (m) relative to the      2, 2, 1, 1
                                agent, world vx, vy (m/s)
==============================  ==========================================================  ============

Rewards: one shared team reward, the gymnasium env's (every agent gets it). ``infos[agent]`` carries the
team's weighted terms (``reward_shape``, ``reward_posture``, ``reward_effort``, ``reward_collision``,
``reward_proximity``, ``reward_residual``) and the agent's own: ``effort`` (its ``(u/u_max)^2 + (omega/omega_max)^2``),
``phi`` (its potential), ``position``, ``heading``, ``baseline_action`` (its ``(u_c, omega_c)``), plus the
shared ``clearance``, ``collision``, ``shape_error``, ``posture_error``. A collision (when
``terminate_on_collision``) terminates every agent; the horizon truncates every agent.

Example::

    import nullspace_formation
    env = nullspace_formation.parallel_env(scenario="paper_exp1")
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() * 0 for a in env.agents}   # zero residual: the baseline
        obs, rewards, terms, truncs, infos = env.step(actions)
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from ..rl.observation import OBS_CLIP, agent_obs_size, agent_observe
from ..rl.task import REWARD_INFO_KEYS, FormationTask
from ..rl.validation import check_setting
from .env import RESET_OPTIONS, check_reset_options, check_seed


class NullSpaceFormationParallelEnv(ParallelEnv):
    """The formation as a PettingZoo ``ParallelEnv`` (see the module docstring)."""

    metadata = {"name": "nullspace_formation_v0", "render_modes": ["rgb_array"], "render_fps": 10,
                "is_parallelizable": True}  # fmt: skip

    def __init__(self, scenario: Any = None, render_mode: str | None = None, max_episode_steps: int | None = None,
                 **kwargs: Any) -> None:  # fmt: skip
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        steps = check_setting("max_episode_steps", max_episode_steps)
        self.task = FormationTask(1, scenario, **kwargs)
        if steps is not None:
            self.task.horizon[:] = steps
        self.render_mode = render_mode
        n = self.task.n
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        size = agent_obs_size(n, self.task.k_obs)
        self._obs_spaces = {a: spaces.Box(-OBS_CLIP, OBS_CLIP, (size,), np.float32) for a in self.possible_agents}
        self._act_spaces = {a: spaces.Box(-1.0, 1.0, (2,), np.float32) for a in self.possible_agents}
        self.state_space = self.task.single_observation_space()
        self.metadata = dict(self.metadata, render_fps=round(1.0 / self.task.dt))
        self._rng = seeding.np_random(None)[0]
        self._renderer = None
        self._closed = False

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_spaces[agent]

    # ---------------------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if self._closed:
            raise RuntimeError("NullSpaceFormationParallelEnv: reset() called on a closed environment")
        # a warning, not an error: PettingZoo's own API test resets with an option no env knows
        check_reset_options(options, RESET_OPTIONS, "NullSpaceFormationParallelEnv", refuse=False)
        if seed is not None:
            self._rng = seeding.np_random(check_seed(seed))[0]
        self.task.reset_envs(np.zeros(1, dtype=np.int64), [self._rng])
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos()

    def step(self, actions: dict[str, Any]):
        if self._closed:
            raise RuntimeError("NullSpaceFormationParallelEnv: step() called on a closed environment")
        if not self.agents:
            raise RuntimeError("NullSpaceFormationParallelEnv: the episode is over; call reset()")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self.possible_agents]
        if missing or extra:
            raise ValueError(f"actions must have one entry per agent {self.agents}; missing {missing}, unknown {extra}")
        joint = np.empty((1, 2 * self.task.n))
        for i, a in enumerate(self.possible_agents):
            v = np.asarray(actions[a])
            if v.shape != (2,):
                raise ValueError(f"action of {a} must have shape (2,), got {v.shape}")
            joint[0, 2 * i : 2 * i + 2] = v
        t = self.task
        t.step(joint)
        obs = self._observations()
        infos = self._infos()
        r = float(t.reward[0])
        term = bool(t.terminated[0])
        trunc = bool(t.truncated[0])
        rewards = {a: r for a in self.agents}
        terms = {a: term for a in self.agents}
        truncs = {a: trunc for a in self.agents}
        if term or trunc:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def _observations(self) -> dict[str, np.ndarray]:
        t = self.task
        o = agent_observe(t.state, t.ev, t.batch, t.k_obs)[0]
        return {a: o[i] for i, a in enumerate(self.possible_agents)}

    def _infos(self) -> dict[str, dict[str, Any]]:
        t = self.task
        team = t.infos(0)
        u = t.inputs[0]
        out = {}
        for i, a in enumerate(self.possible_agents):
            eff = (u[i, 0] / t.u_max[0, 0]) ** 2 + (u[i, 1] / t.u_max[0, 1]) ** 2
            out[a] = {
                "position": team["positions"][i], "heading": team["headings"][i], "phi": team["phi"][i],
                "baseline_action": team["baseline_action"][2 * i : 2 * i + 2], "effort": float(eff),
                "clearance": team["clearance"], "collision": team["collision"], "shape_error": team["shape_error"],
                "posture_error": team["posture_error"], "time": team["time"],
            }  # fmt: skip
            out[a].update((k, team[k]) for k in REWARD_INFO_KEYS)
        return out

    def render(self):
        if self.render_mode is None:
            return None
        from .render import FrameRenderer

        if self._renderer is None:
            self._renderer = FrameRenderer()
        return self._renderer.frame(self.task, 0)

    def close(self) -> None:
        self._renderer = None
        self._closed = True

    def state(self) -> np.ndarray:
        """The gymnasium env's observation (the whole formation), as a global state for centralised critics."""
        return self.task.obs[0].copy()


def parallel_env(**kwargs: Any) -> NullSpaceFormationParallelEnv:
    """A PettingZoo ``ParallelEnv`` of the formation; kwargs as ``gym.make("NullSpaceFormation-v0")``."""
    return NullSpaceFormationParallelEnv(**kwargs)
