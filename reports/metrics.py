"""Metrics, each defined once, with its formula and unit.

The runner calls these to fill a results row; reports only read the rows
(they never recompute a metric). :data:`METRICS` lists every column a results
table carries with its unit and definition (``omnibench metrics`` prints it).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from omnibench.conventions import normalize
from omnibench.registry import Registry


@dataclass(frozen=True)
class Metric:
    name: str
    unit: str
    doc: str


METRICS: Registry[Metric] = Registry("metric")


def _metric(name: str, unit: str, doc: str) -> None:
    METRICS.add(name, Metric(name, unit, doc))


_metric("rmse_train_px", "px", "reprojection RMSE of the training views, with the method's own poses (see rmse_px)")
_metric("rmse_heldout_px", "px", "reprojection RMSE of held-out views: intrinsics fixed, pose from solve_pose (BabelCalib protocol)")
_metric("heldout_median_px", "px", "median of the held-out per-corner Euclidean errors")
_metric("heldout_p95_px", "px", "95th percentile of the held-out per-corner Euclidean errors")
_metric("heldout_view_rmse_px", "px", "per held-out view RMSE, a JSON list in view order")
_metric("ray_angle_error_deg", "deg", "mean angle between calibrated and true rays over a pixel grid of the valid image, after the best aligning rotation, at the median board distance: seen from the calibrated ray's origin, its direction against the true ray's point at that depth (see ray_angle_errors)")
_metric("ray_angle_p95_deg", "deg", "95th percentile of the ray-angle errors (median board distance)")
_metric("ray_angle_max_deg", "deg", "largest ray-angle error (median board distance)")
_metric("ray_angle_depths_m", "m", "the depths the ray angles are compared at, JSON list: the dataset's board distances (min, median, max over its views of |t| of T_rig_target)")
_metric("ray_angle_by_depth_deg", "deg", "mean ray-angle error at each of ray_angle_depths_m, JSON list in the same order (null where the model cannot map the grid); depth-independent for a central calibration of a central rig")
_metric("model_valid_frac", "1", "fraction of the rig's valid image where the calibrated model can unproject at all")
_metric("ray_angle_map", "deg", "per-pixel ray-angle errors on the 16 px grid at the median board distance, JSON {u, v, deg} (main split only)")
_metric("heldout_residuals", "px", "held-out corners and their reprojection errors, JSON [[u, v, du, dv], ...] (main split only)")
_metric("projection_diff_px", "px", "mean mrcal-style projection difference between two calibrations from disjoint halves of the training views (see projection_diff)")
_metric("projection_diff_max_px", "px", "largest projection difference over the grid")
_metric("heldout_views_posed", "views", "held-out views that could be posed with the calibration (of views_heldout; the others' corners count as invalid)")
_metric("heldout_corners_used", "corners", "held-out corners in rmse_heldout_px (reprojected, in a posed view)")
_metric("heldout_invalid_frac", "1", "fraction of held-out corners the calibrated model cannot project or whose view could not be posed (excluded from the RMSE; above 0.5 the sanity gate fails the row)")
_metric("train_invalid_frac", "1", "fraction of the training corners (of the views used) the result cannot project with its own poses (excluded from rmse_train_px; above 0.5 the sanity gate fails the row)")
_metric("xi_abs_err", "1", "|xi - xi_true| against the rig's exact equivalent model")
_metric("alpha_abs_err", "1", "|alpha - alpha_true| (EUCM, double sphere) against the equivalent model")
_metric("f_rel_err", "1", "max(||fx|/|fx_true| - 1|, ||fy|/|fy_true| - 1|) against the equivalent model (magnitudes: the sign says which way the image is reversed)")
_metric("c_err_px", "px", "|(cx, cy) - (cx_true, cy_true)|, Euclidean, against the equivalent model")
_metric("obs_rmse_px", "px", "RMS distance of the observed corners to q_true: the noise in points mode, the detector's error in images mode")
_metric("views_used", "views", "training views the method actually used (OpenCV omnidir drops some)")
_metric("time_s", "s", "wall time of calibrate()")
_metric("photometric_rms", "grey levels (of 255)", "an image-fitting method's own residual: RMS of observed minus predicted image "
        "values over the pixels of its final level (photometric-*; NaN for corner-based methods)")
_metric("failure_stage", "text", "where a run failed, \"\" when ok (omnibench/errors.py FAILURE_STAGES): data (too few usable views or corners, or not the data the method needs), initialisation (its start: linear estimate, focal scan, start poses), optimisation (the refinement, or the default of a method that does not say), sanity (the runner's sanity gate), timeout, error, skipped")
_metric("cpu_s", "s", "CPU time (user + system) of the whole calibration task's process: calibrate() and the evaluation")


def residuals_px(q_obs: np.ndarray, q_hat: np.ndarray) -> np.ndarray:
    """Per-corner Euclidean reprojection errors ``|q - q_hat|`` ``(N,)``, pixels."""
    return np.linalg.norm(np.asarray(q_obs, float) - np.asarray(q_hat, float), axis=-1)


def rmse_px(errors: np.ndarray) -> float:
    """Root mean square of per-corner Euclidean errors: ``sqrt(mean |q - q_hat|^2)``, pixels.

    Errors are Euclidean distances per corner, not per axis: isotropic
    Gaussian noise of ``sigma`` px on each axis gives about ``sigma * sqrt(2)``
    (0.71 px at sigma = 0.5). NaN when there is no error to average.
    """
    e = np.asarray(errors, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")


def observation_rmse_px(observations, dataset) -> float:
    """``obs_rmse_px``: rmse_px of observed corners against the dataset's ``q_true``."""
    if dataset.real:
        return float("nan")
    by_index = {v.index: v for v in dataset.views}
    e = [residuals_px(v.image_points, by_index[v.view].q_true[v.point_ids]) for v in observations.views]
    return rmse_px(np.concatenate(e)) if e else float("nan")


