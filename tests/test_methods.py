"""Every registered method, parametrised over the METHODS registry, and the method base class.

Each method calibrates on exact synthetic observations of its own model: the
model's ``calibration_example`` (declared in ``methods/models/<model>.py``;
:func:`~omnibench.methods.synthetic.example_observations`), with the
parameters the method holds at 0 set to 0, only corners inside its
``max_angle_deg``, and a 3D target (a cube's corner) where it needs one. On
exact corners a method that fits its own model must reproduce them: training RMSE under ``TRAIN_RMSE_PX``, held-out RMSE (pose
from ``solve_pose``, intrinsics fixed) under ``HELDOUT_RMSE_PX``, and the
principal point and focal lengths of the truth. A method whose ``skip`` gives
a reason on these observations (a peer package not installed) is skipped
with that reason.
"""

from __future__ import annotations

import numpy as np
import pytest

from omnibench.errors import CalibrationFailed, ConfigError
from omnibench.methods import METHODS, Method
from omnibench.methods.base import build_method
from omnibench.methods.models import MODELS
from omnibench.methods.synthetic import example_observations

from board_views import heldout_rmse_px

TRAIN_RMSE_PX = 1e-2
HELDOUT_RMSE_PX = 5e-2
# methods that regularise even on exact corners, and the RMSE (px, training and held-out) that leaves:
# mrcal pulls the rational model's distortion towards 0 (as mrcal-calibrate-cameras does)
REGULARISED_RMSE_PX = {"mrcal-opencv8": 0.1}
# focal lengths and principal point: relative to the truth's focal length
CORE_RTOL = 1e-3
# models whose core (fx fy cx cy) is no identifiable quantity: a generic correction absorbs its affine part
CORE_GAUGE_MODELS = ("splined",)


def own_model_scene(method: Method):
    """Exact observations of the method's model as the method can use them (a 3D target where it needs one)."""
    return example_observations(method.model, 0.0, max_angle_deg=method.max_angle_deg, zero=method.fixed_at_zero,
                                corner_cube="3d_target" in method.needs)


@pytest.mark.parametrize("name", METHODS.names())
def test_method_declares_the_interface(name):
    cls = METHODS.get(name)
    assert issubclass(cls, Method), f"{name}: derive the class from omnibench.methods.base.Method"
    method = cls()  # every method runs with its defaults (external: the example calibrator)
    assert method.name == name
    assert method.model in MODELS
    assert method.description and "\n" not in method.description
    assert isinstance(method.needs, tuple) and all(isinstance(n, str) for n in method.needs)
    assert isinstance(method.min_views, int) and method.min_views >= 1
    assert isinstance(method.version, str) and isinstance(method.solver, str) and isinstance(method.criterion, str)
    assert set(method.fixed_at_zero) <= set(MODELS.get(method.model).param_names)


@pytest.mark.parametrize("name", METHODS.names())
def test_method_recovers_its_own_model(name):
    method = METHODS.get(name)()
    params, _, train, held = own_model_scene(method)
    reason = method.skip(train.priors)
    if reason:
        pytest.skip(f"{name}: {reason}")
    assert len(train.views) >= method.min_views and held.views, f"{name}: too few synthetic views"
    cal = method.calibrate(train)
    assert cal.method == name and cal.model == method.model
    assert set(cal.views_used) <= set(train.view_ids) and len(cal.views_used) >= method.min_views
    train_limit = REGULARISED_RMSE_PX.get(name, TRAIN_RMSE_PX)
    held_limit = REGULARISED_RMSE_PX.get(name, HELDOUT_RMSE_PX)
    assert cal.info["rmse_train_px"] < train_limit, f"{name}: training RMSE {cal.info['rmse_train_px']:.3g} px"
    assert cal.info["corners_outside_domain"] == 0
    rmse = heldout_rmse_px(cal, held)
    assert rmse < held_limit, f"{name}: held-out RMSE {rmse:.3g} px"
    if method.model not in CORE_GAUGE_MODELS:
        np.testing.assert_allclose(np.abs(cal.param_vector[:4]), params[:4], rtol=0, atol=CORE_RTOL * params[0],
                                   err_msg=f"{name}: fx fy cx cy")
    for p in method.fixed_at_zero:
        assert cal.params[p] == 0.0


# -- the base class --------------------------------------------------------------------
class _Minimal(Method):
    """The least a method declares."""

    name = "minimal"
    model = "ucm"
    description = "a test method: the truth, whatever the observations"

    def __init__(self, xi: float = 0.94):
        self.xi = xi

    def calibrate(self, observations):
        views, skipped = self.usable_views(observations, 6)
        truth = MODELS.get("ucm").calibration_example.params
        poses = {v.view: self.truth_poses[v.view] for v in views}
        return self.result(observations, (*truth[:4], self.xi), poses, {"views_dropped": skipped})


def test_base_defaults():
    m = _Minimal()
    assert m.needs == ("planar_target",) and m.min_views == 3
    assert (m.solver, m.criterion, m.version, m.max_angle_deg, m.fixed_at_zero) == ("", "", "1", None, ())
    assert m.code_identity() == ""
    with pytest.raises(NotImplementedError):
        Method().calibrate(None)


def test_skip_says_which_prior_is_missing():
    m = _Minimal()
    assert m.skip({"planar_target": True, "other": 1}) is None
    assert m.skip({}) == "needs planar_target, which this rig or target cannot supply"
    jt = METHODS.get("jeng-tsai-2008")()
    assert "mirror_shape" in jt.skip({"planar_target": True})
    assert "paraboloid" in jt.skip({"mirror_shape": {"kind": "paraboloid", "h": 0.02, "rim_radius": 0.03}})
    assert jt.skip({"mirror_shape": {"kind": "hyperboloid", "a": 0.02, "b": 0.02, "rim_radius": 0.03}}) is None


def test_from_table_passes_options_and_lists_the_valid_ones():
    assert build_method(_Minimal, {"name": "m", "kind": "minimal", "xi": 0.5}).xi == 0.5
    with pytest.raises(ConfigError, match="no option 'zeta'; valid: xi"):
        build_method(_Minimal, {"kind": "minimal", "zeta": 1})


def test_prologue_and_epilogue():
    params, poses, train, _ = example_observations("ucm")
    m = _Minimal()
    m.truth_poses = poses
    cal = m.calibrate(train)
    assert cal.method == "minimal" and cal.views_used == train.view_ids
    np.testing.assert_allclose(cal.param_vector, params)
    assert cal.info["rmse_train_px"] < 1e-9 and cal.info["corners_outside_domain"] == 0
    m.xi = 0.9  # a wrong model: the epilogue's RMSE says so
    assert m.calibrate(train).info["rmse_train_px"] > 1.0
    with pytest.raises(CalibrationFailed, match="minimal: 2 usable views, need 3"):
        m.calibrate(train.subset(train.view_ids[:2]))
    with pytest.raises(CalibrationFailed, match="minimal: 0 usable views"):
        m.usable_views(train, 1000)
