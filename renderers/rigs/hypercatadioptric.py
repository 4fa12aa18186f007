"""Hypercatadioptric rig: a perspective camera looking at a convex hyperbolic mirror.

Rig frame = mirror frame: origin at the mirror's inner focus (behind the
surface), z along the mirror axis, from the camera towards the mirror. The
mirror is the upper sheet of the two-sheet hyperboloid (Jeng and Tsai 2008,
eq. 14)::

    z = -c + b * sqrt(1 + (x^2 + y^2) / a^2),   c = sqrt(a^2 + b^2)

cut at ``rim_radius``. Its outer focus is at (0, 0, -2c). The camera's ideal
pose has its centre there, axes parallel to the mirror frame, looking along
+z. ``[misalignment]`` gives the camera's pose relative to that ideal pose in
the ideal camera frame: ``p_ideal = R(rotation) p_cam + translation``.

Aligned (zero misalignment) the rig is central (every reflected ray passes
through the inner focus) and equals the unified model with::

    xi = 2 b c / (b^2 + c^2),   fx_u = fx a^2 / (b^2 + c^2)  (likewise fy),  cx, cy

whose camera frame is the mirror frame with z reversed: the image is
mirror-reversed, the image centre sees the direction -z. Misaligned, it is
not central and :meth:`project` solves the reflection law (Fermat's
principle: the mirror point minimising the path camera -> mirror -> point)
instead of assuming a viewpoint.

``[ring]`` is Jeng and Tsai's calibration pattern (their sec. 3.2, Fig. 3): a
paper ring in the mirror's base plane (the plane of the rim circle), from the
rim out to ``rim + width``, with ``marks`` black radial marks whose inner end
points on the rim circle are the calibration points. The camera sees it
directly, around the mirror's image: :meth:`ring_project` gives the points'
true pixels and visibility, :meth:`ring_radiance` what a pixel sees of it
(the renderer draws it in a separate image of the pattern, ``ring.png``).

``mirror = "mesh"`` renders the mirror as a conductor mesh with its rim, mount
and the camera's body, seen by Mitsuba's ``perspective`` sensor at the
camera's pose (:mod:`omnibench.renderers.mirror_mesh`; square pixels only:
``fx == fy``). Ground truth is the same, except that pixels whose reflected
ray hits the camera body are not valid.
"""

from __future__ import annotations

import math

import numpy as np

from omnibench.conventions import matrix_to_rotvec, normalize, rotvec_to_matrix
from omnibench.errors import ConfigError
from omnibench.spec import Field

from ..mirror_mesh import MIRROR_FIELD, mesh_fields
from . import RIGS
from .mirror import MirrorRig, camera_fields, misalignment_fields

_BODY_FRONT_M = -0.002  # the camera body's front face, this far behind the centre of projection
#: radiance of the paper ring and of its marks (the board's white is 0.9)
RING_RADIANCE = {"paper": 0.85, "mark": 0.04}
_RIM_TOL = 1e-6  # relative: a calibration point on the rim is not hidden by the rim itself

RING_FIELDS = {
    "marks": Field(16, "calibration marks on the paper ring around the mirror's rim, evenly spaced (0: no ring)"),
    "phase": Field(math.pi / 16, "azimuth of the first mark in the mirror frame (from x towards y)", "rad"),
    "width": Field(0.0, "radial width of the paper ring outwards from the rim circle (0: 0.3 rim_radius)", "m"),
    "mark_length": Field(0.0, "radial length of a mark from the rim circle (0: 0.15 rim_radius)", "m"),
    "mark_width": Field(0.0, "width of a mark (0: 0.025 rim_radius)", "m"),
}


