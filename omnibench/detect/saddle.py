"""Sub-pixel X-junctions (chessboard corners, tag corners): the saddle point of a local quadratic fit.

A corner moves to the stationary point of a quadratic surface fitted by
least squares to the Gaussian-blurred (``sigma``, 1 px) intensity in a square
window about it; the fit is redone about the new place until the step is
below :data:`TOL_PX`.

Why two windows. A window of ``radius`` 3 px is what makes the fit accurate on
renders (0.048 px RMS against ``q_true`` on the quick suite's rigs, max 0.12 px,
where ``findChessboardCornersSB`` alone gave 0.10 px, max 0.59, and
``cornerSubPix`` 0.12 px: a small window is not biased by the board's
curvature). But it sees only 3 px: a start 3 px or more off a wide, blurred
junction (a large square on a real wide-angle image) or between the two tips
of a bloomed junction (white squares grown over the black ones) gives a fit
whose stationary point lies outside the window, or no saddle at all, and the
old refinement kept such corners where ``findChessboardCornersSB`` left them
(Ladybug1 corners 0 and 8, Fisheye190deg2 corner 1 of the OCamCalib sets:
2.7-4.1 px off). Hence coarse to fine:

1. coarse: a window of radius ``COARSE_FRACTION`` x the local corner spacing
   (the distance to the nearest other corner of ``corners``, or
   ``spacing_px``), clipped to ``[radius, COARSE_MAX_RADIUS]``. Two straight
   edges crossing make a pattern point-symmetric about the junction, so a
   window centred on it has no linear terms: the junction is the fit's fixed
   point for any window size, and a wide window draws in starts from far
   away (a bloomed junction's two tips are symmetric about their midpoint,
   which is where it settles);
2. fine: the ``radius`` window from there, for the accuracy. A fine stage
   that ends more than ``radius`` px from the coarse result (it slid along an
   edge) is undone;
3. the choice: the fine window can also slide off a bloomed junction (the
   white bridge between the tips is no saddle), and the wide one can be drawn
   off by a neighbouring edge. So the result of 2 is compared with the fine
   window run from the start alone, the coarse result and the start itself
   by :func:`junction_asymmetry` (a disc of ``SYMMETRY_FRACTION`` x the
   spacing): another candidate replaces it only when clearly more
   point-symmetric (below ``SWITCH_RATIO`` of its score). Where even the
   best of them scores above ``SYMMETRY_FALLBACK`` (the saddle fits found no
   junction: on a strongly bloomed board the dark squares are blobs apart,
   white between, no saddle), the centre of point symmetry itself
   (:func:`_symmetry_centre`, Gauss-Newton on ``I(p + x) - I(p - x)``) is a
   candidate too (sought from that result and from the start). Not
   everywhere: on bent edges it is biased more than the small saddle fit
   (0.22 against 0.07 px on the test's curved junction). Guards: a coarse
   stage that drifts more than its radius from the start is undone, and a
   candidate farther from the start than the coarse radius, or on a flatter
   patch (disc intensity range under half the start's: a flat patch is
   symmetric too), cannot win.

Each stage iterates to :data:`TOL_PX` (at most ``max_iterations`` steps). A
step is taken only where the fit is a saddle (negative Hessian determinant)
and its stationary point lies inside the window; a corner whose fit is not
keeps its place. ``method="legacy"`` is the earlier refinement (radius 3,
``iterations`` fixed steps, no coarse stage, no choice), kept for
comparisons (``tests/test_saddle.py``).

Measured (issue 16; ``tests/test_saddle.py`` repeats the real corners, the
stall, the curved and the bloomed junctions, and the detector benchmark the
blur sweep): the three
real corners above now lie 0.27, 0.44 and 0.53 px from the toolbox's; clean
renders of the quick suite's rigs (6 views each, 9 x 6 board): RMS against
``q_true`` 0.046-0.052 px as before (+-0.001); with a 3 px defocus blur
0.11-0.23 px (max 0.5-0.8) where the earlier refinement gave 0.12-0.26 (max
0.6-2.0); over-exposed (x3) and blurred (1.5 px) fisheye renders, whose
white squares bloom: 0.07 px (max 0.23) against 0.71 (max 2.2, 18 corners
beyond 1 px).

Pixels: OpenCV's convention (integer coordinates at pixel centres), ``(K, 2)``
as ``(u, v)``; NaN rows stay NaN.
"""

