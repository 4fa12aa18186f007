"""The detector benchmark (``[suite.detectors]``, ``omnibench detectors``): every corner detector on the same renders.

Per rig of the stage and per target (chessboard, charuco, aprilgrid: the
kinds the suite names that are registered), :func:`run_detectors` samples
``views`` board poses with one seed per rig (so targets of one size get the
same poses), renders each view ONCE as linear radiance and makes from it one
stored image per realism level (:func:`realism_levels`), through the very
:func:`omnibench.renderers.realism.apply_realism` the datasets use:

- the blur sweep: ``defocus_sigma_px`` over ``blur_px`` at the base noise;
- the noise sweep: the base noise scaled by each of ``noise`` at the base blur
  (:func:`realism_at`: scale ``s`` multiplies the shot and the read noise's
  standard deviation, in units of full scale, by ``s``; 0: no noise);
- the rest (gamma, vignetting, the room background) from the stage's own
  ``render`` table, else the suite's ``[suite.render]``, else
  :data:`DEFAULT_REALISM`.

Every variant of :func:`omnibench.detect.variants.detectors_for` ``(kind)``
runs on every image (8-bit grey, as an image file would give it). Each
corner gets a record (:func:`corner_records`): found or not, its error vector
``detected - q_true`` (px, OpenCV pixel centres), its ray's angle from the
rig's axis (:func:`omnibench.reports.metrics.ray_axis_angle_deg` of
``rig.trace(q_true)``). Ordered variants are read by point id, the others
matched to ``q_true`` by nearest (:func:`omnibench.observe.match_to_truth`,
:data:`~omnibench.observe.MATCH_MAX_PX`); a detection that is no visible
corner within that distance counts as ``wrong``.

Outputs (``OUT`` the run folder):

- ``OUT/detectors.csv`` and ``.parquet``: :func:`aggregate`'s one row per
  (rig, target, detector, blur_px, noise, angle_bin) with
  :data:`SUMMARY_COLUMNS`; ``angle_bin`` one of
  :data:`~omnibench.reports.metrics.ANGLE_BINS` or ``"all"`` (every corner of
  the level);
- ``OUT/detectors_real.csv`` and ``.parquet``: the chessboard variants on the
  real image sets (:func:`real_rows`, :data:`REAL_COLUMNS`), against the
  toolbox's corners where the dataset stores them;
- ``OUT/detectors/records.parquet``: the per-corner records;
- ``OUT/detectors/images/<rig>/<target>/<view>.png``: the base level's images.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from omnibench.errors import ConfigError

#: the target kinds a stage without ``targets`` benchmarks (those not registered are skipped)
DEFAULT_TARGETS = ("chessboard", "charuco", "aprilgrid")
DEFAULT_BLUR_PX = (0.0, 0.7, 1.5)
DEFAULT_NOISE = (0.0, 1.0, 2.0)
#: the base realism without a ``render`` table anywhere: a room, gamma, vignetting, shot and read noise
DEFAULT_REALISM = {"background": "room", "gamma": 2.2, "vignetting": 0.7, "shot_noise": True, "full_well_e": 20000.0,
                   "read_noise_e": 5.0}  # a 20 ke- well: shot noise 1.7 DN of 255 at the board's white
_ROOM_STREAM, _NOISE_STREAM = 0xDE7, 0xDE7A  # the stage's random streams, apart from the poses'

RECORD_COLUMNS = ["rig", "target", "detector", "ordered", "blur_px", "noise", "view", "point", "visible", "found",
                  "wrong", "err_u", "err_v", "angle_deg"]
GROUP = ["rig", "target", "detector", "blur_px", "noise"]
SUMMARY_COLUMNS = GROUP + ["ordered", "base", "angle_bin", "angle_lo_deg", "angle_hi_deg", "corners_visible",
                           "corners_found", "corners_wrong", "yield", "bias_px", "rms_px", "p95_px", "max_px",
                           "views", "views_found", "detect_ms"]
REAL_COLUMNS = ["dataset", "target", "detector", "reference", "views", "views_found", "corners_reference",
                "corners_detected", "corners_found", "view_share", "corner_share", "bias_px", "rms_px", "p95_px",
                "max_px", "detect_ms"]


# -- configuration ----------------------------------------------------------------------
def stage_config(suite) -> dict:
    """``[suite.detectors]`` with its defaults resolved: blur and noise lists, base levels, target tables,
    the base realism table (unfilled: :func:`realism_at` fills it)."""
    cfg = dict(suite.spec.get("detectors") or {})
    blur = [float(b) for b in (cfg.get("blur_px") or DEFAULT_BLUR_PX)]
    noise = [float(n) for n in (cfg.get("noise") or DEFAULT_NOISE)]
    if min(blur) < 0 or min(noise) < 0:
        raise ConfigError("suite.detectors: blur_px and noise values must be >= 0", "blur_px")
    targets = []
    for t in cfg.get("targets") or DEFAULT_TARGETS:
        targets.append({"kind": t} if isinstance(t, str) else dict(t))
    render = cfg.get("render") or _given_render(suite) or DEFAULT_REALISM
    return {**cfg, "blur_px": blur, "noise": noise, "targets": targets, "render": dict(render),
            "base_blur_px": float(cfg.get("base_blur_px", 0.7)), "base_noise": float(cfg.get("base_noise", 1.0)),
            "views": int(cfg.get("views", 6)), "spp": int(cfg.get("spp", 16))}


def _given_render(suite) -> dict | None:
    """The suite's ``[suite.render]`` as written (None when the file has none)."""
    import tomllib

    try:
        table = tomllib.loads(suite.text).get("suite", {}).get("render")
    except (tomllib.TOMLDecodeError, TypeError):
        return None
    return dict(table) if table else None


