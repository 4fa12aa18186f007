"""The report's section "Photometric calibration" (issue 17), from the results table only.

A photometric row is a run of a method whose ``info`` names a ``start_method`` (``photometric-<model>``
and its configured variants, ``methods/photometric.py``); a row of such a method that failed before
writing ``info`` belongs to it by name. Its *start row* is the row of ``info["start_method"]`` with the
same :data:`PAIR_KEYS` (those the table has): the same dataset, observations and split, calibrated by
the corner-based method the photometric fit started from (:func:`pairs`).

Tables (main split; every number a column of the results, means over repetitions; ratios and
differences are presentation):

- :func:`start_table`: per rig (a sweep's rig per value) x observations x photometric method, the
  photometric method against its start and against the best corner-based method of the rig
  (:func:`best_corner_based`: the lowest mean ``ray_angle_error_deg`` among the other methods there),
  on the repetitions where both the photometric and its start row are ``ok``;
- :func:`convergence_table`: the perturbed starts (``info`` ``perturb_focal`` > 0 or
  ``perturb_centre_px`` > 0) against the unperturbed photometric method of the same start, per run;
- :func:`noise_sweep_table`: the rows of sweeps over a render field (``sweep_field`` ``render.*``);
- :func:`real_table`: the real sets (no true rays): held-out RMSE and the halves' projection
  difference ``projection_diff_px`` of the photometric method against its start.

:func:`photometric_section` gives the Markdown and HTML; None without photometric rows.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import html as H
from .tables import main_rows, number, obs_labels, to_markdown

HEAD = "Photometric calibration"

#: the columns a photometric row and its start row share (those present in the table)
PAIR_KEYS = ("rig", "repetition", "obs_mode", "sigma_px", "split", "cv_subset", "sweep", "sweep_field",
             "sweep_value")
#: the columns of one comparison group: a rig (a sweep's rig is one per value) and observation mode
GROUP_KEYS = ("rig", "obs_mode", "sigma_px", "sweep", "sweep_field", "sweep_value")

READING = ("How to read it: each photometric method is compared with the corner-based calibration it started "
           "from (`start`: the row of that method on the same dataset, observations and repetition) on the "
           "repetitions where both are ok (`pairs`), and with the best corner-based method of the rig (the "
           "lowest mean ray-angle error among the methods that are not photometric, on the same observations). "
           "Ratios are photometric / other: below 1 the photometric fit is better. `runs ok` counts the "
           "photometric method's runs that are ok among those attempted. The photometric row's `time_s` "
           "includes its start (it runs the start itself), so `time / start` is at least about 1. "
           "`photometric RMS`: the fit's own residual, grey levels of 255 (corner-based methods have none).")
CONVERGENCE = ("Convergence: the perturbed methods start {what} away from the corner-based start "
               "(poses re-solved from the corners) and should end where the unperturbed photometric method of "
               "the same start ends (`reference`): the differences are perturbed minus reference on the same "
               "run (`f diff`: the larger of the absolute fx and fy differences; `c diff`: the centre's Euclidean "
               "shift; `largest other diff`: the largest absolute difference of the remaining parameters).")
SWEEP_READING = ("The image-noise sweep: each rig of a sweep over a render field (`sweep_field` render.*) "
                 "is one value; the photometric method, its start and the best corner-based method of that "
                 "rig, mean ray-angle error over the repetitions (same pairing as above).")
REAL_READING = ("Real sets (no true rays, so no ray-angle error): held-out RMSE against the corners of the "
                "held-out views and the projection difference of two calibrations from disjoint halves of the "
                "training views (`projection_diff_px`, mrcal-style), photometric against its start, means over "
                "the repetitions where both are ok; `diff dropped`: the photometric mean is below the start's.")


def _info(s) -> dict:
    """A row's ``info`` as a dict ({} when absent or not JSON)."""
    if isinstance(s, dict):
        return s
    if not isinstance(s, str) or not s:
        return {}
    try:
        d = json.loads(s)
    except ValueError:
        return {}
    return d if isinstance(d, dict) else {}


