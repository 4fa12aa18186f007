"""Circle grids: dark dots by :func:`dark_blobs`, the grid's order by OpenCV's ``findCirclesGrid``.

The centres returned are those of the imaged ellipses, not the image of the
circles' centres, which is what ``q_true`` is (perspective bias, a few
hundredths of a pixel on the rigs here).
"""

from __future__ import annotations

import numpy as np

from .base import DETECTORS

#: the clean image handed to findCirclesGrid: discs of this radius, neighbours this far apart (px)
_DISC_RADIUS_PX = 15
_DISC_SPACING_PX = 60.0
_CANVAS_MARGIN_PX = 80.0
_MAX_CANVAS_PIXELS = 6e7


def dark_blobs(gray: np.ndarray, thresholds=tuple(range(40, 221, 15)), min_area: int = 5,
               min_hits: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Dark, compact blobs on lighter surroundings: centres ``(K, 2)`` (OpenCV pixels) and areas ``(K,)``.

    As OpenCV's blob detector does, the image is cut at several thresholds
    and a blob must appear at ``min_hits`` of them; components touching the
    image border, or too ragged (less than 45 % of their bounding box), are
    dropped. Each centre is then the darkness-weighted centroid of the
    blob's pixels (``(white - I) / (white - black)`` with the local white and
    black levels), which counts the antialiased edge pixels by their share:
    the centre of the imaged ellipse to a few hundredths of a pixel.
    ``areas``: the summed weights, pixels.
    """
    img = np.asarray(gray, dtype=np.uint8)
    out, areas = [], []
    for cx, cy, a in _stable_blobs(img, thresholds, min_area, min_hits):
        centre = _weighted_centre(img, cx, cy, a)
        if centre is not None:
            out.append(centre[:2])
            areas.append(centre[2])
    return np.array(out, dtype=float).reshape(-1, 2), np.array(areas)


def _stable_blobs(img: np.ndarray, thresholds, min_area: int, min_hits: int) -> list[tuple[float, float, float]]:
    """``(cx, cy, largest area)`` of the compact dark components seen at ``min_hits`` thresholds or more."""
    import cv2

    H, W = img.shape
    groups: list[list] = []  # [sum_x, sum_y, hits, area]
    for t in thresholds:
        n, labels, stats, centres = cv2.connectedComponentsWithStats((img < t).astype(np.uint8), connectivity=8)
        x, y, w, h, area = (stats[1:, k] for k in range(5))
        keep = ((area >= min_area) & (area <= 0.05 * H * W) & (x > 0) & (y > 0) & (x + w < W) & (y + h < H)
                & (area >= 0.45 * w * h) & (np.maximum(w, h) <= 6 * np.minimum(w, h)))
        for (cx, cy), a in zip(centres[1:][keep], area[keep]):
            for g in groups:
                if (g[0] / g[2] - cx) ** 2 + (g[1] / g[2] - cy) ** 2 < 0.25 * max(g[3], a):
                    g[0] += cx
                    g[1] += cy
                    g[2] += 1
                    g[3] = max(g[3], a)
                    break
            else:
                groups.append([cx, cy, 1, a])
    return [(g[0] / g[2], g[1] / g[2], g[3]) for g in groups if g[2] >= min_hits]


def _weighted_centre(img: np.ndarray, cx: float, cy: float, area: float) -> tuple[float, float, float] | None:
    """``(x, y, weight)``: the darkness-weighted centroid of the blob near ``(cx, cy)``, or None (no contrast)."""
    import cv2

    H, W = img.shape
    r = int(np.ceil(np.sqrt(area / np.pi) * 1.6)) + 3
    x0, y0 = max(int(cx) - r, 0), max(int(cy) - r, 0)
    win = img[y0:min(int(cy) + r + 1, H), x0:min(int(cx) + r + 1, W)].astype(np.float32)
    black, white = float(win.min()), float(np.percentile(win, 90))
    if white - black < 10:
        return None
    mask = (win < 0.5 * (black + white)).astype(np.uint8)
    n, labels = cv2.connectedComponents(mask, connectivity=8)
    row = min(max(int(round(cy)) - y0, 0), win.shape[0] - 1)
    lab = labels[row, min(max(int(round(cx)) - x0, 0), win.shape[1] - 1)]
    if lab == 0:
        return None
    blob = cv2.dilate((labels == lab).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    wgt = np.clip((white - win) / (white - black), 0.0, 1.0) * blob
    ys, xs = np.nonzero(wgt)
    ww = wgt[ys, xs]
    return x0 + (xs * ww).sum() / ww.sum(), y0 + (ys * ww).sum() / ww.sum(), float(ww.sum())


def detect_circle_grid(gray: np.ndarray, grid, asymmetric: bool = False) -> np.ndarray | None:
    """Circle centres ``(cols * rows, 2)`` found in an 8-bit grey image, in OpenCV's grid order, or None.

    ``grid``: ``[cols, rows]`` as in the target block. The dots are found
    by :func:`dark_blobs`; OpenCV's ``findCirclesGrid`` (plain, then its
    clustering variant, more tolerant of strong distortion) only picks the
    grid out of them and orders it, run on a clean image of the blobs (its
    own blob detector merges or misses small, close dots).
    """
    import cv2

    centres, _ = dark_blobs(gray)
    if len(centres) < grid[0] * grid[1]:
        return None
    canvas, pts = _clean_canvas(centres)
    if canvas is None:
        return None
    size = (int(grid[0]), int(grid[1]))
    kind = cv2.CALIB_CB_ASYMMETRIC_GRID if asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    for flags in (kind, kind | cv2.CALIB_CB_CLUSTERING):
        ok, found = cv2.findCirclesGrid(canvas, size, flags=flags)
        if ok and found is not None:
            found = found.reshape(-1, 2)
            d = np.linalg.norm(found[:, None] - pts[None], axis=-1)
            nearest = d.argmin(axis=1)
            if len(set(nearest.tolist())) == len(found) and d[np.arange(len(found)), nearest].max() < 2.0:
                return centres[nearest]
    return None


def _clean_canvas(centres: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """A white image with a black disc at each of ``centres (K, 2)``, zoomed so that neighbours lie
    :data:`_DISC_SPACING_PX` apart (OpenCV's own blob detector misses discs much smaller), and the
    discs' centres ``(K, 2)`` in it; None for the image when it would be too large."""
    import cv2

    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    zoom = _DISC_SPACING_PX / max(float(np.median(d.min(axis=1))), 1e-6)
    lo = centres.min(axis=0) - _CANVAS_MARGIN_PX / zoom
    pts = (centres - lo) * zoom
    w, h = (int(x) for x in np.ceil(pts.max(axis=0) + _CANVAS_MARGIN_PX))
    if w * h > _MAX_CANVAS_PIXELS:
        return None, pts
    canvas = np.full((h, w), 255, np.uint8)
    for x, y in pts:
        cv2.circle(canvas, (int(round(x)), int(round(y))), _DISC_RADIUS_PX, 0, -1)
    return canvas, pts


@DETECTORS.register("circle-grid")
def detect_circle_grid_target(gray: np.ndarray, target: dict, real: bool = False) -> np.ndarray | None:
    """A ``circle-grid`` target's centres (see :mod:`omnibench.detect.base` for the contract).

    On real images the grid order of ``findCirclesGrid`` is the target order
    (one of the grid's symmetries, as for a chessboard).
    """
    return detect_circle_grid(gray, target["grid"], target.get("asymmetric", False))
