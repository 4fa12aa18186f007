"""Scaramuzza's Taylor model (``scaramuzza``) and OCamCalib's calibration (``scaramuzza-2006``).

Exact rig: the central paracatadioptric rig is the unified model with
``xi = 1``, whose ray is ``(m, (1 - |m_u|^2) / 2)``: exactly the Taylor model
with ``f = f_u / 2``, ``a2 = -1/4`` and every other coefficient 0.
"""

from __future__ import annotations

import numpy as np
import pytest

import test_models as generic
from omnibench.conventions import transform_points
from omnibench.methods import METHODS
from omnibench.methods.models import MODELS
from omnibench.methods.scaramuzza_2006 import _Stacked, linear_fit
from omnibench.methods.synthetic import board_points, spread_poses, synthetic_observations

SIZE = (1024, 768)
MODEL = MODELS.get("scaramuzza")
TRUE = np.array([300.0, 302.0, 515.0, 380.0, -0.3, 0.02, -0.01, 0.0, 0.0])

# the model's declared examples (methods/models/scaramuzza.py): (id, params, valid out to, invalid from (deg))
CASES = [(cid, list(e.params), e.valid_to_deg, e.invalid_from_deg) for cid, e in MODEL.examples.items()]


def test_cases_domains():
    # the cases' domain limits, as the model computes them
    assert np.degrees(MODEL.theta_max(np.array(CASES[0][1][4:]))) == pytest.approx(57.69, abs=0.01)
    assert MODEL.theta_max(np.array(CASES[1][1][4:])) == np.pi
    assert np.degrees(MODEL.theta_max(np.array(CASES[2][1][4:]))) == pytest.approx(111.28, abs=0.01)


