"""Inter-robot avoidance of the formation (``[controller] inter_robot_avoidance``, docs/design.md item 9).

The expected values are written again in numpy from the design's equations (the pair potential, its
reach rule from the desired shape, eqs. 17, 21-23 and 27) and compared with what the core returns.
"""

from __future__ import annotations

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from test_controller import (
    blockdiag_jr,
    evaluate_at,
    make_scenario,
    near_obstacle_case,
    np_jf,
    np_potential,
    np_shape,
)

import nullspace_formation  # noqa: F401  (registers the env)
from nullspace_formation.physics import config as C
from nullspace_formation.physics.controller import formation_pairs_1
from nullspace_formation.rl.task import FormationTask
from nullspace_formation.scenarios import batching
from nullspace_formation.scenarios.family import load_any
from nullspace_formation.scenarios.scenario import Controller, Obstacle, ScenarioError, scenario_from_dict
from nullspace_formation.sim import core

TOL = 1e-9


def np_desired_slots(rho, beta):
    """The desired shape's positions, unrotated: robot 1 at the origin, robot k at rho_k along -beta_k."""
    ang = np.concatenate([[0.0], -np.asarray(beta)])
    return np.vstack([[0.0, 0.0], np.asarray(rho)[:, None] * np.c_[np.cos(ang), np.sin(ang)]])


def np_pairs(p, rho, beta, pot):
    """Per-robot pair potentials (N,), their gradient J_phi (2N,), and the sum over pairs (design item 9)."""
    n = p.shape[0]
    slots = np_desired_slots(rho, beta)
    ln = math.log(pot.r_v / pot.r_o)
    phis, grad, total = np.zeros(n), np.zeros(2 * n), 0.0
    for i in range(n):
        for j in range(i + 1, n):
            d = np.linalg.norm(slots[i] - slots[j])
            w = min(max(pot.l_o, pot.p_o), (0.8 * d) ** 2 / ln)
            dv = p[i] - p[j]
            gau = pot.r_v * math.exp(-(dv @ dv) / w)
            if gau - pot.r_o > 0:
                g = -2.0 * dv / w * gau
                phis[[i, j]] += gau - pot.r_o
                grad[2 * i : 2 * i + 2] += g
                grad[2 * j : 2 * j + 2] -= g
                total += gau - pot.r_o
    return phis, grad, total


def terms_with_pairs(s, pos, t):
    """dq_fc, dq_obc (eq. 23 with the pairs in phi and J_phi) and J_f, from numpy alone."""
    n, c, pot = s.n, s.controller, s.potential
    p = pos[:n]
    qfd = np.array(s.formation.rho + tuple(math.radians(b) for b in s.formation.beta_deg))
    err = qfd - np_shape(p)
    err[n - 1 :] = np.angle(np.exp(1j * err[n - 1 :]))
    sources = []
    for o in s.obstacles:
        v = np.asarray(o.velocity) if o.motion == "linear" else np.zeros(2)
        sources.append((np.asarray(o.position) + v * t, v, (o.r_v, o.l_o, o.p_o, o.r_o)))
    phis, j_phi, dphi = np.zeros(n), np.zeros(2 * n), 0.0
    for i in range(n):
        ph, g, dph = np_potential(p[i, 0], p[i, 1], sources, pot.eps)
        phis[i], j_phi[2 * i : 2 * i + 2] = ph, g
        dphi += dph
    phi = phis.sum()
    pair_phis, pair_grad, pair_total = np_pairs(p, s.formation.rho, np.radians(s.formation.beta_deg), pot)
    phi += pair_total
    j_phi += pair_grad
    gain = c.k_phi * math.tanh(-phi) - dphi
    jf = np_jf(p)
    dq_obc = jf @ (j_phi / (j_phi @ j_phi + c.lambda_phi**2)) * gain if phi > 0 else np.zeros(2 * n - 3)
    return dict(dq_fc=c.k_f * np.tanh(err), dq_obc=dq_obc, jf=jf, phis=phis + pair_phis, pair_total=pair_total,
                dphi=dphi)  # fmt: skip


def squeezed_case(rng, n, moving=True):
    """near_obstacle_case shrunk about robot 1 to 0.45 of its size, the obstacles' positions at t with it:
    pairs within reach, obstacles still near."""
    pos, hd, obs, _, t = near_obstacle_case(rng, n, moving=moving)
    c = pos[0].copy()
    pos = c + 0.45 * (pos - c)
    moved = []
    for o in obs:
        v = np.asarray(o.velocity) if o.motion == "linear" else np.zeros(2)
        here = c + 0.45 * (np.asarray(o.position) + v * t - c)
        moved.append(replace(o, position=tuple(here - v * t)))
    return pos, hd, moved, t


