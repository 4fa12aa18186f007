"""Puig et al. 2011: the lifted 6x10 P_cata of a 3D target, the IAC, the decomposition, the method.

Datasets are points-only corner cubes (three chessboards) seen by the central
paracatadioptric and hyperbolic rigs, whose unified model is exact. Through a
mirror the image is reversed: with a 3D target the model that fits with a
proper pose has ``fx < 0`` (``|fx|`` is the equivalent model's), and its camera
frame is the rig frame turned by 180 degrees about y.
"""

from __future__ import annotations

import numpy as np
import pytest

from omnibench.conventions import transform_points
from omnibench.dataset import load_dataset
from omnibench.errors import CalibrationFailed
from omnibench.methods import METHODS
from omnibench.methods.gasparini_2009 import calibration_matrix, image_normaliser
from omnibench.methods.lifted import lift_matrix, lift_points
from omnibench.methods.puig_2011 import (cata_projection_matrix, decompose, iac_from_isotropic_directions,
                                         pose_from_G, quadric_ratio)
from omnibench.so3 import skew
from omnibench.observations import Observations, ViewObservation
from omnibench.observe import observe, target_priors
from omnibench.renderers.render import render_dataset
from omnibench.renderers.rigs import RIGS
from omnibench.renderers.targets import load_target

CUBE = {"kind": "corner-cube", "inner_corners": [5, 5], "square_m": 0.04}
BOARD = {"kind": "chessboard", "inner_corners": [9, 6], "square_m": 0.04}
# the unified model's frame with fx < 0 from the rig (mirror) frame: a rotation by pi about y
TURN = np.diag([-1.0, 1.0, -1.0, 1.0])


def _dataset(tmp_path_factory, kind, target, n_views, seed):
    root = tmp_path_factory.mktemp(f"puig-{kind}")
    rig = RIGS.get(kind)({})
    return load_dataset(render_dataset(rig, load_target(target), n_views, seed, root / "ds", images=False))


@pytest.fixture(scope="module")
def para(tmp_path_factory):
    return _dataset(tmp_path_factory, "paracatadioptric", CUBE, 8, seed=3)


@pytest.fixture(scope="module")
def hyper(tmp_path_factory):
    return _dataset(tmp_path_factory, "hypercatadioptric", CUBE, 4, seed=4)


def truth(ds):
    """The unified model that fits a 3D target through the mirror: ``(-fx, fy, cx, cy, xi)``."""
    u = ds.equivalent["ucm"]
    return np.array([-u["fx"], u["fy"], u["cx"], u["cy"], u["xi"]])


def true_P(ds, view):
    fx, fy, cx, cy, xi = truth(ds)
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    X_xi = np.eye(6)
    X_xi[5] = [-xi**2, 0.0, -xi**2, 0.0, 0.0, 1.0 - xi**2]
    P = lift_matrix(K) @ X_xi @ lift_matrix((TURN @ ds.views[view].T_rig_target)[:3])
    return P / np.linalg.norm(P)


# -- the prior ------------------------------------------------------------------------
def test_target_priors_from_the_points():
    assert target_priors(load_target(CUBE).points) == {"3d_target": True}
    assert target_priors(load_target(BOARD).points) == {"planar_target": True,
                                                        "grid_target": {"cols": 9, "rows": 6, "spacing_m": 0.04}}
    assert target_priors(load_target({"kind": "aprilgrid"}).points) == {"planar_target": True}  # tags != gaps
    tilted = load_target(BOARD).points @ np.array([[1.0, 0, 0], [0, 0.6, 0.8], [0, -0.8, 0.6]]).T + 0.3
    assert target_priors(tilted) == {"planar_target": True}  # any plane, not only z = 0


def test_planar_board_is_skipped_with_a_reason(tmp_path_factory):
    ds = _dataset(tmp_path_factory, "paracatadioptric", BOARD, 2, seed=1)
    obs = observe(ds, "points")
    cls = METHODS.get("puig-2011-dlt")
    assert cls.needs == ("3d_target",) and "3d_target" not in obs.priors and obs.priors["planar_target"]
    assert [n for n in cls.needs if n not in obs.priors] == ["3d_target"]  # the runner's skip rule
    with pytest.raises(CalibrationFailed, match="3D target"):  # called anyway: a reason, not garbage
        cls().calibrate(obs)


# -- P_cata, the IAC, the decomposition ------------------------------------------------
@pytest.mark.parametrize("which", ["para", "hyper"])
def test_dlt_annihilates_exact_points_and_is_the_true_P_cata(which, request):
    ds = request.getfixturevalue(which)
    obs = observe(ds, "points")
    assert obs.priors.get("3d_target") is True
    for v in obs.views[:3]:
        assert quadric_ratio(v.object_points) > 1e-3  # three planes: not on one quadric
        P, ratio = cata_projection_matrix(v.object_points, v.image_points)
        assert ratio < 1e-2  # the null vector is well separated (roundoff of the normal matrix)
        q = np.concatenate([v.image_points, np.ones((len(v), 1))], axis=1)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        X = np.concatenate([v.object_points, np.ones((len(v), 1))], axis=1)
        conics = lift_points(X) @ P.T  # v_sym(Omega) per point
        residual = np.einsum("nij,nj->ni", lift_matrix(skew(q)), conics)
        assert np.abs(residual).max() < 1e-7 * np.abs(conics).max()
        Pt = true_P(ds, v.view)
        assert min(np.abs(P - Pt).max(), np.abs(P + Pt).max()) < 1e-5


