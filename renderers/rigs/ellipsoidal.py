"""Ellipsoidal rig: a perspective camera inside a concave ellipsoidal mirror.

Rig frame = mirror frame: origin at the mirror's upper focus F1 (the rig's
viewpoint), z along the mirror axis, from the camera towards the mirror. The
mirror is the upper cap of the ellipsoid of revolution (Caron, Table 3.1,
eq. 3.9; Baker and Nayar 1999) with radial semi-axis ``a`` and axial
semi-axis ``b > a``::

    (x^2 + y^2) / a^2 + (z + c)^2 / b^2 = 1,   c = sqrt(b^2 - a^2),   z >= -c

cut at ``rim_radius < a``. Its lower focus F2 is at (0, 0, -2c). The camera's
ideal pose has its centre at F2, axes parallel to the mirror frame, looking
along +z at the inside of the cap; ``[misalignment]`` is its pose relative to
that, in the ideal camera frame (``p_ideal = R(rotation) p_cam +
translation``), as for ``hypercatadioptric``.

Aligned, a camera ray from F2 reflects into a ray through F1 (an ellipse maps
one focus onto the other): the rig is central and sees, through F1, the
directions opposite to the mirror points (below and around the camera). It
is then exactly the unified model with the same formulas as the hyperbolic
mirror (``a`` radial, ``b`` axial; only ``c`` differs)::

    xi = 2 b c / (b^2 + c^2),   fx_u = fx a^2 / (b^2 + c^2)  (likewise fy),  cx, cy

in the unified model's camera frame ``p_ucm = -p_mirror`` (a point
reflection: the image is mirror-reversed). Misaligned, the rig is not central
and :meth:`project` solves the reflection law (Fermat: the mirror point where
the path camera -> mirror -> point is stationary).
"""

from __future__ import annotations

import math

import numpy as np

from omnibench.conventions import normalize, rotvec_to_matrix
from omnibench.errors import ConfigError
from omnibench.spec import Field

from . import RIGS
from .base import Rig
from .fermat import newton_stationary


