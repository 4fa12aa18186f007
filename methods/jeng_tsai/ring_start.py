"""The paper's start from the rim ring (their sec. 3.2-3.3): the camera from Tsai's method, then every board posed.

Tsai's coplanar method with ``f`` known, as the paper assumes: here the
focal length of the central fit (``f = f_u (b^2 + c^2) / a^2``), since a ring
seen along its axis cannot give ``f`` and ``T_z`` apart (measured:
``tests/test_rim_ring.py``); the principal point at the image centre (their
``C_x = w / 2``, in OpenCV pixel centres ``(w - 1) / 2``). The central fit's
``f`` is biased where the camera is far from aligned, so Tsai's method also
runs with ``f`` free (square pixels); of the two starts, each with its boards
posed through the exact model, the one whose boards and ring reproject
closer is kept (``info["ring_focal"]``). A statistical test on the ring alone
chose wrongly: with the principal point held at the image centre the ring's
own ``f`` absorbs that error (measured: 147 px instead of 780 at 0.5 px on the
central rig, preferred by a likelihood-ratio test at 99.9 %).
"""

from __future__ import annotations

import time

import numpy as np

from omnibench.errors import CalibrationFailed
from omnibench.observations import RIM_RING

from ..base import Calibration
from ..pose import solve_pose
from .ring import ring_pixels, ring_start_params
from .tsai_coplanar import tsai_coplanar

MIN_RING_POINTS = 6
#: boards on which the two rim-ring starts (f from the central fit / from the ring) compete
_START_JUDGE_VIEWS = 4


class RingStartFailed(CalibrationFailed):
    """The rim-ring start is impossible here; ``reason`` is what ``info["ring_start_failed"]`` records."""


def model_calibration(method: str, cls, params) -> Calibration:
    """A :class:`Calibration` of model class ``cls`` at parameters ``params (14,)``, without poses."""
    return Calibration(method=method, model=cls.name, params=cls.params_to_dict(params))


def pose_views(method: str, cls, params, views, poses, always: bool = False) -> list:
    """Board poses ``T_cam_target (4, 4)`` through the model at ``params``, one per view.

    ``poses`` the starts (None: a linear pose from the bearings). A start that
    projects every corner is kept as it is unless ``always``; where the
    refinement fails the start is kept (and without a start, the failure is raised).
    """
    cal = model_calibration(method, cls, params)
    out = []
    for v, T in zip(views, poses):
        if T is not None and not always and cal.project(v.object_points @ T[:3, :3].T + T[:3, 3])[1].all():
            out.append(T)
            continue
        try:
            out.append(solve_pose(cal, v.object_points, v.image_points, T_init=T))
        except CalibrationFailed:
            if T is None:
                raise
            out.append(T)
    return out


def start_cost(method: str, cls, params, views, poses, ring) -> float:
    """Sum of squared pixel residuals (px^2) of the boards and the ring at a start (inf off the domain)."""
    cal = model_calibration(method, cls, params)
    total = float(np.sum((ring_pixels(cls, params, ring.object_points) - ring.image_points) ** 2))
    for v, T in zip(views, poses):
        q, ok = cal.project(v.object_points @ T[:3, :3].T + T[:3, 3])
        if not ok.all():
            return float("inf")
        total += float(np.sum((q - v.image_points) ** 2))
    return total if np.isfinite(total) else float("inf")


def _observed_ring(observations):
    """The observations' rim ring, if there are enough of its points for Tsai's method."""
    ring = observations.extra.get(RIM_RING)
    if ring is None:
        raise RingStartFailed("no rim ring observed (the dataset has none)")
    if len(ring) < MIN_RING_POINTS:
        raise RingStartFailed(f"{len(ring)} rim-ring points observed, need {MIN_RING_POINTS}")
    return ring


def _tsai_candidates(ring, principal_point, central_params, distortion) -> list[tuple[str, dict]]:
    """``[(source of f, Tsai's result)]``: ``f`` from the central fit (where there is one) and from the ring."""
    candidates = []
    if central_params is not None:
        focal = (float(central_params[0]), float(central_params[1]))
        try:
            candidates.append(("the central fit", tsai_coplanar(ring.object_points, ring.image_points,
                                                                principal_point, focal, distortion=distortion)))
        except CalibrationFailed as e:
            raise RingStartFailed(f"Tsai's coplanar method failed on the rim ring ({e})") from None
    # f free too, with square pixels (their S_x = w_i / w_s, S_y = h_i / h_s: the sensor's data):
    # a ring tilted about an image axis gives one focal length, not two
    try:
        candidates.append(("the ring", tsai_coplanar(ring.object_points, ring.image_points, principal_point, None,
                                                     aspect=1.0, distortion=distortion)))
    except CalibrationFailed:
        pass
    return [(source, tsai) for source, tsai in candidates if tsai["fx"] > 0]


