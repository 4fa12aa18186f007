"""The double sphere camera model (Usenko, Demmel, Cremers 2018)."""

from __future__ import annotations

import numpy as np

from . import MODELS
from ._core import chain, normalised, pixels, stack_rows, unit
from .base import CalibrationExample, DomainExample, JointProjectionModel


@MODELS.register("double-sphere")
class DoubleSphereModel(JointProjectionModel):
    """Double sphere model (Usenko et al. 3DV 2018; Caron eq. 3.30-3.32 with ``tau = alpha``).

    Parameters ``fx fy cx cy xi alpha`` (pixels; ``xi`` unitless, usually in
    ``[-1, 1]``; ``alpha`` in ``[0, 1]``). For ``p = (x, y, z)``::

        d1 = |p|
        z' = z + xi d1                         # onto the first sphere, shifted by xi
        d2 = sqrt(x^2 + y^2 + z'^2)
        m = (x, y) / (alpha d2 + (1 - alpha) z')
        q = (fx m_x + cx, fy m_y + cy)

    ``xi = 0`` is the EUCM with ``beta = 1`` (the UCM); ``alpha = 0`` the UCM
    with this ``xi``.

    Valid domain: ``p != 0`` and ``z > c d1`` with ``c`` the cosine of the
    angle off axis where the projection folds over (or its denominator
    vanishes). The shifted point ``(x, y, z')`` must stay where the second
    (EUCM-like) projection is monotonic, ``z' > -w1 d2``, and, for ``xi > 1``,
    the first projection too, ``z > -d1 / xi``; solved for ``cos(theta)``::

        w1 = alpha / (1 - alpha) if alpha <= 0.5 else (1 - alpha) / alpha
        c = -xi (1 - w1^2) - w1 sqrt(1 - xi^2 (1 - w1^2))   (-xi where the root is complex)
        c = max(c, -1 / xi) for xi > 1

    This is exact; Usenko's ``z > -w2 d1`` with
    ``w2 = (w1 + xi) / sqrt(2 w1 xi + xi^2 + 1)`` (eq. 43-45, Basalt) is
    stricter wherever both ``xi`` and ``w1`` are non-zero: for the equisolid
    lens (``xi = alpha = 1``) it ends the domain at 135 degrees, where the
    projection ``r = 2 f sin(theta / 2)`` is still increasing up to 180.

    Unprojection, ``r2 = |m|^2``::

        m_z = (1 - alpha^2 r2) / (alpha sqrt(1 - (2 alpha - 1) r2) + 1 - alpha)
        k = (m_z xi + sqrt(m_z^2 + (1 - xi^2) r2)) / (m_z^2 + r2)
        v = k (m_x, m_y, m_z) - (0, 0, xi)

    invalid for ``alpha > 0.5`` where ``r2 >= 1 / (2 alpha - 1)``, where
    ``m_z^2 + (1 - xi^2) r2 < 0``, and where the bearing leaves the domain.
    """

    name = "double-sphere"
    param_names = ("fx", "fy", "cx", "cy", "xi", "alpha")
    examples = {
        # Usenko's typical values; the fold is at 123.2 deg (Usenko's w2 bound: 122.1)
        "xi-0.2-a0.6": DomainExample((350.0, 351.0, 512.0, 384.0, -0.2, 0.6), 123.0, 123.5),
        # fold at 142.2 deg (w2 bound: 135.8)
        "xi0.5-a0.7": DomainExample((250.0, 251.0, 515.0, 380.0, 0.5, 0.7), 141.5, 142.5),
        # the equisolid lens r = 2 f sin(theta / 2): the whole sphere but the backward axis
        "equisolid": DomainExample((460.0, 460.0, 511.5, 383.5, 1.0, 1.0), 179.0, None),
        # w1 = 1, w2 = 1: the whole sphere but the backward axis
        "xi0.3-a0.5": DomainExample((300.0, 300.0, 512.0, 384.0, 0.3, 0.5), 175.0, None),
    }
    calibration_example = CalibrationExample((250.0, 251.0, 515.0, 380.0, -0.2, 0.6), 105.0)
    family = "double-sphere"
    XI_STARTS = (0.0, -0.3, 0.3)  # starts of the bundle adjustment

    @staticmethod
    def _cos_min(xi: float, alpha: float) -> float:
        """``cos(theta)`` at the end of the domain (the exact fold; see the class docstring)."""
        w1 = alpha / (1.0 - alpha) if alpha <= 0.5 else (1.0 - alpha) / alpha
        disc = 1.0 - xi * xi * (1.0 - w1 * w1)
        c = -xi * (1.0 - w1 * w1) - w1 * np.sqrt(disc) if disc >= 0 else -xi
        if xi > 1.0:
            c = max(c, -1.0 / xi)
        return float(c)

    @classmethod
    def _valid(cls, xi, alpha, p, d1):
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(d1) & (d1 > 0) & (p[..., 2] > cls._cos_min(xi, alpha) * d1)
        return valid & (0.0 <= alpha <= 1.0)

    @classmethod
    def _project(cls, params, p, jac, folds=True):
        params = np.asarray(params, dtype=float).reshape(6)
        xi, alpha = params[4:]
        p = np.asarray(p, dtype=float)
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        d1 = np.linalg.norm(p, axis=-1)
        if folds:
            valid = cls._valid(xi, alpha, p, d1)
        else:  # only a positive denominator
            with np.errstate(invalid="ignore"):
                valid = np.isfinite(d1) & (d1 > 0) & (0.0 <= alpha <= 1.0)
        d1 = np.where(valid, d1, 1.0)
        zp = z + xi * d1
        d2 = np.sqrt(x * x + y * y + zp * zp)
        den = alpha * d2 + (1.0 - alpha) * zp
        if not folds:
            valid &= den > 1e-12 * d1
        den = np.where(valid, den, 1.0)
        m_x, m_y = x / den, y / den
        q = pixels(params, m_x, m_y)
        if not jac:
            return q, None, None, valid
        d_zp_d_p = xi * p / d1[..., None]
        d_zp_d_p[..., 2] += 1.0
        d2_safe = np.where(d2 > 0, d2, 1.0)
        d_d2_d_p = (np.stack([x, y, np.zeros_like(x)], axis=-1) + zp[..., None] * d_zp_d_p) / d2_safe[..., None]
        d_den_d_p = alpha * d_d2_d_p + (1.0 - alpha) * d_zp_d_p
        d_den_d_xi = alpha * zp * d1 / d2_safe + (1.0 - alpha) * d1
        d_den = np.stack([d_den_d_xi, d2 - zp], axis=-1)  # d den / d (xi, alpha)
        zero = np.zeros_like(m_x)
        d_m_d_p = stack_rows(np.stack([1.0 / den, zero, zero], axis=-1),
                             np.stack([zero, 1.0 / den, zero], axis=-1))
        m_over_den = np.stack([m_x, m_y], axis=-1)[..., None] / den[..., None, None]
        d_m_d_p -= m_over_den * d_den_d_p[..., None, :]
        d_q_d_p, d_q_d_params = chain(params, m_x, m_y, d_m_d_p, -m_over_den * d_den[..., None, :])
        return q, d_q_d_p, d_q_d_params, valid

    @classmethod
    def unproject(cls, params, q):
        params = np.asarray(params, dtype=float).reshape(6)
        xi, alpha = params[4:]
        m_x, m_y = normalised(params, q)
        with np.errstate(all="ignore"):
            r2 = m_x * m_x + m_y * m_y
            disc = 1.0 - (2.0 * alpha - 1.0) * r2
            valid = np.isfinite(r2) & (disc > 0)
            m_z = (1.0 - alpha * alpha * r2) / (alpha * np.sqrt(np.where(valid, disc, 1.0)) + 1.0 - alpha)
            disc2 = m_z * m_z + (1.0 - xi * xi) * r2
            valid &= disc2 >= 0
            k = (m_z * xi + np.sqrt(np.where(valid, disc2, 0.0))) / (m_z * m_z + r2)
            v = np.stack([k * m_x, k * m_y, k * m_z - xi], axis=-1)
            v, valid = unit(v, valid)
        return v, valid & cls._valid(xi, alpha, v, np.ones(v.shape[:-1]))

    @classmethod
    def from_ucm(cls, fx, fy, cx, cy, xi, xi_ds: float = 0.0):
        # near the axis the DS scales by (1 + xi_ds): keep the UCM's slope f / (1 + xi)
        s = (1.0 + xi_ds) / (1.0 + xi)
        return np.array([fx * s, fy * s, cx, cy, xi_ds, xi / (1.0 + xi)])

    @classmethod
    def starts_from_ucm(cls, fx, fy, cx, cy, xi):
        # xi and alpha trade off along a valley with a second minimum: from
        # xi = 0 alone a 106-degree data set converged to xi = 0.28, alpha = 0.75
        # (0.06 px RMSE at sigma = 0, truth xi = -0.2, alpha = 0.6)
        return [cls.from_ucm(fx, fy, cx, cy, xi, x) for x in cls.XI_STARTS]
