"""Configured runs: [[methods]] tables for any method, single-image calibration, a target per rig.

Gasparini et al. 2009, section 5 and Figure 4c: a paracatadioptric camera
calibrates from one image; the cross-validation protocol's stage with one
calibration image runs every view in turn and the report draws it.
"""

import json

import pandas as pd
import pytest

from omnibench.bench.runner import run_suite
from omnibench.bench.suite import load_suite
from omnibench.errors import ConfigError
from omnibench.methods import METHODS
from omnibench.methods.base import build_method
from omnibench.reports.report import write_report

from suite_text import suite_toml

SUITE = suite_toml("single", seed=3, views=5, heldout_fraction=0.2, methods=["gasparini-2009"],
                   crossval={"enabled": True, "subsets": 2, "rigs": ["para"]}, observations=[0.3],
                   rigs={"para": {"rig": {"kind": "paracatadioptric"}}},
                   method_tables=[{"name": "gasparini-2009-single", "kind": "gasparini-2009",
                                   "iac": "para-null-space"}])


def test_build_method_passes_constructor_options():
    m = build_method(METHODS.get("gasparini-2009"), {"name": "g1", "kind": "gasparini-2009",
                                                     "iac": "para-null-space", "tilt": False})
    assert m.iac == "para-null-space" and m.tilt is False and m.min_views == 1
    assert build_method(METHODS.get("gasparini-2009"), {"kind": "gasparini-2009"}).min_views == 3


@pytest.mark.parametrize("table,pattern", [
    ({"iac": "para"}, r"iac must be one of auto, circular-points, para-null-space"),
    ({"iak": "auto"}, r"has no option 'iak'; valid: iac, distortion, tilt, max_nfev"),
])
def test_build_method_rejects_bad_options(table, pattern):
    with pytest.raises(ConfigError, match=pattern):
        build_method(METHODS.get("gasparini-2009"), {"name": "g", "kind": "gasparini-2009", **table})


def test_suite_rejects_a_bad_method_option(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SUITE.replace('iac = "para-null-space"', 'iac = "nullspace"'))
    with pytest.raises(ConfigError, match=r"s.toml:.*iac must be one of"):
        load_suite(p)


@pytest.mark.parametrize("line,pattern", [
    ('rigs = ["hyper"]', r"suite.crossval.rigs: unknown name 'hyper'; valid: para"),
    ('methods = ["gasparini"]', r"suite.crossval.methods: unknown name 'gasparini'; valid: gasparini-2009, gasparini"),
])
def test_crossval_filters_are_validated(tmp_path, line, pattern):
    p = tmp_path / "s.toml"
    p.write_text(SUITE.replace('rigs = ["para"]', line))
    with pytest.raises(ConfigError, match=pattern):
        load_suite(p)


def test_single_image_stage_and_figure(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SUITE)
    out = tmp_path / "out"
    run_suite(load_suite(p), out, quiet=True, jobs=1, cache_dir=tmp_path / "cache")
    df = pd.read_parquet(out / "results.parquet")
    one = df[(df["split"] == "crossval") & (df["cv_train_views"] == 1)]
    # only the method whose minimum is one image has the stage, and it has every view once
    assert set(one["method"]) == {"gasparini-2009-single"}
    assert sorted(json.loads(t)[0] for t in one["train_view_ids"]) == list(range(5))
    assert (df[df["method"] == "gasparini-2009"]["cv_train_views"] >= 3).all()
    ok = one[one["status"] == "ok"]
    assert len(ok) >= 4, one[["status", "reason"]]
    # one exact-model image at 0.3 px: the training RMSE is at the noise level, xi near 1
    assert ok["rmse_train_px"].median() < 0.6
    assert abs(ok["p_xi"].median() - 1.0) < 0.15
    write_report(out)
    assert (out / "figures" / "single_image_para_points_sigma_0.3.png").is_file()


def test_target_decides_which_methods_run(tmp_path):
    """A corner cube runs the 3D-target method and skips the board methods, with reasons."""
    p = tmp_path / "s.toml"
    para = {"kind": "paracatadioptric"}
    p.write_text(suite_toml(
        "cube", seed=4, views=4, heldout_fraction=0.25, methods=["puig-2011-dlt", "opencv-omnidir", "jeng-tsai-2008"],
        observations=[{"mode": "points"}],
        rigs={"para-cube": {"rig": para, "target": {"kind": "corner-cube", "inner_corners": [5, 5]}},
              "para-board": {"rig": para}}))
    df = run_suite(load_suite(p), tmp_path / "out", quiet=True, jobs=1, cache_dir=tmp_path / "cache")
    st = {(r.rig, r.method): (r.status, r.reason) for r in df.itertuples()}
    assert st[("para-cube", "puig-2011-dlt")][0] == "ok"
    assert st[("para-cube", "opencv-omnidir")] == ("skipped", "needs planar_target, which this rig or target cannot supply")
    assert st[("para-board", "puig-2011-dlt")] == ("skipped", "needs 3d_target, which this rig or target cannot supply")
    assert st[("para-board", "opencv-omnidir")][0] == "ok"
    assert set(df[df["rig"] == "para-cube"]["target_kind"]) == {"corner-cube"}
    # a prior that is there but does not fit: a paraboloid for the hyperbolic method
    assert st[("para-board", "jeng-tsai-2008")] == (
        "skipped", "needs a hyperboloidal mirror_shape, the rig's mirror is a paraboloid")


def test_noise_sweep_runs_one_observation_per_sigma(tmp_path):
    p = tmp_path / "s.toml"
    sweep = {"name": "noise", "field": "sigma_px", "values": [0.0, 0.5, 1.0], "rig": {"kind": "paracatadioptric"}}
    p.write_text(suite_toml("noise", seed=5, views=5, methods=["ba-ucm"], observations=[{"mode": "images"}],
                            rigs={}, sweeps=[sweep]))
    out = tmp_path / "out"
    df = run_suite(load_suite(p), out, quiet=True, jobs=1, cache_dir=tmp_path / "cache")
    main = df[df["split"] == "main"].sort_values("sigma_px")
    # the sweep's own observation (points, its sigma) replaces the suite's images mode: nothing rendered
    assert list(main["obs_mode"]) == ["points"] * 3 and list(main["sigma_px"]) == [0.0, 0.5, 1.0]
    assert (main["status"] == "ok").all()
    assert main["rmse_heldout_px"].iloc[0] < 1e-6 < main["rmse_heldout_px"].iloc[1] < main["rmse_heldout_px"].iloc[2]
    assert not list((out / "datasets").glob("*/images/*.png"))
    write_report(out)
    assert (out / "figures" / "sweep_noise.png").is_file()
    with pytest.raises(ConfigError, match=r"sigma_px values are numbers >= 0"):
        p.write_text(p.read_text().replace("values = [0.0, 0.5, 1.0]", "values = [-1.0]"))
        load_suite(p)
