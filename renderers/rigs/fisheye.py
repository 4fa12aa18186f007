"""Fisheye rig: an ideal lens following a closed-form projection.

Rig frame = camera frame (x right, y down, z forward). ``theta`` is the angle
between a ray and the optical axis (+z). A pixel's normalised offset from the
principal point is ``m = ((u - cx) / fx, (v - cy) / fy)`` and ``r = |m|``;
each projection is a law ``r = g(theta)`` (``fx = fy = f`` unless given):

=================  ==============================================  =====================================
``projection``     ``r = g(theta)``                                exactly equal models (``equivalent``)
=================  ==============================================  =====================================
equidistant        ``theta``                                       kannala-brandt (k1..k4 = 0)
equisolid          ``2 sin(theta / 2)``                            double-sphere (xi = 1, alpha = 1, 2 f)
stereographic      ``2 tan(theta / 2)``                            ucm (xi = 1, 2 f); eucm (alpha = 1/2,
                                                                   beta = 1, f); double-sphere (xi = 0,
                                                                   alpha = 1/2, f)
orthographic       ``sin(theta)``  (theta <= 90 deg)               eucm (alpha = 1, beta = 1, f);
                                                                   double-sphere (xi = 0, alpha = 1, f)
kannala-brandt     ``theta (1 + k1 t^2 + k2 t^4 + k3 t^6 + k4 t^8)``   kannala-brandt
ucm                ``sin / (cos + xi)``                            ucm; eucm (alpha = xi / (1 + xi),
                                                                   beta = 1, f / (1 + xi)); double-sphere
                                                                   (xi = 0, same alpha and f)
eucm               ``sin / (alpha d + (1 - alpha) cos)``,          eucm; for beta = 1 also ucm and
                   ``d = sqrt(beta sin^2 + cos^2)``                double-sphere (xi = 0)
double-sphere      ``sin / (alpha d2 + (1 - alpha)(xi + cos))``,   double-sphere; for xi = 0 also eucm
                   ``d2 = sqrt(1 + 2 xi cos + xi^2)``              (beta = 1) and ucm
=================  ==============================================  =====================================

(``sin``, ``cos`` of ``theta``; ``t = theta``). These are *ideal* lenses: each
is exactly the camera model of the same name (Kannala-Brandt 2006; the unified
model, Mei's without distortion; Khomutenko's extended unified model; Usenko's
double sphere), so each calibrator has one rig where its model is exactly right.
No real lens follows any of them exactly (see ``lens-prescription``).
Parameters in ``equivalent`` use the models' names (``fx fy cx cy`` first, then
``xi``, ``alpha``, ``beta``, ``k1..k4``).

The lens sees rays with ``theta <= fov_deg / 2`` (at most 240 degrees in all);
``fov_deg`` must stay inside the projection's domain, where ``g`` increases
(e.g. below 180 degrees for orthographic, below ``2 acos(-xi)`` for ucm with
xi < 1). Central: every ray starts at the origin.
"""

from __future__ import annotations

import math

import numpy as np

from omnibench.errors import ConfigError
from omnibench.spec import Field

from ..ops import NP
from . import RIGS
from .base import Rig

PROJECTIONS = (
    "equidistant", "equisolid", "stereographic", "orthographic",
    "kannala-brandt", "ucm", "eucm", "double-sphere",
)
_KB_MAX_NEWTON_ITERS = 30
#: the widest lens (degrees): 220-250 degree lenses exist (Entaniya's, for one), and 240 is where
#: peer calibrators are reported to fail (issue 15)
MAX_FOV_DEG = 240.0