def realism_at(base: dict, blur_px: float, noise: float) -> dict:
    """The filled realism table of one level: ``base`` with ``defocus_sigma_px = blur_px`` and its noise scaled.

    Noise scale ``s``: ``full_well_e -> full_well_e / s^2`` and
    ``read_noise_e -> read_noise_e / s``, so that both the shot noise
    (``sqrt(x / full_well)`` of full scale at radiance ``x``) and the read
    noise (``read_noise / full_well``) grow by ``s``; ``s = 0``: neither.
    """
    from omnibench.renderers.realism import realism_spec

    spec = realism_spec(base, "suite.detectors.render")
    spec["defocus_sigma_px"] = float(blur_px)
    if noise <= 0:
        spec["shot_noise"], spec["read_noise_e"] = False, 0.0
    else:
        spec["full_well_e"] = spec["full_well_e"] / noise**2
        spec["read_noise_e"] = spec["read_noise_e"] / noise
    return spec


def realism_levels(cfg: dict) -> list[tuple[float, float]]:
    """``(blur_px, noise)`` of every level: the blur sweep at the base noise, then the noise sweep at the base
    blur, each once, the base level first."""
    base = (cfg["base_blur_px"], cfg["base_noise"])
    levels = [base] + [(b, base[1]) for b in cfg["blur_px"]] + [(base[0], n) for n in cfg["noise"]]
    out = []
    for lv in levels:
        if lv not in out:
            out.append(lv)
    return out


