"""The detector registry: one detector per target kind (``renderers/targets.py`` ``KINDS``).

A detector is a function ``detect(gray, target, real) -> (N, 2) | None``:

- ``gray``: the image, ``(H, W)`` 8-bit grey;
- ``target``: the dataset's ``target`` block (``kind`` and that kind's fields,
  e.g. ``inner_corners`` or ``grid``; see :mod:`omnibench.renderers.targets`);
- ``real``: True for a real photograph (no ``q_true`` to match against: the
  points must come in the target's point order, or the detector raises
  :class:`~omnibench.errors.ConfigError` saying why it cannot);
- returns the points found, pixels in OpenCV's convention (integer
  coordinates at pixel centres), NaN rows for points found but rejected; on
  renders in any order (:func:`omnibench.observe.match_to_truth` matches them
  by nearest ``q_true``: through a mirror the image is reversed); None when
  the target was not found.

A detector with the attribute ``ordered = True`` (the coded targets,
``aprilgrid`` and ``charuco``: their tag ids say which point is which)
returns one row per target point, in the target's point order, NaN where the
point was not found, on renders and real images alike; the observer then
takes the finite rows as they are (checked against their own ``q_true``,
never re-matched by nearest).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from omnibench.registry import Registry

Detector = Callable[[np.ndarray, dict, bool], "np.ndarray | None"]

#: target kind -> detector; an unknown kind's error lists the kinds that have one
DETECTORS: Registry[Detector] = Registry("target kind")


def detect_target(gray: np.ndarray, target: dict, real: bool = False) -> np.ndarray | None:
    """The points ``(N, 2)`` of ``target`` found in ``gray`` by its kind's detector, or None (see above)."""
    return DETECTORS.get(target.get("kind", "chessboard"), "detection")(gray, target, real)
