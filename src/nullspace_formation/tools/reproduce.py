"""The paper's experiments (Sec. 5): Experiments 1 and 2 and the Fig. 12 ablation, their metrics and figures.

``nsf reproduce {exp1,exp2,fig12,all} --out DIR`` calls :func:`reproduce`. Every run goes through
:func:`nullspace_formation.sim.core.rollout` under the analytical baseline; runs with the same number of
formation and free robots share one batch (Experiment 1, the four Fig. 12 variants and the obstacle-free
reference run are one batch of six; Experiment 2 has three free robots and runs alone).

Runs (keys of ``summary.json``):

==================== ================================ ===========================================
key                  scenario                         what
==================== ================================ ===========================================
exp1                 envs/paper_exp1.toml             Experiment 1 (Figs. 5-11)
exp2                 envs/paper_exp2.toml             Experiment 2 (Figs. 13-18)
fig12_1x_dphidt      envs/paper_fig12.toml variant    obstacle 3 at 0.4 m/s, with dphi/dt (Fig. 12a solid)
fig12_1x_no_dphidt   ``1x_no_dphidt`` etc.            obstacle 3 at 0.4 m/s, without (Fig. 12a dashed)
fig12_3x_dphidt                                       obstacle 3 at 1.2 m/s, with (Fig. 12b solid)
fig12_3x_no_dphidt                                    obstacle 3 at 1.2 m/s, without (Fig. 12b dashed)
==================== ================================ ===========================================

Besides these, every call simulates the **reference run**: the same formation, start and trajectory with no
obstacles and no free robots. Its errors are the pure initial transient, so ``error - reference error`` is
the part of the error the obstacles caused (``*_obstacle_induced`` in the summary).

**[choice]** peaks. The robots start far from the desired shape (``|q~_f(0)| = (0.70 m, 1.35 m, 18.7 deg)``,
``|q~_theta(0)| = 21.8 deg``), so the peak over the whole run is the initial error, the same in every run. The
issue's keys ``peak_shape_error`` / ``peak_posture_error`` are therefore the peaks over ``t >= TRANSIENT_S``
(5 s: the shape and centroid errors of the reference run are below 0.15 m and 1.6 deg by then; the posture
angle's transient is slower, 28.7 deg at 5 s, so ``peak_posture_error[2]`` after 5 s can still be the
transient). ``*_whole_run`` keeps the peak including ``t = 0``, and ``*_obstacle_induced`` is the peak of
``|e - e_ref|``, which separates the obstacles' effect from the transient exactly. ``rms_*`` are over the
whole run (the scorer's per-episode convention); ``final_*`` are the signed errors at the last sample.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .. import __version__
from ..physics.potential import potential
from ..scenarios.batching import batch_from_scenarios
from ..scenarios.scenario import DATA_DIR, Scenario, load
from ..sim.core import Batch, Log, rollout
from . import metrics

#: Runs, in summary order: key -> (scenario name, variant or None).
RUNS: dict[str, tuple[str, str | None]] = {
    "exp1": ("paper_exp1", None),
    "exp2": ("paper_exp2", None),
    "fig12_1x_dphidt": ("paper_fig12", "1x_dphidt"),
    "fig12_1x_no_dphidt": ("paper_fig12", "1x_no_dphidt"),
    "fig12_3x_dphidt": ("paper_fig12", "3x_dphidt"),
    "fig12_3x_no_dphidt": ("paper_fig12", "3x_no_dphidt"),
}
FIG12_KEYS = ("fig12_1x_dphidt", "fig12_1x_no_dphidt", "fig12_3x_dphidt", "fig12_3x_no_dphidt")
#: ``nsf reproduce TARGET``: the runs each target simulates.
TARGETS: dict[str, tuple[str, ...]] = {
    "exp1": ("exp1",),
    "exp2": ("exp2",),
    "fig12": FIG12_KEYS,
    "all": tuple(RUNS),
}
REFERENCE = "reference_no_obstacles"
#: [choice] The initial transient excluded from ``peak_shape_error`` / ``peak_posture_error`` (s).
TRANSIENT_S = 5.0
#: Formation snapshots drawn on the path figures (s).
SNAPSHOTS_EXP1 = (0.0, 7.0, 12.0, 18.0, 26.0, 34.5, 37.0, 44.0, 50.0)
SNAPSHOTS_EXP2 = (0.0, 8.0, 14.0, 18.0, 26.0, 32.0, 40.0, 50.0)

#: progress(label, steps_done, steps_total)
Progress = Callable[[str, int, int], None]


def shape_names(n: int) -> list[str]:
    """Names of the shape variables ``q_f`` for N robots (units in brackets)."""
    return [f"rho_{k} (m)" for k in range(2, n + 1)] + [f"beta_{k} (rad)" for k in range(3, n + 1)]


POSTURE_NAMES = ["x_c (m)", "y_c (m)", "theta (rad)"]


# --------------------------------------------------------------------------------------------------------
# simulation
# --------------------------------------------------------------------------------------------------------
@dataclass
class Run:
    """One simulated scenario: its batch row and log (B = 1 views of a batched rollout)."""

    key: str
    scenario: Scenario
    batch: Batch
    log: Log

    @property
    def n(self) -> int:
        return self.batch.n

    @property
    def t(self) -> np.ndarray:
        return self.log.t[:, 0]


def reference_scenario(s: Scenario) -> Scenario:
    """The obstacle-free twin of ``s``: same formation, start, trajectory and gains; no obstacles, no free
    robots (the ``dphi/dt`` switch is then irrelevant and set on, so twins of the variants coincide)."""
    return replace(
        s, name=REFERENCE, description="", obstacles=(), free_robots=(), variants=(), source="<reference>",
        controller=replace(s.controller, use_dphidt=True),
    )  # fmt: skip


def run_scenarios(keys: Iterable[str]) -> dict[str, Scenario]:
    """The scenarios of ``keys`` (see :data:`RUNS`), plus the reference run under :data:`REFERENCE`."""
    out: dict[str, Scenario] = {}
    for key in keys:
        if key not in RUNS:
            raise KeyError(f"unknown run {key!r} (have {list(RUNS)})")
        name, variant = RUNS[key]
        s = load(name)
        out[key] = s.variant(variant) if variant else s
    refs = {reference_scenario(s) for s in out.values()}
    if len(refs) != 1:
        raise ValueError("the runs do not share one obstacle-free reference (different formations or gains)")
    out[REFERENCE] = refs.pop()
    return out


def _batch_label(keys: list[str]) -> str:
    """``"exp1, fig12 x4, reference"``: what one batch holds."""
    names = [k for k in keys if not k.startswith("fig12_") and k != REFERENCE]
    nfig = sum(k.startswith("fig12_") for k in keys)
    if nfig:
        names.append(f"fig12 x{nfig}")
    if REFERENCE in keys:
        names.append("reference")
    return ", ".join(names)


def simulate(scenarios: dict[str, Scenario], progress: Progress | None = None) -> dict[str, Run]:
    """Roll every scenario out under the analytical baseline, batching those with one robot count."""
    groups: dict[tuple[int, int], list[str]] = {}
    for key, s in scenarios.items():
        groups.setdefault((s.n, len(s.free_robots)), []).append(key)
    runs: dict[str, Run] = {}
    for keys in groups.values():
        batch, state = batch_from_scenarios([scenarios[k] for k in keys])
        steps = int(batch.horizon.max())
        label = _batch_label(keys)
        cb = None
        if progress is not None:
            progress(label, 0, steps)

            def cb(k, _label=label, _steps=steps):
                progress(_label, k, _steps)

        lg = rollout(batch, state, steps=steps, progress=cb)
        for b, key in enumerate(keys):
            runs[key] = Run(
                key, scenarios[key], batch.take(slice(b, b + 1)), metrics.take_log(lg, slice(b, b + 1))
            )
    return runs


# --------------------------------------------------------------------------------------------------------
# metrics of one run
# --------------------------------------------------------------------------------------------------------
def _sources(run: Run, i: int) -> list[tuple[str, np.ndarray, tuple[float, float, float, float]]]:
    """What robot ``i`` is repelled by, as in the core: every obstacle; the free robots (for a formation
    robot) or every other robot (for a free robot). ``(label, positions (T+1, 2), [r_v, l_o, p_o, r_o])``."""
    s = run.scenario
    lg = run.log
    out = []
    for o, ob in enumerate(s.obstacles):
        out.append((f"O{o + 1}", lg.obs_pos[:, 0, o], (ob.r_v, ob.l_o, ob.p_o, ob.r_o)))
    pot = s.potential
    rob = (pot.r_v, pot.l_o, pot.p_o, pot.r_o)
    for j in range(lg.pos.shape[2]):
        if j == i or (i < run.n and j < run.n):
            continue
        out.append((f"R{j + 1}", lg.pos[:, 0, j], rob))
    return out


def pair_potentials(run: Run) -> dict[tuple[str, str], np.ndarray]:
    """Each robot's potential split by source: ``{("R1", "O3"): phi (T+1,)}``, computed with
    :func:`nullspace_formation.physics.potential.potential` on the logged positions; per robot the parts sum to
    the core's ``phi_i``."""
    lg = run.log
    t1 = lg.pos.shape[0]
    out = {}
    for i in range(lg.pos.shape[2]):
        for label, src, par in _sources(run, i):
            phi, _, _ = potential(
                lg.pos[:, 0, i][:, None, :], src[:, None, :], src_par=np.broadcast_to(np.asarray(par), (t1, 1, 4)),
                eps=run.scenario.potential.eps,
            )  # fmt: skip
            out[(f"R{i + 1}", label)] = phi[:, 0]
    return out


