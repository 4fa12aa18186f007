"""Chessboards: one board (``chessboard`` targets) or several of one size in an image (a corner cube's faces).

Renders: OpenCV's ``findChessboardCornersSB`` (exhaustive, accuracy flags)
finds the board, :func:`~omnibench.detect.saddle.refine_saddle` refines each
corner. Real photographs: the detector of
:mod:`omnibench.detect.real_chessboard` (masks, contrast, perspective
patches, corner checks).

The detector benchmark's chessboard variants (:mod:`.variants`):
``opencv-sb`` (``findChessboardCornersSB``, exhaustive + accuracy flags, its
own sub-pixel estimate only), ``opencv-classic`` (``findChessboardCorners``
with its default adaptive-threshold flags, then ``cornerSubPix`` with the
11 px half-window of OpenCV's calibration tutorial, narrowed on small
squares by :func:`classic_window`, 30 iterations or 0.001 px) and
``omnibench-saddle`` (:func:`detect_chessboard`: SB then the saddle
refinement) and ``omnibench-real`` (the real-photograph detector of
:mod:`.real_chessboard`, which observations use on real images). None is ordered: on renders their corners are matched to
``q_true`` by nearest neighbour.
"""

from __future__ import annotations

import numpy as np

from .base import DETECTORS
from .saddle import refine_saddle
from .variants import variant


def detect_chessboard(gray: np.ndarray, inner_corners) -> np.ndarray | None:
    """Corners ``(cols * rows, 2)`` found in an 8-bit grey image ``(H, W)``, or None.

    ``inner_corners``: ``[cols, rows]``. Corners come in OpenCV's pattern order.
    """
    corners = _find_sb(gray, inner_corners)
    return None if corners is None else refine_saddle(gray, corners)


def _find_sb(gray: np.ndarray, inner_corners) -> np.ndarray | None:
    """``findChessboardCornersSB`` (exhaustive, accuracy flags): corners ``(cols * rows, 2)`` or None."""
    import cv2

    cols, rows = (int(x) for x in inner_corners)
    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
    if not ok or corners is None:
        return None
    return corners.reshape(-1, 2)


@variant("opencv-sb", ("chessboard",), ordered=False,
         description="OpenCV findChessboardCornersSB (exhaustive, accuracy), no further refinement")
def detect_opencv_sb(gray: np.ndarray, target: dict) -> np.ndarray | None:
    corners = _find_sb(gray, target["inner_corners"])
    return None if corners is None else corners.astype(float)


CLASSIC_WINDOW = 11  # cornerSubPix half-window, px (OpenCV's calibration tutorial), at most


def classic_window(corners: np.ndarray) -> int:
    """cornerSubPix's half-window for a board, px: :data:`CLASSIC_WINDOW`, or less on small squares.

    At most a third of the smallest distance between neighbouring corners
    (at least 2 px): a window reaching the next corner pulls the estimate onto
    it (with 11 px on the quick suite's 8-15 px squares, most corners jumped
    by more than 3 px; 5 px gave 0.10-0.12 px RMS).
    """
    d = np.linalg.norm(corners[:, None] - corners[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return int(np.clip(np.floor(d.min() / 3.0), 2, CLASSIC_WINDOW))


@variant("opencv-classic", ("chessboard",), ordered=False,
         description="OpenCV findChessboardCorners + cornerSubPix (half-window 11 px, less on small squares)")
def detect_opencv_classic(gray: np.ndarray, target: dict) -> np.ndarray | None:
    import cv2

    cols, rows = (int(x) for x in target["inner_corners"])
    ok, corners = cv2.findChessboardCorners(gray, (cols, rows))
    if not ok or corners is None:
        return None
    w = classic_window(corners.reshape(-1, 2).astype(float))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
    corners = cv2.cornerSubPix(gray, corners.astype(np.float32), (w, w), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(float)


@variant("omnibench-saddle", ("chessboard",), ordered=False,
         description="findChessboardCornersSB + omnibench's coarse-to-fine saddle refinement (the chessboard detector)")
def detect_omnibench_saddle(gray: np.ndarray, target: dict) -> np.ndarray | None:
    return detect_chessboard(gray, target["inner_corners"])


@variant("omnibench-real", ("chessboard",), ordered=False,
         description="omnibench's detector for real photographs (masks, contrast, perspective patches, "
                     "saddle refinement, X-junction checks)")
def detect_omnibench_real(gray: np.ndarray, target: dict) -> np.ndarray | None:
    from .real_chessboard import detect_real

    return detect_real(gray, target["inner_corners"]).corners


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
