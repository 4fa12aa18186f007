"""Mitsuba scenes of calibration targets seen by a rig.

World frame = rig frame. The board is a textured ``area`` emitter (a
``rectangle`` whose radiance is the printed pattern) on a black BSDF: with
nothing else in the scene, a pixel's value is the pattern's radiance averaged
over the pixel's area (box filter), so 16 samples per pixel give antialiased,
noise-free edges. Everything else is black.

A rig in mesh mode (``rig.parts``, see :mod:`omnibench.renderers.mirror_mesh`)
brings its mirror, rim, mount and camera body and a stock Mitsuba sensor
(``rig.stock_sensor``); the path integrator then follows up to two bounces
(``max_depth`` 3), still noise-free: the mirror is specular and every other
surface is self-lit on a black BSDF.
"""

from __future__ import annotations

import tempfile

import numpy as np

from omnibench.conventions import make_T

from .mirror_mesh import BLACK, SCENE_UNITS_PER_M
from .mitsuba_env import mitsuba
from .sensor import ensure_registered, register_rig, release_rig


def board_to_world(target, T_rig_target: np.ndarray) -> np.ndarray:
    """4x4 map from Mitsuba's rectangle ([-1, 1]^2, normal +z) to the rig frame (a one-panel target).

    Bitmap row 0 lies at rectangle y = -1 and column 0 at x = -1, so the
    rectangle's local (x, y) is the target frame scaled about the board centre.
    """
    return np.asarray(T_rig_target, dtype=float) @ target.panels(1)[0][0]


def _up_from_y(up) -> np.ndarray:
    """A rotation (4x4) taking +y (the environment map's up) to ``up``."""
    y, u = np.array([0.0, 1.0, 0.0]), np.asarray(up, dtype=float) / np.linalg.norm(up)
    axis, c = np.cross(y, u), float(y @ u)
    if np.linalg.norm(axis) < 1e-12:
        return np.eye(4) if c > 0 else np.diag([1.0, -1.0, -1.0, 1.0])
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return make_T(np.eye(3) + K + K @ K / (1 + c), [0.0, 0.0, 0.0])


#: Mitsuba's pixel samplers a render may use (``[suite] sampler``)
SAMPLERS = ("independent", "stratified")


def _panel_name(k: int) -> str:
    return "board" if k == 0 else f"board_{k}"


