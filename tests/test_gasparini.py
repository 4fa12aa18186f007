"""Gasparini, Sturm and Barreto 2009: lifted coordinates, H_cata, the IAC, the decomposition, the cascade.

Exact rigs: the central hyperbolic and paracatadioptric rigs are unified models
(``equivalent()["ucm"]``), so every stage must be exact on their points.
"""

from __future__ import annotations

import numpy as np
import pytest

import test_models as generic
from omnibench.methods import METHODS
from omnibench.methods.gasparini_2009 import (
    calibration_matrix, catadioptric_homography, decompose, iac_from_circular_points, iac_from_null_space,
    image_normaliser, pose_from_G)
from omnibench.methods.lifted import lift_matrix, lift_points, un_v_sym
from omnibench.methods.models import MODELS
from omnibench.renderers.rigs import RIGS
from omnibench.so3 import skew

from board_views import board_observations, heldout_rmse_px

MODEL = MODELS.get("ucm-tilt-brown")


def rig_observations(kind, spec, n_views, seed, sigma=0.0):
    """The rig ``kind`` built from ``spec``, exact (or noisy) corners of its board views, the true poses."""
    rig = RIGS.get(kind)(spec)
    return (rig, *board_observations(rig, n_views, seed, sigma))


def ucm_truth(rig):
    u = rig.equivalent()["ucm"]
    return np.array([u["fx"], u["fy"], u["cx"], u["cy"], u["xi"]])


@pytest.fixture(scope="module")
def hyper():
    return rig_observations("hypercatadioptric", {}, 10, seed=3)


@pytest.fixture(scope="module")
def para():
    return rig_observations("paracatadioptric", {}, 10, seed=4)


# -- the model ----------------------------------------------------------------------
CASES = [
    ("ucm", [280.0, 281.0, 515.0, 380.0, 0.94, 0, 0, 0, 0, 0, 0, 0], 150.0, 161.0),
    ("dist", [280.0, 281.0, 515.0, 380.0, 0.9, 0, 0, -0.05, 0.01, 1e-4, 2e-4, -1e-4], 145.0, 156.0),
    ("xi1.8", [400.0, 400.0, 512.0, 384.0, 1.8, 0, 0, 0, 0, 0, 0, 0], 120.0, 126.0),
]
CHECKS = ["test_round_trip_directions", "test_round_trip_pixels", "test_outside_domain_is_invalid",
          "test_optical_axis_lands_on_principal_point", "test_jacobians_match_finite_differences"]


@pytest.mark.parametrize("check", CHECKS)
@pytest.mark.parametrize("case", CASES, ids=lambda c: c[0])
def test_generic_model_checks(check, case):
    _, params, valid_deg, invalid_deg = case
    getattr(generic, check)("ucm-tilt-brown", np.array(params), valid_deg, invalid_deg)


def test_tilted_model_round_trip_and_jacobians():
    # the tilt moves the axis off (cx, cy), so it is not in the generic cases
    params = np.array([280.0, 281.0, 515.0, 380.0, 0.9, 0.03, -0.02, -0.05, 0.01, 0.0, 2e-4, -1e-4])
    generic.test_round_trip_directions("ucm-tilt-brown", params, 130.0, None)
    generic.test_round_trip_pixels("ucm-tilt-brown", params, 130.0, None)
    generic.test_jacobians_match_finite_differences("ucm-tilt-brown", params, 130.0, None)


def test_model_equals_mei_without_tilt():
    p = generic._random_points(200, 140.0, seed=5)
    mei = np.array([280.0, 281.0, 515.0, 380.0, 0.9, -0.05, 0.01, 2e-4, -1e-4, 0.0])
    ours = np.array([280.0, 281.0, 515.0, 380.0, 0.9, 0.0, 0.0, -0.05, 0.01, 0.0, 2e-4, -1e-4])
    np.testing.assert_allclose(MODEL.project(ours, p)[0], MODELS.get("mei").project(mei, p)[0], atol=1e-9)


# -- lifted coordinates and H_cata ---------------------------------------------------
def test_lifting_is_multiplicative():
    rng = np.random.default_rng(0)
    A, B, q = rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), rng.normal(size=3)
    np.testing.assert_allclose(lift_points(A @ q), lift_matrix(A) @ lift_points(q), atol=1e-12)
    np.testing.assert_allclose(lift_matrix(A @ B), lift_matrix(A) @ lift_matrix(B), atol=1e-12)
    T = rng.normal(size=(3, 4))  # rectangular: 3x4 -> 6x10
    Q = rng.normal(size=4)
    assert lift_matrix(T).shape == (6, 10)
    np.testing.assert_allclose(lift_points(T @ Q), lift_matrix(T) @ lift_points(Q), atol=1e-12)


def _true_H(K, xi, T):
    """``K_hat X_xi G_hat`` (eq. 5) for the board pose ``T``."""
    X_xi = np.eye(6)
    X_xi[5] = [-xi**2, 0.0, -xi**2, 0.0, 0.0, 1.0 - xi**2]
    G = np.stack([T[:3, 0], T[:3, 1], T[:3, 3]], axis=1)
    H = lift_matrix(K) @ X_xi @ lift_matrix(G)
    return H / np.linalg.norm(H)


def _ucm_frame_poses(rig, poses):
    """Board poses in the unified model's frame (the mirror frame with z reversed)."""
    flip = np.diag([1.0, 1.0, -1.0, 1.0])
    return [flip @ T @ flip for T in poses]  # the right flip keeps a rotation; the board is planar


