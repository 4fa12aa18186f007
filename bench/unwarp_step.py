"""The unwarping step (``[suite.unwarp]``): Jeng and Tsai's Figs. 12 and 13, measured.

After the calibrations, :func:`run_unwarp` renders the pseudo scene
(:mod:`omnibench.renderers.jeng_tsai_scene`) once through the suite's rig,
rebuilds the named calibrations from their main-split results rows, unwarps
the top view and the four side views of the paper's section 5.1 with each
(:mod:`omnibench.bench.unwarp_views`: :func:`top_view`, :func:`side_view`,
:func:`unwarp`) and with the rig's true geometry, and writes::

    OUT/unwarp/omni.png              the rendered omni-image (linear radiance, 8 bit)
    OUT/unwarp/<calibration>__<view>.png
    OUT/unwarp/unwarp.json           geometry, alignments and the numbers below
    OUT/unwarp/unwarp.csv            the numbers, one row per calibration and view

Frames. The view planes are built in the hyperbolic models' frame (the mirror
frame with z reversed, the frame of :func:`top_view`: the scene below the
mirror at ``+z``). Each calibration's own frame is tied to it as the
ray-angle metric does (``reports/metrics.py``, ``ray_angle_errors``): over a
16 px grid of the rig's valid image, its rays are aligned to the true ones by
the best rotation (Procrustes). The non-central model's ray directions are
turned onto the true directions about the mirror axis only (its one
unobservable turn, ``rz``; the mirror fixes the rest); a central model's
bearings onto the true bearings from the mirror's inner focus to the rays
``ground_depth_m`` away, by any orthogonal matrix, its single viewpoint at
that focus (the single-viewpoint assumption). ``svp-nominal`` is the paper's
Eq. (1) (Figs. 12(d-f), 13(e, f)): the rig's mirror and camera intrinsics,
the camera assumed perfectly aligned, no alignment fitted.

The numbers (:data:`NUMBERS`, each with its unit) compare a calibration's
unwarping with the truth:

- **unwarping error**, over every output pixel of a view with world point
  ``P`` on the view plane that both the rig and the calibration can map:
  ``omni_px = |q_cal(P) - q_rig(P)|`` (omni-image pixels), and
  ``ray_deg``: the angle between the true ray of pixel ``q_cal(P)`` (the
  pixel the calibration samples) and the direction from that ray's mirror
  point to ``P``: how far off ``P`` the sampled pixel really looks.
- **straightness of the wall's vertical lines** in the side views whose
  planes hold them: for points ``E`` along each line, the view pixel ``s``
  where the line appears, i.e. ``q_cal(P(s)) = q_rig(E)`` (Newton), a total
  least squares line through them; ``straight_px``: the points' distances to
  it (view pixels), ``slant_deg``: its angle from the view's vertical,
  ``shift_px``: ``|s - s_true|`` (the truth shows the line where it stands).
  The truth gives 0 for all three.
"""

from __future__ import annotations

import json
import re
import shutil
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from omnibench.conventions import normalize, rotvec_to_matrix

_FLIP = np.array([1.0, 1.0, -1.0])  # mirror frame <-> the hyperbolic models' frame
_LINE_SAMPLES = 11
_NEWTON_ITERS = 20

#: every number written, with its unit and definition (see the module docstring)
NUMBERS = {
    "valid_frac": ("1", "fraction of the view's pixels both the rig and the calibration can map"),
    "omni_px_mean": ("px", "mean |q_cal(P) - q_rig(P)| over the view's pixels, omni-image pixels"),
    "omni_px_max": ("px", "largest |q_cal(P) - q_rig(P)|"),
    "ray_deg_mean": ("deg", "mean angle between the true ray of pixel q_cal(P) and the direction to P"),
    "ray_deg_max": ("deg", "largest such angle"),
    "lines": ("lines", "wall vertical lines measured in the view (side views holding the wall)"),
    "straight_px_rms": ("px", "RMS distance of the unwarped line points to their fitted line, view pixels"),
    "straight_px_max": ("px", "largest such distance"),
    "slant_deg_mean": ("deg", "mean |angle| of the fitted lines from the view's vertical"),
    "slant_deg_max": ("deg", "largest |angle|"),
    "shift_px_mean": ("px", "mean |s - s_true| of the line points, view pixels"),
}


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_")


