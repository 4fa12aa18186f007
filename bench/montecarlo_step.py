"""The Monte-Carlo aggregation (``[suite.montecarlo]``): does a calibration's predicted uncertainty hold?

The stage's rows (``split = "montecarlo"``, made by the runner) calibrate the
same training views of a rig ``N`` times, trial ``k`` (``cv_subset = k``) with
noise seed ``k`` at the stage's ``sigma_px``, plus one reference row
(``cv_subset = -1``) from the exact observations (sigma 0). Each trial's row
carries its parameters (``params``), its training poses (``train_poses``) and
its predicted per-pixel 1-sigma map (``uncertainty_map``: grid pixels ``u``,
``v`` and the worst-direction sigma ``px``, at ``uncertainty_range_m``).

After the calibrations, :func:`run_montecarlo` rebuilds each calibration from
its row and, per (rig, method):

1. maps the grid pixels ``q`` of the map through each ok trial ``k`` with
   ``methods.uncertainty.gauge_mapped_pixels(cal_ref, cal_k, q, range_m)``
   (mrcal's mean-frames gauge: a calibration is only defined up to the frame
   its poses put the boards in, so the pixel is carried through the training
   boards, not compared in the camera frame);
2. per pixel, the empirical 2x2 covariance of those mapped pixels over the
   trials (``np.cov``, ``K - 1`` in the denominator), its worst-direction
   sigma (``worst_sigma``: sqrt of the largest eigenvalue, px);
3. divides it by the trials' mean predicted sigma at that pixel: the ratio
   (1: the prediction is right; > 1: over-confident; < 1: too cautious);
4. the bias: the reference calibration (noise free) against the rig's true
   rays at the same range (``reports.metrics.truth_projection_bias``): what a
   model that cannot represent the rig gets wrong even without noise, which
   no noise-driven prediction can know.

Writes ``OUT/montecarlo.csv`` and ``.parquet`` (one row per rig and method:
``rig, method, model, seeds_ok, seeds, uncertainty_ratio`` (median over the
grid), ``uncertainty_ratio_p05``, ``uncertainty_ratio_p95``,
``sigma_predicted_px``, ``sigma_empirical_px``, ``bias_px``, ``represents``,
``range_m``, ``pixels``, ``note``) and, per pair, the per-pixel maps
``OUT/montecarlo/ratio_map-<rig>-<method>.json`` (``u``, ``v``, ``ratio``,
``sigma_predicted_px``, ``sigma_empirical_px``, ``bias_px``: lists over the
grid, null where undefined) for the report.

``represents`` is True when ``bias_px < REPRESENTS_FRACTION * sigma_empirical_px``
(0.1: the bias adds under 1 % to the RMS error ``sqrt(bias^2 + sigma^2)``),
i.e. the model represents the rig exactly as far as this noise can tell; the
ratio's 0.8-1.25 target applies to those pairs. Pairs with fewer than
:data:`MIN_TRIALS` (3) ok trials, no ok reference or no maps get a row with
NaN numbers and a ``note`` saying why.

The worst-direction sigma of a sample covariance is biased up where the
spread is isotropic (about 6 % at 100 trials, 9 % at 40; under 1 % once one
direction's sigma is twice the other's); the ratio is reported as measured.
"""

from __future__ import annotations

import json
import re
import shutil
import time
from pathlib import Path

import numpy as np

#: fewest ok trials for an empirical covariance
MIN_TRIALS = 3
#: ``represents``: bias below this fraction of the empirical spread
REPRESENTS_FRACTION = 0.1

SUMMARY_COLUMNS = ["rig", "method", "model", "seeds_ok", "seeds", "uncertainty_ratio", "uncertainty_ratio_p05",
                   "uncertainty_ratio_p95", "sigma_predicted_px", "sigma_empirical_px", "bias_px", "represents",
                   "range_m", "pixels", "note"]


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_")


def calibration_from_row(row):
    """The :class:`Calibration` of a results row: ``method``, ``model``, ``params`` (JSON) and, where the
    row has them, its training poses ``train_poses`` (JSON ``{view: 4x4}``)."""
    from omnibench.methods.base import Calibration

    poses = {}
    text = row.get("train_poses") if hasattr(row, "get") else None
    if isinstance(text, str) and text:
        poses = {int(k): np.asarray(v, dtype=float) for k, v in json.loads(text).items()}
    return Calibration(method=str(row["method"]), model=str(row["model"]), params=json.loads(row["params"]),
                       T_cam_target=poses, views_used=sorted(poses))


