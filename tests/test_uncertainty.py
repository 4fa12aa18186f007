"""Projection uncertainty (methods/uncertainty.py) and the statistical ratios (reports/metrics.py).

(a) the analytic Jacobian of the gauge-mapped pixels against central finite
differences, and the covariance against ``J cov J^T`` of that independent
Jacobian; (b) a Monte-Carlo check: the empirical spread of the gauge-mapped
pixels over noisy re-fits against the predicted worst-direction sigma; (c) the
expected training and held-out RMSE on exact-model noisy data; (d) the
unavailable cases give a reason.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from omnibench.bench.evaluate import evaluate
from omnibench.methods import METHODS
from omnibench.methods.base import Calibration, build_method
from omnibench.methods.lsq import ReprojectionProblem, pose_matrix, pose_vector, run, stack_views
from omnibench.methods.models import MODELS
from omnibench.methods.synthetic import example_observations
from omnibench.methods.uncertainty import (
    UncertaintyUnavailable,
    free_mask,
    gauge_mapped_pixels,
    linearise,
    projection_covariance,
    projection_jacobian,
    worst_sigma,
)
from omnibench.observations import Observations, ViewObservation
from omnibench.reports.metrics import expected_train_rmse_px, parameter_error_sigmas

SIGMA_PX = 0.5  # per axis
RANGE_M = 0.35  # the examples' board distance


def _noisy(obs: Observations, sigma: float, rng) -> Observations:
    views = [ViewObservation(v.view, v.object_points,
                             v.image_points + sigma * rng.standard_normal(v.image_points.shape), v.point_ids)
             for v in obs.views]
    return Observations(image_size=obs.image_size, views=views, target=obs.target, priors=obs.priors)


def _truth(model: str, n_views: int):
    """The exact calibration of a model's example (true poses) and its exact training observations."""
    params, poses, train, _ = example_observations(model)
    train = train.subset(train.view_ids[:n_views])
    cls = MODELS.get(model)
    cal = Calibration("truth", model, cls.params_to_dict(params), {v.view: poses[v.view] for v in train.views})
    return cal, train


def _grid(image_size, step=64.0):
    w, h = image_size
    return np.stack(np.meshgrid(np.arange(step / 2, w, step), np.arange(step / 2, h, step)), -1).reshape(-1, 2)


@pytest.mark.parametrize("model", ["ucm", "double-sphere", "kannala-brandt"])
def test_projection_jacobian_and_covariance_against_finite_differences(model):
    cal, train = _truth(model, 6)
    lin = linearise(cal, _noisy(train, SIGMA_PX, np.random.default_rng(0)))
    q = _grid(train.image_size, 96.0)
    Jq, valid = projection_jacobian(cal, lin, q, RANGE_M)
    assert valid.sum() > 0.5 * len(q)
    cls = MODELS.get(model)
    x0 = np.concatenate([cal.param_vector[lin.free]] + [pose_vector(cal.T_cam_target[k]) for k in lin.view_ids])

    def mapped(x):
        vec = cal.param_vector
        vec[lin.free] = x[:lin.n_free]
        poses = {k: pose_matrix(x[lin.n_free + 6 * i: lin.n_free + 6 * i + 6]) for i, k in enumerate(lin.view_ids)}
        return gauge_mapped_pixels(cal, Calibration("x", model, cls.params_to_dict(vec), poses), q, RANGE_M)

    assert np.allclose(mapped(x0)[valid], q[valid], atol=1e-9)  # the map of a calibration onto itself is the identity
    J_fd = np.empty_like(Jq)
    for j in range(len(x0)):
        h = 1e-6 * max(1.0, abs(x0[j]))
        dx = np.zeros_like(x0)
        dx[j] = h
        J_fd[..., j] = (mapped(x0 + dx) - mapped(x0 - dx)) / (2 * h)
    scale = np.abs(Jq[valid]).max()
    assert np.abs(J_fd[valid] - Jq[valid]).max() < 1e-6 * scale
    cov_fd = np.einsum("mij,jk,mlk->mil", J_fd[valid], lin.cov, J_fd[valid])
    cov = projection_covariance(cal, lin, q, RANGE_M)[valid]
    assert np.allclose(cov, cov_fd, rtol=1e-5, atol=1e-12)
    # worst_sigma: sqrt of the largest eigenvalue
    assert np.allclose(worst_sigma(cov), np.sqrt(np.linalg.eigvalsh(cov)[:, -1]), rtol=1e-9)