# -- the views ----------------------------------------------------------------------
def paper_views(spec: dict) -> dict[str, np.ndarray]:
    """The top view ``R_T`` and the four side views of sec. 5.1, plane points ``(rows, cols, 3)``, model frame.

    Side views (a-d) span the azimuths 1.5-2.0 pi, 1.0-1.5 pi, 0.5-1.0 pi and
    0-0.5 pi (mirror frame x-y); their windows are centred
    ``side_centre_depth_m`` below the mirror.
    """
    from .unwarp_views import side_view, top_view

    shape = (spec["view_height"], spec["view_width"])
    views = {"top": top_view(spec["ground_depth_m"], spec["top_size_m"], shape)}
    for label, lo in (("side-a", 1.5), ("side-b", 1.0), ("side-c", 0.5), ("side-d", 0.0)):
        P = side_view((lo + 0.25) * np.pi, spec["side_distance_m"], spec["side_width_m"], spec["side_height_m"], shape)
        views[label] = P + np.array([0.0, 0.0, spec["side_centre_depth_m"]])
    return views


def _plane(P: np.ndarray):
    """The affine map of view pixels ``s = (col, row)`` to plane points: ``(P00, d_col, d_row, normal)``."""
    d_col, d_row = P[0, 1] - P[0, 0], P[1, 0] - P[0, 0]
    return P[0, 0], d_col, d_row, normalize(np.cross(d_col, d_row))


# -- the calibrations, in the model frame ---------------------------------------------
class Unwarper:
    """A projection of model-frame points ``(..., 3)`` to omni pixels: the truth or an aligned calibration."""

    def __init__(self, name: str, kind: str, fn, info: dict):
        self.name, self.kind, self._fn, self.info = name, kind, fn, info

    def project(self, p_model: np.ndarray):
        return self._fn(np.asarray(p_model, dtype=float))


def truth_unwarper(rig) -> Unwarper:
    return Unwarper("truth", "truth", lambda p: rig.project(p * _FLIP),
                    {"what": "the rig's exact geometry (rig.project)"})


def _true_bearings(rig, depth_m: float, directions: bool):
    """A 16 px grid of the valid image and, model frame, its rays' directions (``directions``) or the
    bearings from the inner focus (the single viewpoint) to where each ray is at ``depth_m``."""
    q = rig.valid_region(step=16)
    o, d, ok = rig.trace(q)
    q, o, d = q[ok], o[ok], d[ok]
    return q, normalize(d if directions else o + depth_m * d) * _FLIP


def aligned_unwarper(cal, rig, kind: str, depth_m: float, name: str | None = None) -> Unwarper:
    """``cal`` tied to the model frame by the best rotation of its bearings onto the true ones.

    ``kind`` ``non-central``: a turn about the mirror axis (the model's gauge);
    ``central``: any orthogonal matrix (Procrustes; the viewpoint at the inner focus);
    ``nominal``: none (the calibration's frame is taken as the model frame).
    """
    if kind == "nominal":
        R = np.eye(3)
    else:
        q, v_true = _true_bearings(rig, depth_m, directions=kind == "non-central")
        v, ok = cal.unproject(q)
        ok &= np.all(np.isfinite(v), axis=-1)
        a, b = v[ok], v_true[ok]
        if kind == "non-central":
            cross = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
            alpha = np.arctan2(cross, np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
            R = rotvec_to_matrix([0.0, 0.0, alpha])
        else:
            U, _, Vt = np.linalg.svd(b.T @ a)
            R = U @ Vt  # R v_cal ~ v_true
    proper = bool(np.linalg.det(R) > 0)
    turn = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))) if proper else None
    info = {"R_model_cal": R.round(9).tolist(), "turn_deg": turn, "proper": proper,
            "method": cal.method, "model": cal.model, "params": cal.params}
    return Unwarper(name or cal.method, kind, lambda p: cal.project(p @ R), info)  # R^T p, row vectors