def test_one_view_gives_K_xi_and_the_pose(hyper):
    obs = observe(hyper, "points")
    fx, fy, cx, cy, xi = truth(hyper)
    N = image_normaliser(obs.image_size)
    v = obs.views[0]
    P, _ = cata_projection_matrix(v.object_points, v.image_points @ N[:2, :2].T + N[:2, 2])
    K_n = calibration_matrix(iac_from_isotropic_directions([P]))
    K = np.linalg.inv(N) @ K_n
    K /= K[2, 2]
    # omega cannot tell the sign of fx: Cholesky gives |fx|
    np.testing.assert_allclose(K, [[-fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], rtol=1e-6, atol=1e-4)
    G, xi2 = decompose(P, K_n)
    assert np.sqrt(xi2) == pytest.approx(xi, rel=1e-5)
    # with K (fx > 0) the proper reading is the antipodal one: -F [R t] of the true pose
    T = pose_from_G(G)
    T_true = TURN @ hyper.views[v.view].T_rig_target
    np.testing.assert_allclose(np.diag([1.0, -1.0, -1.0, 1.0]) @ T, T_true, atol=1e-5)


# -- the method ----------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["para", "hyper"])
def test_exact_points_recover_the_model(which, request):
    ds = request.getfixturevalue(which)
    obs = observe(ds, "points")
    lin = METHODS.get("puig-2011-dlt")(refine=False).calibrate(obs)
    np.testing.assert_allclose(lin.param_vector, truth(ds), rtol=1e-5)
    cal = METHODS.get("puig-2011-dlt")().calibrate(obs)
    assert cal.model == "ucm" and cal.info["mirror_reversed"] is True
    np.testing.assert_allclose(cal.param_vector, truth(ds), rtol=1e-8)
    assert cal.info["rmse_train_px"] < 1e-8
    for v in obs.views:
        np.testing.assert_allclose(cal.T_cam_target[v.view], TURN @ ds.views[v.view].T_rig_target, atol=1e-8)
    held = cal.solve_pose(obs.views[0])  # a held-out cube view poses with the intrinsics fixed
    q, ok = cal.project_view(held, obs.views[0].object_points)
    assert ok.all() and np.abs(q - obs.views[0].image_points).max() < 1e-6


def _faces(obs, target):
    """Each cube view as three planar views (face coordinates, z = 0): data a planar method can use."""
    n = target.cols * target.rows
    views = []
    for v in obs.views:
        for k in range(3):
            m = v.point_ids // n == k
            local = transform_points(np.linalg.inv(target._face_T(k)), v.object_points[m])
            local[:, 2] = 0.0
            views.append(ViewObservation(3 * v.view + k, local, v.image_points[m], v.point_ids[m]))
    return Observations(image_size=obs.image_size, views=views, target={"kind": "chessboard"})


def _heldout_rmse(cal, obs):
    sq = [np.sum((cal.project_view(cal.solve_pose(v), v.object_points)[0] - v.image_points) ** 2, axis=1)
          for v in obs.views]
    return float(np.sqrt(np.mean(np.concatenate(sq))))


def test_noisy_heldout_matches_ba_ucm_on_the_same_corners(para):
    obs = observe(para, "points", sigma_px=0.5, seed=9)
    train, held = obs.subset(obs.view_ids[:6]), obs.subset(obs.view_ids[6:])
    target = load_target(CUBE)
    ours = METHODS.get("puig-2011-dlt")().calibrate(train)
    # ba-ucm cannot pose a 3D target through a mirror (fx > 0): it gets each face as a board
    ref = METHODS.get("ba-ucm")().calibrate(_faces(train, target))
    e_ours, e_ref = _heldout_rmse(ours, _faces(held, target)), _heldout_rmse(ref, _faces(held, target))
    assert 0.5 < e_ours < 1.2 * e_ref
    p, t = ours.param_vector, truth(para)
    assert np.abs(p / t - 1).max() < 0.02


def test_small_noise_falls_back_to_the_focal_scan(para):
    # 0.01 px already makes this target's closed form useless (an indefinite IAC or a far start)
    obs = observe(para, "points", sigma_px=0.01, seed=2)
    cal = METHODS.get("puig-2011-dlt")().calibrate(obs)
    assert cal.info["start"] == "focal scan"
    np.testing.assert_allclose(cal.param_vector, truth(para), rtol=1e-3)
    assert cal.info["rmse_train_px"] < 0.02
