"""Observations from a dataset folder: ``points`` and ``images`` modes.

See :mod:`omnibench.observations` for what a method receives. This module
is the only place that turns a dataset into observations, so every method sees
the same corners.

Corner detection (``images`` mode): OpenCV's ``findChessboardCornersSB``
(exhaustive, accuracy flags) finds the board; each corner is then refined by a
saddle-point fit: a quadratic surface fitted by least squares to the
Gaussian-blurred (sigma 1 px) intensity in a (2r+1)^2 window, moved to the
surface's stationary point, three times. On the renders of the quick suite's
rigs this gave 0.048 px RMS against ``q_true`` (max 0.12 px), where
``findChessboardCornersSB`` alone gave 0.10 px (max 0.59) and ``cornerSubPix``
(3 or 5 px windows) 0.12 px: a local saddle fit is not biased by the board's
curvature (``bench/detection_accuracy.py`` measures it).
"""

from __future__ import annotations

import numpy as np

from .dataset import Dataset
from .errors import ConfigError
from .observations import Observations, ViewObservation

MODES = ("points", "images", "corners")


def refine_saddle(gray: np.ndarray, corners: np.ndarray, radius: int = 3, sigma: float = 1.0,
                  iterations: int = 3) -> np.ndarray:
    """Refine chessboard corners ``(K, 2)`` to the saddle of a local quadratic fit."""
    import cv2

    blurred = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), sigma)
    ys, xs = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    xs, ys = xs.ravel().astype(float), ys.ravel().astype(float)
    A = np.stack([xs**2, xs * ys, ys**2, xs, ys, np.ones_like(xs)], axis=1)
    pinv = np.linalg.pinv(A)
    c = np.asarray(corners, dtype=float).reshape(-1, 2).copy()
    for _ in range(iterations):
        mapx = (c[:, :1] + xs[None]).astype(np.float32)
        mapy = (c[:, 1:] + ys[None]).astype(np.float32)
        w = cv2.remap(blurred, mapx, mapy, cv2.INTER_LINEAR).astype(float)  # (K, window)
        a, b, cc, d, e, _ = pinv @ w.T
        det = 4 * a * cc - b * b
        ok = np.abs(det) > 1e-12
        det = np.where(ok, det, 1.0)
        sx = (-2 * cc * d + b * e) / det
        sy = (b * d - 2 * a * e) / det
        step = np.stack([sx, sy], -1)
        ok &= (det < 0) & (np.linalg.norm(step, axis=-1) < radius)  # a saddle, inside the window
        c[ok] += step[ok]
    return c


def detect_chessboard(gray: np.ndarray, inner_corners) -> np.ndarray | None:
    """Corners ``(cols * rows, 2)`` found in an 8-bit grey image, or None."""
    import cv2

    cols, rows = (int(x) for x in inner_corners)
    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
    if not ok or corners is None:
        return None
    return refine_saddle(gray, corners.reshape(-1, 2))


def detect_target(gray: np.ndarray, target: dict, real: bool = False) -> np.ndarray | None:
    """The target's points ``(N, 2)`` found in an image (NaN rows: found but rejected), or None.

    By target kind: chessboard (real images: the real-image detector of
    ``interop/detect.py``, with masks, contrast and perspective patches),
    circle grid, or corner cube (three chessboards, in detection order:
    matched to the faces by nearest ``q_true``).
    """
    kind = target.get("kind", "chessboard")
    if kind == "chessboard":
        if real:
            from omnibench.interop.detect import detect_real

            return detect_real(gray, target["inner_corners"]).corners
        return detect_chessboard(gray, target["inner_corners"])
    from omnibench.renderers.detect import detect_chessboards, detect_circle_grid

    if kind == "circle-grid":
        return detect_circle_grid(gray, target["grid"], target.get("asymmetric", False))
    if kind == "corner-cube":
        if real:
            raise ConfigError("corner-cube targets on real images: the faces cannot be told apart without q_true")
        boards = detect_chessboards(gray, target["inner_corners"], 3)
        return np.concatenate(boards) if boards else None
    raise ConfigError(f"no detector for target kind {kind!r}; valid: chessboard, circle-grid, corner-cube")


