"""Ground-truth rays on a pixel grid, for model-independent accuracy metrics.

:func:`ray_grid` samples the rig's valid image region and gives each pixel's
true bearing. For a central rig that is the ray's direction (all rays share
the viewpoint). For a non-central rig there is no single viewpoint: the
bearings are taken from the point closest, in least squares, to all the rays
(the best central approximation's centre) to where each ray is at
``depth_m`` (the working distance, e.g. the median board distance), which is
what a central calibration at that distance should predict. It also gives the
true rays themselves (origin and direction), which the ray-angle metric
compares at the suite's board distances (``reports/metrics.py``).

:func:`caustic_extent` says how far from central a rig is: where its rays
pass closest to the rig frame's z axis (the mirror's or the lens's axis),
the spread of those points along the axis and away from it.
"""

from __future__ import annotations

import numpy as np

from omnibench.conventions import normalize


def closest_point_to_rays(o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The point ``(3,)`` minimising the summed squared distance to lines ``o + t d``."""
    d = normalize(d)
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]  # projectors orthogonal to each ray
    A = P.sum(axis=0)
    b = np.einsum("nij,nj->i", P, o)
    return np.linalg.lstsq(A, b, rcond=None)[0]


def ray_grid(rig, step: int = 16, depth_m: float = 1.0) -> dict:
    """The rig's true rays on a ``step`` px grid of its valid region (rig frame, metres).

    ``{"q": (M, 2) px, "o": (M, 3) ray origins, "d": (M, 3) unit ray
    directions, "v": (M, 3) unit bearings, "centre": (3,), "central": bool,
    "depth_m": float}``. ``o, d`` are the rays as the rig traces them (a
    mirror rig's: the reflection point and the reflected direction); ``v``
    the bearing a central calibration should predict: ``d`` for a central
    rig, else the bearing from ``centre`` (the point closest to all rays) to
    the ray's point ``o + depth_m d``. ``centre``: for a central rig the
    rays' mean origin (not used by ``v``).
    """
    q = rig.valid_region(step=step)
    o, d, valid = rig.trace(q)
    q, o, d = q[valid], o[valid], d[valid]
    if rig.central:
        centre = o.mean(axis=0)
        v = normalize(d)
    else:
        centre = closest_point_to_rays(o, d)
        v = normalize(o + depth_m * d - centre)
    return {"q": q, "o": o, "d": normalize(d), "v": v, "centre": centre, "central": bool(rig.central),
            "depth_m": float(depth_m)}


def caustic_extent(rig, step: int = 8) -> dict:
    """The spread of the rays' closest points to the rig frame's z axis, over the valid region.

    Each pixel's ray, as a line (extended backwards too: a mirror's
    reflected rays meet behind it), has a point nearest the axis; for a
    central rig on its axis they all coincide. Returns ``{"axis": "z",
    "rays": N, "axial_m": [z_min, z_max], "axial_extent_m", "axial_5_95_m"
    (the 5th and 95th percentiles: rays nearly along the axis meet it far
    off, from tiny tilts), "radial_max_m" (their largest distance from the
    axis), "centre_m" (the point nearest all rays, least squares),
    "miss_max_m" (the rays' largest distance from it)}``. Rays within 1e-6
    rad of parallel to the axis have no nearest point and are left out.
    """
    q = rig.valid_region(step=step)
    o, d, valid = rig.trace(q)
    o, d = o[valid], normalize(d[valid])
    dxy = np.hypot(d[:, 0], d[:, 1])
    ok = dxy > 1e-6
    o_, d_ = o[ok], d[ok]
    t = -np.einsum("ij,ij->i", o_[:, :2], d_[:, :2]) / dxy[ok] ** 2
    p = o_ + t[:, None] * d_
    centre = closest_point_to_rays(o, d)
    miss = np.linalg.norm(np.cross(centre - o, d), axis=-1)
    z0, z1 = float(p[:, 2].min()), float(p[:, 2].max())
    return {"axis": "z", "rays": int(ok.sum()), "axial_m": [z0, z1], "axial_extent_m": z1 - z0,
            "axial_5_95_m": [float(x) for x in np.percentile(p[:, 2], [5, 95])],
            "radial_max_m": float(np.hypot(p[:, 0], p[:, 1]).max()), "centre_m": centre.tolist(),
            "miss_max_m": float(miss.max())}
