"""Jeng and Tsai's analytic back-projection (their sec. 4, eqs. 13-28), transcribed.

:func:`back_project_paper` follows the paper's formulas: the mirror point
from the camera ray (eqs. 26-28), the mirror's normal (eqs. 13-16) and the
incident ray from coplanarity and equal angles (eqs. 17-25). Two fixes: eq.
27's ``K6`` has ``K3^2`` where the paper prints ``K2^2`` (the derivation gives
``K3``), and ``C_m``'s ``K_m`` is ``K_m1``. The paper leaves two root choices
to the reader: the mirror point is the nearer intersection on the mirror's
sheet, ahead of the camera, and of the two unit vectors with the right angle
to the normal in the plane of incidence, one is the ray back to the camera;
the other is the incident ray. Where ``x_i = x_cw`` (eq. 26's ``tan``) or the
elimination of eqs. 23-24 divides by zero, the same formulas run with x and
y exchanged (the mirror is symmetric). The model's own
:meth:`~omnibench.methods.models.hyperbolic_noncentral.HyperbolicNonCentralModel.unproject_rays`
is the same ray in vector form; ``tests/test_jeng_tsai.py`` checks that the two agree.

Frame: the mirror frame (origin at the inner focus, z from the camera to
the mirror), metres.
"""

from __future__ import annotations

import numpy as np

from ..models.hyperbolic_noncentral import HyperbolicNonCentralModel

#: the x and y axes exchanged (the formulas divide by ``x_i - x_cw``: run them on the dominant axis)
_SWAP_XY = [1, 0, 2]


def _mirror_point_paper(C_w, I, a, b):
    """Eqs. 26-28 with ``x`` the dominant horizontal axis of the ray: mirror points ``M (N, 3)`` and validity.

    ``C_w (3,)`` the camera centre, ``I (N, 3)`` the image points (eq. 12),
    both in the mirror frame; ``a, b`` the mirror (metres).
    """
    c = np.sqrt(a * a + b * b)
    xcw, ycw, zcw = C_w
    xi, yi, zi = I[:, 0], I[:, 1], I[:, 2]
    with np.errstate(all="ignore"):
        tan_phi = (yi - ycw) / (xi - xcw)
        K1 = ycw - xcw * tan_phi
        K2 = (zi - zcw) / (xi - xcw)
        K3 = zcw + c - xcw * K2
        K4 = b * b * (1.0 + tan_phi**2) - a * a * K2**2
        K5 = b * b * K1 * tan_phi - a * a * K2 * K3
        K6 = a * a * b * b + b * b * K1**2 - a * a * K3**2  # the paper prints K2^2
        disc = np.sqrt(np.maximum(K5 * K5 - K4 * K6, 0.0))
        best, best_d = np.full((len(xi), 3), np.nan), np.full(len(xi), np.inf)
        for sign in (1.0, -1.0):
            xm = (-K5 + sign * disc) / K4
            ym = K1 + xm * tan_phi
            z_line = K3 - c + K2 * xm
            ahead = (xm - xcw) * (xi - xcw) >= 0  # the paper's rule
            upper = z_line + c > 0  # on the mirror's sheet, not the other one
            d = np.hypot(xm - xcw, np.hypot(ym - ycw, z_line - zcw))
            take = ahead & upper & (d < best_d) & np.isfinite(d)
            zm = -c + b * np.sqrt(1.0 + (xm * xm + ym * ym) / (a * a))  # eq. 28
            best = np.where(take[:, None], np.stack([xm, ym, zm], axis=-1), best)
            best_d = np.where(take, d, best_d)
    return best, (K5 * K5 - K4 * K6 >= 0) & np.isfinite(best_d)


