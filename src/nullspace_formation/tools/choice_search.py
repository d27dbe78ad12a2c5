"""A choice policy that searches: its M best-ranked candidates rolled out with a model, the cheapest acted on.

``--policy PATH.npz:search=M`` (``make_policy``). Where the choice policy's near gate is open, it ranks its
K candidates by their logits (:class:`.choice_policy.ChoicePolicy`), and the ``M`` best of them are rolled
out ``horizon`` steps, each residual held, with the model the observed planner plans with
(:class:`.planner.Planner` with ``observed=1``: from the sensed poses, the obstacles on the straight lines
fitted to their last ``track`` sensed positions, the rollouts' own sensor noise). Each is costed as the planner
costs its candidates (collision, tracking, clearance; :meth:`.planner.Planner.held_costs`), and the policy acts
with the cheapest; a tie goes to the better-ranked. Elsewhere it acts as the choice policy does (the zero
residual: the paper's controller).

The planner the choice policies were trained on rolls out all 32 candidates at every step; the ranking
decides which few are rolled out here. With ``M = 1`` the policy is the choice policy itself; with ``M = K``
it acts with the planner's cheapest candidate at the gated steps and the paper's controller elsewhere,
whatever was learned. How much a learned ranking is worth against M random candidates:
``research/search_prior.py`` (research/NOTES.md). Beyond the observation the search needs the model: the
formation's dynamics and its controller, and the straight-line obstacle tracks. Like the observed planner,
it plans from what is sensed, but its rollouts carry the true actuator state and the obstacles' presence.

Compute: ``B * M * horizon`` simulated environment steps per control step (all ``B`` environments are rolled
out, the gated ones acted on; a robot would need the rollouts only where the gate is open), counted in
``stats`` with the gated steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rl.task import FormationTask
from .choice_policy import ChoicePolicy
from .options import option_values
from .planner import Planner, PlannerSettings


@dataclass(frozen=True)
class SearchSettings:
    """How :class:`ChoiceSearch` searches: ``candidates`` (M) of the best-ranked, rolled out ``horizon`` steps
    (dt = 0.1 s in every suite), the obstacles tracked over their last ``track`` sensed positions. The horizon and
    the track are those of the planner the committed choice policies were trained on."""

    candidates: int
    horizon: int = 20
    track: int = 10

    def __post_init__(self) -> None:
        for name, option in (("candidates", "search"), ("horizon", "horizon"), ("track", "track")):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"choice policy option {option}={v!r}: must be an integer >= 1")

    def spec(self) -> str:
        """The options as ``PATH.npz:...`` takes them, the defaults left out: ``search=4`` or ``search=4,horizon=15``."""
        default = SearchSettings(self.candidates)
        extra = [f"{name}={getattr(self, name)}" for name in ("horizon", "track") if getattr(self, name) != getattr(default, name)]
        return ",".join([f"search={self.candidates}", *extra])


def split_search_spec(spec: str) -> tuple[str, str | None]:
    """``PATH.npz:OPTIONS`` or ``PATH.zip:OPTIONS`` -> (``PATH.npz``, ``OPTIONS``); any other spec -> (the spec,
    None)."""
    for suffix in (".npz", ".zip"):
        head, sep, opts = spec.rpartition(suffix + ":")
        if sep:
            return head + suffix, opts
    return spec, None


class TaskChoiceRanker:
    """A choice policy of ``action_mode="choice"`` (an SB3 model's logits, ``logits(obs)`` (B, C) float64): it
    acts with a pick, the valid one of the largest logit under the task's action masks (the lowest index
    among equal ones), and it is asked for one where the task's decision gate is open. ``name`` names it in
    errors."""

    def __init__(self, logits, observation_size: int, name: str) -> None:
        self.logits = logits
        self.observation_size = observation_size
        self.name = name

    def check_sizes(self, obs: np.ndarray, task: FormationTask) -> None:
        if task.candidates is None:
            raise ValueError(f"{self.name}: a choice policy acts on action_mode='choice', the task's is "
                             f"{task.action_mode!r}")  # fmt: skip
        if obs.shape[1] != self.observation_size:
            raise ValueError(f"{self.name}: the policy observes {self.observation_size} values, the task gives "
                             f"{obs.shape[1]} (another N or n_nearest_obstacles?)")  # fmt: skip

    def candidates_of(self, task: FormationTask) -> np.ndarray:
        return task.candidates

    def acting(self, obs: np.ndarray, task: FormationTask) -> np.ndarray:
        return task.decisions()

    def output(self, picks: np.ndarray, gated: np.ndarray, task: FormationTask) -> np.ndarray:
        return np.where(gated, picks, 0)

    def masked_logits(self, obs: np.ndarray, task: FormationTask) -> np.ndarray:
        """(B, C) the logits, -inf where the task's masks rule a pick out."""
        logits = self.logits(obs)
        if logits.shape[1] != len(task.candidates):
            raise ValueError(f"{self.name}: the policy picks among {logits.shape[1]} candidates, the task has "
                             f"{len(task.candidates)} (n_candidates)")  # fmt: skip
        return np.where(task.action_masks(), logits, -np.inf)

    def __call__(self, obs: np.ndarray, task: FormationTask) -> np.ndarray:
        self.check_sizes(obs, task)
        return self.masked_logits(obs, task).argmax(axis=1)


