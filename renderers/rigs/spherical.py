"""Spherical rig: a perspective camera looking at a convex spherical mirror (the low-cost catadioptric).

Rig frame = mirror frame: origin at the sphere's centre, z along the axis
from the camera towards the sphere. The mirror is the cap of the sphere of
radius ``R = sphere_radius`` that faces the camera, cut at ``rim_radius``::

    x^2 + y^2 + z^2 = R^2,   z = -sqrt(R^2 - x^2 - y^2)

The camera's ideal pose has its centre on the axis ``distance`` below the
sphere's centre, at ``(0, 0, -distance)``, axes parallel to the rig frame,
looking along +z; ``[misalignment]`` is its pose relative to that.

A sphere has no focus that a camera could sit at: the rig is never central,
aligned or not (its reflected rays envelop a caustic along the axis), and no
central model equals it (``equivalent`` is None). Seen from a finite
distance, the cap up to the silhouette circle (where camera rays graze the
sphere) is visible; the rim must lie inside it. The camera sees its own
reflection at the image centre (in analytic mode its body is not modelled;
``mirror = "mesh"`` adds it, as for ``hypercatadioptric``).
"""

from __future__ import annotations

import numpy as np

from omnibench.conventions import normalize
from omnibench.errors import ConfigError
from omnibench.spec import Field

from ..mirror_mesh import MIRROR_FIELD, mesh_fields
from . import RIGS
from .mirror import MirrorRig, camera_fields, cross, misalignment_fields


@RIGS.register("spherical")
class SphericalRig(MirrorRig):
    kind = "spherical"
    description = "perspective camera + convex spherical mirror; never central"
    central_when_aligned = False
    fields = {
        "sphere_radius": Field(0.03, "radius of the spherical mirror", "m"),
        "distance": Field(0.12, "distance from the camera centre (ideal pose) to the sphere's centre", "m"),
        "rim_radius": Field(0.025, "radius of the mirror's rim (inside the silhouette seen from the camera)", "m"),
        "camera": camera_fields(fx=1500.0),
        "misalignment": misalignment_fields("camera centre offset from its ideal pose, ideal camera frame"),
        "mirror": MIRROR_FIELD,
        "mesh": mesh_fields("radius of the camera body around the optical axis (0: half the rim radius)"),
    }

    examples = {
        "aligned": {},
        "misaligned": {"misalignment": {"rotation": [0.01, -0.015, 0.004], "translation": [0.002, -0.001, 0.004]}},
        "misaligned-mesh": {"mirror": "mesh",
                            "misalignment": {"rotation": [0.01, -0.015, 0.004], "translation": [0.002, -0.001, 0.004]}},
    }

    def setup(self) -> None:
        s = self.spec
        self.radius, self.rim, distance = s["sphere_radius"], s["rim_radius"], s["distance"]
        if min(self.radius, self.rim) <= 0 or distance <= self.radius:
            raise ConfigError("spherical: need positive radii and the camera outside the sphere (distance > radius)")
        silhouette = self.radius * np.sqrt(1.0 - (self.radius / distance) ** 2)
        if self.rim >= silhouette:
            raise ConfigError(f"spherical: rim_radius must be below the silhouette the camera sees "
                              f"({silhouette:.4f} m)")
        self.place_camera([0.0, 0.0, -distance])
        if np.linalg.norm(self.C) <= self.radius:
            raise ConfigError("spherical: the camera centre is inside the sphere")
        self.build_parts(-0.002, s["mesh"]["body_radius"] or 0.5 * self.rim)

    def priors(self) -> dict:
        return {"mirror_shape": {"kind": "sphere", "radius": self.radius, "rim_radius": self.rim}}

    # -- the mirror ----------------------------------------------------------------------------
    def ray_quadratic(self, o, d):
        A = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        B = 2.0 * (o[0] * d[0] + o[1] * d[1] + o[2] * d[2])
        C = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - self.radius**2
        return A, B, C

    def discriminant(self, o, d):
        # B^2 - 4 A C = 4 (R^2 |d|^2 - |o x d|^2): the squared distance of the ray from the centre
        # directly, instead of a difference of two numbers each about |o|^2 (float32 lost 4 bits to it)
        m = cross(o, d)
        d2, m2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2], m[0] * m[0] + m[1] * m[1] + m[2] * m[2]
        return 4.0 * (self.radius**2 * d2 - m2)

    def on_mirror(self, ops, p):
        return p[2] < 0.0  # the half facing the camera

    def normal(self, ops, p):
        n = ops.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])  # outward, towards the camera
        return p[0] / n, p[1] / n, p[2] / n

    def surface(self, xy):
        s = np.sqrt(np.maximum(self.radius**2 - xy[..., 0] ** 2 - xy[..., 1] ** 2, 1e-300))
        return np.concatenate([xy, -s[..., None]], axis=-1), xy[..., 0] / s, xy[..., 1] / s

    def central_start(self, p):
        """The sphere's point along the bisector of the directions to the camera and to ``p``
        (exact for both far away; the reflection law holds there for a sphere)."""
        n = normalize(normalize(self.C)[None] + normalize(p))
        xy = self.radius * n[:, :2]
        r = np.maximum(np.linalg.norm(xy, axis=-1, keepdims=True), 1e-300)
        return xy * np.minimum(1.0, 0.999 * self.radius / r)

    def newton_steps(self):
        return 0.1 * self.radius, None