def match_to_truth(detected: np.ndarray, q_true: np.ndarray, max_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Match detected corners to target points by nearest ``q_true``.

    Never by detection order: through a mirror the image is reversed. Returns
    ``(point_ids, pixels)`` of one-to-one matches closer than ``max_px``.
    """
    visible = np.all(np.isfinite(q_true), axis=-1)
    ids = np.flatnonzero(visible)
    if len(ids) == 0 or len(detected) == 0:
        return np.zeros(0, int), np.zeros((0, 2))
    d = np.linalg.norm(detected[:, None, :] - q_true[ids][None], axis=-1)
    nearest = np.argmin(d, axis=1)
    dist = d[np.arange(len(detected)), nearest]
    keep = dist < max_px
    # one-to-one: drop target points claimed twice
    claimed, counts = np.unique(nearest[keep], return_counts=True)
    dup = set(claimed[counts > 1].tolist())
    keep &= np.array([n not in dup for n in nearest])
    return ids[nearest[keep]], detected[keep]


def target_priors(points: np.ndarray) -> dict:
    """Priors the target's own geometry supplies: ``{"planar_target": True}`` for coplanar points (a
    board), ``{"3d_target": True}`` otherwise (a corner cube).

    Coplanar: the thinnest principal extent of ``points (N, 3)`` is below
    1e-9 of the largest (any plane, not only ``z = 0``). Methods whose start
    needs homographies of boards declare ``needs = ("planar_target",)``;
    ``puig-2011-dlt`` declares ``("3d_target",)``.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) < 4:
        return {}
    s = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    return {"3d_target": True} if s[2] > 1e-9 * s[0] else {"planar_target": True}


def observe(dataset: Dataset, mode: str, sigma_px: float = 0.0, seed: int = 0,
            views: list[int] | None = None) -> Observations:
    """Observations of ``views`` (default all) of ``dataset`` in ``mode``.

    ``points``: q_true + noise (synthetic datasets); ``images``: the detector
    on the images (matched by nearest q_true where there is one, in detection
    order on real images); ``corners``: the corners stored in the dataset
    (``q_obs``, e.g. a toolbox's corner file), plus noise if ``sigma_px``.
    ``priors``: the dataset's priors plus :func:`target_priors` of its points.
    """
    if mode not in MODES:
        raise ConfigError(f"unknown observation mode {mode!r}; valid: {', '.join(MODES)}")
    if mode == "corners" and all(v.q_obs is None for v in dataset.views):
        raise ConfigError(f"{dataset.root}: 'corners' mode reads the corners stored in the dataset (q_obs, e.g. "
                          "from a toolbox's corner file given to `omnibench ingest --corners`), and this dataset "
                          "stores none" + (": a rendered dataset is observed in 'points' or 'images' mode"
                                           if not dataset.real else "; use 'images' to detect them"))
    rng = np.random.default_rng(seed)
    points = dataset.points
    target = dataset.target
    out, dropped = [], []
    for v in dataset.views:
        if views is not None and v.index not in views:
            continue
        vis = v.visible
        if mode in ("points", "corners"):
            if mode == "corners":
                if v.q_obs is None:
                    dropped.append((v.index, "no stored corners (q_obs)"))
                    continue
                base = v.q_obs
            else:
                if dataset.real:
                    raise ConfigError(f"{dataset.root}: a real dataset has no q_true: use 'corners' or 'images'")
                base = v.q_true
            ids = np.flatnonzero(np.all(np.isfinite(base), axis=-1))
            noise = rng.normal(0.0, sigma_px, size=(len(ids), 2)) if sigma_px > 0 else 0.0
            q = base[ids] + noise
        else:
            import cv2

            path = dataset.image_path(v)
            gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if gray is None:
                raise ConfigError(f"{path}: missing or unreadable image")
            det = detect_target(gray, target, dataset.real)
            if det is None:
                dropped.append((v.index, "chessboard not detected"))
                continue
            if not vis.any():  # real images: no truth to match, detection order it is
                ids = np.flatnonzero(np.all(np.isfinite(det), axis=1))  # NaN: not an X-junction, dropped
                q, det = det[ids], det[ids]
            else:
                ids, q = match_to_truth(det, v.q_true, max_px=3.0)
            if len(ids) < len(det):
                dropped.append((v.index, f"{len(det) - len(ids)} detected corners matched no true corner"))
                if len(ids) < 0.5 * len(det):
                    continue
        if len(ids) == 0:
            dropped.append((v.index, "no visible corner"))
            continue
        out.append(ViewObservation(v.index, points[ids], q, ids))
    return Observations(
        image_size=dataset.image_size,
        views=out,
        target=target,
        mode=mode,
        priors={**dataset.meta.get("priors", {}), **target_priors(points)},
        sigma_px=float(sigma_px) if mode != "images" else 0.0,
        dropped=dropped,
        rim_ring=observe_rim_ring(dataset, mode, sigma_px, seed),
    )