def _mean(values) -> float:
    """The mean of the finite values; NaN when there is none."""
    x = np.array([number(v) for v in values], dtype=float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else math.nan


def _ratio(a: float, b: float) -> float:
    return a / b if np.isfinite(a) and np.isfinite(b) and b != 0 else math.nan


def _hashable(v):
    """A key value that compares equal to itself (NaN -> None)."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return None
    if isinstance(v, np.generic):
        v = v.item()
        return None if isinstance(v, float) and math.isnan(v) else v
    return v


def _key(row, cols) -> tuple:
    return tuple(_hashable(row[c]) for c in cols)


def photometric_methods(df) -> dict[str, dict]:
    """``method -> {"start_method", "perturb_focal", "perturb_centre_px"}`` for every method with a row whose
    ``info`` names a ``start_method`` (its first such row; a perturbation missing from ``info`` is 0)."""
    out: dict[str, dict] = {}
    if "info" not in df.columns or "method" not in df.columns:
        return out
    for method, info in zip(df["method"], df["info"]):
        if method in out or (isinstance(info, str) and "start_method" not in info):
            continue
        d = _info(info)
        if d.get("start_method"):
            out[str(method)] = {"start_method": str(d["start_method"]),
                                "perturb_focal": number(d.get("perturb_focal", 0.0)) or 0.0,
                                "perturb_centre_px": number(d.get("perturb_centre_px", 0.0)) or 0.0}
    return out


def is_perturbed(spec: dict) -> bool:
    return bool(spec.get("perturb_focal", 0) > 0 or spec.get("perturb_centre_px", 0) > 0)


def pairs(df):
    """One row per photometric row (its method in :func:`photometric_methods`, status not ``skipped``):
    ``row`` (its position in ``df``), ``start`` (the position of its start row, or None), ``method``,
    ``start_method``, ``perturbed``. Positions: the labels of ``df.reset_index(drop=True)``, which every
    function here takes ``df`` to first."""
    df = df.reset_index(drop=True)  # row labels 0..N-1: pairs() refers to rows by them
    import pandas as pd

    methods = photometric_methods(df)
    if not methods:
        return pd.DataFrame(columns=["row", "start", "method", "start_method", "perturbed"])
    cols = [c for c in PAIR_KEYS if c in df.columns]
    index = {}
    for i, r in df.iterrows():
        index.setdefault((_key(r, cols), str(r["method"])), i)
    rows = []
    for i, r in df.iterrows():
        spec = methods.get(str(r["method"]))
        if spec is None or r["status"] == "skipped":
            continue
        rows.append({"row": i, "start": index.get((_key(r, cols), spec["start_method"])), "method": str(r["method"]),
                     "start_method": spec["start_method"], "perturbed": is_perturbed(spec)})
    out = pd.DataFrame(rows, columns=["row", "start", "method", "start_method", "perturbed"])
    out["start"] = pd.Series([r["start"] for r in rows], index=out.index, dtype=object)  # None stays None
    return out


def _group_cols(df) -> list[str]:
    return [c for c in GROUP_KEYS if c in df.columns]


def real_rigs(df) -> set[str]:
    """Rigs without true rays: no row with a finite ``ray_angle_error_deg`` and no ``rig_fov_deg`` (real sets)."""
    out = set()
    for rig, g in df.groupby("rig", sort=False):
        ray = np.array([number(v) for v in g["ray_angle_error_deg"]]) if "ray_angle_error_deg" in g else np.array([])
        fov = np.array([number(v) for v in g["rig_fov_deg"]]) if "rig_fov_deg" in g else np.array([])
        if not np.isfinite(ray).any() and not np.isfinite(fov).any():
            out.add(str(rig))
    return out


def best_corner_based(df, photometric: set[str]) -> dict[tuple, tuple[str, float]]:
    """Per group (:data:`GROUP_KEYS`, main split): ``(method, mean ray_angle_error_deg)`` of the method, not in
    ``photometric``, with the lowest mean over its ok rows (ties: the first name); groups without one absent."""
    df = df.reset_index(drop=True)  # row labels 0..N-1: pairs() refers to rows by them
    out = {}
    if "ray_angle_error_deg" not in df.columns:
        return out
    d = main_rows(df)
    d = d[(d["status"] == "ok") & ~d["method"].astype(str).isin(photometric)]
    cols = _group_cols(d)
    for key, g in d.groupby(cols, sort=False, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        best = None
        for method, gm in sorted(g.groupby("method", sort=False), key=lambda kv: str(kv[0])):
            m = _mean(gm["ray_angle_error_deg"])
            if np.isfinite(m) and (best is None or m < best[1]):
                best = (str(method), m)
        if best is not None:
            out[tuple(_hashable(k) for k in key)] = best
    return out


def _col(df, i, col) -> float:
    return number(df.at[i, col]) if col in df.columns and i is not None else math.nan


def _compared(df, p):
    """The main-split pairs with their group key, obs label and whether both rows are ok."""
    d = p[[df.at[i, "split"] == "main" if "split" in df.columns else True for i in p["row"]]].copy()
    cols = _group_cols(df)
    d["group"] = [tuple(_hashable(df.at[i, c]) for c in cols) for i in d["row"]]
    d["ok"] = [df.at[i, "status"] == "ok" for i in d["row"]]
    d["both_ok"] = [bool(ok and s is not None and df.at[s, "status"] == "ok") for ok, s in zip(d["ok"], d["start"])]
    labels = obs_labels(df)
    d["obs"] = [labels[i] for i in d["row"]]
    return d


def _start_rows(df, p, best, which_rigs) -> list[dict]:
    """The rows of :func:`start_table` and :func:`noise_sweep_table`, every number as a float."""
    d = _compared(df, p)
    cols = _group_cols(df)
    out = []
    for (group, method), g in d.groupby(["group", "method"], sort=False):
        rig = str(group[cols.index("rig")])
        if rig not in which_rigs:
            continue
        both = g[g["both_ok"]]
        ph, st = list(both["row"]), list(both["start"])
        row = {"rig": rig, "observations": g["obs"].iloc[0], "method": method, "start": g["start_method"].iloc[0],
               "runs ok": f"{int(g['ok'].sum())}/{len(g)}", "pairs": len(both)}
        for k in ("sweep", "sweep_field", "sweep_value"):
            row[k] = group[cols.index(k)] if k in cols else ""
        for col, head in (("ray_angle_error_deg", "ray angle [deg]"), ("rmse_heldout_px", "held-out RMSE [px]"),
                          ("c_err_px", "c err [px]"), ("f_rel_err", "f rel err"), ("time_s", "time [s]"),
                          ("projection_diff_px", "halves diff [px]")):
            row[head] = _mean(_col(df, i, col) for i in ph)
            row[f"start {head}"] = _mean(_col(df, i, col) for i in st)
        row["photometric RMS [grey levels]"] = _mean(_photometric_rms(df, i) for i in ph)
        b = best.get(group)
        row["best corner-based"] = b[0] if b else "-"
        row["best ray angle [deg]"] = b[1] if b else math.nan
        out.append(row)
    return out


def _photometric_rms(df, i) -> float:
    """The row's ``photometric_rms`` column, or the same number in its ``info`` (tables written before the
    column existed)."""
    v = _col(df, i, "photometric_rms")
    if np.isfinite(v):
        return v
    return number(_info(df.at[i, "info"]).get("photometric_rms")) if "info" in df.columns else math.nan


def start_table(df, p=None, best=None):
    """Per rig x observations x photometric method (main split, synthetic rigs): the photometric method against
    its start and the best corner-based method (means over the pairs where both are ok)."""
    df = df.reset_index(drop=True)  # row labels 0..N-1: pairs() refers to rows by them
    import pandas as pd

    p = pairs(df) if p is None else p
    best = best_corner_based(df, set(photometric_methods(df))) if best is None else best
    rigs = set(df["rig"].astype(str)) - real_rigs(df)
    rows = _start_rows(df, p, best, rigs)
    cols = ["rig", "observations", "method", "start", "runs ok", "pairs", "ray angle [deg]",
            "start ray angle [deg]", "ray angle / start", "best corner-based", "best ray angle [deg]",
            "ray angle / best", "held-out RMSE [px]", "start held-out RMSE [px]", "c err [px]", "start c err [px]",
            "f rel err", "start f rel err", "photometric RMS [grey levels]", "time [s]", "start time [s]",
            "time / start"]
    for r in rows:
        r["ray angle / start"] = _ratio(r["ray angle [deg]"], r["start ray angle [deg]"])
        r["ray angle / best"] = _ratio(r["ray angle [deg]"], r["best ray angle [deg]"])
        r["time / start"] = _ratio(r["time [s]"], r["start time [s]"])
    return pd.DataFrame(rows, columns=cols) if rows else pd.DataFrame(columns=cols)


def _sweep_order(value) -> tuple:
    try:
        return (0, float(json.loads(value)), "")
    except (TypeError, ValueError):
        return (1, 0.0, str(value))


def noise_sweep_table(df, p=None, best=None):
    """The rows of sweeps over a render field (``sweep_field`` ``render.*``): per sweep, value, observations and
    photometric method, the mean ray angle of the photometric method, its start and the best corner-based."""
    df = df.reset_index(drop=True)  # row labels 0..N-1: pairs() refers to rows by them
    import pandas as pd

    cols = ["sweep", "field", "value", "observations", "method", "pairs", "ray angle [deg]", "start",
            "start ray angle [deg]", "ray angle / start", "best corner-based", "best ray angle [deg]",
            "ray angle / best", "photometric RMS [grey levels]"]
    if "sweep_field" not in df.columns:
        return pd.DataFrame(columns=cols)
    p = pairs(df) if p is None else p
    best = best_corner_based(df, set(photometric_methods(df))) if best is None else best
    field = df["sweep_field"].fillna("").astype(str)
    rigs = set(df.loc[field.str.startswith("render."), "rig"].astype(str))
    rows = []
    for r in _start_rows(df, p, best, rigs):
        rows.append({"sweep": r["sweep"], "field": r["sweep_field"], "value": r["sweep_value"],
                     "observations": r["observations"], "method": r["method"], "pairs": r["pairs"],
                     "ray angle [deg]": r["ray angle [deg]"], "start": r["start"],
                     "start ray angle [deg]": r["start ray angle [deg]"],
                     "ray angle / start": _ratio(r["ray angle [deg]"], r["start ray angle [deg]"]),
                     "best corner-based": r["best corner-based"], "best ray angle [deg]": r["best ray angle [deg]"],
                     "ray angle / best": _ratio(r["ray angle [deg]"], r["best ray angle [deg]"]),
                     "photometric RMS [grey levels]": r["photometric RMS [grey levels]"]})
    rows.sort(key=lambda r: (str(r["sweep"]), str(r["observations"]), r["method"], _sweep_order(r["value"])))
    return pd.DataFrame(rows, columns=cols) if rows else pd.DataFrame(columns=cols)


def real_table(df, p=None):
    """Per real set x observations x photometric method (main split): held-out RMSE and the halves' projection
    difference of the photometric method and its start (means over the pairs where both are ok)."""
    df = df.reset_index(drop=True)  # row labels 0..N-1: pairs() refers to rows by them
    import pandas as pd

    cols = ["rig", "observations", "method", "start", "runs ok", "pairs", "held-out RMSE [px]",
            "start held-out RMSE [px]", "halves diff [px]", "start halves diff [px]", "halves diff / start",
            "diff dropped"]
    p = pairs(df) if p is None else p
    rows = []
    for r in _start_rows(df, p, {}, real_rigs(df)):
        a, b = r["halves diff [px]"], r["start halves diff [px]"]
        rows.append({**{c: r[c] for c in cols[:10]}, "halves diff / start": _ratio(a, b),
                     "diff dropped": ("yes" if a < b else "no") if np.isfinite(a) and np.isfinite(b) else "-"})
    return pd.DataFrame(rows, columns=cols) if rows else pd.DataFrame(columns=cols)


def _params(df, i) -> dict:
    if i is None or "params" not in df.columns:
        return {}
    d = _info(df.at[i, "params"])
    return {k: number(v) for k, v in d.items()}


def _param_differences(a: dict, b: dict) -> tuple[float, float, str]:
    """``(max |dfx|, |dfy| px; |dc| px; "name: |d|")`` of parameters ``a`` - ``b`` (NaN / "-" where missing)."""
    f = [abs(a[k] - b[k]) for k in ("fx", "fy") if k in a and k in b]
    c = math.hypot(a["cx"] - b["cx"], a["cy"] - b["cy"]) if all(k in a and k in b for k in ("cx", "cy")) else math.nan
    others = [(abs(a[k] - b[k]), k) for k in a if k in b and k not in ("fx", "fy", "cx", "cy")]
    others = [o for o in others if np.isfinite(o[0])]
    other = f"{max(others)[1]}: {max(others)[0]:.3g}" if others else "-"
    return (max(f) if f else math.nan), c, other


def convergence_table(df, p=None):
    """One row per run (main split) of a perturbed photometric method: its status and ray angle, and the
    differences of its parameters and ray angle to the unperturbed photometric method of the same start on the
    same run (``reference``; preferring one of the same model)."""
    df = df.reset_index(drop=True)  # row labels 0..N-1: pairs() refers to rows by them
    import pandas as pd

    cols = ["rig", "observations", "repetition", "method", "perturbation", "status", "ray angle [deg]", "reference",
            "reference status", "reference ray angle [deg]", "d ray angle [deg]", "f diff [px]", "c diff [px]",
            "largest other diff"]
    methods = photometric_methods(df)
    p = pairs(df) if p is None else p
    d = _compared(df, p)
    pert = d[d["perturbed"]]
    if pert.empty:
        return pd.DataFrame(columns=cols)
    key_cols = [c for c in PAIR_KEYS if c in df.columns]
    by_key: dict[tuple, list[int]] = {}
    for i in d.loc[~d["perturbed"], "row"]:
        by_key.setdefault(_key(df.loc[i], key_cols), []).append(i)
    rows = []
    for _, r in pert.iterrows():
        i = r["row"]
        spec = methods[r["method"]]
        model = df.at[i, "model"] if "model" in df.columns else None
        refs = [j for j in by_key.get(_key(df.loc[i], key_cols), [])
                if methods[str(df.at[j, "method"])]["start_method"] == r["start_method"]]
        refs.sort(key=lambda j: (("model" in df.columns and df.at[j, "model"] != model), str(df.at[j, "method"])))
        j = refs[0] if refs else None
        what = []
        if spec["perturb_focal"] > 0:
            what.append(f"f {100 * spec['perturb_focal']:g} %")
        if spec["perturb_centre_px"] > 0:
            what.append(f"c {spec['perturb_centre_px']:g} px")
        ray, ref_ray = _col(df, i, "ray_angle_error_deg"), _col(df, j, "ray_angle_error_deg")
        df_px, dc_px, other = _param_differences(_params(df, i), _params(df, j)) if j is not None else \
            (math.nan, math.nan, "-")
        rows.append({"rig": str(df.at[i, "rig"]), "observations": r["obs"],
                     "repetition": df.at[i, "repetition"] if "repetition" in df.columns else "-",
                     "method": r["method"], "perturbation": ", ".join(what), "status": str(df.at[i, "status"]),
                     "ray angle [deg]": ray, "reference": str(df.at[j, "method"]) if j is not None else "-",
                     "reference status": str(df.at[j, "status"]) if j is not None else "-",
                     "reference ray angle [deg]": ref_ray, "d ray angle [deg]": ray - ref_ray,
                     "f diff [px]": df_px, "c diff [px]": dc_px, "largest other diff": other})
    return pd.DataFrame(rows, columns=cols)


def convergence_line(t) -> str:
    """How many perturbed runs did not end ok, per method."""
    if t.empty:
        return ""
    parts = []
    for method, g in t.groupby("method", sort=False):
        bad = int((g["status"] != "ok").sum())
        parts.append(f"{method}: {bad} of {len(g)} runs not ok")
    total = int((t["status"] != "ok").sum())
    return f"Perturbed starts: {total} of {len(t)} runs not ok ({'; '.join(parts)})."


def _perturbation_words(df) -> str:
    specs = [s for s in photometric_methods(df).values() if is_perturbed(s)]
    focal = sorted({s["perturb_focal"] for s in specs if s["perturb_focal"] > 0})
    centre = sorted({s["perturb_centre_px"] for s in specs if s["perturb_centre_px"] > 0})
    words = ([" / ".join(f"{100 * x:g} %" for x in focal) + " in focal length"] if focal else []) + \
            ([" / ".join(f"{x:g} px" for x in centre) + " in centre"] if centre else [])
    return " and ".join(words) or "off"


def photometric_tables(df) -> dict:
    """``{"start": ..., "convergence": ..., "noise_sweep": ..., "real": ...}``: the section's DataFrames."""
    df = df.reset_index(drop=True)  # row labels 0..N-1: pairs() refers to rows by them
    p = pairs(df)
    best = best_corner_based(df, set(photometric_methods(df)))
    return {"start": start_table(df, p, best), "convergence": convergence_table(df, p),
            "noise_sweep": noise_sweep_table(df, p, best), "real": real_table(df, p)}