def interactions(run: Run) -> list[dict]:
    """The robot-source pairs whose potential is ever positive: windows, peak and when."""
    t = run.t
    out = []
    for (r, src), phi in pair_potentials(run).items():
        if not (phi > 0).any():
            continue
        k = int(np.argmax(phi))
        out.append({"robot": r, "source": src, "windows_s": metrics.windows(phi > 0, t),
                    "peak_phi": float(phi[k]), "t_peak_s": round(float(t[k]), 9)})  # fmt: skip
    out.sort(key=lambda d: (d["windows_s"][0][0], d["robot"], d["source"]))
    return out


def _err_stats(err: np.ndarray, ref_err: np.ndarray, t: np.ndarray, angle_from: int) -> dict:
    """Statistics of one error block (T+1, 1, m); components ``>= angle_from`` are angles."""
    dev = err - ref_err
    dev[..., angle_from:] = metrics.wrap(dev[..., angle_from:])
    return {
        "peak": metrics.peak_abs(err, t, TRANSIENT_S)[0],
        "t_peak": metrics.argpeak_abs(err, t, TRANSIENT_S)[0],
        "peak_whole": metrics.peak_abs(err, t)[0],
        "peak_induced": metrics.peak_abs(dev, t)[0],
        "t_peak_induced": metrics.argpeak_abs(dev, t)[0],
        "final": metrics.final(err)[0],
        "rms": metrics.rms(err)[0],
        "rms_after": metrics.rms(err, t, TRANSIENT_S)[0],
    }


