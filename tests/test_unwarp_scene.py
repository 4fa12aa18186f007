"""Jeng and Tsai's pseudo scene and its unwarping (``[suite.unwarp]``, Figs. 12-13)."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from omnibench.bench.suite import load_rig_file, load_suite
from omnibench.bench.unwarp_step import (
    _FLIP, _plane, aligned_unwarper, line_straightness, lines_in_plane, nominal_svp, paper_views,
    truth_unwarper, unwarp_errors,
)
from omnibench.errors import ConfigError
from omnibench.methods.base import Calibration
from omnibench.methods.models import MODELS
from omnibench.renderers.jeng_tsai_scene import PseudoScene, render_pseudo_scene

from suite_text import suite_toml

RIG_FILE = Path(__file__).resolve().parent.parent / "bench" / "rigs" / "hyper-jeng-tsai-2008.toml"
SMALL_VIEWS = {"view_width": 64, "view_height": 48, "ground_depth_m": 2.0, "top_size_m": 4.0,
               "side_distance_m": np.sqrt(2.0), "side_width_m": 2.0 * np.sqrt(2.0), "side_height_m": 2.0,
               "side_centre_depth_m": 1.0}


@pytest.fixture(scope="module")
def rig():
    return load_rig_file(RIG_FILE)[1]


def _true_calibration(rig, turn_rad: float = 0.0) -> Calibration:
    """The rig's own geometry as a ``hyperbolic-noncentral`` calibration, turned about the axis (the gauge)."""
    m = rig.spec["misalignment"]
    cls = MODELS.get("hyperbolic-noncentral")
    p = np.array([rig.fx, rig.fy, rig.cx, rig.cy, 0.0, rig.a, rig.b, rig.rim, *m["rotation"], *m["translation"]])
    return Calibration("exact", cls.name, cls.params_to_dict(cls.rotate_about_axis(p, turn_rad)))


def _wall_views(rig):
    scene = PseudoScene()
    lines = scene.vertical_lines() * _FLIP
    out = {}
    for name, P in paper_views(SMALL_VIEWS).items():
        plane = _plane(P)
        held = lines_in_plane(lines, plane)
        if len(held):
            out[name] = (P, plane, held)
    return out


def test_wall_lines_render_where_the_rig_projects_them(rig):
    """The wall's painted vertical lines are dark at their exact pixels, the wall between them bright."""
    scene = PseudoScene()
    img = render_pseudo_scene(rig, scene, spp=4)
    assert img.shape == (rig.height, rig.width)
    p = scene.panels()[0]
    along = np.array([0.6, 0.8, 1.4, 1.6])  # between and on lines (multiples of 0.4 m)
    pts = p["origin"] + along[:, None] * p["along"] + [0.0, 0.0, 0.25]  # a quarter up, off the mid-line
    q, ok = rig.project(pts)
    assert ok.all()
    vals = img[np.rint(q[:, 1]).astype(int), np.rint(q[:, 0]).astype(int)]
    assert np.all(vals[1::2] < 0.3) and np.all(vals[0::2] > 0.8), vals  # 0.8, 1.6 on lines


def test_wall_stands_in_side_views_b_and_c(rig):
    views = _wall_views(rig)
    assert sorted(views) == ["side-b", "side-c"]
    assert sum(len(v[2]) for v in views.values()) == 16  # 8 lines a panel, the corner in both


def test_truth_and_exact_noncentral_unwarp_straight(rig):
    exact = aligned_unwarper(_true_calibration(rig, 0.3), rig, "non-central", 2.0, "exact")
    for u in (truth_unwarper(rig), exact):
        for name, (P, plane, lines) in _wall_views(rig).items():
            q_true, ok_true = rig.project(P * _FLIP)
            e = unwarp_errors(u, rig, P, q_true, ok_true)
            assert e["valid_frac"] > 0.99 and e["omni_px_max"] < 0.02 and e["ray_deg_max"] < 0.01, (u.name, e)
            s = line_straightness(u, rig, plane, lines)
            assert s["lines"] == 8
            assert s["straight_px_max"] < 0.05 and s["slant_deg_max"] < 0.01 and s["shift_px_mean"] < 0.05, (u.name, s)