def _judge_indices(n_views: int) -> np.ndarray:
    """Indices of the few boards, spread over the views, on which competing starts are compared."""
    return np.unique(np.linspace(0, n_views - 1, min(n_views, _START_JUDGE_VIEWS)).round().astype(int))


def _best_start(method, cls, candidates, mirror, principal_point, views, central_poses, ring, choice):
    """The candidate whose boards and ring reproject closest: ``(cost, source, tsai, params, poses)``.

    Posing the boards through the exact model is the cost of this step, so
    where two candidates compete they are compared on a few boards only;
    ``poses`` then holds the winner's poses of those boards, by view index.
    ``choice`` records the costs (``info["ring_focal"]``).
    """
    judge = _judge_indices(len(views))
    on_few = len(candidates) > 1 and len(judge) < len(views)
    indices = judge if on_few else np.arange(len(views))
    j_views, j_poses = [views[i] for i in indices], [central_poses[i] for i in indices]
    best = None
    for source, tsai in candidates:
        params = ring_start_params(cls, tsai, *mirror, *principal_point)
        try:
            poses = pose_views(method, cls, params, j_views, j_poses, always=True)
            cost = start_cost(method, cls, params, j_views, poses, ring)
        except CalibrationFailed:  # a board this start cannot pose
            poses, cost = None, float("inf")
        if source == "the ring":
            choice["ring_f_px"], choice["ring_cost_px2"] = tsai["fx"], cost
        else:
            choice["central_cost_px2"] = cost
        if best is None or cost < best[0]:
            best = (cost, source, tsai, params, dict(zip(indices.tolist(), poses or [])))
    return best


def ring_start(method: str, cls, observations, central_params, mirror, views, central_poses, distortion: bool,
               info: dict):
    """The rim-ring start: ``(params (14,), board poses)``; RingStartFailed with the reason where impossible.

    ``central_params`` the central fit's model parameters (None: it failed),
    ``mirror`` ``(a, b, rim_radius)`` metres, ``central_poses`` the central
    fit's board poses (or None each); ``distortion``: ``kappa`` free in
    Tsai's method. Records ``info["ring_focal"]``, ``info["start"]`` and
    ``info["ring_start"]``.
    """
    ring = _observed_ring(observations)
    w, h = observations.image_size
    pp = (0.5 * (w - 1), 0.5 * (h - 1))
    t0 = time.perf_counter()
    candidates = _tsai_candidates(ring, pp, central_params, distortion)
    choice = {"central_f_px": float(central_params[0]) if central_params is not None else None}
    best = _best_start(method, cls, candidates, mirror, pp, views, central_poses, ring, choice)
    info["ring_focal"] = choice
    if best is None or not np.isfinite(best[0]):
        raise RingStartFailed("no rim-ring start reprojects every board corner")
    _, source, tsai, params, posed = best
    rest = [i for i in range(len(views)) if i not in posed]
    try:  # each board is posed on its own: those posed while judging are the same poses
        posed.update(zip(rest, pose_views(method, cls, params, [views[i] for i in rest],
                                          [central_poses[i] for i in rest], always=True)))
    except CalibrationFailed as e:
        raise RingStartFailed(f"a board could not be posed from the rim-ring start ({e.reason})") from None
    info["start"] = (f"rim-ring: Tsai's coplanar method on {len(ring)} of {ring.meta['marks']} ring points "
                     f"(f from {source}, principal point at the image centre, kappa "
                     f"{'free' if distortion else 'fixed at 0'})")
    info["ring_start"] = {"params": cls.params_to_dict(params), "rms_px": tsai["rms_px"], "nfev": tsai["nfev"],
                          "points": len(ring), "seconds": time.perf_counter() - t0,
                          "R_cam_base": tsai["R"].tolist(), "T_cam_base_m": tsai["T"].tolist()}
    return params, [posed[i] for i in range(len(views))]


__all__ = ["MIN_RING_POINTS", "RingStartFailed", "model_calibration", "pose_views", "ring_start", "start_cost"]