def summarize(run: Run, reference: Run) -> dict:
    """The summary of one run (the values of ``summary.json``)."""
    lg, n, t = run.log, run.n, run.t
    pairs = metrics.batch_pairs(lg, run.batch)
    events = metrics.collision_events(pairs, lg.t, 0)
    phi_f = metrics.formation_phi(lg, n)[:, 0]
    active = metrics.formation_phi(lg, n) > 0
    tt = lg.t
    sh = _err_stats(lg.qf_err.copy(), reference.log.qf_err, tt, n - 1)
    po = _err_stats(lg.qp_err.copy(), reference.log.qp_err, tt, 2)
    win = metrics.windows(phi_f > 0, t)
    win_peaks = []
    for s, e in metrics.runs(phi_f > 0):
        win_peaks.append({
            "window_s": [round(float(t[s]), 9), round(float(t[e]), 9)],
            "peak_shape_error": np.abs(lg.qf_err[s : e + 1, 0]).max(axis=0).tolist(),
            "peak_posture_error": np.abs(lg.qp_err[s : e + 1, 0]).max(axis=0).tolist(),
        })  # fmt: skip
    dist = {}
    for p, label in enumerate(pairs.labels):
        if not pairs.valid[0, p]:
            continue
        k = int(np.argmin(pairs.distance[:, 0, p]))
        dist[label] = {"min_distance_m": float(pairs.distance[k, 0, p]), "t_s": round(float(t[k]), 9),
                       "threshold_m": float(pairs.threshold[0, p])}  # fmt: skip
    s = run.scenario
    return {
        "scenario": s.name,
        "source": _rel(s.source),
        "use_dphidt": bool(s.controller.use_dphidt),
        "moving_obstacle_speeds_m_s": [
            o.speed if o.motion == "patrol" else math.hypot(*o.velocity)
            for o in s.obstacles
            if o.motion != "static"
        ],  # fmt: skip
        "collisions": int(metrics.collision_counts(pairs)[0]),
        "collision_events": [ev.as_dict() for ev in events],
        "colliding_pairs": sorted({ev.pair for ev in events}),
        "min_clearance_m": float(metrics.min_clearance(pairs)[0]),
        "closest_approach": metrics.closest_approach(pairs, lg.t, 0),
        "min_distance_by_pair": dist,
        "phi_windows_s": win,
        "phi_window_peaks": win_peaks,
        "robot_phi_windows_s": {f"R{i + 1}": w for i, w in enumerate(metrics.robot_phi_windows(lg, 0))},
        "interactions": interactions(run),
        "peak_formation_phi": float(phi_f.max()),
        "peak_shape_error": sh["peak"].tolist(),
        "peak_shape_error_t_s": sh["t_peak"].tolist(),
        "peak_posture_error": po["peak"].tolist(),
        "peak_posture_error_t_s": po["t_peak"].tolist(),
        "peak_shape_error_whole_run": sh["peak_whole"].tolist(),
        "peak_posture_error_whole_run": po["peak_whole"].tolist(),
        "peak_shape_error_obstacle_induced": sh["peak_induced"].tolist(),
        "peak_shape_error_obstacle_induced_t_s": sh["t_peak_induced"].tolist(),
        "peak_posture_error_obstacle_induced": po["peak_induced"].tolist(),
        "peak_posture_error_obstacle_induced_t_s": po["t_peak_induced"].tolist(),
        "final_shape_error": sh["final"].tolist(),
        "final_posture_error": po["final"].tolist(),
        "rms_shape_error": sh["rms"].tolist(),
        "rms_posture_error": po["rms"].tolist(),
        "rms_shape_error_after_transient": sh["rms_after"].tolist(),
        "rms_posture_error_after_transient": po["rms_after"].tolist(),
        "error_growth_outside_phi": _growth(lg, active, tt),
    }


def _growth(lg: Log, active: np.ndarray, tt: np.ndarray) -> dict:
    gs, ts = metrics.max_growth_outside(lg.qf_err, active, tt, TRANSIENT_S)
    gp, tp = metrics.max_growth_outside(lg.qp_err, active, tt, TRANSIENT_S)
    return {"shape": gs[0].tolist(), "shape_t_s": ts[0].tolist(), "posture": gp[0].tolist(),
            "posture_t_s": tp[0].tolist()}  # fmt: skip


def _rel(path: str) -> str:
    """A scenario file as ``summary.json`` names it: ``envs/NAME.toml`` for the files shipped with the package
    (wherever it is installed; ``envs/`` is their folder in the repository), else the path as given."""
    p = Path(path)
    try:
        return (Path("envs") / p.resolve().relative_to(DATA_DIR)).as_posix()
    except (ValueError, OSError):
        return str(path)


