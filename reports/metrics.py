"""Metrics, each defined once, with its formula and unit.

The runner calls these to fill a results row; reports only read the rows
(they never recompute a metric). :data:`METRICS` lists every column a results
table carries with its unit and definition (``omnibench metrics`` prints it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
_metric("ray_angle_error_deg", "deg", "mean angle between calibrated and true rays over a pixel grid of the valid image, after the best aligning rotation (see ray_angle_errors)")
_metric("ray_angle_p95_deg", "deg", "95th percentile of the ray-angle errors")
_metric("ray_angle_max_deg", "deg", "largest ray-angle error")
_metric("model_valid_frac", "1", "fraction of the rig's valid image where the calibrated model can unproject at all")
_metric("ray_angle_map", "deg", "per-pixel ray-angle errors on the 16 px grid, JSON {u, v, deg} (main split only)")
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


def ray_angle_errors(calibration, q: np.ndarray, v_true: np.ndarray, per_pixel: bool = False) -> dict:
    """``ray_angle_error_deg`` (mean), ``ray_angle_p95_deg``, ``ray_angle_max_deg``, ``model_valid_frac``.

    Over pixels ``q (M, 2)`` of the rig's valid image with true unit bearings
    ``v_true (M, 3)`` (rig frame; see ``renderers/truth.py`` for non-central
    rigs): the calibrated bearings ``v = unproject(q)`` are aligned to the
    true ones by the orthogonal matrix ``R`` minimising ``sum |R v - v_true|^2``
    (Procrustes; a reflection is allowed because a mirror rig's image is
    mirror-reversed, so its camera frame is an improper transform of the rig
    frame), then ``angle_i = acos(R v_i . v_true_i)``, in degrees. Pixels the
    model cannot unproject are excluded from the angles and counted in
    ``model_valid_frac`` (valid pixels / all pixels). ``per_pixel`` adds
    ``"angles_deg"``: ``(M,)``, NaN where the model is not valid.
    """
    v, valid = calibration.unproject(q)
    valid = valid & np.all(np.isfinite(v), axis=-1)
    out = {"model_valid_frac": float(valid.mean()) if len(valid) else float("nan")}
    if valid.sum() < 3:
        out.update(ray_angle_error_deg=float("nan"), ray_angle_p95_deg=float("nan"), ray_angle_max_deg=float("nan"))
        if per_pixel:
            out["angles_deg"] = np.full(len(q), np.nan)
        return out
    a, b = v[valid], v_true[valid]
    U, _, Vt = np.linalg.svd(b.T @ a)
    R = U @ Vt
    cos = np.clip(np.einsum("ij,ij->i", a @ R.T, b), -1.0, 1.0)
    ang = np.degrees(np.arccos(cos))
    out.update(ray_angle_error_deg=float(ang.mean()), ray_angle_p95_deg=percentile(ang, 95),
               ray_angle_max_deg=float(ang.max()))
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
        U, _, Vt = np.linalg.svd(vb[ok].T @ va[ok])
        R = U @ Vt
        qb, okp = cal_b.project(va @ R.T)
        good = ok & okp
        diff[good] = np.linalg.norm(qb[good] - q[good], axis=-1)
    finite = diff[np.isfinite(diff)]
    return {"projection_diff_px": float(finite.mean()) if finite.size else float("nan"),
            "projection_diff_max_px": float(finite.max()) if finite.size else float("nan"), "diff_px": diff}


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
    from omnibench.methods.models import MODELS

    key = MODELS.get(model).family
    ref = equivalent.get(key) if key else None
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
