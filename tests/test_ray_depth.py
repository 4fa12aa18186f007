"""The ray-angle metric at depth: calibrated rays against the rig's true rays at the board distances.

Ground truth is the ``hypercatadioptric`` rig (its ``trace``); the exact
non-central mirror model with the rig's parameters must score 0 at every
depth, where the earlier metric (bearings from the central approximation's
viewpoint) gave it 0.058 / 0.018 / 0.004 deg at 0.3 / 1 / 5 m. A central
calibration keeps the earlier numbers to the bit.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from omnibench.bench.runner import _true_rays
from omnibench.methods import Calibration
from omnibench.methods.models import MODELS
from omnibench.renderers.rigs import RIGS
from omnibench.renderers.truth import ray_grid
from omnibench.reports.metrics import METRICS, ray_angle_errors

HYPER = RIGS.get("hypercatadioptric")
MODEL = MODELS.get("hyperbolic-noncentral")
FLIP = np.array([1.0, 1.0, -1.0])
DEPTHS = [0.3, 1.0, 5.0]


def rig_params(rig) -> np.ndarray:
    """The non-central model's parameters that are exactly the rig."""
    s = rig.spec
    cam, mis = s["camera"], s["misalignment"]
    return np.array([cam["fx"], cam["fy"], cam["cx"], cam["cy"], 0.0, s["a"], s["b"], s["rim_radius"],
                     *mis["rotation"], *mis["translation"]])


def grid(rig, depth_m: float = 1.0) -> dict:
    rays = ray_grid(rig, step=24, depth_m=depth_m)
    rays["depths_m"] = list(DEPTHS)
    return rays


def old_metric(cal, q, v_true):
    """The earlier formula, written out: unprojected bearings, Procrustes onto ``v_true``, acos (deg)."""
    v, ok = cal.unproject(q)
    ok = ok & np.all(np.isfinite(v), axis=-1)
    a, b = v[ok], v_true[ok]
    U, _, Vt = np.linalg.svd(b.T @ a)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a @ (U @ Vt).T, b), -1.0, 1.0)))
    return ang, ok


def nominal_ucm(rig) -> Calibration:
    """The central approximation of a mirror rig: its mirror and intrinsics with the camera assumed aligned."""
    u = HYPER({"a": rig.spec["a"], "b": rig.spec["b"], "rim_radius": rig.spec["rim_radius"],
               "camera": rig.spec["camera"]}).equivalent()["ucm"]
    return Calibration(method="svp-nominal", model="ucm", params=dict(u))


@pytest.fixture(scope="module")
def misaligned():
    rig = HYPER(HYPER.examples["misaligned"])
    return rig, grid(rig)


def test_exact_noncentral_model_scores_zero_at_every_depth(misaligned):
    rig, rays = misaligned
    params = rig_params(rig)
    np.testing.assert_array_equal(params, MODEL.calibration_example.params)  # the model's own example
    cal = Calibration(method="truth", model="hyperbolic-noncentral", params=MODEL.params_to_dict(params))
    r = ray_angle_errors(cal, rays, per_pixel=True)
    assert r["model_valid_frac"] == 1.0
    assert json.loads(r["ray_angle_depths_m"]) == DEPTHS
    by_depth = json.loads(r["ray_angle_by_depth_deg"])
    assert len(by_depth) == 3 and max(by_depth) < 1e-6
    assert r["ray_angle_error_deg"] < 1e-6 and r["ray_angle_max_deg"] < 1e-6
    assert np.nanmax(r["angles_deg"]) < 1e-6
    # the earlier metric (central bearings at the depth) did not: the 0.058 / 0.018 / 0.004 deg
    old = [old_metric(cal, g["q"], g["v"])[0].mean() for g in (grid(rig, d) for d in DEPTHS)]
    assert old[0] > 0.04 and old[1] > 0.01 and old[2] > 0.002
    assert old[0] > old[1] > old[2]


def test_noncentral_alignment_turns_the_origins_too(misaligned):
    """The same images with the model's frame turned about the mirror axis (its gauge) still score 0:
    the aligning rotation is applied to the rays' origins as to their directions."""
    rig, rays = misaligned
    turned = MODEL.rotate_about_axis(rig_params(rig), 0.3)
    cal = Calibration(method="turned", model="hyperbolic-noncentral", params=MODEL.params_to_dict(turned))
    o, d, ok = cal.rays(rays["q"])
    assert ok.all()
    assert np.abs(o - rays["o"] * FLIP).max() > 1e-3  # the frame is really turned
    r = ray_angle_errors(cal, rays)
    assert max(json.loads(r["ray_angle_by_depth_deg"])) < 1e-6