def _incident_ray_paper(C_w, M, a, b):
    """Eqs. 13-25: the unit incident directions ``w (N, 3)`` at mirror points ``M (N, 3)``, and ``|den| (N,)``.

    ``den`` is the denominator of the elimination (eqs. 23-24): the caller
    keeps, per point, the axis order that makes it larger.
    """
    c = np.sqrt(a * a + b * b)
    xcw, ycw, zcw = C_w
    xm, ym, zm = M[:, 0], M[:, 1], M[:, 2]
    with np.errstate(all="ignore"):
        phi = np.arctan2(ym, xm)  # eq. 13
        rm = np.hypot(xm, ym)
        root = np.sqrt(a**4 + c * c * rm * rm)
        sd, cd = b * rm / root, a * np.sqrt(a * a + rm * rm) / root  # eq. 16
        sp, cp = np.sin(phi), np.cos(phi)
        n = np.stack([sd * cp, sd * sp, -cd], axis=-1)
        Km1 = (ym - ycw) * cd + (zm - zcw) * sd * sp  # eq. 17
        Km2 = (xm - xcw) * cd + (zm - zcw) * sd * cp
        Km3 = (xcw - xm) * sd * sp - (ycw - ym) * sd * cp
        o = np.stack([xcw - xm, ycw - ym, zcw - zm], axis=-1)
        o_u = o / np.linalg.norm(o, axis=-1, keepdims=True)
        cos_rho = np.einsum("ij,ij->i", o_u, n)  # eq. 19
        den = Km2 * cd - Km3 * sd * sp
        Am = (Km1 * cd + Km3 * sd * cp) / den  # eq. 23
        Bm = -Km3 * cos_rho / den
        Cm = (Km1 * sp + Km2 * cp) * sd / den  # eq. 24 (the paper's "K_m" is K_m1)
        Dm = -Km2 * cos_rho / den
        qa = 1.0 + Am**2 + Cm**2
        qb = Am * Bm + Cm * Dm
        qc = Bm**2 + Dm**2 - 1.0
        sq = np.sqrt(np.maximum(qb * qb - qa * qc, 0.0))
        best, best_gap = np.full(M.shape, np.nan), np.full(len(xm), -np.inf)
        for sign in (1.0, -1.0):  # eq. 25: one root is the ray back to the camera
            wx = (-qb + sign * sq) / qa
            w = np.stack([wx, Am * wx + Bm, Cm * wx + Dm], axis=-1)
            gap = np.linalg.norm(w - o_u, axis=-1)
            take = gap > best_gap
            best = np.where(take[:, None], w, best)
            best_gap = np.where(take, gap, best_gap)
    return best, np.abs(den)


def back_project_paper(params, q):
    """Jeng and Tsai's analytic back-projection: pixels ``(N, 2)`` to ``(M, w, valid)`` in the mirror frame.

    ``params (14,)`` of ``hyperbolic-noncentral``; ``M (N, 3)`` the mirror
    point (metres), ``w (N, 3)`` the unit direction from it towards the scene
    (the incident ray reversed), ``valid (N,)``.
    """
    model = HyperbolicNonCentralModel
    params = np.asarray(params, dtype=float)
    fx, fy, cx, cy, kappa, a, b, rim = params[:8]
    R, _, C = model._camera(params)
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    md = np.stack([(q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy], axis=-1)
    m = md * (1.0 + kappa * np.sum(md * md, axis=-1))[:, None]  # eq. 9: ideal from distorted
    I = C + np.concatenate([m, np.ones((len(m), 1))], axis=1) @ R.T  # eq. 12, the image point
    y_dominant = np.abs(I[:, 1] - C[1]) > np.abs(I[:, 0] - C[0])
    M_x, ok_x = _mirror_point_paper(C, I, a, b)
    M_y, ok_y = _mirror_point_paper(C[_SWAP_XY], I[:, _SWAP_XY], a, b)
    M = np.where(y_dominant[:, None], M_y[:, _SWAP_XY], M_x)
    ok = np.where(y_dominant, ok_y, ok_x)
    w_x, den_x = _incident_ray_paper(C, M, a, b)
    w_y, den_y = _incident_ray_paper(C[_SWAP_XY], M[:, _SWAP_XY], a, b)
    w = np.where((den_y > den_x)[:, None], w_y[:, _SWAP_XY], w_x)
    ok &= (M[:, 0] ** 2 + M[:, 1] ** 2 <= rim * rim) & np.all(np.isfinite(w), axis=-1)
    return M, w, ok


__all__ = ["back_project_paper"]
