"""Parabolic-spherical rig: a perspective camera, a concave spherical mirror and a convex parabolic one.

The folded two-mirror design of Caron's Table 3.1 (eq. 3.10; Fig. 3.2b):
the spherical mirror turns the perspective camera's rays into nearly
parallel ones, which the paraboloid reflects as the paracatadioptric rig
does. Rig frame = the paraboloid's frame: origin at its focus, z along the
common axis, from the spherical mirror towards the paraboloid. The
paraboloid (semi-latus rectum ``h``, cut at ``rim_radius``)::

    z = (x^2 + y^2 - h^2) / (2 h)

The spherical mirror, radius ``sphere_radius``, faces it from below: its
vertex at ``z = -sphere_distance``, its centre ``sphere_radius`` above the
vertex, cut at ``sphere_rim_radius``. The camera's ideal pose: centre at
the sphere's paraxial focus (half the radius above its vertex), looking down
the axis (-z) at the sphere, its x along the rig's x and its y along the
rig's -y. ``[misalignment]`` is the camera's pose relative to that, in the
ideal camera frame (``p_ideal = R(rotation) p_cam + translation``). The
camera's own shadow is not modelled.

The sphere focuses only paraxially (spherical aberration), so even aligned
the rig is only approximately central: close to the unified model xi = 1 with
``fx_u ~ fx h / (sphere_radius / 2)``, but there is no exact equivalent
(``equivalent`` is None; the rays' spread is reported by the tests).
:meth:`project` solves for the pixel whose traced ray passes through the
point (Gauss-Newton on the pixel, :mod:`.pixel_solve`), started from that
approximate model.
"""

from __future__ import annotations

import numpy as np

from omnibench.conventions import rotvec_to_matrix
from omnibench.errors import ConfigError
from omnibench.spec import Field

from . import RIGS
from .base import Rig
from .pixel_solve import solve_pixels