def test_noncentral_model_off_the_truth_scores_more_close_up(misaligned):
    """A wrong camera offset shows most where the rays' origins matter: close to the mirror."""
    rig, rays = misaligned
    params = rig_params(rig)
    params[11] += 0.002  # 2 mm off in x
    cal = Calibration(method="off", model="hyperbolic-noncentral", params=MODEL.params_to_dict(params))
    by_depth = json.loads(ray_angle_errors(cal, rays)["ray_angle_by_depth_deg"])
    assert min(by_depth) > 1e-3
    assert by_depth[0] != by_depth[2]


def test_central_approximation_is_off_and_depends_on_depth(misaligned):
    rig, rays = misaligned
    cal = nominal_ucm(rig)
    r = ray_angle_errors(cal, rays, per_pixel=True)
    by_depth = json.loads(r["ray_angle_by_depth_deg"])
    assert min(by_depth) > 0.1
    assert max(by_depth) - min(by_depth) > 0.01
    # its median-depth numbers are the earlier formula's, to the bit
    ang, ok = old_metric(cal, rays["q"], rays["v"])
    assert r["ray_angle_error_deg"] == float(ang.mean()) == by_depth[1]
    assert r["ray_angle_max_deg"] == float(ang.max())
    np.testing.assert_array_equal(r["angles_deg"][ok], ang)


def test_central_calibration_of_central_rig_keeps_the_old_numbers():
    rig = HYPER({})
    rays = grid(rig)
    u = dict(rig.equivalent()["ucm"])
    u["fx"] *= 1.01
    u["xi"] += 0.02  # off, so that the angles are not 0
    cal = Calibration(method="off", model="ucm", params=u)
    r = ray_angle_errors(cal, rays, per_pixel=True)
    ang, ok = old_metric(cal, rays["q"], rays["v"])
    assert ang.mean() > 0.1
    assert r["ray_angle_error_deg"] == float(ang.mean())
    assert r["ray_angle_p95_deg"] == float(np.percentile(ang, 95))
    assert r["ray_angle_max_deg"] == float(ang.max())
    assert r["model_valid_frac"] == float(ok.mean())
    np.testing.assert_array_equal(r["angles_deg"][ok], ang)
    # every ray of a central rig passes through its viewpoint: the same angles at every depth
    np.testing.assert_allclose(json.loads(r["ray_angle_by_depth_deg"]), [ang.mean()] * 3, rtol=1e-9)


def test_calibration_rays():
    q = np.array([[511.5, 383.5], [600.0, 300.0], [100.0, 700.0]])
    u = HYPER({}).equivalent()["ucm"]
    central = Calibration(method="c", model="ucm", params=dict(u))
    o, d, ok = central.rays(q)
    v, ok_v = central.unproject(q)
    np.testing.assert_array_equal(o, 0.0)
    np.testing.assert_array_equal(d, v)
    np.testing.assert_array_equal(ok, ok_v)
    rig = HYPER(HYPER.examples["misaligned"])
    cal = Calibration(method="t", model="hyperbolic-noncentral", params=MODEL.params_to_dict(rig_params(rig)))
    q = rig.valid_region(step=64)
    o, d, ok = cal.rays(q)
    o_t, d_t, ok_t = rig.trace(q)
    assert ok.all() and ok_t.all()
    np.testing.assert_allclose(o * FLIP, o_t, atol=1e-12)  # on the mirror, in the model frame (z reversed)
    np.testing.assert_allclose(d * FLIP, d_t, atol=1e-12)


def test_runner_true_rays_carry_the_board_distances():
    rig = HYPER(HYPER.examples["misaligned"])

    def view(dist):
        T = np.eye(4)
        T[:3, 3] = [0.0, 0.6 * dist, 0.8 * dist]
        return SimpleNamespace(T_rig_target=T)

    ds = SimpleNamespace(views=[view(x) for x in (0.5, 0.3, 2.0, 0.7)] + [SimpleNamespace(T_rig_target=None)])
    rays = _true_rays(SimpleNamespace(rig=rig), ds)
    np.testing.assert_allclose(rays["depths_m"], [0.3, 0.6, 2.0])
    assert rays["depth_m"] == rays["depths_m"][1]
    assert {"q", "o", "d", "v", "centre", "central"} <= set(rays)
    assert rays["o"].shape == rays["d"].shape == rays["v"].shape == (len(rays["q"]), 3)
    np.testing.assert_allclose(np.linalg.norm(rays["d"], axis=-1), 1.0)
    assert _true_rays(SimpleNamespace(rig=None), ds) is None


def test_metrics_say_which_depths():
    for name in ("ray_angle_depths_m", "ray_angle_by_depth_deg"):
        assert "median" in METRICS.get(name).doc or "ray_angle_depths_m" in METRICS.get(name).doc