def reprojection_errors(calibration, views, poses) -> tuple[np.ndarray, int]:
    """Errors ``(N,)`` of ``views`` reprojected from ``poses`` (dict view -> T_cam_target).

    Corners the model cannot project are NaN; returns the errors and their count.
    """
    errs = []
    for v in views:
        q_hat, valid = calibration.project_view(poses[v.view], v.object_points)
        e = residuals_px(v.image_points, q_hat)
        errs.append(np.where(valid & np.isfinite(e), e, np.nan))
    e = np.concatenate(errs) if errs else np.zeros(0)
    return e, int(np.count_nonzero(~np.isfinite(e)))


def percentile(errors: np.ndarray, p: float) -> float:
    """``p``-th percentile of the finite values (NaN when none)."""
    e = np.asarray(errors, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.percentile(e, p)) if e.size else float("nan")


def _aligning_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The orthogonal ``R (3, 3)`` minimising ``sum |R a_i - b_i|^2`` over unit vectors ``a, b (N, 3)`` (Procrustes)."""
    U, _, Vt = np.linalg.svd(b.T @ a)
    return U @ Vt


def _angles_deg(dirs: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Angles (deg) between vectors ``dirs`` and ``targets`` (both ``(N, 3)``): ``atan2(|a x b|, a . b)``,
    accurate down to 0 (``acos`` of a dot product near 1 loses half the digits)."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(dirs, targets), axis=-1),
                                 np.einsum("ij,ij->i", dirs, targets)))


def _acos_angles_deg(dirs: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Angles (deg) between unit vectors, ``acos`` of the clipped dot product: the earlier metric's arithmetic,
    kept for the central calibrations' median-depth columns so that their numbers stay the same to the bit."""
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", dirs, targets), -1.0, 1.0)))