def nominal_svp(rig):
    """The paper's Eq. (1): the rig's own mirror and intrinsics, the camera assumed aligned (unified model)."""
    from omnibench.methods.base import Calibration
    from omnibench.renderers.rigs import load_rig

    table = rig.to_dict()
    table["misalignment"] = {"rotation": [0.0, 0.0, 0.0], "translation": [0.0, 0.0, 0.0]}
    eq = load_rig(table).equivalent()
    if not eq or "ucm" not in eq:
        return None
    return Calibration(method="svp-nominal", model="ucm", params=dict(eq["ucm"]))


def calibrations_from_rows(df, spec: dict, suite) -> tuple[list[tuple[str, str, object]], dict]:
    """``[(name, kind, Calibration)]`` rebuilt from the main-split rows, and the skipped ones with reasons."""
    from omnibench.methods.base import Calibration

    modes = [o for o in suite.observations if o["mode"] == spec["obs_mode"]]
    sigma = modes[0]["sigma_px"] if modes else None
    out, skipped = [], {}
    wanted = ([(spec["noncentral"], "non-central")] if spec["noncentral"] else []) + \
        [(m, "central") for m in spec["central"]]
    for name, kind in wanted:
        rows = df[(df["rig"] == spec["rig"]) & (df["method"] == name) & (df["obs_mode"] == spec["obs_mode"])
                  & (df["sigma_px"] == sigma) & (df["split"] == "main") & (df["repetition"] == 0)]
        ok = rows[rows["status"] == "ok"]
        if ok.empty:
            skipped[name] = (f"no successful main-split row ({spec['obs_mode']}, sigma {sigma}): "
                             + (str(rows["status"].iloc[0]) + ": " + str(rows["reason"].iloc[0])[:200]
                                if len(rows) else "no row"))
            continue
        r = ok.iloc[0]
        out.append((name, kind, Calibration(method=name, model=r["model"], params=json.loads(r["params"]))))
    return out, skipped


# -- the numbers ------------------------------------------------------------------------
def unwarp_errors(u: Unwarper, rig, P: np.ndarray, q_true, ok_true) -> dict:
    """``valid_frac``, ``omni_px_*`` and ``ray_deg_*`` of one view (see the module docstring)."""
    q, ok = u.project(P)
    both = ok & ok_true & np.all(np.isfinite(q), axis=-1)
    out = {"valid_frac": float(both.mean())}
    if not both.any():
        return {**out, "omni_px_mean": np.nan, "omni_px_max": np.nan, "ray_deg_mean": np.nan, "ray_deg_max": np.nan}
    e = np.linalg.norm(q[both] - q_true[both], axis=-1)
    o, d, okr = rig.trace(q[both])
    to_p = normalize(P[both] * _FLIP - o)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", normalize(d), to_p), -1.0, 1.0)))[okr]
    return {**out, "omni_px_mean": float(e.mean()), "omni_px_max": float(e.max()),
            "ray_deg_mean": float(ang.mean()) if ang.size else np.nan,
            "ray_deg_max": float(ang.max()) if ang.size else np.nan}