def meta(runs: dict[str, Run], target: str, elapsed_s: float) -> dict:
    ref = runs[REFERENCE]
    n = ref.n
    return {
        "target": target,
        "command": f"nsf reproduce {target} --out DIR",
        "version": __version__,
        "simulation_s": elapsed_s,
        "dt_s": float(ref.scenario.dt),
        "horizon_s": float(ref.scenario.horizon_s),
        "shape_variables": shape_names(n),
        "posture_variables": POSTURE_NAMES,
        "paper_names": {"rho_2": "d_2 = |R1R2|", "rho_3": "d_1 = |R1R3|", "beta_3": "beta"},
        "transient_s": TRANSIENT_S,
        "definitions": {
            "collisions": "number of collision events: rising edges of a robot-obstacle or robot-robot pair's "
            "distance < threshold (a pair already inside at t = 0 counts once)",
            "min_clearance_m": "min over pairs and samples of distance - threshold",
            "phi_windows_s": "[first, last] sample times of runs where the formation's phi = sum_i phi_i > 0",
            "peak_*_error": f"max |error| over t >= {TRANSIENT_S} s (initial transient excluded)",
            "peak_*_error_whole_run": "max |error| over the whole run, t = 0 included",
            "peak_*_error_obstacle_induced": f"max |error - error of the {REFERENCE} run| (angles wrapped)",
            "final_*_error": "signed error at the last sample",
            "rms_*_error": "sqrt(mean(error^2)) over the whole run",
            "rms_*_error_after_transient": f"the same over t >= {TRANSIENT_S} s",
            "error_growth_outside_phi": f"largest growth of |error| within a stretch of samples with phi = 0 "
            f"(the sample right after phi > 0 excluded), t >= {TRANSIENT_S} s: "
            "max |e(k)| - min_(j <= k) |e(j)| over the stretch; *_t_s where reached",
        },
        "reference_run": {
            "final_shape_error": ref.log.qf_err[-1, 0].tolist(),
            "final_posture_error": ref.log.qp_err[-1, 0].tolist(),
            "shape_error_at_transient_end": ref.log.qf_err[
                int(round(TRANSIENT_S / ref.scenario.dt)), 0
            ].tolist(),
            "posture_error_at_transient_end": ref.log.qp_err[
                int(round(TRANSIENT_S / ref.scenario.dt)), 0
            ].tolist(),
        },
    }


# --------------------------------------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------------------------------------
ROBOT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
                "tab:cyan")  # fmt: skip
OBST_COLOR = "tab:red"


def influence_boundary(par: tuple[float, float, float, float], eps: float, n_angles: int = 181,
                       r_max: float = 2.0) -> np.ndarray:  # fmt: skip
    """Outline (n_angles, 2) of the region where a source's ``phi_io > 0``, relative to its centre,
    evaluated with the core's potential along rays (resolution 1 mm)."""
    ang = np.linspace(0.0, 2.0 * np.pi, n_angles)
    r = np.linspace(0.0, r_max, int(r_max * 1000) + 1)
    pts = np.stack([np.cos(ang)[:, None] * r[None], np.sin(ang)[:, None] * r[None]], axis=-1).reshape(
        -1, 1, 2
    )
    m = pts.shape[0]
    phi, _, _ = potential(pts, np.zeros((m, 1, 2)), src_par=np.broadcast_to(np.asarray(par, float), (m, 1, 4)),
                          eps=eps)  # fmt: skip
    inside = (phi[:, 0] > 0).reshape(n_angles, r.size)
    rb = np.where(inside.any(axis=1), r[np.where(inside, np.arange(r.size), 0).max(axis=1)], 0.0)
    return np.stack([rb * np.cos(ang), rb * np.sin(ang)], axis=1)


def _new_fig(w=8.0, h=4.5):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=110, layout="constrained")


def _shade(ax, wins, label=True):
    for i, (s, e) in enumerate(wins):
        ax.axvspan(s, e, color="gold", alpha=0.25, lw=0, label=r"$\phi > 0$" if (label and i == 0) else None)


def _sample(t: np.ndarray, time_s: float) -> int:
    return int(np.argmin(np.abs(t - time_s)))


def _draw_source(ax, centre, boundary, radius, *, label_coll=None, label_inf=None, alpha=0.35, ls="--",
                 color=OBST_COLOR, fill=True):  # fmt: skip
    from matplotlib.patches import Circle

    ax.add_patch(Circle(centre, radius, color=color, alpha=alpha if fill else 1.0, fill=fill, lw=1.0,
                        label=label_coll))  # fmt: skip
    ax.plot(
        centre[0] + boundary[:, 0], centre[1] + boundary[:, 1], ls=ls, color=color, lw=0.9, label=label_inf
    )


def _triangle(ax, p, color="0.35", lw=0.9, ls="-", label=None):
    q = np.vstack([p, p[:1]])
    ax.plot(q[:, 0], q[:, 1], color=color, lw=lw, ls=ls, label=label)