def test_single_viewpoint_unwarping_slants_the_verticals(rig):
    """The paper's Eq. (1) on the misaligned rig: the wall's verticals lean (their Fig. 13(e, f))."""
    u = aligned_unwarper(nominal_svp(rig), rig, "nominal", 2.0, "svp-nominal")
    # the same eq. (1) with its frame fitted to the true rays still cannot follow the misalignment
    fitted = aligned_unwarper(nominal_svp(rig), rig, "central", 2.0, "svp-fitted")
    for name, (P, plane, lines) in _wall_views(rig).items():
        s = line_straightness(u, rig, plane, lines)
        assert s["lines"] >= 6 and s["slant_deg_mean"] > 2.0, s
        q_true, ok_true = rig.project(P * _FLIP)
        assert unwarp_errors(u, rig, P, q_true, ok_true)["omni_px_mean"] > 5.0
        assert unwarp_errors(fitted, rig, P, q_true, ok_true)["ray_deg_mean"] > 0.1


SUITE = suite_toml("unwarp-mini", seed=3, views=6, heldout_fraction=0.34, methods=["jeng-tsai-2008", "gasparini-2009"],
                   observations=[0.0], rigs={"jt": {"file": "RIG"}},
                   unwarp={"rig": "jt", "central": ["gasparini-2009"], "spp": 2, "view_width": 64, "view_height": 48})


def _suite(tmp_path, text=SUITE):
    path = tmp_path / "s.toml"
    path.write_text(text.replace("RIG", str(RIG_FILE)))
    return path


@pytest.mark.parametrize("old, new, says", [
    ('rig = "jt"', 'rig = "nope"', "valid: jt"),
    ('central = ["gasparini-2009"]', 'central = ["opencv-omnidir"]', "valid: jeng-tsai-2008, gasparini-2009"),
    ('spp = 2', 'obs_mode = "images"', "valid: points"),
    ('spp = 2', 'spp = 0', "at least 1"),
    ('spp = 2', 'zoom = 2', "valid: central"),
])
def test_suite_unwarp_validates_its_names(tmp_path, old, new, says):
    with pytest.raises(ConfigError, match=re.escape(says)):
        load_suite(_suite(tmp_path, SUITE.replace(old, new)))


def test_end_to_end_run_and_report(tmp_path, html_selfcheck):
    from omnibench.bench.runner import run_suite
    from omnibench.reports.report import write_report

    out = tmp_path / "out"
    run_suite(load_suite(_suite(tmp_path)), out, quiet=True, jobs=1)
    doc = json.loads((out / "unwarp" / "unwarp.json").read_text())
    assert [c["name"] for c in doc["calibrations"]] == ["truth", "jeng-tsai-2008", "gasparini-2009", "svp-nominal"]
    assert (out / "unwarp" / "omni.png").is_file() and len(list((out / "unwarp").glob("*__*.png"))) == 4 * 5
    pooled = {r["calibration"]: r for r in doc["rows"] if r["view"] == "all"}
    assert pooled["truth"]["straight_px_max"] < 0.05 and pooled["truth"]["lines"] == 16
    assert pooled["jeng-tsai-2008"]["slant_deg_max"] < 0.05  # exact points: the non-central fit is the rig
    assert pooled["svp-nominal"]["slant_deg_mean"] > 2.0
    write_report(out)
    md = (out / "report.md").read_text()
    assert "## Unwarping" in md and "svp-nominal" in md
    assert (out / "figures" / "unwarp_views_jt.png").is_file()
    attrs = html_selfcheck(out / "report.html")
    assert attrs["status"] == "done" and attrs["broken"] == "0" and attrs["errors"] == "0"
    assert int(attrs["images"]) == len(list((out / "figures").glob("*.png")))
