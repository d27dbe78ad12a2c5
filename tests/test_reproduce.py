"""The reproduction of the paper's experiments (docs/reproduction.md states these results; keep them in step).

One in-process ``reproduce("all")`` into a temporary directory (a few seconds once numba's cache is warm)
feeds most tests; the CLI is exercised in-process for ``fig12`` and by subprocess for bad arguments.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nullspace_formation.tools import metrics
from nullspace_formation.tools import reproduce as R
from nullspace_formation.tools.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ALL_FIGURES = [name for names in R.FIGURES.values() for name in names]


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduction")
    res = R.reproduce("all", out)
    return res, out


@pytest.fixture(scope="module")
def summary(result):
    return result[0].summary


# ---------------------------------------------------------------------------------------------------------
# the paper's claims as docs/reproduction.md reports them
# ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("key", ["exp1", "exp2"])
def test_experiments_collision_free(summary, key):
    d = summary[key]
    assert d["collisions"] == 0
    assert d["collision_events"] == []
    assert d["min_clearance_m"] > 0.05


def test_exp1_closest_pair_is_inside_the_formation(summary):
    # the tightest pair of Experiment 1 is R1-R3 (0.479 m, 0.079 m clearance at 14 s), not an obstacle
    ca = summary["exp1"]["closest_approach"]
    assert ca["pair"] == "R1-R3"
    assert ca["clearance_m"] == pytest.approx(0.079, abs=0.01)
    assert ca["t_s"] == pytest.approx(14.0, abs=0.5)


def test_exp1_phi_windows(summary):
    # paper: errors at 9-17 s (static obstacles) and 34-37 s (moving one); here 5.6-8.3 (R2 grazes O2),
    # 9.1-14.9 (O1 and O2) and 34.0-39.5 (O3)
    wins = summary["exp1"]["phi_windows_s"]
    expected = [[5.6, 8.3], [9.1, 14.9], [34.0, 39.5]]
    assert len(wins) == len(expected)
    for got, exp in zip(wins, expected, strict=True):
        assert got == pytest.approx(exp, abs=0.3)
    sources = {(i["robot"], i["source"]) for i in summary["exp1"]["interactions"]}
    assert sources == {("R2", "O2"), ("R3", "O2"), ("R1", "O1"), ("R2", "O3"), ("R1", "O3"), ("R3", "O3")}


def test_errors_vanish_away_from_obstacles(summary):
    for key in ("exp1", "exp2"):
        d = summary[key]
        assert max(abs(x) for x in d["final_shape_error"][:2]) < 0.01  # m
        assert abs(d["final_shape_error"][2]) < math.radians(0.5)
        assert max(abs(x) for x in d["final_posture_error"][:2]) < 0.01
        assert abs(d["final_posture_error"][2]) < math.radians(2.0)
        # where phi = 0 (after the transient) the shape errors and the centroid errors do not grow
        g = d["error_growth_outside_phi"]
        assert max(g["shape"][:2]) < 0.005 and g["shape"][2] < math.radians(0.5)
        assert max(g["posture"][:2]) < 0.005


def test_theta_grows_outside_phi_in_exp1(summary):
    # the disagreement docs/reproduction.md reports: after obstacle 3, |theta~| grows by ~4.4 deg while
    # phi = 0 (shape recovery leaks into theta: J_theta J_f^+ != 0)
    g = summary["exp1"]["error_growth_outside_phi"]
    assert math.degrees(g["posture"][2]) == pytest.approx(4.4, abs=1.0)
    assert 40.0 <= g["posture_t_s"][2] <= 45.0


def test_exp2_peaks_lower_than_exp1(summary):
    e1, e2 = summary["exp1"], summary["exp2"]
    for k in ("peak_shape_error", "peak_shape_error_obstacle_induced", "peak_posture_error_obstacle_induced"):
        assert all(b < a for a, b in zip(e1[k], e2[k], strict=True)), k
    assert e2["peak_posture_error"][2] < e1["peak_posture_error"][2]
    # the formation meets only R6 (by R3, 17.6-18.6 s); R5 steps aside from R1 before R1 feels it
    assert e2["phi_windows_s"] == [pytest.approx([17.6, 18.6], abs=0.3)]
    formation = [i for i in e2["interactions"] if int(i["robot"][1:]) <= 3]
    assert {(i["robot"], i["source"]) for i in formation} == {("R3", "R6")}
    assert ("R5", "R1") in {(i["robot"], i["source"]) for i in e2["interactions"]}


def test_fig12_result(summary):
    # 1x: no collision with or without dphi/dt; 3x: with dphi/dt none, without it two events, and they are
    # R2 and R3 touching obstacle 3, not robot 1 (the paper says robot 1 touches it)
    for key in ("fig12_1x_dphidt", "fig12_1x_no_dphidt", "fig12_3x_dphidt"):
        assert summary[key]["collisions"] == 0, key
        assert summary[key]["min_clearance_m"] > 0.0, key
    assert summary["fig12_3x_dphidt"]["min_clearance_m"] == pytest.approx(0.070, abs=0.02)
    d = summary["fig12_3x_no_dphidt"]
    assert d["collisions"] == 2
    assert [e["pair"] for e in d["collision_events"]] == ["R2-O3", "R3-O3"]
    assert d["collision_events"][0]["t_start_s"] == pytest.approx(34.4, abs=0.3)
    assert d["collision_events"][0]["min_distance_m"] == pytest.approx(0.159, abs=0.03)
    assert d["collision_events"][1]["t_start_s"] == pytest.approx(38.8, abs=0.3)
    assert d["collision_events"][1]["min_distance_m"] == pytest.approx(0.219, abs=0.03)
    for key in R.FIG12_KEYS:
        r1 = summary[key]["min_distance_by_pair"]["R1-O3"]["min_distance_m"]
        assert r1 > 0.7, key  # robot 1 never comes near the 0.35 m collision distance
    assert summary["fig12_3x_no_dphidt"]["min_distance_by_pair"]["R1-O3"]["min_distance_m"] == pytest.approx(
        0.85, abs=0.03
    )
    # 1x with dphi/dt is Experiment 1 itself
    assert summary["fig12_1x_dphidt"]["phi_windows_s"] == summary["exp1"]["phi_windows_s"]
    assert summary["fig12_1x_dphidt"]["peak_shape_error"] == summary["exp1"]["peak_shape_error"]


# ---------------------------------------------------------------------------------------------------------
# summary.json and the figures
# ---------------------------------------------------------------------------------------------------------
def _floats(v, n):
    return isinstance(v, list) and len(v) == n and all(isinstance(x, float) and math.isfinite(x) for x in v)


def test_summary_json_keys_and_types(result):
    res, out = result
    data = json.loads((out / "summary.json").read_text())
    assert data == res.summary
    assert set(data) == set(R.RUNS) | {"_meta"}
    for key in R.RUNS:
        d = data[key]
        assert isinstance(d["collisions"], int) and d["collisions"] >= 0
        assert isinstance(d["min_clearance_m"], float)
        assert isinstance(d["phi_windows_s"], list)
        for w in d["phi_windows_s"]:
            assert _floats(w, 2) and w[0] <= w[1]
        for k in ("peak_shape_error", "final_shape_error", "rms_shape_error", "peak_shape_error_whole_run",
                  "peak_shape_error_obstacle_induced"):  # fmt: skip
            assert _floats(d[k], 3), k
        for k in ("peak_posture_error", "final_posture_error", "rms_posture_error", "peak_posture_error_whole_run",
                  "peak_posture_error_obstacle_induced"):  # fmt: skip
            assert _floats(d[k], 3), k
        assert all(x >= 0 for x in d["peak_shape_error"] + d["rms_shape_error"])
        assert len(d["collision_events"]) == d["collisions"]
    meta = data["_meta"]
    assert meta["shape_variables"] == ["rho_2 (m)", "rho_3 (m)", "beta_3 (rad)"]
    assert meta["posture_variables"] == ["x_c (m)", "y_c (m)", "theta (rad)"]
    assert meta["transient_s"] == R.TRANSIENT_S


def test_peaks_whole_run_include_the_initial_error(summary):
    # the robots start off-shape: |q~_f(0)| = (0.70, 1.35, 18.7 deg); the whole-run peak sees it
    d = summary["exp2"]["peak_shape_error_whole_run"]
    assert d[0] == pytest.approx(0.70, abs=0.01) and d[1] == pytest.approx(1.35, abs=0.01)


def test_figures_are_valid_pngs(result):
    import matplotlib.image as mpimg

    res, out = result
    assert sorted(p.name for p in res.figures) == sorted(ALL_FIGURES)
    for name in ALL_FIGURES:
        p = out / name
        assert p.exists(), name
        raw = p.read_bytes()
        assert raw[:8] == PNG_MAGIC, name
        assert len(raw) > 20_000, name
        img = mpimg.imread(p)
        assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 500, name
        assert float(np.std(img[..., :3])) > 0.01, name  # not a blank canvas


# ---------------------------------------------------------------------------------------------------------
# consistency of the metrics with the core
# ---------------------------------------------------------------------------------------------------------
def test_metrics_agree_with_core(result):
    runs = result[0].runs
    for key in R.RUNS:
        run = runs[key]
        pairs = metrics.batch_pairs(run.log, run.batch)
        # the same pair distance and thresholds as the core: the same number, bit for bit
        assert metrics.min_clearance(pairs)[0] == float(run.log.clearance.min())
        inside_any = pairs.inside[:, 0].any(axis=1)
        assert np.array_equal(inside_any, run.log.collision[:, 0])


def test_pair_potentials_sum_to_core_phi(result):
    runs = result[0].runs
    for key in ("exp1", "exp2", "fig12_3x_no_dphidt"):
        run = runs[key]
        parts = R.pair_potentials(run)
        for i in range(run.log.phi.shape[2]):
            total = sum((v for (r, _), v in parts.items() if r == f"R{i + 1}"), np.zeros(run.log.phi.shape[0]))
            np.testing.assert_allclose(total, run.log.phi[:, 0, i], rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------------------------
def test_cli_reproduce_fig12(tmp_path, capsys):
    out = tmp_path / "fig12"
    assert main(["reproduce", "fig12", "--out", str(out)]) == 0
    data = json.loads((out / "summary.json").read_text())
    assert set(data) == set(R.FIG12_KEYS) | {"_meta"}
    assert data["fig12_3x_no_dphidt"]["collisions"] == 2
    for name in R.FIGURES["fig12"]:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    printed = capsys.readouterr().out
    assert "fig12_3x_no_dphidt" in printed and "R2-O3" in printed


def test_cli_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "exp3", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err
    assert main([]) == 2
    afile = tmp_path / "file"
    afile.write_text("x")
    assert main(["reproduce", "exp1", "--out", str(afile)]) == 2
    assert "not a directory" in capsys.readouterr().err


def test_console_script_bad_target_exits_nonzero():
    nsf = Path(sys.executable).parent / "nsf"
    cmd = [str(nsf)] if nsf.exists() else [sys.executable, "-m", "nullspace_formation.tools.cli"]
    proc = subprocess.run([*cmd, "reproduce", "nope"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "invalid choice: 'nope'" in proc.stderr
