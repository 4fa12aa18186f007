"""Jeng and Tsai's calibration ring on a mirror's rim (2008, sec. 3.2, Fig. 3), found in the ring image.

The pattern: a bright paper ring whose inner circle is the mirror's rim, with
dark radial marks starting on it; the camera sees it directly (not through
the mirror). Steps, one function each:

1. :func:`_mirror_region`: the bright paper by Otsu's threshold; the dark
   region holding the image centre (the mirror, and the marks joined to it);
2. :func:`_rim_contour`, :func:`_rim_ellipse`: its contour without the image
   border, fitted by an ellipse with the marks' teeth cut away (one-sided,
   tightening: the teeth stand out only outwards);
3. :func:`_subpixel_edges`, :func:`_rim_conic`: sub-pixel edge points (the
   half-level crossing along the ellipse normal, between the mirror's and
   the paper's levels) and the conic through them, outliers dropped: the
   rim's image;
4. :func:`_mark_points`: each tooth outside that conic is a mark; its centre
   line by the darkness-weighted principal axis of its pixels more than
   2 px from the rim (:func:`_mark_axis`), straightened on cross-sections
   (:func:`_centre_line`); the calibration point is where that line meets
   the conic.

Assumes the mirror's image holds the image centre. On 16 spp renders of the
hypercatadioptric examples: 0.022-0.026 px RMS against ``q_true`` (max 0.06
px), analytic and mesh mode; 0.057 px with a room background, shot and read
noise and a 0.7 px defocus. Marks whose calibration point is inside the image
but whose stroke leaves it after a few pixels are not found.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .conic import conic_line_crossing, conic_residual, fit_conic

_MIN_RIM_POINTS = 20
_ELLIPSE_CUTS_PX = (8.0, 4.0, 2.0, 1.5, 1.5)  # teeth beyond this distance outside the ellipse are cut, per fit
_EDGE_STEPS_PX = np.linspace(-4.0, 4.0, 33)  # the profile across the rim, along its normal
_MARK_CLEARANCE_PX = 2.0  # mark pixels count from this far outside the rim (the rim's own edge blurs)
_MIN_TOOTH_AREA_PX = 6


@dataclass(frozen=True)
class _Rim:
    """The rim's image: conic ``k (6,)`` and the sign of its value inside."""

    conic: np.ndarray
    inside_sign: float

    def outside_px(self, p: np.ndarray) -> np.ndarray:
        """Distance ``(N,)`` of ``p (N, 2)`` outside the rim, pixels (negative inside)."""
        return -self.inside_sign * conic_residual(self.conic, p)