def ray_angle_errors(calibration, rays: dict, per_pixel: bool = False) -> dict:
    """The ray-angle errors of a calibration against the rig's true rays, at the suite's board distances.

    ``rays``: the runner's true rays on a pixel grid of the rig's valid image
    (``renderers/truth.py::ray_grid`` and ``bench/runner.py::_true_rays``):
    pixels ``"q" (M, 2)``, the true rays ``"o" (M, 3)`` (m) and ``"d" (M, 3)``
    (unit), rig frame, the central bearings ``"v"`` at the median board
    distance ``"depth_m"``, the central approximation's viewpoint
    ``"centre"``, ``"central"`` (the rig's) and the board distances
    ``"depths_m"`` (min, median, max; m).

    One definition for every calibration: the calibration's rays
    ``calibration.rays(q)`` (origin ``o_c``, unit direction ``d_c``) are put
    into the rig frame by the orthogonal matrix ``R`` minimising
    ``sum |R d_c - d_ref|^2`` (Procrustes; a reflection is allowed because a
    mirror rig's image is mirror-reversed, so its camera frame is an improper
    transform of the rig frame), applied to origins and directions alike.
    At depth ``D`` the error of pixel i is the angle, seen from the
    calibrated ray's origin, between the calibrated direction and the
    direction to the true ray's point at that depth:
    ``angle_i(D) = angle(R d_c, o_t + D d_t - origin)`` (deg; computed as
    ``atan2(|a x b|, a . b)`` for non-central calibrations, which can score
    ~0, as the clipped ``acos`` of the unit vectors' dot product for central
    ones, the earlier arithmetic).

    - A central calibration (its model's ``central``) has no position of its
      own: its origin is the rig's central viewpoint (``centre``; for a
      central rig every true ray passes through it, so the target is ``d_t``
      at every depth), ``d_ref`` are the bearings ``v`` at the median depth,
      and at the median depth the target is ``v`` itself. This is the earlier
      metric (bearings from the central approximation's viewpoint), unchanged.
    - A non-central calibration's frame has a physical origin (the mirror
      model's: the mirror's inner focus, like the rig frame's): its origin is
      ``R o_c``, ``d_ref`` the true directions ``d_t``. The exact model with
      the rig's parameters then scores 0 at every depth.

    Returns ``ray_angle_error_deg`` (mean), ``ray_angle_p95_deg``,
    ``ray_angle_max_deg`` at the median depth, ``model_valid_frac`` (pixels
    the model can map / all pixels; the others are left out of the angles),
    ``ray_angle_depths_m`` and ``ray_angle_by_depth_deg`` (JSON lists: the
    depths and the mean angle at each). ``per_pixel`` adds ``"angles_deg"``:
    ``(M,)`` at the median depth, NaN where the model is not valid.
    """
    from omnibench.methods.models import MODELS

    q = rays["q"]
    depths = [float(x) for x in (rays.get("depths_m") or [rays["depth_m"]])]
    central = bool(MODELS.get(calibration.model).central)
    if central:
        d_c, valid = calibration.unproject(q)
        o_c = np.zeros_like(d_c)
    else:
        o_c, d_c, valid = calibration.rays(q)
        valid = valid & np.all(np.isfinite(o_c), axis=-1)
    valid = valid & np.all(np.isfinite(d_c), axis=-1)
    out = {"model_valid_frac": float(valid.mean()) if len(valid) else float("nan"),
           "ray_angle_depths_m": json.dumps(depths)}
    if valid.sum() < 3:
        out.update(ray_angle_error_deg=float("nan"), ray_angle_p95_deg=float("nan"), ray_angle_max_deg=float("nan"),
                   ray_angle_by_depth_deg=json.dumps([None] * len(depths)))
        if per_pixel:
            out["angles_deg"] = np.full(len(q), np.nan)
        return out
    a = d_c[valid]
    if central:
        b = rays["v"][valid]
        R = _aligning_rotation(a, b)
        dirs = a @ R.T
        ang = _acos_angles_deg(dirs, b)  # the median depth: the bearings v

        def at(D: float) -> np.ndarray:
            if rays["central"]:  # v is d: every true ray passes through the viewpoint
                return ang
            o_t, d_t = rays["o"][valid], rays["d"][valid]
            return _acos_angles_deg(dirs, normalize(o_t + D * d_t - rays["centre"]))
    else:
        o_t, d_t = rays["o"][valid], rays["d"][valid]
        R = _aligning_rotation(a, d_t)
        dirs, origins = a @ R.T, o_c[valid] @ R.T

        def at(D: float) -> np.ndarray:
            return _angles_deg(dirs, normalize(o_t + D * d_t - origins))

        ang = at(float(rays["depth_m"]))
    by_depth = [float(ang.mean()) if D == rays["depth_m"] else float(at(D).mean()) for D in depths]
    out.update(ray_angle_error_deg=float(ang.mean()), ray_angle_p95_deg=percentile(ang, 95),
               ray_angle_max_deg=float(ang.max()), ray_angle_by_depth_deg=json.dumps(by_depth))
    if per_pixel:
        full = np.full(len(q), np.nan)
        full[valid] = ang
        out["angles_deg"] = full
    return out


