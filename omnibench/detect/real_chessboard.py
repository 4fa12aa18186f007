"""Chessboard detection on real omnidirectional images.

The detector of :mod:`omnibench.detect.chessboard` (``findChessboardCornersSB``
plus a saddle-point refinement) is tuned on renders. Real catadioptric and fisheye
images add what renders lack: a dark or cluttered surround outside the mirror
or lens circle, over-exposed boards whose white squares bloom over the black
ones (neighbouring black squares no longer touch), small boards bent strongly
by the lens, and false grids (OpenCV sometimes returns a grid shifted by one
row onto the board's outer edge). :func:`detect_real` therefore tries a short
list of preprocessings (:data:`ATTEMPTS`, cheap first) and keeps the first
grid that passes the checks below.

Preprocessings:

- ``mask``: everything outside the lens or mirror circle (:func:`lens_circle`)
  becomes the median grey inside it;
- ``clahe``: OpenCV's contrast-limited adaptive histogram equalisation;
- ``perspective``: pinhole patches (160 degrees wide) resampled from the image
  taken as equidistant about the circle centre (``rho = f theta``, ``f`` from
  the circle radius and a guessed half field of view), looking at the centre
  and then around a ring; a board bent by a 190-degree lens is nearly straight
  there. Corners found in a patch are mapped back with the same equations,
  exactly.

Whatever found them, corners are refined on the original image by
:func:`omnibench.detect.saddle.refine_saddle` and then checked:

- the grid is regular: neighbouring spacings along rows and columns differ by
  less than a factor :data:`MAX_SPACING_RATIO` and no cell folds over;
- each corner is an X-junction: on a circle around it (radius a third of the
  local corner spacing) the blurred intensity changes sign four times around
  its mean. An outer board corner (an L-junction) gives two, as does a corner
  lost to blooming. And each corner is the junction itself, not a point near
  it: two edges crossing make the image point-symmetric about the junction,
  so :func:`~omnibench.detect.saddle.junction_asymmetry` on a disc of a fifth
  of the local spacing (3-12 px) must stay below :data:`MAX_ASYMMETRY`. The
  sign-change test alone passes a corner 3-4 px off a wide junction (the
  earlier refinement left Ladybug1 corners 0 and 8 and Fisheye190deg2 corner
  1 there: asymmetry 0.36-0.48, where refined corners of the four real sets
  reach at most 0.17, 99 % below 0.08). Such corners are dropped (NaN: "not
  seen"); the whole grid is rejected when half of an outer row or column
  fails (the signature of a grid shifted onto the board's edge) or when more
  than :data:`MAX_DROPPED_FRACTION` of the corners fail.

Corners come back in OpenCV's pattern order for ``(cols, rows)``: row by row,
``index = row * cols + col``, the target order of omnibench. Which physical
corner is first is the detector's choice (one of the grid's symmetries); each
view has its own pose, so any such labelling is a valid correspondence.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .saddle import junction_asymmetry, refine_saddle


@dataclass(frozen=True)
class Attempt:
    """One preprocessing + finder combination (see the module docstring).

    perspective: guessed half field of view of the lens (radians) for the
    perspective patches, or None for none.
    """

    name: str
    mask: bool = False
    clahe: bool = False
    perspective: float | None = None


ATTEMPTS: tuple[Attempt, ...] = (
    Attempt("plain"),
    Attempt("mask+clahe", mask=True, clahe=True),
    Attempt("mask+clahe perspective 95deg", mask=True, clahe=True, perspective=np.radians(95.0)),
    Attempt("mask+clahe perspective 80deg", mask=True, clahe=True, perspective=np.radians(80.0)),
)
MAX_SPACING_RATIO = 2.5
MAX_DROPPED_FRACTION = 0.25
PATCH_SIZE = 800
PATCH_FOV = np.radians(160.0)
# patch directions: the centre, then six around a ring at this fraction of the half field of view
_RING_FRACTION = 0.5
_RING_AZIMUTHS = np.radians(np.arange(0.0, 360.0, 60.0))
_XCORNER_SAMPLES = 32
_MIN_XCORNER_CONTRAST = 8.0  # grey levels between the brightest and darkest sample
MAX_ASYMMETRY = 0.25  # junction_asymmetry above this: the corner is off its junction


@dataclass
class Detection:
    """What :func:`detect_real` found.

    corners: ``(cols * rows, 2)`` pixels in pattern order, NaN for corners
      dropped by the X-junction check; None when no grid was accepted.
    attempt: the name of the attempt that produced them ("" when none did).
    tried: one line per attempt made, with why it was rejected.
    circle: ``(cx, cy, r)`` of the lens or mirror circle, pixels (None when
      not found or not needed).
    """

    corners: np.ndarray | None
    attempt: str = ""
    tried: list[str] = field(default_factory=list)
    circle: tuple[float, float, float] | None = None

    @property
    def ok(self) -> bool:
        return self.corners is not None

    @property
    def n_seen(self) -> int:
        return 0 if self.corners is None else int(np.all(np.isfinite(self.corners), axis=1).sum())


def lens_circle(gray: np.ndarray) -> tuple[float, float, float] | None:
    """The circle ``(cx, cy, r)`` bounding the lens or mirror image, or None.

    The image is blurred and thresholded halfway between its dark surround
    (2nd percentile) and its median; the largest bright region's outline,
    without the points on the image border (the circle may be cut off), gets
    a least-squares (Kasa) circle fit.
    """
    h, w = gray.shape
    small = cv2.GaussianBlur(gray, (0, 0), max(2.0, min(h, w) / 200.0))
    lo, med = np.percentile(small, [2, 50])
    if med - lo < 10:
        return None
    _, bw = cv2.threshold(small, float(lo + 0.5 * (med - lo)), 255, cv2.THRESH_BINARY)
    bw = cv2.morphologyEx(bw, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (15, 15)))
    contours, _ = cv2.findContours(bw, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea)
    if cv2.contourArea(c) < 0.05 * h * w:
        return None
    c = c.reshape(-1, 2).astype(float)
    c = c[(c[:, 0] > 2) & (c[:, 0] < w - 3) & (c[:, 1] > 2) & (c[:, 1] < h - 3)]
    if len(c) < 20:
        return None
    A = np.column_stack([c[:, 0], c[:, 1], np.ones(len(c))])  # x^2 + y^2 + D x + E y + F = 0
    D, E, F = np.linalg.lstsq(A, -(c[:, 0] ** 2 + c[:, 1] ** 2), rcond=None)[0]
    cx, cy = -D / 2, -E / 2
    r2 = cx * cx + cy * cy - F
    if r2 <= 0:
        return None
    return float(cx), float(cy), float(np.sqrt(r2))


def _masked(gray, circle, margin=4.0):
    h, w = gray.shape
    cx, cy, r = circle
    yy, xx = np.mgrid[0:h, 0:w]
    outside = (xx - cx) ** 2 + (yy - cy) ** 2 > (r + margin) ** 2
    out = gray.copy()
    if (~outside).any():
        out[outside] = np.uint8(np.median(gray[~outside]))
    return out


def _perspective_maps(circle, half_fov, direction, size=PATCH_SIZE, patch_fov=PATCH_FOV):
    """Maps of a pinhole patch looking along ``direction`` ``(theta, phi)``, radians.

    The image is taken as equidistant about the circle centre, ``rho = f theta``
    with ``f = r / half_fov``: a rough model, good enough to straighten a board
    for the finder. ``to_image(u, v)`` maps patch pixels to image pixels with
    the same equations, so corners found in the patch go back exactly.
    """
    from omnibench.conventions import rotvec_to_matrix

    cx, cy, r = circle
    f = r / half_fov
    fp = (size / 2.0) / np.tan(patch_fov / 2.0)
    theta0, phi0 = direction
    R = rotvec_to_matrix(np.array([-np.sin(phi0), np.cos(phi0), 0.0]) * theta0)  # z turned to the direction
    c0 = (size - 1) / 2.0

    def to_image(u, v):
        p = np.stack([(u - c0) / fp, (v - c0) / fp, np.ones_like(u)], axis=-1) @ R.T
        theta = np.arctan2(np.hypot(p[..., 0], p[..., 1]), p[..., 2])
        phi = np.arctan2(p[..., 1], p[..., 0])
        return cx + f * theta * np.cos(phi), cy + f * theta * np.sin(phi)

    uu, vv = np.meshgrid(np.arange(size, dtype=float), np.arange(size, dtype=float))
    mx, my = to_image(uu, vv)
    return mx.astype(np.float32), my.astype(np.float32), to_image


def _find(img, size):
    ok, c = cv2.findChessboardCornersSB(img, size, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    return c.reshape(-1, 2).astype(float) if ok and c is not None else None


def local_spacing(corners: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Distance ``(K,)`` from each grid corner to its nearest grid neighbour, pixels."""
    g = corners.reshape(rows, cols, 2)
    d = np.full((rows, cols), np.inf)
    dx = np.linalg.norm(np.diff(g, axis=1), axis=-1)  # (rows, cols - 1)
    dy = np.linalg.norm(np.diff(g, axis=0), axis=-1)  # (rows - 1, cols)
    d[:, :-1] = np.fmin(d[:, :-1], dx)
    d[:, 1:] = np.fmin(d[:, 1:], dx)
    d[:-1, :] = np.fmin(d[:-1, :], dy)
    d[1:, :] = np.fmin(d[1:, :], dy)
    return d.ravel()


