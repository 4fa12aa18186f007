"""Observations: what a calibration method is allowed to see.

A method sees only :class:`Observations` (and the priors it declares in
``needs``), never the rig. They come from a dataset folder in one of two
modes (:func:`omnibench.observe.observe` builds them):

- ``points``: the exact ``q_true`` of every visible corner plus Gaussian noise
  of ``sigma_px`` per axis (the classic synthetic protocol);
- ``images``: corners detected by OpenCV on the rendered image, matched to
  target points by nearest ``q_true`` (never by detection order: through a
  mirror the image is reversed).

Points seen apart from the board views come in named extra blocks,
``Observations.extra`` (name -> :class:`PointBlock`; the names and what each
holds in :data:`BLOCKS`), in the same modes: e.g. Jeng and Tsai's calibration
ring on a mirror's rim, seen directly by the camera, not through the mirror
(``extra["rim_ring"]``). Methods that do not use a block ignore it.

Shapes: ``N`` corners of one view; pixels follow
:mod:`omnibench.conventions` (integer coordinates at pixel centres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _normalise_correspondences(obs) -> None:
    """Make ``obs``'s ``object_points (N, 3)``, ``image_points (N, 2)`` float and ``point_ids (N,)`` int arrays,
    in place; ValueError where their lengths differ."""
    obs.object_points = np.asarray(obs.object_points, dtype=float).reshape(-1, 3)
    obs.image_points = np.asarray(obs.image_points, dtype=float).reshape(-1, 2)
    obs.point_ids = np.asarray(obs.point_ids, dtype=int).reshape(-1)
    n = len(obs.point_ids)
    if obs.object_points.shape[0] != n or obs.image_points.shape[0] != n:
        raise ValueError("object_points, image_points and point_ids differ in length")


@dataclass
class ViewObservation:
    """One view's corner correspondences.

    view: index of the view in the dataset (``dataset.json`` ``views``).
    object_points: ``(N, 3)`` target-frame points, metres (z = 0 for a board).
    image_points: ``(N, 2)`` observed pixels.
    point_ids: ``(N,)`` indices into the target's point list.
    """

    view: int
    object_points: np.ndarray
    image_points: np.ndarray
    point_ids: np.ndarray

    def __post_init__(self):
        _normalise_correspondences(self)

    def __len__(self) -> int:
        return len(self.point_ids)


#: the name of Jeng and Tsai's rim-ring block in ``Observations.extra``
RIM_RING = "rim_ring"

#: the extra blocks there are: name -> what its :class:`PointBlock` holds (frame, ids, ``meta`` keys).
#: A new block: an entry here, and its observation modes in ``omnibench.observe._extra_blocks``.
BLOCKS = {
    RIM_RING: "Jeng and Tsai's calibration ring on the mirror's rim, seen directly by the camera (no "
              "reflection). object_points: in the mirror's base frame (origin at the rim circle's centre, "
              "z along the mirror axis, z = 0 on the base plane; the pattern's design, known beforehand); "
              "point_ids: indices of the ring's marks; meta: marks (the pattern's count of marks), base_z_m "
              "(the base plane's height in the mirror frame, b + h - c; from the mirror's data, for reference)",
}


@dataclass
class PointBlock:
    """Points with known positions in a frame of their own, seen once (not per view): one extra block.

    object_points: ``(K, 3)`` points in the block's frame (see :data:`BLOCKS`), metres.
    image_points: ``(K, 2)`` their observed pixels (points mode: ``q_true``
      plus the mode's noise; images mode: detected).
    point_ids: ``(K,)`` indices into the block's point list.
    meta: the block's design, known beforehand (keys per block in :data:`BLOCKS`).
    info: how the points were obtained (detection statistics in images mode).
    """

    object_points: np.ndarray
    image_points: np.ndarray
    point_ids: np.ndarray
    meta: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        _normalise_correspondences(self)

    def __len__(self) -> int:
        return len(self.point_ids)


@dataclass
class Observations:
    """All the views a method calibrates from (or is evaluated on).

    image_size: ``(width, height)`` in pixels.
    target: the dataset's target block without ``points`` (kind,
      inner_corners, square_m).
    mode: ``"points"`` or ``"images"``; sigma_px: the noise added in points
      mode (0 in images mode).
    priors: the declared prior knowledge available (name -> value); a method
      may read only the keys it lists in ``needs``.
    dropped: ``[(view, reason)]`` views that produced no observation
      (e.g. the detector found no board).
    extra: the extra blocks the dataset has, name -> :class:`PointBlock`
      (names in :data:`BLOCKS`; none: empty); methods that do not use one ignore it.
    """

    image_size: tuple[int, int]
    views: list[ViewObservation]
    target: dict
    mode: str = "points"
    sigma_px: float = 0.0
    priors: dict = field(default_factory=dict)
    dropped: list[tuple[int, str]] = field(default_factory=list)
    extra: dict[str, PointBlock] = field(default_factory=dict)

    def __post_init__(self):
        unknown = sorted(set(self.extra) - set(BLOCKS))
        if unknown:
            raise ValueError(f"unknown observation block {unknown[0]!r}; valid: {', '.join(sorted(BLOCKS))}")

    def subset(self, view_ids) -> "Observations":
        """The observations of the given dataset view indices, in that order."""
        by_id = {v.view: v for v in self.views}
        return Observations(
            image_size=self.image_size,
            views=[by_id[i] for i in view_ids if i in by_id],
            target=self.target,
            mode=self.mode,
            sigma_px=self.sigma_px,
            priors=self.priors,
            dropped=[d for d in self.dropped if d[0] in set(view_ids)],
            extra=dict(self.extra),  # its own dict: adding a block to one does not add it to the other
        )

    @property
    def view_ids(self) -> list[int]:
        return [v.view for v in self.views]

    @property
    def n_points(self) -> int:
        return sum(len(v) for v in self.views)
