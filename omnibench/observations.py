"""Observations: what a calibration method is allowed to see.

A method sees only :class:`Observations` (and the priors it declares in
``needs``), never the rig. They come from a dataset folder in one of two
modes (:func:`omnibench.observe.observe` builds them):

- ``points``: the exact ``q_true`` of every visible corner plus Gaussian noise
  of ``sigma_px`` per axis (the classic synthetic protocol);
- ``images``: corners detected by OpenCV on the rendered image, matched to
  target points by nearest ``q_true`` (never by detection order: through a
  mirror the image is reversed).

Where the dataset has Jeng and Tsai's calibration ring on a mirror's rim,
``Observations.rim_ring`` carries its points too (:class:`RimRingObservation`,
seen directly by the camera, not through the mirror; same two modes).

Shapes: ``N`` corners of one view; pixels follow
:mod:`omnibench.conventions` (integer coordinates at pixel centres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
        self.object_points = np.asarray(self.object_points, dtype=float).reshape(-1, 3)
        self.image_points = np.asarray(self.image_points, dtype=float).reshape(-1, 2)
        self.point_ids = np.asarray(self.point_ids, dtype=int).reshape(-1)
        n = len(self.point_ids)
        if self.object_points.shape[0] != n or self.image_points.shape[0] != n:
            raise ValueError("object_points, image_points and point_ids differ in length")

    def __len__(self) -> int:
        return len(self.point_ids)


@dataclass
class RimRingObservation:
    """Jeng and Tsai's calibration ring on the mirror's rim, seen directly by the camera (no reflection).

    object_points: ``(K, 3)`` calibration points in the mirror's base frame
      (origin at the rim circle's centre, z = 0 on the base plane; the
      pattern's design, known beforehand), metres.
    image_points: ``(K, 2)`` their observed pixels (points mode: ``q_true`` plus
      the mode's noise; images mode: detected in the ring image).
    point_ids: ``(K,)`` indices into the ring's marks.
    base_z_m: the base plane's height in the mirror frame (``b + h - c``; from
      the mirror's data, recorded for reference).
    info: how the points were obtained (detection statistics in images mode).
    """

    object_points: np.ndarray
    image_points: np.ndarray
    point_ids: np.ndarray
    marks: int = 16
    base_z_m: float = 0.0
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.object_points = np.asarray(self.object_points, dtype=float).reshape(-1, 3)
        self.image_points = np.asarray(self.image_points, dtype=float).reshape(-1, 2)
        self.point_ids = np.asarray(self.point_ids, dtype=int).reshape(-1)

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
    rim_ring: the calibration ring on a mirror's rim (:class:`RimRingObservation`)
      where the dataset has one, else None; methods that do not use it ignore it.
    """

    image_size: tuple[int, int]
    views: list[ViewObservation]
    target: dict
    mode: str = "points"
    sigma_px: float = 0.0
    priors: dict = field(default_factory=dict)
    dropped: list[tuple[int, str]] = field(default_factory=list)
    rim_ring: RimRingObservation | None = None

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
            rim_ring=self.rim_ring,
        )

    @property
    def view_ids(self) -> list[int]:
        return [v.view for v in self.views]

    @property
    def n_points(self) -> int:
        return sum(len(v) for v in self.views)