def projection_diff(cal_a, cal_b, q: np.ndarray) -> dict:
    """``projection_diff_px`` (mean), ``projection_diff_max_px`` and the per-pixel map.

    mrcal's cross-validation diff: pixels ``q (M, 2)`` are unprojected with
    ``cal_a``, rotated by the orthogonal matrix that best aligns ``a``'s
    bearings with ``b``'s (Procrustes over the grid: the two calibrations'
    camera frames differ by a rotation), and projected with ``cal_b``;
    ``diff_i = |q_i - q'_i|`` in pixels. Two calibrations of the same camera
    from disjoint view sets should agree to the noise; a large diff says the
    data do not pin the model down there. Pixels either model cannot map are
    NaN.
    """
    va, ok_a = cal_a.unproject(q)
    vb, ok_b = cal_b.unproject(q)
    ok = ok_a & ok_b & np.all(np.isfinite(va), -1) & np.all(np.isfinite(vb), -1)
    diff = np.full(len(q), np.nan)
    if ok.sum() >= 3:
        R = _aligning_rotation(va[ok], vb[ok])
        qb, okp = cal_b.project(va @ R.T)
        good = ok & okp
        diff[good] = np.linalg.norm(qb[good] - q[good], axis=-1)
    finite = diff[np.isfinite(diff)]
    return {"projection_diff_px": float(finite.mean()) if finite.size else float("nan"),
            "projection_diff_max_px": float(finite.max()) if finite.size else float("nan"), "diff_px": diff}


def _family_block(model: str, equivalent: dict) -> dict | None:
    """The rig's equivalent block of ``model``'s ``family`` (declared in the model's file), or None."""
    from omnibench.methods.models import MODELS

    key = MODELS.get(model).family
    return equivalent.get(key) if key else None


def parameter_errors(model: str, params: dict, equivalent: dict) -> dict[str, float]:
    """``xi_abs_err``, ``alpha_abs_err``, ``f_rel_err``, ``c_err_px`` against the rig's equivalent model.

    ``f`` and ``xi`` are compared only when the calibrated model belongs to the
    same family as an equivalent block (the model's ``family``, declared in its
    file: ``mei`` with ``ucm``; a focal length of another model means
    something else). The principal point is physical, so
    ``c_err_px`` is given against any equivalent block. NaN where nothing
    compares. Focal lengths are compared in magnitude (the sign of ``fx``
    only says which way the image is reversed).
    """
    out = {"xi_abs_err": float("nan"), "alpha_abs_err": float("nan"), "f_rel_err": float("nan"),
           "c_err_px": float("nan")}
    if not equivalent:
        return out
    ref = _family_block(model, equivalent)
    anyref = ref or next(iter(equivalent.values()))
    out["c_err_px"] = float(np.hypot(params["cx"] - anyref["cx"], params["cy"] - anyref["cy"]))
    if ref:
        # |f|: a 3D target seen through a mirror fits only a reversed image axis (fx < 0, proper poses),
        # a board the mirror-reversed frame with fx > 0; both are the same camera
        out["f_rel_err"] = float(max(abs(abs(params["fx"]) / abs(ref["fx"]) - 1),
                                     abs(abs(params["fy"]) / abs(ref["fy"]) - 1)))
        for name in ("xi", "alpha"):
            if name in ref and name in params:
                out[f"{name}_abs_err"] = float(abs(params[name] - ref[name]))
    return out


