"""The mirror-rig base: a camera looking at one mirror of revolution, written once.

A :class:`MirrorRig` is a camera (perspective here; the paracatadioptric rig
swaps in its orthographic one) whose rays reflect once on a mirror that is
symmetric about the rig frame's z axis, cut at ``rim_radius``. The base
holds the camera's fields and pose, its misalignment, the first hit of a
camera ray on the mirror (the stable roots of a quadric), the law of
reflection, the occlusion by the camera's own body (mesh mode) and the
exact ``project``: the mirror point where the optical path camera -> mirror
-> point is stationary (Fermat's principle, :mod:`.fermat`), started at the
subclass's central start.

Rig frame (``frame = "mirror"``): z along the mirror axis, from the camera
towards the mirror; the origin is the subclass's (a focus, the sphere's
centre, the cone's apex: its module says which). The camera's ideal pose,
given by the subclass to :meth:`MirrorRig.place_camera`, looks along the
axis; ``[misalignment]`` is its pose relative to that pose, in the ideal
camera frame: ``p_ideal = R(rotation) p_cam + translation``.

How to add a mirror (a subclass gives only its surface; ``spherical.py`` and
``conical.py`` are worked examples):

1. ``fields``: the mirror's own fields, then ``"camera": camera_fields(...)``,
   ``"misalignment": misalignment_fields(...)`` (and ``"mirror": MIRROR_FIELD``,
   ``"mesh": mesh_fields(...)`` where mesh mode makes sense: a smooth convex
   mirror facing down at the camera, whose normal exists everywhere; then
   give a ``"misaligned-mesh"`` example and ``tests/test_mesh.py`` renders it).
2. ``setup``: read and check the mirror's fields, set ``self.rim``, call
   ``self.place_camera(C_ideal)`` and, with mesh fields,
   ``self.build_parts(front, body_radius)``.
3. The surface, four ways (one formula each, NumPy and ``ops`` alike):
   ``ray_quadratic(o, d)`` (the implicit ``F(o + t d) = A t^2 + B t + C``),
   ``on_mirror(ops, p)`` (which part of the quadric is the mirror),
   ``normal(ops, p)`` (unit, facing the camera's side) and ``surface(xy)``
   (the height field ``z(x, y)`` with its slopes, for the Fermat solve).
4. ``central_start(p)``: a start ``(N, 2)`` for the Fermat solve, exact
   where the rig is central (the mirror point seen from its viewpoint);
   ``newton_steps``: the solve's step cap and difference step (metres).
5. ``central_when_aligned`` (False where no alignment makes it central),
   ``equivalent`` (the exactly equal central model, or None), ``priors``
   (``mirror_shape``) and, where the camera does not see itself (the
   default :attr:`MirrorRig.blind_pixel`), the pixel that is blind.
6. The rest is :mod:`.base`'s checklist from step 4 (register, import,
   oracle test, rig file, zoo); ``tests/test_rigs.py`` checks the reflection
   law at every example's mirror points.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from omnibench.conventions import normalize, rotvec_to_matrix
from omnibench.errors import ConfigError
from omnibench.spec import Field

from ..mirror_mesh import MITSUBA_FROM_CAMERA, MirrorParts
from ..ops import NP
from .base import Rig
from .fermat import newton_stationary

#: a root of the ray's quadratic that does not exist (the quadratic is degenerate there)
NO_ROOT = 1e30


def camera_fields(fx: float, width: int = 1024, height: int = 768) -> dict:
    """The ``[rig.camera]`` table of a perspective camera: image size and intrinsics (defaults: ``fx`` px,
    the image's middle as the principal point)."""
    return {
        "width": Field(width, "image width", "px", minimum=1),
        "height": Field(height, "image height", "px", minimum=1),
        "fx": Field(fx, "focal length along u", "px", minimum=0.0, exclusive=True),
        "fy": Field(fx, "focal length along v", "px", minimum=0.0, exclusive=True),
        "cx": Field(0.5 * width - 0.5, "principal point u (OpenCV pixel centres)", "px"),
        "cy": Field(0.5 * height - 0.5, "principal point v", "px"),
    }


def misalignment_fields(translation_doc: str) -> dict:
    """The ``[rig.misalignment]`` table: the camera's pose relative to its ideal pose."""
    return {
        "rotation": Field([0.0, 0.0, 0.0], "camera rotation from its ideal pose (rotation vector)", "rad"),
        "translation": Field([0.0, 0.0, 0.0], translation_doc, "m"),
    }


def cross(a, b):
    """The cross product ``a x b`` of component tuples."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def reflect(d, n):
    """The law of reflection: direction ``d`` mirrored about the unit normal ``n`` (component tuples)."""
    dn = d[0] * n[0] + d[1] * n[1] + d[2] * n[2]
    return (d[0] - 2.0 * dn * n[0], d[1] - 2.0 * dn * n[1], d[2] - 2.0 * dn * n[2])


def stable_roots(ops, A, B, C, disc=None):
    """Both roots of ``A t^2 + B t + C = 0`` without cancellation: ``q / A`` and ``C / q``.

    ``q = -(B + sign(B) sqrt(disc)) / 2``. A root that does not exist (``A``
    or ``q`` zero) is :data:`NO_ROOT`. ``disc``: the discriminant where the
    caller has a better-conditioned formula than ``B^2 - 4 A C``. Returns
    ``(t1, t2, disc)``.
    """
    disc = B * B - 4.0 * A * C if disc is None else disc
    sq = ops.sqrt(ops.maximum(disc, 0.0))
    q = -0.5 * (B + ops.select(B >= 0.0, sq, -sq))
    t1 = ops.select(ops.abs(A) > 1e-30, q / ops.select(ops.abs(A) > 1e-30, A, 1.0), NO_ROOT)
    t2 = ops.select(ops.abs(q) > 1e-30, C / ops.select(ops.abs(q) > 1e-30, q, 1.0), NO_ROOT)
    return t1, t2, disc


class MirrorRig(Rig):
    """A camera and one mirror of revolution about the rig frame's z axis (see the module docstring)."""

    frame = "mirror"
    up = (0.0, 0.0, 1.0)  # the mirror on top
    #: aligned (no misalignment), is the rig central? (False: a sphere or a cone never is)
    central_when_aligned: ClassVar[bool] = True
    #: camera rays meet the mirror at ``t > T_MIN`` (a perspective camera's rays start at its centre)
    T_MIN: ClassVar[float] = 0.0
    rim: float = 0.0

    # -- the camera (perspective; the paracatadioptric rig overrides these for its orthographic one) --------
    def place_camera(self, C_ideal, R_ideal: np.ndarray | None = None) -> None:
        """Intrinsics from ``[camera]`` and the pose ``R`` (``R_rig_cam``), ``C`` (centre) from ``[misalignment]``.

        The ideal pose has its centre at ``C_ideal`` and the rotation
        ``R_ideal`` (None: axes parallel to the rig frame's).
        """
        s, cam = self.spec, self.spec["camera"]
        self.fx, self.fy, self.cx, self.cy = cam["fx"], cam["fy"], cam["cx"], cam["cy"]
        R = rotvec_to_matrix(s["misalignment"]["rotation"])
        t = np.array(s["misalignment"]["translation"])
        self.R = R if R_ideal is None else R_ideal @ R
        self.C = (t if R_ideal is None else R_ideal @ t) + np.asarray(C_ideal, dtype=float)
        # plain floats for the shared equations: NumPy scalars would not mix with Dr.Jit arrays
        self._R = [[float(x) for x in row] for row in self.R]
        self._C = [float(x) for x in self.C]
        self.parts = None

    @property
    def eye(self) -> np.ndarray:
        """Where the camera sees from (rig frame, ``(3,)``): its centre."""
        return self.C

    def camera_rays(self, ops, u, v):
        """Pixels to camera rays in the rig frame: origins and unit directions (component tuples)."""
        R = self._R
        xc, yc = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        dx = R[0][0] * xc + R[0][1] * yc + R[0][2]
        dy = R[1][0] * xc + R[1][1] * yc + R[1][2]
        dz = R[2][0] * xc + R[2][1] * yc + R[2][2]
        n = ops.sqrt(dx * dx + dy * dy + dz * dz)
        return tuple(self._C), (dx / n, dy / n, dz / n)

    def camera_pixels(self, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rig-frame points ``(N, 3)`` to the camera's pixels ``(N, 2)`` and a mask: in front of it."""
        p_cam = (M - self.C) @ self.R  # R^T (M - C), row vectors
        z = p_cam[:, 2]
        return np.stack([self.fx * p_cam[:, 0] / z + self.cx, self.fy * p_cam[:, 1] / z + self.cy], -1), z > 0

    def incoming(self, M: np.ndarray) -> np.ndarray:
        """Unit directions ``(N, 3)`` of the camera's rays arriving at rig-frame points ``M (N, 3)``."""
        return normalize(M - self.C)

    def stock_sensor(self, mi, scale: float = 1.0) -> dict:
        """Mitsuba's ``perspective`` sensor at the camera's pose, with the rig's intrinsics (mesh mode).

        ``scale``: scene units per metre (the pose's translation scales; the sensor takes no scale).
        """
        w, h = self.width, self.height
        T = self.parts.T_rig_cam @ MITSUBA_FROM_CAMERA
        T[:3, 3] *= scale
        return {"type": "perspective", "fov_axis": "x", "fov": math.degrees(2 * math.atan(0.5 * w / self.fx)),
                # Mitsuba's principal point is at OpenCV pixel W/2 - 0.5 and moves by -offset * W
                "principal_point_offset_x": (0.5 * w - 0.5 - self.cx) / w,
                "principal_point_offset_y": (0.5 * h - 0.5 - self.cy) / h,
                "near_clip": 1e-3 * scale, "to_world": mi.ScalarTransform4f(T)}

    def build_parts(self, front: float, body_radius: float) -> None:
        """Mesh mode (``mirror = "mesh"``): the mirror, its rim and mount, and the camera's body.

        The body is a cylinder of ``body_radius`` (m) about the camera's axis,
        its front face ``front`` m along the axis from the centre (negative: behind it).
        """
        if self.spec.get("mirror") != "mesh":
            return
        if self.fx != self.fy:
            raise ConfigError(f"{self.kind}: mirror = 'mesh' needs square pixels (fx == fy): "
                              "Mitsuba's perspective sensor has one focal length", "fx")
        self.parts = MirrorParts(self, self.spec["mesh"], self.C, front, body_radius)

    # -- the surface: given by the subclass -------------------------------------------------------------
    def ray_quadratic(self, o, d):
        """Coefficients ``(A, B, C)`` of the mirror's implicit ``F(o + t d)`` along rays (component tuples)."""
        raise NotImplementedError

    def discriminant(self, o, d):
        """``B^2 - 4 A C`` of :meth:`ray_quadratic`, where the subclass has a formula that cancels less
        (float32 in the sensor: e.g. from the cross product ``o x d``); None: the plain one."""
        return None

    def on_mirror(self, ops, p):
        """Which points ``p`` (component tuple) of the quadric are the mirror (its sheet or nappe)."""
        return True

    def normal(self, ops, p):
        """Unit normals at mirror points ``p`` (component tuple), facing the side the camera is on."""
        raise NotImplementedError

    def surface(self, xy: np.ndarray):
        """Mirror points ``(N, 3)`` above ``xy (N, 2)`` and the height's slopes ``dz/dx``, ``dz/dy`` ``(N,)``."""
        raise NotImplementedError

    def central_start(self, p: np.ndarray) -> np.ndarray:
        """Start ``(N, 2)`` of the Fermat solve for points ``p (N, 3)``: the aligned rig's mirror point."""
        raise NotImplementedError

    def newton_steps(self) -> tuple[float, float | None]:
        """The Fermat solve's largest step and its difference step (None: ``2e-7`` of the largest), metres."""
        return 0.5 * self.rim, None

    # -- geometry ----------------------------------------------------------------------------------------
    @property
    def central(self) -> bool:
        m = self.spec["misalignment"]
        return self.central_when_aligned and not any(m["rotation"]) and not any(m["translation"])

    def mirror_point(self, xy: np.ndarray) -> np.ndarray:
        """Mirror points ``(N, 3)`` above ``xy (N, 2)``."""
        return self.surface(np.asarray(xy, dtype=float))[0]

    def mirror_normal(self, M: np.ndarray) -> np.ndarray:
        """Unit normals ``(N, 3)`` at mirror points ``M (N, 3)``, facing the camera's side."""
        return np.stack(self.normal(NP, tuple(np.moveaxis(np.asarray(M, dtype=float), -1, 0))), -1)

    def first_hit(self, ops, o, d):
        """Distance ``t`` along rays ``o + t d`` to their first hit on the mirror's sheet, and a hit mask."""
        t1, t2, disc = stable_roots(ops, *self.ray_quadratic(o, d), disc=self.discriminant(o, d))
        ok1, ok2 = ((t > self.T_MIN) & (t < NO_ROOT) & self.on_mirror(ops, tuple(o[k] + t * d[k] for k in range(3)))
                    for t in (t1, t2))
        t = ops.select(ok1 & ok2, ops.minimum(t1, t2), ops.select(ok1, t1, t2))
        return t, (disc >= 0.0) & (ok1 | ok2)

    # -- pixel -> ray (shared by NumPy ground truth and the Dr.Jit sensor) -------------------------------
    def trace_components(self, ops, u, v):
        o, d = self.camera_rays(ops, u, v)
        t, hit = self.first_hit(ops, o, d)
        p = (o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2])
        valid = hit & (p[0] * p[0] + p[1] * p[1] <= self.rim**2)
        r = reflect(d, self.normal(ops, p))
        if self.parts is not None:  # the reflection of the camera's own body hides what lies behind it
            valid = valid & ~self.parts.blocks(ops, p, r)
        return p, r, valid

    # -- point -> pixel: the reflection law --------------------------------------------------------------
    def _path_gradient(self, xy, p):
        """Gradient over the mirror point's (x, y) of the optical path camera -> M -> p."""
        M, zx, zy = self.surface(xy)
        e = self.incoming(M) + normalize(M - p)
        return np.stack([e[..., 0] + e[..., 2] * zx, e[..., 1] + e[..., 2] * zy], axis=-1)

    def mirror_points(self, p: np.ndarray, iterations: int = 40) -> tuple[np.ndarray, np.ndarray]:
        """The mirror points ``(N, 3)`` reflecting points ``p (N, 3)`` into the camera, and a convergence mask.

        Newton on the gradient of the optical path length (Fermat), started at
        :meth:`central_start`.
        """
        p = np.asarray(p, dtype=float).reshape(-1, 3)
        max_step, h = self.newton_steps()
        xy, converged = newton_stationary(lambda xy: self._path_gradient(xy, p), self.central_start(p),
                                          max_step=max_step, iterations=iterations, h=h)
        M, _, _ = self.surface(xy)
        return M, converged & np.all(np.isfinite(M), axis=-1)

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(p, dtype=float)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        with np.errstate(all="ignore"):
            M, ok = self.mirror_points(p)
            n = self.mirror_normal(M)
            q, ahead = self.camera_pixels(M)
            valid = (
                ok
                & ahead
                & (M[:, 0] ** 2 + M[:, 1] ** 2 <= self.rim**2)
                & self.on_mirror(NP, tuple(M.T))
                & (np.einsum("ij,ij->i", p - M, n) > 0)  # the point is on the mirror's reflecting side
                & (np.einsum("ij,ij->i", self.incoming(M), n) < 0)  # so is the camera
                & self.in_image(q)
            )
            if self.parts is not None:
                valid &= ~self.parts.blocks(NP, tuple(M.T), tuple(normalize(p - M).T))
        return q.reshape(shape + (2,)), valid.reshape(shape)

    @property
    def blind_pixel(self) -> np.ndarray:
        """The pixel ``(2,)`` where the camera sees its own reflection: the ray that meets the mirror
        head-on and returns into the camera (the image centre ``(cx, cy)`` when aligned)."""
        with np.errstate(all="ignore"):
            M, _ = self.mirror_points(self.eye[None])
            return self.camera_pixels(M)[0][0]
