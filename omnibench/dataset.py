"""The dataset folder format, ``omnibench.dataset/1``.

A dataset folder holds::

    DIR/images/0000.png ...     8-bit grey renders (linear radiance x 255)
    DIR/dataset.json

``dataset.json``::

    {"schema": "omnibench.dataset/1",
     "rig": {...the [rig] table, defaults filled, sub-tables as objects...},
     "central": true,
     "image_size": [w, h],
     "target": {"kind": "chessboard", "inner_corners": [c, r], "square_m": s,
                "border_squares": b, "points": [[x, y, 0], ...]},
     "render": {"spp": 16, "seed": S, "variant": "llvm_ad_rgb", "pose": {...},
                "partial_views": [k, ...]},
     "views": [{"image": "images/0000.png", "T_rig_target": 4x4 list,
                "q_true": [[u, v] or null per target point]}],
     "equivalent": {"ucm": {"xi": .., "fx": .., "fy": .., "cx": .., "cy": ..}},
     "caustic": {"axis": "z", "axial_m": [z0, z1], "radial_max_m": .., ...},
     "priors": {"mirror_shape": {...}},
     "rim_ring": {"marks": 16, "radius_m": m, "base_z_m": d, "points": [[x, y, 0], ...],
                  "q_true": [[u, v] or null per point], "image": "ring.png", ...}}

``rim_ring`` (hypercatadioptric rigs with a ``[ring]``; absent elsewhere and
in older datasets) is Jeng and Tsai's calibration ring on the mirror's rim:
its calibration points in the mirror's base frame (origin at the rim circle's
centre, which is ``base_z_m`` up the mirror frame's axis) and their true
pixels, seen directly by the camera (no reflection), ``null`` where hidden.

``render.partial_views`` (only where the pose table's ``partial_share`` is
above 0) lists the views whose board is partly hidden: past the image's edge,
the mirror's rim, the camera body or the lens's field of view; their hidden
points are ``null`` in ``q_true``.

``caustic`` appears for non-central rigs (``"central": false``) instead of
``equivalent``: the spread of the rays' closest points to the rig frame's z
axis (see :func:`omnibench.renderers.truth.caustic_extent`).

``priors`` holds what a real user of the rig knows beforehand (the
manufacturer's mirror data, say); methods may read only the priors they
declare in ``needs``.

A dataset of real images (``omnibench ingest``) has ``"real": true``, no
``q_true`` and no ``T_rig_target``; its views carry ``q_obs`` instead (observed
corners, one ``[u, v]`` or ``null`` per target point, from a toolbox corner
file or omnibench's detector) and its ``rig`` is a description
(``{"kind": "real", "camera": ...}``). Synthetic datasets may carry ``q_obs``
too.

``T_rig_target`` maps target coordinates to rig coordinates
(``p_rig = R p_target + t``). ``q_true`` comes from the rig's exact
``project``, never from a detector; ``null`` where the corner is not seen.
``equivalent`` appears only where an exact equivalent model exists. Pixels,
frames and units follow :mod:`omnibench.conventions`. A view's ``image`` may
be absent when the dataset was made for ``points`` observations only.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError

SCHEMA = "omnibench.dataset/1"


@dataclass
class View:
    index: int
    image: str | None
    T_rig_target: np.ndarray | None  # None for real images
    q_true: np.ndarray  # (N, 2), NaN where not seen (all NaN for real images)
    q_obs: np.ndarray | None = None  # (N, 2) stored observed corners, NaN where not seen

    @property
    def visible(self) -> np.ndarray:
        return np.all(np.isfinite(self.q_true), axis=-1)


@dataclass
class Dataset:
    root: Path
    meta: dict
    views: list[View]

    @property
    def real(self) -> bool:
        return bool(self.meta.get("real", False))

    @property
    def rig(self) -> dict:
        return self.meta["rig"]

    @property
    def image_size(self) -> tuple[int, int]:
        w, h = self.meta["image_size"]
        return int(w), int(h)

    @property
    def target(self) -> dict:
        return {k: v for k, v in self.meta["target"].items() if k != "points"}

    @property
    def points(self) -> np.ndarray:
        return np.asarray(self.meta["target"]["points"], dtype=float)

    @property
    def equivalent(self) -> dict:
        return self.meta.get("equivalent", {})

    @property
    def rim_ring(self) -> dict | None:
        """The ``rim_ring`` block with ``points (K, 3)`` and ``q_true (K, 2)`` (NaN: hidden) as arrays, or None."""
        ring = self.meta.get("rim_ring")
        if not ring:
            return None
        return {**ring, "points": np.asarray(ring["points"], dtype=float).reshape(-1, 3),
                "q_true": _q_from_json(ring["q_true"])}

    def image_path(self, view: View) -> Path:
        if view.image is None:
            raise ConfigError(f"{self.root}: view {view.index} has no image (points-only dataset)")
        return self.root / view.image


def _q_to_json(q: np.ndarray, valid: np.ndarray) -> list:
    return [[float(x), float(y)] if ok else None for (x, y), ok in zip(q, valid)]


def _q_from_json(q: list) -> np.ndarray:
    return np.array([[np.nan, np.nan] if x is None else x for x in q], dtype=float).reshape(-1, 2)



def write_dataset(root, *, rig: dict, central: bool, image_size, target: dict, render: dict,
                  views: list[dict], equivalent: dict | None, priors: dict | None = None,
                  caustic: dict | None = None, rim_ring: dict | None = None) -> Path:
    """Write ``dataset.json`` atomically (images are written by the caller first).

    ``views``: dicts with ``image`` (relative path or None), ``T_rig_target``
    (4x4) and ``q`` ``(N, 2)`` plus ``valid`` ``(N,)``.
    """
    root = Path(root)
    doc = {
        "schema": SCHEMA,
        "rig": rig,
        "central": bool(central),
        "image_size": [int(image_size[0]), int(image_size[1])],
        "target": target,
        "render": render,
        "views": [
            {
                **({"image": v["image"]} if v.get("image") else {}),
                "T_rig_target": np.asarray(v["T_rig_target"], dtype=float).tolist(),
                "q_true": _q_to_json(np.asarray(v["q"]), np.asarray(v["valid"])),
            }
            for v in views
        ],
    }
    if equivalent:
        doc["equivalent"] = equivalent
    if caustic:
        doc["caustic"] = caustic
    if priors:
        doc["priors"] = priors
    if rim_ring:
        doc["rim_ring"] = rim_ring
    tmp = root / "dataset.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, root / "dataset.json")
    return root / "dataset.json"


def load_dataset(root) -> Dataset:
    """Read and check a dataset folder; errors name the file and the field."""
    root = Path(root)
    path = root / "dataset.json"
    if not path.is_file():
        raise ConfigError(f"{root}: no dataset.json (not an omnibench dataset folder)")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}:{e.lineno}: malformed JSON: {e.msg}") from None
    if meta.get("schema") != SCHEMA:
        raise ConfigError(f"{path}: schema {meta.get('schema')!r}, expected {SCHEMA!r}")
    for key in ("rig", "image_size", "target", "views"):
        if key not in meta:
            raise ConfigError(f"{path}: missing field {key!r}")
    n = len(meta["target"].get("points", []))
    if n == 0:
        raise ConfigError(f"{path}: target.points is empty")

    def corners(v, key, i):
        q = v.get(key)
        if q is None:
            return None
        if len(q) != n:
            raise ConfigError(f"{path}: views[{i}].{key} has {len(q)} entries, target has {n} points")
        try:
            return np.array([[np.nan, np.nan] if x is None else x for x in q], dtype=float).reshape(n, 2)
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: views[{i}].{key} must hold [u, v] pairs or null") from None

    ring = meta.get("rim_ring")
    if ring and len(ring.get("q_true", [])) != len(ring.get("points", [])):
        raise ConfigError(f"{path}: rim_ring.q_true has {len(ring.get('q_true', []))} entries, "
                          f"rim_ring.points {len(ring.get('points', []))}")
    views = []
    for i, v in enumerate(meta["views"]):
        q_true = corners(v, "q_true", i)
        q_obs = corners(v, "q_obs", i)
        if q_true is None and q_obs is None and not v.get("image"):
            raise ConfigError(f"{path}: views[{i}] has no image, no q_true and no q_obs")
        T = v.get("T_rig_target")
        views.append(View(i, v.get("image"), None if T is None else np.asarray(T, dtype=float),
                          np.full((n, 2), np.nan) if q_true is None else q_true, q_obs))
    return Dataset(root, meta, views)
