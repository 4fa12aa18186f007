"""Lens-prescription rig: a real multi-element lens traced surface by surface.

Rig frame: the camera frame (x right, y down, z forward, toward the scene)
with its origin at the lens's paraxial entrance pupil (the image of the stop
centre seen from the scene, for rays near the axis). The lens is read from a
prescription file (:mod:`omnibench.renderers.prescription`; default
``muller-fisheye-10mm``, W. J. Smith's Muller 155.9 degree fisheye scaled to
f = 10 mm) and is rotationally symmetric about z. The sensor is flat, at the
paraxial back focal distance behind the last surface (plus
``focus_shift_m``), centred on the axis at pixel ``(cx, cy)`` and read out
rotated by 180 degrees, as cameras do, so that the image is upright: pixel
``(u, v)`` is the sensor point ``(-(u - cx) p_x, -(v - cy) p_y)`` with pixel
pitches ``p = sensor size / pixels``.

Which ray a pixel sees (the choice that makes ground truth exact): the
*chief ray*, the ray from the pixel that passes through the centre of the
aperture stop, traced backwards through every surface with Snell's law
(the stop treated as a pinhole). A pixel is valid when that ray exists (no
miss, no total internal reflection) and, with ``clip_apertures``, clears
every surface's clear aperture: the image circle then ends where the
apertures clip the chief ray itself (about 75 degrees off axis for the Muller
lens, short of its nominal 78 degrees, where off-centre rays of a finite
stop still pass). Renders are sharp (pinhole stop: no defocus) and the
aperture's vignetting is reduced to that clipping.

Because of the rear group between the stop and the sensor, "the ray from the
pixel through the stop centre" is a two-point problem: by symmetry it lies in
the meridional plane and depends on one number, its slope at the sensor,
found by Newton's method (a fixed number of steps, started from a polynomial
fitted at set-up; the same unrolled equations run in NumPy and in Dr.Jit).
The rig is slightly non-central: the entrance pupil (where a chief ray
crosses the axis) moves with the field angle (:meth:`pupil_shift`).
:meth:`project` finds the pixel whose traced ray passes through the point:
by symmetry a one-dimensional root in the sensor radius along the point's
azimuth (Newton with a bisection safeguard), exact to about 1e-10 px.
"""

from __future__ import annotations

import math

import numpy as np

from omnibench.errors import ConfigError
from omnibench.spec import Field

from ..ops import NP
from ..prescription import Prescription
from . import RIGS
from .base import Rig

_FIT_DEGREE = 16  # polynomial terms (in rho^2) of the chief ray's start slope and of the Newton derivative
_MAX_CHIEF_ITERS = 4  # Newton steps on the slope: as few as reach _EXACT_STOP (Muller: 1, 2e-9 -> 1e-14 m)
_EXACT_STOP = 1e-9  # the chief ray's miss of the stop centre counted as exact, in stop radii
_TOL_STOP = 1e-4  # chief ray's miss of the stop centre accepted as converged, in stop radii


