"""The enhanced unified camera model (EUCM, Khomutenko et al. 2016)."""

from __future__ import annotations

import numpy as np

from . import MODELS
from ._core import chain, normalised, pixels, stack_rows, unit
from .base import CalibrationExample, DomainExample, JointProjectionModel


@MODELS.register("eucm")
class EnhancedUnifiedModel(JointProjectionModel):
    """Enhanced unified camera model (Khomutenko, Garcia, Martinet 2016; Basalt's ``eucm``).

    Parameters ``fx fy cx cy alpha beta`` (pixels; ``alpha`` in ``[0, 1]``,
    ``beta > 0``). For ``p = (x, y, z)``::

        d = sqrt(beta (x^2 + y^2) + z^2)
        m = (x, y) / (alpha d + (1 - alpha) z)
        q = (fx m_x + cx, fy m_y + cy)

    ``beta = 1`` is the UCM with ``xi = alpha / (1 - alpha)`` and focal
    lengths ``f_ucm = f / (1 - alpha)``; ``alpha = 0`` is a pinhole.

    Valid domain: ``p != 0`` and ``z > -w d`` with
    ``w = alpha / (1 - alpha)`` for ``alpha <= 0.5`` (the denominator stays
    positive) and ``w = (1 - alpha) / alpha`` above (before the fold where
    ``|m|`` stops growing with the angle off axis).

    Unprojection, ``r2 = |m|^2``::

        m_z = (1 - beta alpha^2 r2) / (alpha sqrt(1 - (2 alpha - 1) beta r2) + 1 - alpha)
        v = (m_x, m_y, m_z) / |(m_x, m_y, m_z)|

    invalid for ``alpha > 0.5`` where ``r2 >= 1 / (beta (2 alpha - 1))``
    (outside the image of the domain).
    """

    name = "eucm"
    param_names = ("fx", "fy", "cx", "cy", "alpha", "beta")
    examples = {
        # w = (1 - alpha) / alpha: z > -w d ends at 133.2 deg
        "a0.6-b1.1": DomainExample((250.0, 251.0, 512.0, 384.0, 0.6, 1.1), 128.0, 134.0),
        # w = alpha / (1 - alpha): the denominator vanishes at 130.3 deg
        "a0.4-b0.9": DomainExample((300.0, 301.0, 515.0, 380.0, 0.4, 0.9), 125.0, 131.0),
        # alpha = 0.5, beta = 1: stereographic, the whole sphere but the backward axis
        "stereographic": DomainExample((250.0, 250.0, 511.5, 383.5, 0.5, 1.0), 175.0, None),
    }
    calibration_example = CalibrationExample((250.0, 251.0, 515.0, 380.0, 0.6, 1.1), 115.0)
    family = "eucm"

    @staticmethod
    def _w(alpha: float) -> float:
        if alpha <= 0.5:
            return alpha / (1.0 - alpha)
        return (1.0 - alpha) / alpha

    @classmethod
    def _project(cls, params, p, jac, folds=True):
        params = np.asarray(params, dtype=float).reshape(6)
        alpha, beta = params[4:]
        p = np.asarray(p, dtype=float)
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        with np.errstate(invalid="ignore"):
            r2 = x * x + y * y
            d = np.sqrt(beta * r2 + z * z)
            # without folds: only a positive denominator, z > -alpha / (1 - alpha) d
            w = cls._w(alpha) if folds or alpha >= 1.0 else alpha / (1.0 - alpha)
            valid = np.isfinite(d) & (d > 0) & (z > -w * d)
            valid &= (0.0 <= alpha <= 1.0) and beta > 0
        d = np.where(valid, d, 1.0)
        den = np.where(valid, alpha * d + (1.0 - alpha) * z, 1.0)
        m_x, m_y = x / den, y / den
        q = pixels(params, m_x, m_y)
        if not jac:
            return q, None, None, valid
        d_d_d_p = np.stack([beta * x, beta * y, z], axis=-1) / d[..., None]
        d_den_d_p = alpha * d_d_d_p
        d_den_d_p[..., 2] += 1.0 - alpha
        d_den = np.stack([d - z, alpha * r2 / (2.0 * d)], axis=-1)  # d den / d (alpha, beta)
        zero = np.zeros_like(m_x)
        d_m_d_p = stack_rows(np.stack([1.0 / den, zero, zero], axis=-1),
                             np.stack([zero, 1.0 / den, zero], axis=-1))
        m_over_den = np.stack([m_x, m_y], axis=-1)[..., None] / den[..., None, None]
        d_m_d_p -= m_over_den * d_den_d_p[..., None, :]
        d_m_d_rest = -m_over_den * d_den[..., None, :]
        d_q_d_p, d_q_d_params = chain(params, m_x, m_y, d_m_d_p, d_m_d_rest)
        return q, d_q_d_p, d_q_d_params, valid

    @classmethod
    def unproject(cls, params, q):
        params = np.asarray(params, dtype=float).reshape(6)
        alpha, beta = params[4:]
        m_x, m_y = normalised(params, q)
        with np.errstate(all="ignore"):
            r2 = m_x * m_x + m_y * m_y
            disc = 1.0 - (2.0 * alpha - 1.0) * beta * r2
            valid = np.isfinite(r2) & (disc > 0)
            m_z = (1.0 - beta * alpha * alpha * r2) / (alpha * np.sqrt(np.where(valid, disc, 1.0)) + 1.0 - alpha)
            v, valid = unit(np.stack([m_x, m_y, m_z], axis=-1), valid)
        return v, valid

    @classmethod
    def from_ucm(cls, fx, fy, cx, cy, xi):
        s = 1.0 + xi
        return np.array([fx / s, fy / s, cx, cy, xi / s, 1.0])
