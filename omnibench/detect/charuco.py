"""OpenCV's ChArUco boards: markers decoded by ``cv2.aruco.CharucoDetector``, chessboard corners by id.

The detector finds the ArUco markers, interpolates the chessboard corners
between them and refines them (OpenCV's own ``cornerSubPix``); omnibench then
refines each corner with :func:`~omnibench.detect.saddle.refine_saddle`
(through :func:`~omnibench.detect.aprilgrid.refine_junctions`: a corner left
off its junction is retried from nearby starts, and dropped if none is).
Rows come in the target's point order (OpenCV's ChArUco corner ids), NaN
where a corner was not found: the detector is ``ordered`` and works alike on
renders and real photographs. Mirror rigs: both the image and its
horizontal flip are decoded, the one giving more corners wins, and corners
found on the flip are mapped back (``u -> W - 1 - u``) with their ids.
"""

from __future__ import annotations

import numpy as np

from .tag_junctions import refine_junctions
from .variants import register_coded


def _board(target: dict):
    import cv2

    cols, rows = (int(x) for x in target.get("squares", (8, 6)))
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target.get("dictionary", "DICT_5X5_100")))
    board = cv2.aruco.CharucoBoard((cols, rows), float(target.get("square_m", 0.04)),
                                   float(target.get("marker_m", 0.03)), d)
    return board, (cols - 1) * (rows - 1)


def _marker_parameters():
    """Aruco parameters for small, distorted markers (cf. :mod:`.aprilgrid`; one border bit)."""
    import cv2

    p = cv2.aruco.DetectorParameters()
    p.adaptiveThreshWinSizeMin, p.adaptiveThreshWinSizeMax, p.adaptiveThreshWinSizeStep = 3, 53, 10
    p.minMarkerPerimeterRate = 0.005
    p.polygonalApproxAccuracyRate = 0.06
    p.minCornerDistanceRate = 0.02
    p.errorCorrectionRate = 0.6
    return p


def detect_charuco_points(gray: np.ndarray, target: dict, saddle: bool = True,
                          flips: tuple[bool, ...] = (False, True)) -> np.ndarray | None:
    """One row per ChArUco corner ``((cols - 1)(rows - 1), 2)``, NaN where not found; None: none found.

    ``flips``: decode the image (False) and/or its horizontal flip (True)."""
    import cv2

    board, n = _board(target)
    gray = np.asarray(gray, dtype=np.uint8)
    det = cv2.aruco.CharucoDetector(board, cv2.aruco.CharucoParameters(), _marker_parameters())
    w = gray.shape[1]
    best = None
    for flipped in flips:
        img = np.ascontiguousarray(gray[:, ::-1]) if flipped else gray
        corners, ids, _, _ = det.detectBoard(img)
        if ids is None or len(ids) == 0:
            continue
        c = np.asarray(corners, dtype=float).reshape(-1, 2)
        if flipped:
            c[:, 0] = w - 1 - c[:, 0]
        ids = ids.ravel().astype(int)
        keep = (ids >= 0) & (ids < n)
        if best is None or keep.sum() > len(best[0]):
            best = (ids[keep], c[keep])
    if best is None:
        return None
    out = np.full((n, 2), np.nan)
    out[best[0]] = best[1]
    if saddle:
        found = np.flatnonzero(np.all(np.isfinite(out), axis=1))
        refined, good = refine_junctions(gray, out[found], max_shift_px=1.5)
        out[found] = np.where(good[:, None], refined, np.nan)
    return out


register_coded("charuco", detect_charuco_points,
               opencv_description="OpenCV's CharucoDetector: its own corner interpolation and refinement",
               omnibench_description="the same markers and corners, each refined by omnibench's saddle fit")