from __future__ import annotations

import numpy as np

TOL_PX = 0.005  # a stage stops once every step is below this, pixels
MAX_ITERATIONS = 20  # per stage
COARSE_FRACTION = 0.25  # coarse window radius / local corner spacing
COARSE_MAX_RADIUS = 12  # px
SYMMETRY_FRACTION = 0.2  # radius of the point-symmetry disc / local corner spacing
SYMMETRY_FALLBACK = 0.06  # asymmetry above which the centre of point symmetry is a candidate too
SWITCH_RATIO = 0.7  # another candidate replaces the coarse-to-fine result when its asymmetry is below this share
METHODS = ("coarse-to-fine", "legacy")


def refine_saddle(gray: np.ndarray, corners: np.ndarray, radius: int = 3, sigma: float = 1.0,
                  iterations: int = 3, *, spacing_px=None, method: str = "coarse-to-fine",
                  max_iterations: int = MAX_ITERATIONS) -> np.ndarray:
    """X-junctions ``(K, 2)`` (pixels) refined to the saddle of a local quadratic fit (see the module docstring).

    ``gray``: ``(H, W)`` image (any real dtype). ``radius``: the fine
    window's half size, px. ``spacing_px``: the local corner spacing, px
    (scalar or ``(K,)``); None: each corner's distance to its nearest other
    corner (no coarse stage for a lone corner). ``iterations``: the legacy
    method's fixed step count; the coarse-to-fine stages iterate to
    :data:`TOL_PX`, at most ``max_iterations`` steps each.
    """
    import cv2

    if method not in METHODS:
        raise ValueError(f"refine_saddle: unknown method {method!r}; valid: {', '.join(METHODS)}")
    blurred = cv2.GaussianBlur(np.asarray(gray).astype(np.float32), (0, 0), sigma)
    c = np.asarray(corners, dtype=float).reshape(-1, 2).copy()
    live = np.all(np.isfinite(c), axis=1)
    if method == "legacy":
        c[live] = _fit_steps(blurred, c[live], radius, iterations, tol=0.0)
        return c
    spacing = _spacing(c, live) if spacing_px is None else np.broadcast_to(
        np.asarray(spacing_px, dtype=float), (len(c),)).copy()
    coarse_r = np.clip(np.rint(COARSE_FRACTION * np.nan_to_num(spacing, nan=0.0, posinf=0.0)),
                       radius, COARSE_MAX_RADIUS).astype(int)
    for r in np.unique(coarse_r[live]):
        if r > radius:
            sel = np.flatnonzero(live & (coarse_r == r))
            moved = _fit_steps(blurred, c[sel], int(r), max_iterations, TOL_PX)
            kept = np.linalg.norm(moved - c[sel], axis=1) <= r  # drifted out of its first window: undone
            c[sel[kept]] = moved[kept]
    coarse = c.copy()
    c[live] = _fit_steps(blurred, c[live], radius, max_iterations, TOL_PX)
    slid = live & (np.linalg.norm(c - coarse, axis=1) > radius)
    c[slid] = coarse[slid]
    if not live.any():
        return c
    # the other candidates: the fine window from the start itself, the coarse result, the start
    start = np.asarray(corners, dtype=float).reshape(-1, 2)
    plain = start.copy()
    plain[live] = _fit_steps(blurred, start[live], radius, max_iterations, TOL_PX)
    sym_r = np.clip(np.nan_to_num(SYMMETRY_FRACTION * spacing, nan=radius, posinf=radius), radius,
                    COARSE_MAX_RADIUS)[live]
    k = np.flatnonzero(live)
    reach = np.maximum(coarse_r[k], radius)  # no candidate farther than this from the start
    span0 = _asymmetry(blurred, start[k], sym_r, span=True)[1]

    def score(p):  # a candidate off the start's reach, or on a flatter patch (a flat patch is symmetric), loses
        a, sp = _asymmetry(blurred, p, sym_r, span=True)
        return np.where((np.linalg.norm(p - start[k], axis=1) <= reach) & (sp >= 0.5 * span0), a, np.inf)

    best = score(c[k])
    # the saddle fits found no junction: the centre of point symmetry, sought from their result and the start
    lost = ~(best <= SYMMETRY_FALLBACK)
    centres = [c[k].copy(), start[k].copy()]
    if lost.any():
        for ce in centres:
            ce[lost] = _symmetry_centre(blurred, ce[lost], sym_r[lost], max_iterations)
    others = [plain[k], coarse[k], start[k]] + centres
    scores = np.stack([score(o) for o in others])
    pick = np.argmin(scores, axis=0)
    low = scores[pick, np.arange(len(k))]
    swap = (low < SWITCH_RATIO * best) | (~np.isfinite(best) & np.isfinite(low))
    for j, o in enumerate(others):
        sel = swap & (pick == j)
        c[k[sel]] = o[sel]
    return c