# -- the Monte-Carlo stage's columns (OUT/montecarlo.csv, bench/montecarlo_step.py; one row per rig and method)
_metric("seeds_ok", "runs", "Monte-Carlo trials (noise seeds) that calibrated successfully, of `seeds`")
_metric("seeds", "runs", "Monte-Carlo trials run (noise seeds of the same training views)")
_metric("uncertainty_ratio", "1", "median over the grid of empirical / predicted worst-direction 1-sigma projection spread (gauge-mapped pixels over the ok trials; predicted: mean of the trials' uncertainty_map); 1 is right, > 1 over-confident")
_metric("uncertainty_ratio_p05", "1", "5th percentile over the grid of the empirical / predicted sigma ratio")
_metric("uncertainty_ratio_p95", "1", "95th percentile over the grid of the empirical / predicted sigma ratio")
_metric("sigma_predicted_px", "px", "mean over the grid of the trials' mean predicted worst-direction 1-sigma (uncertainty_map)")
_metric("sigma_empirical_px", "px", "mean over the grid of the empirical worst-direction 1-sigma: sqrt of the largest eigenvalue of the trials' 2x2 covariance of gauge-mapped pixels")
_metric("bias_px", "px", "mean over the grid of the reference (sigma 0) calibration's projection error against the rig's true rays (see truth_projection_bias); the error the noise cannot explain")
_metric("represents", "bool", "bias_px below 0.1 x sigma_empirical_px: the model represents the rig to well within the noise-induced spread (see bench/montecarlo_step.py)")


def _points_at_range(o: np.ndarray, d: np.ndarray, centre: np.ndarray, range_m: float) -> np.ndarray:
    """The points ``(M, 3)`` of rays ``o + t d`` (``d`` unit, ``t >= 0``) at ``range_m`` from ``centre``; NaN where none."""
    oc = o - centre
    b = np.einsum("ij,ij->i", d, oc)
    disc = b**2 - (np.einsum("ij,ij->i", oc, oc) - range_m**2)
    with np.errstate(invalid="ignore"):
        t = -b + np.sqrt(disc)
    t[~(disc >= 0) | ~(t >= 0)] = np.nan
    return o + t[:, None] * d