class TargetScene:
    """One rig and one target; :meth:`render` gives the image of one pose."""

    def __init__(self, rig, target, spp: int = 16, px_per_square: int = 64, sensor: dict | None = None,
                 environment: np.ndarray | None = None, sampler: str = "independent"):
        """``sensor``: a Mitsuba sensor dict to use instead of the rig's own (e.g. a stock
        ``perspective`` one, for timing comparisons); it gets the rig's film and sampler.
        ``environment``: an equirectangular radiance map ``(h, w)`` that rays missing
        everything see (:func:`omnibench.renderers.realism.room_environment`); default black.
        ``sampler``: Mitsuba's ``independent`` (random sample positions) or ``stratified`` (a jittered
        grid of ``sqrt(spp)`` x ``sqrt(spp)``: edge pixels far less noisy at the same spp)."""
        if sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {sampler!r}; valid: {', '.join(SAMPLERS)}")
        self.sampler = sampler
        self.mi = mi = mitsuba()
        ensure_registered()
        self.rig, self.target, self.spp = rig, target, spp
        self._rid = register_rig(rig)
        panels = target.panels(px_per_square)
        self._panel_T = [S for S, _ in panels]
        parts = getattr(rig, "parts", None)
        extra, max_depth, self.scale = {}, 1, 1.0
        with tempfile.TemporaryDirectory(prefix="omnibench-mesh-") as folder:
            if parts is not None:
                self.scale = SCENE_UNITS_PER_M
                sensor = sensor or rig.stock_sensor(mi, self.scale)
                extra, max_depth = parts.scene_shapes(mi, folder, self.scale), 3
            if environment is not None:
                rgb = np.repeat(np.asarray(environment, dtype=np.float32)[..., None], 3, axis=-1)
                extra["environment"] = {"type": "envmap", "bitmap": mi.Bitmap(rgb),
                                        "to_world": mi.ScalarTransform4f(_up_from_y(rig.up))}
            sensor = dict(sensor) if sensor else {"type": "omnibench_rig", "rig_id": self._rid}
            for k, (_, tex) in enumerate(panels):
                extra[_panel_name(k)] = self._panel(tex)
            self._scene = self._load(sensor, extra, max_depth)
        self._params = mi.traverse(self._scene)
        self._keys = [next(k for k in self._params.keys()
                           if k.endswith("to_world") and k.split(".")[0] == _panel_name(i))
                      for i in range(len(panels))]

    def _panel(self, tex: np.ndarray) -> dict:
        """A printed rectangle: its pattern as the radiance of an area emitter, on a black BSDF."""
        mi = self.mi
        return {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f(np.eye(4)),
            "bsdf": BLACK,
            "emitter": {
                "type": "area",
                "radiance": {
                    "type": "bitmap",
                    "bitmap": mi.Bitmap(tex[..., None]),
                    "raw": True,
                    "filter_type": "bilinear",
                    "wrap_mode": "clamp",
                },
            },
        }

    def _load(self, sensor, extra, max_depth):
        mi, rig, spp = self.mi, self.rig, self.spp
        return mi.load_dict(
            {
                "type": "scene",
                "integrator": {"type": "path", "max_depth": max_depth},
                "sensor": {
                    **sensor,
                    "film": {
                        "type": "hdrfilm",
                        "width": rig.width,
                        "height": rig.height,
                        "pixel_format": "luminance",
                        "rfilter": {"type": "box"},
                    },
                    "sampler": {"type": self.sampler, "sample_count": spp},
                },
                **extra,
            }
        )

    def render(self, T_rig_target: np.ndarray, seed: int = 0) -> np.ndarray:
        """Linear radiance image ``(H, W)`` float32 of the board at ``T_rig_target``."""
        mi = self.mi
        S = np.diag([self.scale] * 3 + [1.0]) @ np.asarray(T_rig_target, dtype=float)
        for key, P in zip(self._keys, self._panel_T):
            self._params[key] = mi.Transform4f(S @ P)
        self._params.update()
        img = mi.render(self._scene, seed=seed, spp=self.spp)
        return np.array(img, dtype=np.float32)[..., 0]

    def render_empty(self, seed: int = 0, dark: tuple[str, ...] = ()) -> np.ndarray:
        """Linear radiance image ``(H, W)`` of the scene with the target's pattern dark (not seen).

        ``dark``: more self-lit parts to turn off (e.g. ``"rim"``, the rim band a ring covers).
        """
        keys = [k.split(".")[0] + ".emitter.radiance.data" for k in self._keys]
        keys += [f"{name}.emitter.radiance.value" for name in dark if f"{name}.emitter.radiance.value" in self._params]
        saved = {k: (type(self._params[k]), np.array(self._params[k])) for k in keys}
        for k, (kind, v) in saved.items():
            self._params[k] = kind(np.zeros_like(v))
        self._params.update()
        try:
            img = self.mi.render(self._scene, seed=seed, spp=self.spp)
        finally:
            for k, (kind, v) in saved.items():
                self._params[k] = kind(v)
            self._params.update()
        return np.array(img, dtype=np.float32)[..., 0]

    def close(self) -> None:
        release_rig(self._rid)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def composite_ring(rig, img: np.ndarray, samples: int = 4) -> np.ndarray:
    """``img`` with the rig's paper ring (``rig.ring_radiance``) drawn where the camera sees it directly.

    Each pixel is a box filter over ``samples x samples`` stratified points
    (16 by default, as the 16 spp renders). In analytic mode the render holds
    only what the mirror reflects (rays that miss it weigh 0), so the ring's
    share adds to it. In mesh mode the ring covers the rim band (render it
    dark: ``TargetScene.render_empty(dark=("rim",))``), so pixels that see
    the mirror add the ring's share too; elsewhere the ring covers the mount
    the render saw, and the render keeps only its uncovered share.
    """
    H, W = img.shape
    offs = (np.arange(samples) + 0.5) / samples - 0.5
    out = np.asarray(img, dtype=np.float64).copy()
    mesh = getattr(rig, "parts", None) is not None
    g = rig.ring
    # only pixels near the ring's image can see it: the bounding box of its outer circle's image
    phi = np.linspace(0, 2 * np.pi, 721)
    r_out = rig.rim + g["width"]
    P = np.stack([r_out * np.cos(phi), r_out * np.sin(phi), np.full_like(phi, rig.base_z)], -1)
    pc = (P - rig.C) @ rig.R
    if np.any(pc[:, 2] <= 0):
        u0, u1, v0, v1 = 0, W, 0, H
    else:
        qo = np.stack([rig.fx * pc[:, 0] / pc[:, 2] + rig.cx, rig.fy * pc[:, 1] / pc[:, 2] + rig.cy], -1)
        u0, v0 = (max(0, int(np.floor(x)) - 2) for x in qo.min(axis=0))
        u1, v1 = min(W, int(np.ceil(qo[:, 0].max())) + 3), min(H, int(np.ceil(qo[:, 1].max())) + 3)
    if u1 <= u0 or v1 <= v0:
        return out.astype(np.float32)
    import cv2

    vv, uu = np.mgrid[v0:v1, u0:u1]
    # supersample only pixels within 2 px of a pixel centre that sees the ring (its parts are wider than that)
    centre = np.isfinite(rig.ring_radiance(np.stack([uu.ravel(), vv.ravel()], -1))).reshape(uu.shape)
    near = cv2.dilate(centre.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    uu, vv = uu[near], vv[near]
    acc = np.zeros(uu.shape)
    cover = np.zeros(uu.shape)
    mirror = np.zeros(uu.shape, dtype=bool)
    for dv in offs:
        for du in offs:
            qs = np.stack([uu + du, vv + dv], -1)
            L = rig.ring_radiance(qs)
            hit = np.isfinite(L)
            acc += np.where(hit, L, 0.0)
            cover += hit
            if mesh:
                mirror |= rig.sees_mirror(qs)
    n = samples * samples
    patch = out[vv, uu]
    out[vv, uu] = (np.where(mirror, patch, patch * (1.0 - cover / n)) if mesh else patch) + acc / n
    return out.astype(np.float32)


def to_uint8(img: np.ndarray) -> np.ndarray:
    """Linear radiance in [0, 1] to 8-bit grey (no gamma: edges stay where they are)."""
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
