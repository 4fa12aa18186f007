"""The sphere model with a tilted perspective camera and Brown distortion (Gasparini et al. 2009, sec. 4.1)."""

from __future__ import annotations

import numpy as np

from . import MODELS
from .base import CalibrationExample, DomainExample, JointProjectionModel

_EPS_DENOM = 1e-9
_NEWTON_ITERS = 60
_NEWTON_TOL = 1e-12  # on the distorted normalised coordinates


def tilt_matrix(tilt_x: float, tilt_y: float):
    """``R_p = R_x(tilt_x) R_y(tilt_y)`` and its derivatives with respect to both angles."""
    cx, sx, cy, sy = np.cos(tilt_x), np.sin(tilt_x), np.cos(tilt_y), np.sin(tilt_y)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    Ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    dRx = np.array([[0.0, 0.0, 0.0], [0.0, -sx, -cx], [0.0, cx, -sx]])
    dRy = np.array([[-sy, 0.0, cy], [0.0, 0.0, 0.0], [-cy, 0.0, -sy]])
    return Rx @ Ry, dRx @ Ry, Rx @ dRy


@MODELS.register("ucm-tilt-brown")
class UCMTiltBrownModel(JointProjectionModel):
    """Unified sphere model seen by a tilted perspective camera with Brown distortion.

    Parameters ``fx fy cx cy xi tilt_x tilt_y k1 k2 k3 p1 p2`` (pixels;
    radians for the tilts; the rest unitless). Gasparini, Sturm and Barreto
    2009, sections 3-4.1: the camera of the sphere model is ``K = A_p R_p``;
    ``R_p`` turns it about its x and y axes (a turn about z is the whole
    system's), the lens adds radial (``k1 k2 k3``) and tangential (``p1 p2``,
    the paper's ``l1 l2``) distortion. For ``p = (x, y, z)``::

        s = p / |p|                                  # onto the unit sphere
        c = R_x(tilt_x) R_y(tilt_y) (s + (0, 0, xi))  # from the point (0, 0, -xi)
        m = (c_x, c_y) / c_z
        r2 = |m|^2, radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
        d = m radial + (2 p1 m_x m_y + p2 (r2 + 2 m_x^2), p1 (r2 + 2 m_y^2) + 2 p2 m_x m_y)
        q = (fx d_x + cx, fy d_y + cy)

    With zero tilts and distortion it is the UCM (``ucm``); with zero tilts
    and ``k3 = 0`` it is ``mei`` without skew. The optical axis lands on
    ``(cx, cy)`` only when the tilts are zero.

    Valid domain: ``p != 0``, ``c_z > 1e-9``; for ``xi > 1`` also
    ``s_z > -1/xi`` (the far cap of the sphere, as ``mei``); ``r2`` below the
    first fold of the radial term (first positive root of ``1 + 3 k1 r2 +
    5 k2 r2^2 + 7 k3 r2^3``). Unprojection undoes the distortion by Newton's
    method, turns ``(m, 1)`` back by ``R_p^T`` and meets the sphere along it from
    ``(0, 0, -xi)`` (the far intersection, as in ``mei``).
    """

    name = "ucm-tilt-brown"
    param_names = ("fx", "fy", "cx", "cy", "xi", "tilt_x", "tilt_y", "k1", "k2", "k3", "p1", "p2")
    examples = {  # tilt 0: a tilt moves the axis off (cx, cy)
        "ucm": DomainExample((280.0, 281.0, 515.0, 380.0, 0.94, 0, 0, 0, 0, 0, 0, 0), 150.0, 161.0),
        "dist": DomainExample((280.0, 281.0, 515.0, 380.0, 0.9, 0, 0, -0.05, 0.01, 1e-4, 2e-4, -1e-4), 145.0, 156.0),
        "xi1.8": DomainExample((400.0, 400.0, 512.0, 384.0, 1.8, 0, 0, 0, 0, 0, 0, 0), 120.0, 126.0),
    }
    calibration_example = CalibrationExample((280.0, 281.0, 515.0, 380.0, 0.94, 0, 0, 0, 0, 0, 0, 0), 115.0)
    family = "ucm"  # fx fy cx cy xi are the unified model's

    @staticmethod
    def radial_fold_r2(k1, k2, k3) -> float:
        """Smallest positive ``r2`` where ``d (r radial) / d r`` vanishes (``inf`` if none)."""
        if not (k1 or k2 or k3):
            return np.inf
        roots = np.roots(np.trim_zeros(np.array([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]), "f"))
        real = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
        return min(real) if real else np.inf

    @staticmethod
    def _distort(m_x, m_y, k):
        k1, k2, k3, p1, p2 = k
        r2 = m_x * m_x + m_y * m_y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        d_x = m_x * radial + 2.0 * p1 * m_x * m_y + p2 * (r2 + 2.0 * m_x * m_x)
        d_y = m_y * radial + p1 * (r2 + 2.0 * m_y * m_y) + 2.0 * p2 * m_x * m_y
        return d_x, d_y

    @staticmethod
    def _d_distort_d_m(m_x, m_y, k):
        """``(a, b, c, d) = (dd_x/dm_x, dd_x/dm_y, dd_y/dm_x, dd_y/dm_y)``."""
        k1, k2, k3, p1, p2 = k
        r2 = m_x * m_x + m_y * m_y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        a = radial + 2.0 * m_x * m_x * dr + 2.0 * p1 * m_y + 6.0 * p2 * m_x
        b = 2.0 * m_x * m_y * dr + 2.0 * p1 * m_x + 2.0 * p2 * m_y
        d = radial + 2.0 * m_y * m_y * dr + 6.0 * p1 * m_y + 2.0 * p2 * m_x
        return a, b, b, d

    relaxes_folds = False  # the domain is not relaxed

    @classmethod
    def _project(cls, params, p, jac):
        params = np.asarray(params, dtype=float).reshape(12)
        fx, fy, cx, cy, xi, tx, ty = params[:7]
        k = params[7:]
        Rp, dRx, dRy = tilt_matrix(tx, ty)
        p = np.asarray(p, dtype=float)
        n = np.linalg.norm(p, axis=-1)
        valid = np.isfinite(n) & (n > 0)
        n_safe = np.where(valid, n, 1.0)
        s = p / n_safe[..., None]
        sx = s + np.array([0.0, 0.0, xi])
        c = sx @ Rp.T
        valid &= c[..., 2] > _EPS_DENOM
        if xi > 1.0:
            valid &= s[..., 2] > -1.0 / xi
        cz = np.where(valid, c[..., 2], 1.0)
        m_x, m_y = c[..., 0] / cz, c[..., 1] / cz
        valid &= m_x * m_x + m_y * m_y < cls.radial_fold_r2(*k[:3])
        d_x, d_y = cls._distort(m_x, m_y, k)
        q = np.stack([fx * d_x + cx, fy * d_y + cy], axis=-1)
        if not jac:
            return q, None, None, valid
        # chain: p -> s -> c -> m -> d -> q
        ds_dp = (np.eye(3) - s[..., :, None] * s[..., None, :]) / n_safe[..., None, None]
        zero = np.zeros_like(m_x)
        dm_dc = np.stack([np.stack([1.0 / cz, zero, -m_x / cz], -1),
                          np.stack([zero, 1.0 / cz, -m_y / cz], -1)], axis=-2)
        a, b, cc, d = cls._d_distort_d_m(m_x, m_y, k)
        dd_dm = np.stack([np.stack([a, b], -1), np.stack([cc, d], -1)], axis=-2)
        F = np.array([[fx, 0.0], [0.0, fy]])
        dq_dc = F @ dd_dm @ dm_dc  # (..., 2, 3)
        d_q_d_p = dq_dc @ Rp @ ds_dp
        r2 = m_x * m_x + m_y * m_y
        dd_dk = np.stack([
            np.stack([m_x * r2, m_x * r2**2, m_x * r2**3, 2.0 * m_x * m_y, r2 + 2.0 * m_x * m_x], -1),
            np.stack([m_y * r2, m_y * r2**2, m_y * r2**3, r2 + 2.0 * m_y * m_y, 2.0 * m_x * m_y], -1)], axis=-2)
        d_q_d_params = np.zeros(q.shape + (12,))
        d_q_d_params[..., 0, 0], d_q_d_params[..., 1, 1] = d_x, d_y
        d_q_d_params[..., 0, 2], d_q_d_params[..., 1, 3] = 1.0, 1.0
        d_q_d_params[..., 4] = dq_dc @ Rp[:, 2]
        d_q_d_params[..., 5] = np.einsum("...ij,...j->...i", dq_dc, sx @ dRx.T)
        d_q_d_params[..., 6] = np.einsum("...ij,...j->...i", dq_dc, sx @ dRy.T)
        d_q_d_params[..., 7:] = F @ dd_dk
        return q, d_q_d_p, d_q_d_params, valid

    @classmethod
    def unproject(cls, params, q):
        params = np.asarray(params, dtype=float).reshape(12)
        fx, fy, cx, cy, xi, tx, ty = params[:7]
        k = params[7:]
        Rp, _, _ = tilt_matrix(tx, ty)
        q = np.asarray(q, dtype=float)
        with np.errstate(all="ignore"):
            t_x, t_y = (q[..., 0] - cx) / fx, (q[..., 1] - cy) / fy
            m_x, m_y = t_x.copy(), t_y.copy()
            if np.any(k):
                for _ in range(_NEWTON_ITERS):
                    d_x, d_y = cls._distort(m_x, m_y, k)
                    e_x, e_y = d_x - t_x, d_y - t_y
                    a, b, c, d = cls._d_distort_d_m(m_x, m_y, k)
                    det = a * d - b * c
                    det = np.where(det == 0, np.nan, det)
                    step_x, step_y = (d * e_x - b * e_y) / det, (a * e_y - c * e_x) / det
                    m_x, m_y = m_x - step_x, m_y - step_y
                    if not np.any(np.hypot(step_x, step_y) > 1e-15 * np.maximum(1.0, np.hypot(m_x, m_y))):
                        break
                d_x, d_y = cls._distort(m_x, m_y, k)
                valid = np.hypot(d_x - t_x, d_y - t_y) <= _NEWTON_TOL * np.maximum(1.0, np.hypot(t_x, t_y))
            else:
                valid = np.isfinite(t_x) & np.isfinite(t_y)
            valid &= m_x * m_x + m_y * m_y < cls.radial_fold_r2(*k[:3])
            ray = np.stack([m_x, m_y, np.ones_like(m_x)], axis=-1) @ Rp  # R_p^T (m, 1), row vectors
            rr = np.sum(ray * ray, axis=-1)
            disc = xi * xi * ray[..., 2] ** 2 - rr * (xi * xi - 1.0)
            valid &= np.isfinite(disc) & (disc >= 0)
            lam = (xi * ray[..., 2] + np.sqrt(np.where(valid, disc, 0.0))) / rr
            v = lam[..., None] * ray - np.array([0.0, 0.0, xi])
            nv = np.linalg.norm(v, axis=-1)
            valid &= np.isfinite(nv) & (nv > 0) & (lam > 0)
            v = v / np.where(valid, nv, 1.0)[..., None]
            if xi > 1.0:
                valid &= v[..., 2] > -1.0 / xi
        return v, valid

    @classmethod
    def from_ucm(cls, fx, fy, cx, cy, xi):
        return np.array([fx, fy, cx, cy, xi] + [0.0] * 7)


__all__ = ["UCMTiltBrownModel", "tilt_matrix"]
