"""Scaramuzza's Taylor polynomial model (OCamCalib), in omnibench's conventions."""

from __future__ import annotations

import numpy as np

from . import MODELS
from .base import CalibrationExample, DomainExample, JointProjectionModel

#: highest polynomial degree the parameter vector holds (a method fixes the higher terms at 0)
MAX_DEGREE = 6
_TABLE = 256  # samples of theta(rho) for the start of the inversion
_NEWTON_ITERS = 40
_NEWTON_TOL = 1e-15  # on rho, relative


@MODELS.register("scaramuzza")
class ScaramuzzaModel(JointProjectionModel):
    """The Cartesian polynomial model of Scaramuzza et al. 2006 (Caron eq. 3.18-3.20).

    Parameters ``fx fy cx cy a2 a3 a4 a5 a6`` (pixels; ``a*`` unitless).
    A pixel ``q`` lifts to normalised coordinates ``m = ((u - cx)/fx, (v - cy)/fy)``,
    ``rho = |m|``, and sees the ray along::

        (m_x, m_y, g(rho)),      g(rho) = 1 + a2 rho^2 + a3 rho^3 + ... + a6 rho^6

    Projection of a point ``p = (x, y, z)``: ``theta = atan2(|(x, y)|, z)``;
    ``rho`` solves ``atan2(rho, g(rho)) = theta``; ``m = rho (x, y) / |(x, y)|``
    (``m = 0`` on the axis), ``q = (fx m_x + cx, fy m_y + cy)``.

    Relation to OCamCalib (Caron eq. 3.18-3.19: ``[u', v', f(rho')] ~ X`` with
    ``f = a0 + a1 rho' + ... + aN rho'^N`` in pixel units): OCamCalib's frame
    and image axes are (row, column, z up out of the lens), ours are
    (column, row, z forward), so its ``(x, y, z)`` is our ``(y, x, -z)``, its
    ``(xc, yc)`` (1-based rows, columns) is ``(cy + 1, cx + 1)`` and its
    ``a0 < 0``. Its scale lives in ``a0``; ours in ``fx fy`` with ``g(0) = 1``
    (with ``F = -a0``: ``fx = F``, ``fy = c F`` for its stretch ``c``, and
    ``a_k = -a_k' F^(k - 1)``). As in OCamCalib ``a1 = 0``: the mapping is
    smooth and rotationally symmetric at the centre, so ``g'(0) = 0``.
    OCamCalib's skew terms ``d, e`` are not represented.

    Valid domain: ``p != 0`` and ``theta < theta_max = atan2(rho_f, g(rho_f))``
    where ``rho_f`` is the first positive root of ``g - rho g' = 1 - sum (k - 1)
    a_k rho^k`` (there ``theta(rho)`` stops increasing and the projection folds
    over); without a root ``theta_max = pi`` (never reached: the backward axis
    is invalid). Pixels with ``rho >= rho_f`` are invalid in :meth:`unproject`.

    The inversion of ``theta(rho)`` starts from a table of ``theta`` over
    ``[0, rho_f]`` and runs Newton's method safeguarded by bisection. The
    Jacobians are analytic (implicit function theorem):
    ``d rho / d theta = (rho^2 + g^2) / (g - rho g')``,
    ``d rho / d a_k = rho^(k + 1) / (g - rho g')``.
    """

    name = "scaramuzza"
    param_names = ("fx", "fy", "cx", "cy") + tuple(f"a{k}" for k in range(2, MAX_DEGREE + 1))
    # kept to rho <~ 2.5 so that the generic finite-difference Jacobian check (step 1e-6) resolves a5, a6
    examples = {
        "narrow": DomainExample((500.0, 500.0, 512.0, 384.0, 0.1, 0.0, 0.0, 0.0, 0.0), 55.0, 58.0),
        "fisheye": DomainExample((300.0, 301.0, 515.0, 380.0, -0.6, 0.02, -0.01, 0.001, -0.0002), 120.0, None),
        "wide-fold": DomainExample((300.0, 300.0, 512.0, 384.0, -0.5, 0.0, 0.03, 0.0, 0.0), 108.0, 112.0),
    }
    calibration_example = CalibrationExample((300.0, 302.0, 515.0, 380.0, -0.3, 0.02, -0.01, 0.0, 0.0), 95.0)
    family = None  # a polynomial's f is no rig's focal length

    # -- the polynomial --------------------------------------------------------------
    @staticmethod
    def _g(rho, a):
        """``g(rho)`` and ``g'(rho)``; ``a`` holds a2..a6."""
        g = np.zeros_like(rho)
        dg = np.zeros_like(rho)
        for k in range(MAX_DEGREE, 1, -1):  # Horner on 1 + a2 rho^2 + ..., a1 = 0
            g = (g + a[k - 2]) * rho
            dg = dg * rho + k * a[k - 2]
        g = g * rho + 1.0
        dg = dg * rho
        return g, dg

    @staticmethod
    def fold_rho(a) -> float:
        """First positive root of ``g - rho g'`` (``inf`` if none): the end of the domain in ``rho``."""
        a = np.asarray(a, dtype=float)
        if not np.any(a):
            return np.inf
        # 1 - sum (k - 1) a_k rho^k, highest power first
        coeffs = [-(k - 1) * a[k - 2] for k in range(MAX_DEGREE, 1, -1)] + [0.0, 1.0]
        roots = np.roots(np.trim_zeros(np.array(coeffs), "f"))
        real = [r.real for r in np.atleast_1d(roots) if abs(r.imag) <= 1e-9 * max(1.0, abs(r)) and r.real > 0]
        return float(min(real)) if real else np.inf

    @classmethod
    def theta_max(cls, a) -> float:
        """The largest angle off axis in the domain (radians)."""
        rho_f = cls.fold_rho(a)
        if not np.isfinite(rho_f):
            return np.pi
        g, _ = cls._g(np.array(rho_f), np.asarray(a, dtype=float))
        return float(np.arctan2(rho_f, g))

    @classmethod
    def _rho_of_theta(cls, theta, a, rho_f):
        """``rho`` with ``atan2(rho, g(rho)) = theta`` for ``theta (...)`` inside the domain (``rho_f``: the fold)."""
        if np.isfinite(rho_f):
            hi = rho_f
        else:  # theta -> pi as rho -> inf: take the table as far as the largest theta asked
            hi, t_need = 1.0, float(np.max(theta, initial=0.0))
            while hi < 1e8 and np.arctan2(hi, cls._g(np.array(hi), a)[0]) <= t_need:
                hi *= 2.0
        grid = np.linspace(0.0, hi, _TABLE)
        t_grid = np.arctan2(grid, cls._g(grid, a)[0])
        t_grid = np.maximum.accumulate(t_grid)  # monotonic by construction on [0, rho_f]
        j = np.clip(np.searchsorted(t_grid, theta, side="right") - 1, 0, _TABLE - 2)
        lo, up = grid[j], grid[j + 1]
        rho = np.interp(theta, t_grid, grid)
        for _ in range(_NEWTON_ITERS):
            g, dg = cls._g(rho, a)
            f = np.arctan2(rho, g) - theta
            lo = np.where(f < 0, rho, lo)
            up = np.where(f > 0, rho, up)
            h = g - rho * dg
            with np.errstate(divide="ignore", invalid="ignore"):
                step = f * (rho * rho + g * g) / h
            new = rho - step
            bad = ~np.isfinite(new) | (new < lo) | (new > up)
            new = np.where(bad, 0.5 * (lo + up), new)
            done = np.abs(new - rho) <= _NEWTON_TOL * (1.0 + rho)
            rho = new
            if np.all(done):
                break
        return rho

    # -- projection ------------------------------------------------------------------
    # the inversion of theta(rho) exists only inside the fold: the domain is never relaxed
    relaxes_folds = False

    @classmethod
    def _project(cls, params, p, jac):
        params = np.asarray(params, dtype=float).reshape(len(cls.param_names))
        fx, fy, cx, cy = params[:4]
        a = params[4:]
        p = np.asarray(p, dtype=float)
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        r = np.hypot(x, y)
        d2 = r * r + z * z
        theta = np.arctan2(r, z)
        rho_f = cls.fold_rho(a)
        theta_max = np.pi if not np.isfinite(rho_f) else float(np.arctan2(rho_f, cls._g(np.array(rho_f), a)[0]))
        valid = np.isfinite(d2) & (d2 > 0)
        valid &= theta < theta_max
        theta = np.where(valid, theta, 0.0)
        rho = cls._rho_of_theta(theta, a, rho_f)
        on_axis = r == 0
        r_safe = np.where(on_axis, 1.0, r)
        e_x, e_y = np.where(on_axis, 0.0, x / r_safe), np.where(on_axis, 0.0, y / r_safe)
        m_x, m_y = rho * e_x, rho * e_y
        q = np.stack([fx * m_x + cx, fy * m_y + cy], axis=-1)
        if not jac:
            return q, None, None, valid
        g, dg = cls._g(rho, a)
        h = np.where(valid, g - rho * dg, 1.0)
        d_rho_d_theta = (rho * rho + g * g) / h
        d2_safe = np.where(valid, d2, 1.0)
        # d theta / d p = (z x / (r d2), z y / (r d2), -r / d2)
        dth = np.stack([z * e_x / d2_safe, z * e_y / d2_safe, -r / d2_safe], axis=-1)
        d_rho_d_p = d_rho_d_theta[..., None] * dth
        k = rho / r_safe**3
        zero = np.zeros_like(x)
        de = np.stack([np.stack([y * y * k, -x * y * k, zero], axis=-1),
                       np.stack([-x * y * k, x * x * k, zero], axis=-1)], axis=-2)  # rho d e / d p
        d_m_d_p = np.stack([e_x, e_y], axis=-1)[..., :, None] * d_rho_d_p[..., None, :] + de
        # on the axis: m = (x, y) / |p| to first order (g(0) = 1, g'(0) = 0)
        axis_jac = np.zeros(x.shape + (2, 3))
        inv = 1.0 / np.where(valid & on_axis, np.sqrt(d2_safe), 1.0)
        axis_jac[..., 0, 0] = inv
        axis_jac[..., 1, 1] = inv
        d_m_d_p = np.where(on_axis[..., None, None], axis_jac, d_m_d_p)
        d_q_d_p = np.stack([fx * d_m_d_p[..., 0, :], fy * d_m_d_p[..., 1, :]], axis=-2)
        powers = np.stack([rho ** (kk + 1) for kk in range(2, MAX_DEGREE + 1)], axis=-1) / h[..., None]
        d_q_d_params = np.zeros(q.shape + (len(cls.param_names),))
        d_q_d_params[..., 0, 0], d_q_d_params[..., 1, 1] = m_x, m_y
        d_q_d_params[..., 0, 2], d_q_d_params[..., 1, 3] = 1.0, 1.0
        d_q_d_params[..., 0, 4:] = (fx * e_x)[..., None] * powers
        d_q_d_params[..., 1, 4:] = (fy * e_y)[..., None] * powers
        return q, d_q_d_p, d_q_d_params, valid

    @classmethod
    def unproject(cls, params, q):
        params = np.asarray(params, dtype=float).reshape(len(cls.param_names))
        fx, fy, cx, cy = params[:4]
        a = params[4:]
        q = np.asarray(q, dtype=float)
        with np.errstate(all="ignore"):
            m_x, m_y = (q[..., 0] - cx) / fx, (q[..., 1] - cy) / fy
            rho = np.hypot(m_x, m_y)
            valid = np.isfinite(rho) & (rho < cls.fold_rho(a))
            g, _ = cls._g(np.where(valid, rho, 0.0), a)
            v = np.stack([m_x, m_y, g], axis=-1)
            n = np.linalg.norm(v, axis=-1)
            valid &= np.isfinite(n) & (n > 0)
            v = v / np.where(valid, n, 1.0)[..., None]
        return v, valid

    @classmethod
    def from_ucm(cls, fx, fy, cx, cy, xi, degree: int = 4, theta_max_rad: float = np.radians(100.0)):
        """The polynomial of ``degree`` closest to a unified model out to ``theta_max_rad``.

        The UCM's own ray is ``(m_u, g_u(|m_u|))`` with
        ``g_u(r) = 1 - xi (r^2 + 1) / (xi + sqrt(1 + (1 - xi^2) r^2))``, so with
        ``f = f_u / (1 + xi)`` (the slope at the centre) ``g(rho) = (1 + xi)
        g_u(rho / (1 + xi))``; ``a2..a_degree`` are its least-squares fit on
        ``rho`` up to the UCM's radius at ``theta_max_rad`` (kept inside the
        UCM's domain).
        """
        xi = float(xi)
        t_lim = np.arccos(-xi if xi <= 1.0 else -1.0 / xi) - 1e-3  # the UCM's domain
        t = min(theta_max_rad, t_lim)
        r_max = np.sin(t) / (np.cos(t) + xi) if np.cos(t) + xi > 1e-9 else 10.0
        rho_max = (1.0 + xi) * r_max
        rho = np.linspace(0.0, rho_max, 200)
        r = rho / (1.0 + xi)
        g_u = 1.0 - xi * (r * r + 1.0) / (xi + np.sqrt(np.maximum(1.0 + (1.0 - xi * xi) * r * r, 0.0)))
        target = (1.0 + xi) * g_u - 1.0
        A = np.stack([rho**k for k in range(2, degree + 1)], axis=1)
        coef = np.linalg.lstsq(A, target, rcond=None)[0]
        a = np.zeros(MAX_DEGREE - 1)
        a[: degree - 1] = coef
        return np.concatenate([[fx / (1.0 + xi), fy / (1.0 + xi), cx, cy], a])


__all__ = ["ScaramuzzaModel", "MAX_DEGREE"]