def detect_rim_ring(gray: np.ndarray, marks: int = 16) -> tuple[np.ndarray, dict]:
    """Calibration points ``(K, 2)`` (pixels) of the ring in an 8-bit grey image, and a record of the detection.

    No order is given (the caller matches points to marks; ``marks`` is the
    pattern's count, for the record's reader). The record: ``found``,
    ``threshold`` (Otsu's, grey levels) and, when a rim was found,
    ``marks_found``, ``rim_edge_points``, ``rim_rms_px`` (the edge points'
    distance to the conic); else ``reason``.
    """
    import cv2

    img = gray.astype(np.float32)
    thr, bright = cv2.threshold(cv2.GaussianBlur(gray, (3, 3), 0), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    record = {"found": False, "threshold": float(thr)}
    none = np.zeros((0, 2))
    region = _mirror_region(bright)
    if region is None:
        return none, {**record, "reason": "the image centre is bright: no mirror inside a ring"}
    contour = _rim_contour(region)
    if len(contour) < _MIN_RIM_POINTS:
        return none, {**record, "reason": "no ring contour"}
    centre, keep, normal = _rim_ellipse(contour)
    paper = float(np.percentile(img[bright > 0], 75)) if (bright > 0).any() else 255.0
    edge = _subpixel_edges(img, contour[keep], normal[keep], paper)
    if len(edge) < _MIN_RIM_POINTS:
        return none, {**record, "reason": "too few sub-pixel rim edge points"}
    k, edge = _rim_conic(edge)
    rim_rms = float(np.sqrt(np.mean(conic_residual(k, edge) ** 2)))
    rim = _Rim(k, np.sign(conic_residual(k, centre[None]))[0])
    pts = np.asarray(_mark_points(img, region, rim, paper)).reshape(-1, 2)
    return pts, {**record, "found": len(pts) > 0, "marks_found": len(pts), "rim_edge_points": len(edge),
                 "rim_rms_px": rim_rms}


def _sample(img: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Bilinear samples ``(N,)`` of ``img`` at pixels ``p (..., 2)`` (the border replicated beyond)."""
    import cv2

    p = np.asarray(p, dtype=np.float32).reshape(-1, 1, 2)
    return cv2.remap(img, p[..., 0], p[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1)


def _mirror_region(bright: np.ndarray) -> np.ndarray | None:
    """The 4-connected dark region ``(H, W)`` (uint8 0/1) holding the image centre, or None (centre bright)."""
    import cv2

    H, W = bright.shape
    n, lab = cv2.connectedComponents((bright == 0).astype(np.uint8), connectivity=4)
    centre = lab[H // 2, W // 2]
    return None if centre == 0 else (lab == centre).astype(np.uint8)


def _rim_contour(region: np.ndarray) -> np.ndarray:
    """The region's outer contour ``(N, 2)`` (pixels), without the points within 3 px of the image border."""
    import cv2

    H, W = region.shape
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=len).reshape(-1, 2).astype(float)
    return c[(c[:, 0] > 2) & (c[:, 0] < W - 3) & (c[:, 1] > 2) & (c[:, 1] < H - 3)]


def _rim_ellipse(c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ellipse fitted to contour ``c (N, 2)`` with the teeth cut: its centre ``(2,)``, the mask ``(N,)`` of the
    contour points kept, and the ellipse's outward unit normal ``(N, 2)`` at each contour point."""
    import cv2

    keep = np.ones(len(c), bool)
    for tol in _ELLIPSE_CUTS_PX:
        (ex, ey), (ea, eb), ang = cv2.fitEllipse(c[keep].astype(np.float32))
        t = np.radians(ang)
        rot = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
        loc = (c - [ex, ey]) @ rot.T
        rho = np.hypot(loc[:, 0] / (0.5 * ea), loc[:, 1] / (0.5 * eb))
        scale = 0.25 * (ea + eb)
        keep = (rho - 1.0) * scale < tol
    normal = np.stack([loc[:, 0] / (0.5 * ea) ** 2, loc[:, 1] / (0.5 * eb) ** 2], -1) @ rot
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    return np.array([ex, ey]), keep, normal


def _subpixel_edges(img: np.ndarray, points: np.ndarray, normals: np.ndarray, paper: float) -> np.ndarray:
    """Sub-pixel rim points ``(M, 2)``: along each normal, the one crossing of the level half-way between
    the mirror side and the paper side; points without a clean step (a mark, the image border) are skipped."""
    steps = _EDGE_STEPS_PX
    edge = []
    for p, nrm in zip(points, normals):
        prof = _sample(img, p + steps[:, None] * nrm)
        lo, hi = prof[:8].mean(), prof[-8:].mean()
        if hi - lo < 0.3 * paper:
            continue
        level = 0.5 * (lo + hi)
        above = np.flatnonzero((prof[:-1] < level) & (prof[1:] >= level))
        if len(above) != 1:
            continue
        i = above[0]
        s = steps[i] + (level - prof[i]) / (prof[i + 1] - prof[i]) * (steps[1] - steps[0])
        edge.append(p + s * nrm)
    return np.asarray(edge)


def _rim_conic(edge: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The conic ``(6,)`` through the rim's edge points ``(M, 2)``, refitted twice without its outliers
    (corners where a mark meets the rim), and the points kept."""
    k = fit_conic(edge)
    for _ in range(2):
        r = np.abs(conic_residual(k, edge))
        edge = edge[r < max(3.0 * np.median(r) * 1.4826, 0.05)]
        k = fit_conic(edge)
    return k, edge


def _mark_points(img: np.ndarray, region: np.ndarray, rim: _Rim, paper: float) -> list[np.ndarray]:
    """The calibration point ``(2,)`` of each mark: the teeth of ``region`` more than 2 px outside the rim."""
    import cv2

    vv, uu = np.nonzero(region)
    out = rim.outside_px(np.stack([uu, vv], -1).astype(float)) > _MARK_CLEARANCE_PX
    tooth = np.zeros_like(region)
    tooth[vv[out], uu[out]] = 1
    nt, tlab, stats, _ = cv2.connectedComponentsWithStats(tooth, connectivity=8)
    darkness = np.clip((paper - img) / max(paper - float(np.percentile(img, 1)), 1e-6), 0.0, 1.0)
    found = []
    for j in range(1, nt):
        if stats[j][4] < _MIN_TOOTH_AREA_PX:
            continue
        point = _mark_point(tlab == j, darkness, rim)
        if point is not None:
            found.append(point)
    return found


def _mark_point(tooth: np.ndarray, darkness: np.ndarray, rim: _Rim) -> np.ndarray | None:
    """Where the centre line of one tooth (mask ``(H, W)``) meets the rim, or None (not a mark)."""
    import cv2

    H, W = darkness.shape
    m = cv2.dilate(tooth.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    yy, xx = np.nonzero(m)
    q = np.stack([xx, yy], -1).astype(float)
    sel = (rim.outside_px(q) > _MARK_CLEARANCE_PX) & (xx > 0) & (xx < W - 1) & (yy > 0) & (yy < H - 1)
    wgt = darkness[yy[sel], xx[sel]]
    if wgt.sum() < 3:
        return None
    q = q[sel]
    axis = _mark_axis(q, wgt)
    if axis is None:
        return None
    mu, dvec = _centre_line(darkness, rim, q, *axis)
    return conic_line_crossing(rim.conic, mu, dvec)


def _mark_axis(q: np.ndarray, wgt: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Darkness-weighted centroid ``(2,)``, long axis ``(2,)`` and variance across it (px^2) of the pixels
    ``q (N, 2)`` weighted by ``wgt (N,)``; None when the blob is not elongated (4:1 variance): not a mark."""
    mu = (wgt[:, None] * q).sum(0) / wgt.sum()
    cov = np.einsum("n,ni,nj->ij", wgt, q - mu, q - mu) / wgt.sum()
    evals, evecs = np.linalg.eigh(cov)
    if evals[1] < 4.0 * evals[0]:
        return None
    return mu, evecs[:, 1], evals[0]


def _centre_line(darkness: np.ndarray, rim: _Rim, q: np.ndarray, mu: np.ndarray, dvec: np.ndarray,
                 across_var: float) -> tuple[np.ndarray, np.ndarray]:
    """The mark's centre line ``(point, unit direction)``: the line through the darkness centroids of its
    cross-sections, fitted twice.

    Only sections lying wholly in the image and on the paper count (a mark cut
    by the image border has a lopsided blob, not a lopsided section).
    """
    half = 3.0 * np.sqrt(max(across_var, 0.25)) + 3.0
    offs = np.arange(-half, half + 1e-9, 0.25)
    along = (q - mu) @ dvec
    t_s = np.arange(along.min() + 1.0, along.max() - 1.0, 1.0)
    for _ in range(2):
        nvec = np.array([-dvec[1], dvec[0]])
        ok, wts = _cross_sections(darkness, rim, mu, dvec, nvec, t_s, offs)
        if ok.sum() < 3:
            break
        cen = (wts[ok] * offs).sum(axis=1) / wts[ok].sum(axis=1)
        beta, alpha = np.polyfit(t_s[ok], cen, 1)
        mu = mu + alpha * nvec
        dvec = (dvec + beta * nvec) / np.hypot(1.0, beta)
        along = (q - mu) @ dvec
        t_s = np.arange(along.min() + 1.0, along.max() - 1.0, 1.0)
    return mu, dvec


def _cross_sections(darkness: np.ndarray, rim: _Rim, mu, dvec, nvec, t_s: np.ndarray,
                    offs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Darkness ``(T, S)`` sampled on the sections ``mu + t dvec + o nvec`` (``t`` in ``t_s (T,)``, ``o`` in
    ``offs (S,)``) and which sections ``(T,)`` are usable: wholly in the image and outside the rim, light at
    both ends, dark enough in all."""
    H, W = darkness.shape
    sec = mu + t_s[:, None, None] * dvec + offs[None, :, None] * nvec  # (T, S, 2)
    flat = sec.reshape(-1, 2)
    ok = ((flat[:, 0] >= 0) & (flat[:, 0] <= W - 1) & (flat[:, 1] >= 0) & (flat[:, 1] <= H - 1)
          & (rim.outside_px(flat) > _MARK_CLEARANCE_PX)).reshape(len(t_s), -1).all(axis=1)
    wts = _sample(darkness, flat).reshape(len(t_s), -1)
    ok &= (wts[:, 0] < 0.2) & (wts[:, -1] < 0.2) & (wts.sum(axis=1) > 1.0)
    return ok, wts