def parse_search_options(opts: str) -> SearchSettings:
    """``search=4`` or ``search=4,horizon=15,track=10`` (the part of ``PATH.npz:...`` after the colon)."""
    kw = option_values(opts, {"search": int, "horizon": int, "track": int}, "choice policy")
    if "search" not in kw:
        raise ValueError(f"choice policy options {opts!r}: search=M (how many candidates to roll out) is needed")
    return SearchSettings(candidates=kw.pop("search"), **kw)


class ChoiceSearch:
    """``act(obs, task)`` (B, 2N): at the gated steps, the cheapest of the choice policy's M best-ranked
    candidates under the observed model (module docstring); elsewhere the choice policy's own residual.

    Stateful, as the planner is: it keeps the obstacle tracks of the episodes it acts in, so it is called at
    every step of them, in order. ``stats``: control steps, gated environment-steps, simulated env-steps."""

    def __init__(self, policy: ChoicePolicy | TaskChoiceRanker, settings: SearchSettings) -> None:
        k = policy.candidates.shape[0] if isinstance(policy, ChoicePolicy) else None
        if k is not None and settings.candidates > k:
            raise ValueError(f"search={settings.candidates}: the policy has only {k} candidates")
        self.policy = policy
        self.settings = settings
        self.model = Planner(PlannerSettings(samples=settings.candidates, horizon=settings.horizon, observed=1,
                                             track=settings.track))  # fmt: skip
        self.stats = {"control_steps": 0, "gated": 0, "env_steps": 0}

    def __call__(self, obs: np.ndarray, task: FormationTask) -> np.ndarray:
        pol = self.policy
        pol.check_sizes(obs, task)
        if isinstance(pol, ChoicePolicy):
            logits, candidates = pol.logits(obs), pol.candidates
        else:
            logits, candidates = pol.masked_logits(obs, task), pol.candidates_of(task)
            if self.settings.candidates > len(candidates):
                raise ValueError(f"search={self.settings.candidates}: the task has only {len(candidates)} candidates")
        # stable: among equal logits the lower index ranks first, as the choice policy's argmax picks it
        ranked = np.argsort(-logits, axis=1, kind="stable")[:, : self.settings.candidates]  # (B, M)
        gated = pol.acting(obs, task)
        # the gated environments alone are rolled out (where the gate is shut the action is pick 0 whatever the
        # costs); the model is called at every step all the same, for every environment's obstacle tracks
        at = np.flatnonzero(gated)
        cost = np.zeros(ranked.shape)
        cost[at] = self.model.held_costs(task, candidates[ranked[at]], envs=at)
        best = ranked[np.arange(len(ranked)), cost.argmin(axis=1)]  # argmin: a tie goes to the better-ranked
        self.stats["control_steps"] += 1
        self.stats["gated"] += int(gated.sum())
        self.stats["env_steps"] = self.model.stats["env_steps"]
        if isinstance(pol, ChoicePolicy):
            return np.where(gated[:, None], candidates[best], 0.0)
        return pol.output(best, gated, task)
