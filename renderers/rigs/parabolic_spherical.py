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

from omnibench.errors import ConfigError
from omnibench.spec import Field

from . import RIGS
from .mirror import NO_ROOT, MirrorRig, camera_fields, misalignment_fields, reflect, stable_roots
from .pixel_solve import solve_pixels


@RIGS.register("parabolic-spherical")
class ParabolicSphericalRig(MirrorRig):
    """Two mirrors: the base's camera, with its own ``trace_components`` and ``project`` (a pixel solve).

    The base's one-mirror parts (``surface``, ``mirror_points``, ``blind_pixel``) do not apply.
    """

    kind = "parabolic-spherical"
    description = "perspective camera + concave sphere + convex paraboloid (folded); nearly central"
    central_when_aligned = False  # spherical aberration: nearly, never exactly
    fields = {
        "h": Field(0.02, "paraboloid semi-latus rectum: its radius at the focus height", "m"),
        "rim_radius": Field(0.03, "radius of the paraboloid's rim", "m"),
        "sphere_radius": Field(0.12, "radius of curvature of the spherical mirror", "m"),
        "sphere_distance": Field(0.1, "distance from the paraboloid's focus down to the sphere's vertex", "m"),
        "sphere_rim_radius": Field(0.035, "radius of the spherical mirror's rim", "m"),
        "camera": camera_fields(fx=740.0),
        "misalignment": misalignment_fields("camera centre offset from the sphere's focus, ideal camera frame"),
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
        # the ideal camera sits at the sphere's paraxial focus and looks down -z
        self.place_camera([0.0, 0.0, -self.ds + self.rs / 2], R_ideal=np.diag([1.0, -1.0, -1.0]))
        self.zc = -self.ds + self.rs  # the sphere's centre
        if np.linalg.norm(self.C - [0.0, 0.0, self.zc]) >= self.rs:
            raise ConfigError("parabolic-spherical: the camera must be inside the spherical mirror's sphere")
        self.f_ucm = (self.fx * self.h / (self.rs / 2), self.fy * self.h / (self.rs / 2))

    def priors(self) -> dict:
        return {"mirror_shape": {"kind": "paraboloid+sphere", "h": self.h, "rim_radius": self.rim,
                                 "sphere_radius": self.rs, "sphere_distance": self.ds,
                                 "sphere_rim_radius": self.srim}}

    # -- pixel -> ray (shared by NumPy ground truth and the Dr.Jit sensor) ----------
    def trace_components(self, ops, u, v):
        h, rs, zc = self.h, self.rs, self.zc
        C, (dx, dy, dz) = self.camera_rays(ops, u, v)
        # 1. the sphere, from inside: |C + t d - (0, 0, zc)| = rs at the positive root
        ez = C[2] - zc
        b = C[0] * dx + C[1] * dy + ez * dz
        cq = C[0] ** 2 + C[1] ** 2 + ez * ez - rs * rs  # < 0: inside
        t = -b + ops.sqrt(ops.maximum(b * b - cq, 0.0))
        sx, sy, sz = C[0] + t * dx, C[1] + t * dy, C[2] + t * dz
        valid = (sx * sx + sy * sy <= self.srim**2) & (sz < zc)
        dx, dy, dz = reflect((dx, dy, dz), (sx / rs, sy / rs, (sz - zc) / rs))
        # 2. the paraboloid, from outside: x^2 + y^2 - 2 h z - h^2 = 0, the entry point (the smaller root)
        A = dx * dx + dy * dy
        B = 2.0 * (sx * dx + sy * dy - h * dz)
        Cq = sx * sx + sy * sy - 2.0 * h * sz - h * h
        t1, t2, disc = stable_roots(ops, A, B, Cq)
        s = ops.select(B < 0.0, t2, t1)
        px, py, pz = sx + s * dx, sy + s * dy, sz + s * dz
        valid = valid & (disc >= 0.0) & (s < NO_ROOT) & (s > 0.0) & (px * px + py * py <= self.rim**2)
        nn = ops.sqrt(px * px + py * py + h * h)
        return (px, py, pz), reflect((dx, dy, dz), (px / nn, py / nn, -h / nn)), valid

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