# -- per-corner records -----------------------------------------------------------------
def corner_records(det, q_true: np.ndarray, angle_deg: np.ndarray, ordered: bool, trace_angle=None) -> list[dict]:
    """One record per visible true corner (``found``, error ``err_u, err_v`` = detected - true, px) and one per
    wrong detection, of one image and one detector.

    ``det``: the detector's pixels ``(M, 2)`` or None; ``q_true (N, 2)`` (NaN:
    not seen); ``angle_deg (N,)``: each true corner's ray angle;
    ``trace_angle(q (K, 2)) -> (K,)``: the angle of a detected pixel's own ray
    (for unordered wrong detections; None: NaN). Ordered: row ``i`` is point
    ``i``, found when finite and within ``MATCH_MAX_PX`` of a visible
    ``q_true[i]``, wrong when finite otherwise. Unordered: one-to-one nearest
    matches within ``MATCH_MAX_PX``; the unmatched detections are wrong.
    """
    from omnibench.observe import MATCH_MAX_PX, match_to_truth

    q_true = np.asarray(q_true, float).reshape(-1, 2)
    n = len(q_true)
    visible = np.all(np.isfinite(q_true), axis=1)
    found = np.zeros(n, bool)
    err = np.full((n, 2), np.nan)
    wrong: list[tuple[int, float]] = []  # (point id or -1, angle)
    det = None if det is None else np.asarray(det, float).reshape(-1, 2)
    if det is not None and len(det):
        if ordered:
            if len(det) != n:
                raise ValueError(f"an ordered detector returned {len(det)} rows for {n} target points")
            fin = np.all(np.isfinite(det), axis=1)
            e = det - q_true
            close = fin & visible & (np.linalg.norm(np.where(np.isfinite(e), e, np.inf), axis=1) < MATCH_MAX_PX)
            found, err[close] = close, e[close]
            bad = np.flatnonzero(fin & ~close)
            hidden = bad[~visible[bad]]
            far = bad[visible[bad]]
            wrong += [(int(i), float(angle_deg[i])) for i in far]
            if len(hidden):
                a = trace_angle(det[hidden]) if trace_angle else np.full(len(hidden), np.nan)
                wrong += [(int(i), float(x)) for i, x in zip(hidden, a)]
        else:
            det = det[np.all(np.isfinite(det), axis=1)]
            ids, px = match_to_truth(det, q_true, MATCH_MAX_PX)
            found[ids] = True
            err[ids] = px - q_true[ids]
            matched = np.zeros(len(det), bool)
            for p in px:  # match_to_truth returns the matched detections themselves, in detection order
                matched |= np.all(det == p, axis=1)
            rest = det[~matched]
            if len(rest):
                a = trace_angle(rest) if trace_angle else np.full(len(rest), np.nan)
                wrong += [(-1, float(x)) for x in a]
    out = [{"point": int(i), "visible": True, "found": bool(found[i]), "wrong": False, "err_u": err[i, 0],
            "err_v": err[i, 1], "angle_deg": float(angle_deg[i])} for i in np.flatnonzero(visible)]
    out += [{"point": i, "visible": False, "found": False, "wrong": True, "err_u": np.nan, "err_v": np.nan,
             "angle_deg": a} for i, a in wrong]
    return out


# -- aggregation ------------------------------------------------------------------------
def aggregate(records, base_level: tuple[float, float] | None = None, detect_ms: dict | None = None):
    """The summary table (:data:`SUMMARY_COLUMNS`) of per-corner ``records`` (:data:`RECORD_COLUMNS`).

    One row per (rig, target, detector, blur_px, noise) and angle bin that
    holds a visible or a wrong corner, plus its ``"all"`` row (every record
    of the group, whatever its angle). Metrics: ``reports.metrics``
    (``yield``, :func:`~omnibench.reports.metrics.detector_error_stats`);
    ``views``: views with a visible corner in the bin, ``views_found``: those
    where one was found. ``base``: the level is ``base_level``;
    ``detect_ms``: group key -> mean detection time per image.
    """
    import pandas as pd

    from omnibench.reports.metrics import ANGLE_BIN_EDGES_DEG, ANGLE_BINS, angle_bin, detector_error_stats

    df = pd.DataFrame(records, columns=RECORD_COLUMNS) if not isinstance(records, pd.DataFrame) else records
    if df.empty:
        return pd.DataFrame(columns=SUMMARY_COLUMNS)
    df = df.assign(angle_bin=angle_bin(df["angle_deg"].to_numpy()))
    rows = []
    for key, g in df.groupby(GROUP, sort=False):
        ident = dict(zip(GROUP, key))
        extra = {"ordered": bool(g["ordered"].iloc[0]),
                 "base": base_level is not None and (ident["blur_px"], ident["noise"]) == tuple(base_level),
                 "detect_ms": (detect_ms or {}).get(tuple(key), np.nan)}
        bins = [(b, g[g["angle_bin"] == b], ANGLE_BIN_EDGES_DEG[k], ANGLE_BIN_EDGES_DEG[k + 1])
                for k, b in enumerate(ANGLE_BINS)] + [("all", g, np.nan, np.nan)]
        for label, s, lo, hi in bins:
            vis, fnd = s["visible"].to_numpy(bool), s["found"].to_numpy(bool)
            n_wrong = int(s["wrong"].to_numpy(bool).sum())
            if not vis.any() and not n_wrong:
                continue
            stats = detector_error_stats(s.loc[fnd, ["err_u", "err_v"]].to_numpy(float))
            rows.append({**ident, **extra, "angle_bin": label, "angle_lo_deg": lo, "angle_hi_deg": hi,
                         "corners_visible": int(vis.sum()), "corners_found": int(fnd.sum()),
                         "corners_wrong": n_wrong, "yield": fnd.sum() / vis.sum() if vis.any() else np.nan,
                         **stats, "views": int(s.loc[vis, "view"].nunique()),
                         "views_found": int(s.loc[fnd, "view"].nunique())})
    return pd.DataFrame(rows, columns=SUMMARY_COLUMNS)


