"""The Monte-Carlo aggregation, the truth bias and the report's statistics sections, on synthetic tables."""

import json

import numpy as np
import pandas as pd
import pytest

from omnibench.bench.montecarlo_step import aggregate_pair, empirical_worst_sigma, rig_truth
from omnibench.methods.base import Calibration
from omnibench.reports.metrics import truth_projection_bias

from rigcases import make_rig

EQ = {"fx": 260.0, "fy": 260.0, "cx": 511.5, "cy": 383.5, "xi": 0.9428090415820632}  # the central hyper rig's ucm


def _grid():
    u, v = np.meshgrid(np.arange(100.0, 900.0, 100.0), np.arange(100.0, 700.0, 100.0))
    return np.column_stack([u.ravel(), v.ravel()])


def _camera_frame_mapper(cal_ref, cal, q, range_m):
    """A gauge-free stand-in for gauge_mapped_pixels: through cal_ref's bearings into cal."""
    v, _ = cal_ref.unproject(q)
    return cal.project(v)[0]


def _row(k, params, q, px, status="ok", sigma=0.5):
    return {"rig": "r", "method": "m", "model": "ucm", "status": status, "cv_subset": k, "sigma_px": sigma,
            "params": json.dumps(params), "uncertainty_range_m": 1.0,
            "uncertainty_map": json.dumps({"u": q[:, 0].tolist(), "v": q[:, 1].tolist(),
                                           "px": [float(x) for x in px]})}


def _trials(n, s, predicted, seed=0):
    """Trials whose principal point is off by N(0, s) px on each axis: every pixel moves by that shift,
    an isotropic spread of exactly ``s``; each row predicts ``predicted`` px."""
    rng = np.random.default_rng(seed)
    q = _grid()
    ref = _row(-1, EQ, q, np.zeros(len(q)), sigma=0.0)
    rows = []
    for k in range(n):
        dc = rng.normal(0.0, s, 2)
        rows.append(_row(k, {**EQ, "cx": EQ["cx"] + dc[0], "cy": EQ["cy"] + dc[1]}, q, np.full(len(q), predicted)))
    return ref, rows


@pytest.mark.parametrize("predicted, expected", [(0.3, 1.0), (0.15, 2.0)])
def test_ratio_is_empirical_over_predicted_spread(predicted, expected):
    ref, rows = _trials(400, 0.3, predicted)
    row, maps = aggregate_pair(ref, rows, _camera_frame_mapper)
    assert row["seeds_ok"] == row["seeds"] == 400
    assert row["uncertainty_ratio"] == pytest.approx(expected, rel=0.1)
    assert row["uncertainty_ratio_p05"] <= row["uncertainty_ratio"] <= row["uncertainty_ratio_p95"]
    assert row["sigma_empirical_px"] == pytest.approx(0.3, rel=0.1)
    assert row["sigma_predicted_px"] == pytest.approx(predicted)
    assert np.isnan(row["bias_px"]) and row["represents"] is None  # no truth given
    assert len(maps["ratio"]) == len(maps["u"]) == len(_grid())


def test_ratio_through_the_real_gauge_mapping_and_the_rows_poses():
    """The same spread through methods.uncertainty's mean-frames gauge, poses read from ``train_poses``: with
    every trial's poses equal to the reference's, the mapped pixel moves with the principal point only."""
    gauge = pytest.importorskip("omnibench.methods.uncertainty").gauge_mapped_pixels
    poses = {}
    for i, (x, y) in enumerate([(-0.2, 0.0), (0.2, 0.1), (0.0, -0.2)]):
        T = np.eye(4)
        T[:3, 3] = [x, y, 1.0]
        poses[str(10 + i)] = T.tolist()
    ref, rows = _trials(300, 0.3, 0.15, seed=2)
    for r in [ref] + rows:
        r["train_poses"] = json.dumps(poses)
    row, maps = aggregate_pair(ref, rows, gauge)
    assert row["uncertainty_ratio"] == pytest.approx(2.0, rel=0.1)
    assert row["sigma_empirical_px"] == pytest.approx(0.3, rel=0.1)


def test_failed_trials_are_left_out_and_too_few_say_so():
    ref, rows = _trials(30, 0.3, 0.3)
    for r in rows[:5]:
        r["status"], r["params"] = "failed", None
    row, _ = aggregate_pair(ref, rows, _camera_frame_mapper)
    assert (row["seeds_ok"], row["seeds"]) == (25, 30) and "5 trials failed" in row["note"]
    row, maps = aggregate_pair(ref, rows[3:7], _camera_frame_mapper)
    assert maps is None and np.isnan(row["uncertainty_ratio"]) and "fewer than 3" in row["note"]
    row, maps = aggregate_pair(None, rows, _camera_frame_mapper)
    assert maps is None and "reference" in row["note"]


