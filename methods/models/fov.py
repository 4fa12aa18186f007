"""The field-of-view model (Devernay and Faugeras 2001)."""

from __future__ import annotations

import numpy as np

from . import MODELS
from ._core import chain, normalised, pixels, unit
from .base import CalibrationExample, DomainExample, JointProjectionModel


@MODELS.register("fov")
class FOVModel(JointProjectionModel):
    """Devernay-Faugeras field-of-view model (Basalt's ``fov``, PTAM's ATAN camera).

    Parameters ``fx fy cx cy w`` (pixels; ``w`` in radians, ``0 < w < pi``).
    For ``p = (x, y, z)``, ``r = sqrt(x^2 + y^2)``::

        r_d = atan2(2 r tan(w / 2), z) / w         # distorted radius
        m = (x, y) r_d / r                          # (x, y) 2 tan(w / 2) / (w z) at r = 0
        q = (fx m_x + cx, fy m_y + cy)

    With ``r_u = r / z`` this is the published ``r_d = atan(2 r_u tan(w/2)) / w``;
    ``atan2`` continues it past 90 degrees off axis (``theta``): ``w r_d`` grows
    monotonically from 0 to ``pi`` as ``theta`` goes from 0 to 180 degrees.

    Valid domain: ``p != 0`` off the backward axis (``r > 0`` or ``z > 0``),
    for ``0 < w < pi``.

    Unprojection: ``r_d = |m|``, ``theta = atan2(sin(w r_d), 2 tan(w/2) cos(w r_d))``,
    ``v = (sin(theta) m / r_d, cos(theta))``; invalid where ``w r_d >= pi``.
    """

    name = "fov"
    param_names = ("fx", "fy", "cx", "cy", "w")
    examples = {
        "w1.2": DomainExample((300.0, 301.0, 515.0, 380.0, 1.2), 175.0, None),
        "w2.6": DomainExample((200.0, 200.0, 512.0, 384.0, 2.6), 175.0, None),
    }
    calibration_example = CalibrationExample((250.0, 251.0, 515.0, 380.0, 1.9), 115.0)
    family = None  # no rig gives an equivalent FOV block
    _W0 = 1.0  # start for w (radians) when fitting from a UCM

    relaxes_folds = False  # no folds to relax

    @classmethod
    def _project(cls, params, p, jac):
        params = np.asarray(params, dtype=float).reshape(5)
        w = params[4]
        t = np.tan(w / 2.0)
        p = np.asarray(p, dtype=float)
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        r = np.hypot(x, y)
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(r) & np.isfinite(z) & ((r > 0) | (z > 0)) & (0.0 < w < np.pi)
        r = np.where(valid, r, 1.0)
        z = np.where(valid, z, 1.0)
        a = 2.0 * t * r
        phi = np.arctan2(a, z)
        on_axis = r == 0
        r_safe = np.where(on_axis, 1.0, r)
        # g = r_d / r, the scale from (x, y) to m
        g = np.where(on_axis, 2.0 * t / (w * z), phi / (w * r_safe))
        m_x, m_y = g * x, g * y
        q = pixels(params, m_x, m_y)
        if not jac:
            return q, None, None, valid
        a2z2 = a * a + z * z
        d_g_d_z = -2.0 * t / (w * a2z2)
        with np.errstate(invalid="ignore"):
            d_g_d_r = np.where(on_axis, 0.0, (2.0 * t * z / a2z2 - phi / r_safe) / (w * r_safe))
        d_g_d_w = z * (1.0 + t * t) / (w * a2z2) - g / w
        # d m_x / d x = g + x d g/d r x / r, ...
        e_x, e_y = np.where(on_axis, 0.0, x / r_safe), np.where(on_axis, 0.0, y / r_safe)
        d_g_d_p = np.stack([d_g_d_r * e_x, d_g_d_r * e_y, d_g_d_z], axis=-1)
        xy = np.stack([x, y], axis=-1)
        d_m_d_p = xy[..., :, None] * d_g_d_p[..., None, :]
        d_m_d_p[..., 0, 0] += g
        d_m_d_p[..., 1, 1] += g
        d_q_d_p, d_q_d_params = chain(params, m_x, m_y, d_m_d_p, (xy * d_g_d_w[..., None])[..., None])
        return q, d_q_d_p, d_q_d_params, valid

    @classmethod
    def unproject(cls, params, q):
        params = np.asarray(params, dtype=float).reshape(5)
        w = params[4]
        m_x, m_y = normalised(params, q)
        with np.errstate(all="ignore"):
            r_d = np.hypot(m_x, m_y)
            valid = np.isfinite(r_d) & (w * r_d < np.pi) & (0.0 < w < np.pi)
            theta = np.arctan2(np.sin(w * r_d), 2.0 * np.tan(w / 2.0) * np.cos(w * r_d))
            s = np.where(r_d > 0, np.sin(theta) / np.where(r_d > 0, r_d, 1.0), 0.0)
            v, valid = unit(np.stack([s * m_x, s * m_y, np.cos(theta)], axis=-1), valid)
        return v, valid

    @classmethod
    def from_ucm(cls, fx, fy, cx, cy, xi):
        # near the axis r_d = theta 2 tan(w/2) / w: match the UCM's slope f / (1 + xi)
        w = cls._W0
        s = (1.0 + xi) * 2.0 * np.tan(w / 2.0) / w
        return np.array([fx / s, fy / s, cx, cy, w])
