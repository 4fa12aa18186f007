"""The report's "Photometric calibration" section (reports/photometric.py) on a hand-made results table.

The table: two synthetic rigs ("fish", "hyper"), a sweep over a render field (two rigs), a real set; a start
(``ba-ds``), another corner-based method (``omnidir``), a photometric method started from ``ba-ds`` and a
perturbed one; failed photometric runs without ``info`` (as a CalibrationFailed row is written), a
points-mode start row and a cross-validation pair that must not leak into the main tables.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from omnibench.reports import photometric as P

NAN = math.nan
SAMPLE = Path("/tmp/ph/r_rep64f/results.parquet")

INFO = {"photometric-ds": {"start_method": "ba-ds", "perturb_focal": 0.0, "perturb_centre_px": 0.0,
                           "photometric_rms": 2.0},
        "photometric-ds-perturbed": {"start_method": "ba-ds", "perturb_focal": 0.02, "perturb_centre_px": 5.0,
                                     "photometric_rms": 2.5}}
PARAMS = {"fx": 200.0, "fy": 201.0, "cx": 320.0, "cy": 240.0, "xi": -0.2, "alpha": 0.6}


def _row(rig, method, rep, ray, rmse=0.1, time_s=1.0, status="ok", obs_mode="images", sigma_px=0.0,
         split="main", cv_subset=0, sweep="", field="", value="", fov=195.0, diff=NAN, params=None,
         info=True, c_err=0.05, f_rel=1e-3, prms=NAN):
    return {"rig": rig, "method": method, "model": "double-sphere", "repetition": rep, "obs_mode": obs_mode,
            "sigma_px": sigma_px, "split": split, "cv_subset": cv_subset, "sweep": sweep, "sweep_field": field,
            "sweep_value": value, "status": status, "ray_angle_error_deg": ray, "rmse_heldout_px": rmse,
            "c_err_px": c_err, "f_rel_err": f_rel, "time_s": time_s, "rig_fov_deg": fov, "projection_diff_px": diff,
            "photometric_rms": prms, "params": json.dumps(params or PARAMS) if info else None,
            "info": json.dumps(INFO[method]) if info and method in INFO else json.dumps({"seconds": time_s})}


def table() -> pd.DataFrame:
    # first, so that a pairing that ignored the observations or the split would take them: a points-mode
    # start on fish (its own group, never a start of the images rows) and a cross-validation pair
    rows = [_row("fish", "ba-ds", 0, 99.0, obs_mode="points", sigma_px=0.0),
            _row("fish", "ba-ds", 0, 5.0, split="crossval", cv_subset=1),
            _row("fish", "photometric-ds", 0, 4.0, split="crossval", cv_subset=1)]
    # fish: the start 0.02 / 0.04, omnidir 0.01 / 0.03 (the best corner-based), photometric 0.006 / 0.012
    for rep, (st, om, ph) in enumerate([(0.02, 0.01, 0.006), (0.04, 0.03, 0.012)]):
        rows += [_row("fish", "ba-ds", rep, st, rmse=0.2, time_s=2.0),
                 _row("fish", "omnidir", rep, om, rmse=0.3, time_s=0.5),
                 _row("fish", "photometric-ds", rep, ph, rmse=0.19, time_s=10.0, prms=2.0)]
    # the perturbed method: rep 0 ends near the unperturbed one, rep 1 failed before writing info
    moved = {**PARAMS, "fx": PARAMS["fx"] + 0.3, "cx": PARAMS["cx"] + 0.4, "cy": PARAMS["cy"] + 0.3,
             "xi": PARAMS["xi"] + 0.001}
    rows += [_row("fish", "photometric-ds-perturbed", 0, 0.007, time_s=12.0, params=moved, prms=2.5),
             _row("fish", "photometric-ds-perturbed", 1, NAN, rmse=NAN, time_s=3.0, status="failed", info=False,
                  c_err=NAN, f_rel=NAN)]
    # hyper: photometric rep 1 failed (no info): one pair (rep 0), start 0.8 there (mean over both reps 1.0)
    rows += [_row("hyper", "ba-ds", 0, 0.8, fov=200.0), _row("hyper", "ba-ds", 1, 1.2, fov=200.0),
             _row("hyper", "omnidir", 0, 2.0, fov=200.0), _row("hyper", "omnidir", 1, 2.0, fov=200.0),
             _row("hyper", "photometric-ds", 0, 0.5, fov=200.0, prms=3.0),
             _row("hyper", "photometric-ds", 1, NAN, status="failed", info=False, fov=200.0)]
    # the image-noise sweep: one rig per full-well value, listed high value first
    for value, (st, om, ph) in (("20000.0", (0.02, 0.05, 0.01)), ("1000.0", (0.08, 0.04, 0.06))):
        rig = f"noise:full_well_e={value[:-2]}"
        kw = dict(sweep="noise", field="render.full_well_e", value=value)
        rows += [_row(rig, "ba-ds", 0, st, **kw), _row(rig, "omnidir", 0, om, **kw),
                 _row(rig, "photometric-ds", 0, ph, prms=2.2, **kw)]
    # a real set: no true rays, the halves' projection difference
    for method, rmse, diff in (("ba-ds", 0.5, 0.4), ("photometric-ds", 0.45, 0.3)):
        rows.append(_row("realset", method, 0, NAN, rmse=rmse, fov=NAN, diff=diff, obs_mode="corners",
                         c_err=NAN, f_rel=NAN, prms=1.5 if method != "ba-ds" else NAN))
    return pd.DataFrame(rows)


def _one(t, **where):
    m = np.ones(len(t), bool)
    for k, v in where.items():
        m &= (t[k] == v).to_numpy()
    assert m.sum() == 1, (where, t)
    return t[m].iloc[0]


def test_pairs_match_the_start_row_of_the_same_run():
    df = table()
    p = P.pairs(df)
    assert set(p["method"]) == {"photometric-ds", "photometric-ds-perturbed"}
    # every photometric row that was attempted has a pair row, failed ones without info included
    n_phot = int(df["method"].str.startswith("photometric").sum())
    assert len(p) == n_phot
    for _, r in p.iterrows():
        ph, st = df.loc[r["row"]], df.loc[r["start"]]
        assert st["method"] == r["start_method"] == "ba-ds"
        for k in ("rig", "repetition", "obs_mode", "sigma_px", "split", "cv_subset", "sweep_value"):
            assert ph[k] == st[k], k
    cv = p[[df.at[i, "split"] == "crossval" for i in p["row"]]]
    assert len(cv) == 1 and df.at[cv["start"].iloc[0], "ray_angle_error_deg"] == 5.0
    assert bool(p.loc[p["method"] == "photometric-ds-perturbed", "perturbed"].all())
    assert not bool(p.loc[p["method"] == "photometric-ds", "perturbed"].any())


def test_a_photometric_row_without_its_start_has_none():
    df = table()
    df = df[~((df["rig"] == "hyper") & (df["method"] == "ba-ds") & (df["repetition"] == 0))].reset_index(drop=True)
    p = P.pairs(df)
    hyper0 = [s for i, s in zip(p["row"], p["start"]) if df.at[i, "rig"] == "hyper" and df.at[i, "repetition"] == 0]
    assert hyper0 == [None]
    t = P.start_table(df)
    assert _one(t, rig="hyper")["pairs"] == 0


def test_start_table_means_and_ratios():
    t = P.start_table(table())
    assert set(t["rig"]) == {"fish", "hyper", "noise:full_well_e=20000", "noise:full_well_e=1000"}  # no real set
    assert "points" not in " ".join(t["observations"])  # the points-mode start has no photometric row
    fish = _one(t, rig="fish", method="photometric-ds")
    assert fish["start"] == "ba-ds" and fish["runs ok"] == "2/2" and fish["pairs"] == 2
    assert fish["ray angle [deg]"] == pytest.approx(0.009)
    assert fish["start ray angle [deg]"] == pytest.approx(0.03)  # not the points (99) nor crossval (5) rows
    assert fish["ray angle / start"] == pytest.approx(0.3)
    assert fish["held-out RMSE [px]"] == pytest.approx(0.19)
    assert fish["start held-out RMSE [px]"] == pytest.approx(0.2)
    assert fish["time / start"] == pytest.approx(5.0)
    assert fish["photometric RMS [grey levels]"] == pytest.approx(2.0)
    # hyper: rep 1 failed, so the start's mean is over rep 0 only
    hyper = _one(t, rig="hyper")
    assert hyper["runs ok"] == "1/2" and hyper["pairs"] == 1
    assert hyper["start ray angle [deg]"] == pytest.approx(0.8)
    assert hyper["ray angle / start"] == pytest.approx(0.625)
    assert hyper["ray angle / best"] == pytest.approx(0.5)  # the best's mean is over all its ok runs (1.0)
    # the perturbed method has its own row, against the same start
    pert = _one(t, rig="fish", method="photometric-ds-perturbed")
    assert pert["runs ok"] == "1/2" and pert["pairs"] == 1 and pert["start ray angle [deg]"] == pytest.approx(0.02)


def test_best_corner_based_is_the_lowest_mean_ray_angle_among_non_photometric_methods():
    df = table()
    t = P.start_table(df)
    fish = _one(t, rig="fish", method="photometric-ds")
    # photometric-ds (0.009) is lower still, but only corner-based methods compete
    assert fish["best corner-based"] == "omnidir" and fish["best ray angle [deg]"] == pytest.approx(0.02)
    assert fish["ray angle / best"] == pytest.approx(0.45)
    hyper = _one(t, rig="hyper")
    assert hyper["best corner-based"] == "ba-ds" and hyper["best ray angle [deg]"] == pytest.approx(1.0)
    best = P.best_corner_based(df, set(P.photometric_methods(df)))
    points = [v for k, v in best.items() if "points" in k]
    assert points == [("ba-ds", 99.0)]  # its own group: the images groups never see it


def test_convergence_table_compares_with_the_unperturbed_method():
    df = table()
    t = P.convergence_table(df)
    assert len(t) == 2 and set(t["reference"]) == {"photometric-ds"}
    ok = _one(t, repetition=0)
    assert ok["status"] == "ok" and ok["perturbation"] == "f 2 %, c 5 px"
    assert ok["reference ray angle [deg]"] == pytest.approx(0.006)
    assert ok["d ray angle [deg]"] == pytest.approx(0.001)
    assert ok["f diff [px]"] == pytest.approx(0.3)
    assert ok["c diff [px]"] == pytest.approx(0.5)
    assert ok["largest other diff"] == "xi: 0.001"
    bad = _one(t, repetition=1)
    assert bad["status"] == "failed" and bad["reference status"] == "ok"
    assert math.isnan(bad["f diff [px]"]) and bad["largest other diff"] == "-"  # a failed run has no parameters
    assert P.convergence_line(t).startswith("Perturbed starts: 1 of 2 runs not ok")


def test_noise_sweep_table_orders_the_values_and_compares_the_three():
    t = P.noise_sweep_table(table())
    assert list(t["value"]) == ["1000.0", "20000.0"] and set(t["field"]) == {"render.full_well_e"}
    lo = _one(t, value="1000.0")
    assert lo["ray angle / start"] == pytest.approx(0.75)
    assert lo["best corner-based"] == "omnidir" and lo["ray angle / best"] == pytest.approx(1.5)
    hi = _one(t, value="20000.0")
    assert hi["best corner-based"] == "ba-ds" and hi["ray angle / best"] == pytest.approx(0.5)
    assert hi["photometric RMS [grey levels]"] == pytest.approx(2.2)


def test_real_table_says_whether_the_projection_difference_dropped():
    df = table()
    t = P.real_table(df)
    assert list(t["rig"]) == ["realset"]
    r = t.iloc[0]
    assert r["observations"] == "corners" and r["start"] == "ba-ds"
    assert r["halves diff [px]"] == pytest.approx(0.3) and r["start halves diff [px]"] == pytest.approx(0.4)
    assert r["halves diff / start"] == pytest.approx(0.75) and r["diff dropped"] == "yes"
    assert r["held-out RMSE [px]"] == pytest.approx(0.45)
    worse = df.copy()
    worse.loc[(worse["rig"] == "realset") & (worse["method"] == "photometric-ds"), "projection_diff_px"] = 0.5
    assert P.real_table(worse).iloc[0]["diff dropped"] == "no"


def test_section_has_every_table_and_writes_them(tmp_path):
    md, html = P.photometric_section(table(), tmp_path)
    text = "\n".join(md)
    for needle in ("photometric-ds-perturbed", "Perturbed starts: 1 of 2", "render.full_well_e", "realset",
                   "diff dropped", "omnidir"):
        assert needle in text and needle in html, needle
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "photometric_convergence.csv", "photometric_noise_sweep.csv", "photometric_real.csv", "photometric_start.csv"]
    assert len(pd.read_csv(tmp_path / "photometric_start.csv")) == len(P.start_table(table()))


def test_no_photometric_rows_no_section():
    df = table()
    corner = df[~df["method"].str.startswith("photometric")]
    assert P.pairs(corner).empty
    assert P.photometric_section(corner) is None
    assert P.photometric_section(corner.drop(columns=["info"])) is None
    assert P.photometric_section(df.iloc[0:0]) is None
    # skipped photometric rows only (a rig that cannot supply what it needs): no section either
    skipped = df.copy()
    phot = skipped["method"].str.startswith("photometric")
    skipped.loc[phot, "status"] = "skipped"
    assert P.photometric_section(skipped) is None


@pytest.mark.skipif(not SAMPLE.is_file(), reason="no sample photometric results on this machine")
def test_sample_results_report(tmp_path):
    from omnibench.reports.report import write_report

    shutil.copy(SAMPLE, tmp_path / "results.parquet")
    df = pd.read_parquet(tmp_path / "results.parquet")
    t = P.start_table(df)
    assert len(t) and (t["pairs"] > 0).all()
    methods = P.photometric_methods(df)
    for _, r in t.iterrows():
        rows = df[(df["rig"] == r["rig"]) & (df["method"] == r["method"]) & (df["status"] == "ok")
                  & (df["split"] == "main")]
        starts = df[(df["rig"] == r["rig"]) & (df["method"] == methods[r["method"]]["start_method"])
                    & (df["split"] == "main")]
        if r["pairs"] == len(rows) == len(starts):  # every repetition paired: plain means of the columns
            assert r["ray angle [deg]"] == pytest.approx(rows["ray_angle_error_deg"].mean())
            assert r["start ray angle [deg]"] == pytest.approx(starts["ray_angle_error_deg"].mean())
    text = write_report(tmp_path).read_text()
    assert f"## {P.HEAD}" in text
    assert (tmp_path / "tables" / "photometric_start.csv").is_file()
    assert P.HEAD in (tmp_path / "report.html").read_text()


def test_tables_do_not_depend_on_the_row_labels():
    df = table()
    relabelled = df.set_index(pd.Index([7] * len(df)))  # a table concatenated from others: repeated labels
    for name, t in P.photometric_tables(df).items():
        pd.testing.assert_frame_equal(t, P.photometric_tables(relabelled)[name], obj=name)