def jeng_tsai_2008() -> dict:
    """The hypercatadioptric set-up of Jeng and Tsai (2008), as a rig spec.

    From the paper: f = 2.9 mm on a 3.2 x 2.4 mm sensor at 640 x 480
    (``fx = fy = 580 px``; their image centre ``(w/2, h/2)`` read as the
    middle of the image, ``(319.5, 239.5)`` in OpenCV pixel centres); the pose
    of the mirror's base plane in the camera frame (their eq. 4,
    ``p_cam = R p_base + T``; section 3.2, Fig. 5): T = (-2.99, 0.96,
    88.67) mm, R from the angles (0.013, 0.035, 0.007) rad about x, y, z,
    composed here as ``R = Rz Ry Rx``. The base frame is the mirror frame
    shifted along the axis: ``z_mirror = z_base + d``, ``d = (b + h) - c``
    (section 3.3).

    Chosen (the paper does not list them): the base radius m = 40 mm (the rim
    circle then images at about 262 px radius, so that 12 of 16 marks around
    it fall inside the 480 px image height, as in their Fig. 4), a = 27.0 mm,
    and b = 27.89 mm so that the calibrated camera sits at the outer focus up
    to the calibrated offsets (b + h + c = T_z = 88.67 mm, with the mirror
    height h = b (sqrt(1 + m^2 / a^2) - 1) = 21.96 mm and c = 38.82 mm); the
    rim then reflects rays 15.4 degrees above the horizon.
    """
    a, b, m = 0.027, 0.02789, 0.040
    c = math.hypot(a, b)
    h = b * (math.sqrt(1 + m * m / (a * a)) - 1)
    rx, ry, rz = (rotvec_to_matrix(v) for v in ([0.013, 0, 0], [0, 0.035, 0], [0, 0, 0.007]))
    R_cam_base = rz @ ry @ rx
    T = np.array([-2.99e-3, 0.96e-3, 88.67e-3])
    # p_mirror = R^T (p_cam - T) + (0, 0, d); the ideal camera frame is the mirror frame moved to z = -2c
    R_mirror_cam = R_cam_base.T
    t = -R_mirror_cam @ T + np.array([0.0, 0.0, (b + h - c) + 2 * c])
    return {
        "a": a, "b": b, "rim_radius": m,
        "camera": {"width": 640, "height": 480, "fx": 580.0, "fy": 580.0, "cx": 319.5, "cy": 239.5},
        "misalignment": {"rotation": [round(float(x), 9) for x in matrix_to_rotvec(R_mirror_cam)],
                         "translation": [round(float(x), 9) for x in t]},
    }


