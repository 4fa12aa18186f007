"""Jeng and Tsai 2008: the non-central hyperbolic model, the paper's back-projection, the method, unwarping.

Ground truth is the ``hypercatadioptric`` rig itself: its ``project`` (the
reflection law solved by the rig) and ``trace`` (its ray tracing). The
model's frame is the rig's mirror frame with z reversed.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import test_models as generic
from omnibench.bench.unwarp_views import side_view, top_view, unwarp
from omnibench.conventions import transform_points
from omnibench.errors import CalibrationFailed
from omnibench.methods import METHODS, Calibration
from omnibench.methods.jeng_tsai.back_projection import back_project_paper
from omnibench.methods.models import MODELS
from omnibench.observations import Observations
from omnibench.renderers.poses import PoseSampler
from omnibench.renderers.rigs import RIGS
from omnibench.renderers.targets import Chessboard

from board_views import board_observations, heldout_rmse_px

MODEL = MODELS.get("hyperbolic-noncentral")
FLIP = np.array([1.0, 1.0, -1.0])
HYPER = RIGS.get("hypercatadioptric")
EXAMPLES = list(HYPER.examples)


def rig_params(rig) -> np.ndarray:
    """The model's parameters that are exactly the rig."""
    s = rig.spec
    cam, mis = s["camera"], s["misalignment"]
    return np.array([cam["fx"], cam["fy"], cam["cx"], cam["cy"], 0.0, s["a"], s["b"], s["rim_radius"],
                     *mis["rotation"], *mis["translation"]])


def rig_views(rig, n_views, seed, sigma=0.0):
    """Exact (or noisy) board views of ``rig`` carrying its priors (the mirror shape), and the true poses."""
    return board_observations(rig, n_views, seed, sigma, with_priors=True)


def board_points(rig, n_views=4, seed=0):
    target = Chessboard({"inner_corners": [9, 6], "square_m": 0.04})
    poses = PoseSampler(rig, target).sample(n_views, np.random.default_rng(seed))
    return np.concatenate([transform_points(T, target.points) for T in poses])


def gauge_aligned(params, truth):
    """``params`` turned about the mirror axis to match ``truth`` (the one unobservable angle)."""
    cost = lambda al: float(np.sum((MODEL.rotate_about_axis(params, al)[8:] - truth[8:]) ** 2))  # noqa: E731
    al = minimize_scalar(cost, bounds=(-0.2, 0.2), method="bounded", options={"xatol": 1e-12}).x
    return MODEL.rotate_about_axis(params, al)


# -- the model against the rig --------------------------------------------------------
@pytest.mark.parametrize("example", EXAMPLES)
def test_model_projects_as_the_rig(example):
    rig = HYPER(HYPER.examples[example])
    p = board_points(rig)
    q_rig, ok_rig = rig.project(p)
    q, ok = MODEL.project(rig_params(rig), p * FLIP)
    assert ok_rig.all() and ok.all()
    np.testing.assert_allclose(q, q_rig, atol=1e-9)


def test_newton_step_is_the_stationarity_solve():
    """The projection's per-coordinate Newton step against the gradient and Hessian of ``_stationarity``."""
    from omnibench.methods.models.hyperbolic_noncentral import _newton_step

    rig = HYPER(HYPER.examples["misaligned"])
    params = rig_params(rig)
    a, b = params[5], params[6]
    p = board_points(rig, n_views=2)  # the rig frame is the mirror frame
    R, _, C = MODEL._camera(params)
    rng = np.random.default_rng(3)
    xy = MODEL.mirror_points(params, p)[2][0] + rng.normal(0.0, 0.05 * a, (len(p), 2))  # off the solution
    g, H, _ = MODEL._stationarity(xy, a, b, C, p)
    step = np.linalg.solve(H, g[..., None])[..., 0]
    step *= np.minimum(1.0, 0.5 * a / np.linalg.norm(step, axis=-1))[:, None]
    sx, sy, norm = _newton_step(xy[:, 0], xy[:, 1], a, b, C, p[:, 0], p[:, 1], p[:, 2])
    np.testing.assert_allclose(np.stack([sx, sy], -1), step, rtol=1e-10, atol=1e-16)
    assert not R.flags.writeable and not C.flags.writeable  # remembered per camera: nobody may change them


@pytest.mark.parametrize("example", EXAMPLES)
def test_back_projection_matches_the_rigs_ray_tracing(example):
    rig = HYPER(HYPER.examples[example])
    q = rig.valid_region(step=24)
    o, d, valid = rig.trace(q)
    assert valid.all()
    # the model's vector form
    M, w, ok = MODEL.unproject_rays(rig_params(rig), q)
    assert ok.all()
    np.testing.assert_allclose(M * FLIP, o, atol=1e-12)
    np.testing.assert_allclose(w * FLIP, d, atol=1e-12)
    # the paper's analytic formulas (sec. 4, eqs. 13-28), in the mirror frame
    M, w, ok = back_project_paper(rig_params(rig), q)
    assert ok.mean() > 0.99  # its one singular ray: the axis of an aligned camera (tan of 0/0)
    np.testing.assert_allclose(M[ok], o[ok], atol=1e-12)
    np.testing.assert_allclose(w[ok], d[ok], atol=1e-10)


def test_aligned_model_is_the_unified_model():
    rig = HYPER({})
    u = rig.equivalent()["ucm"]
    ucm = np.array([u["fx"], u["fy"], u["cx"], u["cy"], u["xi"]])
    p = generic._random_points(300, 100.0, seed=1) * 5.0
    q, ok = MODEL.project(rig_params(rig), p)
    assert ok.all()
    np.testing.assert_allclose(q, MODELS.get("ucm").project(ucm, p)[0], atol=1e-9)
    np.testing.assert_allclose(MODEL.from_ucm(*ucm, a=0.02, b=0.02, rim_radius=0.03), rig_params(rig), atol=1e-12)
    assert MODEL.ucm_equivalent(0.02, 0.02)[0] == pytest.approx(u["xi"], abs=1e-15)


