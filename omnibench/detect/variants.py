"""The corner detectors the detector benchmark compares (``omnibench detectors``).

:data:`DETECTORS` in :mod:`.base` holds the one detector per target kind that
observations use; this registry holds every *variant* worth comparing on the
same images (OpenCV's detectors with and without their refinement,
omnibench's), each saying which target kinds it reads and whether its rows
come in the target's point order.

A variant's ``detect(gray, target)`` takes an 8-bit grey image ``(H, W)`` and
the dataset's ``target`` block and returns pixels ``(N, 2)`` in OpenCV's
convention (integer coordinates at pixel centres), or None when it found
nothing. ``ordered`` variants return one row per target point, in the
target's point order, NaN where the point was not found (coded targets: the
tag ids say which point is which); the others return what they found in any
order, to be matched to ``q_true`` by nearest neighbour
(:func:`omnibench.observe.match_to_truth`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from omnibench.registry import Registry

from .base import DETECTORS


@dataclass(frozen=True)
class DetectorVariant:
    name: str
    kinds: tuple[str, ...]  # the target kinds it reads
    detect: Callable[[np.ndarray, dict], "np.ndarray | None"]
    ordered: bool  # rows in the target's point order, NaN where not found
    description: str


#: name -> variant; an unknown name's error lists the valid ones
CORNER_DETECTORS: Registry[DetectorVariant] = Registry("corner detector")


def variant(name: str, kinds: tuple[str, ...], ordered: bool, description: str):
    """Decorator registering ``detect(gray, target)`` as the variant ``name``."""
    def deco(fn):
        CORNER_DETECTORS.add(name, DetectorVariant(name, tuple(kinds), fn, ordered, description))
        return fn
    return deco


def register_coded(kind: str, detect_points, opencv_description: str, omnibench_description: str) -> None:
    """A coded target kind's detectors from one ``detect_points(gray, target, saddle) -> (N, 2) | None`` (one row
    per target point, in point order): the observer's (``DETECTORS[kind]``, ordered, corners refined by the
    saddle fit) and the benchmark's two variants, ``opencv-<kind>`` (the library's own corners, ``saddle=False``)
    and ``omnibench-<kind>`` (``saddle=True``)."""

    def observer_detector(gray: np.ndarray, target: dict, real: bool = False) -> np.ndarray | None:
        return detect_points(gray, target, saddle=True)

    observer_detector.__doc__ = f"A ``{kind}`` target's points, in point order (see :mod:`omnibench.detect.base`)."
    observer_detector.ordered = True
    DETECTORS.register(kind)(observer_detector)
    for name, saddle, description in ((f"opencv-{kind}", False, opencv_description),
                                      (f"omnibench-{kind}", True, omnibench_description)):
        variant(name, (kind,), ordered=True, description=description)(
            lambda gray, target, saddle=saddle: detect_points(gray, target, saddle=saddle))


def detectors_for(kind: str) -> list[DetectorVariant]:
    """The registered variants that read targets of ``kind``, by name."""
    return [d for _, d in CORNER_DETECTORS.items() if kind in d.kinds]
