"""Corner cubes: the three chessboard faces of a ``corner-cube`` target, found one after another."""

from __future__ import annotations

import numpy as np

from omnibench.errors import ConfigError

from .base import DETECTORS
from .chessboard import detect_chessboards

FACES = 3


@DETECTORS.register("corner-cube")
def detect_corner_cube(gray: np.ndarray, target: dict, real: bool = False) -> np.ndarray | None:
    """The corners ``(K, 2)`` of the faces found (up to three boards, in detection order), or None.

    The faces look alike: which board is which face is told by matching to
    ``q_true`` (:func:`omnibench.observe.match_to_truth`), so real images,
    which have none, are refused.
    """
    if real:
        raise ConfigError("corner-cube targets on real images: the faces cannot be told apart without q_true")
    boards = detect_chessboards(gray, target["inner_corners"], FACES)
    return np.concatenate(boards) if boards else None
