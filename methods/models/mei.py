"""Mei's unified camera model with radial-tangential distortion (cv2.omnidir)."""

from __future__ import annotations

import numpy as np

from . import MODELS
from .base import CalibrationExample, CameraModel, DomainExample

# z_s + xi must exceed this: the projection centre is on the unit sphere's
# axis at -xi, and rays through it do not reach the image plane.
_EPS_DENOM = 1e-9
_NEWTON_ITERS = 20
_NEWTON_TOL = 1e-12  # on the distorted normalised coordinates (about 1e-10 px)


@MODELS.register("mei")
class MeiModel(CameraModel):
    """Mei's unified model, exactly as OpenCV's ``cv2.omnidir`` uses it.

    Parameters ``fx fy cx cy xi k1 k2 p1 p2 s`` (pixels; ``xi``, ``k*``,
    ``p*`` unitless; ``s`` is the skew, ``K[0, 1]`` in OpenCV).

    Projection of a camera-frame point ``p = (x, y, z)``::

        (x_s, y_s, z_s) = p / |p|                  # onto the unit sphere
        m = (x_s, y_s) / (z_s + xi)                # from the point (0, 0, -xi)
        r2 = m_x^2 + m_y^2
        radial = 1 + k1 r2 + k2 r2^2
        d_x = m_x radial + 2 p1 m_x m_y + p2 (r2 + 2 m_x^2)
        d_y = m_y radial + p1 (r2 + 2 m_y^2) + 2 p2 m_x m_y
        u = fx d_x + s d_y + cx
        v = fy d_y + cy

    With ``k1 = k2 = p1 = p2 = s = 0`` this is the pure unified camera model
    (UCM); ``xi = 0`` is a pinhole with Brown distortion.

    Valid domain (``valid`` is False elsewhere, outputs may be garbage):

    - ``p != 0`` and ``z_s + xi > 1e-9``;
    - for ``xi > 1`` also ``z_s > -1/xi``: beyond it ``|m|`` decreases with the
      angle off axis, so the projection folds over and is not injective;
    - ``r2`` below the first fold of the radial distortion, i.e. the first
      positive root of ``d(r radial)/dr = 1 + 3 k1 r2 + 5 k2 r2^2`` (none for
      mild distortion). Tangential terms are not checked.

    Unprojection inverts the distortion with Newton's method (analytic 2x2
    Jacobian, 20 iterations; ``valid`` requires convergence inside the radial
    fold), then lifts ``m`` onto the sphere::

        factor = (xi + sqrt(1 + (1 - xi^2) r2)) / (r2 + 1)
        v = (factor m_x, factor m_y, factor - xi)

    which is invalid where ``1 + (1 - xi^2) r2 < 0`` (only possible for
    ``xi > 1``: pixels outside the image of the sphere).
    """

    name = "mei"
    param_names = ("fx", "fy", "cx", "cy", "xi", "k1", "k2", "p1", "p2", "s")
    examples = {
        # xi 0.9, mild distortion: domain ends where z_s = -xi (154.2 deg)
        "xi0.9-dist": DomainExample((280.0, 281.0, 515.0, 380.0, 0.9, -0.05, 0.01, 2e-4, -1e-4, 0.3), 145.0, 156.0),
        # pure unified model
        "ucm-xi0.94": DomainExample((280.0, 280.0, 511.5, 383.5, 0.94, 0.0, 0.0, 0.0, 0.0, 0.0), 150.0, 161.0),
        # xi = 1: the whole sphere but the antipode of the axis
        "xi1.0": DomainExample((250.0, 252.0, 512.0, 384.0, 1.0, 0.02, 0.001, 0.0, 0.0, 0.0), 170.0, None),
        # xi > 1: domain z_s > -1/xi (123.6 deg)
        "xi1.8": DomainExample((400.0, 400.0, 512.0, 384.0, 1.8, 0.0, 0.0, 0.0, 0.0, 0.0), 120.0, 126.0),
        # strong barrel distortion: fold of the radial term at r2 = 1/(3*0.3) (theta ~ 92 deg)
        "fold": DomainExample((280.0, 280.0, 512.0, 384.0, 1.0, -0.3, 0.0, 0.0, 0.0, 0.0), 85.0, 100.0),
    }
    calibration_example = CalibrationExample((280.0, 281.0, 515.0, 380.0, 0.9, -0.05, 0.01, 2e-4, -1e-4, 0.0), 115.0)
    family = "ucm"  # fx fy cx cy xi are the unified model's

    @staticmethod
    def _radial_fold_r2(k1: float, k2: float) -> float:
        """Smallest positive ``r2`` where ``1 + 3 k1 r2 + 5 k2 r2^2`` vanishes (inf if none)."""
        roots = np.roots([5.0 * k2, 3.0 * k1, 1.0]) if (k1 or k2) else np.array([])
        roots = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
        return min(roots) if roots else np.inf

    @staticmethod
    def _distort(m_x, m_y, k1, k2, p1, p2):
        r2 = m_x * m_x + m_y * m_y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        d_x = m_x * radial + 2.0 * p1 * m_x * m_y + p2 * (r2 + 2.0 * m_x * m_x)
        d_y = m_y * radial + p1 * (r2 + 2.0 * m_y * m_y) + 2.0 * p2 * m_x * m_y
        return d_x, d_y

    @staticmethod
    def _d_distort_d_m(m_x, m_y, k1, k2, p1, p2):
        """Jacobian entries ``(a, b, c, d) = (dd_x/dm_x, dd_x/dm_y, dd_y/dm_x, dd_y/dm_y)``."""
        r2 = m_x * m_x + m_y * m_y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        d_radial_d_r2 = k1 + 2.0 * k2 * r2
        a = radial + 2.0 * m_x * m_x * d_radial_d_r2 + 2.0 * p1 * m_y + 6.0 * p2 * m_x
        b = 2.0 * m_x * m_y * d_radial_d_r2 + 2.0 * p1 * m_x + 2.0 * p2 * m_y
        c = 2.0 * m_x * m_y * d_radial_d_r2 + 2.0 * p1 * m_x + 2.0 * p2 * m_y
        d = radial + 2.0 * m_y * m_y * d_radial_d_r2 + 6.0 * p1 * m_y + 2.0 * p2 * m_x
        return a, b, c, d

    @classmethod
    def project(cls, params, p):
        fx, fy, cx, cy, xi, k1, k2, p1, p2, s = np.asarray(params, dtype=float).reshape(10)
        p = np.asarray(p, dtype=float)
        norm = np.linalg.norm(p, axis=-1)
        valid = norm > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            p_s = p / np.where(valid, norm, 1.0)[..., None]
            denom = p_s[..., 2] + xi
            valid &= denom > _EPS_DENOM
            if xi > 1.0:
                valid &= p_s[..., 2] > -1.0 / xi
            denom = np.where(valid, denom, 1.0)
            m_x = p_s[..., 0] / denom
            m_y = p_s[..., 1] / denom
            valid &= m_x * m_x + m_y * m_y < cls._radial_fold_r2(k1, k2)
            d_x, d_y = cls._distort(m_x, m_y, k1, k2, p1, p2)
        q = np.stack([fx * d_x + s * d_y + cx, fy * d_y + cy], axis=-1)
        return q, valid

    @classmethod
    def project_jac(cls, params, p, folds=True):
        """``(q, d_q_d_p, d_q_d_params, valid)``, analytic; see :meth:`CameraModel.project_jac`."""
        fx, fy, cx, cy, xi, k1, k2, p1, p2, s = np.asarray(params, dtype=float).reshape(10)
        _, valid = cls.project(params, p)
        p = np.asarray(p, dtype=float)
        if not folds:  # only the projection centre's side of the sphere
            with np.errstate(invalid="ignore"):
                n = np.linalg.norm(p, axis=-1)
                valid = (n > 0) & (p[..., 2] + xi * n > _EPS_DENOM * n)
        norm = np.where(valid, np.linalg.norm(p, axis=-1), 1.0)
        x, y = p[..., 0], p[..., 1]
        den = np.where(valid, p[..., 2] + xi * norm, 1.0)
        m_x, m_y = x / den, y / den
        # m = (x, y) / (z + xi |p|)
        d_den_d_p = xi * p / norm[..., None]
        d_den_d_p[..., 2] += 1.0
        d_m_d_p = -np.stack([m_x, m_y], axis=-1)[..., :, None] * (d_den_d_p / den[..., None])[..., None, :]
        d_m_d_p[..., 0, 0] += 1.0 / den
        d_m_d_p[..., 1, 1] += 1.0 / den
        d_m_d_xi = -np.stack([m_x, m_y], axis=-1) * (norm / den)[..., None]
        a, b, c, d = cls._d_distort_d_m(m_x, m_y, k1, k2, p1, p2)
        d_d_d_m = np.stack([np.stack([a, b], axis=-1), np.stack([c, d], axis=-1)], axis=-2)
        d_x, d_y = cls._distort(m_x, m_y, k1, k2, p1, p2)
        q = np.stack([fx * d_x + s * d_y + cx, fy * d_y + cy], axis=-1)
        r2 = m_x * m_x + m_y * m_y
        d_d_d_k = np.stack([  # d (d_x, d_y) / d (k1, k2, p1, p2)
            np.stack([m_x * r2, m_x * r2 * r2, 2.0 * m_x * m_y, r2 + 2.0 * m_x * m_x], axis=-1),
            np.stack([m_y * r2, m_y * r2 * r2, r2 + 2.0 * m_y * m_y, 2.0 * m_x * m_y], axis=-1)], axis=-2)
        K = np.array([[fx, s], [0.0, fy]])
        d_q_d_p = K @ d_d_d_m @ d_m_d_p
        d_q_d_params = np.zeros(q.shape + (10,))
        d_q_d_params[..., 0, 0], d_q_d_params[..., 1, 1] = d_x, d_y
        d_q_d_params[..., 0, 2], d_q_d_params[..., 1, 3] = 1.0, 1.0
        d_q_d_params[..., 4] = (d_d_d_m @ d_m_d_xi[..., None])[..., 0] @ K.T
        d_q_d_params[..., 5:9] = K @ d_d_d_k
        d_q_d_params[..., 0, 9] = d_y
        return q, d_q_d_p, d_q_d_params, valid

    @classmethod
    def from_ucm(cls, fx, fy, cx, cy, xi):
        return np.array([fx, fy, cx, cy, xi, 0.0, 0.0, 0.0, 0.0, 0.0])

    @classmethod
    def unproject(cls, params, q):
        fx, fy, cx, cy, xi, k1, k2, p1, p2, s = np.asarray(params, dtype=float).reshape(10)
        q = np.asarray(q, dtype=float)
        t_y = (q[..., 1] - cy) / fy
        t_x = (q[..., 0] - cx - s * t_y) / fx

        m_x, m_y = t_x.copy(), t_y.copy()
        with np.errstate(all="ignore"):
            if k1 or k2 or p1 or p2:
                for _ in range(_NEWTON_ITERS):
                    d_x, d_y = cls._distort(m_x, m_y, k1, k2, p1, p2)
                    e_x, e_y = d_x - t_x, d_y - t_y
                    a, b, c, d = cls._d_distort_d_m(m_x, m_y, k1, k2, p1, p2)
                    det = a * d - b * c
                    det = np.where(det == 0, np.nan, det)
                    m_x = m_x - (d * e_x - b * e_y) / det
                    m_y = m_y - (a * e_y - c * e_x) / det
                d_x, d_y = cls._distort(m_x, m_y, k1, k2, p1, p2)
                err = np.hypot(d_x - t_x, d_y - t_y)
                valid = err <= _NEWTON_TOL * np.maximum(1.0, np.hypot(t_x, t_y))
            else:
                valid = np.isfinite(t_x) & np.isfinite(t_y)
            r2 = m_x * m_x + m_y * m_y
            valid &= r2 < cls._radial_fold_r2(k1, k2)
            disc = 1.0 + (1.0 - xi * xi) * r2
            valid &= disc >= 0
            factor = (xi + np.sqrt(np.where(valid, disc, 0.0))) / (r2 + 1.0)
            v = np.stack([factor * m_x, factor * m_y, factor - xi], axis=-1)
            n = np.linalg.norm(v, axis=-1)
            valid &= np.isfinite(n) & (n > 0)
            v = v / np.where(valid, n, 1.0)[..., None]
        return v, valid
