"""Jeng and Tsai's pseudo scene (2008, sec. 5.1, Fig. 9): a tiled ground and an L-shaped wall.

Rig frame = mirror frame (z up, from the camera towards the mirror; see
``renderers/rigs/hypercatadioptric.py``). The paper's scene, with what it
leaves open chosen here:

- **Ground**: a ``20 x 20 m`` square of ``1 m`` tiles (a checkerboard),
  horizontal, its centre ``2 m`` below the mirror's origin (the inner focus),
  ``z = -2``.
- **Wall**: L-shaped, ``1 m`` high, two ``2.8 m`` panels at right angles,
  standing on the ground. The paper says only "near the centre". Here it
  stands in two of the four side-view planes (the vertical planes ``sqrt(2) m``
  from the mirror axis facing azimuths 3/4 pi and 5/4 pi, the views spanning
  0.5-1.0 pi and 1.0-1.5 pi of Fig. 13(b, c, e, f)): the four planes form a
  square of ``2 sqrt(2) = 2.83 m`` sides, which the 2.8 m panels nearly fill;
  the corner is at ``(-2, 0)``. A wall in a view plane unwarps without any
  projection of its own: a perfect calibration shows its vertical lines
  exactly vertical and straight.
- **Texture**: the wall is light with dark vertical lines every ``0.4 m``
  (its ends and corner included), vertical 3D lines whose straightness the
  unwarping step measures, and one horizontal line at half height.
- **Sky**: rays that meet nothing see a constant grey.

Every surface is a textured ``area`` emitter on a black BSDF (as the boards of
:mod:`omnibench.renderers.scene`): a pixel is the texture's radiance averaged
over its footprint, noise-free up to the antialiasing at ``spp`` samples.
Textures are sampled ``nearest``: tile and line edges stay sharp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mirror_mesh import BLACK
from .mitsuba_env import mitsuba
from .sensor import ensure_registered, register_rig, release_rig


@dataclass(frozen=True)
class PseudoScene:
    """The scene's dimensions (metres) and shades (linear radiance, 0..1)."""

    ground_size_m: float = 20.0
    tile_m: float = 1.0
    ground_depth_m: float = 2.0  # the ground's distance below the mirror frame's origin
    wall_height_m: float = 1.0
    wall_side_m: float = 2.8
    wall_corner_xy: tuple[float, float] = (-2.0, 0.0)
    wall_arms_deg: tuple[float, float] = (45.0, -45.0)  # directions of the two panels from the corner
    line_spacing_m: float = 0.4
    line_width_m: float = 0.04
    tile_shades: tuple[float, float] = (0.15, 0.8)
    wall_shade: float = 0.95
    line_shade: float = 0.05
    sky_shade: float = 0.35

    @property
    def ground_z(self) -> float:
        return -self.ground_depth_m

    def panels(self) -> list[dict]:
        """The wall's panels: ``{"origin" (3,), "along" (3,) unit, "normal" (3,) unit towards the axis}``."""
        c = np.array([*self.wall_corner_xy, self.ground_z])
        out = []
        for deg in self.wall_arms_deg:
            a = np.radians(deg)
            along = np.array([np.cos(a), np.sin(a), 0.0])
            normal = np.cross([0.0, 0.0, 1.0], along)
            mid = c + 0.5 * self.wall_side_m * along
            if normal[:2] @ mid[:2] > 0:  # face the mirror axis
                normal = -normal
            out.append({"origin": c, "along": along, "normal": normal})
        return out

    def vertical_lines(self) -> np.ndarray:
        """The wall's vertical lines ``(L, 2, 3)``: bottom and top end points, rig frame.

        Every ``line_spacing_m`` along each panel from the corner, the far end
        included; the corner once.
        """
        n = int(round(self.wall_side_m / self.line_spacing_m))
        s = np.linspace(0.0, self.wall_side_m, n + 1)
        lines = []
        for k, p in enumerate(self.panels()):
            for sk in s[(1 if k else 0):]:
                b = p["origin"] + sk * p["along"]
                lines.append([b, b + [0.0, 0.0, self.wall_height_m]])
        return np.asarray(lines)

    # -- textures ------------------------------------------------------------------
    def ground_texture(self, px_per_tile: int = 16) -> np.ndarray:
        n = int(round(self.ground_size_m / self.tile_m))
        ij = np.add.outer(np.arange(n), np.arange(n)) % 2
        lo, hi = self.tile_shades
        tex = np.where(ij == 0, lo, hi).astype(np.float32)
        return np.kron(tex, np.ones((px_per_tile, px_per_tile), dtype=np.float32))

    def wall_texture(self, px_per_m: int = 200) -> np.ndarray:
        """Rows along the height (row 0 at the panel's local y = -1, the ground), columns along the panel."""
        w, h = int(round(self.wall_side_m * px_per_m)), int(round(self.wall_height_m * px_per_m))
        x = (np.arange(w) + 0.5) / px_per_m
        y = (np.arange(h) + 0.5) / px_per_m
        tex = np.full((h, w), self.wall_shade, dtype=np.float32)
        half = 0.5 * self.line_width_m
        k = np.round(x / self.line_spacing_m) * self.line_spacing_m
        tex[:, np.abs(x - k) <= half] = self.line_shade
        tex[np.abs(y - 0.5 * self.wall_height_m) <= half, :] = self.line_shade
        return tex