def _fig_paths(run: Run, snapshots, title: str, path: Path) -> Path:
    s, lg, n = run.scenario, run.log, run.n
    t = run.t
    eps = s.potential.eps
    fig = _new_fig(10.0, 5.6)
    ax = fig.add_subplot()
    ax.plot(lg.ref[:, 0, 0], lg.ref[:, 0, 1], ":", color="k", lw=1.0, label="reference $(x_{ref}, y_{ref})$")
    cen = lg.pos[:, 0, :n].mean(axis=1)
    ax.plot(cen[:, 0], cen[:, 1], "-", color="0.6", lw=0.8, label="centroid")
    for i in range(n):
        ax.plot(lg.pos[:, 0, i, 0], lg.pos[:, 0, i, 1], color=ROBOT_COLORS[i], lw=1.4, label=f"R{i + 1}")
    thr_o = s.collision.obstacle_distance
    thr_r = s.collision.robot_distance
    first = True
    for o, ob in enumerate(s.obstacles):
        bd = influence_boundary((ob.r_v, ob.l_o, ob.p_o, ob.r_o), eps)
        if ob.motion == "static":
            c = lg.obs_pos[0, 0, o]
            _draw_source(ax, c, bd, thr_o, label_coll=f"collision ({thr_o} m)" if first else None,
                         label_inf=r"influence ($\phi_{io} > 0$)" if first else None)  # fmt: skip
            ax.annotate(f"O{o + 1}", c, xytext=(6, 6), textcoords="offset points", color=OBST_COLOR)
            first = False
        else:
            ax.plot(lg.obs_pos[:, 0, o, 0], lg.obs_pos[:, 0, o, 1], color=OBST_COLOR, lw=2.5, alpha=0.4,
                    label=f"O{o + 1} path (moving)")  # fmt: skip
            # the moving obstacle where the formation meets it: at the snapshots inside its phi windows
            near = _source_windows(run, f"O{o + 1}")
            for ts in snapshots:
                if not any(a - 1.0 <= ts <= b + 1.0 for a, b in near):
                    continue
                k = _sample(t, ts)
                c = lg.obs_pos[k, 0, o]
                _draw_source(ax, c, bd, thr_o, alpha=0.25, ls=":")
                ax.annotate(f"O{o + 1} @ {t[k]:g} s", c, xytext=(10, -3), textcoords="offset points",
                            color=OBST_COLOR, fontsize=7)  # fmt: skip
    # free robots (Experiment 2)
    pot = s.potential
    bd_r = influence_boundary((pot.r_v, pot.l_o, pot.p_o, pot.r_o), eps)
    for j in range(n, lg.pos.shape[2]):
        col = ROBOT_COLORS[j % len(ROBOT_COLORS)]
        fr = s.free_robots[j - n]
        ax.plot(lg.pos[:, 0, j, 0], lg.pos[:, 0, j, 1], "-.", color=col, lw=1.3,
                label=f"R{j + 1} (free, {fr.speed:g} m/s)")  # fmt: skip
        ax.plot(*lg.pos[0, 0, j], "o", color=col, ms=4)
        if fr.speed == 0.0:
            _draw_source(ax, lg.pos[0, 0, j], bd_r, thr_r, color=col, alpha=0.25,
                         label_coll=f"R{j + 1} collision ({thr_r} m)", label_inf=f"R{j + 1} influence")  # fmt: skip
    last_label: dict[int, np.ndarray] = {}
    for ts in snapshots:
        k = _sample(t, ts)
        p = lg.pos[k, 0, :n]
        _triangle(ax, p)
        for i in range(n):
            ax.plot(*p[i], "o", color=ROBOT_COLORS[i], ms=3.5)
        ax.annotate(f"{t[k]:g} s", p[0], xytext=(-4, 7), textcoords="offset points", fontsize=7, color="0.3")
        for j in range(n, lg.pos.shape[2]):
            ax.plot(*lg.pos[k, 0, j], "s", color=ROBOT_COLORS[j % len(ROBOT_COLORS)], ms=3.5)
            if j in last_label and np.hypot(*(lg.pos[k, 0, j] - last_label[j])) < 0.3:
                continue  # a free robot that has hardly moved: one time label is enough
            last_label[j] = lg.pos[k, 0, j]
            ax.annotate(f"{t[k]:.0f} s", lg.pos[k, 0, j], xytext=(3, 3), textcoords="offset points", fontsize=6,
                        color=ROBOT_COLORS[j % len(ROBOT_COLORS)])  # fmt: skip
    ax.set_aspect("equal")
    xs = np.concatenate([lg.pos[:, 0, :n, 0].ravel(), [12.5]])
    ax.set_xlim(xs.min() - 0.8, xs.max() + 0.6)
    ax.set_ylim(-3.5, 3.5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=5, framealpha=0.85)
    fig.savefig(path)
    return path


def _source_windows(run: Run, source: str) -> list[list[float]]:
    """Windows where any formation robot feels ``source`` (from :func:`interactions`)."""
    out = []
    for it in interactions(run):
        if it["source"] == source and int(it["robot"][1:]) <= run.n:
            out.extend(it["windows_s"])
    return out


