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
from omnibench.reports.metrics import (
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
             maps: bool = False, diff: bool = False, noise_px: float | None = None) -> dict:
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
    truth, for the gate.

    Held-out coverage: ``heldout_views_posed`` of ``views_heldout`` views could
    be posed, ``heldout_corners_used`` corners are in the held-out RMSE; the
    ``reason`` of an ``ok`` row names the views that could not be posed.
    """
    row = {"status": "ok", "reason": "", "views_train": len(train_obs.views), "views_heldout": len(heldout_obs.views)}
    if len(train_obs.views) < method.min_views:
        return {**row, "status": "failed", "reason": f"{len(train_obs.views)} training views, method needs {method.min_views}"}
    t0 = time.perf_counter()
    try:
        cal = method.calibrate(train_obs)
    except CalibrationFailed as e:
        return {**row, "status": "failed", "reason": e.reason, "time_s": time.perf_counter() - t0}
    except Exception as e:  # noqa: BLE001  (recorded, the suite goes on)
        return {**row, "status": "error", "reason": f"{type(e).__name__}: {e}", "time_s": time.perf_counter() - t0,
                "traceback": traceback.format_exc(limit=5)}
    row["time_s"] = time.perf_counter() - t0
    row["views_used"] = len(cal.views_used)
    used = [v for v in train_obs.views if v.view in cal.T_cam_target]
    e_train, n_train_invalid = reprojection_errors(cal, used, cal.T_cam_target)
    row["rmse_train_px"] = rmse_px(e_train)
    row["train_invalid_frac"] = n_train_invalid / max(len(e_train), 1)
    _heldout_metrics(row, cal, heldout_obs, rays, maps)
    row.update(parameter_errors(cal.model, cal.params, equivalent))
    row["params"] = json.dumps(cal.params)
    if len(cal.params) <= 16:  # one column per parameter; generic models (splined) only in "params"
        for k, val in cal.params.items():
            row[f"p_{k}"] = val
    row["info"] = json.dumps(cal.info, default=str)
    gate = sanity_gate(row, cal.params, train_obs.image_size, noise_px)
    if gate is not None:
        note = cal.info.get("gate_note")  # the method's own explanation of a poor result, if it has one
        row["status"], row["reason"] = "failed", "sanity gate: " + gate + (f"; {note}" if note else "") \
            + (f"; {row['reason']}" if row["reason"] else "")
        return row
    if diff:
        row.update(_halves_diff(method, train_obs, rays, maps))
    return row


def _heldout_metrics(row: dict, cal, heldout_obs, rays: dict | None, maps: bool) -> None:
    """The held-out columns of ``row`` (each view posed with the intrinsics fixed) and the ray-angle ones.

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
        ra = ray_angle_errors(cal, rays["q"], rays["v"], per_pixel=maps)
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
                    payload.get("maps", False), payload.get("diff", False), payload.get("noise_px"))
