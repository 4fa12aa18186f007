"""The detector benchmark (bench/detectors_step.py, reports/detectors.py): binning, aggregation, a tiny run."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from omnibench.bench import detectors_step as D
from omnibench.reports.metrics import angle_bin, detector_error_stats, ray_axis_angle_deg


def test_angle_bins_are_left_closed_and_the_last_open():
    a = np.array([0.0, 29.999, 30.0, 89.9, 90.0, 99.99, 100.0, 110.0, 170.0, np.nan])
    assert list(angle_bin(a)) == ["0-30", "0-30", "30-60", "60-90", "90-100", "90-100", "100-110", "110+",
                                  "110+", ""]


def test_ray_axis_angle_is_measured_from_the_frame_z_axis():
    d = np.array([[0, 0, 1], [1, 0, 0], [0, np.sin(np.radians(100)), np.cos(np.radians(100))], [0, 0, -2]])
    assert np.allclose(ray_axis_angle_deg(d), [0, 90, 100, 180])


def test_error_stats_exact():
    s = detector_error_stats(np.array([[1.0, 0.0], [3.0, 0.0], [np.nan, np.nan]]))
    assert s["bias_px"] == pytest.approx(2.0)
    assert s["rms_px"] == pytest.approx(math.sqrt(5.0))
    assert s["p95_px"] == pytest.approx(2.9)
    assert s["max_px"] == pytest.approx(3.0)
    assert all(math.isnan(v) for v in detector_error_stats(np.zeros((0, 2))).values())


def _rec(view, point, angle, found, err=(np.nan, np.nan), visible=True, wrong=False, det="d", blur=0.0, noise=1.0):
    return {"rig": "r", "target": "chessboard", "detector": det, "ordered": False, "blur_px": blur, "noise": noise,
            "view": view, "point": point, "visible": visible, "found": found, "wrong": wrong, "err_u": err[0],
            "err_v": err[1], "angle_deg": angle}


def test_aggregate_bins_and_counts_exactly():
    recs = [_rec(0, 0, 10.0, True, (1.0, 0.0)), _rec(1, 1, 20.0, True, (3.0, 0.0)), _rec(1, 2, 25.0, False),
            _rec(0, 3, 95.0, False), _rec(0, 4, 105.0, True, (0.0, -0.5)),
            _rec(0, -1, 97.0, False, visible=False, wrong=True)]
    t = D.aggregate(recs, base_level=(0.0, 1.0), detect_ms={("r", "chessboard", "d", 0.0, 1.0): 12.5})
    assert list(t.columns) == D.SUMMARY_COLUMNS
    by = t.set_index("angle_bin")
    assert list(t["angle_bin"]) == ["0-30", "90-100", "100-110", "all"]
    r = by.loc["0-30"]
    assert (r.corners_visible, r.corners_found, r.corners_wrong, r.views, r.views_found) == (3, 2, 0, 2, 2)
    assert r["yield"] == pytest.approx(2 / 3)
    assert r.bias_px == pytest.approx(2.0) and r.rms_px == pytest.approx(math.sqrt(5)) and r.max_px == 3.0
    assert (r.angle_lo_deg, r.angle_hi_deg) == (0.0, 30.0)
    r = by.loc["90-100"]
    assert (r.corners_visible, r.corners_found, r.corners_wrong, r.views_found) == (1, 0, 1, 0)
    assert r["yield"] == 0.0 and math.isnan(r.rms_px)
    r = by.loc["100-110"]
    assert r.rms_px == pytest.approx(0.5) and r.bias_px == pytest.approx(0.5)
    r = by.loc["all"]
    assert (r.corners_visible, r.corners_found, r.corners_wrong) == (5, 3, 1)
    assert r["yield"] == pytest.approx(0.6)
    assert r.max_px == 3.0 and bool(r.base) and r.detect_ms == 12.5
    other = D.aggregate([_rec(0, 0, 10.0, True, (1.0, 0.0), blur=1.5)], base_level=(0.0, 1.0))
    assert not other["base"].any()


def test_corner_records_ordered_and_unordered():
    q = np.array([[10.0, 10.0], [20.0, 10.0], [np.nan, np.nan], [40.0, 10.0]])
    ang = np.array([5.0, 15.0, np.nan, 35.0])
    det = np.array([[10.5, 10.0], [np.nan, np.nan], [30.0, 10.0], [48.0, 10.0]])  # ok, missed, hidden, mis-decoded
    r = pd.DataFrame(D.corner_records(det, q, ang, ordered=True, trace_angle=lambda p: np.full(len(p), 50.0)))
    vis = r[r.visible]
    assert list(vis.point) == [0, 1, 3] and list(vis.found) == [True, False, False]
    assert vis.iloc[0].err_u == pytest.approx(0.5)
    wrong = r[r.wrong].sort_values("point")
    assert list(wrong.point) == [2, 3] and list(wrong.angle_deg) == [50.0, 35.0]
    # unordered: nearest matches, in any order; the spurious one is wrong, angled by its own ray
    det = np.array([[40.2, 10.0], [100.0, 100.0], [10.0, 9.0]])
    r = pd.DataFrame(D.corner_records(det, q, ang, ordered=False, trace_angle=lambda p: np.full(len(p), 70.0)))
    assert list(r[r.visible].found) == [True, False, True]
    assert r[r.visible & r.found].err_v.tolist() == pytest.approx([-1.0, 0.0])
    assert r.wrong.sum() == 1 and r[r.wrong].angle_deg.iloc[0] == 70.0
    none = pd.DataFrame(D.corner_records(None, q, ang, ordered=False))
    assert len(none) == 3 and not none.found.any()


def test_realism_levels_and_noise_scale():
    cfg = {"blur_px": [0.0, 0.7, 1.5], "noise": [0.0, 1.0, 2.0], "base_blur_px": 0.7, "base_noise": 1.0}
    assert D.realism_levels(cfg) == [(0.7, 1.0), (0.0, 1.0), (1.5, 1.0), (0.7, 0.0), (0.7, 2.0)]
    base = {"shot_noise": True, "full_well_e": 20000.0, "read_noise_e": 5.0, "gamma": 2.2}
    two = D.realism_at(base, 1.5, 2.0)
    assert two["defocus_sigma_px"] == 1.5 and two["full_well_e"] == 5000.0 and two["read_noise_e"] == 2.5
    assert two["read_noise_e"] / two["full_well_e"] == pytest.approx(2 * 5.0 / 20000.0)  # read noise x2
    off = D.realism_at(base, 0.0, 0.0)
    assert not off["shot_noise"] and off["read_noise_e"] == 0.0 and off["gamma"] == 2.2


TINY_SUITE = """
[suite]
name = "tiny-detectors"
seed = 5
methods = ["opencv-fisheye"]
[[suite.observations]]
mode = "points"
[suite.detectors]
enabled = true
views = 2
spp = 2
blur_px = [0.0]
noise = [0.0]
base_blur_px = 0.0
base_noise = 0.0
targets = ["chessboard"]
real = false
[[rigs]]
name = "tiny-fisheye"
[rigs.rig]
kind = "fisheye"
projection = "equidistant"
width = 480
height = 360
f = 150.0
cx = 239.5
cy = 179.5
fov_deg = 150.0
"""


def test_tiny_run_writes_the_table_and_the_report(tmp_path):
    from omnibench.bench.suite import load_suite
    from omnibench.detect.variants import detectors_for
    from omnibench.reports.detectors import write_detectors_report

    path = tmp_path / "tiny.toml"
    path.write_text(TINY_SUITE)
    suite = load_suite(path)
    lines = []
    table = D.run_detectors(suite, tmp_path / "out", lines.append)
    csv = pd.read_csv(tmp_path / "out" / "detectors.csv")
    assert list(csv.columns) == D.SUMMARY_COLUMNS
    assert (tmp_path / "out" / "detectors.parquet").is_file()
    names = {v.name for v in detectors_for("chessboard")}
    assert names and set(csv["detector"]) == names
    everything = csv[csv["angle_bin"] == "all"]
    assert len(everything) == len(names) and everything["base"].all()
    # every variant saw the same images: the same visible corners
    assert everything["corners_visible"].nunique() == 1 and everything["corners_visible"].iloc[0] == 2 * 54
    assert ((csv["corners_found"] <= csv["corners_visible"]) & (csv["yield"].between(0, 1))).all()
    saddle = everything.set_index("detector").loc["omnibench-saddle"] if "omnibench-saddle" in names else None
    if saddle is not None:
        assert saddle["yield"] == 1.0 and saddle["rms_px"] < 0.3
    assert len(table) == len(csv)
    report = write_detectors_report(tmp_path / "out")
    text = report.read_text()
    assert "Winner per angle bin" in text and "| rig | target | detector |" in text
    assert (tmp_path / "out" / "detectors" / "detectors_yield_vs_angle.png").is_file()


def test_report_section_from_a_small_table(tmp_path):
    from omnibench.reports.detectors import detectors_section, winners

    recs = [_rec(v, p, a, f, e, det=d) for d, found in (("a", (True, True, True, False)),
                                                        ("b", (True, True, False, False)))
            for v in (0, 1) for p, (a, f, e) in enumerate(zip((10.0, 40.0, 95.0, 120.0), found,
                                                             ((0.1, 0.0), (0.2, 0.0), (0.3, 0.0), (0, 0))))]
    recs += [_rec(0, 0, 10.0, True, (0.05, 0.0), det="c", noise=0.0)]  # another level: not in the table
    t = D.aggregate(recs, base_level=(0.0, 1.0))
    t.to_csv(tmp_path / "detectors.csv", index=False)
    md, html, figs = detectors_section(tmp_path, tmp_path / "figures", lambda s: s)
    text = "\n".join(md)
    assert "| r | chessboard | a | 90-100 | 2/2 | 100 |" in text
    assert "| r | chessboard | b | 90-100 | 0/2 | 0 |" in text
    assert "| c |" not in text
    w = {(rig, b): d for rig, b, d, *_ in winners(t)}
    assert w[("r", "90-100")] == "a" and w[("r", "0-30")] == "a"  # 0-30: a tie (same yield and RMS), the first kept
    assert "<table>" in html and len(figs) == 3  # yield, RMS vs angle; vs noise (blur has one value)
    assert all(p.is_file() for p, _ in figs)


def test_the_command_is_registered():
    from omnibench.bench.cli import _cmd_detectors, build_parser

    args = build_parser().parse_args(["detectors", "s.toml", "--out", "o", "--jobs", "2"])
    assert args.func is _cmd_detectors and args.jobs == 2


def test_the_suite_report_carries_the_section(tmp_path):
    from test_statistics_report import _results

    from omnibench.reports.report import write_report

    _results(new_columns=False, seeds=False).to_parquet(tmp_path / "results.parquet")
    md = write_report(tmp_path).read_text()
    assert "Detectors by incidence angle" not in md
    recs = [_rec(0, p, a, True, (0.1, 0.0)) for p, a in enumerate((10.0, 95.0))]
    D.aggregate(recs, base_level=(0.0, 1.0)).to_csv(tmp_path / "detectors.csv", index=False)
    md = write_report(tmp_path).read_text()
    section = md.split("## Detectors by incidence angle")[1].split("\n## ")[0]
    assert "Winner per angle bin" in section and "90-100 deg: d (chessboard, 100 %, 0.1 px)" in section
    assert "(figures/detectors_yield_vs_angle.png)" in section
    assert (tmp_path / "figures" / "detectors_yield_vs_angle.png").is_file()
    assert "Detectors by incidence angle" in (tmp_path / "report.html").read_text()
