"""Paracatadioptric rig: an orthographic camera looking at a convex parabolic mirror.

Rig frame = mirror frame: origin at the mirror's focus (behind the surface),
z along the mirror axis, from the camera towards the mirror. The mirror is
the paraboloid with semi-latus rectum ``h`` (Caron, Table 3.1, eq. 3.7)::

    z = (x^2 + y^2 - h^2) / (2 h)        (vertex at z = -h/2; radius h at z = 0)

cut at ``rim_radius``. The camera is orthographic (telecentric): pixel
``(u, v)`` sees the ray parallel to its optical axis through the point
``((u - cx) / scale_x, (v - cy) / scale_y, 0)`` of its frame. Its ideal frame
is the mirror frame (axes parallel, looking along +z); ``[misalignment]``
gives the camera's pose relative to it: ``p_mirror = R(rotation) p_cam +
translation``. A rotation tilts the parallel rays (it turns about the focus);
a translation along the camera's axis changes nothing (the camera is at
infinity: the first mirror hit along each ray is taken).

Aligned, every ray parallel to the axis reflects into a ray through the focus
(the rig is central) and the rig is the unified model with ``xi = 1``: the
mirror point at distance ``r`` from the axis is seen along the bearing from
the focus whose unified-model coordinate is ``x / (|M| - M_z) = r / h``, so::

    xi = 1,   fx_u = scale_x * h,   fy_u = scale_y * h,   cx, cy

(equivalently eucm alpha = 1/2, beta = 1 and double-sphere xi = 0,
alpha = 1/2, both with focal lengths ``scale * h / 2``). As for the
hyperbolic rig, the unified model's camera frame is the mirror frame with z
reversed (the image is mirror-reversed; the image centre sees -z).
Misaligned, the rig is not central and :meth:`project` solves the reflection
law (Fermat: the mirror point where the path from the camera's wavefront to
the point is stationary).

``mirror = "mesh"`` renders the mirror as a conductor mesh with its rim, mount
and the camera's telecentric lens, seen by Mitsuba's ``orthographic`` sensor
whose image plane lies ``mesh.standoff`` below the camera frame's origin
along its axis (:mod:`omnibench.renderers.mirror_mesh`). Ground truth is the
same, except that pixels whose reflected ray hits the lens are not valid.
"""

from __future__ import annotations

import numpy as np

from omnibench.conventions import make_T, normalize, rotvec_to_matrix
from omnibench.errors import ConfigError
from omnibench.spec import Field

from . import RIGS
from ..mirror_mesh import MIRROR_FIELD, MITSUBA_FROM_CAMERA, MirrorParts, mesh_fields
from .mirror import MirrorRig, misalignment_fields


