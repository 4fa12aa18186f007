"""Reports from results alone: every view, tables in three formats, a page that loads."""

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from omnibench.bench.runner import run_suite
from omnibench.bench.suite import load_suite
from omnibench.reports.report import write_report

SUITE = """\
[suite]
name = "views"
seed = 2
views = 6
heldout_fraction = 0.34
methods = ["opencv-omnidir-ucm", "opencv-omnidir"]

[suite.crossval]
enabled = true
subsets = 3
min_views = 4

[[suite.observations]]
mode = "points"
sigma_px = 0.3

[[rigs]]
name = "hyper"
[rigs.rig]
kind = "hypercatadioptric"

[[sweeps]]
name = "offset"
field = "misalignment.translation"
values = [[0.0, 0.0, 0.0], [0.003, 0.0, 0.0]]
[sweeps.rig]
kind = "hypercatadioptric"
"""


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    (root / "s.toml").write_text(SUITE)
    df = run_suite(load_suite(root / "s.toml"), root / "out", quiet=True, jobs=2)
    write_report(root / "out")
    return root / "out", df


def test_rows_cover_crossval_and_sweeps(report):
    _, df = report
    main = df[df.split == "main"]
    assert sorted(main.rig.unique()) == ["hyper", "offset:translation=0,0,0", "offset:translation=0.003,0,0"]
    cv = df[(df.split == "crossval") & (df.rig == "hyper") & (df.method == "opencv-omnidir-ucm")]
    # stages 6 (once, nothing to validate on), 5 and 4 (3 random subsets each)
    assert sorted(cv.cv_train_views.value_counts().items()) == [(4, 3), (5, 3), (6, 1)]
    assert cv[cv.cv_train_views == 6].rmse_heldout_px.isna().all()
    assert (cv[cv.cv_train_views < 6].views_heldout == 6 - cv[cv.cv_train_views < 6].cv_train_views).all()
    sweep = main[main.sweep == "offset"]
    assert set(sweep.sweep_field) == {"misalignment.translation"}
    assert {json.loads(v)[0] for v in sweep.sweep_value} == {0.0, 0.003}
    # the ray-angle metric sees what reprojection hides: the central model on the offset rig
    r = main[(main.rig == "offset:translation=0.003,0,0") & (main.method == "opencv-omnidir-ucm")].iloc[0]
    r0 = main[(main.rig == "offset:translation=0,0,0") & (main.method == "opencv-omnidir-ucm")].iloc[0]
    assert r.ray_angle_error_deg > 3 * r0.ray_angle_error_deg
    assert (main.model_valid_frac == 1.0).all()


def test_ray_angle_is_zero_for_the_exact_model(tmp_path):
    text = SUITE.replace("sigma_px = 0.3", "sigma_px = 0.0").replace("enabled = true", "enabled = false")
    (tmp_path / "s.toml").write_text(text.split("[[sweeps]]")[0])
    df = run_suite(load_suite(tmp_path / "s.toml"), tmp_path / "out", quiet=True)
    r = df[df.method == "opencv-omnidir-ucm"].iloc[0]
    assert r.ray_angle_error_deg < 1e-5 and r.ray_angle_max_deg < 1e-4


def test_report_files(report):
    out, df = report
    for name in ("report.md", "report.html", "tables/methods.csv", "tables/methods.tex", "tables/runs_hyper.csv",
                 "tables/runs_hyper.tex"):
        assert (out / name).is_file(), name
    figs = {p.name for p in (out / "figures").iterdir()}
    for stem in ("heldout_rmse", "crossval_hyper_points_sigma_0.3", "sweep_offset", "rayangle_hyper", "residuals_hyper"):
        assert f"{stem}.png" in figs and f"{stem}.pdf" in figs, stem
    md = (out / "report.md").read_text()
    assert "measured counterpart of Caron's Table 3.2" in md and "## Suite file" in md
    tex = (out / "tables" / "methods.tex").read_text()
    assert r"\toprule" in tex and r"\bottomrule" in tex and "opencv-omnidir-ucm".replace("-", "-") in tex
    summary = pd.read_csv(out / "tables" / "methods.csv")
    assert set(summary.method) == {"opencv-omnidir", "opencv-omnidir-ucm"}
    ucm = summary[summary.method == "opencv-omnidir-ucm"].iloc[0]
    assert ucm["failure rate"] == 0 and ucm["largest FOV < 1 px [deg]"] > 180  # the mirror sees below and above


def test_report_reads_results_only(report, tmp_path):
    """The report regenerates from a copy of results.parquet alone."""
    out, _ = report
    shutil.copy(out / "results.parquet", tmp_path / "results.parquet")
    write_report(tmp_path)
    assert (tmp_path / "figures" / "crossval_hyper_points_sigma_0.3.png").is_file()


def test_html_report_loads_in_headless_chromium(report, html_selfcheck):
    out, _ = report
    attrs = html_selfcheck(out / "report.html")
    assert attrs["status"] == "done"
    n_figs = len(list((out / "figures").glob("*.png")))
    assert int(attrs["images"]) == n_figs >= 5
    assert attrs["broken"] == "0" and attrs["errors"] == "0"


def test_projection_diff_between_halves(tmp_path):
    """Two calibrations from disjoint halves agree to ~noise on exact data, and the diff is reported."""
    text = SUITE.split("[[sweeps]]")[0].replace("enabled = true", "enabled = false").replace(
        "views = 6", "views = 12").replace('name = "views"', 'name = "views"\nprojection_diff = true')
    (tmp_path / "s.toml").write_text(text.replace("sigma_px = 0.3", "sigma_px = 0.0"))
    df = run_suite(load_suite(tmp_path / "s.toml"), tmp_path / "out", quiet=True)
    r = df[df.method == "opencv-omnidir-ucm"].iloc[0]
    assert r.projection_diff_px < 1e-6 and r.projection_diff_max_px < 1e-5
    (tmp_path / "s.toml").write_text(text.replace("sigma_px = 0.3", "sigma_px = 1.0"))
    df = run_suite(load_suite(tmp_path / "s.toml"), tmp_path / "out2", quiet=True)
    r = df[df.method == "opencv-omnidir-ucm"].iloc[0]
    assert 0.01 < r.projection_diff_px < 100  # includes extrapolation far from the 4-view halves
    write_report(tmp_path / "out2")
    assert "halves diff [px]" in (tmp_path / "out2" / "report.md").read_text()
    m = json.loads(r.projection_diff_map)  # the per-pixel map behind the heat map, same mean
    assert np.nanmean(np.array(m["px"], dtype=float)) == pytest.approx(r.projection_diff_px, rel=1e-3)
    assert list((tmp_path / "out2" / "figures").glob("projdiff_*.png"))