@RIGS.register("ellipsoidal")
class EllipsoidalRig(Rig):
    kind = "ellipsoidal"
    up = (0.0, 0.0, 1.0)  # the mirror on top
    description = "perspective camera + concave ellipsoidal mirror; central (ucm) when aligned"
    fields = {
        "a": Field(0.02, "ellipsoid semi-axis a (radial, mirror frame x-y)", "m"),
        "b": Field(0.03, "ellipsoid semi-axis b (along the mirror axis; b > a)", "m"),
        "rim_radius": Field(0.018, "radius of the mirror's rim (< a)", "m"),
        "camera": {
            "width": Field(1024, "image width", "px", minimum=1),
            "height": Field(768, "image height", "px", minimum=1),
            "fx": Field(700.0, "focal length along u", "px", minimum=0.0, exclusive=True),
            "fy": Field(700.0, "focal length along v", "px", minimum=0.0, exclusive=True),
            "cx": Field(511.5, "principal point u (OpenCV pixel centres)", "px"),
            "cy": Field(383.5, "principal point v", "px"),
        },
        "misalignment": {
            "rotation": Field([0.0, 0.0, 0.0], "camera rotation from its ideal pose (rotation vector)", "rad"),
            "translation": Field([0.0, 0.0, 0.0], "camera centre offset from the lower focus, ideal camera frame", "m"),
        },
    }

    examples = {
        "central": {},
        "misaligned": {"misalignment": {"rotation": [0.008, -0.012, 0.003], "translation": [0.001, -0.0015, 0.002]}},
    }

    def setup(self) -> None:
        s = self.spec
        self.a, self.b, self.rim = s["a"], s["b"], s["rim_radius"]
        if min(self.a, self.b, self.rim) <= 0 or self.b <= self.a or self.rim >= self.a:
            raise ConfigError("ellipsoidal: need 0 < rim_radius < a < b")
        self.c = math.sqrt(self.b**2 - self.a**2)
        cam = s["camera"]
        self.fx, self.fy, self.cx, self.cy = cam["fx"], cam["fy"], cam["cx"], cam["cy"]
        self.R = rotvec_to_matrix(s["misalignment"]["rotation"])  # R_mirror_cam
        self.C = np.array(s["misalignment"]["translation"]) + np.array([0.0, 0.0, -2.0 * self.c])
        self._R = [[float(x) for x in row] for row in self.R]
        self._C = [float(x) for x in self.C]
        if self.C[0] ** 2 / self.a**2 + self.C[1] ** 2 / self.a**2 + (self.C[2] + self.c) ** 2 / self.b**2 >= 1:
            raise ConfigError("ellipsoidal: the camera centre must be inside the ellipsoid")

    @property
    def central(self) -> bool:
        m = self.spec["misalignment"]
        return not any(m["rotation"]) and not any(m["translation"])

    def equivalent(self) -> dict | None:
        if not self.central:
            return None
        a2, b2, c2 = self.a**2, self.b**2, self.c**2
        k = a2 / (b2 + c2)
        return {"ucm": {"fx": self.fx * k, "fy": self.fy * k, "cx": self.cx, "cy": self.cy,
                        "xi": 2 * self.b * self.c / (b2 + c2)}}

    def priors(self) -> dict:
        return {"mirror_shape": {"kind": "ellipsoid", "a": self.a, "b": self.b, "rim_radius": self.rim}}

    # -- pixel -> ray (shared by NumPy ground truth and the Dr.Jit sensor) ----------
    def trace_components(self, ops, u, v):
        a2, b2, c = self.a**2, self.b**2, self.c
        R, C = self._R, self._C
        xc, yc = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        dx = R[0][0] * xc + R[0][1] * yc + R[0][2]
        dy = R[1][0] * xc + R[1][1] * yc + R[1][2]
        dz = R[2][0] * xc + R[2][1] * yc + R[2][2]
        n = ops.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / n, dy / n, dz / n
        # from inside the ellipsoid (Cq < 0) the ray leaves it at the positive root
        ez = C[2] + c
        A = (dx * dx + dy * dy) / a2 + dz * dz / b2
        B = 2.0 * ((C[0] * dx + C[1] * dy) / a2 + ez * dz / b2)
        Cq = (C[0] ** 2 + C[1] ** 2) / a2 + ez * ez / b2 - 1.0
        disc = B * B - 4.0 * A * Cq
        sq = ops.sqrt(ops.maximum(disc, 0.0))
        qq = -0.5 * (B + ops.select(B >= 0.0, sq, -sq))
        t = ops.maximum(qq / A, Cq / ops.select(ops.abs(qq) > 1e-30, qq, -1e-30))
        px, py, pz = C[0] + t * dx, C[1] + t * dy, C[2] + t * dz
        valid = (px * px + py * py <= self.rim**2) & (pz + c >= 0.0)
        nx, ny, nz = px / a2, py / a2, (pz + c) / b2
        nn = ops.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / nn, ny / nn, nz / nn
        dn = dx * nx + dy * ny + dz * nz
        return (px, py, pz), (dx - 2.0 * dn * nx, dy - 2.0 * dn * ny, dz - 2.0 * dn * nz), valid

    # -- point -> pixel: the reflection law ----------------------------------------
    def mirror_height(self, r2):
        return -self.c + self.b * np.sqrt(np.maximum(1.0 - r2 / self.a**2, 0.0))

    def _surface(self, xy):
        s = np.sqrt(np.maximum(1.0 - (xy[..., 0] ** 2 + xy[..., 1] ** 2) / self.a**2, 1e-300))
        M = np.concatenate([xy, (-self.c + self.b * s)[..., None]], axis=-1)
        return M, -self.b * xy[..., 0] / (self.a**2 * s), -self.b * xy[..., 1] / (self.a**2 * s)

    def _path_gradient(self, xy, p):
        M, zx, zy = self._surface(xy)
        e = normalize(M - self.C) + normalize(M - p)
        return np.stack([e[..., 0] + e[..., 2] * zx, e[..., 1] + e[..., 2] * zy], axis=-1)

    def mirror_points(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mirror points ``(N, 3)`` reflecting ``p (N, 3)`` into the camera centre, and a convergence mask.

        Newton on the path gradient, started at the central solution: the mirror
        point opposite ``p`` through F1, ``|M| = (a^2 / b) / (1 + (c / b) u_z)``.
        """
        p = np.asarray(p, dtype=float).reshape(-1, 3)
        u = -normalize(p)
        lam = (self.a**2 / self.b) / (1.0 + (self.c / self.b) * u[:, 2])
        xy0 = (lam[:, None] * u)[:, :2]
        xy0 *= np.minimum(1.0, 0.999 * self.a / np.maximum(np.linalg.norm(xy0, axis=-1), 1e-300))[:, None]
        xy, converged = newton_stationary(lambda xy: self._path_gradient(xy, p), xy0, max_step=0.1 * self.a)
        M, _, _ = self._surface(xy)
        return M, converged & np.all(np.isfinite(M), axis=-1) & (np.hypot(xy[:, 0], xy[:, 1]) < self.a)

    def mirror_normal(self, M: np.ndarray) -> np.ndarray:
        """Outward unit normals ``(N, 3)`` at mirror points ``M (N, 3)`` (away from the foci)."""
        return normalize(np.stack([M[..., 0] / self.a**2, M[..., 1] / self.a**2, (M[..., 2] + self.c) / self.b**2], -1))

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(p, dtype=float)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        with np.errstate(all="ignore"):
            M, ok = self.mirror_points(p)
            n = self.mirror_normal(M)
            p_cam = (M - self.C) @ self.R
            z = p_cam[:, 2]
            q = np.stack([self.fx * p_cam[:, 0] / z + self.cx, self.fy * p_cam[:, 1] / z + self.cy], -1)
            valid = (
                ok
                & (z > 0)
                & (M[:, 0] ** 2 + M[:, 1] ** 2 <= self.rim**2)
                & (np.einsum("ij,ij->i", p - M, n) < 0)  # the point is on the mirror's inner side
                & self.in_image(q)
            )
        return q.reshape(shape + (2,)), valid.reshape(shape)