def test_monte_carlo_spread_matches_prediction():
    """ba-ucm's linearisation predicts the spread of 100 noisy least-squares fits (same views, new noise)."""
    model, K = "ucm", 100
    truth, train = _truth(model, 8)
    rng = np.random.default_rng(0)
    method = build_method(METHODS.get("ba-ucm"), {"kind": "ba-ucm"})
    obs0 = _noisy(train, SIGMA_PX, rng)
    cal0 = method.calibrate(obs0)
    lin0 = linearise(cal0, obs0, method.fixed)
    assert lin0.at_minimum and lin0.n_params == 5 + 6 * 8
    q = _grid(train.image_size)
    predicted = worst_sigma(projection_covariance(cal0, lin0, q, RANGE_M))
    # the spread: the least-squares solutions of K noisy copies (started at the truth, as the method ends there)
    cls = MODELS.get(model)
    P, q_exact, idx = stack_views(train.views)
    poses = [truth.T_cam_target[v.view] for v in train.views]
    mapped = []
    for _ in range(K):
        problem = ReprojectionProblem(cls, P, q_exact + SIGMA_PX * rng.standard_normal(q_exact.shape), idx,
                                      truth.param_vector, np.ones(5, bool), poses)
        params, Ts = problem.solution(run(problem, "schur-lm").x)
        cal = Calibration("mc", model, cls.params_to_dict(params), {v.view: T for v, T in zip(train.views, Ts)})
        mapped.append(gauge_mapped_pixels(truth, cal, q, RANGE_M))
    d = np.array(mapped)
    d -= d.mean(axis=0)
    empirical = worst_sigma(np.einsum("kmi,kmj->mij", d, d) / (K - 1))
    ok = np.isfinite(empirical) & np.isfinite(predicted)
    assert ok.mean() > 0.9
    ratio = float(np.median(empirical[ok] / predicted[ok]))
    assert 0.75 < ratio < 1.33, ratio  # measured 1.1 with these seeds (1.01 over 1000 fits)


def test_expected_training_and_heldout_rmse_on_exact_model_data():
    method = build_method(METHODS.get("ba-double-sphere"), {"kind": "ba-double-sphere"})
    params, _, train, held = example_observations("double-sphere", sigma_px=SIGMA_PX)
    cls = MODELS.get("double-sphere")
    row = evaluate(method, train, held, {cls.family: cls.params_to_dict(params)}, noise_px=SIGMA_PX * np.sqrt(2),
                   uncertainty={"grid_step": 64, "poses": True})
    assert row["status"] == "ok", row["reason"]
    assert row["n_params"] == 6 + 6 * len(train.views) and row["corners_train"] == 54 * len(train.views)
    assert row["train_rmse_expected_px"] == pytest.approx(
        SIGMA_PX * np.sqrt(2) * np.sqrt(1 - row["n_params"] / (2 * row["corners_train"])))
    assert 0.9 < row["train_rmse_ratio"] < 1.1
    assert 0.85 < row["heldout_rmse_ratio"] < 1.15
    assert row["heldout_rmse_expected_px"] > row["train_rmse_expected_px"]  # re-posed views see the intrinsics' error
    assert row["noise_sigma_hat_px"] == pytest.approx(SIGMA_PX, rel=0.1)
    assert 0 < row["uncertainty_mean_px"] <= row["uncertainty_max_px"] and row["uncertainty_note"] == ""
    assert 0.2 < row["param_error_sigmas"] < 3.0
    assert set(json.loads(row["train_poses"])) == {str(v) for v in train.view_ids}
    # without the uncertainty option: the cheap columns only
    cheap = evaluate(method, train, held, {cls.family: cls.params_to_dict(params)}, noise_px=0.0)
    assert "uncertainty_map" not in cheap and np.isnan(cheap["train_rmse_ratio"])


def test_expected_rmse_formula_and_parameter_sigmas():
    assert expected_train_rmse_px(0.5, 60, 480) == pytest.approx(0.5 * np.sqrt(2) * np.sqrt(1 - 60 / 960))
    assert np.isnan(expected_train_rmse_px(float("nan"), 5, 100)) and np.isnan(expected_train_rmse_px(0.5, 300, 100))
    ref = {"fx": 300.0, "fy": 300.0, "cx": 512.0, "cy": 384.0, "xi": 0.9}
    got = {"fx": -301.0, "fy": 299.0, "cx": 512.0, "cy": 385.0, "xi": 0.9}
    sig = {"fx": 1.0, "fy": 1.0, "cx": 1.0, "cy": 1.0, "xi": 0.01}
    # fx by magnitude: errors 1, 1, 0, 1, 0 sigma
    assert parameter_error_sigmas("ucm", got, sig, {"ucm": ref}) == pytest.approx(np.sqrt(3 / 5))


def test_unavailable_cases_give_a_reason():
    # a gauge freedom: the non-central mirror's turn about its axis, free, is not seen by boards
    cal, train = _truth("hyperbolic-noncentral", 6)
    noisy = _noisy(train, SIGMA_PX, np.random.default_rng(1))
    assert "rz" not in linearise(cal, noisy).free_names  # held by default (a gauge of the board residuals)
    assert free_mask(cal, hold_gauge=False)[MODELS.get(cal.model).param_names.index("rz")]
    with pytest.raises(UncertaintyUnavailable, match="singular.*rz"):
        linearise(cal, noisy, hold_gauge=False)
    # too few corners: one view of 4 corners gives 8 residuals for 5 + 6 unknowns
    cal, train = _truth("ucm", 3)
    v = train.views[0]
    tiny = Observations(image_size=train.image_size, target=train.target,
                        views=[ViewObservation(v.view, v.object_points[:4], v.image_points[:4], v.point_ids[:4])])
    with pytest.raises(UncertaintyUnavailable, match="8 residuals for 11 unknowns"):
        linearise(cal, tiny)
