"""Observations from a dataset folder: the ``points``, ``images`` and ``corners`` modes.

See :mod:`omnibench.observations` for what a method receives. This module is
the only place that turns a dataset into observations, so every method sees
the same corners. It picks the mode, adds the noise and matches detections
to target points; finding points in an image is the detection room's
(:mod:`omnibench.detect`: one detector per target kind, and the rim-ring
detector).
"""

from __future__ import annotations

import numpy as np

from .dataset import Dataset
from .detect import DETECTORS, detect_rim_ring, detect_target
from .errors import ConfigError
from .observations import RIM_RING, Observations, PointBlock, ViewObservation

MODES = ("points", "images", "corners")
#: a detection farther than this from every free ``q_true`` matches no target point (px)
MATCH_MAX_PX = 3.0
#: the views' share of their detections that must match, or the view is dropped
MIN_MATCHED_FRACTION = 0.5
#: a view with fewer observed points is dropped (no homography, no pose)
MIN_VIEW_POINTS = 4
_RING_STREAM = 0x21A6  # the ring's noise, apart from the views' (their noise does not change)


def match_to_truth(detected: np.ndarray, q_true: np.ndarray, max_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Match detected points ``(M, 2)`` to target points by nearest ``q_true (N, 2)`` (NaN: hidden).

    Never by detection order: through a mirror the image is reversed. Returns
    ``(point_ids, pixels)`` of one-to-one matches closer than ``max_px``, in
    detection order.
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
    board), ``{"3d_target": True}`` otherwise (a corner cube); beside ``planar_target``,
    ``"grid_target": {"cols", "rows", "spacing_m"}`` when the points are a regular square grid row by
    row (:func:`_regular_grid`; mrcal's board model needs one).

    Coplanar: the thinnest principal extent of ``points (N, 3)`` is below
    1e-9 of the largest (any plane, not only ``z = 0``). Methods whose start
    needs homographies of boards declare ``needs = ("planar_target",)``;
    ``puig-2011-dlt`` declares ``("3d_target",)``.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) < 4:
        return {}
    s = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    if s[2] > 1e-9 * s[0]:
        return {"3d_target": True}
    grid = _regular_grid(p)
    return {"planar_target": True, **({"grid_target": grid} if grid else {})}


