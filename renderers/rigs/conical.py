"""Conical rig: a perspective camera on the axis of a convex conical mirror, apex towards it.

Rig frame = mirror frame: origin at the cone's apex, z along the axis from
the camera towards the mirror. The mirror is the cone of half-angle
``alpha = half_angle_deg`` (between the axis and the flank) from the apex up
to its rim circle, ``rim_radius`` from the axis::

    x^2 + y^2 = k^2 z^2,   k = tan(alpha),   0 < z <= rim_radius / k

The camera's ideal pose has its centre on the axis ``distance`` below the
apex, at ``(0, 0, -distance)``, axes parallel to the rig frame, looking
along +z; ``[misalignment]`` is its pose relative to that.

Every flank line (generator) has one tangent plane along its whole length,
so the rays reflected along it all pass through the camera centre's mirror
image in that plane: at ``(-d sin 2 alpha, -d cos 2 alpha)`` in the
generator's meridian plane (``d = distance``; radius first, height second).
Those viewpoints form a circle about the axis: the rig is not central, and it
would be only in the degenerate case of the camera at the apex (``d = 0``,
where it sees no reflection). ``equivalent`` is None. Rays leave the flank at
``2 alpha - theta`` from the axis (``theta``: the camera ray's angle from it),
so ``alpha > 45`` degrees looks below the horizon. The apex is singular (no
normal) and, on a real cone, blunt: the tip inside ``tip_radius`` is no
mirror, and its image, a disc about the apex's pixel
(:attr:`ConicalRig.blind_pixel`), sees nothing. (Without it the image centre
would be the edge of the field of view, the lowest direction seen.)
"""

from __future__ import annotations

import math

import numpy as np

from omnibench.errors import ConfigError
from omnibench.spec import Field

from . import RIGS
from .mirror import MirrorRig, camera_fields, cross, misalignment_fields


