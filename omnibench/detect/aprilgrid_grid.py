"""The AprilGrid's grid pass: corners of tags that did not decode, predicted from those that did.

:func:`complete_from_grid` predicts each missing tag corner from the decoded
tags that share its gap crossing (the grid's layout in the target frame,
:func:`grid_layout`, through a local map of those tags), refines it to its
junction (:func:`~omnibench.detect.tag_junctions.refine_junctions`) and keeps
it only where it passes tests of the junction expected there: its place, its
polarity (which diagonal is dark), a saddle, no dead (out-of-view) pixels
near it. Ids come from the layout, never from the corner's own bits.
:func:`tag_corner_ids` gives a tag's four point ids in Kalibr's numbering
(:mod:`omnibench.renderers.targets`), in the order OpenCV returns a marker's
corners. Pixels: OpenCV's convention.
"""

from __future__ import annotations

import numpy as np

from .tag_junctions import refine_junctions


def tag_corner_ids(cols: int, rows: int) -> np.ndarray:
    """``(cols rows, 4)``: per tag id, its Kalibr point ids in OpenCV's marker corner order (top-left,
    top-right, bottom-right, bottom-left as printed). Tag ``id`` is at column ``id % cols``, row
    ``id // cols``; point ``r * 2 cols + c`` is tag corner row ``r``, column ``c`` (y up)."""
    ids = np.arange(cols * rows)
    base = (ids // cols) * 4 * cols + (ids % cols) * 2
    w = 2 * cols
    return np.stack([base + w, base + w + 1, base + 1, base], -1)


def grid_layout(cols: int, rows: int, spacing: float) -> np.ndarray:
    """``(4 cols rows, 2)``: the points in the target plane in units of the tag side (Kalibr's layout:
    point ``r * 2 cols + c`` at ``((c // 2) (1 + spacing) + c % 2, (r // 2) (1 + spacing) + r % 2)``)."""
    r, c = np.mgrid[0 : 2 * rows, 0 : 2 * cols]
    pitch = 1.0 + spacing
    return np.stack([((c // 2) * pitch + c % 2).ravel(), ((r // 2) * pitch + r % 2).ravel()], -1).astype(float)


#: the grid pass (:func:`complete_from_grid`): a refined corner is kept only within this share of
#: the local gap (px) of its prediction (the nearest other junctions lie a gap away)
GRID_MAX_SHIFT_GAP = 0.35
#: ... where the predictions from its neighbouring tags agree within this share of the gap
GRID_MAX_SPREAD_GAP = 0.25
#: ... where its dark diagonal (the tag and its corner square) is darker than its light one (the
#: gaps) by at least this (grey levels, blurred image; not a flat patch or the wrong junction)
GRID_MIN_CONTRAST = 25.0
#: ... where no pixel within 3 px of it or of its prediction is darker than this share of the board's
#: black (no board there: past the lens's field of view or a mirror's rim, where a junction is cut)
DEAD_SHARE = 0.5
#: ... and where the image is a saddle (negative Hessian determinant) at least this share as strong as
#: at the median found point
GRID_MIN_SADDLE = 0.2


def complete_from_grid(gray: np.ndarray, pts: np.ndarray, cols: int, rows: int, spacing: float,
                       passes: int = 4) -> np.ndarray:
    """``pts`` ``(4 cols rows, 2)`` (NaN: not found) with missing points added from the grid's layout.

    A tag at a fisheye's rim, too small or foreshortened for its bits, or cut by the edge of the image
    or of the lens's field of view, does not decode; but its corners are X-junctions at known places in
    the target plane, a gap from the corners of its neighbours. Each missing point is predicted from
    the tags that share its gap crossing (the corners of its small black square) and have 3 or 4
    corners found: the homography of a tag's 4 corners (the affine map of 3) extrapolated over the gap.
    It is refined (:func:`refine_junctions`) and kept only where the predictions agree
    (:data:`GRID_MAX_SPREAD_GAP`) and it ends on a junction of the expected polarity: point-symmetric,
    within :data:`GRID_MAX_SHIFT_GAP` of the local gap from the prediction, the tag and its corner
    square dark and the two gaps beside them light (:data:`GRID_MIN_CONTRAST`: the junctions across
    the gap, the nearest others, have their dark squares on the other diagonal), a saddle
    (:data:`GRID_MIN_SADDLE`), with no dead pixels near (:data:`DEAD_SHARE`). Its id comes from the
    grid, never from its own bits. Points so found complete tags that predict the next of ``passes``.
    Pixels of ``gray``; a mirror-reversed image needs no care (the tags' maps carry the reversal).

    Before that, the decoded corners pass the same polarity and saddle tests (the diagonals from
    their tag's other three corners, or its three found ones) and, where wholly found tags share their gap crossing, lie
    within :data:`GRID_MAX_SHIFT_GAP` of those tags' predictions: a corner :func:`refine_junctions`
    left on an edge near its junction, or on the junction across the gap (3.2 and 7.8 px off, once
    each in the 12 partial views of a 6x6 grid), is dropped (NaN)."""
    import cv2

    out = np.array(pts, float)
    found = np.all(np.isfinite(out), axis=1)
    if not found.any():
        return out
    P = grid_layout(cols, rows, spacing)
    h, w = gray.shape[:2]
    blurred = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    sad = _saddle_strength(blurred)
    strong = GRID_MIN_SADDLE * float(np.median(_sample(sad, out[found])))
    tc = tag_corner_ids(cols, rows)
    tag_of = np.zeros(len(P), int)
    tag_of[tc.ravel()] = np.repeat(np.arange(cols * rows), 4)
    # the points at each point's gap crossing (its corner square's other corners: other tags')
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    crossing = (d > 0) & (d < 1.5 * spacing) & (tag_of[:, None] != tag_of[None])
    # decoded corners first. One left off its junction (on an edge nearby, or on the junction across
    # the gap) fails the polarity and saddle tests, the diagonals given by its tag's other corners
    # (their affine map; with only 3 found, the map of all 3), or disagrees with the wholly found
    # tags at its gap crossing
    maps = _tag_maps(P, out, tc)
    whole = {t for t in maps if found[tc[t]].all()}
    drop = []
    for t in maps:
        for k in tc[t][found[tc[t]]]:
            others = [j for j in tc[t] if j != k and found[j]]
            m = maps[t] if len(others) < 3 else np.vstack(
                [cv2.getAffineTransform(P[others].astype(np.float32), out[others].astype(np.float32)), [0, 0, 1]])
            o = cv2.perspectiveTransform((P[k] + _probe_offsets(k, cols, spacing))[None], m)[0]
            gap = float(np.linalg.norm(o[1:3] - o[0], axis=1).min())
            near = [cv2.perspectiveTransform(P[k][None, None], maps[u])[0, 0]
                    for u in {int(tag_of[j]) for j in np.flatnonzero(crossing[k])} & whole]
            if (_polarity(blurred, out[k] + o[3:] - o[0]) < GRID_MIN_CONTRAST
                    or float(_sample(sad, out[k][None])[0]) < strong
                    or any(np.linalg.norm(q - out[k]) > GRID_MAX_SHIFT_GAP * gap for q in near)):
                drop.append(k)
    out[drop] = np.nan
    found = np.all(np.isfinite(out), axis=1)
    if not found.any():
        return out
    black = float(np.median([_disc(blurred, p, 3).min() for p in out[found]]))
    dead = DEAD_SHARE * black
    tried = np.zeros(len(P), int)  # the number of source tags a point was last tried with
    for _ in range(passes):
        found = np.all(np.isfinite(out), axis=1)
        maps = _tag_maps(P, out, tc)
        new = 0
        for k in np.flatnonzero(~found):
            sources = sorted({int(tag_of[j]) for j in np.flatnonzero(crossing[k])} & set(maps))
            if len(sources) <= tried[k]:
                continue
            tried[k] = len(sources)
            q = P[k] + _probe_offsets(k, cols, spacing)
            preds = np.stack([cv2.perspectiveTransform(q[None], maps[t])[0] for t in sources])
            img = preds.mean(axis=0)
            p = img[0]
            if not np.all(np.isfinite(img)) or not (2 <= p[0] <= w - 3 and 2 <= p[1] <= h - 3):
                continue
            gap = float(np.linalg.norm(img[1:3] - p, axis=1).min())
            if gap < 2.0:  # the junctions across the gap under 2 px away: not separable
                continue
            spread = float(np.linalg.norm(preds[:, 0] - p, axis=1).max()) * 2  # 0 from one tag
            c, symmetric = refine_junctions(gray, p[None], max_shift_px=np.inf, spacing_px=gap)
            c = c[0]
            shift = float(np.linalg.norm(c - p))
            polar = _polarity(blurred, c + img[3:] - p)
            disc = np.concatenate([_disc(blurred, c, 3.0), _disc(blurred, p, 3.0)])
            saddle = float(_sample(sad, c[None])[0]) / strong if strong > 0 else 0.0
            ok = (bool(symmetric[0]) and shift <= GRID_MAX_SHIFT_GAP * gap and spread <= GRID_MAX_SPREAD_GAP * gap
                  and polar >= GRID_MIN_CONTRAST and disc.size > 0 and disc.min() >= dead and saddle >= 1.0)
            if not ok:
                continue
            out[k] = c
            new += 1
        if not new:
            break
    return out


def _tag_maps(P: np.ndarray, pts: np.ndarray, tc: np.ndarray) -> dict[int, np.ndarray]:
    """``{tag: 3 x 3 map from the target plane (``P``) to pixels}`` for the tags with 3 or 4 corners in
    ``pts``: the homography of 4, the affine map of 3."""
    import cv2

    found = np.all(np.isfinite(pts), axis=1)
    maps = {}
    for t, corners in enumerate(tc):
        f = corners[found[corners]]
        if len(f) == 4:
            maps[t] = cv2.getPerspectiveTransform(P[f].astype(np.float32), pts[f].astype(np.float32))
        elif len(f) == 3:
            maps[t] = np.vstack([cv2.getAffineTransform(P[f].astype(np.float32), pts[f].astype(np.float32)),
                                 [0, 0, 1]])
    return maps


def _probe_offsets(k: int, cols: int, spacing: float) -> np.ndarray:
    """``(7, 2)`` target-plane offsets from point ``k`` (tag sides): itself, the two junctions across
    the gap (its corner square's), then 4 probes half a gap out on the diagonals: 2 dark (the corner
    square, the tag), 2 light (the gaps)."""
    sx = -1.0 if k % (2 * cols) % 2 == 0 else 1.0
    sy = -1.0 if k // (2 * cols) % 2 == 0 else 1.0
    a = 0.5 * spacing
    return np.array([[0, 0], [sx * spacing, 0], [0, sy * spacing],
                     [sx * a, sy * a], [-sx * a, -sy * a], [sx * a, -sy * a], [-sx * a, sy * a]])


def _polarity(blurred: np.ndarray, probes: np.ndarray) -> float:
    """The lighter probe pair's darkest minus the darker pair's lightest (grey levels; ``probes`` (4, 2):
    2 dark then 2 light, pixels). Probes off the image are unknown; one of each kind tells the
    diagonals apart (-inf without)."""
    import cv2

    pr = np.asarray(probes, np.float32)
    v = cv2.remap(blurred, pr[None, :, 0], pr[None, :, 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                  borderValue=np.nan)[0]
    if not (np.isfinite(v[:2]).any() and np.isfinite(v[2:]).any()):
        return -np.inf
    return float(np.nanmin(v[2:]) - np.nanmax(v[:2]))


def _saddle_strength(blurred: np.ndarray) -> np.ndarray:
    """``(H, W)``: minus the Hessian determinant of ``blurred`` (positive at saddles, X-junctions)."""
    import cv2

    xx = cv2.Sobel(blurred, cv2.CV_32F, 2, 0, ksize=3)
    yy = cv2.Sobel(blurred, cv2.CV_32F, 0, 2, ksize=3)
    xy = cv2.Sobel(blurred, cv2.CV_32F, 1, 1, ksize=3)
    return xy * xy - xx * yy


def _sample(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``img`` at ``pts`` ``(K, 2)`` (bilinear; 0 off the image)."""
    import cv2

    pts = np.asarray(pts, np.float32).reshape(-1, 2)
    return cv2.remap(img, pts[None, :, 0], pts[None, :, 1], cv2.INTER_LINEAR)[0]


def _disc(img: np.ndarray, p: np.ndarray, radius: float) -> np.ndarray:
    """The pixels of ``img`` within ``radius`` px of ``p`` (flat; empty off the image)."""
    r = int(np.ceil(radius))
    x, y = int(round(p[0])), int(round(p[1]))
    h, w = img.shape[:2]
    ys, xs = np.mgrid[max(y - r, 0) : min(y + r + 1, h), max(x - r, 0) : min(x + r + 1, w)]
    inside = (xs - p[0]) ** 2 + (ys - p[1]) ** 2 <= radius * radius
    return img[ys[inside], xs[inside]]