def test_empirical_sigma_is_the_worst_direction():
    rng = np.random.default_rng(1)
    x = rng.normal(0, [2.0, 0.5], size=(4000, 2))  # sigma 2 along u, 0.5 along v
    mapped = np.stack([x, x @ np.array([[0.0, 1.0], [1.0, 0.0]])], axis=1)  # pixel 1: the axes swapped
    mapped[:3997, 1] = np.nan  # pixel 1 mapped by only 3 trials
    s = empirical_worst_sigma(mapped)
    assert s[0] == pytest.approx(2.0, rel=0.05) and np.isfinite(s[1])
    mapped[:3998, 1] = np.nan
    assert np.isnan(empirical_worst_sigma(mapped)[1])


def test_bias_is_zero_for_the_exact_model_and_not_otherwise():
    rig = make_rig("hypercatadioptric", "central")
    q = rig.valid_region(step=32)
    o, d = rig_truth(rig)(q, 1.0)
    exact = truth_projection_bias(Calibration("x", "ucm", rig.equivalent()["ucm"]), q, o, d, 1.0)
    assert exact["bias_max_px"] < 1e-9 and np.isfinite(exact["bias_map_px"]).all()
    off = truth_projection_bias(Calibration("x", "ucm", {**EQ, "fx": EQ["fx"] * 1.01}), q, o, d, 1.0)
    assert off["bias_px"] > 0.5
    # a misaligned mirror is not central: the best ucm cannot be exact, and the truth says so
    rig2 = make_rig("hypercatadioptric", "misaligned")
    q2 = rig2.valid_region(step=32)
    assert truth_projection_bias(Calibration("x", "ucm", EQ), q2, *rig2.trace(q2)[:2], 1.0)["bias_px"] > 1.0
    # ... while the non-central mirror model with the rig's own geometry is exact at every range (rays at depth)
    s = rig2.spec
    cam, mis = s["camera"], s["misalignment"]
    params = dict(zip(("fx", "fy", "cx", "cy", "kappa", "a", "b", "rim_radius", "rx", "ry", "rz", "tx", "ty", "tz"),
                      [cam["fx"], cam["fy"], cam["cx"], cam["cy"], 0.0, s["a"], s["b"], s["rim_radius"],
                       *mis["rotation"], *mis["translation"]]))
    exact2 = Calibration("x", "hyperbolic-noncentral", params)
    for range_m in (0.3, 1.0):
        b = truth_projection_bias(exact2, q2, *rig_truth(rig2)(q2, range_m), range_m)
        assert b["bias_max_px"] < 1e-9 and np.isfinite(b["bias_map_px"]).all()


def test_aggregation_with_truth_says_whether_the_model_represents_the_rig():
    rig = make_rig("hypercatadioptric", "central")
    ref, rows = _trials(50, 0.3, 0.3)
    row, maps = aggregate_pair(ref, rows, _camera_frame_mapper, rig_truth(rig))
    assert row["bias_px"] < 1e-9 and row["represents"] is True
    ref_off = {**ref, "params": json.dumps({**EQ, "fx": EQ["fx"] * 1.01})}
    row, maps = aggregate_pair(ref_off, rows, _camera_frame_mapper, rig_truth(rig))
    assert row["bias_px"] > 0.5 and row["represents"] is False
    assert np.nanmax(np.array(maps["bias_px"], dtype=float)) > 0.5