def test_catadioptric_homography_is_exact(hyper):
    rig, obs, poses = hyper
    fx, fy, cx, cy, xi = ucm_truth(rig)
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    for v, T in list(zip(obs.views, _ucm_frame_poses(rig, poses)))[:3]:
        H, _ = catadioptric_homography(v.object_points[:, :2], v.image_points)
        H_true = _true_H(K, xi, T)
        # (raw pixels: lifted entries span 1e-7..1; the normal matrix of the DLT costs digits)
        assert min(np.abs(H - H_true).max(), np.abs(H + H_true).max()) < 1e-4
        # every corner is a generator of its conic: [q]x Omega [q]x = 0
        q = np.concatenate([v.image_points, np.ones((len(v), 1))], axis=1)
        x = np.concatenate([v.object_points[:, :2], np.ones((len(v), 1))], axis=1)
        Omega = un_v_sym(lift_points(x) @ H.T, 3)
        S = skew(q / np.linalg.norm(q, axis=1, keepdims=True))
        assert np.abs(S @ Omega @ S).max() < 1e-6 * np.abs(Omega).max()


def test_iac_decomposition_and_pose_are_exact(hyper):
    rig, obs, poses = hyper
    fx, fy, cx, cy, xi = ucm_truth(rig)
    N = image_normaliser(obs.image_size)
    Hs = [catadioptric_homography(v.object_points[:, :2], v.image_points @ N[:2, :2].T + N[:2, 2])[0]
          for v in obs.views]
    K_n = calibration_matrix(iac_from_circular_points(Hs))
    K = np.linalg.inv(N) @ K_n
    K /= K[2, 2]
    np.testing.assert_allclose(K, [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], rtol=1e-6, atol=1e-4)
    for H, T in list(zip(Hs, _ucm_frame_poses(rig, poses)))[:3]:
        G, xi2 = decompose(H, K_n)
        assert np.sqrt(xi2) == pytest.approx(xi, rel=1e-4)
        T_est = pose_from_G(G)  # up to the antipode (-r1, -r2, -t)
        T_neg = T_est @ np.diag([-1.0, -1.0, 1.0, 1.0])
        T_neg[:3, 3] = -T_est[:3, 3]
        assert min(np.abs(T_est - T).max(), np.abs(T_neg - T).max()) < 1e-4


def test_paracatadioptric_iac_from_one_view(para):
    rig, obs, _ = para
    fx, fy, cx, cy, xi = ucm_truth(rig)
    assert xi == 1.0
    v = obs.views[0]
    N = image_normaliser(obs.image_size)
    H, _ = catadioptric_homography(v.object_points[:, :2], v.image_points @ N[:2, :2].T + N[:2, 2])
    assert np.linalg.svd(H, compute_uv=False)[-1] < 1e-6  # rank 5 (sec. 5)
    K = np.linalg.inv(N) @ calibration_matrix(iac_from_null_space([H]))
    np.testing.assert_allclose((K / K[2, 2])[[0, 1, 0, 1], [0, 1, 2, 2]], [fx, fy, cx, cy], rtol=1e-4)


# -- the methods ----------------------------------------------------------------------
def test_linear_method_on_the_central_hyperbolic_rig(hyper):
    rig, obs, _ = hyper
    cal = METHODS.get("gasparini-2009-linear")().calibrate(obs)
    assert cal.model == "ucm"
    np.testing.assert_allclose(cal.param_vector, ucm_truth(rig), rtol=1e-5)
    assert cal.info["rmse_train_px"] < 1e-3


@pytest.mark.parametrize("which", ["hyper", "para"])
def test_refined_method_is_exact(which, request):
    rig, obs, _ = request.getfixturevalue(which)
    cal = METHODS.get("gasparini-2009")().calibrate(obs)
    assert cal.model == "ucm-tilt-brown"
    np.testing.assert_allclose(cal.param_vector[:5], ucm_truth(rig), rtol=1e-6)
    np.testing.assert_allclose(cal.param_vector[5:], 0.0, atol=1e-7)
    assert cal.info["rmse_train_px"] < 1e-6
    assert "fixed at 0" in cal.info["distortion"]


def test_single_paracatadioptric_image(para):
    rig, obs, _ = para
    one = obs.subset([obs.view_ids[1]])
    cal = METHODS.get("gasparini-2009")(iac="para-null-space").calibrate(one)
    np.testing.assert_allclose(cal.param_vector[:5], ucm_truth(rig), rtol=1e-6)


def test_free_distortion_stays_exact(para):
    rig, obs, _ = para
    cal = METHODS.get("gasparini-2009")(distortion=True).calibrate(obs)
    assert cal.info["rmse_train_px"] < 1e-4
    assert cal.info["distortion"] == "free"


def test_noisy_heldout_matches_opencv_omnidir():
    rig, obs, _ = rig_observations("paracatadioptric", {}, 16, seed=6, sigma=0.5)
    train, held = obs.subset(obs.view_ids[:11]), obs.subset(obs.view_ids[11:])
    ours = heldout_rmse_px(METHODS.get("gasparini-2009")().calibrate(train), held)
    opencv = heldout_rmse_px(METHODS.get("opencv-omnidir")().calibrate(train), held)
    assert ours < 1.2 * opencv


def test_method_interface():
    lin, full = METHODS.get("gasparini-2009-linear"), METHODS.get("gasparini-2009")
    assert lin.needs == ("planar_target",) and full.needs == ("planar_target",) and lin.min_views == 3
    assert lin(iac="para-null-space").min_views == 1
    with pytest.raises(ValueError, match="iac must be one of"):
        lin(iac="nonsense")
