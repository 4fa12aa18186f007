"""Kalibr's AprilGrid: AprilTags 36h11 decoded by OpenCV's aruco module, corners by point id.

Every tag's four corners are X-junctions (a black square sits in every gap
crossing), so after decoding they are refined like chessboard corners
(:func:`~omnibench.detect.saddle.refine_saddle`). Rows come in the target's
point order (Kalibr's numbering, see :mod:`omnibench.renderers.targets`),
NaN where a point's tag was not decoded: the detector is ``ordered`` and works
alike on renders and real photographs.

Mirror rigs show the board mirror-reversed: its tags decode only on the
horizontally flipped image. Both the image and its flip are decoded; the one
with more of the grid's tags wins, and corners found on the flip are mapped
back (``u -> W - 1 - u``), each keeping its tag's point ids.

How (``decode_markers`` with ``saddle``): aruco (``cv2.aruco.ArucoDetector``,
``DICT_APRILTAG_36h11``) only proposes quads, accepted or rejected, on the
image, on a copy whose X-junctions are painted white (:func:`split_junctions`:
the black squares of a grid touch at their corners and merge into one
contour) and, where the grid is not wholly found, on both upsampled
twice; each quad's corners are refined to their junctions and its bits read
again on the exact quad (:func:`read_bits`, ``Dictionary.identify``), and
where that fails with the cells placed along the tag's bent sides
(:func:`side_bows`: at a fisheye's rim a tag's sides curve by a cell, and
the quad's homography misplaces its bits) and on the image's radiance
(:func:`linearized`: blurred, gamma-encoded bits bloom white); a corner left
off its junction is retried from nearby starts or dropped
(:func:`refine_junctions`).

Then the grid (``detect_aprilgrid_points`` with ``grid``,
:func:`complete_from_grid`): the corners of tags that did not decode (too
foreshortened, or cut by the image's edge or the lens's field of view) are
predicted from the decoded tags that share their gap crossing, refined, and
kept only where they pass tests of the junction expected there (place,
polarity, saddle, no dead pixels near): their ids come from the grid's
layout, never from their bits. Only the image is used (no rig, no truth).

Aruco parameters (``detector_parameters``), chosen for small, distorted tags:
``markerBorderBits`` = the printed black border (Kalibr's 2), adaptive
threshold windows 3..53 px in steps of 10 and constant 12 (grey junction
pixels stay white), ``minMarkerPerimeterRate`` 0.005 (tags of ~20 px side on
a 1280 px image), ``polygonalApproxAccuracyRate`` 0.1 (tag sides curve under
fisheye distortion), ``minCornerDistanceRate`` 0.02, ``minMarkerDistanceRate``
0.01 (neighbouring tags lie only a gap apart), ``errorCorrectionRate`` 0.6.
Measured (``bench/measure_aprilgrid.py``, the 195 deg double-sphere
fisheye): Kalibr's 6x6 grid in 12 full views, 100 % of 1728 corners at 0.044
px RMS. With half of 12 views partial and the detector benchmark's realism
(0.6 px blur), the corners within 100 deg of the axis found, of all visible
ones (of those of whole tags), before the bent-side and radiance reading and
the grid pass -> with them: 4x4 grid, seed 7: 86.4 (96.6) -> 94.3 (99.2) %;
seed 8: 83.8 (91.8) -> 95.4 (99.6) %; 6x6 grid at 35-60 deg (``--tags 6 6
--angular 35 60``): 87.9 (92.8) -> 97.4 (99.7) %; 80-90 deg 74-92 -> 100 %;
0.06-0.08 px RMS; with 1.2 px blur 4.3 -> 89.3 %. No mis-decoded row (one
before, 3.2 px off), 0.7-1.3 s per 1024 x 768 image.
"""

from __future__ import annotations

import numpy as np

from .aprilgrid_grid import complete_from_grid, tag_corner_ids  # noqa: F401  (tag_corner_ids: re-exported)
from .tag_junctions import crop_around, refine_junctions, saddle_refined
from .variants import register_coded