@RIGS.register("conical")
class ConicalRig(MirrorRig):
    kind = "conical"
    description = "perspective camera on the axis of a convex conical mirror; never central"
    central_when_aligned = False
    fields = {
        "half_angle_deg": Field(60.0, "angle between the cone's axis and its flank", "deg",
                                minimum=0.0, exclusive=True),
        "rim_radius": Field(0.03, "radius of the cone's rim (its base circle)", "m"),
        "tip_radius": Field(0.0015, "radius of the blunt tip: the apex, cut off, is no mirror inside it", "m",
                            minimum=0.0),
        "distance": Field(0.01, "distance from the camera centre (ideal pose) down to the apex", "m"),
        # a larger image than the other mirrors': near its tip a cone crowds 360 degrees of azimuth
        # into a small circle, where a board's corners would fall closer than a detector can tell apart
        "camera": camera_fields(fx=540.0, width=1600, height=1200),
        "misalignment": misalignment_fields("camera centre offset from its ideal pose, ideal camera frame"),
    }

    examples = {
        "aligned": {},
        "misaligned": {"misalignment": {"rotation": [0.01, -0.015, 0.004], "translation": [0.001, -0.0015, 0.002]}},
    }

    def setup(self) -> None:
        s = self.spec
        self.alpha, self.rim, self.distance = math.radians(s["half_angle_deg"]), s["rim_radius"], s["distance"]
        if not 0.0 < self.alpha < math.pi / 2 or self.rim <= s["tip_radius"] or self.distance <= 0:
            raise ConfigError("conical: need 0 < half_angle_deg < 90, rim_radius > tip_radius and distance > 0")
        self.k = math.tan(self.alpha)
        self.z_tip = s["tip_radius"] / self.k  # the blunt tip's height above the apex
        self.place_camera([0.0, 0.0, -self.distance])
        if self.C[0] ** 2 + self.C[1] ** 2 >= (self.k * self.C[2]) ** 2 or self.C[2] >= 0:
            raise ConfigError("conical: the camera centre must lie below the apex, inside the cone's lower nappe")

    def priors(self) -> dict:
        return {"mirror_shape": {"kind": "cone", "half_angle": self.alpha, "rim_radius": self.rim}}

    # -- the mirror ----------------------------------------------------------------------------
    def ray_quadratic(self, o, d):
        k2 = self.k**2
        A = d[0] * d[0] + d[1] * d[1] - k2 * d[2] * d[2]
        B = 2.0 * (o[0] * d[0] + o[1] * d[1] - k2 * o[2] * d[2])
        C = o[0] * o[0] + o[1] * o[1] - k2 * o[2] * o[2]
        return A, B, C

    def discriminant(self, o, d):
        # B^2 - 4 A C = 4 (k^2 (m_x^2 + m_y^2) - m_z^2) with m = o x d (the quadric has no linear terms):
        # near the tip the two roots nearly meet and the plain formula cancels most of its bits in float32
        m = cross(o, d)
        return 4.0 * (self.k**2 * (m[0] * m[0] + m[1] * m[1]) - m[2] * m[2])

    def on_mirror(self, ops, p):
        return p[2] > self.z_tip  # the upper nappe, above the blunt tip (the apex has no normal)

    def normal(self, ops, p):
        nz = -self.k**2 * p[2]  # outward and down, towards the camera
        n = ops.sqrt(p[0] * p[0] + p[1] * p[1] + nz * nz)
        return p[0] / n, p[1] / n, nz / n

    def surface(self, xy):
        r = np.maximum(np.hypot(xy[..., 0], xy[..., 1]), 1e-300)
        M = np.concatenate([xy, (r / self.k)[..., None]], axis=-1)
        return M, xy[..., 0] / (self.k * r), xy[..., 1] / (self.k * r)

    def _flank_crossing(self, phi, p):
        """Where the flank plane at azimuth ``phi (N,)`` reflects ``p (N, 3)`` into the camera: ``(N, 3)``.

        Along one generator the flank is a plane: the path camera -> plane ->
        ``p`` is the straight line from the camera's mirror image in that plane
        to ``p``, which crosses the plane at the mirror point.
        """
        ca, sa = math.cos(self.alpha), math.sin(self.alpha)
        n = np.stack([ca * np.cos(phi), ca * np.sin(phi), np.full_like(phi, -sa)], -1)
        image = self.C - 2.0 * (n @ self.C)[:, None] * n
        lam = -np.einsum("ij,ij->i", n, image) / np.einsum("ij,ij->i", n, p - image)
        return image + lam[:, None] * (p - image)

    def central_start(self, p, iterations: int = 8):
        """The mirror point ``(N, 2)`` reflecting ``p`` into the camera: the flank azimuth whose
        crossing (:meth:`_flank_crossing`) lies on its own generator (not beside it, in the
        plane), by Newton over the azimuth from ``p``'s (exact at once for a camera on the axis)."""
        def miss(phi):  # the crossing's distance from the generator, within the flank plane
            M = self._flank_crossing(phi, p)
            return M[:, 1] * np.cos(phi) - M[:, 0] * np.sin(phi)

        phi, h = np.arctan2(p[:, 1], p[:, 0]), 1e-7
        for _ in range(iterations):
            slope = (miss(phi + h) - miss(phi - h)) / (2 * h)
            step = np.clip(miss(phi) / np.where(np.abs(slope) > 1e-300, slope, 1.0), -0.5, 0.5)
            phi = phi - np.where(np.isfinite(step), step, 0.0)
            if np.all(np.abs(step[np.isfinite(step)]) < 1e-14):
                break
        M = self._flank_crossing(phi, p)
        good = (M[:, 2] > 0) & np.all(np.isfinite(M), axis=-1)
        return np.where(good[:, None], M[:, :2], 0.5 * self.rim * np.stack([np.cos(phi), np.sin(phi)], -1))

    def newton_steps(self):
        return 0.1 * self.rim, None

    @property
    def blind_pixel(self) -> np.ndarray:
        """The apex's pixel ``(2,)``: the singular point of the mirror, where no reflection is defined."""
        return self.camera_pixels(np.zeros((1, 3)))[0][0]