def _map_of(row):
    """``(q (M, 2), px (M,))`` of a row's ``uncertainty_map`` (px NaN where null); None without one."""
    text = row.get("uncertainty_map")
    if not isinstance(text, str) or not text:
        return None
    m = json.loads(text)
    q = np.column_stack([np.asarray(m["u"], float), np.asarray(m["v"], float)])
    px = np.array([np.nan if x is None else float(x) for x in m["px"]])
    return q, px


def empirical_worst_sigma(mapped: np.ndarray, min_trials: int = MIN_TRIALS) -> np.ndarray:
    """Per pixel, the worst-direction 1-sigma of mapped pixels ``(K, M, 2)`` over the trials, px ``(M,)``.

    The sample covariance (``K - 1`` denominator) of the trials where the pixel
    is finite, sqrt of its largest eigenvalue; NaN where fewer than
    ``min_trials`` trials mapped the pixel.
    """
    K, M, _ = mapped.shape
    out = np.full(M, np.nan)
    finite = np.all(np.isfinite(mapped), axis=-1)  # (K, M)
    for i in range(M):
        x = mapped[finite[:, i], i]
        if len(x) >= min_trials:
            c = np.cov(x.T)
            out[i] = float(np.sqrt(max(np.linalg.eigvalsh(c)[-1], 0.0)))
    return out


def aggregate_pair(ref_row, trial_rows: list, mapper, truth=None) -> tuple[dict, dict | None]:
    """The summary row and the per-pixel maps of one (rig, method).

    ``ref_row``: the sigma-0 reference row (ok) or None; ``trial_rows``: every
    trial row (any status); ``mapper(cal_ref, cal_k, q, range_m) -> (M, 2)``:
    the gauge mapping (``methods.uncertainty.gauge_mapped_pixels``);
    ``truth``: ``(o_true (M, 3), d_true (M, 3))`` of the map's pixels ``q`` in
    the rig frame, a callable ``truth(q, range_m)`` returning them, or None
    (no bias: real data). See the module docstring.
    """
    from omnibench.reports.metrics import truth_projection_bias

    first = ref_row if ref_row is not None else (trial_rows[0] if trial_rows else {})
    row = {c: np.nan for c in SUMMARY_COLUMNS}
    row.update(rig=first.get("rig", ""), method=first.get("method", ""), model=first.get("model", ""),
               seeds=len(trial_rows), represents=None, note="")
    ok = [r for r in trial_rows if r.get("status") == "ok" and isinstance(r.get("params"), str)]
    row["seeds_ok"] = len(ok)
    if ref_row is None:
        skipped = [r for r in trial_rows if r.get("status") == "skipped"]
        row["note"] = (f"skipped: {skipped[0].get('reason', '')}" if skipped and len(skipped) == len(trial_rows)
                       else "no successful reference (sigma 0) row")
        return row, None
    maps = [(r, _map_of(r)) for r in ok]
    maps = [(r, m) for r, m in maps if m is not None]
    ref_map = _map_of(ref_row)
    if len(maps) < MIN_TRIALS:
        row["note"] = (f"{len(ok)} ok trials of {len(trial_rows)}, {len(maps)} with an uncertainty map: "
                       f"fewer than {MIN_TRIALS}, no empirical spread")
        return row, None
    q = ref_map[0] if ref_map is not None else maps[0][1][0]
    key = {(float(u), float(v)): i for i, (u, v) in enumerate(q)}
    range_m = ref_row.get("uncertainty_range_m")
    if range_m is None or not np.isfinite(range_m):
        range_m = float(np.nanmedian([r.get("uncertainty_range_m", np.nan) for r, _ in maps]))
    row["range_m"], row["pixels"] = float(range_m), len(q)
    cal_ref = calibration_from_row(ref_row)
    predicted = np.full((len(maps), len(q)), np.nan)
    mapped = np.full((len(maps), len(q), 2), np.nan)
    for k, (r, (qk, pk)) in enumerate(maps):
        idx = np.array([key.get((float(u), float(v)), -1) for u, v in qk])
        sel = idx >= 0
        predicted[k, idx[sel]] = pk[sel]
        mapped[k] = mapper(cal_ref, calibration_from_row(r), q, range_m)
    empirical = empirical_worst_sigma(mapped)
    with np.errstate(all="ignore"):
        pred = np.nanmean(np.where(np.isfinite(predicted), predicted, np.nan), axis=0)
        ratio = np.where(pred > 0, empirical / pred, np.nan)
    fin = ratio[np.isfinite(ratio)]
    if fin.size:
        row["uncertainty_ratio"] = float(np.median(fin))
        row["uncertainty_ratio_p05"], row["uncertainty_ratio_p95"] = (float(x) for x in np.percentile(fin, [5, 95]))
    else:
        row["note"] = "no pixel with both a predicted and an empirical sigma"
    row["sigma_predicted_px"] = float(np.nanmean(pred)) if np.isfinite(pred).any() else np.nan
    row["sigma_empirical_px"] = float(np.nanmean(empirical)) if np.isfinite(empirical).any() else np.nan
    bias = np.full(len(q), np.nan)
    if truth is not None:
        o_true, d_true = truth(q, range_m) if callable(truth) else truth
        bias = truth_projection_bias(cal_ref, q, o_true, d_true, range_m)["bias_map_px"]
        if np.isfinite(bias).any():
            row["bias_px"] = float(np.nanmean(bias))
            if np.isfinite(row["sigma_empirical_px"]):
                row["represents"] = bool(row["bias_px"] < REPRESENTS_FRACTION * row["sigma_empirical_px"])
    if len(ok) < len(trial_rows):
        row["note"] = (row["note"] + "; " if row["note"] else "") + f"{len(trial_rows) - len(ok)} trials failed"

    def js(a):
        return [None if not np.isfinite(x) else round(float(x), 6) for x in a]

    maps_doc = {"rig": row["rig"], "method": row["method"], "model": row["model"], "range_m": float(range_m),
                "seeds_ok": len(ok), "seeds": len(trial_rows), "u": q[:, 0].tolist(), "v": q[:, 1].tolist(),
                "ratio": js(ratio), "sigma_predicted_px": js(pred), "sigma_empirical_px": js(empirical),
                "bias_px": js(bias)}
    for c in ("image_w", "image_h"):
        if c in first:
            maps_doc[c] = first.get(c)
    return row, maps_doc


