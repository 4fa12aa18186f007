"""Dual-fisheye rig: two back-to-back fisheye lenses imaging side by side on one sensor.

The 360-degree camera of Caron's extension (Ricoh Theta, Insta360 style):
lens 0 images on the left half of the sensor (``u < width / 2``), lens 1 on
the right half. Each lens is an ideal fisheye (:mod:`.fisheye`: any of its
projections, with its own ``f``, principal point, field of view and
parameters); ``lens1.cx`` is in full-image pixels.

Rig frame = lens 0's camera frame (x right, y down, z forward). Lens 1's
camera frame is ``p_0 = R(rotation) p_1 + translation``; the default, a turn
of 180 degrees about y with lens 1's centre 20 mm behind lens 0's, is the
usual back-to-back build. With ``translation = 0`` every ray passes through
the origin and the rig is central; otherwise it is not (the two lenses see
from different points), and no single-camera model describes it.

Lenses of more than 180 degrees overlap. A point seen by both has two
images, but a dataset holds one pixel per point: :meth:`project` calls a
point valid only where exactly one lens sees it, so boards are posed in one
lens's field alone. Likewise :meth:`valid_region` (the pixels poses aim at
and metrics sample) keeps only the pixels whose rays no other lens can see
at 5 cm or more: those more than ``fov_other / 2 + 5`` degrees from the
other lens's axis (the image itself shows the overlap).
"""

from __future__ import annotations

import math

import numpy as np

from omnibench.conventions import rotvec_to_matrix
from omnibench.errors import ConfigError
from omnibench.spec import Field

from . import RIGS
from .base import Rig
from .fisheye import FisheyeRig

_BASELINE_MARGIN_DEG = 5.0


def lens_fields(cx: float, cy: float) -> dict:
    """One lens: the fisheye rig's fields without the image size, with 195-degree defaults."""
    out = {k: v for k, v in FisheyeRig.fields.items() if k not in ("width", "height")}
    out["f"] = Field(290.0, out["f"].doc, "px", minimum=0.0, exclusive=True)
    out["fov_deg"] = Field(195.0, out["fov_deg"].doc, "deg")
    out["cx"] = Field(cx, "principal point u, full-image pixels (OpenCV pixel centres)", "px")
    out["cy"] = Field(cy, "principal point v", "px")
    return out


@RIGS.register("dual-fisheye")
class DualFisheyeRig(Rig):
    kind = "dual-fisheye"
    description = "two back-to-back fisheyes side by side on one sensor (360 degrees); central only without baseline"
    fields = {
        "width": Field(2048, "image width: lens 0 on the left half, lens 1 on the right", "px", minimum=1),
        "height": Field(1024, "image height", "px", minimum=1),
        "lens0": lens_fields(511.5, 511.5),
        "lens1": lens_fields(1535.5, 511.5),
        "rotation": Field([0.0, math.pi, 0.0], "lens 1's camera frame in lens 0's: rotation vector of R in "
                          "p_0 = R p_1 + translation", "rad"),
        "translation": Field([0.0, 0.0, -0.02], "lens 1's centre in lens 0's camera frame", "m"),
    }
    examples = {
        "back-to-back": {},
        "central-misaligned": {"translation": [0.0, 0.0, 0.0], "rotation": [0.01, 3.13, -0.004],
                               "lens1": {"projection": "equisolid", "f": 165.0, "cx": 1540.2, "cy": 509.7}},
        "offset": {"width": 1600, "height": 800, "translation": [0.003, -0.002, -0.025],
                   "lens0": {"f": 225.0, "cx": 401.3, "cy": 398.2, "fov_deg": 190.0},
                   "lens1": {"projection": "kannala-brandt", "f": 222.0, "cx": 1199.1, "cy": 401.7,
                             "fov_deg": 200.0, "k1": 0.01, "k2": -0.002}},
    }

    def setup(self) -> None:
        s = self.spec
        self.half = s["width"] // 2
        if s["width"] % 2:
            raise ConfigError("dual-fisheye: width must be even (two halves)", "width")
        self.lenses = []
        for k, shift in ((0, 0.0), (1, float(self.half))):
            lens = dict(s[f"lens{k}"])
            lens["cx"] -= shift  # in the lens's own half
            self.lenses.append(FisheyeRig({**lens, "width": self.half, "height": s["height"]},
                                          f"dual-fisheye lens{k}"))
            s[f"lens{k}"]["fx"], s[f"lens{k}"]["fy"] = self.lenses[k].fx, self.lenses[k].fy  # recorded as used
        self.R = rotvec_to_matrix(s["rotation"])  # R_0_1
        self.t = np.array(s["translation"], dtype=float)
        self._R = [[float(x) for x in row] for row in self.R]
        self._t = [float(x) for x in self.t]

    @property
    def central(self) -> bool:
        return not any(self.spec["translation"])

    # -- pixel -> ray (shared by NumPy ground truth and the Dr.Jit sensor) ----------
    def trace_components(self, ops, u, v):
        left = u < self.half - 0.5
        o0, d0, ok0 = self.lenses[0].trace_components(ops, u, v)
        _, d1, ok1 = self.lenses[1].trace_components(ops, u - self.half, v)
        R, t = self._R, self._t
        d1 = tuple(R[i][0] * d1[0] + R[i][1] * d1[1] + R[i][2] * d1[2] for i in range(3))
        zero = o0[0]
        o = tuple(ops.select(left, zero, zero + t[i]) for i in range(3))
        d = tuple(ops.select(left, d0[i], d1[i]) for i in range(3))
        return o, d, ops.select(left, ok0, ok1)

    def view_regions(self, step: int = 8) -> list[np.ndarray]:
        """:meth:`valid_region` split by lens (the pose sampler aims views at each in turn)."""
        q = self.valid_region(step)
        left = q[:, 0] < self.half - 0.5
        return [q[left], q[~left]]

    @property
    def blind_point(self) -> np.ndarray:
        """A rig-frame point neither lens sees: half-way between their centres (behind both)."""
        return 0.5 * self.t

    # -- point -> pixel ------------------------------------------------------------------
    def _per_lens(self, p: np.ndarray):
        q0, ok0 = self.lenses[0].project(p)
        q1, ok1 = self.lenses[1].project((p - self.t) @ self.R)  # R^T (p - t), row vectors
        return q0, ok0, q1 + [self.half, 0.0], ok1

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(p, dtype=float)
        q0, ok0, q1, ok1 = self._per_lens(p)
        q = np.where(ok0[..., None], q0, q1)
        return q, ok0 ^ ok1  # seen by exactly one lens

    def valid_region(self, step: int = 8) -> np.ndarray:
        """Valid pixels whose rays the other lens does not see: more than ``fov_other / 2 + 5``
        degrees from its axis (5 degrees for the baseline, at 5 cm and more)."""
        q = super().valid_region(step)
        left = q[:, 0] < self.half - 0.5
        _, d, _ = self.trace(q)
        to_axis1 = np.degrees(np.arccos(np.clip(d @ self.R[:, 2], -1, 1)))
        to_axis0 = np.degrees(np.arccos(np.clip(d[:, 2], -1, 1)))
        fov0, fov1 = (self.spec[f"lens{k}"]["fov_deg"] for k in range(2))
        own = np.where(left, to_axis1 > fov1 / 2 + _BASELINE_MARGIN_DEG, to_axis0 > fov0 / 2 + _BASELINE_MARGIN_DEG)
        return q[own]
