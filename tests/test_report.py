"""Reports from results alone: every view, tables in three formats, a page that loads."""

import json
import re
import shutil

from collections import Counter

import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import LogNorm

from omnibench.bench.runner import run_suite
from omnibench.bench.suite import load_suite
from omnibench.reports import figures as F
from omnibench.reports.report import write_report
from omnibench.reports.tables import METHOD_COLUMNS, method_summary

from suite_text import suite_toml

SUITE_FIELDS = dict(name="views", seed=2, views=6, heldout_fraction=0.34,
                    methods=["opencv-omnidir-ucm", "opencv-omnidir"], observations=[0.3])
CROSSVAL = {"enabled": True, "subsets": 3, "min_views": 4}
SWEEP = {"name": "offset", "field": "misalignment.translation", "values": [[0.0, 0.0, 0.0], [0.003, 0.0, 0.0]],
         "rig": {"kind": "hypercatadioptric"}}
SUITE = suite_toml(**SUITE_FIELDS, crossval=CROSSVAL, sweeps=[SWEEP])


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
    text = suite_toml(**{**SUITE_FIELDS, "observations": [0.0]}, crossval={**CROSSVAL, "enabled": False})
    (tmp_path / "s.toml").write_text(text)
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
    def text(sigma_px):
        return suite_toml(**{**SUITE_FIELDS, "views": 12, "observations": [sigma_px]}, projection_diff=True,
                          crossval={**CROSSVAL, "enabled": False})

    (tmp_path / "s.toml").write_text(text(0.0))
    df = run_suite(load_suite(tmp_path / "s.toml"), tmp_path / "out", quiet=True)
    r = df[df.method == "opencv-omnidir-ucm"].iloc[0]
    assert r.projection_diff_px < 1e-6 and r.projection_diff_max_px < 1e-5
    (tmp_path / "s.toml").write_text(text(1.0))
    df = run_suite(load_suite(tmp_path / "s.toml"), tmp_path / "out2", quiet=True)
    r = df[df.method == "opencv-omnidir-ucm"].iloc[0]
    assert 0.01 < r.projection_diff_px < 100  # includes extrapolation far from the 4-view halves
    write_report(tmp_path / "out2")
    assert "halves diff [px]" in (tmp_path / "out2" / "report.md").read_text()
    m = json.loads(r.projection_diff_map)  # the per-pixel map behind the heat map, same mean
    assert np.nanmean(np.array(m["px"], dtype=float)) == pytest.approx(r.projection_diff_px, rel=1e-3)
    assert list((tmp_path / "out2" / "figures").glob("projdiff_*.png"))



# Figures a reader can read (issue 13): one panel per method whatever the repetitions, rows of at
# most PANELS_PER_ROW panels, one colour scale or arrow magnification per figure; drawn from the
# table once, parsing only the JSON cells it draws.

METHOD_COPIES, REPETITIONS = 4, 50
PER_RIG = ("rayangle_", "projdiff_", "residuals_")


def _grown(df):
    """The fixture's main rows under 4x the method names and 50 repetitions (1200 rows), with a
    projection-diff map made from each ray-angle map; one sweep rig real-style (no map, no FOV)."""
    main = df[df.split == "main"]
    parts = [main.assign(method=main.method + f"-{k}", repetition=rep,
                         rmse_heldout_px=main.rmse_heldout_px * (1 + 0.01 * rep))
             for k in range(METHOD_COPIES) for rep in range(REPETITIONS)]
    big = pd.concat(parts, ignore_index=True)
    maps = [json.loads(m) for m in big.ray_angle_map]
    big["projection_diff_map"] = [json.dumps({"u": m["u"], "v": m["v"], "px": m["deg"]}) for m in maps]
    big["projection_diff_px"] = big.ray_angle_error_deg
    real = big.rig == "offset:translation=0,0,0"
    big.loc[real, "rig_kind"] = "real"
    big.loc[real, "ray_angle_map"] = None
    big.loc[real, "rig_fov_deg"] = np.nan
    return big


def _panels(fig):
    return [ax for ax in fig.axes if ax.get_title()]  # the colour bar has no title


