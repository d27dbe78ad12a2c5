"""Frames of one environment (``rgb_array`` / ``human``), drawn with matplotlib.

A frame shows the robots as oriented bodies with their collision circles, the obstacles with their collision
discs and influence regions, the reference path, the desired formation at the current reference as a ghost,
and the time and errors. It reads the task's batched arrays; it computes no physics beyond what the core
exposes (the reference path comes from the core's trajectory kernel, the ghost from geometry's inverse map).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..physics import config as C
from ..physics.geometry import formation_slots_1
from ..physics.potential import influence_radius
from ..physics.trajectory import OBS_LO, OBS_PO, OBS_RO, OBS_RV, reference_1

if TYPE_CHECKING:  # pragma: no cover
    from ..rl.task import FormationTask

ROBOT_COLORS = ("#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")


def reference_path(task: FormationTask, i: int, samples: int = 240) -> np.ndarray:
    """The reference centroid over the episode of environment ``i``: (samples, 2)."""
    b = task.batch
    t_end = float(b.horizon[i]) * task.dt
    out = np.empty((samples, 2))
    for j, t in enumerate(np.linspace(0.0, t_end, samples)):
        x, y, _, _ = reference_1(b.traj_kind[i], b.traj_par[i], b.wps[i], b.nwp[i], float(t))
        out[j] = (x, y)
    return out


class FrameRenderer:
    """Draws frames of environment ``i`` of a task into an RGB array (H, W, 3) uint8."""

    def __init__(self, width: int = 600, height: int = 600, half_width_m: float = 4.0) -> None:
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.width, self.height = int(width), int(height)
        self.half = float(half_width_m)
        self.fig = Figure(figsize=(self.width / 100, self.height / 100), dpi=100)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.0, 0.0, 1.0, 1.0))
        self._path_key = None
        self._path = None
        self._window = None

    def frame(self, task: FormationTask, i: int = 0) -> np.ndarray:
        from matplotlib.patches import Circle, Polygon

        b, st, ev = task.batch, task.state, task.ev
        n = b.n
        cfg = b.cfg[i]
        key = (id(task), i, b.traj_kind[i], tuple(b.traj_par[i]), b.wps[i].tobytes())
        if key != self._path_key:
            self._path_key, self._path = key, reference_path(task, i)
        ax = self.ax
        ax.clear()
        ax.set_aspect("equal")
        ax.set_facecolor("#fbfbf8")
        pos = st.pos[i]
        cx, cy = pos[:n].mean(axis=0)
        # keep the window still while the formation stays inside its middle half
        if self._window is None or abs(cx - self._window[0]) > self.half / 2 or abs(cy - self._window[1]) > self.half / 2:
            self._window = (cx, cy)
        wx, wy = self._window
        aspect = self.height / self.width
        ax.set_xlim(wx - self.half, wx + self.half)
        ax.set_ylim(wy - self.half * aspect, wy + self.half * aspect)
        ax.grid(True, color="#e4e4e4", lw=0.6)
        ax.plot(self._path[:, 0], self._path[:, 1], color="#999999", lw=1.2, ls="--", zorder=1)
        xd, yd, thd = ev.ref[i, 0], ev.ref[i, 1], ev.ref[i, 2]
        ax.plot([xd], [yd], marker="+", color="k", ms=10, zorder=2)
        ghost = np.empty((n, 2))
        formation_slots_1(b.qfd[i], n, xd, yd, thd, ghost)
        ax.add_patch(Polygon(ghost, closed=True, fill=False, ec="#777777", ls=":", lw=1.2, zorder=2))
        # obstacles: collision disc and influence region
        for o in range(b.n_obstacles):
            if b.obs_kind[i, o] == 0:
                continue
            ox, oy = ev.obs_pos[i, o]
            par = b.obs_par[i, o]
            reach = influence_radius(par[OBS_RV], par[OBS_LO], par[OBS_PO], par[OBS_RO], cfg[C.EPS])
            ax.add_patch(Circle((ox, oy), reach, color="#f4a582", alpha=0.25, zorder=1))
            ax.add_patch(Circle((ox, oy), cfg[C.COLL_OBS], color="#b2182b", alpha=0.8, zorder=3))
            vx, vy = ev.obs_vel[i, o]
            if vx or vy:
                ax.arrow(ox, oy, vx, vy, width=0.02, color="#67001f", zorder=4, length_includes_head=True)
        # formation outline and robots
        ax.add_patch(Polygon(pos[:n], closed=True, fill=True, fc="#1f77b4", alpha=0.08, ec="#1f77b4", lw=1.0, zorder=2))
        a = cfg[C.A]
        rr = cfg[C.COLL_ROB] / 2
        for r in range(b.n_robots):
            x, y = pos[r]
            p = st.psi[i, r]
            col = ROBOT_COLORS[r % len(ROBOT_COLORS)] if r < n else "#555555"
            mx, my = x - a * math.cos(p), y - a * math.sin(p)
            c, s = math.cos(p), math.sin(p)
            body = np.array([[0.28, 0.0], [-0.14, 0.14], [-0.14, -0.14]])
            pts = np.stack([mx + c * body[:, 0] - s * body[:, 1], my + s * body[:, 0] + c * body[:, 1]], axis=1)
            ax.add_patch(Polygon(pts, closed=True, color=col, zorder=5))
            ax.add_patch(Circle((x, y), rr, fill=False, ec=col, lw=1.0, ls="-", zorder=5))
            if r >= n:
                reach = influence_radius(cfg[C.ROBOT_RV], cfg[C.ROBOT_L], cfg[C.ROBOT_P], cfg[C.ROBOT_RO], cfg[C.EPS])
                ax.add_patch(Circle((x, y), reach, color="#bbbbbb", alpha=0.2, zorder=1))
            ax.plot([x], [y], marker=".", color="k", ms=3, zorder=6)
        t = st.k[i] * cfg[C.DT]
        txt = (f"t = {t:5.1f} s   |q~f| = {np.linalg.norm(ev.qf_err[i]):.3f}   |q~p| = {np.linalg.norm(ev.qp_err[i]):.3f}\n"
               f"phi = {ev.phi[i, :n].sum():.3f}   clearance = {ev.clearance[i]:.2f} m"
               + ("   COLLISION" if ev.collision[i] else ""))  # fmt: skip
        ax.text(0.01, 0.99, txt, transform=ax.transAxes, va="top", ha="left", family="monospace", fontsize=8,
                bbox=dict(fc="white", ec="#cccccc", alpha=0.85))  # fmt: skip
        ax.set_xticklabels([])
        ax.set_yticklabels([])
        self.canvas.draw()
        buf = np.asarray(self.canvas.buffer_rgba())
        return np.ascontiguousarray(buf[: self.height, : self.width, :3])


class HumanViewer:
    """Shows frames in a matplotlib window (``render_mode="human"``)."""

    def __init__(self, fps: float) -> None:
        import matplotlib.pyplot as plt

        self.plt = plt
        self.fps = fps
        self.fig = None
        self.im = None

    def show(self, frame: np.ndarray) -> None:
        if self.fig is None:
            self.plt.ion()
            self.fig, ax = self.plt.subplots(figsize=(frame.shape[1] / 100, frame.shape[0] / 100), dpi=100)
            ax.axis("off")
            self.im = ax.imshow(frame)
        else:
            self.im.set_data(frame)
        self.fig.canvas.draw_idle()
        self.plt.pause(1.0 / self.fps)

    def close(self) -> None:
        if self.fig is not None:
            self.plt.close(self.fig)
            self.fig = None