@RIGS.register("parabolic-spherical")
class ParabolicSphericalRig(Rig):
    kind = "parabolic-spherical"
    up = (0.0, 0.0, 1.0)  # the mirror on top
    description = "perspective camera + concave sphere + convex paraboloid (folded); nearly central"
    fields = {
        "h": Field(0.02, "paraboloid semi-latus rectum: its radius at the focus height", "m"),
        "rim_radius": Field(0.03, "radius of the paraboloid's rim", "m"),
        "sphere_radius": Field(0.12, "radius of curvature of the spherical mirror", "m"),
        "sphere_distance": Field(0.1, "distance from the paraboloid's focus down to the sphere's vertex", "m"),
        "sphere_rim_radius": Field(0.035, "radius of the spherical mirror's rim", "m"),
        "camera": {
            "width": Field(1024, "image width", "px", minimum=1),
            "height": Field(768, "image height", "px", minimum=1),
            "fx": Field(740.0, "focal length along u", "px", minimum=0.0, exclusive=True),
            "fy": Field(740.0, "focal length along v", "px", minimum=0.0, exclusive=True),
            "cx": Field(511.5, "principal point u (OpenCV pixel centres)", "px"),
            "cy": Field(383.5, "principal point v", "px"),
        },
        "misalignment": {
            "rotation": Field([0.0, 0.0, 0.0], "camera rotation from its ideal pose (rotation vector)", "rad"),
            "translation": Field([0.0, 0.0, 0.0], "camera centre offset from the sphere's focus, ideal camera frame", "m"),
        },
    }

    examples = {
        "aligned": {},
        "misaligned": {"misalignment": {"rotation": [0.004, -0.006, 0.002], "translation": [0.0008, -0.0005, 0.001]}},
    }

    def setup(self) -> None:
        s = self.spec
        self.h, self.rim = s["h"], s["rim_radius"]
        self.rs, self.ds, self.srim = s["sphere_radius"], s["sphere_distance"], s["sphere_rim_radius"]
        if min(self.h, self.rim, self.rs, self.ds, self.srim) <= 0 or self.srim >= self.rs:
            raise ConfigError("parabolic-spherical: lengths must be positive and sphere_rim_radius < sphere_radius")
        if self.ds - self.rs / 2 < self.h / 2:
            raise ConfigError("parabolic-spherical: the camera (at the sphere's focus) would sit above the "
                              "paraboloid's vertex: increase sphere_distance or the sphere's radius")
        cam = s["camera"]
        self.fx, self.fy, self.cx, self.cy = cam["fx"], cam["fy"], cam["cx"], cam["cy"]
        R_ideal = np.diag([1.0, -1.0, -1.0])  # the ideal camera looks down -z
        self.R = R_ideal @ rotvec_to_matrix(s["misalignment"]["rotation"])  # R_rig_cam
        self.C = R_ideal @ np.array(s["misalignment"]["translation"]) + [0.0, 0.0, -self.ds + self.rs / 2]
        self.zc = -self.ds + self.rs  # the sphere's centre
        self._R = [[float(x) for x in row] for row in self.R]
        self._C = [float(x) for x in self.C]
        if np.linalg.norm(self.C - [0.0, 0.0, self.zc]) >= self.rs:
            raise ConfigError("parabolic-spherical: the camera must be inside the spherical mirror's sphere")
        self.f_ucm = (self.fx * self.h / (self.rs / 2), self.fy * self.h / (self.rs / 2))

    @property
    def central(self) -> bool:
        return False  # spherical aberration: nearly, never exactly

    def priors(self) -> dict:
        return {"mirror_shape": {"kind": "paraboloid+sphere", "h": self.h, "rim_radius": self.rim,
                                 "sphere_radius": self.rs, "sphere_distance": self.ds,
                                 "sphere_rim_radius": self.srim}}

    # -- pixel -> ray (shared by NumPy ground truth and the Dr.Jit sensor) ----------
    def trace_components(self, ops, u, v):
        R, C, h, rs, zc = self._R, self._C, self.h, self.rs, self.zc
        xc, yc = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        dx = R[0][0] * xc + R[0][1] * yc + R[0][2]
        dy = R[1][0] * xc + R[1][1] * yc + R[1][2]
        dz = R[2][0] * xc + R[2][1] * yc + R[2][2]
        n = ops.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / n, dy / n, dz / n
        # 1. the sphere, from inside: |C + t d - (0, 0, zc)| = rs at the positive root
        ez = C[2] - zc
        b = C[0] * dx + C[1] * dy + ez * dz
        cq = C[0] ** 2 + C[1] ** 2 + ez * ez - rs * rs  # < 0: inside
        t = -b + ops.sqrt(ops.maximum(b * b - cq, 0.0))
        sx, sy, sz = C[0] + t * dx, C[1] + t * dy, C[2] + t * dz
        valid = (sx * sx + sy * sy <= self.srim**2) & (sz < zc)
        nx, ny, nz = sx / rs, sy / rs, (sz - zc) / rs
        dn = dx * nx + dy * ny + dz * nz
        dx, dy, dz = dx - 2.0 * dn * nx, dy - 2.0 * dn * ny, dz - 2.0 * dn * nz
        # 2. the paraboloid, from outside: x^2 + y^2 - 2 h z - h^2 = 0, the entry point
        A = dx * dx + dy * dy
        B = 2.0 * (sx * dx + sy * dy - h * dz)
        Cq = sx * sx + sy * sy - 2.0 * h * sz - h * h
        disc = B * B - 4.0 * A * Cq
        sq = ops.sqrt(ops.maximum(disc, 0.0))
        qq = -0.5 * (B + ops.select(B >= 0.0, sq, -sq))
        ok_q = ops.abs(qq) > 1e-30
        ok_a = A > 1e-30
        s = ops.select(B < 0.0, Cq / ops.select(ok_q, qq, 1.0), qq / ops.select(ok_a, A, 1.0))
        px, py, pz = sx + s * dx, sy + s * dy, sz + s * dz
        valid = valid & (disc >= 0.0) & ok_q & ((B < 0.0) | ok_a) & (s > 0.0) & (px * px + py * py <= self.rim**2)
        nn = ops.sqrt(px * px + py * py + h * h)
        nx, ny, nz = px / nn, py / nn, -h / nn
        dn = dx * nx + dy * ny + dz * nz
        return (px, py, pz), (dx - 2.0 * dn * nx, dy - 2.0 * dn * ny, dz - 2.0 * dn * nz), valid

    # -- point -> pixel -------------------------------------------------------------------
    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(p, dtype=float)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        with np.errstate(all="ignore"):
            # start: the approximate unified model xi = 1 seen through the ideal camera (y flipped)
            w = p / np.linalg.norm(p, axis=-1, keepdims=True)
            den = 1.0 - w[:, 2]
            q0 = np.stack([self.cx + self.f_ucm[0] * w[:, 0] / den, self.cy - self.f_ucm[1] * w[:, 1] / den], -1)
            q0 = np.where(np.isfinite(q0), q0, [self.cx, self.cy])
            q, ok = solve_pixels(self, p, q0)
            o, d, _ = self.trace(q)
            ahead = np.einsum("ij,ij->i", p - o, d) > 0
            valid = ok & ahead & self.in_image(q)
        return q.reshape(shape + (2,)), valid.reshape(shape)