def junction_asymmetry(gray: np.ndarray, corners: np.ndarray, radius, sigma: float = 1.0) -> np.ndarray:
    """How far ``(K,)`` each point is from a centre of point symmetry of the blurred image (0: exactly one).

    Two straight edges crossing (an X-junction, bloomed or not) make the
    intensity point-symmetric about the junction: ``I(p + x) = I(p - x)``.
    The score is the RMS of ``I(p + x) - I(p - x)`` over a disc of ``radius``
    px (scalar or ``(K,)``), divided by the disc's intensity range; a point
    off the junction by ``delta`` scores about ``sqrt(delta / radius)`` times a
    constant, a true junction only its noise and its edges' curvature.
    """
    import cv2

    blurred = cv2.GaussianBlur(np.asarray(gray).astype(np.float32), (0, 0), sigma)
    c = np.asarray(corners, dtype=float).reshape(-1, 2)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (len(c),))
    return _asymmetry(blurred, c, r)


# a disc of unit radius, sampled on a polar grid (half of it: the other half is the mirror image)
_RR, _TT = np.meshgrid(np.linspace(0.15, 1.0, 8), np.linspace(0.0, np.pi, 24, endpoint=False))
_UX, _UY = (_RR * np.cos(_TT)).ravel(), (_RR * np.sin(_TT)).ravel()


