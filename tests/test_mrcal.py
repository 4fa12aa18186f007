"""mrcal as a peer, through its worker subprocess (Debian's python3-mrcal).

Skipped with the reason where ``/usr/bin/python3`` (or ``OMNIBENCH_MRCAL_PYTHON``)
cannot import mrcal; the reason itself is checked without mrcal.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from omnibench.errors import CalibrationFailed
from omnibench.methods import METHODS
from omnibench.methods import mrcal_peer
from omnibench.methods.models import MODELS

from board_views import heldout_rmse_px
from test_ba import dataset

MISSING = mrcal_peer.mrcal_missing()
needs_mrcal = pytest.mark.skipif(MISSING is not None, reason=f"mrcal unavailable: {MISSING}")


def _points(n, max_deg, seed):
    rng = np.random.default_rng(seed)
    theta = np.radians(rng.uniform(0.0, max_deg, n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    d = rng.uniform(0.5, 3.0, n)[:, None]
    return d * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)


@needs_mrcal
def test_splined_model_is_mrcals_splined_stereographic():
    cls = MODELS.get("splined")
    rng = np.random.default_rng(0)
    params = np.concatenate([[250.0, 252.0, 510.0, 385.0], 0.05 * rng.standard_normal(len(cls.param_names) - 4)])
    p = _points(400, 150.0, seed=1)  # inside the knot grid and past it (mrcal extrapolates there too)
    q_mrcal = mrcal_peer.mrcal_project(cls.mrcal_lensmodel(), params, p)
    q, ok = cls.project(params, p)
    assert ok.any() and not ok.all()
    np.testing.assert_allclose(q, q_mrcal, atol=1e-8)


@needs_mrcal
def test_pinhole_rational_is_mrcals_opencv8():
    params = np.array([450.0, 452.0, 515.0, 380.0, 0.1, 0.01, 1e-4, 2e-4, 0.001, 0.3, 0.02, 0.002])
    p = _points(200, 60.0, seed=2)
    q_mrcal = mrcal_peer.mrcal_project("LENSMODEL_OPENCV8", params, p)
    q, ok = MODELS.get("pinhole-rational").project(params, p)
    assert ok.all()
    np.testing.assert_allclose(q, q_mrcal, atol=1e-8)


@needs_mrcal
@pytest.mark.parametrize("method, model", [("mrcal-splined", "splined"), ("mrcal-opencv8", "pinhole-rational")])
def test_mrcal_calibrates_its_own_model(method, model):
    _, _, train, held = dataset(model, 0.5)
    cal = METHODS.get(method)().calibrate(train)
    assert cal.model == model and cal.views_used == train.view_ids
    assert abs(cal.info["rmse_train_px"] / (0.5 * np.sqrt(2)) - 1) < 0.1
    assert abs(heldout_rmse_px(cal, held) / (0.5 * np.sqrt(2)) - 1) < 0.1
    assert cal.info["lensmodel"].startswith("LENSMODEL_")


def test_missing_mrcal_is_a_reason(monkeypatch):
    # the venv's interpreter has no mrcal
    monkeypatch.setenv("OMNIBENCH_MRCAL_PYTHON", sys.executable)
    assert "cannot import mrcal" in METHODS.get("mrcal-splined")().skip({"planar_target": True})
    _, _, train, _ = dataset("splined", 0.0)
    with pytest.raises(CalibrationFailed, match="mrcal-splined: mrcal unavailable: .*cannot import mrcal"):
        METHODS.get("mrcal-splined")().calibrate(train)


def test_non_grid_target_is_a_reason():
    _, _, train, _ = dataset("pinhole-rational", 0.0)
    train.target, train.priors = {"kind": "points"}, {"planar_target": True}  # no grid_target prior
    with pytest.raises(CalibrationFailed, match="chessboard"):
        METHODS.get("mrcal-opencv8")().calibrate(train)


def test_splined_knots_match_the_lensmodel_string():
    cls = MODELS.get("splined")
    assert cls.mrcal_lensmodel() == "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=10_Ny=10_fov_x_deg=240"
    kx, ky = cls.knots()
    # mrcal.knots_for_splined_models gives +-4.45384493 at the ends for this model
    np.testing.assert_allclose([kx[0], kx[-1], ky[0]], [-4.45384493, 4.45384493, -4.45384493], atol=1e-8)
    assert len(cls.calibration_example.params) == len(cls.param_names)