@RIGS.register("lens-prescription")
class LensPrescriptionRig(Rig):
    kind = "lens-prescription"
    description = "real multi-element lens from a prescription, traced with Snell's law (slightly non-central)"
    fields = {
        "prescription": Field("muller-fisheye-10mm", "lens file: a shipped name (renderers/lenses/) or a path"),
        "scale": Field(1.0, "scale factor applied to every length of the prescription"),
        "focus_shift_m": Field(0.0, "sensor distance beyond the paraxial back focal distance", "m"),
        "sensor_width_m": Field(0.0384, "sensor width", "m"),
        "sensor_height_m": Field(0.0288, "sensor height", "m"),
        "width": Field(1024, "image width", "px", minimum=1),
        "height": Field(768, "image height", "px", minimum=1),
        "cx": Field(511.5, "pixel where the optical axis meets the sensor, u (OpenCV pixel centres)", "px"),
        "cy": Field(383.5, "pixel where the optical axis meets the sensor, v", "px"),
        "clip_apertures": Field(True, "the surfaces' clear apertures clip the chief ray (vignetting)"),
    }

    examples = {
        "muller-fisheye": {},
        "muller-fisheye-offcentre": {"cx": 505.3, "cy": 388.9, "sensor_width_m": 0.0368, "focus_shift_m": 0.0002},
    }

    def setup(self) -> None:
        s = self.spec
        if s["scale"] <= 0 or min(s["sensor_width_m"], s["sensor_height_m"]) <= 0:
            raise ConfigError("lens-prescription: scale and the sensor size must be positive")
        self.lens = lens = Prescription(s["prescription"], s["scale"], "lens-prescription")
        self.cx, self.cy = s["cx"], s["cy"]
        self.pitch_x = s["sensor_width_m"] / s["width"]
        self.pitch_y = s["sensor_height_m"] / s["height"]
        self.clip = s["clip_apertures"]
        srf = lens.surfaces
        k = lens.stop_index
        # plain floats for the shared equations: NumPy scalars would not mix with Dr.Jit arrays
        as_tuple = lambda x: (float(x.curvature), float(x.z), float(x.n_after), float(x.n_before),
                              float(x.half_aperture))
        self._rear = [as_tuple(x) for x in reversed(srf[k + 1:])]  # sensor -> stop
        self._front = [as_tuple(x) for x in reversed(srf[:k])]  # stop -> scene
        self.stop_radius = float(srf[k].half_aperture)
        self.z_sensor = float(srf[-1].z - lens.bfd - s["focus_shift_m"])
        if self.z_sensor >= srf[-1].z:
            raise ConfigError("lens-prescription: the sensor would sit in front of the last surface")
        self._z_pupil = 0.0
        self._fit_chief_ray()
        y, z, dy, dz, _ = self._meridional(NP, np.array([1e-7 * self.rho_fit]))
        self._z_pupil = float(z[0] - y[0] * dz[0] / dy[0])  # axis crossing of a near-axial chief ray
        # a table sensor radius -> field angle, for the start of project()'s solve
        rho = np.linspace(0.0, self.rho_fit, 2001)
        y, z, dy, dz, ok = self._meridional(NP, rho, clip=False)
        last = int(np.argmax(~ok)) if not ok.all() else len(rho)
        self._rho_table, self._theta_table = rho[:last], np.arctan2(-dy[:last], dz[:last])
        self._rho_limit = float(rho[last - 1])  # trace and project agree on the last valid radius
        if last < 10 or np.any(np.diff(self._theta_table) <= 0):
            raise ConfigError("lens-prescription: the field angle does not increase with the image radius")

    @property
    def central(self) -> bool:
        return False

    # -- one surface, in the meridional plane (y signed, z along the axis) -----------
    def _refract(self, ops, ray, surface, valid, clip):
        """Carry ``ray = (y, z, dy, dz)`` (travelling toward +z) through ``surface``."""
        c, zv, n1, n2, half_ap = surface  # n1: the medium behind (sensor side), n2: in front
        y, z, dy, dz = ray
        dzv = z - zv
        # the sphere through the vertex, c (y^2 + dz^2) + 2 dz = 0, against the ray (stable root)
        b = c * (y * dy + dzv * dz) + dz
        cq = c * (y * y + dzv * dzv) + 2.0 * dzv
        disc = b * b - c * cq
        den = b + ops.sqrt(ops.maximum(disc, 0.0))
        ok = (disc >= 0.0) & (den > 0.0)
        t = -cq / ops.select(ok, den, 1.0)
        y, z = y + t * dy, z + t * dz
        # unit normal (c y, 1 + c dz) on the sphere; Snell's law in vector form
        ny, nz = c * y, 1.0 + c * (z - zv)
        cos_i = dy * ny + dz * nz
        eta = n1 / n2
        k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
        ok = ok & (k >= 0.0)
        g = ops.sqrt(ops.maximum(k, 0.0)) - eta * cos_i
        dy, dz = eta * dy + g * ny, eta * dz + g * nz
        if clip:
            ok = ok & (y * y <= half_ap * half_ap)
        return (y, z, dy, dz), valid & ok

    def _rear_to_stop(self, ops, rho, tau, clip):
        """From the sensor point at radius ``rho`` with slope ``tau = dy/dz`` to the stop plane."""
        w = 1.0 / ops.sqrt(1.0 + tau * tau)
        ray, valid = (rho, 0.0 * rho + self.z_sensor, tau * w, w), rho >= 0.0
        for surface in self._rear:
            ray, valid = self._refract(ops, ray, surface, valid, clip)
        y, z, dy, dz = ray
        y = y - z * dy / dz  # the stop plane is z = 0
        return (y, 0.0 * z, dy, dz), valid & (dz > 0.0)

    def _poly(self, coeffs, x2):
        acc = 0.0 * x2 + coeffs[-1]
        for a in reversed(coeffs[:-1]):
            acc = acc * x2 + a
        return acc

    def _meridional(self, ops, rho, clip=None):
        """Sensor radius ``rho`` (m) to the chief ray in the scene ``(y, z, dy, dz, valid)``, lens frame."""
        clip = self.clip if clip is None else clip
        x = rho * (1.0 / self.rho_fit)
        x2 = x * x
        tau = x * self._poly(self._tau_coeffs, x2)
        slope = self._poly(self._deriv_coeffs, x2)
        for _ in range(self._chief_iters):
            (y_stop, _, _, _), _ = self._rear_to_stop(ops, rho, tau, False)
            tau = tau - y_stop / slope
        ray, valid = self._rear_to_stop(ops, rho, tau, clip)
        valid = valid & (ops.abs(ray[0]) <= _TOL_STOP * self.stop_radius) & (rho <= self._rho_limit)
        for surface in self._front:
            ray, valid = self._refract(ops, ray, surface, valid, clip)
        y, z, dy, dz = ray
        return y, z, dy, dz, valid

    def _fit_chief_ray(self) -> None:
        """Fit the chief ray's slope at the sensor, and d(stop height)/d(slope), against the radius."""
        half_diag = 0.5 * math.hypot(self.spec["sensor_width_m"], self.spec["sensor_height_m"])
        rho = np.linspace(0.0, 1.02 * half_diag, 801)
        tau = -rho / (0.0 - self.z_sensor)  # straight at the stop centre
        eps = 1e-7
        with np.errstate(all="ignore"):
            for _ in range(60):
                (y0, *_), ok = self._rear_to_stop(NP, rho, tau, False)
                (y1, *_), _ = self._rear_to_stop(NP, rho, tau + eps, False)
                (y2, *_), _ = self._rear_to_stop(NP, rho, tau - eps, False)
                d = (y1 - y2) / (2 * eps)
                tau = tau - np.clip(y0 / d, -0.05, 0.05)
            (y0, *_), ok = self._rear_to_stop(NP, rho, tau, False)
        ok &= np.abs(y0) < 1e-13
        n = len(rho) if ok.all() else int(np.argmax(~ok))
        if n < 50:
            raise ConfigError("lens-prescription: no chief ray reaches the sensor (check the prescription)")
        self.rho_fit = self._rho_limit = float(rho[n - 1])
        x = rho[:n] / self.rho_fit
        V = np.stack([x ** (2 * j) for j in range(_FIT_DEGREE)], axis=-1)
        self._tau_coeffs = [float(a) for a in np.linalg.lstsq(V * x[:, None], tau[:n], rcond=None)[0]]
        self._deriv_coeffs = [float(a) for a in np.linalg.lstsq(V, d[:n], rcond=None)[0]]
        # as few Newton steps as make the chief ray exact on a finer grid (the sensor's kernel is that long)
        rho = np.linspace(0.0, self.rho_fit, 4001)
        x = rho / self.rho_fit
        for self._chief_iters in range(1, _MAX_CHIEF_ITERS + 1):
            tau = x * self._poly(self._tau_coeffs, x * x)
            slope = self._poly(self._deriv_coeffs, x * x)
            for _ in range(self._chief_iters):
                (y_stop, *_), _ = self._rear_to_stop(NP, rho, tau, False)
                tau = tau - y_stop / slope
            (y_stop, *_), _ = self._rear_to_stop(NP, rho, tau, False)
            if np.max(np.abs(y_stop)) <= _EXACT_STOP * self.stop_radius:
                break
        else:
            raise ConfigError("lens-prescription: the chief ray's solve does not converge over the sensor")

    # -- pixel -> ray (shared by NumPy ground truth and the Dr.Jit sensor) ----------
    def trace_components(self, ops, u, v):
        sx, sy = (self.cx - u) * self.pitch_x, (self.cy - v) * self.pitch_y  # upright readout
        rho = ops.sqrt(sx * sx + sy * sy)
        has = rho > 1e-12
        ex = ops.select(has, sx / ops.select(has, rho, 1.0), 1.0)
        ey = ops.select(has, sy / ops.select(has, rho, 1.0), 0.0)
        y, z, dy, dz, valid = self._meridional(ops, rho)
        return (y * ex, y * ey, z - self._z_pupil), (dy * ex, dy * ey, dz), valid

    # -- point -> pixel --------------------------------------------------------------
    def _miss(self, rho, y_p, z_p):
        """Signed distance (times |d|) of the meridional point ``(y_p, z_p)`` from the chief ray of ``rho``."""
        y, z, dy, dz, ok = self._meridional(NP, rho, clip=False)
        return (y_p - y) * dz - (z_p - z) * dy, ok

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(p, dtype=float)
        shape = p.shape[:-1]
        p = p.reshape(-1, 3)
        with np.errstate(all="ignore"):
            rho_p = np.hypot(p[:, 0], p[:, 1])
            has = rho_p > 0
            ex = np.where(has, p[:, 0] / np.where(has, rho_p, 1.0), 1.0)
            ey = np.where(has, p[:, 1] / np.where(has, rho_p, 1.0), 0.0)
            y_p, z_p = -rho_p, p[:, 2] + self._z_pupil  # in the meridional plane of sensor azimuth -e
            theta = np.arctan2(rho_p, p[:, 2])
            rho = np.interp(theta, self._theta_table, self._rho_table)
            lo, hi = np.zeros_like(rho), np.full_like(rho, self._rho_limit)
            h = 1e-9 * self.rho_fit
            converged = np.zeros(len(p), dtype=bool)
            for _ in range(40):
                f, _ = self._miss(rho, y_p, z_p)
                lo = np.where(f < 0, rho, lo)  # the miss grows with the radius
                hi = np.where(f > 0, rho, hi)
                df = (self._miss(rho + h, y_p, z_p)[0] - self._miss(rho - h, y_p, z_p)[0]) / (2 * h)
                step = np.where(np.isfinite(f / df), f / df, np.inf)
                new = rho - step
                inside = (new >= lo) & (new <= hi)
                new = np.where(inside, new, 0.5 * (lo + hi))
                converged = np.abs(new - rho) < 1e-15
                rho = new
                if converged.all():
                    break
            y, z, dy, dz, ok = self._meridional(NP, rho)
            q = np.stack([self.cx + rho * ex / self.pitch_x, self.cy + rho * ey / self.pitch_y], -1)
            miss = (y_p - y) * dz - (z_p - z) * dy  # metres: the point's distance from the ray
            on_ray = np.abs(miss) <= 1e-11 * (1.0 + np.linalg.norm(p, axis=-1))
            ahead = (y_p - y) * dy + (z_p - z) * dz > 0  # the point lies along the ray, not behind
            valid = converged & on_ray & ok & ahead & self.in_image(q)
        return q.reshape(shape + (2,)), valid.reshape(shape)

    # -- how non-central ---------------------------------------------------------------
    def pupil_shift(self, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """Field angles ``(n,)`` (rad) and where their chief rays cross the axis ``(n,)``, m along z.

        Relative to the paraxial entrance pupil (the rig origin): the entrance
        pupil's movement with the field angle, i.e. the extent of the caustic
        along the axis.
        """
        rho = np.linspace(1e-3, 1.0, n) * self._rho_table[-1]
        y, z, dy, dz, ok = self._meridional(NP, rho)
        theta = np.arctan2(-dy, dz)
        return theta[ok], (z - y * dz / dy)[ok] - self._z_pupil
