"""Pinhole models: ``opencv-pinhole`` (cv2.calibrateCamera, rational model) and the
``ba-pinhole-*`` methods, on narrow data (corners within about 45 degrees of
the axis) and on wide data, where a pinhole model has to fail or degrade.
"""

from __future__ import annotations

import numpy as np
import pytest

from omnibench.errors import CalibrationFailed
from omnibench.methods import METHODS

from board_views import heldout_rmse_px
from test_ba import NOISE_FLOOR_PX, dataset


def test_opencv_pinhole_interface():
    cls = METHODS.get("opencv-pinhole")
    assert cls.model == "pinhole-rational" and cls.min_views == 3 and cls.needs == ("planar_target",)


def test_opencv_pinhole_fits_rational_data():
    params, poses, train, held = dataset("pinhole-rational", 0.0)
    cal = METHODS.get("opencv-pinhole")().calibrate(train)
    assert cal.info["rmse_train_px"] < 1e-3 and heldout_rmse_px(cal, held) < 1e-3
    np.testing.assert_allclose(cal.param_vector[:4], params[:4], rtol=1e-4)
    assert cal.views_used == train.view_ids and cal.info["corners_outside_domain"] == 0


@pytest.mark.parametrize("method", ["opencv-pinhole", "ba-pinhole-rational", "ba-pinhole-radtan"])
def test_pinhole_methods_reach_the_noise_floor_on_radtan_data(method):
    _, _, train, held = dataset("pinhole-radtan", 0.5)
    cal = METHODS.get(method)().calibrate(train)
    assert abs(heldout_rmse_px(cal, held) / NOISE_FLOOR_PX - 1) < 0.1


def test_opencv_pinhole_degrades_past_90_degrees():
    # UCM data with corners out to 102 degrees: a failure with a reason, or a poor fit
    _, _, train, _ = dataset("ucm", 0.0)
    try:
        cal = METHODS.get("opencv-pinhole")().calibrate(train)
    except CalibrationFailed as e:
        assert e.reason.startswith("opencv-pinhole")
        return
    assert cal.info["rmse_train_px"] > 1.0