def _solve_view_pixels(u: Unwarper, plane, q_target: np.ndarray, s0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """View pixels ``s (N, 2)`` with ``u.project(P(s)) = q_target`` (Newton, numeric Jacobian), converged mask."""
    P00, dc, dr, _ = plane
    at = lambda s: P00 + s[:, :1] * dc + s[:, 1:] * dr  # noqa: E731
    s, h = s0.astype(float).copy(), 1e-3
    for _ in range(_NEWTON_ITERS):
        q, ok = u.project(at(s))
        r = q - q_target
        qc, okc = u.project(at(s + [h, 0.0]))
        qr, okr = u.project(at(s + [0.0, h]))
        J = np.stack([(qc - q) / h, (qr - q) / h], axis=-1)  # (N, 2 q, 2 s)
        good = ok & okc & okr & np.all(np.isfinite(J), axis=(1, 2)) & (np.abs(np.linalg.det(J)) > 1e-12)
        step = np.zeros_like(s)
        step[good] = np.linalg.solve(J[good], r[good][..., None])[..., 0]
        s -= np.clip(step, -50.0, 50.0)
        if np.all(np.abs(r[good]) < 1e-9):
            break
    q, ok = u.project(at(s))
    return s, ok & (np.linalg.norm(q - q_target, axis=-1) < 1e-6)


def line_straightness(u: Unwarper, rig, plane, lines_model: np.ndarray) -> dict:
    """``lines``, ``straight_px_*``, ``slant_deg_*``, ``shift_px_mean`` of the lines lying in one view plane."""
    P00, dc, dr, _ = plane
    t = np.linspace(0.0, 1.0, _LINE_SAMPLES)
    A = np.stack([dc, dr], axis=1)  # plane coordinates of points on the plane (least squares, exact there)
    dev, slant, shift, used = [], [], [], 0
    for b, top in lines_model:
        E = b + t[:, None] * (top - b)
        s_true = np.linalg.lstsq(A, (E - P00).T, rcond=None)[0].T
        q_E, okE = rig.project(E * _FLIP)
        s, ok = _solve_view_pixels(u, plane, q_E, s_true)
        ok &= okE
        if ok.sum() < 3:
            continue
        used += 1
        pts = s[ok]
        c = pts.mean(axis=0)
        _, _, Vt = np.linalg.svd(pts - c)
        d = Vt[0] if Vt[0][1] >= 0 else -Vt[0]
        dev.append(np.abs((pts - c) @ np.array([-d[1], d[0]])))
        slant.append(abs(np.degrees(np.arctan2(d[0], d[1]))))
        shift.append(np.linalg.norm(pts - s_true[ok], axis=-1))
    if not used:
        return {"lines": 0}
    dev, shift = np.concatenate(dev), np.concatenate(shift)
    return {"lines": used, "straight_px_rms": float(np.sqrt(np.mean(dev**2))), "straight_px_max": float(dev.max()),
            "slant_deg_mean": float(np.mean(slant)), "slant_deg_max": float(np.max(slant)),
            "shift_px_mean": float(shift.mean())}


def lines_in_plane(lines_model: np.ndarray, plane, tol_m: float = 1e-6) -> np.ndarray:
    P00, _, _, n = plane
    d = np.abs((lines_model - P00) @ n)
    return lines_model[np.all(d < tol_m, axis=1)]


# -- the step -----------------------------------------------------------------------------
def run_unwarp(suite, df, out_dir, log=print) -> dict:
    """Render, unwarp and measure (see the module docstring); returns the ``unwarp.json`` document."""
    import cv2

    from .unwarp_views import unwarp
    from omnibench.renderers.jeng_tsai_scene import PseudoScene, render_pseudo_scene
    from omnibench.renderers.scene import to_uint8

    spec = suite.spec["unwarp"]
    t0 = time.perf_counter()
    folder = Path(out_dir) / "unwarp"
    if folder.exists():  # nothing of an earlier run may pass for this one's
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    rig = next(e.rig for e in suite.rigs if e.name == spec["rig"])
    scene = PseudoScene(ground_depth_m=spec["ground_depth_m"])
    image = render_pseudo_scene(rig, scene, spp=spec["spp"], seed=suite.spec["seed"])
    t_render = time.perf_counter() - t0
    cv2.imwrite(str(folder / "omni.png"), to_uint8(image))

    cals, skipped = calibrations_from_rows(df, spec, suite)
    unwarpers = [truth_unwarper(rig)]
    for name, kind, cal in cals:
        unwarpers.append(aligned_unwarper(cal, rig, kind, spec["ground_depth_m"], name))
    if spec["nominal_svp"]:
        cal = nominal_svp(rig)
        if cal is None:
            skipped["svp-nominal"] = "the rig has no unified-model equivalent when aligned"
        else:
            unwarpers.append(aligned_unwarper(cal, rig, "nominal", spec["ground_depth_m"], "svp-nominal"))

    views = paper_views(spec)
    lines_model = scene.vertical_lines() * _FLIP
    rows = []
    for vname, P in views.items():
        q_true, ok_true = rig.project(P * _FLIP)
        plane = _plane(P)
        lines = lines_in_plane(lines_model, plane)
        for u in unwarpers:
            view, _ = unwarp(u, image, P)
            cv2.imwrite(str(folder / f"{_slug(u.name)}__{vname}.png"), to_uint8(view))
            row = {"calibration": u.name, "kind": u.kind, "view": vname, **unwarp_errors(u, rig, P, q_true, ok_true)}
            if len(lines):
                row.update(line_straightness(u, rig, plane, lines))
            rows.append(row)
    rows += [_pooled(u, [r for r in rows if r["calibration"] == u.name]) for u in unwarpers]
    seconds = time.perf_counter() - t0
    doc = {
        "rig": spec["rig"], "obs_mode": spec["obs_mode"], "spec": spec, "scene": asdict(scene),
        "image_size": list(rig.image_size), "views": {k: list(v.shape[:2]) for k, v in views.items()},
        "calibrations": [{"name": u.name, "kind": u.kind, **u.info} for u in unwarpers],
        "skipped": skipped, "numbers": {k: {"unit": a, "doc": b} for k, (a, b) in NUMBERS.items()},
        "rows": rows, "seconds": {"render": t_render, "total": seconds},
    }
    (folder / "unwarp.json").write_text(json.dumps(doc, indent=1, default=_json_default))
    import pandas as pd

    pd.DataFrame(rows).to_csv(folder / "unwarp.csv", index=False)
    log(f"[unwarp] {spec['rig']}: {len(unwarpers)} unwarpings x {len(views)} views in {seconds:.1f} s "
        f"(render {t_render:.1f} s)" + (f"; skipped {', '.join(skipped)}" if skipped else ""))
    return doc


def _pooled(u: Unwarper, rows: list[dict]) -> dict:
    """The ``view = "all"`` row: every view's pixels and every measured line together.

    Means are weighted by the valid pixels (line numbers: by the lines) behind them; the RMS is
    pooled as a mean of squares; maxima are maxima.
    """
    def wmean(key, weight, square=False):
        pairs = [(r[key] ** 2 if square else r[key], weight(r)) for r in rows
                 if np.isfinite(r.get(key, np.nan)) and weight(r) > 0]
        return float(sum(v * w for v, w in pairs) / sum(w for _, w in pairs)) if pairs else np.nan

    def wmax(key):
        vals = [r[key] for r in rows if np.isfinite(r.get(key, np.nan))]
        return float(max(vals)) if vals else np.nan

    out = {"calibration": u.name, "kind": u.kind, "view": "all",
           "valid_frac": float(np.mean([r["valid_frac"] for r in rows]))}
    for k in ("omni_px", "ray_deg"):
        out[f"{k}_mean"], out[f"{k}_max"] = wmean(f"{k}_mean", lambda r: r["valid_frac"]), wmax(f"{k}_max")
    lined = [r for r in rows if r.get("lines")]
    if lined:
        out["lines"] = int(sum(r["lines"] for r in lined))
        ms = wmean("straight_px_rms", lambda r: r["lines"])
        out["straight_px_rms"] = (float(np.sqrt(wmean("straight_px_rms", lambda r: r["lines"], square=True)))
                                  if np.isfinite(ms) else np.nan)
        out["straight_px_max"] = wmax("straight_px_max")
        out["slant_deg_mean"] = wmean("slant_deg_mean", lambda r: r["lines"])
        out["slant_deg_max"] = wmax("slant_deg_max")
        out["shift_px_mean"] = wmean("shift_px_mean", lambda r: r["lines"])
    return out


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


__all__ = ["NUMBERS", "run_unwarp", "paper_views", "truth_unwarper", "aligned_unwarper", "nominal_svp",
           "unwarp_errors", "line_straightness", "calibrations_from_rows"]