def xcorner_sign_changes(gray: np.ndarray, corners: np.ndarray, radius) -> np.ndarray:
    """Sign changes ``(K,)`` of the blurred intensity around each corner (4 for an X-junction).

    Samples on a circle of ``radius`` (scalar or ``(K,)``, pixels); samples
    within a tenth of the local contrast of the mean keep the previous sign.
    Corners with a contrast under a few grey levels get 0.
    """
    corners = np.asarray(corners, dtype=float).reshape(-1, 2)
    blurred = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    t = np.linspace(0, 2 * np.pi, _XCORNER_SAMPLES, endpoint=False)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (len(corners),)).reshape(-1, 1)
    mx = (corners[:, :1] + r * np.cos(t)[None]).astype(np.float32)
    my = (corners[:, 1:] + r * np.sin(t)[None]).astype(np.float32)
    s = cv2.remap(blurred, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(float)
    contrast = s.max(1) - s.min(1)
    z = s - s.mean(1, keepdims=True)
    live = np.abs(z) >= 0.1 * contrast[:, None]
    changes = np.zeros(len(s), int)
    for i in range(len(s)):
        seq = np.sign(z[i][live[i]])
        if len(seq) > 1:
            changes[i] = int(np.sum(seq != np.roll(seq, 1)))
    changes[~(contrast >= _MIN_XCORNER_CONTRAST)] = 0
    return changes


def grid_problem(corners: np.ndarray, cols: int, rows: int) -> str | None:
    """Why ``corners`` ``(cols * rows, 2)`` is not a plausible chessboard grid, or None."""
    if not np.all(np.isfinite(corners)):
        return "non-finite corners"
    g = corners.reshape(rows, cols, 2)
    for axis, name in ((1, "row"), (0, "column")):
        d = np.linalg.norm(np.diff(g, axis=axis), axis=-1)
        if np.any(d < 1.0):
            return f"two corners closer than 1 px along a {name}"
        ratio = d[:, 1:] / d[:, :-1] if axis == 1 else d[1:, :] / d[:-1, :]
        if ratio.size and (np.max(ratio) > MAX_SPACING_RATIO or np.min(ratio) < 1.0 / MAX_SPACING_RATIO):
            return f"spacing jumps by more than {MAX_SPACING_RATIO:g}x along a {name}"
    a = g[1:, :-1] - g[:-1, :-1]
    b = g[:-1, 1:] - g[:-1, :-1]
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    if not (np.all(cross > 0) or np.all(cross < 0)):
        return "the grid folds over (cells of both orientations)"
    return None


def non_xjunctions(gray: np.ndarray, corners: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Mask ``(K,)`` of the corners that are not X-junctions or lie off them (see the module docstring).

    NaN corners: False.
    """
    ok = np.all(np.isfinite(corners), axis=1)
    spacing = local_spacing(corners, cols, rows)
    bad = np.zeros(len(corners), bool)
    if ok.any():
        bad[ok] = xcorner_sign_changes(gray, corners[ok], np.clip(spacing[ok] / 3.0, 2.0, 12.0)) != 4
        bad[ok] |= junction_asymmetry(gray, corners[ok], np.clip(spacing[ok] / 5.0, 3.0, 12.0)) > MAX_ASYMMETRY
    return bad


def screen_corners(gray: np.ndarray, corners: np.ndarray, cols: int, rows: int) -> tuple[np.ndarray | None, str]:
    """The corners with non-X-junctions set to NaN, or None, and what happened (one line)."""
    problem = grid_problem(corners, cols, rows)
    if problem:
        return None, problem
    bad = non_xjunctions(gray, corners, cols, rows)
    g = bad.reshape(rows, cols)
    for name, line in (("first row", g[0]), ("last row", g[-1]), ("first column", g[:, 0]),
                       ("last column", g[:, -1])):
        if line.mean() >= 0.5:
            return None, f"{int(line.sum())} of {len(line)} corners of the {name} are not X-junctions " \
                         "(a grid shifted onto the board's edge?)"
    if bad.mean() > MAX_DROPPED_FRACTION:
        return None, f"{int(bad.sum())} of {len(bad)} corners are not X-junctions"
    out = corners.copy()
    out[bad] = np.nan
    return out, f"{int(bad.sum())} corners dropped (not X-junctions)" if bad.any() else ""


def _directions(half_fov):
    ring = _RING_FRACTION * half_fov
    return [(0.0, 0.0)] + [(ring, float(a)) for a in _RING_AZIMUTHS]


def detect_real(gray: np.ndarray, inner_corners, attempts: tuple[Attempt, ...] = ATTEMPTS) -> Detection:
    """Find a ``(cols, rows)`` inner-corner chessboard in an 8-bit grey image ``(H, W)``.

    Tries ``attempts`` in order and returns the first grid that passes
    :func:`screen_corners`, refined by the saddle fit on the original image.
    """
    cols, rows = (int(x) for x in inner_corners)
    gray = np.ascontiguousarray(gray, dtype=np.uint8)
    det = Detection(None)
    circle_done = False
    clahe = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8))
    for a in attempts:
        img = gray
        if a.mask or a.perspective:
            if not circle_done:
                det.circle, circle_done = lens_circle(gray), True
            if det.circle is None:
                det.tried.append(f"{a.name}: no lens circle found")
                continue
        if a.mask:
            img = _masked(img, det.circle)
        if a.clahe:
            img = clahe.apply(img)
        views = [(img, None, a.name)]
        if a.perspective:
            views = []
            for d in _directions(a.perspective):
                mx, my, to_image = _perspective_maps(det.circle, a.perspective, d)
                patch = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                  borderValue=int(np.median(img)))
                views.append((patch, to_image, f"{a.name} at ({np.degrees(d[0]):.0f}, {np.degrees(d[1]):.0f}) deg"))
        found_any = False
        for view, to_image, name in views:
            found = _find(view, (cols, rows))
            if found is None:
                continue
            found_any = True
            if to_image is not None:
                found = np.stack(to_image(found[:, 0], found[:, 1]), axis=-1)
            corners, note = screen_corners(gray, refine_saddle(gray, found), cols, rows)
            if corners is None:
                det.tried.append(f"{name}: rejected: {note}")
                continue
            det.tried.append(f"{name}: accepted" + (f" ({note})" if note else ""))
            det.corners, det.attempt = corners, name
            return det
        if not found_any:
            det.tried.append(f"{a.name}: no chessboard found")
    return det


__all__ = ["ATTEMPTS", "Attempt", "MAX_ASYMMETRY", "Detection", "detect_real", "grid_problem", "lens_circle", "screen_corners",
           "xcorner_sign_changes"]
