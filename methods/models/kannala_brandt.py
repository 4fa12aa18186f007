"""Kannala-Brandt equidistant polynomial model (cv2.fisheye's)."""

from __future__ import annotations

import numpy as np

from . import MODELS
from .base import CalibrationExample, CameraModel, DomainExample

_NEWTON_ITERS = 30
_NEWTON_TOL = 1e-13  # on theta_d, radians


@MODELS.register("kannala-brandt")
class KannalaBrandtModel(CameraModel):
    """Kannala-Brandt with four coefficients, the model of ``cv2.fisheye``.

    Parameters ``fx fy cx cy k1 k2 k3 k4`` (pixels; ``k*`` unitless).

    Projection of a camera-frame point ``p = (x, y, z)``::

        r = sqrt(x^2 + y^2)
        theta = atan2(r, z)                              # angle off axis
        theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
        u = fx theta_d x / r + cx
        v = fy theta_d y / r + cy                         # (cx, cy) where r = 0

    ``theta`` comes from ``atan2``, not ``atan(r / z)``: the model itself is
    defined past 90 degrees off axis, although ``cv2.fisheye``'s own functions
    (``projectPoints``, ``undistortPoints``) go through ``x / z`` and cannot
    represent such rays.

    Valid domain: ``p != 0`` and ``0 <= theta < theta_max``, where
    ``theta_max`` is the smaller of ``pi`` and the first positive root of
    ``d theta_d / d theta`` (beyond it ``theta_d`` is not monotonic and
    distinct rays share a pixel).

    Unprojection solves ``theta_d(theta) = |((u - cx)/fx, (v - cy)/fy)|`` on
    ``[0, theta_max)`` by Newton's method safeguarded by bisection
    (vectorised); pixels whose radius lies beyond ``theta_d(theta_max)`` are
    invalid.
    """

    name = "kannala-brandt"
    param_names = ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")
    examples = {
        # small k, but theta_d turns back at 117.5 deg
        "small-k": DomainExample((300.0, 301.0, 515.0, 380.0, 0.02, -0.01, 0.002, -0.0005), 112.0, 120.0),
        "tiny-k": DomainExample((300.0, 301.0, 515.0, 380.0, 0.02, -0.003, 0.001, -0.0001), 165.0, 168.0),
        "equidistant": DomainExample((320.0, 320.0, 511.5, 383.5, 0.0, 0.0, 0.0, 0.0), 179.0, None),
        # theta_d' = 1 - 0.05 theta^4 vanishes at theta = 20^(1/4) rad (121.5 deg)
        "fold": DomainExample((300.0, 300.0, 512.0, 384.0, 0.0, -0.01, 0.0, 0.0), 118.0, 124.0),
    }
    calibration_example = CalibrationExample((250.0, 251.0, 515.0, 380.0, 0.02, -0.003, 0.001, -0.0001), 115.0)
    family = "kannala-brandt"

    @staticmethod
    def _theta_d(theta, k):
        t2 = theta * theta
        return theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))

    @staticmethod
    def _d_theta_d(theta, k):
        t2 = theta * theta
        return 1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])))

    @classmethod
    def theta_max(cls, k) -> float:
        """The end of the monotonic range of ``theta_d``, at most ``pi`` (radians)."""
        k = np.asarray(k, dtype=float).reshape(4)
        # d theta_d / d theta as a polynomial in s = theta^2, highest power first
        roots = np.roots([9.0 * k[3], 7.0 * k[2], 5.0 * k[1], 3.0 * k[0], 1.0]) if np.any(k) else []
        s = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-9 and r.real > 0]
        return float(min([np.pi] + [np.sqrt(x) for x in s]))

    @classmethod
    def project(cls, params, p):
        fx, fy, cx, cy, *k = np.asarray(params, dtype=float).reshape(8)
        p = np.asarray(p, dtype=float)
        r = np.hypot(p[..., 0], p[..., 1])
        theta = np.arctan2(r, p[..., 2])
        valid = (r > 0) | (p[..., 2] > 0)
        valid &= theta < cls.theta_max(k)
        theta_d = cls._theta_d(theta, k)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(r > 0, theta_d / np.where(r > 0, r, 1.0), 0.0)
        q = np.stack([fx * scale * p[..., 0] + cx, fy * scale * p[..., 1] + cy], axis=-1)
        return q, valid

    @classmethod
    def project_jac(cls, params, p, folds=True):
        """``(q, d_q_d_p, d_q_d_params, valid)``, analytic; see :meth:`CameraModel.project_jac`."""
        fx, fy, cx, cy, *k = np.asarray(params, dtype=float).reshape(8)
        q, valid = cls.project(params, p)
        p = np.asarray(p, dtype=float)
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        if not folds:  # theta_d is a polynomial: defined off the backward axis
            with np.errstate(invalid="ignore"):
                valid = (np.hypot(x, y) > 0) | (z > 0)
        r = np.hypot(x, y)
        theta = np.arctan2(r, z)
        on_axis = r == 0
        r_safe = np.where(on_axis, 1.0, r)
        rho2 = np.where(valid, r * r + z * z, 1.0)
        theta_d = cls._theta_d(theta, k)
        d_theta_d = cls._d_theta_d(theta, k)
        # m = (x, y) s with s = theta_d / r (1 / z on the axis)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(on_axis, 1.0 / np.where(valid, z, 1.0), theta_d / r_safe)
            d_s_d_r = np.where(on_axis, 0.0, (d_theta_d * z / rho2 - theta_d / r_safe) / r_safe)
        d_s_d_z = -d_theta_d / rho2
        e_x, e_y = np.where(on_axis, 0.0, x / r_safe), np.where(on_axis, 0.0, y / r_safe)
        d_s_d_p = np.stack([d_s_d_r * e_x, d_s_d_r * e_y, d_s_d_z], axis=-1)
        xy = np.stack([x, y], axis=-1)
        d_m_d_p = xy[..., :, None] * d_s_d_p[..., None, :]
        d_m_d_p[..., 0, 0] += s
        d_m_d_p[..., 1, 1] += s
        # d s / d k_i = theta^(2 i + 1) / r = (theta / r) theta^(2 i)
        theta_over_r = np.where(on_axis, s, theta / r_safe)
        t2 = theta * theta
        d_s_d_k = np.stack([theta_over_r * t2 ** (i + 1) for i in range(4)], axis=-1)
        d_m_d_k = xy[..., :, None] * d_s_d_k[..., None, :]
        f = np.array([fx, fy])[:, None]
        d_q_d_params = np.zeros(q.shape + (8,))
        d_q_d_params[..., 0, 0], d_q_d_params[..., 1, 1] = s * x, s * y
        d_q_d_params[..., 0, 2], d_q_d_params[..., 1, 3] = 1.0, 1.0
        d_q_d_params[..., 4:] = f * d_m_d_k
        return q, f * d_m_d_p, d_q_d_params, valid

    @classmethod
    def unproject(cls, params, q):
        fx, fy, cx, cy, *k = np.asarray(params, dtype=float).reshape(8)
        q = np.asarray(q, dtype=float)
        m_x = (q[..., 0] - cx) / fx
        m_y = (q[..., 1] - cy) / fy
        target = np.hypot(m_x, m_y)
        t_max = cls.theta_max(k)
        valid = np.isfinite(target) & (target < cls._theta_d(t_max, k))
        target = np.where(valid, target, 0.0)

        # theta_d is increasing on [lo, hi] = [0, theta_max]: keep a bracket
        # and fall back to bisection when a Newton step leaves it.
        lo = np.zeros_like(target)
        hi = np.full_like(target, t_max)
        theta = np.minimum(target, 0.5 * t_max)
        for _ in range(_NEWTON_ITERS):
            f = cls._theta_d(theta, k) - target
            lo = np.where(f < 0, theta, lo)
            hi = np.where(f > 0, theta, hi)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = theta - f / cls._d_theta_d(theta, k)
            inside = np.isfinite(step) & (step >= lo) & (step <= hi)
            theta = np.where(f == 0, theta, np.where(inside, step, 0.5 * (lo + hi)))
        valid &= np.abs(cls._theta_d(theta, k) - target) <= _NEWTON_TOL * np.maximum(1.0, target)
        valid &= theta < t_max

        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(target > 0, np.sin(theta) / np.where(target > 0, target, 1.0), 0.0)
        v = np.stack([scale * m_x, scale * m_y, np.cos(theta)], axis=-1)
        return v, valid