def truth_projection_bias(calibration, q: np.ndarray, o_true: np.ndarray, d_true: np.ndarray, range_m: float) -> dict:
    """``bias_px`` (mean), ``bias_max_px`` and the per-pixel ``bias_map_px`` ``(M,)``: a model's error that no noise explains.

    For grid pixels ``q (M, 2)`` with true rays ``o_true + t d_true`` (rig
    frame, ``(M, 3)`` each; ``d_true`` need not be unit; NaN rows are left
    out), the true point of each pixel is where its ray is ``range_m`` metres
    from the rays' centre ``c`` (the point nearest all of them, least squares:
    the viewpoint of a central rig, see ``renderers/truth.py``). The
    calibration's rays (``Calibration.rays``: origin 0 for a central model)
    give its own points at ``range_m`` from its
    centre ``c_cal``. The true points are turned into the calibration's frame
    about the centres by the orthogonal matrix ``R`` that best aligns
    ``P - c`` with ``P_cal - c_cal`` (Procrustes, as :func:`ray_angle_errors`;
    a reflection allowed: a mirror reverses the image; for a central model this
    is the bearings' alignment), and projected with the calibration:
    ``bias_i = |project(R (P_i - c) + c_cal) - q_i|`` in pixels. 0 for a model
    that is exact for the rig; NaN where the calibration cannot map a pixel.
    """
    from omnibench.renderers.truth import closest_point_to_rays

    q = np.asarray(q, float)
    o_true = np.asarray(o_true, float)
    d_true = np.asarray(d_true, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        d_true = d_true / np.linalg.norm(d_true, axis=-1, keepdims=True)
    o_cal, d_cal, ok = calibration.rays(q)
    o_cal = np.asarray(o_cal, float)
    ok = (ok & np.all(np.isfinite(d_cal), -1) & np.all(np.isfinite(o_cal), -1)
          & np.all(np.isfinite(o_true), -1) & np.all(np.isfinite(d_true), -1))
    out = np.full(len(q), np.nan)
    if ok.sum() >= 3:
        c = closest_point_to_rays(o_true[ok], d_true[ok])
        c_cal = closest_point_to_rays(o_cal[ok], d_cal[ok]) if np.abs(o_cal[ok]).max() > 0 else np.zeros(3)
        A = _points_at_range(o_true, d_true, c, range_m) - c
        B = _points_at_range(o_cal, d_cal, c_cal, range_m) - c_cal
        ok &= np.all(np.isfinite(A), -1) & np.all(np.isfinite(B), -1)
        if ok.sum() >= 3:
            R = _aligning_rotation(A[ok], B[ok])
            q_hat, okp = calibration.project(A @ R.T + c_cal)
            good = ok & okp & np.all(np.isfinite(q_hat), -1)
            out[good] = np.linalg.norm(q_hat[good] - q[good], axis=-1)
    finite = out[np.isfinite(out)]
    return {"bias_px": float(finite.mean()) if finite.size else float("nan"),
            "bias_max_px": float(finite.max()) if finite.size else float("nan"), "bias_map_px": out}


# -- the statistical ratios and the projection uncertainty (issue 15; methods/uncertainty.py, bench/evaluate.py)
_metric("n_params", "1", "p: the unknowns of the training fit, the free intrinsics plus 6 per posed training view (methods/uncertainty.py::free_mask: the method's fixed parameters, and those it returns as exactly 0, are not counted)")
_metric("corners_train", "corners", "N: training corners (of the views used) the result reprojects, those in rmse_train_px")
_metric("noise_sigma_hat_px", "px", "per-axis noise estimated from the fit: sqrt(SSR / (2N - p)) over the training corners at the solution (uncertainty rows only)")
_metric("train_rmse_expected_px", "px", "the training RMSE least squares leaves on exact-model data with the rows' noise: sigma * sqrt(2) * sqrt(1 - p / (2N)), sigma = noise_px / sqrt(2) per axis (see expected_train_rmse_px); NaN for real images")
_metric("train_rmse_ratio", "1", "rmse_train_px / train_rmse_expected_px: 1 on a model that represents the rig; above 1: model error (or outliers); below 1: over-fitting")
_metric("heldout_rmse_expected_px", "px", "the held-out RMSE expected with the views re-posed: sqrt(sum_v E[SSR_v] / sum_v n_v), E[SSR_v] = sigma^2 (2 n_v - 6) + trace((I - P_pose) J_int Sigma_int J_int^T) (see expected_heldout_rmse_px; sigma: the true per-axis noise where known, else noise_sigma_hat_px)")
_metric("heldout_rmse_ratio", "1", "rmse_heldout_px / heldout_rmse_expected_px: 1 when the held-out error is what noise and the calibration's own uncertainty explain")
_metric("uncertainty_mean_px", "px", "mean over the grid of the predicted worst-direction 1-sigma projection uncertainty (mrcal's method with the mean-frames gauge at uncertainty_range_m; methods/uncertainty.py)")
_metric("uncertainty_max_px", "px", "largest predicted worst-direction 1-sigma projection uncertainty over the grid")
_metric("uncertainty_range_m", "m", "the range the uncertainty is computed at: the median board distance (synthetic rigs) or the median distance of the training poses (real images)")
_metric("uncertainty_map", "px", "per-pixel predicted worst-direction 1-sigma, JSON {u, v, px} (null where the calibration cannot map the pixel)")
_metric("param_sigmas", "param units", "1-sigma of each free intrinsic parameter from the covariance (sqrt of its diagonal), JSON {name: sigma}")
_metric("param_error_sigmas", "1", "RMS over the parameters the rig's equivalent block of the same family gives of |error| / sigma (fx, fy compared in magnitude; the Cramer-Rao check: 1 is right; see parameter_error_sigmas)")
_metric("uncertainty_note", "text", "why there is no uncertainty (a singular problem, too few corners), or that the result is not a least-squares minimum (the prediction is then only its linearisation); empty otherwise")
_metric("train_poses", "m", "the training poses T_cam_target of the result, JSON {view: 4x4 nested list} (Monte-Carlo rows only)")


def expected_train_rmse_px(sigma_axis_px: float, n_params: int, n_corners: int) -> float:
    """``train_rmse_expected_px``: ``sigma * sqrt(2) * sqrt(1 - p / (2 N))``, pixels (Euclidean per corner).

    sigma_axis_px: the per-axis noise (px); n_params: p; n_corners: N. What
    a least-squares fit of a model that represents the camera exactly leaves:
    ``E[SSR] = sigma^2 (2N - p)``, the RMSE is ``sqrt(SSR / N)``. NaN for an
    unknown noise or ``2N <= p``.
    """
    if not (sigma_axis_px is not None and np.isfinite(sigma_axis_px)) or 2 * n_corners <= n_params:
        return float("nan")
    return float(sigma_axis_px * np.sqrt(2.0) * np.sqrt(1.0 - n_params / (2.0 * n_corners)))


def expected_heldout_rmse_px(sigma_axis_px: float, corners_per_view, traces_px2) -> float:
    """``heldout_rmse_expected_px``: ``sqrt(sum_v E[SSR_v] / sum_v n_v)``, pixels (Euclidean per corner).

    Per held-out view of ``n_v`` corners whose 6 pose parameters are
    re-fitted with the intrinsics held: ``E[SSR_v] = sigma^2 (2 n_v - 6) +
    trace_v``, ``trace_v = trace((I - P_pose) J_int Sigma_int J_int^T)`` (px^2:
    the calibration's own error seen through the part of the view's Jacobian
    the pose cannot absorb; ``methods/uncertainty.py::heldout_intrinsics_trace``,
    with ``Sigma_int`` scaled to the same ``sigma``). Views with a NaN trace (cannot be posed) are left out. NaN where none is left.
    """
    n = np.asarray(corners_per_view, dtype=float)
    tr = np.asarray(traces_px2, dtype=float)
    ok = np.isfinite(tr) & (n > 3)
    if not ok.any() or not (sigma_axis_px is not None and np.isfinite(sigma_axis_px)):
        return float("nan")
    ssr = sigma_axis_px**2 * (2 * n[ok] - 6) + tr[ok]
    return float(np.sqrt(ssr.sum() / n[ok].sum()))


def parameter_error_sigmas(model: str, params: dict, sigmas: dict, equivalent: dict) -> float:
    """``param_error_sigmas``: RMS of ``|error| / sigma`` over the parameters the rig's equivalent block gives.

    The block is the model's ``family`` one (as :func:`parameter_errors`);
    compared: every name of that block the calibration estimated (a key of
    ``sigmas``, sigma > 0), ``fx`` and ``fy`` by magnitude. A calibration whose
    errors are what its covariance predicts scores about 1 (the Cramer-Rao
    check); NaN where nothing compares.
    """
    ref = _family_block(model, equivalent) if equivalent else None
    if not ref:
        return float("nan")
    z = []
    for name, true in ref.items():
        s = sigmas.get(name)
        if name not in params or not isinstance(true, (int, float)) or not s or not np.isfinite(s):
            continue
        err = abs(abs(params[name]) - abs(true)) if name in ("fx", "fy") else abs(params[name] - true)
        z.append(err / s)
    return float(np.sqrt(np.mean(np.square(z)))) if z else float("nan")


# -- the detector benchmark (bench/detectors_step.py: OUT/detectors.csv) ----------------
_metric("ray_axis_angle_deg", "deg", "detectors.csv: the angle of a corner's true ray from the rig's axis: arccos of the z component of the unit direction rig.trace(q_true) gives at the corner's true pixel, z the rig frame's axis (a camera-frame rig: the optical axis; a mirror-frame rig: the mirror axis, from the camera towards the mirror); binned into angle_bin (see ray_axis_angle_deg)")
_metric("corners_visible", "corners", "detectors.csv: true corners of the bin seen in the images (q_true finite), summed over the views")
_metric("corners_found", "corners", "detectors.csv: of corners_visible, those the detector returned within MATCH_MAX_PX (3 px) of q_true (ordered detectors: the row of that point id; others: matched by nearest q_true, one to one)")
_metric("corners_wrong", "corners", "detectors.csv: detections that are no visible true corner within MATCH_MAX_PX: an ordered detector's row for a hidden point or farther than 3 px from its own q_true (mis-decoded), an unordered one's unmatched detections; binned by the angle of q_true where the point is visible, else of the detected pixel's own ray (dropped where the rig sees no ray there)")
_metric("yield", "1", "detectors.csv: corners_found / corners_visible (NaN without visible corners)")
_metric("bias_px (detectors.csv)", "px", "detectors.csv: |mean of the error vectors (detected - q_true)| over the found corners: a systematic shift (see detector_error_stats)")
_metric("rms_px", "px", "detectors.csv: RMS Euclidean error |detected - q_true| over the found corners")
_metric("p95_px", "px", "detectors.csv: 95th percentile of the found corners' Euclidean errors")
_metric("max_px", "px", "detectors.csv: largest Euclidean error of a found corner")
_metric("views (detectors.csv)", "views", "detectors.csv: views with at least one visible corner in the bin")
_metric("detect_ms", "ms", "detectors.csv, detectors_real.csv: mean wall time of one detection (one image, one detector), on the machine that ran it")
_metric("corner_share", "1", "detectors_real.csv: reference corners (the toolbox's q_toolbox, else q_obs) the detector found within MATCH_MAX_PX (3 px), of corners_reference")
_metric("view_share", "1", "detectors_real.csv: views where the detector returned any corner")
_metric("views_found", "views", "detectors.csv: views where the detector found at least one of the bin's corners (of views: views with at least one visible corner in the bin)")

#: the angle bins of the detector benchmark, deg: [lo, hi) each, the last open
ANGLE_BIN_EDGES_DEG = (0.0, 30.0, 60.0, 90.0, 100.0, 110.0, float("inf"))
ANGLE_BINS = ("0-30", "30-60", "60-90", "90-100", "100-110", "110+")


def ray_axis_angle_deg(directions: np.ndarray) -> np.ndarray:
    """``ray_axis_angle_deg``: the angle of unit ray directions ``(..., 3)`` (rig frame) from the frame's z axis, deg.

    ``arccos(d_z)`` (clipped to [-1, 1]), so 0 on the axis, 90 at its
    perpendicular, up to 180 behind; NaN where ``d`` is NaN. For a camera
    frame the axis is the optical axis (a fisheye's 195 deg lens reaches
    97.5 deg); for a mirror frame the mirror axis, pointing from the camera
    to the mirror, so rays reflected towards the horizon lie near 90 deg and
    those turned back below it past 90.
    """
    d = np.asarray(directions, dtype=float)
    n = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.degrees(np.arccos(np.clip(d[..., 2] / n, -1.0, 1.0)))


def angle_bin(angle_deg: np.ndarray) -> np.ndarray:
    """The :data:`ANGLE_BINS` label of each angle ``(N,)`` in deg (``[lo, hi)``); "" where NaN or negative."""
    a = np.asarray(angle_deg, dtype=float).reshape(-1)
    k = np.searchsorted(np.asarray(ANGLE_BIN_EDGES_DEG), a, side="right") - 1
    labels = np.array(ANGLE_BINS + ("",), dtype=object)
    k = np.where(np.isfinite(a) & (k >= 0) & (k < len(ANGLE_BINS)), k, len(ANGLE_BINS))
    return labels[k]


def detector_error_stats(errors: np.ndarray) -> dict[str, float]:
    """``bias_px``, ``rms_px``, ``p95_px``, ``max_px`` of error vectors ``(N, 2)`` (detected - q_true, px).

    ``bias_px`` = |mean error vector| (a shift common to the corners: what
    averaging over many corners does not remove); the others over the
    Euclidean lengths |e|. All NaN without errors.
    """
    e = np.asarray(errors, dtype=float).reshape(-1, 2)
    e = e[np.all(np.isfinite(e), axis=1)]
    if not len(e):
        return {"bias_px": float("nan"), "rms_px": float("nan"), "p95_px": float("nan"), "max_px": float("nan")}
    lengths = np.linalg.norm(e, axis=1)
    return {"bias_px": float(np.linalg.norm(e.mean(axis=0))), "rms_px": rmse_px(lengths),
            "p95_px": percentile(lengths, 95), "max_px": float(lengths.max())}