# -- rendering --------------------------------------------------------------------------
def _stage_rigs(suite, cfg: dict) -> list:
    """The stage's rig entries with a rig model (``rigs`` names those kept; a name the suite lacks, e.g. in a
    restricted suite, selects nothing)."""
    names = set(cfg.get("rigs") or [])
    entries = [e for e in suite.rigs if e.rig is not None and (not names or e.name in names)]
    return entries


def _stage_seed(suite, entry) -> int:
    from .runner import derived_seed

    return derived_seed(suite.spec["seed"], "detectors", entry.name)


def _pose_table(suite, entry) -> dict:
    """The suite's ``[pose]`` with the rig entry's own over it (where the entry has one)."""
    own = getattr(entry, "pose", None)
    return {**(suite.pose or {}), **(own or {})}


def render_linear(rig, target, n_views: int, seed: int, spp: int, pose: dict, background: str,
                  background_level: float) -> tuple[list[dict], list[np.ndarray]]:
    """The poses' ground truth (``renderers.render.ground_truth``) and each view's linear radiance ``(H, W)``."""
    from omnibench.renderers.mitsuba_env import mitsuba
    from omnibench.renderers.poses import PoseSampler
    from omnibench.renderers.realism import room_environment
    from omnibench.renderers.render import ground_truth
    from omnibench.renderers.scene import TargetScene

    mitsuba()
    poses = PoseSampler(rig, target, pose).sample(n_views, np.random.default_rng(seed))
    views = ground_truth(rig, target, poses)
    room = (room_environment(np.random.default_rng([seed, _ROOM_STREAM]), background_level)
            if background == "room" else None)
    with TargetScene(rig, target, spp=spp, environment=room) as scene:
        images = [scene.render(v["T_rig_target"], seed=(seed * 1009 + i) % 2**31) for i, v in enumerate(views)]
    return views, images


def stored_gray(linear: np.ndarray, spec: dict, rng: np.random.Generator) -> tuple[np.ndarray, bytes]:
    """The stored image of one level (``apply_realism``) as a detector reads it back from its PNG: 8-bit grey
    ``(H, W)``, and the PNG's bytes."""
    import cv2

    from omnibench.renderers.realism import apply_realism

    ok, png = cv2.imencode(".png", apply_realism(linear, spec, rng))
    if not ok:
        raise RuntimeError("cannot encode a PNG")
    stored = cv2.imdecode(png, cv2.IMREAD_GRAYSCALE)
    return stored, png.tobytes()


def _ray_angles(rig, q: np.ndarray) -> np.ndarray:
    """``ray_axis_angle_deg`` of the rig's true rays at pixels ``q (K, 2)``; NaN where no ray."""
    from omnibench.reports.metrics import ray_axis_angle_deg

    q = np.asarray(q, float).reshape(-1, 2)
    out = np.full(len(q), np.nan)
    ok = np.all(np.isfinite(q), axis=1)
    if ok.any():
        _, d, valid = rig.trace(q[ok])
        a = ray_axis_angle_deg(d)
        out[np.flatnonzero(ok)] = np.where(valid, a, np.nan)
    return out


def _detect(variant, gray, target_block) -> tuple[np.ndarray | None, float, str]:
    """``(pixels or None, seconds, error text)``: a detector that raises found nothing (its error is logged)."""
    t0 = time.perf_counter()
    try:
        det = variant.detect(gray, target_block)
        err = ""
    except Exception as e:  # noqa: BLE001  (one detector's crash is its result, not the stage's)
        det, err = None, f"{type(e).__name__}: {e}"
    return det, time.perf_counter() - t0, err


def _variants_of(kind: str) -> list:
    import omnibench.detect  # noqa: F401  (registers the detectors' variants)
    from omnibench.detect.variants import detectors_for

    return detectors_for(kind)