@RIGS.register("paracatadioptric")
class ParacatadioptricRig(MirrorRig):
    kind = "paracatadioptric"
    description = "orthographic camera + convex parabolic mirror; central (ucm xi = 1) when aligned"
    T_MIN = -1e30  # the camera is at infinity: the first mirror hit along the whole line is taken
    fields = {
        "h": Field(0.02, "paraboloid semi-latus rectum: mirror radius at the focus height", "m"),
        "rim_radius": Field(0.03, "radius of the mirror's rim", "m"),
        "camera": {
            "width": Field(1024, "image width", "px", minimum=1),
            "height": Field(768, "image height", "px", minimum=1),
            "scale_x": Field(12000.0, "orthographic scale along u", "px/m", minimum=0.0, exclusive=True),
            "scale_y": Field(12000.0, "orthographic scale along v", "px/m", minimum=0.0, exclusive=True),
            "cx": Field(511.5, "pixel of the camera's optical axis, u (OpenCV pixel centres)", "px"),
            "cy": Field(383.5, "pixel of the camera's optical axis, v", "px"),
        },
        "misalignment": misalignment_fields("camera offset from its ideal pose, mirror frame"),
        "mirror": MIRROR_FIELD,
        "mesh": mesh_fields("radius of the telecentric lens's front (0: 1.2 rim radii)", {
            "standoff": Field(0.06, "distance of the orthographic image plane behind the camera frame's origin "
                              "(the focus when aligned)", "m")}),
    }

    examples = {
        "central": {},
        "misaligned": {"misalignment": {"rotation": [0.01, -0.015, 0.004], "translation": [0.0015, -0.001, 0.0]}},
        "strongly-misaligned": {"h": 0.018, "camera": {"scale_x": 13000.0, "scale_y": 13100.0, "cx": 509.0},
                                "misalignment": {"rotation": [0.0, 0.04, 0.0], "translation": [0.004, 0.0, 0.01]}},
        "misaligned-mesh": {"mirror": "mesh", "camera": {"cx": 509.0, "cy": 385.0},
                            "misalignment": {"rotation": [0.01, -0.015, 0.004], "translation": [0.0015, -0.001, 0.0]}},
    }

    def setup(self) -> None:
        s = self.spec
        self.h, self.rim = s["h"], s["rim_radius"]
        if min(self.h, self.rim) <= 0:
            raise ConfigError("paracatadioptric: h and rim_radius must be positive")
        self.place_camera()
        if self.d_cam[2] < 0.5:
            raise ConfigError("paracatadioptric: the camera must look at the mirror (tilt below 60 degrees)")
        if s["mirror"] == "mesh":
            standoff = s["mesh"]["standoff"]
            phi = np.linspace(0, 2 * np.pi, 64, endpoint=False)
            edge = np.concatenate([[[0.0, 0.0]], self.rim * np.stack([np.cos(phi), np.sin(phi)], -1)])
            z_cam = (self.mirror_point(edge) - self.t) @ self.d_cam
            if z_cam.min() <= -standoff + 2e-3:
                raise ConfigError("paracatadioptric: mesh.standoff puts the orthographic camera's image plane "
                                  f"inside the mirror (it must exceed {2e-3 - z_cam.min():.4f} m)", "standoff")
            self.parts = MirrorParts(self, s["mesh"], self.t, -standoff - 1e-3,
                                     s["mesh"]["body_radius"] or 1.2 * self.rim, viewpoint=self.eye)

    # -- the orthographic camera (in place of the base's perspective one) --------------------------
    def place_camera(self) -> None:
        """Scales from ``[camera]``; the pose ``R`` (``R_mirror_cam``), ``t`` from ``[misalignment]``."""
        s, cam = self.spec, self.spec["camera"]
        self.sx, self.sy, self.cx, self.cy = cam["scale_x"], cam["scale_y"], cam["cx"], cam["cy"]
        if min(self.sx, self.sy) <= 0:
            raise ConfigError("paracatadioptric: scale_x and scale_y must be positive")
        self.R = rotvec_to_matrix(s["misalignment"]["rotation"])  # R_mirror_cam
        self.t = np.array(s["misalignment"]["translation"], dtype=float)
        self.d_cam = self.R[:, 2]  # the camera's viewing direction in the mirror frame
        # plain floats for the shared equations: NumPy scalars would not mix with Dr.Jit arrays
        self._R = [[float(x) for x in row] for row in self.R]
        self._t = [float(x) for x in self.t]
        self.parts = None

    @property
    def eye(self) -> np.ndarray:
        """Where the camera sees from: far back along its axis (it is at infinity)."""
        return self.t - 1e3 * self.d_cam

    def camera_rays(self, ops, u, v):
        R, t = self._R, self._t
        xc, yc = (u - self.cx) / self.sx, (v - self.cy) / self.sy
        o = tuple(R[k][0] * xc + R[k][1] * yc + t[k] for k in range(3))
        return o, (R[0][2], R[1][2], R[2][2])

    def camera_pixels(self, M):
        p_cam = (M - self.t) @ self.R  # R^T (M - t), row vectors
        q = np.stack([self.sx * p_cam[:, 0] + self.cx, self.sy * p_cam[:, 1] + self.cy], -1)
        return q, np.ones(len(M), dtype=bool)

    def incoming(self, M):
        return np.broadcast_to(self.d_cam, np.shape(M))  # parallel rays

    def stock_sensor(self, mi, scale: float = 1.0) -> dict:
        """Mitsuba's ``orthographic`` sensor at the camera's pose, with the rig's scales (mesh mode).

        Mitsuba's film spans camera x in ``[-1, 1]`` and y in ``[-H/W, H/W]``
        with its centre at OpenCV pixel ``(W/2 - 0.5, H/2 - 0.5)``: scale by
        ``(W/2) / scale_x`` and shift the camera sideways to put the axis at ``(cx, cy)``.
        ``scale``: scene units per metre.
        """
        w, h = self.width, self.height
        shift = make_T(np.eye(3), [(0.5 * w - 0.5 - self.cx) / self.sx, (0.5 * h - 0.5 - self.cy) / self.sy,
                                   -self.spec["mesh"]["standoff"]])
        zoom = np.diag([0.5 * w / self.sx, 0.5 * w / self.sy, 1.0, 1.0])
        T = np.diag([scale, scale, scale, 1.0]) @ self.parts.T_rig_cam @ shift @ MITSUBA_FROM_CAMERA @ zoom
        # near_clip is in camera units, which the pose above keeps in metres
        return {"type": "orthographic", "near_clip": 1e-4, "to_world": mi.ScalarTransform4f(T)}

    @property
    def central(self) -> bool:
        m = self.spec["misalignment"]
        # a shift along the (untilted) axis leaves every ray where it was
        return not any(m["rotation"]) and not any(m["translation"][:2])

    def equivalent(self) -> dict | None:
        if not self.central:
            return None
        c = {"cx": self.cx, "cy": self.cy}
        fx, fy = self.sx * self.h, self.sy * self.h
        return {
            "ucm": {"fx": fx, "fy": fy, **c, "xi": 1.0},
            "eucm": {"fx": fx / 2, "fy": fy / 2, **c, "alpha": 0.5, "beta": 1.0},
            "double-sphere": {"fx": fx / 2, "fy": fy / 2, **c, "xi": 0.0, "alpha": 0.5},
        }

    def priors(self) -> dict:
        # the manufacturer's mirror data: shape and size, not the camera's pose
        return {"mirror_shape": {"kind": "paraboloid", "h": self.h, "rim_radius": self.rim}}

    # -- the mirror: F = x^2 + y^2 - 2 h z - h^2 = 0 (F < 0 inside the paraboloid) -------------------
    def mirror_height(self, r2):
        return (r2 - self.h**2) / (2 * self.h)

    def ray_quadratic(self, o, d):
        h = self.h
        A = d[0] * d[0] + d[1] * d[1]  # a Python float: the same for every pixel
        B = 2.0 * (o[0] * d[0] + o[1] * d[1] - h * d[2])
        C = o[0] * o[0] + o[1] * o[1] - 2.0 * h * o[2] - h * h
        return A + 0.0 * B, B, C  # A as an array of the ops kind, for the roots' guards

    def normal(self, ops, p):
        # outward (grad F / 2), towards the camera
        nn = ops.sqrt(p[0] * p[0] + p[1] * p[1] + self.h * self.h)
        return p[0] / nn, p[1] / nn, -self.h / nn

    def surface(self, xy):
        M = np.concatenate([xy, self.mirror_height(xy[..., 0] ** 2 + xy[..., 1] ** 2)[..., None]], axis=-1)
        return M, xy[..., 0] / self.h, xy[..., 1] / self.h

    def central_start(self, p):
        """Where the line from the focus to ``p`` meets the mirror (exact when aligned)."""
        w = normalize(p)
        denom = 1.0 - w[:, 2]
        lam = np.where(denom > 1e-12, self.h / np.where(denom > 1e-12, denom, 1.0), 0.0)
        return (lam[:, None] * w)[:, :2]

    def newton_steps(self):
        return 0.5 * self.h, None

    @property
    def blind_pixel(self) -> np.ndarray:
        """The pixel ``(2,)`` where the camera sees its own lens: the mirror point whose normal is
        the camera's axis reversed, ``(x, y) = -h (d_x, d_y) / d_z``."""
        xy = -self.h * self.d_cam[:2] / self.d_cam[2]
        return self.camera_pixels(self.mirror_point(xy[None]))[0][0]
