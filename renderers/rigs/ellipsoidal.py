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

from omnibench.conventions import normalize
from omnibench.errors import ConfigError
from omnibench.spec import Field

from . import RIGS
from .mirror import MirrorRig, camera_fields, misalignment_fields


@RIGS.register("ellipsoidal")
class EllipsoidalRig(MirrorRig):
    kind = "ellipsoidal"
    description = "perspective camera + concave ellipsoidal mirror; central (ucm) when aligned"
    fields = {
        "a": Field(0.02, "ellipsoid semi-axis a (radial, mirror frame x-y)", "m"),
        "b": Field(0.03, "ellipsoid semi-axis b (along the mirror axis; b > a)", "m"),
        "rim_radius": Field(0.018, "radius of the mirror's rim (< a)", "m"),
        "camera": camera_fields(fx=700.0),
        "misalignment": misalignment_fields("camera centre offset from the lower focus, ideal camera frame"),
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
        self.place_camera([0.0, 0.0, -2.0 * self.c])  # the lower focus
        if self.C[0] ** 2 / self.a**2 + self.C[1] ** 2 / self.a**2 + (self.C[2] + self.c) ** 2 / self.b**2 >= 1:
            raise ConfigError("ellipsoidal: the camera centre must be inside the ellipsoid")

    def equivalent(self) -> dict | None:
        if not self.central:
            return None
        a2, b2, c2 = self.a**2, self.b**2, self.c**2
        k = a2 / (b2 + c2)
        return {"ucm": {"fx": self.fx * k, "fy": self.fy * k, "cx": self.cx, "cy": self.cy,
                        "xi": 2 * self.b * self.c / (b2 + c2)}}

    def priors(self) -> dict:
        return {"mirror_shape": {"kind": "ellipsoid", "a": self.a, "b": self.b, "rim_radius": self.rim}}

    # -- the mirror: (x^2 + y^2) / a^2 + (z + c)^2 / b^2 = 1, z >= -c ------------------------------
    def mirror_height(self, r2):
        return -self.c + self.b * np.sqrt(np.maximum(1.0 - r2 / self.a**2, 0.0))

    def ray_quadratic(self, o, d):
        # from inside the ellipsoid (C < 0) a ray leaves it at its one positive root
        a2, b2 = self.a**2, self.b**2
        ez = o[2] + self.c
        A = (d[0] * d[0] + d[1] * d[1]) / a2 + d[2] * d[2] / b2
        B = 2.0 * ((o[0] * d[0] + o[1] * d[1]) / a2 + ez * d[2] / b2)
        C = (o[0] ** 2 + o[1] ** 2) / a2 + ez * ez / b2 - 1.0
        return A, B, C

    def on_mirror(self, ops, p):
        return p[2] + self.c >= 0.0  # the upper cap

    def normal(self, ops, p):
        # inward, towards the foci (the camera is inside)
        nx, ny, nz = p[0] / self.a**2, p[1] / self.a**2, (p[2] + self.c) / self.b**2
        nn = ops.sqrt(nx * nx + ny * ny + nz * nz)
        return -nx / nn, -ny / nn, -nz / nn

    def surface(self, xy):
        s = np.sqrt(np.maximum(1.0 - (xy[..., 0] ** 2 + xy[..., 1] ** 2) / self.a**2, 1e-300))
        M = np.concatenate([xy, (-self.c + self.b * s)[..., None]], axis=-1)
        return M, -self.b * xy[..., 0] / (self.a**2 * s), -self.b * xy[..., 1] / (self.a**2 * s)

    def central_start(self, p):
        """The mirror point opposite ``p`` through F1, ``|M| = (a^2 / b) / (1 + (c / b) u_z)`` (exact when aligned)."""
        u = -normalize(p)
        lam = (self.a**2 / self.b) / (1.0 + (self.c / self.b) * u[:, 2])
        xy0 = (lam[:, None] * u)[:, :2]
        return xy0 * np.minimum(1.0, 0.999 * self.a / np.maximum(np.linalg.norm(xy0, axis=-1), 1e-300))[:, None]

    def newton_steps(self):
        return 0.1 * self.a, None
