"""Scoring: fixed, seeded suites of scenarios; per-episode metrics; paired comparison with the baseline.

A suite (``envs/suites/NAME.toml``) lists entries (a scenario or family, optionally a variant and
``n_robots``) and a default episode count. Episode ``i`` of an entry uses the seed ``seed_start + i``: the
environment's generator is seeded with it (the episode's draws and its sensor-noise seed). The policy and
the analytical baseline run on the same seeds, so every metric is compared *paired*, episode by episode.

Seeds (documented in docs/scoring.md): training uses generator seeds below :data:`VALIDATION_SEED_START`,
validation (the training eval callback) ``[VALIDATION_SEED_START, SCORING_SEED_START)``, scoring
``SCORING_SEED_START`` and up.

Every episode runs its whole horizon (``terminate_on_collision=False``) so that every metric is defined for
every policy. Metrics per episode (distances in m, angles in rad):

- ``collided`` 1 if any collision happened, ``collision_steps`` the number of steps in collision;
- ``min_clearance_m``: smallest distance minus its collision threshold;
- ``rms_shape_m`` / ``rms_shape_rad``: RMS of the shape errors' distance / angle components;
- ``rms_centroid_m``: RMS of ``sqrt(x~_c^2 + y~_c^2)``; ``rms_theta_rad``: RMS of ``theta~``;
- ``effort``: mean over steps and robots of ``(u/u_max)^2 + (omega/omega_max)^2``;
- ``success``: no collision and, over the last 10 s, RMS centroid error < 0.1 m and RMS shape distance
  error < 0.1 m;
- ``return``: the sum of the env's rewards;
- **``primary_cost = 100 * collided + rms_shape_m + rms_shape_rad + rms_centroid_m + rms_theta_rad``**:
  a collision outweighs any tracking difference (tracking RMS errors are O(0.01-1)), then the RMS errors
  count equally. Lower is better.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..frontends.env import seeded_generators
from ..rl.task import FormationTask
from ..scenarios.family import load_any
from ..scenarios.scenario import Scenario, ScenarioError, _Ctx, envs_dir, read_toml
from .policy import PolicySpec, make_policy, write_atomic

VALIDATION_SEED_START = 500_000
SCORING_SEED_START = 1_000_000
SUCCESS_WINDOW_S = 10.0
SUCCESS_TOL_M = 0.1
COLLISION_WEIGHT = 100.0
#: Across CPUs (and math-library builds) a scorecard reproduces with every outcome flag equal and every other
#: metric within this relative tolerance (docs/scoring.md, "Reproducibility"); on one machine, bit for bit.
CROSS_CPU_RTOL = 1e-6
#: ... or within this absolute tolerance, for metrics near zero (a clearance, a difference of means).
CROSS_CPU_ATOL = 1e-9
#: how the tables name the per-episode flags (their means are rates)
METRIC_LABELS = {"success": "success rate", "collided": "collision rate"}
#: per-episode values that must agree exactly on every CPU
OUTCOME_FLAGS = ("collided", "success")

#: metric -> True if higher is better. In the order of the tables: what a user asks first (does it succeed more
#: often, does it collide less), then the one-number summary, then its parts.
METRICS: dict[str, bool] = {
    "success": True,
    "collided": False,
    "primary_cost": False,
    "min_clearance_m": True,
    "rms_shape_m": False,
    "rms_shape_rad": False,
    "rms_centroid_m": False,
    "rms_theta_rad": False,
    "effort": False,
    "return": True,
}



# --------------------------------------------------------------------------------------------------------
# suites
# --------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SuiteEntry:
    scenario: str
    variant: str | None = None
    n_robots: int | None = None

    @property
    def label(self) -> str:
        s = self.scenario + (f":{self.variant}" if self.variant else "")
        return s + (f":N={self.n_robots}" if self.n_robots else "")

    def source(self):
        src = load_any(self.scenario)
        if self.variant is not None:
            if not isinstance(src, Scenario):
                raise ScenarioError(f"{self.scenario}: a variant needs a scenario, not a family")
            src = src.variant(self.variant)
        return src


@dataclass(frozen=True)
class Suite:
    name: str
    entries: tuple[SuiteEntry, ...]
    episodes: int = 1
    description: str = ""
    source: str = "<memory>"


def load_suite(name_or_path: str) -> Suite:
    """A suite by name (``envs/suites/NAME.toml``) or path; errors name the file and the field."""
    data, p = read_toml(name_or_path, envs_dir() / "suites", what="suite")
    ctx = _Ctx(str(p))
    ctx.table(data, "", {"name", "description", "episodes", "entries"})
    raw = data.get("entries")
    if not isinstance(raw, list) or not raw:
        raise ctx.fail("entries", "expected a non-empty array of tables ([[entries]])")
    entries = []
    for i, e in enumerate(raw):
        w = f"entries[{i}]"
        ctx.table(e, w, {"scenario", "variant", "n_robots"})
        if "scenario" not in e:
            raise ctx.fail(f"{w}.scenario", "missing")
        n = e.get("n_robots")
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 3):
            raise ctx.fail(f"{w}.n_robots", f"expected an integer >= 3, got {n!r}")
        entries.append(SuiteEntry(ctx.string(e["scenario"], f"{w}.scenario"),
                                  ctx.string(e["variant"], f"{w}.variant") if "variant" in e else None, n))  # fmt: skip
    episodes = data.get("episodes", 1)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ctx.fail("episodes", f"expected an integer >= 1, got {episodes!r}")
    return Suite(ctx.string(data.get("name", p.stem), "name"), tuple(entries), episodes,
                 ctx.string(data.get("description", ""), "description"), str(p))  # fmt: skip


def parse_seeds(text: str | None, default_count: int) -> tuple[int, int]:
    """``START:COUNT`` (or ``START``) -> (start, count); default ``SCORING_SEED_START:default_count``."""
    if text is None:
        return SCORING_SEED_START, default_count
    parts = text.split(":")
    try:
        start = int(parts[0])
        count = int(parts[1]) if len(parts) > 1 and parts[1] else default_count
    except ValueError as exc:
        raise ValueError(f"--seeds must be START:COUNT with integers, got {text!r}") from exc
    if len(parts) > 2 or start < 0 or count < 1:
        raise ValueError(f"--seeds must be START:COUNT with START >= 0 and COUNT >= 1, got {text!r}")
    return start, count


def parse_validation_seeds(text: str | None, default_count: int, at_most: int | None = None) -> tuple[int, int]:
    """``START:COUNT`` of validation seeds (default ``VALIDATION_SEED_START:default_count``), the count cut to
    ``at_most``; seeds outside ``[VALIDATION_SEED_START, SCORING_SEED_START)`` are a ``ValueError``."""
    start, count = parse_seeds(f"{VALIDATION_SEED_START}:{default_count}" if text is None else text, default_count)
    count = min(count, at_most or count)
    if start < VALIDATION_SEED_START or start + count > SCORING_SEED_START:
        raise ValueError(f"--seeds {text}: validation seeds lie in [{VALIDATION_SEED_START}, {SCORING_SEED_START})")
    return start, count


# --------------------------------------------------------------------------------------------------------
# running episodes
# --------------------------------------------------------------------------------------------------------
def run_episodes(entry: SuiteEntry, seeds: list[int], policy: PolicySpec, env_kwargs: dict[str, Any] | None = None,
                 progress: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """Run one episode per seed of ``entry`` under ``policy`` in one batch; per-episode metric rows."""
    kw = dict(policy.env_kwargs)
    kw.update(env_kwargs or {})
    kw["terminate_on_collision"] = False
    if entry.n_robots is not None:
        kw["n_robots"] = entry.n_robots
    task = FormationTask(len(seeds), entry.source(), **kw)
    task.reset_envs(np.arange(len(seeds)), seeded_generators(list(seeds), len(seeds)))
    b = task.num_envs
    n = task.n
    steps = int(task.horizon.max())
    window = success_window(task.dt)
    acc = {k: np.zeros(b) for k in ("sh_m", "sh_rad", "cen", "th", "eff", "ret", "csteps", "tail_cen", "tail_sh")}
    collided = np.zeros(b, dtype=bool)
    min_clear = task.ev.clearance.copy()
    for k in range(steps):
        task.step(policy.act(task.obs, task))
        ev = task.ev
        qf = ev.qf_err
        acc["sh_m"] += (qf[:, : n - 1] ** 2).mean(axis=1)
        acc["sh_rad"] += (qf[:, n - 1 :] ** 2).mean(axis=1)
        cen2 = ev.qp_err[:, 0] ** 2 + ev.qp_err[:, 1] ** 2
        acc["cen"] += cen2
        acc["th"] += ev.qp_err[:, 2] ** 2
        u = task.inputs[:, :n]
        acc["eff"] += ((u[..., 0] / task.u_max[:, None, 0]) ** 2 + (u[..., 1] / task.u_max[:, None, 1]) ** 2).mean(1)
        acc["ret"] += task.reward
        acc["csteps"] += ev.collision
        collided |= ev.collision
        np.minimum(min_clear, ev.clearance, out=min_clear)
        if k >= steps - window:
            acc["tail_cen"] += cen2
            acc["tail_sh"] += (qf[:, : n - 1] ** 2).mean(axis=1)
        if progress is not None:
            progress(1)
    rows = []
    for i in range(b):
        rms = {key: math.sqrt(acc[key][i] / steps) for key in ("sh_m", "sh_rad", "cen", "th")}
        tail_ok = tail_success(acc["tail_cen"][i] / window, acc["tail_sh"][i] / window)
        row = {
            "entry": entry.label,
            "seed": int(seeds[i]),
            "collided": float(collided[i]),
            "collision_steps": int(acc["csteps"][i]),
            "min_clearance_m": float(min_clear[i]),
            "rms_shape_m": rms["sh_m"],
            "rms_shape_rad": rms["sh_rad"],
            "rms_centroid_m": rms["cen"],
            "rms_theta_rad": rms["th"],
            "effort": float(acc["eff"][i] / steps),
            "success": float((not collided[i]) and tail_ok),
            "return": float(acc["ret"][i]),
        }
        row["primary_cost"] = primary_cost(row)
        rows.append(row)
    return rows


def success_window(dt: float) -> int:
    """The steps of an episode's last ``SUCCESS_WINDOW_S`` at a step of ``dt`` s (at least one)."""
    return max(1, int(round(SUCCESS_WINDOW_S / dt)))