def _regular_grid(p: np.ndarray) -> dict | None:
    """``{"cols", "rows", "spacing_m"}`` when the points ``(N, 3)`` are exactly a square grid of the
    target frame, row by row: ``p[r cols + c] = (c s, r s, 0)`` (chessboard and ChArUco corners, a
    symmetric circle grid; tolerance 1e-9 s), else None (AprilGrid tag corners: tag size != gap)."""
    s = float(np.linalg.norm(p[1] - p[0]))
    if s <= 0:
        return None
    tol = 1e-9 * s
    off_row = np.flatnonzero(np.abs(p[:, 1] - p[0, 1]) > tol)
    cols = int(off_row[0]) if len(off_row) else len(p)
    if cols < 2 or len(p) % cols or len(p) // cols < 2:
        return None
    r, c = np.divmod(np.arange(len(p)), cols)
    if not np.allclose(p, np.stack([c * s, r * s, np.zeros(len(p))], -1), rtol=0, atol=tol):
        return None
    return {"cols": cols, "rows": len(p) // cols, "spacing_m": s}


def observe(dataset: Dataset, mode: str, sigma_px: float = 0.0, seed: int = 0,
            views: list[int] | None = None) -> Observations:
    """Observations of ``views`` (default all) of ``dataset`` in ``mode``.

    ``points``: q_true + noise (synthetic datasets); ``images``: the target's
    detector on the images (matched by nearest q_true where there is one, in
    detection order on real images); ``corners``: the corners stored in the
    dataset (``q_obs``, e.g. a toolbox's corner file), plus noise if
    ``sigma_px``. ``priors``: the dataset's priors plus :func:`target_priors`
    of its points. ``extra``: the dataset's extra blocks in the same mode
    (the rim ring: :func:`observe_rim_ring`).
    """
    _check_mode(dataset, mode)
    rng = np.random.default_rng(seed)
    points = dataset.points
    out, dropped = [], []
    for v in dataset.views:
        if views is not None and v.index not in views:
            continue
        if mode == "images":
            ids, q, notes = _detected_corners(dataset, v)
        else:
            ids, q, notes = _stored_corners(dataset, v, mode, rng, sigma_px)
        dropped += [(v.index, note) for note in notes]
        if ids is None:
            continue
        if len(ids) == 0:
            dropped.append((v.index, "no visible corner"))
            continue
        if len(ids) < MIN_VIEW_POINTS:
            dropped.append((v.index, f"fewer than {MIN_VIEW_POINTS} corners"))
            continue
        out.append(ViewObservation(v.index, points[ids], q, ids))
    return Observations(
        image_size=dataset.image_size,
        views=out,
        target=dataset.target,
        mode=mode,
        priors={**dataset.meta.get("priors", {}), **target_priors(points), **image_priors(dataset, mode)},
        sigma_px=float(sigma_px) if mode != "images" else 0.0,
        dropped=dropped,
        extra=_extra_blocks(dataset, mode, sigma_px, seed),
    )


def image_priors(dataset: Dataset, mode: str) -> dict:
    """What a method that reads the images themselves may know, in ``images`` and ``corners`` mode (where
    the views' images are what is observed): ``"images"`` (dataset view index -> absolute path of its image,
    when every view has one on disk) and ``"target_appearance"`` (the printed board,
    :func:`omnibench.appearance.target_appearance`, where the target is a board of axis-aligned cells).
    Points mode supplies neither: its observations are the corners only. A runner that reuses
    observations of the same dataset elsewhere refreshes ``"images"`` (paths are where the dataset is now).
    """
    if mode not in ("images", "corners"):
        return {}
    from .appearance import target_appearance

    out = {}
    paths = {}
    for v in dataset.views:
        if v.image is None:
            return out
        path = dataset.image_path(v).resolve()
        if not path.is_file():
            return out
        paths[v.index] = str(path)
    out["images"] = paths
    look = target_appearance(dataset.target, dataset.root)
    if look is not None:
        out["target_appearance"] = look
    return out


def _extra_blocks(dataset: Dataset, mode: str, sigma_px: float, seed: int) -> dict[str, PointBlock]:
    """The dataset's extra observation blocks in ``mode`` (name -> block; those it lacks are absent)."""
    ring = observe_rim_ring(dataset, mode, sigma_px, seed)
    return {} if ring is None else {RIM_RING: ring}


def _check_mode(dataset: Dataset, mode: str) -> None:
    """Raise :class:`ConfigError` for an unknown mode, or ``corners`` on a dataset that stores none."""
    if mode not in MODES:
        raise ConfigError(f"unknown observation mode {mode!r}; valid: {', '.join(MODES)}")
    if mode == "corners" and all(v.q_obs is None for v in dataset.views):
        raise ConfigError(f"{dataset.root}: 'corners' mode reads the corners stored in the dataset (q_obs, e.g. "
                          "from a toolbox's corner file given to `omnibench ingest --corners`), and this dataset "
                          "stores none" + (": a rendered dataset is observed in 'points' or 'images' mode"
                                           if not dataset.real else "; use 'images' to detect them"))


def _stored_corners(dataset: Dataset, v, mode: str, rng: np.random.Generator, sigma_px: float):
    """``(point_ids, pixels, notes)`` of one view in ``points`` (``q_true``) or ``corners`` (``q_obs``) mode,
    plus Gaussian noise of ``sigma_px`` per axis; ``point_ids`` None: the view is dropped (``notes`` say why)."""
    if mode == "corners":
        if v.q_obs is None:
            return None, None, ["no stored corners (q_obs)"]
        base = v.q_obs
    else:
        if dataset.real:
            raise ConfigError(f"{dataset.root}: a real dataset has no q_true: use 'corners' or 'images'")
        base = v.q_true
    ids = np.flatnonzero(np.all(np.isfinite(base), axis=-1))
    noise = rng.normal(0.0, sigma_px, size=(len(ids), 2)) if sigma_px > 0 else 0.0
    return ids, base[ids] + noise, []


def _detected_corners(dataset: Dataset, v):
    """``(point_ids, pixels, notes)`` of one view in ``images`` mode; ``point_ids`` None: the view is dropped.

    Renders: detections matched to target points by nearest ``q_true``; a view
    where under half of them match is dropped. Real images (no ``q_true``):
    the detector's order, its NaN rows (rejected points) left out. An
    ``ordered`` detector (coded targets, :mod:`omnibench.detect.base`): its
    finite rows are the points found, each checked against its own ``q_true``
    on renders (farther than :data:`MATCH_MAX_PX` or hidden: dropped as
    mis-decoded), never re-matched by nearest.
    """
    kind = dataset.target.get("kind", "chessboard")
    det = detect_target(_read_gray(dataset.image_path(v), "image"), dataset.target, dataset.real)
    if getattr(DETECTORS.get(kind, "detection"), "ordered", False):
        return _ordered_corners(det, v, kind)
    if det is None:
        return None, None, ["chessboard not detected"]
    if not v.visible.any():  # real images: no truth to match, detection order it is
        ids = np.flatnonzero(np.all(np.isfinite(det), axis=1))
        q, det = det[ids], det[ids]
    else:
        ids, q = match_to_truth(det, v.q_true, max_px=MATCH_MAX_PX)
    if len(ids) == len(det):
        return ids, q, []
    notes = [f"{len(det) - len(ids)} detected corners matched no true corner"]
    return (None if len(ids) < MIN_MATCHED_FRACTION * len(det) else ids), q, notes


def _ordered_corners(det: np.ndarray | None, v, kind: str):
    """``(point_ids, pixels, notes)`` from an ordered detector's rows (one per target point, NaN: not
    found); on renders each found point must lie within :data:`MATCH_MAX_PX` of its own visible ``q_true``."""
    if det is None:
        return None, None, [f"{kind} not detected"]
    ids = np.flatnonzero(np.all(np.isfinite(det), axis=1))
    notes = []
    if v.visible.any():
        q_true = v.q_true[ids]
        err = np.linalg.norm(det[ids] - q_true, axis=1)
        bad = ~(np.all(np.isfinite(q_true), axis=1) & (err <= MATCH_MAX_PX))
        if bad.any():
            notes.append(f"{int(bad.sum())} corners mis-decoded (hidden, or over {MATCH_MAX_PX:g} px from q_true)")
        ids = ids[~bad]
    return ids, det[ids], notes


def _read_gray(path, what: str) -> np.ndarray:
    """The image at ``path`` as 8-bit grey ``(H, W)``; :class:`ConfigError` when missing or unreadable."""
    import cv2

    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        raise ConfigError(f"{path}: missing or unreadable {what}")
    return gray


# -- the calibration ring on a mirror's rim (Jeng and Tsai 2008, sec. 3.2) -------------
def observe_rim_ring(dataset: Dataset, mode: str, sigma_px: float = 0.0, seed: int = 0) -> PointBlock | None:
    """The dataset's rim ring as a :class:`~omnibench.observations.PointBlock`, or None.

    The block's frame, ids and ``meta`` (``marks``, ``base_z_m``):
    :data:`omnibench.observations.BLOCKS`.

    ``points``: the visible points' ``q_true`` plus Gaussian noise of
    ``sigma_px`` (a stream of its own: the views' noise is unchanged);
    ``images``: :func:`~omnibench.detect.rim_ring.detect_rim_ring` on the ring
    image, matched to marks by nearest ``q_true`` (3 px); ``corners``: the
    block's stored ``q_obs``, if any.
    """
    ring = dataset.rim_ring
    if ring is None:
        return None
    q_true = ring["q_true"]
    visible = np.all(np.isfinite(q_true), axis=-1)
    info = {"visible": int(visible.sum())}
    if mode == "points":
        ids = np.flatnonzero(visible)
        rng = np.random.default_rng([seed, _RING_STREAM])
        q = q_true[ids] + (rng.normal(0.0, sigma_px, size=(len(ids), 2)) if sigma_px > 0 else 0.0)
    elif mode == "images":
        if not ring.get("image"):
            return None
        ids, q = _detected_ring(dataset, ring, info)
    else:
        q_obs = ring.get("q_obs")
        if q_obs is None:
            return None
        q_all = np.array([[np.nan, np.nan] if x is None else x for x in q_obs], dtype=float)
        ids = np.flatnonzero(np.all(np.isfinite(q_all), axis=-1))
        q = q_all[ids] + (np.random.default_rng([seed, _RING_STREAM]).normal(0.0, sigma_px, (len(ids), 2))
                          if sigma_px > 0 else 0.0)
    meta = {"marks": int(ring["marks"]), "base_z_m": float(ring.get("base_z_m", 0.0))}
    return PointBlock(ring["points"][ids], q, ids, meta, info)


def _detected_ring(dataset: Dataset, ring: dict, info: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(point_ids, pixels)`` of the marks detected in the ring image and matched to ``q_true``;
    the detection's record and its distance to the truth go into ``info``."""
    q_true = ring["q_true"]
    det, record = detect_rim_ring(_read_gray(dataset.root / ring["image"], "ring image"), int(ring["marks"]))
    ids, q = match_to_truth(det, q_true, max_px=MATCH_MAX_PX)
    err = np.linalg.norm(q - q_true[ids], axis=-1)
    info.update(record, matched=len(ids), unmatched=len(det) - len(ids),
                rms_to_truth_px=float(np.sqrt(np.mean(err**2))) if len(ids) else float("nan"),
                max_to_truth_px=float(err.max()) if len(ids) else float("nan"))
    return ids, q