# --------------------------------------------------------------------------------------------------------
# the option off: nothing changes
# --------------------------------------------------------------------------------------------------------
def test_off_by_default_in_files_families_and_rows():
    assert Controller().inter_robot_avoidance is False
    for name in ("random", "realistic", "paper_exp1"):
        src = load_any(name)
        assert src.controller.inter_robot_avoidance is False
        assert np.all(FormationTask(2, name).batch.cfg[:, C.PAIR_ON] == 0.0)


@pytest.mark.parametrize("seed", range(3))
def test_on_equals_off_bit_for_bit_when_no_pair_is_within_reach(seed):
    """Robots in the desired shape (every pair at its desired distance, outside its reach): the pairs add
    exactly nothing, so the commands are the paper's to the last bit."""
    rng = np.random.default_rng(5 + seed)
    _, hd, obs, _, t = near_obstacle_case(rng, 4)
    s = make_scenario(np.zeros((4, 2)), hd, obs)
    slots = np_desired_slots(s.formation.rho, np.radians(s.formation.beta_deg)) + rng.uniform(-1, 1, 2)
    off = replace(s, formation=replace(s.formation, positions=tuple(map(tuple, slots))))
    on = replace(off, controller=replace(off.controller, inter_robot_avoidance=True))
    _, _, ev_off = evaluate_at(off, slots, t)
    _, _, ev_on = evaluate_at(on, slots, t)
    assert np.abs(ev_off.u_base).max() > 0.05
    assert np.array_equal(ev_on.u_base, ev_off.u_base) and np.array_equal(ev_on.phi, ev_off.phi)


# --------------------------------------------------------------------------------------------------------
# the pair term
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n,seed", [(n, seed) for n in (3, 4, 6) for seed in range(3)])
def test_pair_gradient_matches_finite_differences(n, seed):
    rng = np.random.default_rng(20 + seed + 10 * n)
    pos, hd, obs, _ = squeezed_case(rng, n)
    s = make_scenario(pos, hd, obs)
    batch, _ = batching.batch_from_scenarios([s])
    cfg, qfd = batch.cfg[0], batch.qfd[0]

    def pairs(p):
        g, ph = np.zeros(2 * n), np.zeros(n)
        total = formation_pairs_1(p, n, qfd, cfg, g, ph)
        return total, g, ph

    total, g, ph = pairs(pos.copy())
    assert total > 0.05  # some pairs within reach
    np.testing.assert_allclose(ph.sum(), 2.0 * total, rtol=1e-14)
    h = 1e-6
    fd = np.zeros(2 * n)
    for k in range(2 * n):
        e = np.zeros(2 * n)
        e[k] = h
        fd[k] = (pairs(pos + e.reshape(n, 2))[0] - pairs(pos - e.reshape(n, 2))[0]) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=0, atol=1e-7)
    ref_phis, ref_grad, ref_total = np_pairs(pos, s.formation.rho, np.radians(s.formation.beta_deg), s.potential)
    np.testing.assert_allclose(g, ref_grad, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ph, ref_phis, rtol=0, atol=1e-13)