def tail_success(mean_cen2: float, mean_sh2: float) -> bool:
    """The tracking half of ``success``: over the window, RMS centroid error and RMS shape distance error, from
    their mean squares, both below ``SUCCESS_TOL_M``."""
    return math.sqrt(mean_cen2) < SUCCESS_TOL_M and math.sqrt(mean_sh2) < SUCCESS_TOL_M


def machine_record() -> dict[str, Any]:
    """What made a scorecard: the CPU, the platform, the Python and library versions."""
    from importlib.metadata import PackageNotFoundError, version

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    libs: dict[str, str | None] = {"python": platform.python_version()}
    for dist in ("numpy", "numba", "torch", "stable-baselines3", "gymnasium"):
        try:
            libs[dist] = version(dist)
        except PackageNotFoundError:
            libs[dist] = None
    return {"cpu": cpu, "cpu_count": os.cpu_count(), "platform": platform.platform(), "byteorder": sys.byteorder,
            "versions": libs}  # fmt: skip


def scorecard_differences(got: dict[str, Any], want: dict[str, Any], rtol: float = CROSS_CPU_RTOL,
                          atol: float = CROSS_CPU_ATOL) -> list[str]:  # fmt: skip
    """How the scorecard ``got`` fails to reproduce ``want`` (both :func:`score` results): an empty list when
    they have the same episodes, every :data:`OUTCOME_FLAGS` value equal and every other metric and summary
    number within ``rtol`` (relative) or ``atol`` (absolute). ``rtol = atol = 0`` asks for bit-for-bit."""
    out = []

    def close(a: float, b: float) -> bool:
        return a == b or abs(a - b) <= max(atol, rtol * max(abs(a), abs(b)))

    for side in ("policy_episodes", "baseline_episodes"):
        g, w = got[side], want[side]
        if [(r["entry"], r["seed"]) for r in g] != [(r["entry"], r["seed"]) for r in w]:
            out.append(f"{side}: other entries or seeds")
            continue
        for rg, rw in zip(g, w, strict=True):
            for k, v in rw.items():
                if k in ("entry", "seed"):
                    continue
                bad = rg[k] != v if k in OUTCOME_FLAGS else not close(float(rg[k]), float(v))
                if bad:
                    out.append(f"{side} {rw['entry']} seed {rw['seed']}: {k} {rg[k]!r} != {v!r}")
    for m, sw in want["summary"].items():
        sg = got["summary"][m]
        for k in ("policy", "baseline", "diff"):
            if not close(sg[k], sw[k]):
                out.append(f"summary {m}.{k}: {sg[k]!r} != {sw[k]!r}")
    return out


