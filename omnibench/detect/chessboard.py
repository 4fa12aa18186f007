"""Chessboards: one board (``chessboard`` targets) or several of one size in an image (a corner cube's faces).

Renders: OpenCV's ``findChessboardCornersSB`` (exhaustive, accuracy flags)
finds the board, :func:`~omnibench.detect.saddle.refine_saddle` refines each
corner. Real photographs: the detector of
:mod:`omnibench.detect.real_chessboard` (masks, contrast, perspective
patches, corner checks).
"""

from __future__ import annotations

import numpy as np

from .base import DETECTORS
from .saddle import refine_saddle


def detect_chessboard(gray: np.ndarray, inner_corners) -> np.ndarray | None:
    """Corners ``(cols * rows, 2)`` found in an 8-bit grey image ``(H, W)``, or None.

    ``inner_corners``: ``[cols, rows]``. Corners come in OpenCV's pattern order.
    """
    import cv2

    cols, rows = (int(x) for x in inner_corners)
    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
    if not ok or corners is None:
        return None
    return refine_saddle(gray, corners.reshape(-1, 2))


@DETECTORS.register("chessboard")
def detect_chessboard_target(gray: np.ndarray, target: dict, real: bool = False) -> np.ndarray | None:
    """A ``chessboard`` target's corners (see :mod:`omnibench.detect.base` for the contract)."""
    if real:
        from .real_chessboard import detect_real

        return detect_real(gray, target["inner_corners"]).corners
    return detect_chessboard(gray, target["inner_corners"])


def detect_chessboards(gray: np.ndarray, inner_corners, count: int) -> list[np.ndarray]:
    """Up to ``count`` chessboards of ``inner_corners`` in one image: a list of ``(cols * rows, 2)``.

    The boards found so far are painted over in mid grey (their corners'
    convex hulls grown by 0.7 squares; if no further board turns up, by 1
    and by 0.45 squares: neighbouring faces of a corner cube lie close) before
    the next search, so that ``findChessboardCornersSB`` finds another one.
    """
    base = np.array(gray, dtype=np.uint8, copy=True)
    found: list[np.ndarray] = []
    while len(found) < count:
        for growth in ((0.7, 1.0, 0.45) if found else (0.0,)):
            det = detect_chessboard(_painted_over(base, found, inner_corners, growth), inner_corners)
            if det is not None and not any(_overlaps(det, other) for other in found):
                found.append(det)
                break
        else:
            break
    return found


def _painted_over(gray: np.ndarray, boards: list[np.ndarray], inner_corners, growth: float) -> np.ndarray:
    """A copy of ``gray`` with each board's corner hull, grown by ``growth`` squares, filled with grey 128."""
    import cv2

    cols, rows = (int(x) for x in inner_corners)
    img = gray.copy()
    for det in boards:
        grid = det.reshape(rows, cols, 2)
        step = np.median(np.concatenate([np.linalg.norm(np.diff(grid, axis=0), axis=-1).ravel(),
                                         np.linalg.norm(np.diff(grid, axis=1), axis=-1).ravel()]))
        hull = cv2.convexHull(det.astype(np.float32)).reshape(-1, 2)
        away = hull - hull.mean(axis=0)
        grown = hull + away / np.maximum(np.linalg.norm(away, axis=-1, keepdims=True), 1e-9) * growth * step
        cv2.fillPoly(img, [np.rint(grown).astype(np.int32)], 128)
    return img


def _overlaps(a: np.ndarray, b: np.ndarray) -> bool:
    """True when corners of board ``a`` lie inside board ``b``'s hull (the same board found twice)."""
    import cv2

    hull = cv2.convexHull(b.astype(np.float32))
    return any(cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0 for x, y in a)