@pytest.mark.parametrize("check", ["test_round_trip_directions", "test_round_trip_pixels",
                                   "test_outside_domain_is_invalid", "test_optical_axis_lands_on_principal_point",
                                   "test_jacobians_match_finite_differences"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: c[0])
def test_generic_model_checks(check, case):
    _, params, valid_deg, invalid_deg = case
    getattr(generic, check)("scaramuzza", np.array(params), valid_deg, invalid_deg)


def test_worked_example():
    # a2 = -0.25 only: g(rho) = 1 - rho^2 / 4. The point (3, 0, 4) is at theta = atan2(3, 4);
    # rho / g(rho) = 3 / 4 -> 3 rho^2 + 16 rho - 12 = 0 -> rho = (-16 + sqrt(400)) / 6 = 2 / 3
    params = np.array([300.0, 310.0, 500.0, 400.0, -0.25, 0.0, 0.0, 0.0, 0.0])
    q, ok = MODEL.project(params, np.array([3.0, 0.0, 4.0]))
    assert ok
    np.testing.assert_allclose(q, [500.0 + 300.0 * 2.0 / 3.0, 400.0], atol=1e-10)
    v, ok = MODEL.unproject(params, q)
    np.testing.assert_allclose(v, [0.6, 0.0, 0.8], atol=1e-12)


def test_high_degree_jacobian_with_small_steps():
    # the a_k columns at large rho need smaller steps than the generic check's
    params = np.array([250.0, 252.0, 512.0, 384.0, -0.2, 0.003, -0.004, 0.0005, -0.0001])
    p = generic._random_points(100, 150.0, seed=3)
    _, _, d_q_d_params, ok = MODEL.project_jac(params, p)
    assert ok.all()
    h = 1e-7
    num = np.stack([(MODEL.project(params + h * e, p)[0] - MODEL.project(params - h * e, p)[0]) / (2 * h)
                    for e in np.eye(len(params))], axis=-1)
    scale = np.abs(num).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(d_q_d_params / scale, num / scale, atol=2e-6)


def test_from_ucm_matches_the_unified_model():
    ucm = MODELS.get("ucm")
    u = np.array([280.0, 281.0, 515.0, 380.0, 0.94])
    params = MODEL.from_ucm(*u)
    p = generic.directions(80.0, n_theta=20)
    q, ok = MODEL.project(params, p)
    assert ok.all()
    assert np.abs(q - ucm.project(u, p)[0]).max() < 1.0  # px, a degree-4 fit out to 100 deg
    # xi = 1: the UCM is the polynomial 1 - rho^2 / 4, exactly
    exact = MODEL.from_ucm(240.0, 240.0, 511.5, 383.5, 1.0)
    np.testing.assert_allclose(exact, [120.0, 120.0, 511.5, 383.5, -0.25, 0.0, 0.0, 0.0, 0.0], atol=1e-12)


@pytest.fixture(scope="module")
def exact_views():
    poses = spread_poses(40, np.radians(95.0), 0.35, board_points().mean(axis=0), seed=1)
    obs, kept = synthetic_observations("scaramuzza", TRUE, poses, SIZE)
    return obs.subset(kept[:12]), poses


def test_linear_steps_are_exact_at_the_true_centre(exact_views):
    obs, poses = exact_views
    square = TRUE.copy()
    square[1] = square[0]  # steps 1-2 assume square pixels
    obs2, _ = synthetic_observations("scaramuzza", square, poses, SIZE)
    views = obs2.subset(obs.view_ids).views
    scale = 0.5 * np.hypot(*SIZE)
    poly, est = linear_fit(_Stacked(views), square[2:4], scale, 4)
    f = scale * poly[0]
    assert f == pytest.approx(300.0, rel=1e-9)
    np.testing.assert_allclose([poly[1] * poly[0], poly[2] * poly[0] ** 2, poly[3] * poly[0] ** 3],
                               square[4:7], atol=1e-9)
    for v, T in zip(views, est):
        np.testing.assert_allclose(T, poses[v.view], atol=1e-9)


def test_recovers_exact_synthetic_model(exact_views):
    obs, _ = exact_views
    cal = METHODS.get("scaramuzza-2006")().calibrate(obs)
    np.testing.assert_allclose(cal.param_vector, TRUE, rtol=1e-6, atol=1e-9)
    assert cal.info["rmse_train_px"] < 1e-6


def _para_central(n_views, seed):
    """The central paracatadioptric rig and exact corners of its board views."""
    from board_views import board_observations
    from omnibench.renderers.rigs import RIGS

    rig = RIGS.get("paracatadioptric")({})
    return rig, board_observations(rig, n_views, seed)[0]


def test_recovers_the_central_paracatadioptric_rig():
    rig, obs = _para_central(12, seed=5)
    u = rig.equivalent()["ucm"]
    expected = np.array([u["fx"] / 2, u["fy"] / 2, u["cx"], u["cy"], -0.25, 0.0, 0.0, 0.0, 0.0])
    cal = METHODS.get("scaramuzza-2006")().calibrate(obs)
    assert cal.info["rmse_train_px"] < 1e-3
    np.testing.assert_allclose(cal.param_vector[:5], expected[:5], rtol=1e-3)
    np.testing.assert_allclose(cal.param_vector[5:], 0.0, atol=1e-6)


def test_noisy_heldout_near_the_noise_floor():
    # sigma = 0.5 px: the held-out RMSE of an exact model is about 0.71 px
    _, obs = _para_central(16, seed=6)
    rng = np.random.default_rng(2)
    for v in obs.views:
        v.image_points = v.image_points + 0.5 * rng.standard_normal(v.image_points.shape)
    train, held = obs.subset(obs.view_ids[:10]), obs.subset(obs.view_ids[10:])
    cal = METHODS.get("scaramuzza-2006")().calibrate(train)
    sq = []
    for v in held.views:
        q, ok = cal.project_view(cal.solve_pose(v), v.object_points)
        assert ok.all()
        sq.append(np.sum((q - v.image_points) ** 2, axis=1))
    assert np.sqrt(np.mean(np.concatenate(sq))) < 0.71 * 1.2


def test_method_interface_and_degree():
    cls = METHODS.get("scaramuzza-2006")
    assert cls.model == "scaramuzza" and cls.needs == ("planar_target",) and cls.min_views == 3
    with pytest.raises(ValueError):
        cls(degree=7)
    obs, _ = synthetic_observations("scaramuzza", TRUE, spread_poses(12, np.radians(80.0), 0.35,
                                                                     board_points().mean(axis=0), seed=4), SIZE)
    cal = cls(degree=2).calibrate(obs)
    assert cal.params["a3"] == 0.0 and cal.params["a4"] == 0.0  # terms above the degree stay 0
    for v in obs.views[:2]:
        q, ok = cal.project(transform_points(cal.T_cam_target[v.view], v.object_points))
        assert ok.all()