def primary_cost(row: dict[str, float]) -> float:
    """``100 * collided + rms_shape_m + rms_shape_rad + rms_centroid_m + rms_theta_rad`` (lower is better)."""
    return (COLLISION_WEIGHT * row["collided"] + row["rms_shape_m"] + row["rms_shape_rad"] + row["rms_centroid_m"]
            + row["rms_theta_rad"])  # fmt: skip


# --------------------------------------------------------------------------------------------------------
# statistics
# --------------------------------------------------------------------------------------------------------
def paired_bootstrap_ci(diff: np.ndarray, n_boot: int = 10_000, level: float = 0.95, seed: int = 0
                        ) -> tuple[float, float]:  # fmt: skip
    """Percentile bootstrap CI of the mean of paired differences ``diff`` (one per episode)."""
    diff = np.asarray(diff, dtype=np.float64)
    if diff.size == 0:
        return (math.nan, math.nan)
    if np.all(diff == diff[0]):
        return (float(diff[0]), float(diff[0]))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, diff.size, size=(n_boot, diff.size))
    means = diff[idx].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def verdict(lo: float, hi: float, higher_is_better: bool) -> str:
    """``better`` / ``worse`` when the CI of (policy - baseline) excludes zero, else ``indistinguishable``."""
    if not (lo > 0 or hi < 0):
        return "indistinguishable"
    improved = lo > 0 if higher_is_better else hi < 0
    return "better" if improved else "worse"