def benchmark_rig_target(entry, target_table: dict, cfg: dict, seed: int, pose: dict, image_dir: Path | None,
                         log) -> tuple[list[dict], dict]:
    """Records and detection times (group key -> ms per image) of one rig and one target over every level."""
    from omnibench.renderers.targets import load_target

    try:
        target = load_target(target_table, "suite.detectors.targets")
    except ConfigError as e:
        log(f"detectors: {entry.name}: target {target_table.get('kind')!r} skipped: {e}")
        return [], {}
    kind = target.spec.get("kind", target_table.get("kind", "chessboard"))
    variants = _variants_of(kind)
    if not variants:
        log(f"detectors: {entry.name}: no detector variant reads {kind!r}: skipped")
        return [], {}
    look = realism_at(cfg["render"], cfg["base_blur_px"], cfg["base_noise"])
    t0 = time.perf_counter()
    try:
        views, linear = render_linear(entry.rig, target, cfg["views"], seed, cfg["spp"], pose, look["background"],
                                      look["background_level"])
    except ConfigError as e:
        log(f"detectors: {entry.name}: {kind}: no poses: {e}")
        return [], {}
    log(f"detectors: {entry.name}: {kind}: {len(views)} views rendered in {time.perf_counter() - t0:.1f} s")
    block = {k: v for k, v in target.to_dict().items() if k != "points"}
    truths = [np.where(np.asarray(v["valid"], bool)[:, None], v["q"], np.nan) for v in views]
    angles = [_ray_angles(entry.rig, q) for q in truths]
    records, times = [], {}
    base_level = (cfg["base_blur_px"], cfg["base_noise"])
    for k, (blur, noise) in enumerate(realism_levels(cfg)):
        spec = realism_at(cfg["render"], blur, noise)
        rng = np.random.default_rng([seed, _NOISE_STREAM, k])
        for i, (v, img) in enumerate(zip(views, linear)):
            gray, png = stored_gray(img, spec, rng)
            if image_dir is not None and (blur, noise) == base_level:
                folder = image_dir / entry.name / kind
                folder.mkdir(parents=True, exist_ok=True)
                (folder / f"{i:04d}.png").write_bytes(png)
            q_true = truths[i]
            for var in variants:
                det, dt, err = _detect(var, gray, block)
                if err:
                    log(f"detectors: {entry.name}: {kind}: {var.name} raised on view {i}: {err}")
                key = (entry.name, kind, var.name, blur, noise)
                times.setdefault(key, []).append(dt * 1e3)
                ident = {"rig": entry.name, "target": kind, "detector": var.name, "ordered": var.ordered,
                         "blur_px": blur, "noise": noise, "view": i}
                try:
                    recs = corner_records(det, q_true, angles[i], var.ordered,
                                          trace_angle=lambda q: _ray_angles(entry.rig, q))
                except ValueError as e:
                    log(f"detectors: {entry.name}: {kind}: {var.name} view {i}: {e}: counted as not found")
                    recs = corner_records(None, q_true, angles[i], var.ordered)
                records += [{**ident, **r} for r in recs]
        log(f"detectors: {entry.name}: {kind}: blur {blur:g} px, noise x{noise:g} done")
    return records, {k: float(np.mean(t)) for k, t in times.items()}


# -- real image sets --------------------------------------------------------------------
def _real_datasets(suite, cfg: dict) -> list[tuple[str, Path]]:
    out = [(e.name, Path(e.dataset)) for e in suite.rigs if e.dataset is not None] if cfg.get("real", True) else []
    base = Path(suite.path).parent if suite.path else Path(".")
    for p in cfg.get("real_datasets") or []:
        path = (base / p).resolve()
        out.append((path.name, path))
    return out


def _reference_corners(ds) -> tuple[str, list]:
    """The real set's reference corners per view: the toolbox's (``q_toolbox``) where stored, else ``q_obs``."""
    raw = ds.meta.get("views", [])
    if raw and any(r.get("q_toolbox") is not None for r in raw):
        ref = [np.array([[np.nan, np.nan] if q is None else q for q in r["q_toolbox"]], float)
               if r.get("q_toolbox") is not None else None for r in raw]
        return "q_toolbox", ref
    return "q_obs", [v.q_obs for v in ds.views]


