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
``baselines/search_prior.py`` (docs/training.md). Beyond the observation the search needs the model: the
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
    """``PATH.npz:OPTIONS`` -> (``PATH.npz``, ``OPTIONS``); any other spec -> (the spec, None)."""
    head, sep, opts = spec.rpartition(".npz:")
    return (head + ".npz", opts) if sep else (spec, None)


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

    def __init__(self, policy: ChoicePolicy, settings: SearchSettings) -> None:
        k = policy.candidates.shape[0]
        if settings.candidates > k:
            raise ValueError(f"search={settings.candidates}: the policy has only {k} candidates")
        self.policy = policy
        self.settings = settings
        self.model = Planner(PlannerSettings(samples=settings.candidates, horizon=settings.horizon, observed=1,
                                             track=settings.track))  # fmt: skip
        self.stats = {"control_steps": 0, "gated": 0, "env_steps": 0}

    def __call__(self, obs: np.ndarray, task: FormationTask) -> np.ndarray:
        self.policy.check_sizes(obs, task)
        # stable: among equal logits the lower index ranks first, as the choice policy's argmax picks it
        ranked = np.argsort(-self.policy.logits(obs), axis=1, kind="stable")[:, : self.settings.candidates]  # (B, M)
        cost = self.model.held_costs(task, self.policy.candidates[ranked])  # (B, M); extends the tracks every step
        best = ranked[np.arange(len(ranked)), cost.argmin(axis=1)]  # argmin: a tie goes to the better-ranked
        gated = self.policy.acting(obs, task)
        self.stats["control_steps"] += 1
        self.stats["gated"] += int(gated.sum())
        self.stats["env_steps"] = self.model.stats["env_steps"]
        return np.where(gated[:, None], self.policy.candidates[best], 0.0)