@RIGS.register("hypercatadioptric")
class HypercatadioptricRig(MirrorRig):
    kind = "hypercatadioptric"
    description = "perspective camera + convex hyperbolic mirror; central when aligned, misalignment makes it non-central"
    fields = {
        "a": Field(0.02, "hyperbola semi-axis a (mirror frame x-y)", "m"),
        "b": Field(0.02, "hyperbola semi-axis b (mirror axis)", "m"),
        "rim_radius": Field(0.03, "radius of the mirror's rim", "m"),
        "camera": camera_fields(fx=780.0),
        "misalignment": misalignment_fields("camera centre offset from the outer focus, ideal camera frame"),
        "mirror": MIRROR_FIELD,
        "mesh": mesh_fields("radius of the camera body around the optical axis (0: half the rim radius)"),
        "ring": RING_FIELDS,
    }

    examples = {
        "central": {},
        "misaligned": {"misalignment": {"rotation": [0.01, -0.02, 0.005], "translation": [0.002, -0.001, 0.003]}},
        "strongly-misaligned": {"misalignment": {"rotation": [0.0, 0.05, 0.0], "translation": [0.005, 0.0, -0.004]}},
        "jeng-tsai-2008": jeng_tsai_2008(),  # the set-up of their section 3.2 (see jeng_tsai_2008)
        "misaligned-mesh": {"mirror": "mesh",
                            "misalignment": {"rotation": [0.01, -0.02, 0.005], "translation": [0.002, -0.001, 0.003]}},
    }

    def setup(self) -> None:
        s = self.spec
        self.a, self.b, self.rim = s["a"], s["b"], s["rim_radius"]
        if min(self.a, self.b, self.rim) <= 0:
            raise ConfigError("hypercatadioptric: a, b and rim_radius must be positive")
        self.c = math.sqrt(self.a**2 + self.b**2)
        self.place_camera([0.0, 0.0, -2.0 * self.c])  # the outer focus
        if self._mirror_height(0.0) <= self.C[2] or self._inside(self.C):
            raise ConfigError("hypercatadioptric: the camera centre is inside or above the mirror")
        self.build_parts(_BODY_FRONT_M, s["mesh"]["body_radius"] or 0.5 * self.rim)

    def equivalent(self) -> dict | None:
        if not self.central:
            return None
        a2, b2, c2 = self.a**2, self.b**2, self.c**2
        k = a2 / (b2 + c2)
        return {
            "ucm": {
                "xi": 2 * self.b * self.c / (b2 + c2),
                "fx": self.fx * k,
                "fy": self.fy * k,
                "cx": self.cx,
                "cy": self.cy,
            }
        }

    def priors(self) -> dict:
        # the manufacturer's mirror data: shape and size, not the camera's pose
        return {"mirror_shape": {"kind": "hyperboloid", "a": self.a, "b": self.b, "rim_radius": self.rim}}

    # -- the paper ring on the rim (Jeng and Tsai 2008, sec. 3.2) --------------------
    @property
    def ring(self) -> dict:
        """The ring's design (metres, radians): ``marks``, ``phase``, ``width``, ``mark_length``, ``mark_width``."""
        r, m = self.spec["ring"], self.rim
        return {"marks": int(r["marks"]), "phase": float(r["phase"]), "width": r["width"] or 0.3 * m,
                "mark_length": r["mark_length"] or 0.15 * m, "mark_width": r["mark_width"] or 0.025 * m}

    @property
    def base_z(self) -> float:
        """The mirror's base plane (its rim circle) in the mirror frame: ``z = b + h - c`` (their ``d``)."""
        return float(self._mirror_height(self.rim**2))

    def ring_points_base(self) -> np.ndarray:
        """Calibration points ``(K, 3)`` in the base frame (origin at the rim circle's centre, z = 0).

        The inner end points of the ``K`` marks: on the rim circle, at azimuths
        ``phase + 2 pi k / K``.
        """
        g = self.ring
        phi = g["phase"] + 2 * np.pi * np.arange(g["marks"]) / max(g["marks"], 1)
        return np.stack([self.rim * np.cos(phi), self.rim * np.sin(phi), np.zeros_like(phi)], -1)

    def _camera_ray_mirror_t(self, C, d) -> np.ndarray:
        """Distance along camera rays ``C + t d`` (``d (N, 3)``) to the mirror inside its rim (inf: none)."""
        a2, b2, c = self.a**2, self.b**2, self.c
        ez = C[2] + c
        A = d[:, 2] ** 2 / b2 - (d[:, 0] ** 2 + d[:, 1] ** 2) / a2
        B = 2.0 * (ez * d[:, 2] / b2 - (C[0] * d[:, 0] + C[1] * d[:, 1]) / a2)
        Cq = ez * ez / b2 - (C[0] ** 2 + C[1] ** 2) / a2 - 1.0
        disc = B * B - 4.0 * A * Cq
        t_best = np.full(len(d), np.inf)
        with np.errstate(all="ignore"):
            for sgn in (-1.0, 1.0):
                t = np.where(np.abs(A) > 1e-30, (-B + sgn * np.sqrt(np.maximum(disc, 0.0))) / (2 * A), -Cq / B)
                p = C + t[:, None] * d
                hit = (disc >= 0) & (t > 0) & (p[:, 2] + c > 0) & (p[:, 0] ** 2 + p[:, 1] ** 2 <= self.rim**2)
                t_best = np.where(hit & (t < t_best), t, t_best)
        return t_best

    def ring_project(self) -> tuple[np.ndarray, np.ndarray]:
        """True pixels ``(K, 2)`` of the calibration points, seen directly (no reflection), and visibility.

        Visible: in front of the camera, inside the image, and not hidden
        behind the mirror (the camera's line of sight meets the mirror no
        earlier than the point, which lies on the rim itself).
        """
        P = self.ring_points_base() + np.array([0.0, 0.0, self.base_z])
        p_cam = (P - self.C) @ self.R
        z = p_cam[:, 2]
        with np.errstate(all="ignore"):
            q = np.stack([self.fx * p_cam[:, 0] / z + self.cx, self.fy * p_cam[:, 1] / z + self.cy], -1)
        dist = np.linalg.norm(P - self.C, axis=-1)
        t_m = self._camera_ray_mirror_t(self.C, (P - self.C) / dist[:, None])
        visible = (z > 0) & self.in_image(q) & (t_m >= dist * (1.0 - _RIM_TOL))
        return q, visible

    def sees_mirror(self, q: np.ndarray) -> np.ndarray:
        """Pixels ``(N, 2)`` whose camera ray meets the mirror inside its rim (whatever it then reflects)."""
        q = np.asarray(q, dtype=float).reshape(-1, 2)
        m = np.stack([(q[:, 0] - self.cx) / self.fx, (q[:, 1] - self.cy) / self.fy, np.ones(len(q))], -1)
        return np.isfinite(self._camera_ray_mirror_t(self.C, normalize(m @ self.R.T)))

    def ring_radiance(self, q: np.ndarray) -> np.ndarray:
        """Radiance ``(N,)`` of the paper ring seen directly at pixels ``q (N, 2)``; NaN where it is not seen.

        The ring lies in the base plane from the rim circle out to
        ``rim + width``; a mark is the rectangle ``0 <= s <= mark_length``,
        ``|n| <= mark_width / 2`` in its radial (``s`` from the rim circle) and
        tangential (``n``) coordinates. Rays that meet the mirror first see the mirror.
        """
        q = np.asarray(q, dtype=float).reshape(-1, 2)
        g = self.ring
        out = np.full(len(q), np.nan)
        if g["marks"] == 0:
            return out
        m = np.stack([(q[:, 0] - self.cx) / self.fx, (q[:, 1] - self.cy) / self.fy, np.ones(len(q))], -1)
        d = normalize(m @ self.R.T)
        with np.errstate(all="ignore"):
            t = (self.base_z - self.C[2]) / d[:, 2]
            P = self.C + t[:, None] * d
            r = np.hypot(P[:, 0], P[:, 1])
            seen = (t > 0) & (r >= self.rim) & (r <= self.rim + g["width"])
            seen &= self._camera_ray_mirror_t(self.C, d) >= t
            step = 2 * np.pi / g["marks"]
            k = np.rint((np.arctan2(P[:, 1], P[:, 0]) - g["phase"]) / step)
            phi = g["phase"] + k * step
            s = P[:, 0] * np.cos(phi) + P[:, 1] * np.sin(phi) - self.rim
            n = -P[:, 0] * np.sin(phi) + P[:, 1] * np.cos(phi)
            mark = (s >= 0) & (s <= g["mark_length"]) & (np.abs(n) <= 0.5 * g["mark_width"])
        out[seen] = np.where(mark[seen], RING_RADIANCE["mark"], RING_RADIANCE["paper"])
        return out

    # -- the mirror: (z + c)^2 / b^2 - (x^2 + y^2) / a^2 = 1, its upper sheet -------------------
    def _mirror_height(self, r2):
        return -self.c + self.b * np.sqrt(1.0 + r2 / self.a**2)

    def _inside(self, p) -> bool:
        """True when ``p`` is on the concave (focus) side of the mirror sheet."""
        return bool(p[2] > self._mirror_height(p[0] ** 2 + p[1] ** 2))

    def ray_quadratic(self, o, d):
        a2, b2, c = self.a**2, self.b**2, self.c
        ez = o[2] + c
        A = d[2] * d[2] / b2 - (d[0] * d[0] + d[1] * d[1]) / a2
        B = 2.0 * (ez * d[2] / b2 - (o[0] * d[0] + o[1] * d[1]) / a2)
        C = ez * ez / b2 - (o[0] ** 2 + o[1] ** 2) / a2 - 1.0
        return A, B, C

    def on_mirror(self, ops, p):
        return p[2] + self.c > 0.0  # the upper sheet

    def normal(self, ops, p):
        # outward, away from the inner focus (towards the camera)
        nx, ny, nz = p[0] / self.a**2, p[1] / self.a**2, -(p[2] + self.c) / self.b**2
        nn = ops.sqrt(nx * nx + ny * ny + nz * nz)
        return nx / nn, ny / nn, nz / nn

    def surface(self, xy):
        r2 = xy[..., 0] ** 2 + xy[..., 1] ** 2
        s = np.sqrt(1.0 + r2 / self.a**2)
        z = -self.c + self.b * s
        dz_dx = self.b * xy[..., 0] / (self.a**2 * s)
        dz_dy = self.b * xy[..., 1] / (self.a**2 * s)
        M = np.concatenate([xy, z[..., None]], axis=-1)
        return M, dz_dx, dz_dy

    def central_start(self, p):
        """Where the line from the inner focus to ``p`` meets the mirror (exact when aligned)."""
        w = normalize(p)
        denom = self.b - self.c * w[:, 2]
        lam = np.where(denom > 1e-12, self.a**2 / np.where(denom > 1e-12, denom, 1.0), 0.0)
        return (lam[:, None] * w)[:, :2]

    def newton_steps(self):
        return 0.5 * self.a, 1e-7 * self.a
