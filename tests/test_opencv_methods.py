"""OpenCV adapters on exact synthetic observations with known parameters.

Mei data: xi = 0.94, fx = 280, 1024x768, a 9x6 board of 0.04 m squares seen
from poses spread over the field of view (corners out to about 110 degrees off
axis, all valid and inside the image). Kannala-Brandt data: the same board
with every corner under 80 degrees (cv2.fisheye cannot go past 90).
"""

from __future__ import annotations

import numpy as np
import pytest

from omnibench.conventions import transform_points
from omnibench.errors import CalibrationFailed
from omnibench.methods import METHODS
from omnibench.methods.models import MODELS
from omnibench.methods.synthetic import board_points, spread_poses, synthetic_observations

from board_views import heldout_rmse_px

SIZE = (1024, 768)
MEI_TRUE = np.array([280.0, 281.0, 515.0, 380.0, 0.94, 0.0, 0.0, 0.0, 0.0, 0.0])
KB_TRUE = np.array([300.0, 301.0, 515.0, 380.0, 0.02, -0.01, 0.002, -0.0005])
OPENCV_METHODS = ["opencv-omnidir", "opencv-omnidir-ucm", "opencv-fisheye"]


def max_off_axis_deg(poses, view):
    p = transform_points(poses[view.view], view.object_points)
    return float(np.degrees(np.arccos(p[:, 2] / np.linalg.norm(p, axis=1))).max())


@pytest.fixture(scope="module")
def mei_data():
    poses = spread_poses(40, np.radians(95.0), 0.35, board_points().mean(axis=0), seed=1)
    obs, kept = synthetic_observations("mei", MEI_TRUE, poses, SIZE)
    train_ids = kept[::3][:10]
    held_out = [k for k in kept if k not in train_ids]
    return obs.subset(train_ids), obs.subset(held_out), poses


@pytest.fixture(scope="module")
def kb_data():
    poses = spread_poses(60, np.radians(65.0), 0.35, board_points().mean(axis=0), seed=2)
    obs, kept = synthetic_observations("kannala-brandt", KB_TRUE, poses, SIZE)
    kept = [v.view for v in obs.views if max_off_axis_deg(poses, v) < 80.0]
    train_ids = kept[::4][:10]
    return obs.subset(train_ids), obs.subset([k for k in kept if k not in train_ids]), poses


@pytest.fixture(scope="module")
def ucm_calibration(mei_data):
    return METHODS.get("opencv-omnidir-ucm")().calibrate(mei_data[0])


@pytest.mark.parametrize("name", OPENCV_METHODS)
def test_method_interface(name):
    cls = METHODS.get(name)
    assert cls.name == name
    assert cls.model in MODELS
    assert cls.needs == ("planar_target",) and cls.min_views == 3
    assert isinstance(cls.description, str) and "\n" not in cls.description


def test_mei_data_is_wide(mei_data):
    train, held_out, poses = mei_data
    assert len(train.views) == 10 and all(len(v) == 54 for v in train.views)
    assert max(max_off_axis_deg(poses, v) for v in train.views) > 100.0


def test_ucm_recovers_unified_model(ucm_calibration, mei_data):
    train, _, poses = mei_data
    cal = ucm_calibration
    p = cal.params
    assert abs(p["xi"] - MEI_TRUE[4]) < 1e-3
    assert abs(p["fx"] / MEI_TRUE[0] - 1) < 1e-3 and abs(p["fy"] / MEI_TRUE[1] - 1) < 1e-3
    assert all(p[k] == 0.0 for k in ("k1", "k2", "p1", "p2", "s"))
    assert cal.info["rmse_train_px"] < 1e-3
    assert cal.info["opencv_rms_px"] < 1e-3
    assert cal.views_used == train.view_ids and set(cal.T_cam_target) == set(train.view_ids)
    for k, T in cal.T_cam_target.items():
        np.testing.assert_allclose(T, poses[k], atol=1e-6)


def test_ucm_heldout_pose(ucm_calibration, mei_data):
    _, held_out, poses = mei_data
    widest = max(held_out.views, key=lambda v: max_off_axis_deg(poses, v))
    assert max_off_axis_deg(poses, widest) > 100.0
    for view in (held_out.views[0], widest):
        assert heldout_rmse_px(ucm_calibration, [view]) < 1e-3