def detector_parameters(border_bits: int = 2, refine: str = "subpix"):
    """OpenCV aruco ``DetectorParameters`` for AprilGrid tags (module docstring)."""
    import cv2

    p = cv2.aruco.DetectorParameters()
    p.markerBorderBits = int(border_bits)
    p.adaptiveThreshWinSizeMin, p.adaptiveThreshWinSizeMax, p.adaptiveThreshWinSizeStep = 3, 53, 10
    p.minMarkerPerimeterRate = 0.005
    p.polygonalApproxAccuracyRate = 0.1
    p.adaptiveThreshConstant = 12
    p.minCornerDistanceRate = 0.02
    p.minMarkerDistanceRate = 0.01
    p.errorCorrectionRate = 0.6
    p.cornerRefinementMethod = {"subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
                                "none": cv2.aruco.CORNER_REFINE_NONE}[refine]
    return p


def decode_markers(gray: np.ndarray, dictionary: str, params, n_valid: int, saddle: bool = False,
                   flips: tuple[bool, ...] = (False, True), gap_ratio: float = 0.3) -> dict[int, np.ndarray]:
    """Markers of ``dictionary`` with ids below ``n_valid``: ``{id: corners (4, 2)}`` in OpenCV's corner
    order, pixels of ``gray``. Decodes ``gray`` and its horizontal flip; the one with more valid ids wins
    (a mirror-reversed board decodes only flipped), flipped corners mapped back to ``gray``; ``flips``:
    which of the two to try. ``gap_ratio``: the gap between tags over the tag side (Kalibr's
    tagSpacing): the nearest other junction to a tag corner lies that far, which sets the refinement's
    windows (``spacing_px`` of :func:`refine_saddle`).

    ``saddle`` (AprilGrids: every tag corner an X-junction): aruco only proposes quads, on ``gray`` and
    on :func:`split_junctions` of it (the black squares of a grid touch at their corners, so aruco's
    contours merge neighbouring tags and it proposes few of them); every quad's corners are refined to
    their X-junctions (:func:`refine_saddle`) and its bits read on ``gray`` on that exact quad
    (:func:`read_bits`): at 2 to 3 px per bit aruco's own corners, 1 to 3 px off on such junctions,
    shift the bit grid by a cell and most tags would fail to decode. Where the grid is not wholly
    found, the same on both upsampled twice (:func:`_proposals`), on the way round (image or flip) that
    decoded more tags, on both while neither decoded any (a board wholly at a fisheye's rim)."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    det = cv2.aruco.ArucoDetector(d, params)
    w = gray.shape[1]
    images = {f: (np.ascontiguousarray(gray[:, ::-1]) if f else gray) for f in flips}
    found: dict[bool, dict[int, np.ndarray]] = {f: {} for f in flips}
    if not saddle:
        for f, img in images.items():
            corners, ids, _ = det.detectMarkers(img)
            for c, i in zip(corners or (), [] if ids is None else ids.ravel()):
                if 0 <= int(i) < n_valid and int(i) not in found[f]:
                    found[f][int(i)] = np.asarray(c, dtype=float).reshape(4, 2)
    else:
        n_cells = d.markerSize + 2 * int(params.markerBorderBits)
        border, correction = int(params.markerBorderBits), float(params.errorCorrectionRate)
        for scale in (1.0, 2.0):
            # the costly upsampled pass only for a grid not wholly found, and only on the way round
            # that decoded tags (both while neither has any: a board wholly at a fisheye's rim)
            todo = [f for f in flips if len(found[f]) < n_valid]
            if scale > 1:
                most = max(len(found[f]) for f in flips)
                todo = [f for f in todo if len(found[f]) == most]
            for f in todo:
                for proposal in _proposals(images[f], scale):
                    _decode_proposals(det, proposal, scale, images[f], d, border, correction, n_cells, n_valid,
                                      gap_ratio, found[f])
    best: dict[int, np.ndarray] = {}
    for f in flips:
        if f:
            for c in found[f].values():
                c[:, 0] = w - 1 - c[:, 0]
        if len(found[f]) > len(best):
            best = found[f]
    return best


def _decode_proposals(det, proposal: np.ndarray, scale: float, img: np.ndarray, d, border: int, correction: float,
                      n_cells: int, n_valid: int, gap_ratio: float, found: dict[int, np.ndarray]) -> None:
    """Add to ``found`` the tags of aruco's quads (accepted and rejected) on ``proposal`` (``img``
    scaled by ``scale``): each quad refined to its junctions on ``img``, its bits read there
    (:func:`read_bits`), its corners refined again (:func:`refine_junctions`; NaN where off a junction).
    Where the bits do not read, they are read again with the cells along the tag's bent sides
    (:func:`side_bows`), on ``img`` and on :func:`linearized` of it."""
    corners, _, rejected = det.detectMarkers(proposal)
    linear = None
    for c in list(corners or ()) + list(rejected or ()):
        c = (np.asarray(c, dtype=float).reshape(4, 2) + 0.5) / scale - 0.5
        side = np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1).min()
        if side < n_cells:  # under 1 px per cell
            continue
        gap = max(gap_ratio * side, 1.0)
        quad = saddle_refined(img, c, gap)
        hit = read_bits(img, quad, d, border, correction)
        if hit is None and np.isfinite(quad).all():
            if linear is None:
                linear = linearized(img)
            for src in (img, linear):  # bent sides (a fisheye's rim): cells placed along them
                hit = hit or read_bits(src, quad, d, border, correction, bows=side_bows(src, quad))
            hit = hit or read_bits(linear, quad, d, border, correction)
        if hit is None or not 0 <= hit[0] < n_valid or hit[0] in found:
            continue
        q, good = refine_junctions(img, hit[1], spacing_px=gap)
        q[~good] = np.nan
        found[hit[0]] = q


def _proposals(img: np.ndarray, scale: float = 1.0):
    """Images aruco proposes quads on at ``scale``: ``img`` and :func:`split_junctions` of it; at 2,
    both of ``img`` upsampled twice (cubic), where aruco finds more of the small, foreshortened tags at
    a fisheye's rim (on the 195 deg fisheye's partial views of a 4x4 grid: 96 % instead of 92 % of the
    corners of whole tags within 100 deg); computed lazily."""
    import cv2

    if scale == 1.0:
        yield img
        yield split_junctions(img)
    else:
        up = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        yield split_junctions(up)
        yield up


#: the encoding gamma :func:`linearized` undoes (most cameras' and sRGB's, and the renders')
GAMMA = 2.2


def linearized(gray: np.ndarray, gamma: float = GAMMA) -> np.ndarray:
    """``255 (gray / 255) ** gamma`` (float32): the image's radiance where it was encoded with
    ``gamma``. A blur acts on radiance, before the encoding: encoded, a 2 px black bit between white
    ones blurred by 1.2 px reads grey above the midpoint of black and white (white blooms) and the
    tag does not decode; in radiance it stays below (on the 195 deg fisheye with 1.2 px blur, of
    125 tags read on their exact corners: 5 as encoded, 74 in radiance, none wrong)."""
    lut = (255.0 * (np.arange(256) / 255.0) ** gamma).astype(np.float32)
    return lut[np.asarray(gray, np.uint8)]


def split_junctions(gray: np.ndarray, share: float = 0.4) -> np.ndarray:
    """A copy of ``gray`` with its strong X-junctions painted white, so black squares that touch at a
    corner no longer form one contour: pixels whose Hessian determinant (sigma 1 px) is below ``share``
    of its 99.9th percentile of negative values (saddles)."""
    import cv2

    b = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    xx = cv2.Sobel(b, cv2.CV_32F, 2, 0, ksize=3)
    yy = cv2.Sobel(b, cv2.CV_32F, 0, 2, ksize=3)
    xy = cv2.Sobel(b, cv2.CV_32F, 1, 1, ksize=3)
    saddle = xy * xy - xx * yy
    top = np.percentile(saddle, 99.9)
    out = gray.copy()
    if top > 0:
        out[saddle > share * top] = 255
    return out


def read_bits(gray: np.ndarray, quad: np.ndarray, dictionary, border_bits: int, correction: float,
              cell_px: int = 6, bows: np.ndarray | None = None) -> tuple[int, np.ndarray] | None:
    """Decode the marker on ``quad`` ``(4, 2)`` (its outer corners, clockwise in the image): ``(id,
    corners, rotation)`` with the corners rotated into OpenCV's order (the marker's printed top-left
    first: ``corners = np.roll(quad, rotation, axis=0)``), or None. Cells are sampled on the
    homography of the quad (their middle ``cell_px / 2`` squared), split at the midpoint of the darkest
    and lightest cell; the border must be black (at most one cell in 8 wrong). ``bows`` ``(4, 2)``
    (:func:`side_bows`, px): the sides' middles off the homography's; each bow is added along its side
    as a parabola (0 at the corners) and blended linearly across the patch (a Coons patch of the
    residuals), so that the cells follow sides bent by a fisheye's distortion."""
    import cv2

    n = dictionary.markerSize + 2 * border_bits
    side = n * cell_px
    if bows is None:
        dst = np.array([[0, 0], [side, 0], [side, side], [0, side]], np.float32) - 0.5
        H = cv2.getPerspectiveTransform(quad.astype(np.float32), dst)
        patch = cv2.warpPerspective(gray, H, (side, side), flags=cv2.INTER_LINEAR).astype(float)
    else:  # the homography, plus each side's bow blended over the patch (a Coons patch of the residuals)
        sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
        H = cv2.getPerspectiveTransform(sq, quad.astype(np.float32))
        u, v = np.meshgrid((np.arange(side) + 0.5) / side, (np.arange(side) + 0.5) / side)
        uv = np.stack([u, v], -1).reshape(1, -1, 2).astype(np.float32)
        xy = cv2.perspectiveTransform(uv, H)[0].reshape(side, side, 2).astype(float)
        b = np.asarray(bows, float)
        hu, hv = (4 * u * (1 - u))[..., None], (4 * v * (1 - v))[..., None]
        xy += (1 - v)[..., None] * hu * b[0] + u[..., None] * hv * b[1] + v[..., None] * hu * b[2] \
            + (1 - u)[..., None] * hv * b[3]
        patch = cv2.remap(np.asarray(gray, np.float32), xy[..., 0].astype(np.float32), xy[..., 1].astype(np.float32),
                          cv2.INTER_LINEAR).astype(float)
    m = cell_px // 4
    cells = patch.reshape(n, cell_px, n, cell_px)[:, m : cell_px - m, :, m : cell_px - m].mean(axis=(1, 3))
    lo, hi = cells.min(), cells.max()
    if hi - lo < 20:
        return None
    bits = (cells > 0.5 * (lo + hi)).astype(np.uint8)
    border = np.ones_like(bits, bool)
    border[border_bits:-border_bits, border_bits:-border_bits] = False
    if bits[border].sum() > border.sum() / 8:
        return None
    ok, idx, rotation = dictionary.identify(bits[border_bits:-border_bits, border_bits:-border_bits], correction)
    if not ok:
        return None
    return int(idx), np.roll(quad, int(rotation), axis=0).copy(), int(rotation)