def summarize(policy_rows: list[dict], baseline_rows: list[dict], seed: int = 0) -> dict[str, dict[str, Any]]:
    """Per metric: policy mean, baseline mean, mean paired difference, its 95% bootstrap CI and a verdict."""
    if [(r["entry"], r["seed"]) for r in policy_rows] != [(r["entry"], r["seed"]) for r in baseline_rows]:
        raise ValueError("policy and baseline rows must pair up (same entries and seeds, same order)")
    out = {}
    for m, higher in METRICS.items():
        p = np.array([r[m] for r in policy_rows])
        b = np.array([r[m] for r in baseline_rows])
        lo, hi = paired_bootstrap_ci(p - b, seed=seed)
        out[m] = {"policy": float(p.mean()), "baseline": float(b.mean()), "diff": float((p - b).mean()),
                  "ci95": [lo, hi], "verdict": verdict(lo, hi, higher), "higher_is_better": higher}  # fmt: skip
    return out


# --------------------------------------------------------------------------------------------------------
# the command
# --------------------------------------------------------------------------------------------------------
def score(policy: str, suite: str, episodes: int | None = None, seeds: str | None = None,
          out: str | None = None, show: bool = True, against: str = "baseline") -> dict[str, Any]:  # fmt: skip
    """``nsf score``: run ``policy`` and ``against`` (the paper's controller by default; any policy spec, e.g.
    ``baseline_plus``) on the suite's seeds; print the table; write JSON. The JSON's ``baseline_*`` keys are
    ``against``'s, named in ``"against"``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    if out:
        check_out_file(out)
    st = load_suite(suite)
    if episodes is not None and (isinstance(episodes, bool) or not isinstance(episodes, int)):
        raise ValueError(f"--episodes must be an integer, got {episodes!r}")
    if episodes is not None and episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    start, count = parse_seeds(seeds, episodes if episodes is not None else st.episodes)
    if episodes is not None and seeds is not None and ":" in seeds and int(seeds.split(":")[1] or count) != episodes:
        raise ValueError("--episodes and the COUNT of --seeds disagree; give one of them")
    pol = timed(make_policy(policy, seed=start))
    base = timed(make_policy(against))
    seed_list = list(range(start, start + count))
    console = Console(stderr=False)
    rows_p: list[dict] = []
    rows_b: list[dict] = []
    horizon = {e.label: int(round(_horizon_s(e) / _dt(e))) for e in st.entries}
    total = 2 * sum(horizon.values())
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, disable=not show, transient=False) as prog:  # fmt: skip
        bar = prog.add_task(f"{pol.name} vs {base.name} on {st.name}", total=total)
        for e in st.entries:
            rows_p += run_episodes(e, seed_list, pol, progress=lambda k: prog.advance(bar, k))
            rows_b += run_episodes(e, seed_list, base, progress=lambda k: prog.advance(bar, k))
    summary = summarize(rows_p, rows_b, seed=start)
    result = {
        "policy": pol.name, "against": base.name, "suite": st.name, "suite_file": st.source, "seeds": [start, count],
        "entries": [e.label for e in st.entries], "episodes_per_entry": count, "primary_cost":
        primary_cost.__doc__, "summary": summary, "policy_episodes": rows_p, "baseline_episodes": rows_b,
        "compute": {"policy_us_per_env_step": pol.act.us_per_env_step(), "baseline_us_per_env_step":
                    base.act.us_per_env_step(), "what": COMPUTE_DOC},
        "machine": machine_record(),
    }  # fmt: skip
    if show:
        console.print(summary_table(result))
        console.print(f"compute: {result['compute']['policy_us_per_env_step']:.3g} us per env-step for "
                      f"{pol.name}, {result['compute']['baseline_us_per_env_step']:.3g} for {base.name} ({COMPUTE_DOC})")  # fmt: skip
    if out:
        write_atomic(out, lambda t: t.write_text(json.dumps(result, indent=1)))
    return result


#: What a scorecard's ``compute`` measures.
COMPUTE_DOC = ("wall time of the policy's act() over all scored steps, divided by the env-steps, the episodes of "
               "an entry acting in one batch; the simulator's own step is not counted")  # fmt: skip


class _TimedAct:
    """A policy's ``act`` that adds up its wall time and the env-steps it answered."""

    def __init__(self, act) -> None:
        self.act, self.seconds, self.env_steps = act, 0.0, 0

    def __call__(self, obs, task):
        t0 = time.perf_counter()
        out = self.act(obs, task)
        self.seconds += time.perf_counter() - t0
        self.env_steps += task.num_envs
        return out

    def us_per_env_step(self) -> float:
        return 1e6 * self.seconds / max(1, self.env_steps)

    def __getattr__(self, name: str):  # the planner's stats, the search's settings: the policy's own
        return getattr(self.act, name)