@pytest.mark.parametrize("n,seed", [(n, seed) for n in (3, 4, 5, 6) for seed in range(4)])
def test_eq27_holds_with_pairs(n, seed):
    """Perfect tracking: J_f J_r U_c = dq_fc + dq_obc, the pairs in phi and J_phi, obstacles moving."""
    rng = np.random.default_rng(60 + seed + 10 * n)
    pos, hd, obs, t = squeezed_case(rng, n)
    s = make_scenario(pos, hd, obs, inter_robot_avoidance=True)
    _, state, ev = evaluate_at(s, pos, t)
    ref = terms_with_pairs(s, state.pos[0], t)
    assert ref["pair_total"] > 0.05 and abs(ref["dphi"]) > 1e-4
    np.testing.assert_allclose(ev.phi[0, :n], ref["phis"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ev.dphidt[0, :n].sum(), ref["dphi"], rtol=0, atol=1e-12)  # no pair term
    dx = blockdiag_jr(state.psi[0, :n], s.robot.a) @ ev.u_base[0, :n].ravel()
    np.testing.assert_allclose(ref["jf"] @ dx, ref["dq_fc"] + ref["dq_obc"], rtol=0, atol=TOL)


def pinched_scenario(avoid: bool):
    """Robots 1 and 2 0.5 m apart (desired 1.2 m, reach 0.885 m); an obstacle 0.7 m beyond robot 2 runs at
    it along the pair's line, so the paper's scheme pushes robot 2 onto robot 1."""
    return make_scenario([(0.0, 0.0), (0.5, 0.0), (0.3, -1.1)], [0.0, 0.0, 90.0],
                         [Obstacle(position=(1.2, 0.0), motion="linear", velocity=(-0.5, 0.0))],
                         inter_robot_avoidance=avoid)  # fmt: skip


def distance_over_steps(s, steps):
    """|p_1 - p_2| at every step of a baseline rollout of ``s`` (perfect tracking)."""
    batch, state = batching.batch_from_scenarios([s])
    lg = core.rollout(batch, state, steps)
    return np.linalg.norm(lg.pos[:, 0, 0] - lg.pos[:, 0, 1], axis=1)


def test_two_close_robots_are_pushed_apart():
    """The paper's scheme lets robots 1 and 2 close under the obstacle's push; with the pairs their distance
    grows from the first steps and stays larger."""
    d_off = distance_over_steps(pinched_scenario(False), 10)
    d_on = distance_over_steps(pinched_scenario(True), 10)
    assert d_off[0] == d_on[0] == 0.5
    assert d_off[4] < 0.3  # the baseline closes them (0.23 m at step 4)
    assert d_on[0] < d_on[1] < d_on[2]  # pushed apart
    assert d_on[2:].min() > 0.8 and np.all(d_on[1:] > d_off[1:])  # and kept apart while the obstacle passes


# --------------------------------------------------------------------------------------------------------
# the option and the kwarg: validation and plumbing
# --------------------------------------------------------------------------------------------------------
def _doc(controller):
    return {"formation": {"positions": [[0, 0], [1, 0], [0, -1]]}, "controller": controller}


def test_toml_option_validated():
    assert scenario_from_dict(_doc({"inter_robot_avoidance": True})).controller.inter_robot_avoidance is True
    with pytest.raises(ScenarioError, match=r"controller\.inter_robot_avoidance: expected true or false"):
        scenario_from_dict(_doc({"inter_robot_avoidance": 1}))


@pytest.mark.parametrize("name", ["random", "paper_exp1"])
def test_kwarg_sets_the_row(name):
    task = FormationTask(2, name, controller={"inter_robot_avoidance": True})
    assert np.all(task.batch.cfg[:, C.PAIR_ON] == 1.0)
    assert task.source.controller.inter_robot_avoidance is True
    assert task.source.controller.k_phi == load_any(name).controller.k_phi  # the other fields kept
    env = gym.make("NullSpaceFormation-v0", scenario=name, controller={"inter_robot_avoidance": True})
    assert env.unwrapped.task.batch.cfg[0, C.PAIR_ON] == 1.0


@pytest.mark.parametrize("bad,match", [
    ({"inter_robot_avodance": True}, r"controller\.inter_robot_avodance: unknown field"),
    ({"inter_robot_avoidance": "yes"}, r"controller\.inter_robot_avoidance: expected true or false"),
    ({"k_phi": -1.0}, r"controller\.k_phi: must be > 0"),
    ({"k_phi": True}, r"controller\.k_phi: expected a number"),
    (["inter_robot_avoidance"], r"expected a dict"),
])  # fmt: skip
def test_kwarg_validated(bad, match):
    with pytest.raises(ScenarioError, match=match):
        FormationTask(1, "random", controller=bad)


@pytest.mark.parametrize("r_o", [0.0, 1.0, 2.0])
def test_option_needs_a_bounded_pair_region(r_o):
    """r_o = 0 (a region without end) or r_o >= r_v (no region): an error naming both, not a silent no-op."""
    s = make_scenario([(0.0, 0.0), (1.0, 0.0), (0.0, -1.0)], [0.0] * 3, inter_robot_avoidance=True)
    s = replace(s, potential=replace(s.potential, r_v=1.0, r_o=r_o))
    with pytest.raises(ScenarioError, match=r"inter_robot_avoidance needs potential\.r_v > potential\.r_o > 0"):
        batching.batch_from_scenarios([s])
    batching.batch_from_scenarios([replace(s, controller=replace(s.controller, inter_robot_avoidance=False))])
