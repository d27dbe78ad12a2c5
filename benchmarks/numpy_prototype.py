"""BENCHMARK-ONLY: a plain-numpy prototype of one env step, to compare against the numba core.

This file exists only to justify the choice of implementation (the last column of the core table in
docs/benchmarks.md). It is not part of the package, nothing imports it but ``benchmarks/core.py``, and it is
not maintained as physics: the one implementation is :mod:`nullspace_formation.sim.core`.

It computes what one ``core.advance`` + ``core.evaluate`` computes, for the case the benchmark times:
N = 3 formation robots, no free robots, static and patrolling obstacles, the paper's sinusoid, one set of
parameters for the whole batch (a simplification that favours numpy), no actuator limits, no dynamic
model. Everything is batched over the leading axis B with elementwise ufuncs, ``einsum`` and a batched
``np.linalg.solve`` for the two damped pseudo-inverses. ``check`` compares it with the core.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nullspace_formation.physics import config as C
from nullspace_formation.physics.trajectory import OBS_PATROL, OBS_STATIC, TRAJ_SINUSOID
from nullspace_formation.sim.core import Batch, Evaluation, State


def _wrap(x: np.ndarray) -> np.ndarray:
    return np.where((x > -np.pi) & (x <= np.pi), x, np.pi - np.mod(np.pi - x, 2.0 * np.pi))


@dataclass
class Prototype:
    """The constants of a homogeneous batch (taken from environment 0 of a core batch)."""

    a: float
    dt: float
    k_f: float
    k_p: float
    k_phi: float
    eps: float
    lam_j: float
    lam_phi: float
    use_dphidt: bool
    c_obs: float
    c_rob: float
    qfd: np.ndarray  # (3,)
    theta_d: float
    traj: np.ndarray  # (8,)
    obs_kind: np.ndarray  # (O,)
    obs_par: np.ndarray  # (O, 9)

    @staticmethod
    def from_batch(batch: Batch) -> Prototype:
        if batch.n != 3 or batch.n_free != 0:
            raise ValueError("the prototype covers N = 3 formation robots and no free robots")
        if int(batch.traj_kind[0]) != TRAJ_SINUSOID:
            raise ValueError("the prototype covers the sinusoid reference only")
        kinds = batch.obs_kind[0]
        if not np.all((kinds == OBS_STATIC) | (kinds == OBS_PATROL)):
            raise ValueError("the prototype covers static and patrolling obstacles only")
        c = batch.cfg[0]
        if c[C.LIMITS_ON] > 0.5 or c[C.DYN_ON] > 0.5:
            raise ValueError("the prototype covers perfect tracking without limits only")
        return Prototype(
            a=c[C.A], dt=c[C.DT], k_f=c[C.K_F], k_p=c[C.K_P], k_phi=c[C.K_PHI], eps=c[C.EPS],
            lam_j=c[C.LAM_J], lam_phi=c[C.LAM_PHI], use_dphidt=c[C.USE_DPHIDT] > 0.5,
            c_obs=c[C.COLL_OBS], c_rob=c[C.COLL_ROB], qfd=batch.qfd[0].copy(), theta_d=float(batch.theta_d[0]),
            traj=batch.traj_par[0].copy(), obs_kind=kinds.copy(), obs_par=batch.obs_par[0].copy(),
        )  # fmt: skip

    # ---------------------------------------------------------------------------------------------------
    def obstacles(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Obstacle positions and velocities (B, O, 2) at times ``t`` (B,)."""
        p = self.obs_par
        x0, y0 = p[:, 0], p[:, 1]
        dx, dy = p[:, 2] - x0, p[:, 3] - y0
        length = np.hypot(dx, dy)
        speed = p[:, 4]
        moving = (self.obs_kind == OBS_PATROL) & (length > 0.0) & (speed != 0.0)
        safe_len = np.where(moving, length, 1.0)
        ux, uy = dx / safe_len, dy / safe_len
        s = np.mod(speed[None, :] * t[:, None], 2.0 * safe_len[None, :])
        fwd = s <= safe_len[None, :]
        along = np.where(fwd, s, 2.0 * safe_len[None, :] - s)
        sign = np.where(fwd, 1.0, -1.0)
        pos = np.empty((t.shape[0], p.shape[0], 2))
        vel = np.empty_like(pos)
        pos[..., 0] = np.where(moving, x0 + along * ux, x0)
        pos[..., 1] = np.where(moving, y0 + along * uy, y0)
        vel[..., 0] = np.where(moving, sign * speed * ux, 0.0)
        vel[..., 1] = np.where(moving, sign * speed * uy, 0.0)
        return pos, vel

    def evaluate(self, k: np.ndarray, pos: np.ndarray, psi: np.ndarray) -> dict[str, np.ndarray]:
        """Baseline commands and sensing at the states ``(k, pos, psi)``; returns a dict of arrays."""
        bsz = pos.shape[0]
        t = k * self.dt
        tr = self.traj
        # reference (x0, y0, speed, amplitude, omega, phase)
        xr = tr[0] + tr[2] * t
        arg = tr[4] * xr + tr[5]
        qpd = np.stack([xr, tr[1] + tr[3] * np.sin(arg), np.full(bsz, self.theta_d)], axis=1)
        dqpd = np.stack([np.full(bsz, tr[2]), tr[3] * tr[4] * np.cos(arg) * tr[2], np.zeros(bsz)], axis=1)
        opos, ovel = self.obstacles(t)

        # potential: (B, N, O) pairs
        d = pos[:, :, None, :] - opos[:, None, :, :]
        dx, dy = d[..., 0], d[..., 1]
        r_v, l_o, p_o, r_o = (self.obs_par[:, j] for j in (5, 6, 7, 8))
        e = -(dx * dx / l_o + dy * dy / p_o)
        g = r_v * np.exp(e)
        tilt = 1.0 + self.eps * (dx + dy)
        val = g * tilt - r_o
        on = val > 0.0
        gx = np.where(on, g * (-2.0 * dx / l_o * tilt + self.eps), 0.0)
        gy = np.where(on, g * (-2.0 * dy / p_o * tilt + self.eps), 0.0)
        phi_i = np.where(on, val, 0.0).sum(axis=2)
        grad = np.stack([gx.sum(axis=2), gy.sum(axis=2)], axis=2)  # (B, N, 2)
        dphi_i = -(gx * ovel[:, None, :, 0] + gy * ovel[:, None, :, 1]).sum(axis=2)

        # shape, posture, their errors and Jacobians (N = 3)
        v = pos[:, 1:] - pos[:, :1]  # (B, 2, 2): v_2, v_3
        r2 = (v * v).sum(axis=2)
        rho = np.sqrt(r2)
        ang = np.arctan2(v[..., 1], v[..., 0])
        qf = np.stack([rho[:, 0], rho[:, 1], _wrap(ang[:, 0] - ang[:, 1])], axis=1)
        qf_err = self.qfd[None, :] - qf
        qf_err[:, 2] = _wrap(qf_err[:, 2])
        cen = pos.mean(axis=1)
        dc = pos[:, 0] - cen
        qp = np.stack([cen[:, 0], cen[:, 1], np.arctan2(dc[:, 0], dc[:, 1])], axis=1)
        qp_err = qpd - qp
        qp_err[:, 2] = _wrap(qp_err[:, 2])

        unit = v / np.where(rho > 0.0, rho, 1.0)[..., None] * (rho > 0.0)[..., None]
        ga = np.stack([-v[..., 1], v[..., 0]], axis=2) / (r2 + 1e-18)[..., None]  # d angle(v_k) / d v_k
        jf = np.zeros((bsz, 3, 6))
        jf[:, 0, 0:2] = -unit[:, 0]
        jf[:, 0, 2:4] = unit[:, 0]
        jf[:, 1, 0:2] = -unit[:, 1]
        jf[:, 1, 4:6] = unit[:, 1]
        jf[:, 2, 0:2] = -ga[:, 0] + ga[:, 1]
        jf[:, 2, 2:4] = ga[:, 0]
        jf[:, 2, 4:6] = -ga[:, 1]
        s = (dc * dc).sum(axis=1) + 1e-18
        tvec = np.stack([dc[:, 1] / s, -dc[:, 0] / s], axis=1)
        jp = np.zeros((bsz, 3, 6))
        jp[:, 0, 0::2] = 1.0 / 3.0
        jp[:, 1, 1::2] = 1.0 / 3.0
        coef = np.array([2.0 / 3.0, -1.0 / 3.0, -1.0 / 3.0])
        jp[:, 2, 0::2] = coef[None, :] * tvec[:, :1]
        jp[:, 2, 1::2] = coef[None, :] * tvec[:, 1:]

        # controller: dX = z + J_f^+ (K_f tanh q~_f + J_f (J_phi^+ s - z)),  z = J_p^+ (dq_pd + K_p tanh q~_p)
        eye = np.eye(3)[None]
        phi_tot = phi_i.sum(axis=1)
        sgain = self.k_phi * np.tanh(-phi_tot) - (dphi_i.sum(axis=1) if self.use_dphidt else 0.0)
        gflat = grad.reshape(bsz, 6)
        gg = (gflat * gflat).sum(axis=1)
        xob = np.where((phi_tot > 0.0)[:, None], gflat * (sgain / (gg + self.lam_phi**2))[:, None], 0.0)
        lam2 = self.lam_j**2
        rhs_p = dqpd + self.k_p * np.tanh(qp_err)
        z = np.einsum("bri,br->bi", jp, np.linalg.solve(np.einsum("bri,bci->brc", jp, jp) + lam2 * eye,
                                                         rhs_p[..., None])[..., 0])  # fmt: skip
        rhs_f = self.k_f * np.tanh(qf_err) + np.einsum("bri,bi->br", jf, xob - z)
        dxf = np.einsum("bri,br->bi", jf, np.linalg.solve(np.einsum("bri,bci->brc", jf, jf) + lam2 * eye,
                                                          rhs_f[..., None])[..., 0])  # fmt: skip
        vel_w = (z + dxf).reshape(bsz, 3, 2)
        c, sn = np.cos(psi), np.sin(psi)
        u = np.stack([c * vel_w[..., 0] + sn * vel_w[..., 1], (-sn * vel_w[..., 0] + c * vel_w[..., 1]) / self.a],
                     axis=2)  # fmt: skip

        # clearance
        d_obs = np.hypot(dx, dy).min(axis=(1, 2)) - self.c_obs
        pr = pos[:, [0, 0, 1]] - pos[:, [1, 2, 2]]
        d_rob = np.hypot(pr[..., 0], pr[..., 1]).min(axis=1) - self.c_rob
        clear = np.minimum(d_obs, d_rob)
        return {"u_base": u, "qf_err": qf_err, "qp_err": qp_err, "phi": phi_i, "dphidt": dphi_i,
                "clearance": clear, "collision": clear < 0.0}  # fmt: skip

    def advance(self, pos: np.ndarray, psi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold step of every robot under ``u`` (B, N, 2)."""
        a, dt = self.a, self.dt
        uu, w = u[..., 0], u[..., 1]
        c0, s0 = np.cos(psi), np.sin(psi)
        mx, my = pos[..., 0] - a * c0, pos[..., 1] - a * s0
        half = 0.5 * w * dt
        small = np.abs(half) < 1e-4
        sinc = np.where(
            small, 1.0 - half * half / 6.0 + half**4 / 120.0, np.sin(half) / np.where(small, 1.0, half)
        )
        straight = np.abs(w) < 1e-9
        kk = uu * dt * np.where(straight, 1.0, sinc)
        mid = np.where(straight, psi, psi + half)
        mx = mx + kk * np.cos(mid)
        my = my + kk * np.sin(mid)
        psi1 = _wrap(np.where(straight, psi, psi + w * dt))
        out = np.stack([mx + a * np.cos(psi1), my + a * np.sin(psi1)], axis=2)
        return out, psi1

    def step(self, k: np.ndarray, pos: np.ndarray, psi: np.ndarray, u: np.ndarray):
        """``advance`` then ``evaluate`` at the new state: ``(k + 1, pos', psi', evaluation)``."""
        pos1, psi1 = self.advance(pos, psi, u)
        return k + 1, pos1, psi1, self.evaluate(k + 1, pos1, psi1)


def check(batch: Batch, state: State, ev: Evaluation) -> float:
    """Largest absolute difference between the prototype and the core's evaluation ``ev`` at ``state``."""
    proto = Prototype.from_batch(batch)
    out = proto.evaluate(state.k, state.pos, state.psi)
    worst = 0.0
    for name in ("u_base", "qf_err", "qp_err", "phi", "dphidt", "clearance"):
        worst = max(worst, float(np.max(np.abs(out[name] - getattr(ev, name)))))
    return worst


__all__ = ["Prototype", "check"]
