"""Metrics on hand-made logs: collision events (rising edges), clearance, windows, error statistics."""

from __future__ import annotations

import numpy as np
import pytest

from nullspace_formation.sim.core import Log
from nullspace_formation.tools import metrics


def _log(pos, obs_pos, obs_on=None, dt=0.1):
    """A Log of T+1 samples from positions (T+1, B, R, 2) and obstacles (T+1, B, O, 2)."""
    t1, b, r, _ = pos.shape
    o = obs_pos.shape[2]
    z = np.zeros
    return Log(
        t=np.repeat((np.arange(t1) * dt)[:, None], b, axis=1), pos=pos, psi=z((t1, b, r)), qf_err=z((t1, b, 3)),
        qp_err=z((t1, b, 3)), phi=z((t1, b, r)), dphidt=z((t1, b, r)), ref=z((t1, b, 6)), obs_pos=obs_pos,
        obs_on=np.ones((b, o), bool) if obs_on is None else obs_on, clearance=z((t1, b)),
        collision=z((t1, b), bool), inputs=z((t1 - 1, b, r, 2)),
    )  # fmt: skip


def _robot_path(xs):
    """Three robots; robot 1 moves along x through ``xs``, the others stay far away (y = 5, 10)."""
    t1 = len(xs)
    pos = np.zeros((t1, 1, 3, 2))
    pos[:, 0, 0, 0] = xs
    pos[:, 0, 1] = (0.0, 5.0)
    pos[:, 0, 2] = (0.0, 10.0)
    return pos


def test_rising_edges_count_entries_not_samples():
    # robot 1 at distance 1.0, 0.2, 0.2, 1.0, 0.3, 1.0 from an obstacle at the origin: two events
    xs = np.array([1.0, 0.2, 0.2, 1.0, 0.3, 1.0])
    lg = _log(_robot_path(xs), np.zeros((6, 1, 1, 2)))
    pairs = metrics.pair_distances(lg, 0.35, 0.4)
    assert pairs.labels == ["R1-O1", "R2-O1", "R3-O1", "R1-R2", "R1-R3", "R2-R3"]
    assert metrics.collision_counts(pairs).tolist() == [2]
    ev = metrics.collision_events(pairs, lg.t, 0)
    assert [(e.pair, e.t_start, e.t_end) for e in ev] == [("R1-O1", 0.1, 0.2), ("R1-O1", 0.4, 0.4)]
    assert ev[0].min_distance == pytest.approx(0.2)
    assert metrics.min_clearance(pairs)[0] == pytest.approx(0.2 - 0.35)
    ca = metrics.closest_approach(pairs, lg.t, 0)
    assert ca["pair"] == "R1-O1" and ca["t_s"] == 0.1


def test_in_collision_at_start_is_one_event_and_threshold_is_strict():
    xs = np.array([0.1, 0.1, 0.35, 0.5])  # inside at t = 0; exactly at the threshold is not inside
    lg = _log(_robot_path(xs), np.zeros((4, 1, 1, 2)))
    pairs = metrics.pair_distances(lg, 0.35, 0.4)
    assert metrics.collision_counts(pairs).tolist() == [1]
    assert metrics.collision_events(pairs, lg.t, 0)[0].t_start == 0.0


def test_padding_obstacles_and_robot_pairs():
    xs = np.array([2.0, 2.0])
    pos = _robot_path(xs)
    pos[:, 0, 1] = (2.3, 0.0)  # R1-R2 0.3 m apart: a robot-robot collision (0.4 m)
    obs = np.zeros((2, 1, 2, 2))
    obs[:, 0, 1] = (2.0, 0.0)  # a padding slot on top of robot 1: ignored
    lg = _log(pos, obs, obs_on=np.array([[True, False]]))
    pairs = metrics.pair_distances(lg, 0.35, 0.4)
    assert not pairs.valid[0, pairs.index("R1-O2")]
    ev = metrics.collision_events(pairs, lg.t, 0)
    assert [e.pair for e in ev] == ["R1-R2"]
    assert metrics.min_clearance(pairs)[0] == pytest.approx(0.3 - 0.4)


def test_windows_and_runs():
    t = np.arange(8) * 0.1
    flag = np.array([0, 1, 1, 0, 0, 1, 0, 1], bool)
    assert metrics.runs(flag) == [(1, 2), (5, 5), (7, 7)]
    assert metrics.windows(flag, t) == [[0.1, 0.2], [0.5, 0.5], [0.7, 0.7]]
    assert metrics.windows(np.zeros(3, bool), t[:3]) == []


def test_error_statistics():
    t = np.repeat((np.arange(5) * 1.0)[:, None], 2, axis=1)
    err = np.zeros((5, 2, 2))
    err[:, 0, 0] = [3.0, -1.0, 2.0, -0.5, 0.1]
    err[:, 1, 1] = [0.0, 1.0, 1.0, 1.0, -1.0]
    assert metrics.peak_abs(err, t)[0].tolist() == [3.0, 0.0]
    assert metrics.peak_abs(err, t, t_from=1.0)[0, 0] == 2.0
    assert metrics.argpeak_abs(err, t, t_from=1.0)[0, 0] == 2.0
    assert metrics.final(err)[0, 0] == pytest.approx(0.1)
    assert metrics.rms(err)[1, 1] == pytest.approx(np.sqrt(4 / 5))
    assert metrics.rms(err, t, t_from=1.0)[1, 1] == pytest.approx(1.0)


def test_growth_outside_active():
    t = np.repeat((np.arange(8) * 1.0)[:, None], 1, axis=1)
    err = np.array([0.5, 0.4, 2.0, 1.0, 0.6, 0.9, 1.3, 1.0])[:, None, None]
    active = np.array([0, 0, 1, 0, 0, 0, 0, 0], bool)[:, None]
    g, when = metrics.max_growth_outside(err, active, t, grace_steps=1)
    # after the active sample (and its grace sample 3): 0.6 -> 1.3 is a growth of 0.7, reached at t = 6
    assert g[0, 0] == pytest.approx(0.7)
    assert when[0, 0] == 6.0
    g0, _ = metrics.max_growth_outside(np.array([3.0, 2.0, 1.0])[:, None, None], np.zeros((3, 1), bool), t[:3])
    assert g0[0, 0] == 0.0


def test_wrap_and_take_log():
    assert metrics.wrap(np.array([np.pi, -np.pi, 3 * np.pi / 2]))[:2].tolist() == [np.pi, np.pi]
    assert metrics.wrap(np.array([3 * np.pi / 2]))[0] == pytest.approx(-np.pi / 2)
    pos = np.zeros((3, 2, 3, 2))
    pos[:, 1] = 7.0
    lg = _log(pos, np.zeros((3, 2, 1, 2)))
    sub = metrics.take_log(lg, slice(1, 2))
    assert sub.pos.shape == (3, 1, 3, 2) and sub.obs_on.shape == (1, 1) and (sub.pos == 7.0).all()