def _symmetry_centre(blurred: np.ndarray, c: np.ndarray, radius: np.ndarray, steps: int) -> np.ndarray:
    """``c`` ``(K, 2)`` moved by Gauss-Newton to the centre of point symmetry on a disc of ``radius`` ``(K,)``.

    Minimises ``sum (I(p + x) - I(p - x))^2`` over the disc's samples ``x``;
    a step is at most a third of the radius, and the result at most the
    radius from ``c`` (else ``c`` is kept). Where the saddle fit has nothing
    to hold on to (a bloomed junction: dark blobs apart, white between), the
    symmetry still defines the junction.
    """
    import cv2

    gx = cv2.Sobel(blurred, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    gy = cv2.Sobel(blurred, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
    p = c.copy()
    r = np.asarray(radius, dtype=float).reshape(-1, 1)
    dx, dy = r * _UX[None], r * _UY[None]

    def at(img, x, y):
        return cv2.remap(img, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE).astype(float)

    for _ in range(steps):
        ax, ay, bx, by = p[:, :1] + dx, p[:, 1:] + dy, p[:, :1] - dx, p[:, 1:] - dy
        res = at(blurred, ax, ay) - at(blurred, bx, by)
        jx = at(gx, ax, ay) - at(gx, bx, by)
        jy = at(gy, ax, ay) - at(gy, bx, by)
        h11, h12, h22 = (jx * jx).sum(1), (jx * jy).sum(1), (jy * jy).sum(1)
        g1, g2 = (jx * res).sum(1), (jy * res).sum(1)
        det = h11 * h22 - h12 * h12
        ok = det > 1e-9 * np.maximum(h11 + h22, 1e-12) ** 2
        det = np.where(ok, det, 1.0)
        step = -np.stack([(h22 * g1 - h12 * g2) / det, (h11 * g2 - h12 * g1) / det], -1)
        size = np.linalg.norm(step, axis=1)
        limit = r[:, 0] / 3.0
        step *= np.where(size > limit, limit / np.maximum(size, 1e-12), 1.0)[:, None]
        step[~ok] = 0.0
        p += step
        if np.all(size < TOL_PX):
            break
    far = np.linalg.norm(p - c, axis=1) > r[:, 0]
    p[far] = c[far]
    return p


def _asymmetry(blurred: np.ndarray, c: np.ndarray, radius: np.ndarray, span: bool = False):
    """:func:`junction_asymmetry` on the blurred image; ``span=True``: also the discs' intensity ranges ``(K,)``."""
    import cv2

    out = np.full(len(c), np.nan)
    spans = np.full(len(c), np.nan)
    ux, uy = _UX, _UY
    ok = np.all(np.isfinite(c), axis=1)
    k = np.flatnonzero(ok)
    if len(k) == 0:
        return (out, spans) if span else out
    r = np.asarray(radius, dtype=float)[k, None]
    mx, my = c[k, :1] + r * ux[None], c[k, 1:] + r * uy[None]
    nx, ny = c[k, :1] - r * ux[None], c[k, 1:] - r * uy[None]
    a = cv2.remap(blurred, mx.astype(np.float32), my.astype(np.float32), cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_REPLICATE).astype(float)
    b = cv2.remap(blurred, nx.astype(np.float32), ny.astype(np.float32), cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_REPLICATE).astype(float)
    both = np.concatenate([a, b], axis=1)
    spans[k] = both.max(1) - both.min(1)
    out[k] = np.sqrt(np.mean((a - b) ** 2, axis=1)) / np.maximum(spans[k], 1e-9)
    return (out, spans) if span else out


def _spacing(c: np.ndarray, live: np.ndarray) -> np.ndarray:
    """Distance ``(K,)`` from each corner to its nearest other live corner, px (inf for a lone corner)."""
    out = np.full(len(c), np.inf)
    idx = np.flatnonzero(live)
    p = c[idx]
    for s in range(0, len(p), 512):  # blocks: K^2 distances without a K x K array at once
        d = np.linalg.norm(p[s:s + 512, None, :] - p[None, :, :], axis=-1)
        d[np.arange(d.shape[0]), np.arange(s, s + d.shape[0])] = np.inf
        out[idx[s:s + 512]] = d.min(axis=1) if d.shape[1] else np.inf
    return out


def _fit_steps(blurred: np.ndarray, c: np.ndarray, radius: int, steps: int, tol: float) -> np.ndarray:
    """``c`` ``(K, 2)`` moved up to ``steps`` times to the saddle of the window fit; stops when all steps < ``tol``."""
    import cv2

    c = c.copy()
    if len(c) == 0:
        return c
    ys, xs = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    xs, ys = xs.ravel().astype(float), ys.ravel().astype(float)
    A = np.stack([xs**2, xs * ys, ys**2, xs, ys, np.ones_like(xs)], axis=1)
    pinv = np.linalg.pinv(A)
    moving = np.ones(len(c), bool)
    for _ in range(steps):
        k = np.flatnonzero(moving)
        if len(k) == 0:
            break
        mapx = (c[k, :1] + xs[None]).astype(np.float32)
        mapy = (c[k, 1:] + ys[None]).astype(np.float32)
        w = cv2.remap(blurred, mapx, mapy, cv2.INTER_LINEAR).astype(float)  # (k, window)
        a, b, cc, d, e, _ = pinv @ w.T
        det = 4 * a * cc - b * b
        ok = np.abs(det) > 1e-12
        det = np.where(ok, det, 1.0)
        step = np.stack([(-2 * cc * d + b * e) / det, (b * d - 2 * a * e) / det], -1)
        size = np.linalg.norm(step, axis=-1)
        ok &= (det < 0) & (size < radius)  # a saddle, inside the window
        c[k[ok]] += step[ok]
        if tol > 0:
            moving[k[~ok | (size < tol)]] = False
    return c