def rig_truth(rig):
    """``truth(q, range_m) -> (o (M, 3), d (M, 3))``: the rig's true rays of pixels ``q`` (rig frame;
    NaN where the pixel sees nothing), as :func:`renderers.truth.ray_grid` traces them."""
    def truth(q, range_m):
        o, d, valid = rig.trace(np.asarray(q, float))
        o, d = np.array(o, float), np.array(d, float)
        o[~valid], d[~valid] = np.nan, np.nan
        return o, d

    return truth


def run_montecarlo(suite, df, out_dir, log=print):
    """Aggregate the Monte-Carlo rows of ``df`` (see the module docstring); returns the summary DataFrame."""
    import pandas as pd

    from omnibench.methods.uncertainty import gauge_mapped_pixels

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    folder = out_dir / "montecarlo"
    if folder.exists():  # nothing of an earlier run may pass for this one's
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    mc = df[df["split"] == "montecarlo"] if "split" in df.columns else df.iloc[0:0]
    rigs = {e.name: e.rig for e in getattr(suite, "rigs", [])}
    rows = []
    for (rig, method), g in mc.groupby(["rig", "method"], sort=False):
        recs = g.to_dict("records")
        refs = [r for r in recs if int(r["cv_subset"]) < 0 and r.get("status") == "ok"]
        trials = sorted((r for r in recs if int(r["cv_subset"]) >= 0), key=lambda r: int(r["cv_subset"]))
        truth = rig_truth(rigs[rig]) if rigs.get(rig) is not None else None
        try:
            row, maps = aggregate_pair(refs[0] if refs else None, trials, gauge_mapped_pixels, truth)
        except Exception as e:  # one pair's failure is reported in its row, not the whole table's
            row = {c: np.nan for c in SUMMARY_COLUMNS}
            row.update(rig=rig, method=method, model=recs[0].get("model", ""), seeds=len(trials),
                       seeds_ok=sum(r.get("status") == "ok" for r in trials), represents=None,
                       note=f"aggregation failed: {type(e).__name__}: {e}"[:300])
            maps = None
        rows.append(row)
        if maps is not None:
            (folder / f"ratio_map-{_slug(rig)}-{_slug(method)}.json").write_text(json.dumps(maps))
    table = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    table["represents"] = table["represents"].astype(object)
    table.to_csv(out_dir / "montecarlo.csv", index=False)
    table.to_parquet(out_dir / "montecarlo.parquet", index=False)
    log(f"[montecarlo] {len(table)} rig x method pairs in {time.perf_counter() - t0:.1f} s")
    return table
