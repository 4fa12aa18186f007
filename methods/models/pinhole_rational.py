"""Pinhole with OpenCV's rational distortion (``CALIB_RATIONAL_MODEL``; mrcal's ``LENSMODEL_OPENCV8``)."""

from __future__ import annotations

import numpy as np

from . import MODELS
from ._brown import pinhole_project, pinhole_unproject
from .base import CalibrationExample, CameraModel, DomainExample


@MODELS.register("pinhole-rational")
class PinholeRationalModel(CameraModel):
    """Pinhole camera with OpenCV's 8-coefficient rational distortion.

    Parameters ``fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6`` (pixels; the rest
    unitless), OpenCV's ``distCoeffs`` order and mrcal's ``LENSMODEL_OPENCV8``.
    For ``p = (x, y, z)``, ``m = (x, y) / z``, ``r2 = |m|^2``::

        g = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
        d_x = m_x g + 2 p1 m_x m_y + p2 (r2 + 2 m_x^2)
        d_y = m_y g + p1 (r2 + 2 m_y^2) + 2 p2 m_x m_y
        q = (fx d_x + cx, fy d_y + cy)

    Valid domain: ``z > 0`` (a pinhole model cannot see 90 degrees or more off
    axis; fits of wide lenses fail or degrade well before that) and ``r2``
    below the first positive root of ``d(r g)/dr`` and of the denominator
    (past it the radial mapping folds over). Tangential terms are not checked.

    Unprojection inverts the distortion by Newton's method (20 iterations;
    ``valid`` requires convergence inside the radial fold), ``v = (m, 1) / |(m, 1)|``.

    The rational term is degenerate: scaling ``k1 k2 k3`` and ``k4 k5 k6``
    together by a large factor leaves ``g`` almost unchanged, and fits run off
    along that valley (to coefficients of 1e8 whose ratio matches the data,
    or to a pole-zero pair that folds the projection inside the image).
    :meth:`prior_residuals` adds a ridge on the denominator ``k4 k5 k6``
    (``RIDGE_PX`` pixels per unit coefficient): the numerator then carries
    the distortion, as in ``pinhole-radtan``, and the denominator only what
    the data insist on. (A ridge of 1 px on all six still let sigma = 0.5 px
    fits fold.)
    """

    name = "pinhole-rational"
    can_project_behind_camera = False
    param_names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    examples = {
        "mild": DomainExample((500.0, 500.0, 512.0, 384.0, 0.1, 0.01, 1e-4, 2e-4, 0.001, 0.3, 0.02, 0.002), 60.0, 90.5),
        "barrel": DomainExample((400.0, 400.0, 512.0, 384.0, -0.2, 0.05, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0), 70.0, 90.5),
    }
    calibration_example = CalibrationExample(
        (450.0, 450.0, 515.0, 380.0, 0.1, 0.01, 1e-4, 2e-4, 0.001, 0.3, 0.02, 0.002), 30.0)
    family = None  # a pinhole's f is not an omnidirectional rig's
    RIDGE_PX = 10.0
    _RADIAL = (9, 10, 11)

    @classmethod
    def project(cls, params, p):
        params = np.asarray(params, dtype=float).reshape(12)
        q, _, _, valid = pinhole_project(params, params[4:], p, jac=False, n_k=8)
        return q, valid

    @classmethod
    def project_jac(cls, params, p, folds=True):
        params = np.asarray(params, dtype=float).reshape(12)
        return pinhole_project(params, params[4:], p, jac=True, n_k=8, folds=folds)

    @classmethod
    def unproject(cls, params, q):
        params = np.asarray(params, dtype=float).reshape(12)
        return pinhole_unproject(params, params[4:], q)

    @classmethod
    def prior_residuals(cls, params):
        params = np.asarray(params, dtype=float).reshape(12)
        J = np.zeros((len(cls._RADIAL), 12))
        J[np.arange(len(cls._RADIAL)), cls._RADIAL] = cls.RIDGE_PX
        return cls.RIDGE_PX * params[list(cls._RADIAL)], J
