"""One calibration task: calibrate on the training views, evaluate on the held-out ones.

Everything a results row's metrics depend on, apart from the method itself,
runs here (and in :mod:`omnibench.reports.metrics`): a calibration's cache key
holds the fingerprint of this module's import closure
(:mod:`omnibench.fingerprint`), which is why it lives apart from the runner.
"""

from __future__ import annotations

import json
import time
import traceback

import numpy as np

from omnibench.errors import CalibrationFailed
from omnibench.methods.uncertainty import (
    EXACT_FIT_PX,
    UncertaintyUnavailable,
    count_params,
    held_names,
    heldout_intrinsics_trace,
    linearise,
    projection_covariance,
    worst_sigma,
)
from omnibench.reports.metrics import (
    expected_heldout_rmse_px,
    expected_train_rmse_px,
    parameter_error_sigmas,
    parameter_errors,
    percentile,
    projection_diff,
    ray_angle_errors,
    reprojection_errors,
    rmse_px,
)


def split_views(n: int, heldout_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Training and held-out view indices (a seeded permutation)."""
    perm = np.random.default_rng(seed).permutation(n)
    k = int(round(heldout_fraction * n))
    return sorted(perm[k:].tolist()), sorted(perm[:k].tolist())


#: the sanity gate (:func:`sanity_gate`), the same for every method
GATE_TRAIN_FLOOR_PX = 10.0  # a training RMSE above max(this, GATE_TRAIN_NOISE_FACTOR x the noise) is no fit
GATE_TRAIN_NOISE_FACTOR = 20.0
GATE_INVALID_FRAC = 0.5  # more training or held-out corners than this cannot be reprojected (or posed)
GATE_FOCAL_RANGE = (0.01, 100.0)  # |fx|, |fy| within these multiples of the image diagonal
GATE_CENTRE_MARGIN = 1.0  # (cx, cy) within this many image sizes outside the image


def sanity_gate(row: dict, params: dict, image_size, noise_px: float | None) -> str | None:
    """Why an ``ok`` calibration is no usable result (None: it passes); its numbers stay in the row.

    One gate for every method, so that no adapter needs bounds of its own:

    - a non-finite training RMSE, or no held-out corner that can be reprojected;
    - a training RMSE above ``max(GATE_TRAIN_FLOOR_PX, GATE_TRAIN_NOISE_FACTOR *
      noise_px)``: the observations cannot allow it (``noise_px``: the
      observations' RMS distance to the truth, the noise in points mode and the
      detector's error in images mode; unknown for real images, then the floor);
    - more than ``GATE_INVALID_FRAC`` of the training corners the result
      cannot project with its own poses, or of the held-out corners the model
      cannot project or whose view could not be posed;
    - degenerate parameters: a focal length outside ``GATE_FOCAL_RANGE`` times the
      image diagonal, a principal point more than ``GATE_CENTRE_MARGIN`` image
      sizes outside the image.
    """
    w, h = (float(x) for x in image_size)
    train = row.get("rmse_train_px", np.nan)
    if not np.isfinite(train):
        return "no training corner can be reprojected with the result (non-finite training RMSE)"
    if row.get("train_invalid_frac", 0.0) > GATE_INVALID_FRAC:
        return (f"{100 * row['train_invalid_frac']:.0f} % of the training corners cannot be reprojected with the "
                f"result's own poses (limit {100 * GATE_INVALID_FRAC:.0f} %)")
    noise = noise_px if noise_px is not None and np.isfinite(noise_px) else 0.0
    limit = max(GATE_TRAIN_FLOOR_PX, GATE_TRAIN_NOISE_FACTOR * noise)
    if train > limit:
        return (f"training RMSE {train:.4g} px is far above what the observations allow "
                f"(limit {limit:.3g} px: max({GATE_TRAIN_FLOOR_PX:g} px, {GATE_TRAIN_NOISE_FACTOR:g} x their "
                f"{noise:.3g} px RMS from the truth))")
    if row.get("views_heldout", 0):
        frac = row.get("heldout_invalid_frac", 0.0)
        if frac > GATE_INVALID_FRAC or not np.isfinite(row.get("rmse_heldout_px", np.nan)):
            return (f"{100 * frac:.0f} % of the held-out corners cannot be reprojected (the model cannot project "
                    f"them or their view could not be posed; limit {100 * GATE_INVALID_FRAC:.0f} %)")
    diag = float(np.hypot(w, h))
    for name in ("fx", "fy"):
        f = params.get(name)
        if f is not None and not GATE_FOCAL_RANGE[0] * diag <= abs(f) <= GATE_FOCAL_RANGE[1] * diag:
            return (f"degenerate parameters: |{name}| = {abs(f):.4g} px, outside {GATE_FOCAL_RANGE[0]:g}-"
                    f"{GATE_FOCAL_RANGE[1]:g} x the image diagonal ({diag:.0f} px)")
    cx, cy = params.get("cx"), params.get("cy")
    m = GATE_CENTRE_MARGIN
    if cx is not None and cy is not None and not (-m * w <= cx <= (1 + m) * w and -m * h <= cy <= (1 + m) * h):
        return f"degenerate parameters: principal point ({cx:.4g}, {cy:.4g}) px far outside the {w:.0f}x{h:.0f} image"
    return None


def evaluate(method, train_obs, heldout_obs, equivalent: dict, rays: dict | None = None,
             maps: bool = False, diff: bool = False, noise_px: float | None = None,
             uncertainty: dict | None = None) -> dict:
    """Calibrate on ``train_obs``; metrics of the training and held-out views.

    ``rays``: the rig's true bearings on a pixel grid (``renderers/truth.py``)
    for the ray-angle metrics; None for real images. ``maps`` adds the
    per-pixel ray-angle map and the held-out residual vectors (for the
    report's figures). ``diff`` adds the projection difference of two
    calibrations from disjoint halves of the training views.

    ``status`` is ``ok``, ``failed`` (the method raised CalibrationFailed, or
    its result did not pass :func:`sanity_gate`: a result, with its reason;
    the gate keeps the numbers in the row) or ``error`` (anything else: a bug,
    with the exception). ``noise_px``: the observations' RMS distance to the
    truth, for the gate and the expected RMSEs.

    ``uncertainty``: ``{"grid_step": px, "poses": bool}`` adds the
    covariance columns of a row that passed the gate (:func:`_uncertainty_columns`:
    the projection uncertainty map on the grid, the expected held-out RMSE,
    the parameter sigmas) and with ``poses`` the training poses
    (``train_poses``); None: only the cheap statistics (``n_params``,
    ``corners_train``, ``train_rmse_expected_px``, ``train_rmse_ratio``).

    Held-out coverage: ``heldout_views_posed`` of ``views_heldout`` views could
    be posed, ``heldout_corners_used`` corners are in the held-out RMSE; the
    ``reason`` of an ``ok`` row names the views that could not be posed.
    """
    row = {"status": "ok", "reason": "", "views_train": len(train_obs.views), "views_heldout": len(heldout_obs.views)}
    if len(train_obs.views) < method.min_views:
        return {**row, "status": "failed", "failure_stage": "data",
                "reason": f"{len(train_obs.views)} training views, method needs {method.min_views}"}
    t0 = time.perf_counter()
    try:
        cal = method.calibrate(train_obs)
    except CalibrationFailed as e:
        return {**row, "status": "failed", "reason": e.reason, "failure_stage": getattr(e, "stage", "optimisation"),
                "time_s": time.perf_counter() - t0}
    except Exception as e:  # noqa: BLE001  (recorded, the suite goes on)
        return {**row, "status": "error", "failure_stage": "error", "reason": f"{type(e).__name__}: {e}",
                "time_s": time.perf_counter() - t0,
                "traceback": traceback.format_exc(limit=5)}
    row["time_s"] = time.perf_counter() - t0
    row["photometric_rms"] = float(cal.info.get("photometric_rms", float("nan")))
    row["views_used"] = len(cal.views_used)
    used = [v for v in train_obs.views if v.view in cal.T_cam_target]
    e_train, n_train_invalid = reprojection_errors(cal, used, cal.T_cam_target)
    row["rmse_train_px"] = rmse_px(e_train)
    row["train_invalid_frac"] = n_train_invalid / max(len(e_train), 1)
    heldout_poses = _heldout_metrics(row, cal, heldout_obs, rays, maps)
    fixed = held_names(method)
    row["n_params"] = count_params(cal, fixed)
    row["corners_train"] = int(np.count_nonzero(np.isfinite(e_train)))
    sigma_axis = noise_px / np.sqrt(2.0) if noise_px is not None and np.isfinite(noise_px) else float("nan")
    row["train_rmse_expected_px"] = expected_train_rmse_px(sigma_axis, row["n_params"], row["corners_train"])
    row["train_rmse_ratio"] = _ratio(row["rmse_train_px"], row["train_rmse_expected_px"])
    row.update(parameter_errors(cal.model, cal.params, equivalent))
    row["params"] = json.dumps(cal.params)
    if len(cal.params) <= 16:  # one column per parameter; generic models (splined) only in "params"
        for k, val in cal.params.items():
            row[f"p_{k}"] = val
    row["info"] = json.dumps(cal.info, default=str)
    gate = sanity_gate(row, cal.params, train_obs.image_size, noise_px)
    if gate is not None:
        note = cal.info.get("gate_note")  # the method's own explanation of a poor result, if it has one
        row["failure_stage"] = "sanity"
        row["status"], row["reason"] = "failed", "sanity gate: " + gate + (f"; {note}" if note else "") \
            + (f"; {row['reason']}" if row["reason"] else "")
        return row
    if uncertainty is not None:
        row.update(_uncertainty_columns(cal, train_obs, heldout_obs, heldout_poses, equivalent, rays, sigma_axis,
                                        fixed, uncertainty, method.extra_residuals(cal, train_obs)))
        row["heldout_rmse_ratio"] = _ratio(row["rmse_heldout_px"], row["heldout_rmse_expected_px"])
    if diff:
        row.update(_halves_diff(method, train_obs, rays, maps))
    return row


def _ratio(measured: float, expected: float) -> float:
    """``measured / expected``; NaN where the expectation is unknown or about 0 (exact observations)."""
    return float(measured / expected) if np.isfinite(expected) and expected > EXACT_FIT_PX else float("nan")


def _uncertainty_grid(train_obs, rays: dict | None, step: float) -> np.ndarray:
    """Pixels ``(M, 2)`` of the uncertainty map: the rig's valid-image grid ``rays["q"]`` thinned to ``step``
    px (its own spacing where coarser), else the image's grid at ``step`` px (real images)."""
    if rays is None:
        w, h = train_obs.image_size
        return np.stack(np.meshgrid(np.arange(step / 2, w, step), np.arange(step / 2, h, step)), -1).reshape(-1, 2)
    q = np.asarray(rays["q"], float)
    u = np.unique(q[:, 0])
    base = float(np.min(np.diff(u))) if len(u) > 1 else step
    k = max(1, int(round(step / base)))
    iu, iv = np.round((q - q.min(axis=0)) / base).astype(int).T
    return q[(iu % k == 0) & (iv % k == 0)]


def _uncertainty_columns(cal, train_obs, heldout_obs, heldout_poses: dict, equivalent: dict, rays: dict | None,
                         sigma_axis: float, fixed, options: dict, extra=()) -> dict:
    """The covariance columns of a row (``uncertainty_*``, ``heldout_rmse_*``, ``param_*``, ``train_poses``).

    The calibration is re-linearised at its solution (:func:`~omnibench.methods.uncertainty.linearise`);
    the map is its worst-direction 1-sigma at the median board distance (``rays["depth_m"]``) or, for real
    images, the median distance of the training poses. ``extra``: the method's other residual blocks
    (``Method.extra_residuals``: the rim ring), observations of the linearisation too. An uncertainty that
    cannot be given leaves NaN columns and says why in ``uncertainty_note``; it never fails the row.
    """
    nan = float("nan")
    out = {"noise_sigma_hat_px": nan, "heldout_rmse_expected_px": nan,
           "uncertainty_mean_px": nan, "uncertainty_max_px": nan, "uncertainty_range_m": nan,
           "uncertainty_map": None, "param_sigmas": None, "param_error_sigmas": nan, "uncertainty_note": ""}
    if options.get("poses"):
        out["train_poses"] = json.dumps({str(k): np.asarray(T, float).tolist() for k, T in cal.T_cam_target.items()})
    try:
        # the method's other residual blocks (the rim ring) are observations too, and fix the boards' gauge
        lin = linearise(cal, train_obs, fixed, hold_gauge=not extra, extra=extra)
    except UncertaintyUnavailable as e:
        out["uncertainty_note"] = e.reason
        return out
    if lin.sigma_hat_px < EXACT_FIT_PX:
        out["uncertainty_note"] = "exact observations (round-off residuals): the covariance scales to 0"
    elif not lin.at_minimum:
        out["uncertainty_note"] = (f"not a least-squares minimum of the reprojection error (gradient cosine "
                                   f"{lin.gradient_cosine:.2g}): the prediction is only the linearisation at the "
                                   "method's result")
    out["noise_sigma_hat_px"] = lin.sigma_hat_px
    if rays is not None:
        range_m = float(rays["depth_m"])
    else:
        range_m = float(np.median([np.linalg.norm(np.asarray(T)[:3, 3]) for T in cal.T_cam_target.values()]))
    q = _uncertainty_grid(train_obs, rays, float(options.get("grid_step", 16)))
    sigma = worst_sigma(projection_covariance(cal, lin, q, range_m))
    finite = sigma[np.isfinite(sigma)]
    out.update(uncertainty_range_m=range_m,
               uncertainty_mean_px=float(finite.mean()) if finite.size else nan,
               uncertainty_max_px=float(finite.max()) if finite.size else nan,
               uncertainty_map=json.dumps({"u": q[:, 0].tolist(), "v": q[:, 1].tolist(),
                                           "px": [None if not np.isfinite(x) else round(float(x), 5) for x in sigma]}))
    sigmas = lin.param_sigmas()
    out["param_sigmas"] = json.dumps(sigmas)
    out["param_error_sigmas"] = parameter_error_sigmas(cal.model, cal.params, sigmas, equivalent)
    traces = [heldout_intrinsics_trace(cal, lin, v, heldout_poses[v.view])
              for v in heldout_obs.views if v.view in heldout_poses]
    # the covariance is scaled by the residuals' noise estimate; the expectation takes the observations' noise
    # where it is known (the truth: points and images mode), so that both terms carry the same noise
    noise = sigma_axis if np.isfinite(sigma_axis) else lin.sigma_hat_px
    scale = (noise / lin.sigma_hat_px) ** 2 if lin.sigma_hat_px > EXACT_FIT_PX else 0.0
    expected = expected_heldout_rmse_px(noise, [n for n, _ in traces], [t * scale for _, t in traces])
    out["heldout_rmse_expected_px"] = expected
    return out


def _heldout_metrics(row: dict, cal, heldout_obs, rays: dict | None, maps: bool) -> dict:
    """The held-out columns of ``row`` (each view posed with the intrinsics fixed) and the ray-angle ones;
    returns the held-out poses ``{view: T_cam_target}``.

    A view that cannot be posed counts its corners as invalid, and ``row["reason"]`` names it.
    """
    poses, pose_failures = {}, []
    for v in heldout_obs.views:
        try:
            poses[v.view] = cal.solve_pose(v)
        except CalibrationFailed as e:
            pose_failures.append(f"view {v.view}: {e.reason}")
    posed = [v for v in heldout_obs.views if v.view in poses]
    e_held, n_invalid = reprojection_errors(cal, posed, poses)
    row["rmse_heldout_px"] = rmse_px(e_held)
    row["heldout_median_px"] = percentile(e_held, 50)
    row["heldout_p95_px"] = percentile(e_held, 95)
    per_view, k = [], 0
    for v in posed:
        per_view.append(rmse_px(e_held[k:k + len(v)]))
        k += len(v)
    row["heldout_view_rmse_px"] = json.dumps(per_view)
    if maps:
        row["heldout_residuals"] = _residual_vectors(cal, posed, poses)
    if rays is not None:
        ra = ray_angle_errors(cal, rays, per_pixel=maps)
        if maps:
            ang = ra.pop("angles_deg")
            row["ray_angle_map"] = json.dumps({"u": rays["q"][:, 0].tolist(), "v": rays["q"][:, 1].tolist(),
                                               "deg": [None if not np.isfinite(a) else round(float(a), 5) for a in ang]})
        row.update(ra)
    n_held = sum(len(v) for v in heldout_obs.views)
    row["heldout_invalid_frac"] = (n_invalid + sum(len(v) for v in heldout_obs.views if v.view not in poses)) / max(n_held, 1)
    row["heldout_views_posed"] = len(posed)
    row["heldout_corners_used"] = int(np.count_nonzero(np.isfinite(e_held)))
    if pose_failures:
        row["reason"] = (f"{len(pose_failures)} of {len(heldout_obs.views)} held-out views could not be posed "
                         "(their corners count as invalid): " + "; ".join(pose_failures))
    return poses


def _residual_vectors(cal, posed, poses) -> str:
    """JSON ``[[u, v, du, dv], ...]`` (px) of the held-out corners, for the report's residual figure."""
    res = []
    for v in posed:
        q_hat, valid = cal.project_view(poses[v.view], v.object_points)
        d = np.where(valid[:, None], q_hat - v.image_points, np.nan)
        res += [[round(float(a), 2), round(float(b), 2), round(float(c), 5), round(float(e), 5)]
                for (a, b), (c, e) in zip(v.image_points, d)]
    return json.dumps(res)


def _halves_diff(method, train_obs, rays, maps: bool = False) -> dict:
    """Projection difference between calibrations on the even and the odd training views.

    ``maps`` adds the per-pixel difference (``projection_diff_map``: ``u``,
    ``v``, ``px``) for the report's heat maps.
    """
    ids = train_obs.view_ids
    halves = [train_obs.subset(ids[0::2]), train_obs.subset(ids[1::2])]
    if min(len(h.views) for h in halves) < method.min_views:
        return {"projection_diff_px": float("nan"), "diff_note": "too few views for two halves"}
    try:
        cal_a, cal_b = (method.calibrate(h) for h in halves)
    except CalibrationFailed as e:
        return {"projection_diff_px": float("nan"), "diff_note": f"a half failed: {e.reason}"}
    if rays is not None:
        q = rays["q"]
    else:
        w, h = train_obs.image_size
        q = np.stack(np.meshgrid(np.arange(8, w, 16.0), np.arange(8, h, 16.0)), -1).reshape(-1, 2)
    d = projection_diff(cal_a, cal_b, q)
    px = d.pop("diff_px")
    if maps:
        d["projection_diff_map"] = json.dumps({"u": q[:, 0].tolist(), "v": q[:, 1].tolist(),
                                               "px": [None if not np.isfinite(x) else round(float(x), 5) for x in px]})
    return d


def run_task(payload: dict) -> dict:
    """One calibration task (module-level so that executors can ship it)."""
    from omnibench.methods import METHODS
    from omnibench.methods.base import build_method

    cls = METHODS.get(payload["method"])
    kwargs = payload.get("method_kwargs", {})
    method = build_method(cls, {"kind": payload["method"], **kwargs})
    return evaluate(method, payload["train"], payload["heldout"], payload["equivalent"], payload.get("rays"),
                    payload.get("maps", False), payload.get("diff", False), payload.get("noise_px"),
                    payload.get("uncertainty"))