def timed(spec: PolicySpec) -> PolicySpec:
    """``spec`` whose act is timed (:class:`_TimedAct`), for the scorecard's compute per env-step."""
    return PolicySpec(spec.name, _TimedAct(spec.act), spec.env_kwargs)


def check_out_file(out: str | Path) -> None:
    """``--out FILE``: not a directory, in a directory that exists or can be made and that this process can
    write into (checked before any episode runs)."""
    import tempfile

    p = Path(out)
    if p.is_dir():
        raise ValueError(f"--out {p}: is a directory (expected a FILE.json)")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=p.parent)
        os.close(fd)
        os.unlink(probe)
        if p.exists() and not os.access(p, os.W_OK):
            raise PermissionError(13, "permission denied")
    except OSError as exc:
        raise ValueError(f"--out {p}: cannot write there ({exc.strerror or exc})") from exc


def _horizon_s(e: SuiteEntry) -> float:
    return e.source().horizon_s


def _dt(e: SuiteEntry) -> float:
    return e.source().dt


def summary_table(result: dict[str, Any]):
    """A rich table of :func:`score`'s summary."""
    from rich.table import Table

    t = Table(title=f"{result['policy']} vs {result.get('against', 'baseline')} - suite {result['suite']} - seeds "
                    f"{result['seeds'][0]}:{result['seeds'][1]} x {len(result['entries'])} entries")  # fmt: skip
    for col in ("metric", result["policy"], result.get("against", "baseline"), "diff (paired)", "95% CI", "verdict"):
        t.add_column(col, justify="right" if col != "metric" else "left", no_wrap=col == "metric")
    colors = {"better": "green", "worse": "red", "indistinguishable": "yellow"}
    for m, s in result["summary"].items():
        name = METRIC_LABELS.get(m, m)
        t.add_row(name, f"{s['policy']:.4g}", f"{s['baseline']:.4g}", f"{s['diff']:+.4g}",
                  f"[{s['ci95'][0]:+.3g}, {s['ci95'][1]:+.3g}]", f"[{colors[s['verdict']]}]{s['verdict']}")  # fmt: skip
    return t


def markdown_table(result: dict[str, Any]) -> str:
    """The summary as a markdown table (for baselines/)."""
    lines = [f"| metric | {result['policy']} | baseline | diff (paired) | 95% CI | verdict |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for m, s in result["summary"].items():
        lines.append(f"| {METRIC_LABELS.get(m, m)} | {s['policy']:.4g} | {s['baseline']:.4g} | {s['diff']:+.4g} | "
                     f"[{s['ci95'][0]:+.3g}, {s['ci95'][1]:+.3g}] | {s['verdict']} |")  # fmt: skip
    return "\n".join(lines)