def real_rows(name: str, ds, log) -> list[dict]:
    """:data:`REAL_COLUMNS` rows of one real dataset: per variant of its target kind, the share of views
    where it found corners and of the reference corners it found (within ``MATCH_MAX_PX``), their errors."""
    import cv2

    from omnibench.observe import MATCH_MAX_PX, match_to_truth
    from omnibench.reports.metrics import detector_error_stats

    kind = ds.target.get("kind", "chessboard")
    source, refs = _reference_corners(ds)
    rows = []
    grays = []
    for v in ds.views:
        gray = cv2.imread(str(ds.root / v.image), cv2.IMREAD_GRAYSCALE) if v.image else None
        grays.append(gray)
    for var in _variants_of(kind):
        n_views = n_found_views = n_ref = n_det = 0
        errs, times = [], []
        for v, gray, ref in zip(ds.views, grays, refs):
            if gray is None:
                continue
            n_views += 1
            det, dt, err = _detect(var, gray, ds.target)
            times.append(dt * 1e3)
            if err:
                log(f"detectors: {name}: {var.name} raised on {v.image}: {err}")
            det = None if det is None else np.asarray(det, float).reshape(-1, 2)
            det = None if det is None else det[np.all(np.isfinite(det), axis=1)]
            if det is not None and len(det):
                n_found_views += 1
                n_det += len(det)
            if ref is None:
                continue
            ref = np.asarray(ref, float).reshape(-1, 2)
            n_ref += int(np.all(np.isfinite(ref), axis=1).sum())
            if det is not None and len(det):
                ids, px = match_to_truth(det, ref, MATCH_MAX_PX)
                errs.append(px - ref[ids])
        e = np.concatenate(errs) if errs else np.zeros((0, 2))
        rows.append({"dataset": name, "target": kind, "detector": var.name, "reference": source, "views": n_views,
                     "views_found": n_found_views, "corners_reference": n_ref, "corners_detected": n_det,
                     "corners_found": len(e), "view_share": n_found_views / n_views if n_views else np.nan,
                     "corner_share": len(e) / n_ref if n_ref else np.nan, **detector_error_stats(e),
                     "detect_ms": float(np.mean(times)) if times else np.nan})
    return rows


# -- the stage --------------------------------------------------------------------------
def _write_table(df, out_dir: Path, stem: str) -> None:
    for suffix, writer in ((".parquet", lambda p: df.to_parquet(p, index=False)),
                           (".csv", lambda p: df.to_csv(p, index=False))):
        tmp = out_dir / (stem + suffix + ".tmp")
        writer(tmp)
        os.replace(tmp, out_dir / (stem + suffix))


def run_detectors(suite, out_dir, log, jobs: int | None = None):
    """Run the detector benchmark of ``suite`` into ``out_dir``; returns the summary table (``detectors.csv``).

    ``jobs`` is accepted for the command line's sake; the stage runs in this
    process (its renders share one Mitsuba, its detections are short).
    """
    import pandas as pd

    from omnibench.dataset import load_dataset

    out_dir = Path(out_dir)
    folder = out_dir / "detectors"
    folder.mkdir(parents=True, exist_ok=True)
    cfg = stage_config(suite)
    t0 = time.perf_counter()
    records, times = [], {}
    for entry in _stage_rigs(suite, cfg):
        seed = _stage_seed(suite, entry)
        for table in cfg["targets"]:
            r, t = benchmark_rig_target(entry, table, cfg, seed, _pose_table(suite, entry), folder / "images", log)
            records += r
            times.update(t)
    rec = pd.DataFrame(records, columns=RECORD_COLUMNS)
    rec.to_parquet(folder / "records.parquet", index=False)
    summary = aggregate(rec, (cfg["base_blur_px"], cfg["base_noise"]), times)
    _write_table(summary, out_dir, "detectors")
    real = []
    for name, path in _real_datasets(suite, cfg):
        try:
            real += real_rows(name, load_dataset(path), log)
        except ConfigError as e:
            log(f"detectors: real set {name}: skipped: {e}")
    if real:
        _write_table(pd.DataFrame(real, columns=REAL_COLUMNS), out_dir, "detectors_real")
    log(f"detectors: {len(summary)} rows ({len(rec)} corner records), {len(real)} real-set rows, "
        f"{time.perf_counter() - t0:.1f} s -> {out_dir / 'detectors.csv'}")
    return summary
