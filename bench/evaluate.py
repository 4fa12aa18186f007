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


def evaluate(method, train_obs, heldout_obs, equivalent: dict, rays: dict | None = None,
             maps: bool = False, diff: bool = False) -> dict:
    """Calibrate on ``train_obs``; metrics of the training and held-out views.

    ``rays``: the rig's true bearings on a pixel grid (``renderers/truth.py``)
    for the ray-angle metrics; None for real images. ``maps`` adds the
    per-pixel ray-angle map and the held-out residual vectors (for the
    report's figures). ``diff`` adds the projection difference of two
    calibrations from disjoint halves of the training views.

    ``status`` is ``ok``, ``failed`` (the method raised CalibrationFailed: a
    result, with its reason) or ``error`` (anything else: a bug, with the
    exception).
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
    e_train, _ = reprojection_errors(cal, used, cal.T_cam_target)
    row["rmse_train_px"] = rmse_px(e_train)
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
        res = []
        for v in posed:
            q_hat, valid = cal.project_view(poses[v.view], v.object_points)
            d = np.where(valid[:, None], q_hat - v.image_points, np.nan)
            res += [[round(float(a), 2), round(float(b), 2), round(float(c), 5), round(float(e), 5)]
                    for (a, b), (c, e) in zip(v.image_points, d)]
        row["heldout_residuals"] = json.dumps(res)
    if rays is not None:
        ra = ray_angle_errors(cal, rays["q"], rays["v"], per_pixel=maps)
        if maps:
            ang = ra.pop("angles_deg")
            row["ray_angle_map"] = json.dumps({"u": rays["q"][:, 0].tolist(), "v": rays["q"][:, 1].tolist(),
                                               "deg": [None if not np.isfinite(a) else round(float(a), 5) for a in ang]})
        row.update(ra)
    n_held = sum(len(v) for v in heldout_obs.views)
    row["heldout_invalid_frac"] = (n_invalid + sum(len(v) for v in heldout_obs.views if v.view not in poses)) / max(n_held, 1)
    if pose_failures:
        row["reason"] = "; ".join(pose_failures)
    row.update(parameter_errors(cal.model, cal.params, equivalent))
    row["params"] = json.dumps(cal.params)
    if len(cal.params) <= 16:  # one column per parameter; generic models (splined) only in "params"
        for k, val in cal.params.items():
            row[f"p_{k}"] = val
    row["info"] = json.dumps(cal.info, default=str)
    if diff:
        row.update(_halves_diff(method, train_obs, rays, maps))
    return row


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
                    payload.get("maps", False), payload.get("diff", False))
