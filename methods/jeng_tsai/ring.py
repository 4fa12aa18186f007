"""The rim ring's geometry for the ``hyperbolic-noncentral`` model: its pixels, the start it gives, the gauge it fixes.

The ring (``Observations.extra["rim_ring"]``, a :class:`~omnibench.observations.PointBlock`) is a paper
ring on the mirror's rim, seen directly by the camera (not in the mirror).
Its points are given in the base frame: the mirror frame moved along the
axis to the rim's plane, ``p_mirror = p_base + (0, 0, d)`` with ``d`` the
rim's height (:func:`rim_height`). ``cls`` is the model class
(:class:`~omnibench.methods.models.hyperbolic_noncentral.HyperbolicNonCentralModel`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from omnibench.conventions import make_T, matrix_to_rotvec, rotvec_to_matrix


def rim_height(a: float, b: float, rim: float) -> float:
    """The rim's ``z`` in the mirror frame (metres): ``-c + b sqrt(1 + rim^2 / a^2)``, ``c = sqrt(a^2 + b^2)``."""
    return -np.hypot(a, b) + b * np.sqrt(1.0 + rim * rim / (a * a))


def ring_start_params(cls, tsai: dict, a: float, b: float, rim: float, cx: float, cy: float) -> np.ndarray:
    """The model's parameters ``(14,)`` from the ring's pose (their sec. 3.3, eqs. 10-11).

    ``tsai`` a result of :func:`~omnibench.methods.jeng_tsai.tsai_coplanar.tsai_coplanar`:
    ``p_cam = R p_base + T``; with ``p_mirror = p_base + (0, 0, d)`` the
    camera's rotation in the mirror frame is ``R^T`` and its centre
    ``-R^T T + (0, 0, d)``; the model's ``t`` is that centre's offset from the
    outer focus ``(0, 0, -2c)`` (no sign reversal of single angles, as their
    eq. 11 approximates).
    """
    c = np.hypot(a, b)
    d = rim_height(a, b, rim)
    R_mirror_cam = tsai["R"].T
    t = -R_mirror_cam @ tsai["T"] + np.array([0.0, 0.0, d + 2.0 * c])
    params = np.zeros(len(cls.param_names))
    params[:8] = [tsai["fx"], tsai["fy"], cx, cy, tsai["kappa"], a, b, rim]
    params[8:11] = matrix_to_rotvec(R_mirror_cam)
    params[11:14] = t
    return params


def ring_pixels(cls, params, P_base) -> np.ndarray:
    """Pixels ``(K, 2)`` of ring points ``P_base (K, 3)`` (base frame, metres) seen directly by the model's camera."""
    params = np.asarray(params, dtype=float)
    fx, fy, cx, cy, kappa, a, b, rim = params[:8]
    R, _, C = cls._camera(params)
    pc = (np.asarray(P_base, dtype=float) + np.array([0.0, 0.0, rim_height(a, b, rim)]) - C) @ R
    md, _ = cls._distort(pc[:, :2] / pc[:, 2:3], kappa)
    return np.stack([fx * md[:, 0] + cx, fy * md[:, 1] + cy], axis=-1)


def ring_gauge(cls, params, poses, ring) -> tuple[np.ndarray, list, dict]:
    """The turn about the mirror axis that the boards cannot see, from the ring: ``(params, poses, record)``.

    Turning the camera and every board about the axis changes no board pixel
    (:meth:`~omnibench.methods.models.hyperbolic_noncentral.HyperbolicNonCentralModel.rotate_about_axis`)
    but turns the ring's image: the angle minimising the ring's reprojection
    error is applied to the camera and, as ``Rz @ T``, to every board pose (a
    turn about z is the same in the mirror frame and in the model frame,
    which only reverses z).
    """
    def cost(alpha):
        q = ring_pixels(cls, cls.rotate_about_axis(params, alpha), ring.object_points)
        return float(np.sum((q - ring.image_points) ** 2))

    before = np.sqrt(cost(0.0) / max(len(ring), 1))
    alpha = float(minimize_scalar(cost, bounds=(-0.3, 0.3), method="bounded", options={"xatol": 1e-10}).x)
    Rz = make_T(rotvec_to_matrix([0.0, 0.0, alpha]), [0.0, 0.0, 0.0])
    out = cls.rotate_about_axis(params, alpha)
    record = {"turn_rad": alpha, "ring_rms_px_before": float(before),
              "ring_rms_px": float(np.sqrt(cost(alpha) / max(len(ring), 1)))}
    return out, [Rz @ T for T in poses], record


__all__ = ["rim_height", "ring_gauge", "ring_pixels", "ring_start_params"]