def _emitter(mi, tex: np.ndarray, to_world: np.ndarray) -> dict:
    return {"type": "rectangle", "to_world": mi.ScalarTransform4f(to_world), "bsdf": BLACK,
            "emitter": {"type": "area", "radiance": {"type": "bitmap", "bitmap": mi.Bitmap(tex[..., None]),
                                                     "raw": True, "filter_type": "nearest",
                                                     "wrap_mode": "clamp"}}}


def _rectangle_T(centre, x_half, y_half) -> np.ndarray:
    """Mitsuba's rectangle (``[-1, 1]^2``, normal +z) to a rectangle with half-axes ``x_half, y_half``.

    The normal is ``x_half x y_half``, normalised.
    """
    n = np.cross(x_half, y_half)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x_half, y_half, n / np.linalg.norm(n), centre
    return T


def scene_dict(rig, scene: PseudoScene, spp: int, rig_id: int) -> dict:
    """The Mitsuba scene: the rig's exact sensor (``omnibench_rig``), its film size, the pseudo scene."""
    mi = mitsuba()
    g = 0.5 * scene.ground_size_m
    shapes = {"ground": _emitter(mi, scene.ground_texture(),
                                 _rectangle_T([0.0, 0.0, scene.ground_z], [g, 0.0, 0.0], [0.0, g, 0.0]))}
    for k, p in enumerate(scene.panels()):
        centre = p["origin"] + 0.5 * scene.wall_side_m * p["along"] + [0.0, 0.0, 0.5 * scene.wall_height_m]
        x_half = 0.5 * scene.wall_side_m * p["along"]
        y_half = np.array([0.0, 0.0, 0.5 * scene.wall_height_m])
        if np.cross(x_half, y_half) @ p["normal"] < 0:  # emit towards the mirror
            x_half = -x_half  # the texture is symmetric along the panel
        shapes[f"wall_{k}"] = _emitter(mi, scene.wall_texture(), _rectangle_T(centre, x_half, y_half))
    shapes["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": scene.sky_shade}}
    return {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 1},
        "sensor": {"type": "omnibench_rig", "rig_id": rig_id,
                   "film": {"type": "hdrfilm", "width": rig.width, "height": rig.height,
                            "pixel_format": "luminance", "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": spp}},
        **shapes,
    }


def render_pseudo_scene(rig, scene: PseudoScene | None = None, spp: int = 16, seed: int = 0) -> np.ndarray:
    """Linear radiance image ``(H, W)`` float32 of the pseudo scene seen through ``rig`` (exact sensor).

    Pixels that see no ray (outside the mirror) are 0.
    """
    mi = mitsuba()
    ensure_registered()
    rid = register_rig(rig)
    try:
        sc = mi.load_dict(scene_dict(rig, scene or PseudoScene(), spp, rid))
        img = mi.render(sc, seed=seed, spp=spp)
        return np.array(img, dtype=np.float32)[..., 0]
    finally:
        release_rig(rid)


__all__ = ["PseudoScene", "render_pseudo_scene", "scene_dict"]