def test_omnidir_records_dropped_views(mei_data):
    train = mei_data[0].subset(mei_data[0].view_ids)
    v = train.views[2]
    # shuffled correspondences (reversing them would be the board turned by 180 degrees: consistent)
    shuffle = np.random.default_rng(0).permutation(len(v))
    scrambled = type(v)(view=99, object_points=v.object_points, image_points=v.image_points[shuffle],
                        point_ids=v.point_ids)
    train.views.insert(4, scrambled)
    cal = METHODS.get("opencv-omnidir-ucm")().calibrate(train)
    assert 99 not in cal.views_used and len(cal.views_used) == 10
    assert [d[0] for d in cal.info["views_dropped"]] == [99]
    assert abs(cal.params["xi"] - MEI_TRUE[4]) < 1e-3


def test_omnidir_too_few_views_fails(mei_data):
    with pytest.raises(CalibrationFailed, match="need 3"):
        METHODS.get("opencv-omnidir")().calibrate(mei_data[0].subset(mei_data[0].view_ids[:2]))


def test_omnidir_full_model_fits(mei_data):
    # k1 k2 free: xi, fx and k1 trade off along a flat valley (xi off by ~0.03,
    # fx by ~5 px at 3e-5 px RMS on this data), so only the fit is checked here.
    train, held_out, _ = mei_data
    cal = METHODS.get("opencv-omnidir")().calibrate(train)
    assert cal.info["rmse_train_px"] < 1e-3
    assert abs(cal.info["rmse_train_px"] - cal.info["opencv_rms_px"]) < 1e-6
    assert cal.params["s"] == 0.0
    assert heldout_rmse_px(cal, held_out.views[:1]) < 1e-2


def test_fisheye_recovers_kannala_brandt(kb_data):
    train, held_out, _ = kb_data
    cal = METHODS.get("opencv-fisheye")().calibrate(train)
    p = cal.params
    assert abs(p["fx"] / KB_TRUE[0] - 1) < 1e-3 and abs(p["fy"] / KB_TRUE[1] - 1) < 1e-3
    np.testing.assert_allclose([p[k] for k in ("k1", "k2", "k3", "k4")], KB_TRUE[4:], atol=1e-6)
    assert cal.info["rmse_train_px"] < 1e-3
    assert cal.views_used == train.view_ids
    assert heldout_rmse_px(cal, held_out.views[-1:]) < 1e-3


def test_fisheye_fails_past_90_degrees(mei_data):
    """cv2.fisheye cannot represent corners past 90 degrees: it raises, or the sanity gate fails its result."""
    from omnibench.bench.evaluate import evaluate

    train, held, _ = mei_data
    row = evaluate(METHODS.get("opencv-fisheye")(), train, held, {}, noise_px=0.0)
    assert row["status"] == "failed", row
    assert row["reason"].startswith("opencv-fisheye: every attempt failed") or (
        row["reason"].startswith("sanity gate: ") and "cannot represent rays past 90 degrees" in row["reason"])


def test_fisheye_wide_views_need_the_two_stage_start(kb_data):
    # corners from about 70 to 80 degrees off axis: the stock call fails (a
    # cv2.error in its initialisation, or a result whose corners leave the
    # model's domain); the equidistant-first start recovers the model
    _, _, poses = kb_data
    obs, _ = synthetic_observations("kannala-brandt", KB_TRUE, poses, SIZE)
    wide = [v.view for v in obs.views if 78.0 < max_off_axis_deg(poses, v) < 80.0]
    wide += [v.view for v in obs.views if 70.0 < max_off_axis_deg(poses, v) < 78.0][: 10 - len(wide)]
    cal = METHODS.get("opencv-fisheye")().calibrate(obs.subset(wide))
    assert cal.info["strategy"].startswith("two-stage")
    assert cal.info["attempts"].startswith("stock: ")
    assert abs(cal.params["fx"] / KB_TRUE[0] - 1) < 1e-3
    assert cal.info["rmse_train_px"] < 1e-3
