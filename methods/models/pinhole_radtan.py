"""Pinhole with Brown's radial-tangential distortion (OpenCV's default 5 coefficients)."""

from __future__ import annotations

import numpy as np

from . import MODELS
from ._brown import pinhole_project, pinhole_unproject
from .base import CalibrationExample, CameraModel, DomainExample


@MODELS.register("pinhole-radtan")
class PinholeRadtanModel(CameraModel):
    """Pinhole camera with Brown-Conrady radial-tangential distortion (OpenCV's plumb bob).

    Parameters ``fx fy cx cy k1 k2 p1 p2 k3`` (pixels; the rest unitless),
    OpenCV's ``distCoeffs`` order. For ``p = (x, y, z)``, ``m = (x, y) / z``,
    ``r2 = |m|^2``::

        radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
        d_x = m_x radial + 2 p1 m_x m_y + p2 (r2 + 2 m_x^2)
        d_y = m_y radial + p1 (r2 + 2 m_y^2) + 2 p2 m_x m_y
        q = (fx d_x + cx, fy d_y + cy)

    This is ``pinhole-rational`` with ``k4 = k5 = k6 = 0``.

    Valid domain: ``z > 0`` and ``r2`` below the first positive root of
    ``1 + 3 k1 r2 + 5 k2 r2^2 + 7 k3 r2^3`` (the radial fold). Tangential
    terms are not checked.

    Unprojection: Newton's method on the distortion (20 iterations; ``valid``
    requires convergence inside the fold), ``v = (m, 1) / |(m, 1)|``.
    """

    name = "pinhole-radtan"
    can_project_behind_camera = False
    param_names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    examples = {
        "mild": DomainExample((500.0, 502.0, 515.0, 380.0, -0.1, 0.01, 1e-4, -2e-4, 0.001), 60.0, 90.5),
        # 1 + 3 k1 r2 = 0 at r2 = 1/0.9: the fold is at 46.5 deg
        "fold": DomainExample((500.0, 500.0, 512.0, 384.0, -0.3, 0.0, 0.0, 0.0, 0.0), 44.0, 48.0),
    }
    calibration_example = CalibrationExample((450.0, 452.0, 515.0, 380.0, -0.1, 0.01, 1e-4, -2e-4, 0.001), 30.0)
    family = None  # a pinhole's f is not an omnidirectional rig's

    @staticmethod
    def _k(params):
        return np.concatenate([params[4:9], np.zeros(3)])

    @classmethod
    def project(cls, params, p):
        params = np.asarray(params, dtype=float).reshape(9)
        q, _, _, valid = pinhole_project(params, cls._k(params), p, jac=False, n_k=5)
        return q, valid

    @classmethod
    def project_jac(cls, params, p, folds=True):
        params = np.asarray(params, dtype=float).reshape(9)
        return pinhole_project(params, cls._k(params), p, jac=True, n_k=5, folds=folds)

    @classmethod
    def unproject(cls, params, q):
        params = np.asarray(params, dtype=float).reshape(9)
        return pinhole_unproject(params, cls._k(params), q)