# -- the calibration ring on a mirror's rim (Jeng and Tsai 2008, sec. 3.2) -------------
_RING_STREAM = 0x21A6  # the ring's noise, apart from the views' (their noise does not change)


def _fit_conic(p: np.ndarray) -> np.ndarray:
    """Conic ``(A, B, C, D, E, F)`` with ``A x^2 + B xy + C y^2 + D x + E y + F = 0`` through ``p (N, 2)``.

    Algebraic least squares on coordinates centred and scaled (Hartley), by SVD.
    """
    m, s = p.mean(axis=0), p.std()
    x, y = ((p - m) / s).T
    _, _, Vt = np.linalg.svd(np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], 1), full_matrices=False)
    A, B, C, D, E, F = Vt[-1]
    # back to pixel coordinates: x' = (u - mx) / s
    mx, my = m
    A2, B2, C2 = A / s**2, B / s**2, C / s**2
    D2 = D / s - 2 * A2 * mx - B2 * my
    E2 = E / s - 2 * C2 * my - B2 * mx
    F2 = F + A2 * mx**2 + B2 * mx * my + C2 * my**2 - D / s * mx - E / s * my
    return np.array([A2, B2, C2, D2, E2, F2])


def _conic_residual(k: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Approximate distance in pixels of ``p (N, 2)`` from conic ``k`` (algebraic value over its gradient)."""
    A, B, C, D, E, F = k
    x, y = p[:, 0], p[:, 1]
    val = A * x * x + B * x * y + C * y * y + D * x + E * y + F
    gx, gy = 2 * A * x + B * y + D, B * x + 2 * C * y + E
    return val / np.maximum(np.hypot(gx, gy), 1e-300)


def _sample(img: np.ndarray, p: np.ndarray) -> np.ndarray:
    import cv2

    p = np.asarray(p, dtype=np.float32).reshape(-1, 1, 2)
    return cv2.remap(img, p[..., 0], p[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1)


def detect_rim_ring(gray: np.ndarray, marks: int = 16) -> tuple[np.ndarray, dict]:
    """Calibration points ``(K, 2)`` of a paper ring around a mirror's image, and a record of the detection.

    The pattern (Jeng and Tsai 2008, Fig. 3): a bright ring whose inner circle
    is the mirror's rim, with dark radial marks starting on it. Steps: the
    bright paper by Otsu's threshold; the dark region holding the image centre
    (the mirror, and the marks joined to it); its contour, less the marks'
    teeth and the image border, fitted by an ellipse and refined to
    sub-pixel edge points (the half-level crossing along the normal, between
    the mirror's and the paper's levels); the conic through them is the
    rim's image. Each tooth outside that conic is a mark: its centre line by
    the darkness-weighted principal axis of its pixels more than 2 px from
    the rim; the calibration point is where that line meets the conic. No
    order is given (the caller matches points to marks). Assumes the mirror's
    image holds the image centre. On 16 spp renders of the hypercatadioptric
    examples: 0.022-0.026 px RMS against ``q_true`` (max 0.06 px), analytic and
    mesh mode; 0.057 px with a room background, shot and read noise and a
    0.7 px defocus. Marks whose calibration point is inside the image but
    whose stroke leaves it after a few pixels are not found.
    """
    import cv2

    img = gray.astype(np.float32)
    H, W = img.shape
    thr, bright = cv2.threshold(cv2.GaussianBlur(gray, (3, 3), 0), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    dark = (bright == 0).astype(np.uint8)
    n, lab = cv2.connectedComponents(dark, connectivity=4)
    centre = lab[H // 2, W // 2]
    record = {"found": False, "threshold": float(thr)}
    if centre == 0:
        return np.zeros((0, 2)), {**record, "reason": "the image centre is bright: no mirror inside a ring"}
    region = (lab == centre).astype(np.uint8)
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=len).reshape(-1, 2).astype(float)
    c = c[(c[:, 0] > 2) & (c[:, 0] < W - 3) & (c[:, 1] > 2) & (c[:, 1] < H - 3)]
    if len(c) < 20:
        return np.zeros((0, 2)), {**record, "reason": "no ring contour"}
    # the rim: robust ellipse on the contour (the teeth stand out), then sub-pixel edge points
    keep = np.ones(len(c), bool)
    for tol in (8.0, 4.0, 2.0, 1.5, 1.5):  # the teeth stand out only outwards: a one-sided, tightening cut
        (ex, ey), (ea, eb), ang = cv2.fitEllipse(c[keep].astype(np.float32))
        t = np.radians(ang)
        rot = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
        loc = (c - [ex, ey]) @ rot.T
        rho = np.hypot(loc[:, 0] / (0.5 * ea), loc[:, 1] / (0.5 * eb))
        scale = 0.25 * (ea + eb)
        keep = (rho - 1.0) * scale < tol
    normal = np.stack([loc[:, 0] / (0.5 * ea) ** 2, loc[:, 1] / (0.5 * eb) ** 2], -1) @ rot
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    steps = np.linspace(-4.0, 4.0, 33)
    edge = []
    paper = float(np.percentile(img[bright > 0], 75)) if (bright > 0).any() else 255.0
    for p, nrm in zip(c[keep], normal[keep]):
        prof = _sample(img, p + steps[:, None] * nrm)
        lo, hi = prof[:8].mean(), prof[-8:].mean()
        if hi - lo < 0.3 * paper:  # no clean step here (a mark, or the image border)
            continue
        level = 0.5 * (lo + hi)
        above = np.flatnonzero((prof[:-1] < level) & (prof[1:] >= level))
        if len(above) != 1:
            continue
        i = above[0]
        s = steps[i] + (level - prof[i]) / (prof[i + 1] - prof[i]) * (steps[1] - steps[0])
        edge.append(p + s * nrm)
    edge = np.asarray(edge)
    if len(edge) < 20:
        return np.zeros((0, 2)), {**record, "reason": "too few sub-pixel rim edge points"}
    k = _fit_conic(edge)
    for _ in range(2):  # drop outliers (corners where a mark meets the rim) and refit
        r = np.abs(_conic_residual(k, edge))
        edge = edge[r < max(3.0 * np.median(r) * 1.4826, 0.05)]
        k = _fit_conic(edge)
    rim_rms = float(np.sqrt(np.mean(_conic_residual(k, edge) ** 2)))
    # the marks: dark pixels of the region more than 2 px outside the rim
    vv, uu = np.nonzero(region)
    pts = np.stack([uu, vv], -1).astype(float)
    sign = np.sign(_conic_residual(k, np.array([[ex, ey]])))[0]  # the conic's value inside
    dist = -sign * _conic_residual(k, pts)  # > 0 outside the rim
    tooth = np.zeros_like(region)
    out = dist > 2.0
    tooth[vv[out], uu[out]] = 1
    nt, tlab, stats, _ = cv2.connectedComponentsWithStats(tooth, connectivity=8)
    darkness = np.clip((paper - img) / max(paper - float(np.percentile(img, 1)), 1e-6), 0.0, 1.0)
    found = []
    for j in range(1, nt):
        x0, y0, w, h, area = stats[j]
        if area < 6:
            continue
        m = (cv2.dilate((tlab == j).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
        yy, xx = np.nonzero(m)
        q = np.stack([xx, yy], -1).astype(float)
        d = -sign * _conic_residual(k, q)
        sel = (d > 2.0) & (xx > 0) & (xx < W - 1) & (yy > 0) & (yy < H - 1)
        wgt = darkness[yy[sel], xx[sel]]
        if wgt.sum() < 3:
            continue
        q = q[sel]
        mu = (wgt[:, None] * q).sum(0) / wgt.sum()
        cov = np.einsum("n,ni,nj->ij", wgt, q - mu, q - mu) / wgt.sum()
        evals, evecs = np.linalg.eigh(cov)
        if evals[1] < 4.0 * evals[0]:  # not elongated: not a mark
            continue
        dvec = evecs[:, 1]
        # the centre line through the darkness centroids of cross-sections lying wholly in the image
        # and on the paper (a mark cut by the image border has a lopsided blob, not a lopsided section)
        half = 3.0 * np.sqrt(max(evals[0], 0.25)) + 3.0
        offs = np.arange(-half, half + 1e-9, 0.25)
        along = (q - mu) @ dvec
        t_s = np.arange(along.min() + 1.0, along.max() - 1.0, 1.0)
        for _ in range(2):
            nvec = np.array([-dvec[1], dvec[0]])
            sec = mu + t_s[:, None, None] * dvec + offs[None, :, None] * nvec  # (T, S, 2)
            flat = sec.reshape(-1, 2)
            ok = ((flat[:, 0] >= 0) & (flat[:, 0] <= W - 1) & (flat[:, 1] >= 0) & (flat[:, 1] <= H - 1)
                  & (-sign * _conic_residual(k, flat) > 2.0)).reshape(len(t_s), -1).all(axis=1)
            wts = _sample(darkness, flat).reshape(len(t_s), -1)
            ok &= (wts[:, 0] < 0.2) & (wts[:, -1] < 0.2) & (wts.sum(axis=1) > 1.0)
            if ok.sum() < 3:
                break
            cen = (wts[ok] * offs).sum(axis=1) / wts[ok].sum(axis=1)
            beta, alpha = np.polyfit(t_s[ok], cen, 1)
            mu = mu + alpha * nvec
            dvec = (dvec + beta * nvec) / np.hypot(1.0, beta)
            along = (q - mu) @ dvec
            t_s = np.arange(along.min() + 1.0, along.max() - 1.0, 1.0)
        A, B, C, D, E, F = k
        # conic along mu + t dvec: a t^2 + b t + c = 0
        qa = A * dvec[0] ** 2 + B * dvec[0] * dvec[1] + C * dvec[1] ** 2
        qb = 2 * A * mu[0] * dvec[0] + B * (mu[0] * dvec[1] + mu[1] * dvec[0]) + 2 * C * mu[1] * dvec[1] \
            + D * dvec[0] + E * dvec[1]
        qc = A * mu[0] ** 2 + B * mu[0] * mu[1] + C * mu[1] ** 2 + D * mu[0] + E * mu[1] + F
        disc = qb * qb - 4 * qa * qc
        if disc < 0 or qa == 0:
            continue
        ts = np.array([(-qb + np.sqrt(disc)) / (2 * qa), (-qb - np.sqrt(disc)) / (2 * qa)])
        found.append(mu + ts[np.argmin(np.abs(ts))] * dvec)
    pts = np.asarray(found).reshape(-1, 2)
    return pts, {**record, "found": len(pts) > 0, "marks_found": len(pts), "rim_edge_points": len(edge),
                 "rim_rms_px": rim_rms}


def observe_rim_ring(dataset: Dataset, mode: str, sigma_px: float = 0.0, seed: int = 0):
    """The dataset's rim ring as a :class:`~omnibench.observations.RimRingObservation`, or None.

    ``points``: the visible points' ``q_true`` plus Gaussian noise of
    ``sigma_px`` (a stream of its own: the views' noise is unchanged);
    ``images``: :func:`detect_rim_ring` on the ring image, matched to marks by
    nearest ``q_true`` (3 px); ``corners``: the block's stored ``q_obs``, if any.
    """
    from .observations import RimRingObservation

    ring = dataset.rim_ring
    if ring is None:
        return None
    P, q_true = ring["points"], ring["q_true"]
    visible = np.all(np.isfinite(q_true), axis=-1)
    info = {"visible": int(visible.sum())}
    if mode == "points":
        ids = np.flatnonzero(visible)
        rng = np.random.default_rng([seed, _RING_STREAM])
        q = q_true[ids] + (rng.normal(0.0, sigma_px, size=(len(ids), 2)) if sigma_px > 0 else 0.0)
    elif mode == "images":
        import cv2

        if not ring.get("image"):
            return None
        path = dataset.root / ring["image"]
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise ConfigError(f"{path}: missing or unreadable ring image")
        det, record = detect_rim_ring(gray, int(ring["marks"]))
        ids, q = match_to_truth(det, q_true, max_px=3.0)
        err = np.linalg.norm(q - q_true[ids], axis=-1)
        info.update(record, matched=len(ids), unmatched=len(det) - len(ids),
                    rms_to_truth_px=float(np.sqrt(np.mean(err**2))) if len(ids) else float("nan"),
                    max_to_truth_px=float(err.max()) if len(ids) else float("nan"))
    else:
        q_obs = ring.get("q_obs")
        if q_obs is None:
            return None
        q_all = np.array([[np.nan, np.nan] if x is None else x for x in q_obs], dtype=float)
        ids = np.flatnonzero(np.all(np.isfinite(q_all), axis=-1))
        q = q_all[ids] + (np.random.default_rng([seed, _RING_STREAM]).normal(0.0, sigma_px, (len(ids), 2))
                          if sigma_px > 0 else 0.0)
    return RimRingObservation(P[ids], q, ids, int(ring["marks"]), float(ring.get("base_z_m", 0.0)), info)
