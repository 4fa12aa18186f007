"""omnibench-ba on synthetic observations from each camera model itself.

For every ``ba-<model>`` method: a 9x6 board of 0.04 m squares, 1024x768,
poses spread over the model's field of view (every corner of a view inside
the image and the domain), training views and held-out views. With exact
corners (sigma = 0) the method must recover its own model's parameters to
1e-3 relative; with sigma = 0.5 px per axis its held-out RMSE (Euclidean per
corner, intrinsics fixed, pose from solve_pose) must lie within 10 % of the
noise floor sigma * sqrt(2) = 0.71 px.

Two models are checked on what they can identify instead of their raw
parameters: ``pinhole-rational`` (its numerator and denominator trade off
along a flat valley; a ridge on the denominator keeps it finite and biases
it) and ``splined`` (a regularised
generic model: knots without corners are set by the regulariser, and the
affine part of the correction is a near-gauge with the core and the poses).
"""

from __future__ import annotations

import numpy as np
import pytest

from omnibench.errors import CalibrationFailed
from omnibench.methods import METHODS
from omnibench.methods.ba import BA_MODELS
from omnibench.methods.models import MODELS
from omnibench.methods.synthetic import example_observations

from board_views import heldout_rmse_px

NOISE_FLOOR_PX = 0.5 * np.sqrt(2.0)
# the models of the ba-<model> methods; each declares its calibration_example (true parameters, board angle,
# training views) in its own file
BA_TESTED = sorted(BA_MODELS)


def dataset(model: str, sigma_px: float):
    """``(params, poses, train, held)`` of the model's ``calibration_example``."""
    params, poses, train, held = example_observations(model, sigma_px)
    n_train = MODELS.get(model).calibration_example.training_views
    assert len(train.views) == n_train and len(held.views) >= 5, \
        f"{model}: {len(train.views)} training, {len(held.views)} held-out views"
    return params, poses, train, held


def test_every_ba_model_is_a_registered_method():
    assert set(BA_MODELS) <= set(MODELS.names())
    for model in BA_MODELS:
        m = METHODS.get(f"ba-{model}")
        assert m.model == model and m.name == f"ba-{model}" and m.min_views == 3


@pytest.mark.parametrize("model", BA_TESTED)
def test_recovers_own_model_from_exact_points(model):
    params, poses, train, held = dataset(model, 0.0)
    cal = METHODS.get(f"ba-{model}")().calibrate(train)
    assert cal.views_used == train.view_ids and cal.info["corners_excluded"] == 0
    for key in ("iterations", "final_cost", "seconds", "stages", "rmse_train_px"):
        assert key in cal.info
    est = cal.param_vector
    if model == "pinhole-rational":
        assert cal.info["rmse_train_px"] < 1e-2 and heldout_rmse_px(cal, held) < 1e-2
        np.testing.assert_allclose(est[:4], params[:4], rtol=1e-3)
    elif model == "splined":
        assert cal.info["rmse_train_px"] < 1e-2 and heldout_rmse_px(cal, held) < 0.05
    else:
        np.testing.assert_allclose(est, params, rtol=1e-3, atol=1e-12)
        assert cal.info["rmse_train_px"] < 1e-6
        for k, T in cal.T_cam_target.items():
            np.testing.assert_allclose(T, poses[k], atol=1e-6)


@pytest.mark.parametrize("model", BA_TESTED)
def test_heldout_rmse_at_the_noise_floor(model):
    _, _, train, held = dataset(model, 0.5)
    cal = METHODS.get(f"ba-{model}")().calibrate(train)
    rmse = heldout_rmse_px(cal, held)
    assert abs(rmse / NOISE_FLOOR_PX - 1.0) < 0.10, f"{model}: held-out RMSE {rmse:.4f} px"


def test_fixed_parameters_and_values_are_kept():
    params, _, train, _ = dataset("kannala-brandt", 0.5)
    cal = METHODS.get("ba-kannala-brandt")(fixed=("k3", "k4"), values={"k3": 0.0, "k4": 0.0}).calibrate(train)
    assert cal.params["k3"] == 0.0 and cal.params["k4"] == 0.0
    assert cal.info["fixed"] == ["k3", "k4"]
    cal = METHODS.get("ba-mei")().calibrate(dataset("mei", 0.5)[2])
    assert cal.params["s"] == 0.0


def test_huber_loss_resists_an_outlier():
    params, _, train, _ = dataset("eucm", 0.5)
    clean = METHODS.get("ba-eucm")().calibrate(train).param_vector
    train.views[3].image_points[7] += [40.0, -25.0]  # one corner 47 px off
    huber = METHODS.get("ba-eucm")().calibrate(train)
    linear = METHODS.get("ba-eucm")(loss="linear").calibrate(train)
    assert huber.info["loss"] == "huber" and linear.info["loss"] == "linear"
    d_huber = np.abs(huber.param_vector / clean - 1).max()
    d_linear = np.abs(linear.param_vector / clean - 1).max()
    assert d_huber < 0.2 * d_linear


def test_pinhole_model_on_wide_views_is_reposed_and_degrades():
    # UCM data past 90 degrees: from the UCM's poses a pinhole model would see
    # corners near 90 degrees at huge radii; views are re-posed with its own
    # bearings instead, and the fit is (expectedly) poor
    _, _, train, _ = dataset("ucm", 0.0)
    cal = METHODS.get("ba-pinhole-radtan")().calibrate(train)
    assert cal.info["views_reposed"] > 0
    assert cal.info["rmse_train_px"] > 1.0


def test_too_few_views_fail_with_a_reason():
    _, _, train, _ = dataset("ucm", 0.0)
    with pytest.raises(CalibrationFailed, match="need 3"):
        METHODS.get("ba-ucm")().calibrate(train.subset(train.view_ids[:2]))


def test_unknown_fixed_parameter_is_an_error():
    with pytest.raises(ValueError, match="not parameters"):
        METHODS.get("ba-ucm")(fixed=("k1",))
