"""The unified camera model (UCM): Mei's model without distortion."""

from __future__ import annotations

import numpy as np

from . import MODELS
from ._core import chain, normalised, pixels, stack_rows, unit
from .base import CalibrationExample, DomainExample, JointProjectionModel

_EPS_DENOM = 1e-9


@MODELS.register("ucm")
class UnifiedModel(JointProjectionModel):
    """Unified camera model (Geyer-Daniilidis, Barreto; Mei with zero distortion).

    Parameters ``fx fy cx cy xi`` (pixels; ``xi`` unitless). Caron eq. 3.24:
    for ``p = (x, y, z)``, ``d = |p|``::

        m = (x, y) / (z + xi d)
        q = (fx m_x + cx, fy m_y + cy)

    Exactly ``mei`` with ``k1 = k2 = p1 = p2 = s = 0``. ``xi = 0`` is a
    pinhole, ``xi = 1`` a parabolic mirror (stereographic for a lens:
    ``r = 2 f' tan(theta / 2)`` with ``fx = 2 f'``).

    Valid domain: ``p != 0``, ``z / d + xi > 1e-9`` and, for ``xi > 1``,
    ``z / d > -1 / xi`` (beyond it ``|m|`` decreases with the angle off axis:
    the projection folds over).

    Unprojection (Caron eq. 3.26), ``r2 = |m|^2``::

        factor = (xi + sqrt(1 + (1 - xi^2) r2)) / (r2 + 1)
        v = (factor m_x, factor m_y, factor - xi)

    invalid where ``1 + (1 - xi^2) r2 < 0`` (outside the image of the sphere,
    only for ``xi > 1``).
    """

    name = "ucm"
    param_names = ("fx", "fy", "cx", "cy", "xi")
    examples = {
        # domain ends where z_s = -xi (160.1 deg)
        "xi0.94": DomainExample((280.0, 281.0, 515.0, 380.0, 0.94), 150.0, 161.0),
        # xi > 1: z_s > -1/xi (128.7 deg)
        "xi1.6": DomainExample((400.0, 400.0, 512.0, 384.0, 1.6), 125.0, 130.0),
        "pinhole": DomainExample((500.0, 500.0, 512.0, 384.0, 0.0), 85.0, 91.0),
    }
    calibration_example = CalibrationExample((280.0, 281.0, 515.0, 380.0, 0.94), 115.0)
    family = "ucm"

    @staticmethod
    def _valid(xi, p, d, folds=True):
        valid = np.isfinite(d) & (d > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            z_s = p[..., 2] / np.where(valid, d, 1.0)
        valid &= z_s + xi > _EPS_DENOM
        if xi > 1.0 and folds:
            valid &= z_s > -1.0 / xi
        return valid

    @classmethod
    def _project(cls, params, p, jac, folds=True):
        params = np.asarray(params, dtype=float).reshape(5)
        xi = params[4]
        p = np.asarray(p, dtype=float)
        d = np.linalg.norm(p, axis=-1)
        valid = cls._valid(xi, p, d, folds)
        den = np.where(valid, p[..., 2] + xi * d, 1.0)
        m_x, m_y = p[..., 0] / den, p[..., 1] / den
        q = pixels(params, m_x, m_y)
        if not jac:
            return q, None, None, valid
        d_safe = np.where(valid, d, 1.0)
        d_den_d_p = xi * p / d_safe[..., None]
        d_den_d_p[..., 2] += 1.0
        zero = np.zeros_like(m_x)
        # m = (x, y) / den: d m_x / d p = (e_x - m_x d den / d p) / den
        d_m_d_p = stack_rows(np.stack([1.0 / den, zero, zero], axis=-1),
                             np.stack([zero, 1.0 / den, zero], axis=-1))
        d_m_d_p -= np.stack([m_x, m_y], axis=-1)[..., None] * (d_den_d_p / den[..., None])[..., None, :]
        d_m_d_xi = -np.stack([m_x, m_y], axis=-1) * (d_safe / den)[..., None]
        d_q_d_p, d_q_d_params = chain(params, m_x, m_y, d_m_d_p, d_m_d_xi[..., None])
        return q, d_q_d_p, d_q_d_params, valid

    @classmethod
    def unproject(cls, params, q):
        params = np.asarray(params, dtype=float).reshape(5)
        xi = params[4]
        m_x, m_y = normalised(params, q)
        with np.errstate(all="ignore"):
            r2 = m_x * m_x + m_y * m_y
            disc = 1.0 + (1.0 - xi * xi) * r2
            valid = np.isfinite(r2) & (disc >= 0)
            factor = (xi + np.sqrt(np.where(valid, disc, 0.0))) / (r2 + 1.0)
            v = np.stack([factor * m_x, factor * m_y, factor - xi], axis=-1)
            v, valid = unit(v, valid)
        return v, valid & cls._valid(xi, v, np.ones(v.shape[:-1]))

    @classmethod
    def from_ucm(cls, fx, fy, cx, cy, xi):
        return np.array([fx, fy, cx, cy, xi], dtype=float)
