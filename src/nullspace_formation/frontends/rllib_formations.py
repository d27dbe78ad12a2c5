"""RLlib: B formations as one ``MultiAgentEnv`` whose agents are the robots of all of them (one core call).

RLlib's multi-agent env runners vectorise by making copies of an env (``num_envs_per_env_runner``), one
formation each behind ``ParallelPettingZooEnv``. :class:`FormationsMultiAgentEnv` steps ``num_formations``
formations of the batched :class:`~nullspace_formation.rl.task.FormationTask` in one call instead; its agent
ids span the formations: ``f{b}_robot_{i}`` is robot ``i`` of formation ``b``, with the PettingZoo env's
observation (:data:`~nullspace_formation.rl.observation.AGENT_OBSERVATION`) and action ``Box(-1, 1, (2,))``,
and the team reward of its formation. Map every agent to one policy for parameter sharing::

    from ray.tune.registry import register_env
    from nullspace_formation.frontends.rllib_formations import FormationsMultiAgentEnv
    register_env("formations", lambda cfg: FormationsMultiAgentEnv(cfg))   # env_config={"num_formations": 64}

The formations run in lockstep episodes: ``reset(seed=s)`` starts all of them (formation ``b`` as a single env
seeded ``s + b``; unseeded resets go on with each formation's own stream), a formation that ends (a collision
when ``terminate_on_collision``, the horizon) ends its robots, which leave the dicts, and the episode ends
(``"__all__"``) when every formation has ended. A formation that ended early idles (it is stepped with zero
actions, its results dropped) until then; with ``terminate_on_collision=False`` all formations end together at
the horizon.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from ray.rllib.env.multi_agent_env import MultiAgentEnv

from ..rl.observation import OBS_CLIP, agent_obs_size, agent_observe
from ..rl.streams import Streams
from ..rl.task import FormationTask
from ..rl.validation import check_setting
from .env import check_reset_options, check_seed, seeded_generators


class FormationsMultiAgentEnv(MultiAgentEnv):
    """``num_formations`` formations as one RLlib ``MultiAgentEnv`` (see the module docstring).

    Args:
        config: RLlib's ``env_config``: ``num_formations`` (B, default 16), ``max_episode_steps`` (default the
            scenario's horizon) and :class:`~nullspace_formation.rl.task.FormationTask`'s kwargs (``scenario``,
            ``n_robots``, ``action_mode`` ``"residual"`` or ``"direct"``, reward weights, ...).
    """

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        cfg = dict(config or {})
        b = cfg.pop("num_formations", 16)
        if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or b < 1:
            raise ValueError(f"num_formations must be an integer >= 1, got {b!r}")
        steps = check_setting("max_episode_steps", cfg.pop("max_episode_steps", None))
        if cfg.get("action_mode") == "choice":
            raise ValueError("FormationsMultiAgentEnv takes action_mode 'residual' or 'direct': a choice is one "
                             "pick per formation, not an action per robot")  # fmt: skip
        self.task = FormationTask(int(b), **cfg)
        if steps is not None:
            self.task.horizon[:] = steps
        self.num_formations, self.n = self.task.num_envs, self.task.n
        self.possible_agents = [f"f{f}_robot_{i}" for f in range(self.num_formations) for i in range(self.n)]
        self.agents = list(self.possible_agents)
        self._slot = {a: divmod(j, self.n) for j, a in enumerate(self.possible_agents)}  # id -> (formation, robot)
        obs_space = spaces.Box(-OBS_CLIP, OBS_CLIP, (agent_obs_size(self.n, self.task.k_obs),), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        super().__init__()
        self._streams = Streams(seeded_generators(None, self.num_formations))
        self._alive = np.zeros(self.num_formations, dtype=bool)  # formations whose episode goes on
        self._actions = np.zeros((self.num_formations, 2 * self.n))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        check_reset_options(options, (), type(self).__name__)
        seed = check_seed(seed)
        if seed is not None:
            self._streams = Streams(seeded_generators(seed, self.num_formations))
        self.task.reset_envs(np.arange(self.num_formations), self._streams)
        self._alive[:] = True
        self.agents = list(self.possible_agents)
        return self._observations(np.arange(self.num_formations)), {a: {} for a in self.agents}

    def step(self, action_dict: dict[str, Any]):
        if not self._alive.any():
            raise RuntimeError("FormationsMultiAgentEnv: every formation has ended; call reset()")
        a = self._actions
        a[:] = 0.0  # the formations that ended idle on zero actions
        for agent, act in action_dict.items():
            if agent not in self._slot:
                raise ValueError(f"unknown agent {agent!r} (agents are f<formation>_robot_<i>)")
            f, i = self._slot[agent]
            if not self._alive[f]:
                raise ValueError(f"agent {agent!r} has ended (its formation's episode is over)")
            v = np.asarray(act)
            if v.shape != (2,):
                raise ValueError(f"action of {agent} must have shape (2,), got {v.shape}")
            a[f, 2 * i : 2 * i + 2] = v
        missing = [x for x in self.agents if x not in action_dict]
        if missing:
            raise ValueError(f"actions missing for agents {missing[:6]}{' ...' if len(missing) > 6 else ''}")
        t = self.task
        t.step(a)
        live = np.flatnonzero(self._alive)
        term, trunc = t.terminated[live], t.truncated[live]
        obs = self._observations(live)
        rewards, terms, truncs = {}, {}, {}
        for f, r, te, tr in zip(live.tolist(), t.reward[live].tolist(), term.tolist(), trunc.tolist(), strict=True):
            for i in range(self.n):
                agent = f"f{f}_robot_{i}"
                rewards[agent], terms[agent], truncs[agent] = r, te, tr
        self._alive[live[term | trunc]] = False
        self.agents = [x for x in self.agents if self._alive[self._slot[x][0]]]
        ended = not self._alive.any()
        terms["__all__"] = ended and bool(term.all())
        truncs["__all__"] = ended and not terms["__all__"]
        return obs, rewards, terms, truncs, {x: {} for x in obs}

    def _observations(self, formations: np.ndarray) -> dict[str, np.ndarray]:
        """The observations of the robots of ``formations`` (k,): one array (D,) per agent id."""
        t = self.task
        aobs = agent_observe(t.state, t.ev, t.batch, t.k_obs)  # (B, N, D), a new array
        return {f"f{f}_robot_{i}": aobs[f, i] for f in formations.tolist() for i in range(self.n)}
