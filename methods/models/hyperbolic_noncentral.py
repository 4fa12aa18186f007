"""A perspective camera, anywhere, looking at a known hyperbolic mirror: non-central (Jeng and Tsai 2008)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from omnibench.conventions import rotvec_to_matrix
from omnibench.so3 import rotations

from . import MODELS
from .base import CalibrationExample, CameraModel, DomainExample

_NEWTON_ITERS = 30
_NEWTON_TOL = 1e-13  # on the mirror point, relative to a
_DIST_ITERS = 30
# the model frame is the mirror frame with z reversed (as the rig's unified-model equivalent)
_FLIP = np.array([1.0, 1.0, -1.0])


def _path_derivatives(x, y, a, b, C, px, py, pz):
    """The path's gradient and Hessian over the mirror point's ``(x, y)``, one ``(N,)`` array per entry.

    Path ``|M - C| + |M - p|``, ``M = (x, y, h(x, y))`` on the mirror, ``C (3,)``
    the camera centre, ``p = (px, py, pz)`` the scene points (mirror frame,
    metres). With ``u_i`` the unit vectors from ``C`` and ``p`` to ``M``,
    ``u = u_1 + u_2``, ``j_x = (1, 0, h_x)`` and ``j_y = (0, 1, h_y)``:
    ``g = (j_x . u, j_y . u)`` and
    ``H_kl = sum_i (j_k . j_l - (u_i . j_k)(u_i . j_l)) / d_i + u_z h_kl``.
    Written per coordinate: the Newton loop runs it several times per
    projection on a few dozen points, where each numpy call's overhead, not
    the arithmetic, is the cost. Returns ``(gx, gy, Hxx, Hxy, Hyy)`` and what
    the Jacobians need, ``(h, S, hx, hy, u1, u2, d1, d2)`` (``u_i`` as
    ``(x, y, z)`` tuples).
    """
    c = np.sqrt(a * a + b * b)
    S = np.sqrt(1.0 + (x * x + y * y) / (a * a))
    hx, hy = b * x / (a * a * S), b * y / (a * a * S)
    k = b / (a**4 * S**3)
    hxx, hyy, hxy = b / (a * a * S) - k * x * x, b / (a * a * S) - k * y * y, -k * x * y
    h = -c + b * S
    e1x, e1y, e1z = x - C[0], y - C[1], h - C[2]
    e2x, e2y, e2z = x - px, y - py, h - pz
    d1 = np.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    d2 = np.sqrt(e2x * e2x + e2y * e2y + e2z * e2z)
    d1, d2 = np.where(d1 > 0, d1, 1.0), np.where(d2 > 0, d2, 1.0)
    u1x, u1y, u1z = e1x / d1, e1y / d1, e1z / d1
    u2x, u2y, u2z = e2x / d2, e2y / d2, e2z / d2
    uz = u1z + u2z
    gx, gy = (u1x + u2x) + uz * hx, (u1y + u2y) + uz * hy
    jxx, jyy, jxy = 1.0 + hx * hx, 1.0 + hy * hy, hx * hy
    a1x, a1y = u1x + u1z * hx, u1y + u1z * hy
    a2x, a2y = u2x + u2z * hx, u2y + u2z * hy
    Hxx = (jxx - a1x * a1x) / d1 + (jxx - a2x * a2x) / d2 + uz * hxx
    Hyy = (jyy - a1y * a1y) / d1 + (jyy - a2y * a2y) / d2 + uz * hyy
    Hxy = (jxy - a1x * a1y) / d1 + (jxy - a2x * a2y) / d2 + uz * hxy
    return (gx, gy, Hxx, Hxy, Hyy), (h, S, hx, hy, (u1x, u1y, u1z), (u2x, u2y, u2z), d1, d2)


def _newton_step(x, y, a, b, C, px, py, pz):
    """One damped Newton step ``(step_x, step_y, |step|)`` (metres, ``(N,)`` each) towards the path's stationarity.

    Arguments as :func:`_path_derivatives`. Steps are capped at ``a / 2``; a
    singular Hessian gives no step.
    """
    (gx, gy, Hxx, Hxy, Hyy), _ = _path_derivatives(x, y, a, b, C, px, py, pz)
    det = Hxx * Hyy - Hxy * Hxy
    good = np.abs(det) > 1e-300
    det = np.where(good, det, 1.0)
    step_x = np.where(good, (Hyy * gx - Hxy * gy) / det, 0.0)
    step_y = np.where(good, (Hxx * gy - Hxy * gx) / det, 0.0)
    norm = np.sqrt(step_x * step_x + step_y * step_y)
    cap = np.minimum(1.0, 0.5 * a / np.maximum(norm, 1e-300))
    return step_x * cap, step_y * cap, norm


@lru_cache(maxsize=8)
def _camera_of(key: bytes):
    """:meth:`HyperbolicNonCentralModel._camera` of the parameters ``a b rim rx ry rz tx ty tz`` packed in ``key``."""
    a, b, _, rx, ry, rz, tx, ty, tz = np.frombuffer(key, dtype=float)
    c = np.sqrt(a * a + b * b)
    (R,), (J_r,) = rotations(np.array([rx, ry, rz]))
    C = np.array([tx, ty, tz - 2.0 * c])
    for m in (R, J_r, C):
        m.setflags(write=False)
    return R, J_r, C


@MODELS.register("hyperbolic-noncentral")
class HyperbolicNonCentralModel(CameraModel):
    """A pinhole camera with Tsai's radial distortion, posed freely below a hyperbolic mirror.

    Parameters ``fx fy cx cy kappa a b rim_radius rx ry rz tx ty tz``: the
    camera's pixels (``fx fy cx cy``, px) and radial distortion (``kappa``,
    unitless, on normalised coordinates); the mirror (``a b rim_radius``,
    metres; the manufacturer's data, held fixed by a calibration); the camera's
    pose relative to its ideal one (``rx ry rz`` rotation vector, radians;
    ``tx ty tz`` metres), exactly the ``[misalignment]`` of the
    ``hypercatadioptric`` rig: ``p_ideal = R p_cam + t``, the ideal camera
    centred on the mirror's outer focus with the mirror frame's axes.

    Frames: the mirror frame has its origin at the inner focus and z from the
    camera to the mirror; the mirror is ``z = -c + b sqrt(1 + (x^2 + y^2)/a^2)``,
    ``c = sqrt(a^2 + b^2)``, cut at ``rim_radius``. The model's frame is the
    mirror frame with z reversed, ``(x, y, -z)`` (as the rig's unified-model
    equivalent: the image centre sees +z). With zero misalignment and
    ``kappa = 0`` the model is central and equals the unified model
    ``xi = 2 b c / (b^2 + c^2)``, ``f_u = f a^2 / (b^2 + c^2)``.

    Projection (point -> pixel): the mirror point ``M`` where the path camera
    centre -> ``M`` -> point is stationary (Fermat: the law of reflection),
    by Newton's method on ``M``'s ``(x, y)`` with the exact Hessian, started
    at the central solution; ``p_cam = R^T (M - C)``, ``m = p_cam_xy / p_cam_z``;
    the distorted ``m_d`` solves ``m = m_d (1 + kappa |m_d|^2)`` (Tsai's model,
    Jeng and Tsai eq. 9); ``q = (fx m_d_x + cx, fy m_d_y + cy)``. Jacobians:
    implicit differentiation of the stationarity (point, camera centre and
    rotation, mirror ``a b``) and the chain rule.

    Valid where Newton converged, ``M`` is inside the rim, the point is in
    front of the mirror and the camera on its outer side, ``p_cam_z > 0``, and
    the distortion is invertible (``1 + 3 kappa |m_d|^2 > 0``).

    Unprojection (pixel -> ray), the analytic back-projection of Jeng and
    Tsai section 4: undistort, intersect the camera ray with the mirror,
    reflect about the normal. :meth:`unproject` returns the reflected ray's
    direction (exact for far points; the bearing from the inner focus when
    central), :meth:`unproject_rays` the ray's origin on the mirror too.
    """

    name = "hyperbolic-noncentral"
    param_names = ("fx", "fy", "cx", "cy", "kappa", "a", "b", "rim_radius", "rx", "ry", "rz", "tx", "ty", "tz")
    examples = {  # aligned, so central; 2 mm mirror so points 1 cm away are outside it; the rim is at 104.5 deg
        "aligned-small": DomainExample((780.0, 781.0, 511.5, 383.5, 0.0, 0.002, 0.002, 0.003, 0, 0, 0, 0, 0, 0),
                                       100.0, 106.0),
    }
    # the hypercatadioptric rig's "misaligned" example; its mirror is the known prior
    calibration_example = CalibrationExample(
        (780.0, 780.0, 511.5, 383.5, 0.0, 0.02, 0.02, 0.03, 0.01, -0.02, 0.005, 0.002, -0.001, 0.003), 80.0,
        priors={"mirror_shape": {"kind": "hyperboloid", "a": 0.02, "b": 0.02, "rim_radius": 0.03}})
    family = None  # no rig gives an equivalent block of this model: only the principal point compares
    central = False

    # -- geometry helpers ------------------------------------------------------------
    @staticmethod
    def _camera(params):
        """``(R, J_r, C)``: the camera's rotation ``(3, 3)`` (``p_mirror = R p_cam + C``), the right Jacobian
        ``(3, 3)`` of its rotation vector and its centre ``C (3,)`` in the mirror frame (metres).

        Read-only arrays, remembered for the last few cameras: a pose solve
        projects through one camera hundreds of times.
        """
        return _camera_of(np.asarray(params[5:14], dtype=float).tobytes())

    @staticmethod
    def _surface(xy, a, b):
        """Mirror points ``(N, 3)``, first and second derivatives of the height."""
        x, y = xy[..., 0], xy[..., 1]
        c = np.sqrt(a * a + b * b)
        S = np.sqrt(1.0 + (x * x + y * y) / (a * a))
        h = -c + b * S
        hx, hy = b * x / (a * a * S), b * y / (a * a * S)
        k = b / (a**4 * S**3)
        hxx, hyy, hxy = b / (a * a * S) - k * x * x, b / (a * a * S) - k * y * y, -k * x * y
        M = np.stack([x, y, h], axis=-1)
        return M, (hx, hy), (hxx, hxy, hyy)

    @staticmethod
    def _stationarity(xy, a, b, C, p):
        """The path's gradient ``g (N, 2)`` over the mirror point's ``(x, y)`` and its Hessian ``(N, 2, 2)``.

        :func:`_path_derivatives` at ``xy (N, 2)``, points ``p (N, 3)``, as
        arrays; also returns what the Jacobians need,
        ``(M, S, hx, hy, u1, u2, d1, d2, u)`` (``u = u1 + u2``, ``(N, 3)`` each).
        """
        x, y = xy[:, 0], xy[:, 1]
        (gx, gy, Hxx, Hxy, Hyy), (h, S, hx, hy, u1, u2, d1, d2) = _path_derivatives(x, y, a, b, C, p[:, 0],
                                                                                   p[:, 1], p[:, 2])
        H = np.empty((len(x), 2, 2))
        H[:, 0, 0], H[:, 1, 1] = Hxx, Hyy
        H[:, 0, 1] = H[:, 1, 0] = Hxy
        u1, u2 = np.stack(u1, axis=-1), np.stack(u2, axis=-1)
        M = np.stack([x, y, h], axis=-1)
        return np.stack([gx, gy], axis=-1), H, (M, S, hx, hy, u1, u2, d1, d2, u1 + u2)

    @classmethod
    def mirror_points(cls, params, p_mirror):
        """Reflection points ``M (N, 3)`` for points ``(N, 3)`` in the mirror frame, and convergence.

        Newton's method on the path's gradient, started where the line from the
        inner focus to the point meets the mirror (the solution when central).
        Returns ``(M, converged, (xy, C))``.
        """
        params = np.asarray(params, dtype=float)
        a, b = params[5], params[6]
        c = np.sqrt(a * a + b * b)
        _, _, C = cls._camera(params)
        p = np.asarray(p_mirror, dtype=float).reshape(-1, 3)
        n = np.linalg.norm(p, axis=-1)
        w = p / np.where(n > 0, n, 1.0)[:, None]
        den = b - c * w[:, 2]
        ok = (n > 0) & (den > 1e-12)
        lam = np.where(ok, a * a / np.where(ok, den, 1.0), 0.0)
        xy = lam[:, None] * w[:, :2]
        x, y = xy[:, 0].copy(), xy[:, 1].copy()
        px, py, pz = p[:, 0].copy(), p[:, 1].copy(), p[:, 2].copy()
        converged = np.zeros(len(p), dtype=bool)
        idx = np.flatnonzero(ok)
        for _ in range(_NEWTON_ITERS):
            if len(idx) == 0:
                break
            step_x, step_y, norm = _newton_step(x[idx], y[idx], a, b, C, px[idx], py[idx], pz[idx])
            x[idx] -= step_x
            y[idx] -= step_y
            done = norm <= _NEWTON_TOL * a
            converged[idx[done]] = True
            idx = idx[~done]
        xy = np.stack([x, y], axis=-1)
        M = cls._surface(xy, a, b)[0]
        return M, converged & ok & np.all(np.isfinite(M), axis=-1), (xy, C)

    @classmethod
    def mirror_normals(cls, M, a, b):
        """Outward unit normals (towards the camera side) at mirror points ``M (..., 3)``."""
        c = np.sqrt(a * a + b * b)
        nrm = np.stack([M[..., 0] / a**2, M[..., 1] / a**2, -(M[..., 2] + c) / b**2], axis=-1)
        return nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)

    @staticmethod
    def _distort(m, kappa):
        """``m_d`` with ``m = m_d (1 + kappa |m_d|^2)`` (Newton on the radius) and its validity."""
        r_u = np.linalg.norm(m, axis=-1)
        if kappa == 0.0:
            return m.copy(), np.isfinite(r_u)
        r = r_u.copy()
        for _ in range(_DIST_ITERS):
            f = r * (1.0 + kappa * r * r) - r_u
            df = 1.0 + 3.0 * kappa * r * r
            r = r - f / np.where(df > 0, df, np.nan)
        ok = np.isfinite(r) & (1.0 + 3.0 * kappa * r * r > 0) & (r >= 0)
        ok &= np.abs(r * (1.0 + kappa * r * r) - r_u) <= 1e-12 * np.maximum(1.0, r_u)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(r_u > 0, r / np.where(r_u > 0, r_u, 1.0), 1.0)
        return m * scale[..., None], ok

    # -- projection ------------------------------------------------------------------
    @classmethod
    def project(cls, params, p):
        q, valid, _ = cls._project(params, p)
        return q, valid

    @classmethod
    def _project(cls, params, p):
        params = np.asarray(params, dtype=float).reshape(14)
        fx, fy, cx, cy, kappa, a, b, rim = params[:8]
        p = np.asarray(p, dtype=float)
        shape = p.shape[:-1]
        pm = p.reshape(-1, 3) * _FLIP
        with np.errstate(all="ignore"):
            M, ok, (xy, C) = cls.mirror_points(params, pm)
            R, J_r, _ = cls._camera(params)
            nrm = cls.mirror_normals(M, a, b)
            pc = (M - C) @ R  # R^T (M - C)
            z = np.where(pc[:, 2] > 0, pc[:, 2], 1.0)
            m = pc[:, :2] / z[:, None]
            md, ok_d = cls._distort(m, kappa)
            valid = (ok & ok_d & (pc[:, 2] > 0) & (M[:, 0] ** 2 + M[:, 1] ** 2 <= rim * rim)
                     & (np.einsum("ij,ij->i", pm - M, nrm) > 0) & (np.einsum("ij,ij->i", C - M, nrm) > 0))
            q = np.stack([fx * md[:, 0] + cx, fy * md[:, 1] + cy], axis=-1)
        state = (pm, M, xy, C, R, J_r, pc, m, md)
        return q.reshape(shape + (2,)), valid.reshape(shape), state

    @classmethod
    def project_jac(cls, params, p, folds: bool = True):
        """``(q, d_q_d_p, d_q_d_params, valid)``, analytic (implicit differentiation of the stationarity)."""
        params = np.asarray(params, dtype=float).reshape(14)
        fx, fy, cx, cy, kappa, a, b, rim = params[:8]
        c = np.sqrt(a * a + b * b)
        p = np.asarray(p, dtype=float)
        shape = p.shape[:-1]
        q, valid, (pm, M, xy, C, R, J_r, pc, m, md) = cls._project(params, p)
        vflat = valid.reshape(-1)
        N = len(pm)
        with np.errstate(all="ignore"):
            _, H, (_, S, hx, hy, u1, u2, d1, d2, u) = cls._stationarity(xy, a, b, C, pm)
            H = np.where(vflat[:, None, None], H, np.eye(2))
            Hinv = np.linalg.inv(H)
            J = np.zeros((N, 3, 2))
            J[:, 0, 0] = J[:, 1, 1] = 1.0
            J[:, 2, 0], J[:, 2, 1] = hx, hy
            eye = np.eye(3)
            P1 = (eye - u1[:, :, None] * u1[:, None, :]) / d1[:, None, None]
            P2 = (eye - u2[:, :, None] * u2[:, None, :]) / d2[:, None, None]
            # g(s; p, C, a, b) = J^T u = 0: ds = -H^-1 (dg/dp dp + dg/dC dC + dg/da da + ...)
            JHJt = J @ Hinv @ np.swapaxes(J, 1, 2)  # (N, 3, 3): dM = -JHJt (d(J^T u)-terms)
            dM_dp = JHJt @ P2
            dM_dC = JHJt @ P1
            # the mirror's a and b at fixed (x, y): M_z and the slopes change, and C moves with c
            r2 = xy[:, 0] ** 2 + xy[:, 1] ** 2
            dh = {"a": -a / c - b * r2 / (a**3 * S), "b": -b / c + S}
            dslope = {"a": b * (-2.0 / (a**3 * S) + r2 / (a**5 * S**3)), "b": 1.0 / (a * a * S)}
            dCz = {"a": -2.0 * a / c, "b": -2.0 * b / c}
            z = np.where(pc[:, 2] > 0, pc[:, 2], 1.0)
            dm_dpc = np.zeros((N, 2, 3))
            dm_dpc[:, 0, 0] = dm_dpc[:, 1, 1] = 1.0 / z
            dm_dpc[:, :, 2] = -m / z[:, None]
            r2d = np.sum(md * md, axis=-1)
            A = (1.0 + kappa * r2d)[:, None, None] * np.eye(2) + 2.0 * kappa * md[:, :, None] * md[:, None, :]
            Ainv = np.linalg.inv(np.where(vflat[:, None, None], A, np.eye(2)))
            F = np.array([[fx, 0.0], [0.0, fy]])
            dq_dpc = F @ Ainv @ dm_dpc  # (N, 2, 3)
            dq_dM = dq_dpc @ R.T
            d_q_d_p = (dq_dM @ dM_dp) * _FLIP  # the model frame is the mirror frame with z reversed
            dq_dC = dq_dM @ dM_dC - dq_dpc @ R.T
            Sx = np.zeros((N, 3, 3))  # d p_cam / d r = [p_cam]x J_r
            Sx[:, 0, 1], Sx[:, 0, 2] = -pc[:, 2], pc[:, 1]
            Sx[:, 1, 0], Sx[:, 1, 2] = pc[:, 2], -pc[:, 0]
            Sx[:, 2, 0], Sx[:, 2, 1] = -pc[:, 1], pc[:, 0]
            d_q_d_params = np.zeros((N, 2, 14))
            d_q_d_params[:, 0, 0], d_q_d_params[:, 1, 1] = md[:, 0], md[:, 1]
            d_q_d_params[:, 0, 2] = d_q_d_params[:, 1, 3] = 1.0
            d_q_d_params[:, :, 4] = -(F @ Ainv @ (md * r2d[:, None])[..., None])[..., 0]
            d_q_d_params[:, :, 8:11] = dq_dpc @ Sx @ J_r
            d_q_d_params[:, :, 11:14] = dq_dC
            for j, name in ((5, "a"), (6, "b")):
                dMz = np.zeros((N, 3))
                dMz[:, 2] = dh[name]
                dC = np.array([0.0, 0.0, dCz[name]])
                # d(J^T u) at fixed s: the slopes' change against u_z, u's change with M_z and C
                du = np.einsum("nij,nj->ni", P1 + P2, dMz) - P1 @ dC
                dg = np.stack([du[:, 0] + du[:, 2] * hx, du[:, 1] + du[:, 2] * hy], axis=-1)
                dg += u[:, 2:3] * (dslope[name] * xy.T).T
                dM = dMz - np.einsum("nij,njk,nk->ni", J, Hinv, dg)
                d_q_d_params[:, :, j] = np.einsum("nij,nj->ni", dq_dM, dM) - dq_dpc @ (R.T @ dC)
            d_q_d_p[~vflat] = 0.0
            d_q_d_params[~vflat] = 0.0
        return (q, d_q_d_p.reshape(shape + (2, 3)), d_q_d_params.reshape(shape + (2, 14)), valid)

    # -- back-projection -------------------------------------------------------------
    @classmethod
    def unproject_rays(cls, params, q):
        """Pixels ``(..., 2)`` to rays: origins on the mirror ``(..., 3)``, unit directions, validity.

        Model frame. The camera ray ``C + t d`` meets the mirror where
        ``(z + c)^2 / b^2 - (x^2 + y^2) / a^2 = 1`` (the nearer root on the upper
        sheet); the reflected direction is ``d - 2 (d . n) n``.
        """
        params = np.asarray(params, dtype=float).reshape(14)
        fx, fy, cx, cy, kappa, a, b, rim = params[:8]
        R, _, C = cls._camera(params)
        c = np.sqrt(a * a + b * b)
        q = np.asarray(q, dtype=float)
        shape = q.shape[:-1]
        q = q.reshape(-1, 2)
        with np.errstate(all="ignore"):
            md = np.stack([(q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy], axis=-1)
            m = md * (1.0 + kappa * np.sum(md * md, axis=-1))[:, None]
            d = np.concatenate([m, np.ones((len(m), 1))], axis=1) @ R.T
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            ez = C[2] + c
            A = d[:, 2] ** 2 / b**2 - (d[:, 0] ** 2 + d[:, 1] ** 2) / a**2
            B = 2.0 * (ez * d[:, 2] / b**2 - (C[0] * d[:, 0] + C[1] * d[:, 1]) / a**2)
            Cq = ez * ez / b**2 - (C[0] ** 2 + C[1] ** 2) / a**2 - 1.0
            disc = B * B - 4.0 * A * Cq
            sq = np.sqrt(np.maximum(disc, 0.0))
            qq = -0.5 * (B + np.where(B >= 0, sq, -sq))
            t1 = np.where(np.abs(A) > 1e-30, qq / np.where(np.abs(A) > 1e-30, A, 1.0), np.inf)
            t2 = np.where(np.abs(qq) > 1e-30, Cq / np.where(np.abs(qq) > 1e-30, qq, 1.0), np.inf)
            up1 = (t1 > 0) & np.isfinite(t1) & (C[2] + t1 * d[:, 2] + c > 0)
            up2 = (t2 > 0) & np.isfinite(t2) & (C[2] + t2 * d[:, 2] + c > 0)
            t = np.where(up1 & up2, np.minimum(t1, t2), np.where(up1, t1, t2))
            M = C + t[:, None] * d
            valid = (disc >= 0) & (up1 | up2) & (M[:, 0] ** 2 + M[:, 1] ** 2 <= rim * rim)
            valid &= np.isfinite(m).all(axis=-1) & (1.0 + 3.0 * kappa * np.sum(md * md, axis=-1) > 0)
            nrm = cls.mirror_normals(M, a, b)
            w = d - 2.0 * np.einsum("ij,ij->i", d, nrm)[:, None] * nrm
        M = np.where(valid[:, None], M, np.nan) * _FLIP
        w = np.where(valid[:, None], w, np.nan) * _FLIP
        return M.reshape(shape + (3,)), w.reshape(shape + (3,)), valid.reshape(shape)

    @classmethod
    def unproject(cls, params, q):
        _, w, valid = cls.unproject_rays(params, q)
        return np.where(valid[..., None], w, 0.0), valid

    @classmethod
    def from_ucm(cls, fx, fy, cx, cy, xi, a: float | None = None, b: float | None = None,
                 rim_radius: float | None = None):
        """The aligned camera whose unified model is ``(fx, fy, cx, cy, xi)``.

        With the mirror given (``a, b``) ``xi`` is the mirror's and is not used;
        without, the mirror is ``a = 0.02`` m with the ``b`` that gives ``xi``
        (``0 < xi < 1``), and ``rim_radius = 1.5 a``. ``f = f_u (b^2 + c^2) / a^2``.
        """
        if a is None or b is None:
            a = 0.02
            xi = float(np.clip(xi, 1e-6, 1.0 - 1e-9))
            # xi = 2 t sqrt(1 + t^2) / (1 + 2 t^2) with t = b / a: increasing from 0 to 1
            lo, hi = 0.0, 1.0
            while 2 * hi * np.sqrt(1 + hi * hi) / (1 + 2 * hi * hi) < xi:
                hi *= 2.0
            for _ in range(200):
                t = 0.5 * (lo + hi)
                lo, hi = (t, hi) if 2 * t * np.sqrt(1 + t * t) / (1 + 2 * t * t) < xi else (lo, t)
            b = a * 0.5 * (lo + hi)
        rim_radius = 1.5 * a if rim_radius is None else rim_radius
        k = (2.0 * b * b + a * a) / (a * a)
        return np.array([fx * k, fy * k, cx, cy, 0.0, a, b, rim_radius, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    @staticmethod
    def ucm_equivalent(a: float, b: float) -> tuple[float, float]:
        """``(xi, f_u / f)`` of the aligned camera: the unified model it equals."""
        c2 = a * a + b * b
        return 2.0 * b * np.sqrt(c2) / (b * b + c2), a * a / (b * b + c2)

    @staticmethod
    def rotate_about_axis(params, alpha: float) -> np.ndarray:
        """The same images with the camera turned by ``alpha`` about the mirror axis (the gauge).

        The mirror is symmetric about its axis, so turning the camera (pose and
        centre) about it, and every target pose with it, changes no pixel:
        calibrations agree only up to this angle.
        """
        from omnibench.conventions import matrix_to_rotvec

        params = np.array(params, dtype=float)
        Rz = rotvec_to_matrix([0.0, 0.0, alpha])
        params[8:11] = matrix_to_rotvec(Rz @ rotvec_to_matrix(params[8:11]))
        params[11:13] = (Rz @ np.array([params[11], params[12], 0.0]))[:2]
        return params


__all__ = ["HyperbolicNonCentralModel"]
