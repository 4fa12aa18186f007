"""Tag corners refined to their X-junctions, for the coded targets (AprilGrid, ChArUco).

A tag corner of Kalibr's AprilGrid (where a tag's black square touches the
black square in the gap crossing) and a ChArUco board's chessboard corner are
X-junctions: :func:`refine_junctions` moves each to its saddle
(:func:`~omnibench.detect.saddle.refine_saddle`), checks that the result is
point-symmetric (:func:`point_asymmetry`, :data:`MAX_ASYMMETRY`), retries from
nearby starts where it is not, and drops what stays off its junction.
Pixels: OpenCV's convention (integer coordinates at pixel centres).
"""

from __future__ import annotations

import numpy as np

from .saddle import refine_saddle


#: a refined corner whose neighbourhood is less point-symmetric than this is off its junction
MAX_ASYMMETRY = 0.15
_RETRY_OFFSETS_PX = np.array([[dx, dy] for dy in (-2, 0, 2) for dx in (-2, 0, 2) if dx or dy], float)


def crop_around(gray: np.ndarray, pts: np.ndarray, margin: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """The part of ``gray`` around ``pts`` (``margin`` px beyond them) and its offset ``(x, y)``:
    refining a few corners then blurs only that part, not the whole image."""
    finite = pts[np.all(np.isfinite(pts), axis=1)]
    if len(finite) == 0:
        return gray, np.zeros(2)
    h, w = gray.shape[:2]
    x0, y0 = np.clip(np.floor(finite.min(axis=0)).astype(int) - margin, 0, [w, h])
    x1, y1 = np.clip(np.ceil(finite.max(axis=0)).astype(int) + margin + 1, 0, [w, h])
    return gray[y0:y1, x0:x1], np.array([x0, y0], float)


#: refine_saddle's method here. Its coarse-to-fine default widens the window to a share of the
#: distance to the nearest other junction, and on an AprilGrid that junction (across a gap of 3 bits)
#: is close: on renders through a mirror it drew some corners onto it (up to 7.5 px off), where the
#: fixed 3 px window, with the retries of :func:`refine_junctions`, found every one (tests)
SADDLE_METHOD = "legacy"


def _saddle(gray: np.ndarray, pts: np.ndarray, spacing_px=None) -> np.ndarray:
    return refine_saddle(gray, pts, spacing_px=spacing_px, method=SADDLE_METHOD)


def saddle_refined(gray: np.ndarray, pts: np.ndarray, spacing_px=None) -> np.ndarray:
    """:func:`refine_saddle` of ``pts`` (pixels of ``gray``), computed on a crop around them."""
    sub, off = crop_around(gray, pts)
    return _saddle(sub, pts - off, spacing_px) + off


def refine_junctions(gray: np.ndarray, quad: np.ndarray, max_shift_px: float = 4.0, spacing_px=None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """X-junctions ``(K, 2)`` (a tag's 4 corners, a ChArUco board's corners) refined: ``(corners (K, 2),
    good (K,))``.

    :func:`refine_saddle` from aruco's corners; a corner that ends off a junction (its neighbourhood not
    point-symmetric, :func:`point_asymmetry` above :data:`MAX_ASYMMETRY`: the fit kept a start 2 to 3 px
    off) is refined again from 8 starts 2 px around it, the most symmetric result kept; ``good`` is
    False where none is symmetric enough or the result lies over ``max_shift_px`` from its start (the
    corner is then not reported). ``spacing_px``: the distance to the nearest other junction
    (:func:`refine_saddle`; None: the nearest other corner given). Works on a crop around the corners
    (cheap for a few)."""
    import cv2

    start = np.asarray(quad, float).reshape(-1, 2)
    sub, off = crop_around(gray, start)
    blurred = cv2.GaussianBlur(sub.astype(np.float32), (0, 0), 1.0)
    c = _saddle(sub, start - off, spacing_px)
    score = point_asymmetry(blurred, c)
    for k in np.flatnonzero(~(score <= MAX_ASYMMETRY)):
        tries = _saddle(sub, c[k] + _RETRY_OFFSETS_PX, spacing_px)
        s = point_asymmetry(blurred, tries)
        j = int(np.argmin(np.where(np.isfinite(s), s, np.inf)))
        if s[j] < score[k]:
            c[k], score[k] = tries[j], s[j]
    c = c + off
    near = np.linalg.norm(c - start, axis=1) <= max_shift_px
    return c, (score <= MAX_ASYMMETRY) & near


def point_asymmetry(blurred: np.ndarray, c: np.ndarray, radius: float = 3.0) -> np.ndarray:
    """``(K,)``: RMS of ``I(p + x) - I(p - x)`` over a disc of ``radius`` px about each point, over the
    disc's intensity range (0 at an exact X-junction, ~0.5 a few px off one)."""
    import cv2

    r, a = np.meshgrid(np.linspace(0.5, radius, 6), np.linspace(0, np.pi, 12, endpoint=False))
    off = np.stack([(r * np.cos(a)).ravel(), (r * np.sin(a)).ravel()], -1)
    pts = np.asarray(c, float).reshape(-1, 2)
    plus = cv2.remap(blurred, (pts[:, :1] + off[None, :, 0]).astype(np.float32),
                     (pts[:, 1:] + off[None, :, 1]).astype(np.float32), cv2.INTER_LINEAR).astype(float)
    minus = cv2.remap(blurred, (pts[:, :1] - off[None, :, 0]).astype(np.float32),
                      (pts[:, 1:] - off[None, :, 1]).astype(np.float32), cv2.INTER_LINEAR).astype(float)
    both = np.concatenate([plus, minus], 1)
    span = np.maximum(both.max(1) - both.min(1), 1e-6)
    return np.sqrt(np.mean((plus - minus) ** 2, axis=1)) / span