def _display(t, drop=()):
    """The table without the columns whose values are all missing (and those in ``drop``)."""
    keep = [c for c in t.columns if c not in drop
            and not all(isinstance(v, float) and math.isnan(v) for v in t[c])]
    return t[keep]


def photometric_section(df, tables_dir=None) -> tuple[list[str], str] | None:
    """Markdown lines and HTML of "Photometric calibration"; None without photometric rows. With ``tables_dir``
    the tables are also written there as ``photometric_<name>.csv``."""
    if df is None or len(df) == 0 or "method" not in df.columns:
        return None
    p = pairs(df)
    if p.empty:
        return None
    tables = photometric_tables(df)
    if tables_dir is not None:
        Path(tables_dir).mkdir(parents=True, exist_ok=True)
        for name, t in tables.items():
            if not t.empty:
                t.to_csv(Path(tables_dir) / f"photometric_{name}.csv", index=False)
    md: list[str] = []
    html = ""
    blocks = []
    if not tables["start"].empty:
        blocks.append(("", _display(tables["start"]), READING))
    if not tables["convergence"].empty:
        blocks.append((convergence_line(tables["convergence"]), _display(tables["convergence"]),
                       CONVERGENCE.format(what=_perturbation_words(df))))
    if not tables["noise_sweep"].empty:
        blocks.append(("", _display(tables["noise_sweep"]), SWEEP_READING))
    if not tables["real"].empty:
        blocks.append(("", _display(tables["real"]), REAL_READING))
    if not blocks:
        note = "The photometric methods have no main-split run to compare."
        return [note, ""], f"<p>{H.html.escape(note)}</p>"
    for line, t, reading in blocks:
        if line:
            md += [line, ""]
            html += f"<p>{H.html.escape(line)}</p>"
        md += [to_markdown(t), "", reading, ""]
        html += H.table_html(t, status_col="status" if "status" in t.columns else None) \
            + f"<p>{H.html.escape(reading)}</p>"
    return md, html