def side_bows(gray: np.ndarray, quad: np.ndarray, reach: float = 0.15, n: int = 61) -> np.ndarray:
    """``(4, 2)``: how far the middle of each side of ``quad`` (its outer corners, in the order of
    :func:`read_bits`; sides 0-1, 1-2, 2-3, 3-0) lies from where the quad's homography puts it, px.
    The side is the edge between the tag's black border (inside) and the light gap (outside), found
    as the strongest dark-to-light step along the side's normal within ``reach`` of the tag side;
    under a fisheye's distortion the sides bend and the homography misplaces the cells by a bit."""
    import cv2

    sub, off = crop_around(gray, np.asarray(quad, float), margin=8)
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    H = cv2.getPerspectiveTransform(sq, (np.asarray(quad, float) - off).astype(np.float32))
    mids = np.array([[0.5, 0], [1, 0.5], [0.5, 1], [0, 0.5]])
    inward = np.array([[0, 1], [-1, 0], [0, -1], [1, 0]], float)
    t = np.linspace(-reach, reach, n)
    line = mids[:, None] + t[None, :, None] * inward[:, None]  # (4, n, 2): outside (t < 0) to inside
    px = cv2.perspectiveTransform(line.reshape(1, -1, 2).astype(np.float32), H)[0].reshape(4, n, 2)
    blurred = cv2.GaussianBlur(np.asarray(sub, np.float32), (0, 0), 1.0)
    vals = cv2.remap(blurred, px[..., 0].astype(np.float32), px[..., 1].astype(np.float32), cv2.INTER_LINEAR)
    step = -np.gradient(vals, axis=1)  # light outside to dark inside: positive
    bows = np.zeros((4, 2))
    for s in range(4):
        j = int(np.argmax(step[s]))
        if step[s, j] <= 0 or j in (0, n - 1):
            continue  # no step, or at the end of the search: leave the side straight
        # the step's centroid over its peak (bilinear samples make the gradient flat within a pixel)
        lo, hi = j, j
        while lo > 0 and step[s, lo - 1] >= 0.5 * step[s, j]:
            lo -= 1
        while hi < n - 1 and step[s, hi + 1] >= 0.5 * step[s, j]:
            hi += 1
        wgt = step[s, lo : hi + 1]
        f = float(np.sum(wgt * np.arange(lo, hi + 1)) / np.sum(wgt))
        k0 = int(np.clip(np.floor(f), 0, n - 2))
        edge = px[s, k0] + (f - k0) * (px[s, k0 + 1] - px[s, k0])
        bows[s] = edge - px[s, n // 2]
    return bows


def _grid(target: dict) -> tuple[int, int, int]:
    cols, rows = (int(x) for x in target.get("tags", (6, 6)))
    return cols, rows, int(target.get("black_border_bits", 2))


def detect_aprilgrid_points(gray: np.ndarray, target: dict, saddle: bool = True,
                            flips: tuple[bool, ...] = (False, True), grid: bool = True) -> np.ndarray | None:
    """One row per AprilGrid point ``(4 cols rows, 2)``, NaN where its tag was not decoded; None: no tag.

    ``saddle``: quads refined to their junctions and decoded again (:func:`decode_markers`), else
    OpenCV's own markers and sub-pixel corners. ``flips``: decode the image (False) and/or its flip.
    ``grid`` (with ``saddle``): corners of tags that did not decode added from the decoded ones
    (:func:`complete_from_grid`)."""
    cols, rows, border = _grid(target)
    gray = np.asarray(gray, dtype=np.uint8)
    markers = decode_markers(gray, "DICT_APRILTAG_36h11", detector_parameters(border), cols * rows, saddle, flips,
                             float(target.get("tag_spacing", 0.3)))
    if not markers:
        return None
    out = np.full((4 * cols * rows, 2), np.nan)
    ids = tag_corner_ids(cols, rows)
    for tid, c in markers.items():
        out[ids[tid]] = c
    if saddle and grid:
        out = complete_from_grid(gray, out, cols, rows, float(target.get("tag_spacing", 0.3)))
    return out


register_coded("aprilgrid", detect_aprilgrid_points,
               opencv_description="OpenCV aruco, AprilTag 36h11, its own CORNER_REFINE_SUBPIX corners only",
               omnibench_description="omnibench's aprilgrid detector: OpenCV aruco tags, corners refined by the "
                                     "saddle fit")