@pytest.fixture(scope="module")
def grown_report(report, tmp_path_factory):
    """write_report of the grown table: ``(folder, table, {figure name: figure}, JSON cells parsed)``;
    no figure is drawn twice."""
    _, df = report
    root = tmp_path_factory.mktemp("grown")
    big = _grown(df)
    big.to_parquet(root / "results.parquet")
    saved, names, parsed = {}, [], []
    save, load = F._save, F._load_json

    def recording_save(fig, out_dir, name, **kw):
        saved[name] = fig
        names.append(name)
        return save(fig, out_dir, name, **kw)

    def counting_load(text):
        parsed.append(len(text))
        return load(text)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(F, "_save", recording_save)
        mp.setattr(F, "_load_json", counting_load)
        write_report(root)
    assert len(names) == len(set(names))  # no figure drawn twice
    return root, big, saved, len(parsed)


def test_grown_report_draws_each_figure_once_parsing_only_what_it_draws(grown_report):
    root, big, saved, parsed = grown_report
    assert len(big) >= 1000
    per_rig = [n for n in saved if n.startswith(PER_RIG)]
    assert len(per_rig) == 3 * big.rig.nunique() - 1  # no ray-angle figure for the real-style rig
    assert "rayangle_offset_translation_0_0_0" not in saved
    assert len(saved) == len(per_rig) + 2  # and the held-out bars and the sweep
    assert parsed == sum(len(_panels(saved[n])) for n in per_rig)  # one JSON cell per panel drawn
    assert (root / "report.md").is_file() and (root / "report.html").is_file()


def test_per_rig_figures_wrap_one_panel_per_method(grown_report):
    _, big, saved, _ = grown_report
    ok_methods = {F._slug(rig): n for rig, n in big[big.status == "ok"].groupby("rig").method.nunique().items()}
    assert min(ok_methods.values()) > F.PANELS_PER_ROW
    for name in (n for n in saved if n.startswith(PER_RIG)):
        fig = saved[name]
        panels = _panels(fig)
        assert len(panels) == ok_methods[name.split("_", 1)[1]], name  # one per method, not x50
        rows = Counter(round(ax.get_position().y0, 6) for ax in panels)
        assert max(rows.values()) <= F.PANELS_PER_ROW <= 5, name
        assert fig.get_size_inches()[0] * F.DPI <= 1700, name


def test_panel_grid_keeps_panels_and_labels_apart():
    fig, axes, ncol, cax = F._panel_grid(9, colorbar=True)
    for ax in axes:
        ax.set_title("method name\nmean 0.123 deg", fontsize=8, y=F.TITLE_Y)
    F._frame_panels(axes, ncol, {"image_w": 1024, "image_h": 768})
    fig.canvas.draw()
    boxes = [ax.get_tightbbox() for ax in axes]  # ticks, axis labels and titles included
    for i, a in enumerate(boxes):
        assert not any(a.overlaps(b) for b in boxes[i + 1:])
        assert not a.overlaps(cax.get_window_extent())
    assert ncol == 4 and [bool(ax.get_ylabel()) for ax in axes] == [True, False, False, False] * 2 + [True]
    assert [bool(ax.get_xlabel()) for ax in axes] == [False] * 5 + [True] * 4  # below: no panel


def test_pixel_maps_share_one_log_colour_scale(grown_report):
    _, _, saved, _ = grown_report
    for name in ("rayangle_hyper", "projdiff_hyper"):
        norms = {id(im.norm): im.norm for ax in saved[name].axes for im in ax.get_images()}
        assert len(norms) == 1, name
        (norm,) = norms.values()
        assert isinstance(norm, LogNorm) and norm.vmax > norm.vmin > 0
        assert all(" mean " in ax.get_title().replace("\n", " ") for ax in _panels(saved[name]))


def test_residuals_one_magnification_per_figure(grown_report):
    _, _, saved, _ = grown_report
    fig = saved["residuals_hyper"]
    assert re.search(r"arrows magnified x\S+ in every panel", fig._suptitle.get_text())
    assert not any("arrow" in t.get_text() for ax in fig.axes for t in ax.texts)
    assert F._magnification([np.array([[0, 0, 0.3, 0.4]])]) == 50.0  # 0.5 px -> 30 px, 1-2-5 rounded down
    assert F._nice(7.3) == 5.0 and F._nice(0.021) == 0.02 and F._nice(100.0) == 100.0


def test_method_columns_defined_under_the_table(report):
    out, df = report
    assert list(method_summary(df).columns) == list(METHOD_COLUMNS)
    md = (out / "report.md").read_text()
    methods_section = md.split("## Methods")[1].split("\n## ")[0]
    for column, definition in METHOD_COLUMNS.items():
        assert f"- **{column}**: {definition}" in methods_section
    page = (out / "report.html").read_text()
    assert '<dl class="definitions">' in page and "<dt>largest FOV &lt; 1 px [deg]</dt>" in page