@pytest.mark.parametrize("example", ["misaligned", "strongly-misaligned"])
def test_jacobians(example):
    rig = HYPER(HYPER.examples[example])
    params = rig_params(rig)
    params[4] = 0.05  # some distortion, so that its column is exercised
    p = board_points(rig, 2)[::3] * FLIP
    q, d_q_d_p, d_q_d_params, ok = MODEL.project_jac(params, p)
    assert ok.all()
    steps = np.array([1e-4] * 4 + [1e-7] + [1e-9] * 3 + [1e-7] * 3 + [1e-9] * 3)
    num = np.stack([(MODEL.project(params + h * e, p)[0] - MODEL.project(params - h * e, p)[0]) / (2 * h)
                    for e, h in zip(np.eye(14), steps)], axis=-1)
    num_p = np.stack([(MODEL.project(params, p + 1e-7 * e)[0] - MODEL.project(params, p - 1e-7 * e)[0]) / 2e-7
                      for e in np.eye(3)], axis=-1)
    for j in range(14):
        scale = max(np.abs(num[..., j]).max(), 1e-12)
        assert np.abs(d_q_d_params[..., j] - num[..., j]).max() < 1e-6 * scale + 1e-9, MODEL.param_names[j]
    np.testing.assert_allclose(d_q_d_p, num_p, rtol=1e-6, atol=1e-6 * np.abs(num_p).max())


# a mirror small enough that points 1 cm from its focus are outside it: the generic checks' depths
SMALL_ALIGNED = [780.0, 781.0, 511.5, 383.5, 0.0, 0.002, 0.002, 0.003, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("check", ["test_round_trip_directions", "test_round_trip_pixels",
                                   "test_outside_domain_is_invalid", "test_optical_axis_lands_on_principal_point",
                                   "test_jacobians_match_finite_differences"])
def test_generic_model_checks_when_aligned(check):
    # aligned, the model is central (the generic checks assume one viewpoint); the rim is at 104.5 deg
    getattr(generic, check)("hyperbolic-noncentral", np.array(SMALL_ALIGNED), 100.0, 106.0)


# -- the method -----------------------------------------------------------------------
@pytest.mark.parametrize("example", ["misaligned", "strongly-misaligned"])
def test_recovers_a_misaligned_rig(example):
    rig = HYPER(HYPER.examples[example])
    obs, _ = rig_views(rig, 8, seed=2)
    cal = METHODS.get("jeng-tsai-2008")().calibrate(obs)
    assert cal.info["rmse_train_px"] < 1e-6
    truth = rig_params(rig)
    est = gauge_aligned(cal.param_vector, truth)
    np.testing.assert_allclose(est[:4], truth[:4], rtol=1e-6)
    np.testing.assert_allclose(est[5:8], truth[5:8], rtol=0)  # the prior, held
    np.testing.assert_allclose(est[8:], truth[8:], atol=1e-7)
    assert cal.params["kappa"] == 0.0 and "fixed at 0" in cal.info["distortion"]


def test_noisy_misaligned_rig_stays_at_the_noise_floor():
    rig = HYPER(HYPER.examples["strongly-misaligned"])
    obs, _ = rig_views(rig, 14, seed=3, sigma=0.5)
    train, held = obs.subset(obs.view_ids[:10]), obs.subset(obs.view_ids[10:])
    ours = heldout_rmse_px(METHODS.get("jeng-tsai-2008")().calibrate(train), held)
    ucm = heldout_rmse_px(METHODS.get("gasparini-2009")(tilt=False).calibrate(train), held)
    assert ours < 0.71 * 1.1  # sigma = 0.5 px per axis: 0.71 px
    assert ucm > 1.2 * ours  # a central model cannot follow the misalignment


def test_needs_a_hyperboloid():
    cls = METHODS.get("jeng-tsai-2008")
    assert cls.needs == ("mirror_shape",)
    obs, _ = rig_views(HYPER({}), 3, seed=1)
    with pytest.raises(CalibrationFailed, match="mirror_shape"):
        cls().calibrate(Observations(obs.image_size, obs.views, obs.target))
    para = Observations(obs.image_size, obs.views, obs.target,
                        priors={"mirror_shape": {"kind": "paraboloid", "h": 0.02, "rim_radius": 0.03}})
    with pytest.raises(CalibrationFailed, match="paraboloid"):
        cls().calibrate(para)


# -- unwarping ------------------------------------------------------------------------
def test_unwarp_samples_where_the_rig_projects():
    rig = HYPER(HYPER.examples["strongly-misaligned"])
    cal = Calibration(method="truth", model="hyperbolic-noncentral", params=MODEL.params_to_dict(rig_params(rig)))
    W, H = rig.image_size
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    image = np.stack([u, v], axis=-1)  # an image whose value is its own pixel coordinate
    for plane in (top_view(distance_m=2.0, shape=(24, 32)), side_view(0.7, shape=(24, 32))):
        view, ok = unwarp(cal, image, plane)
        q_rig, ok_rig = rig.project(plane * FLIP)
        assert ok.mean() > 0.5
        assert np.array_equal(ok, ok_rig & ok)
        # bilinear sampling of a linear image; cv2.remap's weights are in 1/32 px
        np.testing.assert_allclose(view[ok], q_rig[ok], atol=1.0 / 32)