def _fig_errors(run: Run, rows: list[tuple[np.ndarray, str, str]], ylabel: str, title: str, path: Path,
                angle: bool = False) -> Path:  # fmt: skip
    t = run.t
    wins = metrics.phi_windows(run.log, run.n, 0)
    fig = _new_fig(8.0, 3.6)
    ax = fig.add_subplot()
    _shade(ax, wins)
    for y, lab, col in rows:
        ax.plot(t, y, color=col, lw=1.3, label=lab)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.axvline(TRANSIENT_S, color="0.5", lw=0.7, ls=":", label=f"end of transient ({TRANSIENT_S:g} s)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.set_xlim(t[0], t[-1])
    if angle:
        sec = ax.secondary_yaxis("right", functions=(np.degrees, np.radians))
        sec.set_ylabel("(deg)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.savefig(path)
    return path


def _fig_potentials(run: Run, groups: list[tuple[list[int], str]], title: str, path: Path) -> Path:
    t = run.t
    fig = _new_fig(8.0, 3.2 * len(groups))
    axs = fig.subplots(len(groups), 1, squeeze=False)[:, 0]
    for ax, (idx, sub) in zip(axs, groups, strict=True):
        for i in idx:
            ax.plot(t, run.log.phi[:, 0, i], color=ROBOT_COLORS[i % len(ROBOT_COLORS)], lw=1.3,
                    label=rf"$\phi_{{{i + 1}}}$ (R{i + 1})")  # fmt: skip
        ax.set_xlabel("t (s)")
        ax.set_ylabel(r"$\phi_i$ (dimensionless)")
        ax.set_xlim(t[0], t[-1])
        ax.set_title(sub, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.savefig(path)
    return path


def _fig_time_paths(run: Run, title: str, path: Path) -> Path:
    """a) the paths in (x, y, t) (the paper's rotated view); b) each robot's distance to the moving
    obstacle(s) over time, beside the collision distance (the upper view of Fig. 11a is Fig. 5)."""
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3d projection)

    lg, n, t, s = run.log, run.n, run.t, run.scenario
    fig = _new_fig(12.0, 5.0)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for i in range(n):
        ax.plot(lg.pos[:, 0, i, 0], lg.pos[:, 0, i, 1], t, color=ROBOT_COLORS[i], lw=1.2, label=f"R{i + 1}")
    for o, ob in enumerate(s.obstacles):
        moving = ob.motion != "static"
        ax.plot(lg.obs_pos[:, 0, o, 0], lg.obs_pos[:, 0, o, 1], t, color=OBST_COLOR if moving else "0.45",
                lw=2.0 if moving else 1.0, label=f"O{o + 1}" + (" (moving)" if moving else " (static)"))  # fmt: skip
    for j in range(n, lg.pos.shape[2]):
        ax.plot(lg.pos[:, 0, j, 0], lg.pos[:, 0, j, 1], t, "-.", color=ROBOT_COLORS[j % len(ROBOT_COLORS)],
                lw=1.0, label=f"R{j + 1} (free)")  # fmt: skip
    ax.set_box_aspect((3.0, 1.2, 1.6))
    ax.set_yticks([-2.0, 0.0, 2.0])
    ax.view_init(elev=18.0, azim=-70.0)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("t (s)")
    ax.set_title("a) time-parameterised paths (rotated view)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    bx = fig.add_subplot(1, 2, 2)
    pairs = metrics.batch_pairs(lg, run.batch)
    moving = [o for o, ob in enumerate(s.obstacles) if ob.motion != "static"]
    for o in moving:
        for i in range(n):
            p = pairs.index(f"R{i + 1}-O{o + 1}")
            bx.plot(t, pairs.distance[:, 0, p], color=ROBOT_COLORS[i], lw=1.2, label=f"R{i + 1} to O{o + 1}")
    ob = s.obstacles[moving[0]] if moving else None
    par = (
        (ob.r_v, ob.l_o, ob.p_o, ob.r_o)
        if ob
        else (s.potential.r_v, s.potential.l_o, s.potential.p_o, s.potential.r_o)
    )
    bd = influence_boundary(par, s.potential.eps)
    r_inf = float(np.hypot(bd[:, 0], bd[:, 1]).mean())
    bx.axhline(s.collision.obstacle_distance, color=OBST_COLOR, lw=1.0,
               label=f"collision distance {s.collision.obstacle_distance} m")  # fmt: skip
    bx.axhline(r_inf, color=OBST_COLOR, lw=0.8, ls="--", label=f"influence radius ~{r_inf:.2f} m")
    bx.set_ylim(0.0, 4.0)
    bx.set_xlim(t[0], t[-1])
    bx.set_xlabel("t (s)")
    bx.set_ylabel("distance to the moving obstacle (m)")
    bx.set_title("b) distance of each robot to the moving obstacle", fontsize=9)
    bx.grid(alpha=0.3)
    bx.legend(fontsize=7, loc="upper left")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path)
    return path


def _fig12(runs: dict[str, Run], path: Path) -> Path:
    fig = _new_fig(11.0, 5.0)
    axs = fig.subplots(1, 2)
    for ax, speed, sub in (
        (axs[0], "1x", "a) obstacle 3 at 0.4 m/s (1x)"),
        (axs[1], "3x", "b) obstacle 3 at 1.2 m/s (3x)"),
    ):
        notes: list[str] = []
        for key, ls, lab in ((f"fig12_{speed}_dphidt", "-", r"R1 with $\partial\phi/\partial t$"),
                             (f"fig12_{speed}_no_dphidt", "--", r"R1 without $\partial\phi/\partial t$")):  # fmt: skip
            run = runs[key]
            lg, t = run.log, run.t
            s = run.scenario
            o3 = [o for o, ob in enumerate(s.obstacles) if ob.motion != "static"][0]
            ax.plot(lg.pos[:, 0, 0, 0], lg.pos[:, 0, 0, 1], ls, color="tab:blue", lw=1.5, label=lab)
            d = np.hypot(*(lg.pos[:, 0, 0] - lg.obs_pos[:, 0, o3]).T)
            k = int(np.argmin(d))
            bd = influence_boundary(tuple(getattr(s.obstacles[o3], a) for a in ("r_v", "l_o", "p_o", "r_o")),
                                    s.potential.eps)  # fmt: skip
            _draw_source(ax, lg.obs_pos[k, 0, o3], bd, s.collision.obstacle_distance, alpha=0.2, ls=ls)
            ax.plot(*lg.pos[k, 0, 0], "o", color="tab:blue", ms=4)
            notes.append(f"R1-O3 closest, {'with' if ls == '-' else 'without'}: {d[k]:.2f} m @ {t[k]:.1f} s")
            ev = summarize_events(run)
            for e in ev:
                r = int(e["pair"].split("-")[0][1:]) - 1
                kk = _sample(t, e["t_min_s"])
                ax.plot(*lg.pos[kk, 0, r], "x", color="k", ms=8, mew=2)
                ax.annotate(f"{e['pair']} collision{' (no dphi/dt)' if ls == '--' else ''}\n"
                            f"{e['min_distance_m']:.2f} m @ {e['t_min_s']:.1f} s", lg.pos[kk, 0, r],
                            xytext=(8, -22), textcoords="offset points", fontsize=7)  # fmt: skip
                if r != 0:
                    seg = slice(max(0, kk - 30), min(len(t), kk + 30))
                    ax.plot(lg.pos[seg, 0, r, 0], lg.pos[seg, 0, r, 1], ls, color=ROBOT_COLORS[r], lw=1.0,
                            label=f"R{r + 1} near its collision ({'without' if ls == '--' else 'with'})")  # fmt: skip
        ax.plot(lg.obs_pos[:, 0, o3, 0], lg.obs_pos[:, 0, o3, 1], color=OBST_COLOR, lw=3, alpha=0.35,
                label="obstacle 3 path (patrol x = 10)")  # fmt: skip
        ax.text(0.02, 0.98, "\n".join(notes), transform=ax.transAxes, va="top", fontsize=7, color="tab:blue",
                bbox={"facecolor": "white", "edgecolor": "0.8", "alpha": 0.9})  # fmt: skip
        ax.set_xlim(6.5, 13.0)
        ax.set_ylim(-3.0, 3.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(sub + "; circles: obstacle 3 at R1's closest approach", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle("Fig. 12: robot 1's path with (solid) and without (dashed) the dphi/dt term", fontsize=10)
    fig.savefig(path)
    return path


def summarize_events(run: Run) -> list[dict]:
    pairs = metrics.batch_pairs(run.log, run.batch)
    return [e.as_dict() for e in metrics.collision_events(pairs, run.log.t, 0)]


def _fig12_all_robots(runs: dict[str, Run], path: Path) -> Path:
    """Companion of Fig. 12b: the whole formation at 3x, where the collision without dphi/dt happens."""
    fig = _new_fig(11.0, 5.0)
    axs = fig.subplots(1, 2)
    for ax, key, sub in ((axs[0], "fig12_3x_dphidt", r"a) 3x, with $\partial\phi/\partial t$"),
                         (axs[1], "fig12_3x_no_dphidt", r"b) 3x, without $\partial\phi/\partial t$")):  # fmt: skip
        run = runs[key]
        lg, t, n, s = run.log, run.t, run.n, run.scenario
        o3 = [o for o, ob in enumerate(s.obstacles) if ob.motion != "static"][0]
        pairs = metrics.batch_pairs(lg, run.batch)
        evs = metrics.collision_events(pairs, lg.t, 0)
        if evs:
            k = _sample(t, evs[0].t_min)
            when = f"first collision {evs[0].pair} at {evs[0].t_min:.1f} s"
        else:
            ca = metrics.closest_approach(pairs, lg.t, 0)
            k = _sample(t, ca["t_s"])
            when = (
                f"closest approach {ca['pair']} at {ca['t_s']:.1f} s ({ca['clearance_m']:+.3f} m clearance)"
            )
        seg = slice(_sample(t, 28.0), _sample(t, 45.0))
        for i in range(n):
            ax.plot(lg.pos[seg, 0, i, 0], lg.pos[seg, 0, i, 1], color=ROBOT_COLORS[i], lw=1.3,
                    label=f"R{i + 1} (28-45 s)")  # fmt: skip
        _triangle(ax, lg.pos[k, 0, :n], color="k", label=f"formation at {t[k]:.1f} s")
        bd = influence_boundary(tuple(getattr(s.obstacles[o3], a) for a in ("r_v", "l_o", "p_o", "r_o")),
                                s.potential.eps)  # fmt: skip
        _draw_source(ax, lg.obs_pos[k, 0, o3], bd, s.collision.obstacle_distance, alpha=0.3)
        ax.plot(lg.obs_pos[seg, 0, o3, 0], lg.obs_pos[seg, 0, o3, 1], color=OBST_COLOR, lw=3, alpha=0.3,
                label="obstacle 3 path")  # fmt: skip
        for e in evs:
            r = int(e.pair.split("-")[0][1:]) - 1
            kk = _sample(t, e.t_min)
            if kk != k:
                _draw_source(ax, lg.obs_pos[kk, 0, o3], bd, s.collision.obstacle_distance, alpha=0.15, ls=":")
                ax.annotate(f"O3 @ {t[kk]:.1f} s", lg.obs_pos[kk, 0, o3], xytext=(-75, -4), textcoords="offset points",
                            fontsize=7, color=OBST_COLOR)  # fmt: skip
            ax.plot(*lg.pos[kk, 0, r], "x", color="k", ms=8, mew=2)
            ax.annotate(f"{e.pair}: {e.min_distance:.2f} m\n@ {e.t_min:.1f} s", lg.pos[kk, 0, r], xytext=(8, 6),
                        textcoords="offset points", fontsize=7)  # fmt: skip
        ax.set_xlim(6.5, 13.0)
        ax.set_ylim(-3.0, 3.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{sub}: {when}", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle("Fig. 12 companion: all three robots at 3x obstacle speed (x = collision, 0.35 m to the centre)",
                 fontsize=10)  # fmt: skip
    fig.savefig(path)
    return path


def _experiment_figures(
    run: Run, nums: tuple[int, ...], tag: str, label: str, snapshots, out: Path
) -> list[Path]:
    lg, n = run.log, run.n
    qf, qp = lg.qf_err[:, 0], lg.qp_err[:, 0]
    f_paths, f_dist, f_beta, f_xy, f_th, f_pot = nums
    paths = [
        _fig_paths(run, snapshots, f"Fig. {f_paths}: {label}: paths, obstacles and formation snapshots",
                   out / f"fig{f_paths:02d}_{tag}_paths.png"),
        _fig_errors(run, [(qf[:, 1], r"$\tilde d_1 = \tilde\rho_3$ (|R1R3|)", "tab:blue"),
                          (qf[:, 0], r"$\tilde d_2 = \tilde\rho_2$ (|R1R2|)", "tab:orange")],
                    "shape error (m)", f"Fig. {f_dist}: {label}: shape errors " + r"$\tilde d_1, \tilde d_2$",
                    out / f"fig{f_dist:02d}_{tag}_shape_distance_errors.png"),
        _fig_errors(run, [(qf[:, 2], r"$\tilde\beta = \tilde\beta_3$", "tab:green")], "shape error (rad)",
                    f"Fig. {f_beta}: {label}: shape error " + r"$\tilde\beta$",
                    out / f"fig{f_beta:02d}_{tag}_shape_angle_error.png", angle=True),
        _fig_errors(run, [(qp[:, 0], r"$\tilde x_c$", "tab:blue"), (qp[:, 1], r"$\tilde y_c$", "tab:orange")],
                    "posture error (m)", f"Fig. {f_xy}: {label}: posture errors " + r"$\tilde x_c, \tilde y_c$",
                    out / f"fig{f_xy:02d}_{tag}_posture_position_errors.png"),
        _fig_errors(run, [(qp[:, 2], r"$\tilde\theta$", "tab:green")], "posture error (rad)",
                    f"Fig. {f_th}: {label}: posture error " + r"$\tilde\theta$",
                    out / f"fig{f_th:02d}_{tag}_posture_angle_error.png", angle=True),
    ]  # fmt: skip
    r = lg.pos.shape[2]
    groups = [(list(range(n)), f"formation robots R1-R{n}")]
    if r > n:
        groups = [(groups[0][0], "a) " + groups[0][1]), (list(range(n, r)), f"b) free robots R{n + 1}-R{r}")]
    paths.append(_fig_potentials(run, groups, f"Fig. {f_pot}: {label}: each robot's potential",
                                 out / f"fig{f_pot:02d}_{tag}_potentials.png"))  # fmt: skip
    return paths


FIGURES = {
    "exp1": ("fig05_exp1_paths.png", "fig06_exp1_shape_distance_errors.png", "fig07_exp1_shape_angle_error.png",
             "fig08_exp1_posture_position_errors.png", "fig09_exp1_posture_angle_error.png",
             "fig10_exp1_potentials.png", "fig11_exp1_time_paths.png"),
    "fig12": ("fig12_robot1_dphidt.png", "fig12c_3x_all_robots.png"),
    "exp2": ("fig13_exp2_paths.png", "fig14_exp2_shape_distance_errors.png", "fig15_exp2_shape_angle_error.png",
             "fig16_exp2_posture_position_errors.png", "fig17_exp2_posture_angle_error.png",
             "fig18_exp2_potentials.png"),
}  # fmt: skip


def write_figures(runs: dict[str, Run], out: Path, progress: Progress | None = None) -> list[Path]:
    """Every figure whose runs are in ``runs``; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    jobs: list[Callable[[], list[Path]]] = []
    if "exp1" in runs:
        jobs.append(lambda: _experiment_figures(runs["exp1"], (5, 6, 7, 8, 9, 10), "exp1", "Experiment 1",
                                                SNAPSHOTS_EXP1, out))  # fmt: skip
        jobs.append(lambda: [_fig_time_paths(runs["exp1"], "Fig. 11: Experiment 1: time-parameterised paths",
                                             out / "fig11_exp1_time_paths.png")])  # fmt: skip
    if all(k in runs for k in FIG12_KEYS):
        jobs.append(lambda: [_fig12(runs, out / "fig12_robot1_dphidt.png"),
                             _fig12_all_robots(runs, out / "fig12c_3x_all_robots.png")])  # fmt: skip
    if "exp2" in runs:
        jobs.append(lambda: _experiment_figures(runs["exp2"], (13, 14, 15, 16, 17, 18), "exp2", "Experiment 2",
                                                SNAPSHOTS_EXP2, out))  # fmt: skip
    written: list[Path] = []
    for i, job in enumerate(jobs):
        written.extend(job())
        if progress is not None:
            progress("figures", i + 1, len(jobs))
    return written


# --------------------------------------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------------------------------------
@dataclass
class Result:
    """What :func:`reproduce` produced."""

    summary: dict
    figures: list[Path] = field(default_factory=list)
    runs: dict[str, Run] = field(default_factory=dict)
    summary_path: Path | None = None


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def reproduce(
    target: str, out_dir: str | Path, progress: Progress | None = None, figures: bool = True
) -> Result:
    """Simulate ``target`` (``exp1``, ``exp2``, ``fig12`` or ``all``), write ``out_dir/summary.json`` and
    the figures; returns the summary (the same dict as the file), the figure paths and the runs."""
    if target not in TARGETS:
        raise ValueError(f"unknown target {target!r}: choose one of {list(TARGETS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    runs = simulate(run_scenarios(TARGETS[target]), progress=progress)
    elapsed = time.perf_counter() - t0
    ref = runs[REFERENCE]
    summary: dict = {key: summarize(runs[key], ref) for key in TARGETS[target]}
    summary["_meta"] = meta(runs, target, elapsed)
    summary = _jsonable(summary)
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2) + "\n")
    figs = write_figures(runs, out, progress=progress) if figures else []
    return Result(summary, figs, runs, path)