@RIGS.register("fisheye")
class FisheyeRig(Rig):
    kind = "fisheye"
    description = ("ideal fisheye lens with a closed-form projection (equidistant, equisolid, stereographic, "
                   "orthographic, kannala-brandt, ucm, eucm, double-sphere)")
    fields = {
        "projection": Field("equidistant", "projection law r = g(theta)", choices=PROJECTIONS),
        "f": Field(230.0, "focal length, used for fx and fy where those are 0", "px", minimum=0.0, exclusive=True),
        "fx": Field(0.0, "focal length along u (0: f)", "px", minimum=0.0),
        "fy": Field(0.0, "focal length along v (0: f)", "px", minimum=0.0),
        "cx": Field(511.5, "principal point u (OpenCV pixel centres)", "px"),
        "cy": Field(383.5, "principal point v", "px"),
        "width": Field(1024, "image width", "px", minimum=1),
        "height": Field(768, "image height", "px", minimum=1),
        "fov_deg": Field(180.0, "full field of view (at most 240, inside the projection's domain)", "deg"),
        "k1": Field(0.0, "kannala-brandt: coefficient of theta^3"),
        "k2": Field(0.0, "kannala-brandt: coefficient of theta^5"),
        "k3": Field(0.0, "kannala-brandt: coefficient of theta^7"),
        "k4": Field(0.0, "kannala-brandt: coefficient of theta^9"),
        "xi": Field(1.0, "ucm, double-sphere: xi (ucm: distance of the projection centre from the sphere's)"),
        "alpha": Field(0.5, "eucm, double-sphere: alpha, in [0, 1]"),
        "beta": Field(1.0, "eucm: beta (> 0; 1 is the unified model)"),
    }

    examples = {
        "equidistant-180": {},
        "equidistant-200": {"fov_deg": 200.0, "f": 210.0, "cx": 500.2, "cy": 390.7},
        "equisolid-180": {"projection": "equisolid", "f": 250.0, "cx": 509.3, "cy": 386.1},
        "stereographic-190": {"projection": "stereographic", "fov_deg": 190.0, "f": 160.0, "cx": 512.8, "cy": 381.2},
        "orthographic-170": {"projection": "orthographic", "fov_deg": 170.0, "f": 350.0, "cx": 510.1, "cy": 384.9},
        "kannala-brandt-195": {"projection": "kannala-brandt", "fov_deg": 195.0, "f": 225.0, "fy": 227.5,
                               "cx": 508.7, "cy": 385.3, "k1": -0.012, "k2": 0.004, "k3": -0.0011, "k4": 0.00012},
        "ucm-190": {"projection": "ucm", "fov_deg": 190.0, "f": 440.0, "fy": 443.0, "xi": 1.4,
                    "cx": 513.2, "cy": 380.6},
        "eucm-185": {"projection": "eucm", "fov_deg": 185.0, "f": 240.0, "fy": 241.0, "alpha": 0.62, "beta": 1.15,
                     "cx": 511.1, "cy": 384.4},
        "double-sphere-195": {"projection": "double-sphere", "fov_deg": 195.0, "f": 190.0, "fy": 191.5,
                              "xi": -0.18, "alpha": 0.59, "cx": 510.6, "cy": 382.2},
        # 240 degrees (the FOV sweep's lenses, bench/rigs/fisheye-*-240.toml): the 195 / 185 degree lenses'
        # shapes opened up (model domains: double sphere to 253 deg, EUCM to 260 deg), and a Kannala-Brandt
        # lens close to equidistant, as the 220-250 degree lenses on the market are
        "double-sphere-240": {"projection": "double-sphere", "fov_deg": 240.0, "f": 150.0, "fy": 151.2,
                              "xi": -0.18, "alpha": 0.59, "cx": 511.9, "cy": 383.1},
        "eucm-240": {"projection": "eucm", "fov_deg": 240.0, "f": 185.0, "fy": 186.1, "alpha": 0.62, "beta": 1.15,
                     "cx": 510.4, "cy": 384.8},
        "kannala-brandt-240": {"projection": "kannala-brandt", "fov_deg": 240.0, "f": 165.0, "fy": 166.3,
                               "cx": 512.6, "cy": 382.7, "k1": 0.018, "k2": -0.004, "k3": 0.0006, "k4": -0.00004},
    }

    def setup(self) -> None:
        s = self.spec
        proj = self.projection = s["projection"]
        if not 0 < s["fov_deg"] <= MAX_FOV_DEG:
            raise ConfigError(f"fisheye: fov_deg must be in (0, {MAX_FOV_DEG:g}], got {s['fov_deg']}", "fov_deg")
        if s["f"] <= 0 or s["fx"] < 0 or s["fy"] < 0:
            raise ConfigError("fisheye: f must be positive and fx, fy positive or 0 (= f)", "f")
        # record the focal lengths used, so that dataset.json says them
        s["fx"] = s["fx"] or s["f"]
        s["fy"] = s["fy"] or s["f"]
        self.fx, self.fy, self.cx, self.cy = s["fx"], s["fy"], s["cx"], s["cy"]
        self.k = [float(s[f"k{i}"]) for i in range(1, 5)]
        self.xi, self.alpha, self.beta = float(s["xi"]), float(s["alpha"]), float(s["beta"])
        if proj in ("eucm", "double-sphere") and not 0.0 <= self.alpha <= 1.0:
            raise ConfigError(f"fisheye: alpha must be in [0, 1], got {self.alpha}", "alpha")
        if proj == "eucm" and self.beta <= 0:
            raise ConfigError(f"fisheye: beta must be positive, got {self.beta}", "beta")
        if proj == "ucm" and self.xi < 0:
            raise ConfigError(f"fisheye: ucm needs xi >= 0, got {self.xi}", "xi")
        self.theta_max = math.radians(s["fov_deg"]) / 2
        limit = self.theta_domain()
        if self.theta_max > limit + 1e-4:
            raise ConfigError(
                f"fisheye: fov_deg = {s['fov_deg']} exceeds the {proj} projection's domain "
                f"(r = g(theta) increases only up to theta = {math.degrees(limit):.2f} deg: "
                f"fov_deg <= {2 * math.degrees(limit):.2f})", "fov_deg")
        self.theta_max = min(self.theta_max, limit)
        self.r_max = float(self.g(np.array(self.theta_max)))
        if proj == "kannala-brandt":  # as few Newton steps as solve r = theta_d(theta) to 1e-14 everywhere
            r = np.linspace(0.0, self.r_max, 20001)
            for self._kb_iters in range(1, _KB_MAX_NEWTON_ITERS + 1):
                if np.max(np.abs(self.g(self._kb_theta(NP, r)) - r)) <= 1e-14:
                    break
            else:
                raise ConfigError("fisheye: the kannala-brandt inverse does not converge (theta_d nearly flat)")

    @property
    def central(self) -> bool:
        return True

    # -- the projection law r = g(theta) (NumPy; ground truth and domain) ----------
    def g(self, theta: np.ndarray) -> np.ndarray:
        """Normalised image radius ``r`` of rays ``theta`` (radians) off axis."""
        p, s, c = self.projection, np.sin(theta), np.cos(theta)
        if p == "equidistant":
            return theta
        if p == "equisolid":
            return 2.0 * np.sin(theta / 2)
        if p == "stereographic":
            return 2.0 * np.tan(theta / 2)
        if p == "orthographic":
            return s
        if p == "kannala-brandt":
            t2 = theta * theta
            k1, k2, k3, k4 = self.k
            return theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        return s / self._denominator(s, c)

    def _denominator(self, s, c):
        """``sin(theta) / g(theta)`` for the unified family (ucm, eucm, double-sphere)."""
        a, xi = self.alpha, self.xi
        if self.projection == "ucm":
            return c + xi
        if self.projection == "eucm":
            return a * np.sqrt(self.beta * s * s + c * c) + (1 - a) * c
        return a * np.sqrt(1 + 2 * xi * c + xi * xi) + (1 - a) * (xi + c)

    def theta_domain(self, n: int = 200001) -> float:
        """Largest ``theta`` (<= pi) up to which ``g`` is finite, positive and increasing."""
        theta = np.linspace(0.0, math.pi, n)[1:]
        with np.errstate(all="ignore"):
            r = self.g(theta)
            bad = ~np.isfinite(r) | (r <= 0)
            if self.projection in ("ucm", "eucm", "double-sphere"):
                bad |= self._denominator(np.sin(theta), np.cos(theta)) <= 0
            bad[1:] |= np.diff(r) <= 0
        if not bad.any():
            return math.pi
        i = int(np.argmax(bad))
        if i == 0:
            raise ConfigError(f"fisheye: the {self.projection} parameters give no valid field of view")
        return float(theta[i - 1])

    # -- exactly equivalent models ------------------------------------------------
    def equivalent(self) -> dict | None:
        p, fx, fy, c = self.projection, self.fx, self.fy, {"cx": self.cx, "cy": self.cy}

        def f(scale):
            return {"fx": fx * scale, "fy": fy * scale, **c}

        kb = {"kannala-brandt": {**f(1.0), "k1": 0.0, "k2": 0.0, "k3": 0.0, "k4": 0.0}}
        if p == "equidistant":
            return kb
        if p == "kannala-brandt":
            return {"kannala-brandt": {**f(1.0), **{f"k{i + 1}": self.k[i] for i in range(4)}}}
        if p == "equisolid":
            return {"double-sphere": {**f(2.0), "xi": 1.0, "alpha": 1.0}}
        if p == "stereographic":
            return {"ucm": {**f(2.0), "xi": 1.0}, "eucm": {**f(1.0), "alpha": 0.5, "beta": 1.0},
                    "double-sphere": {**f(1.0), "xi": 0.0, "alpha": 0.5}}
        if p == "orthographic":
            return {"eucm": {**f(1.0), "alpha": 1.0, "beta": 1.0},
                    "double-sphere": {**f(1.0), "xi": 0.0, "alpha": 1.0}}
        if p == "ucm":
            a = self.xi / (1 + self.xi)
            return {"ucm": {**f(1.0), "xi": self.xi}, "eucm": {**f(1 - a), "alpha": a, "beta": 1.0},
                    "double-sphere": {**f(1 - a), "xi": 0.0, "alpha": a}}
        a = self.alpha
        if p == "eucm":
            out = {"eucm": {**f(1.0), "alpha": a, "beta": self.beta}}
            if self.beta == 1.0:
                out["double-sphere"] = {**f(1.0), "xi": 0.0, "alpha": a}
                if a < 1:
                    out["ucm"] = {**f(1 / (1 - a)), "xi": a / (1 - a)}
            return out
        out = {"double-sphere": {**f(1.0), "xi": self.xi, "alpha": a}}
        if self.xi == 0.0:
            out["eucm"] = {**f(1.0), "alpha": a, "beta": 1.0}
            if a < 1:
                out["ucm"] = {**f(1 / (1 - a)), "xi": a / (1 - a)}
        return out

    # -- pixel -> ray (shared by NumPy ground truth and the Dr.Jit sensor) ----------
    def trace_components(self, ops, u, v):
        mx, my = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        r2 = mx * mx + my * my
        p = self.projection
        if p in ("equidistant", "kannala-brandt"):
            r = ops.sqrt(r2)
            theta = self._kb_theta(ops, r) if p == "kannala-brandt" else r
            s = ops.select(r > 1e-9, ops.sin(theta) / ops.select(r > 1e-9, r, 1.0), 1.0)
            d = (s * mx, s * my, ops.cos(theta))
        elif p == "equisolid":  # sin(theta/2) = r/2
            s = ops.sqrt(ops.maximum(1.0 - 0.25 * r2, 0.0))
            d = (s * mx, s * my, 1.0 - 0.5 * r2)
        elif p == "stereographic":  # tan(theta/2) = r/2
            w = 1.0 / (1.0 + 0.25 * r2)
            d = (w * mx, w * my, w * (1.0 - 0.25 * r2))
        elif p == "orthographic":
            d = (mx, my, ops.sqrt(ops.maximum(1.0 - r2, 0.0)))
        elif p == "ucm":
            xi = self.xi
            k = (xi + ops.sqrt(ops.maximum(1.0 + (1.0 - xi * xi) * r2, 0.0))) / (1.0 + r2)
            d = (k * mx, k * my, k - xi)
        else:
            a = self.alpha
            b = self.beta if p == "eucm" else 1.0
            mz = (1.0 - b * a * a * r2) / (a * ops.sqrt(ops.maximum(1.0 - (2.0 * a - 1.0) * b * r2, 0.0)) + 1.0 - a)
            if p == "eucm":
                d = (mx, my, mz)
            else:  # the second sphere, then back onto the first one
                xi = self.xi
                k = (mz * xi + ops.sqrt(ops.maximum(mz * mz + (1.0 - xi * xi) * r2, 0.0))) / (mz * mz + r2)
                d = (k * mx, k * my, k * mz - xi)
            n = ops.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            d = (d[0] / n, d[1] / n, d[2] / n)
        zero = 0.0 * u
        return (zero, zero, zero), d, r2 <= self.r_max * self.r_max

    def _kb_theta(self, ops, r):
        """Solve ``theta_d(theta) = r`` on ``[0, theta_max]`` (Newton, a fixed number of steps)."""
        k1, k2, k3, k4 = self.k
        tmax = self.theta_max
        theta = ops.minimum(r * (tmax / self.r_max), tmax)  # the secant through (0, 0), (theta_max, r_max)
        for _ in range(self._kb_iters):
            t2 = theta * theta
            f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - r
            df = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
            theta = ops.minimum(ops.maximum(theta - f / df, 0.0), tmax)
        return theta

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(p, dtype=float)
        rho = np.hypot(p[..., 0], p[..., 1])
        theta = np.arctan2(rho, p[..., 2])
        with np.errstate(all="ignore"):
            g = self.g(np.minimum(theta, self.theta_max))
            k = np.where(rho > 0, g / np.where(rho > 0, rho, 1.0), 0.0)
        q = np.stack([self.cx + self.fx * k * p[..., 0], self.cy + self.fy * k * p[..., 1]], axis=-1)
        valid = (theta <= self.theta_max) & (np.linalg.norm(p, axis=-1) > 0) & self.in_image(q)
        return q, valid