# -- the report's sections, from synthetic results tables ----------------------------------------------------
def _results(new_columns: bool, seeds: bool) -> pd.DataFrame:
    """A small results table: main-split rows of two methods on two rigs; with ``new_columns`` the statistical
    columns and maps, with ``seeds`` a seeds stage on a field-of-view sweep (one method failing some seeds)."""
    q = _grid()
    base = {"suite": "syn", "rig_kind": "fisheye", "central": True, "model": "ucm", "obs_mode": "points",
            "sigma_px": 0.5, "reason": "", "repetition": 0, "views_used": 8, "time_s": 0.1, "cv_train_views": 8,
            "cv_subset": 0, "sweep": "", "sweep_field": "", "sweep_value": "", "image_w": 1024, "image_h": 768,
            "failure_stage": "", "views": 12, "target_kind": "chessboard"}
    rows = []
    for rig, fov in (("rig-a", 180.0), ("rig-b", 200.0)):
        for i, method in enumerate(("ba-ucm", "ba-eucm")):
            r = {**base, "rig": rig, "method": method, "split": "main", "status": "ok", "rig_fov_deg": fov,
                 "rmse_train_px": 0.70 + 0.01 * i, "rmse_heldout_px": 0.72, "ray_angle_error_deg": 0.01}
            if new_columns:
                r.update(train_rmse_expected_px=0.69, train_rmse_ratio=(0.70 + 0.01 * i) / 0.69,
                         heldout_rmse_expected_px=0.71, heldout_rmse_ratio=0.72 / 0.71, param_error_sigmas=1.1,
                         uncertainty_mean_px=0.05 * (i + 1), projection_diff_px=0.08, uncertainty_note="",
                         uncertainty_map=json.dumps({"u": q[:, 0].tolist(), "v": q[:, 1].tolist(),
                                                     "px": [0.05 * (i + 1)] * len(q)}),
                         projection_diff_map=json.dumps({"u": q[:, 0].tolist(), "v": q[:, 1].tolist(),
                                                         "px": list(np.linspace(0.02, 0.2, len(q)))}))
            rows.append(r)
    if seeds:
        for fov in (200, 220, 240):
            rig = f"fov:fov_deg={fov}"
            for method, n_fail in (("ba-ucm", 0), ("ba-eucm", 2 if fov == 240 else 0)):
                for k in range(10):
                    fail = k < n_fail
                    rows.append({**base, "rig": rig, "method": method, "split": "seeds", "cv_subset": k,
                                 "dataset_seed": 100 + k, "rig_fov_deg": fov - 1.0, "sweep": "fov",
                                 "sweep_field": "fov_deg", "sweep_value": json.dumps(fov),
                                 "status": "failed" if fail else "ok", "reason": "no start" if fail else "",
                                 "failure_stage": "initialisation" if fail else "",
                                 "ray_angle_error_deg": np.nan if fail else 0.01 * (k + 1),
                                 "rmse_heldout_px": np.nan if fail else 0.7})
    return pd.DataFrame(rows)


def _write(tmp_path, df, montecarlo=None):
    from omnibench.reports.report import write_report

    df.to_parquet(tmp_path / "results.parquet")
    if montecarlo is not None:
        from omnibench.bench.montecarlo_step import SUMMARY_COLUMNS

        (tmp_path / "montecarlo").mkdir()
        pd.DataFrame([montecarlo[0]], columns=SUMMARY_COLUMNS).to_csv(tmp_path / "montecarlo.csv", index=False)
        (tmp_path / "montecarlo" / "ratio_map-r-m.json").write_text(json.dumps(montecarlo[1]))
    return write_report(tmp_path).read_text()


def test_report_without_the_new_data_has_none_of_the_sections(tmp_path):
    md = _write(tmp_path, _results(new_columns=False, seeds=False))
    for head in ("Is this RMS good?", "Does the method know how wrong it is?", "Success over seeds"):
        assert head not in md
    assert "## Methods" in md and "## rig-a" in md


def test_report_sections_from_the_new_columns_rows_and_files(tmp_path):
    ref, rows = _trials(40, 0.3, 0.3)
    row, maps = aggregate_pair(ref, rows, _camera_frame_mapper, rig_truth(make_rig("hypercatadioptric", "central")))
    md = _write(tmp_path, _results(new_columns=True, seeds=True), (row, maps))
    stats = md.split("## Is this RMS good?")[1].split("\n## ")[0]
    assert "train ratio" in stats and "param error / sigma" in stats and "1 is right" in stats
    assert stats.count("| rig-") == 4
    assert "uncertainty_vs_projdiff.png" in stats and (tmp_path / "figures" / "uncertainty_vs_projdiff.png").is_file()
    mc = md.split("## Does the method know how wrong it is?")[1].split("\n## ")[0]
    assert "1 of 1 measured pairs have a median ratio within 0.8-1.25" in mc
    assert f"{row['uncertainty_ratio']:.4g}" in mc and "40/40" in mc
    assert (tmp_path / "figures" / "montecarlo_ratio_maps.png").is_file()
    succ = md.split("## Success over seeds")[1].split("\n## ")[0]
    assert "5 of 6 rig x method pairs succeed in at least 99 %" in succ
    assert "ba-eucm on fov:fov_deg=240 (80 %)" in succ and "initialisation 2" in succ
    assert "| fov:fov_deg=240 | ba-eucm | 10 | 8 | 80.0 % |" in succ
    assert (tmp_path / "figures" / "success_fov.png").is_file()
    html = (tmp_path / "report.html").read_text()
    assert "Success over seeds" in html and "Does the method know how wrong it is?" in html


def test_success_table_medians_are_of_the_successes_only():
    from omnibench.reports.success import success_table

    t = success_table(_results(new_columns=False, seeds=True))
    r = t[(t["rig"] == "fov:fov_deg=240") & (t["method"] == "ba-eucm")].iloc[0]
    assert r["success_rate"] == pytest.approx(0.8) and r["below 99 %"] == "yes"
    assert r["median ray_angle_error_deg"] == pytest.approx(np.median(0.01 * np.arange(3, 11)))
