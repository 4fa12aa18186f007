"""Regression checks: record a suite's results as a baseline, compare a re-run with it.

A baseline (``results/baselines/NAME.parquet``, committed) is the results
table reduced to each run's identity (:data:`IDENTITY`), its status and
reason, the checked metrics (:data:`CHECKED`) and the library versions it was
recorded with. ``omnibench check`` re-runs the suite with the calibrations
*not* taken from the cache (renders and observations may be: they are keyed by
their own code) and compares run by run:

- **status**: a run that was ``ok`` and now is not is *worse* (with the new
  reason); one that failed and now is ``ok`` is *better*; one that failed and
  now fails differently (another status, or another reason once numbers are
  masked) is *changed*, which gates like worse: the baseline says how a
  method fails, and a new way of failing needs a look and a re-recorded
  baseline.
- **metrics** (runs ``ok`` in both): ``new`` is the same as ``base`` when
  ``|new - base| <= max(rel * |base|, floor)``; otherwise worse or better by
  the metric's direction (:data:`CHECKED`). A metric that had a value and lost
  it (NaN) is worse. Tolerances are per observation mode, because points mode
  is deterministic (the same noise draw: only floating-point reordering moves
  it) while images mode goes through the renderer and the detector:
  :data:`DEFAULT_TOLERANCES`, overridden by the suite's ``[check]`` table.
  The floor is what makes exact-data groups (errors of 1e-13 px) checkable:
  with a relative tolerance alone they would be unchecked below any absolute
  slack, with an absolute one alone a 1e11-fold regression would pass.
- a run of the baseline that the re-run lacks is *missing* (gates); a run the
  baseline lacks is *new* (reported only).

The table prints worse, changed and better apart, with base, new, the change
and the tolerance. Library versions that differ from the baseline's are
printed first: numbers may move for that reason alone.
"""

from __future__ import annotations

import math
import re

import numpy as np

#: the columns that identify one run of a suite
IDENTITY = ["rig", "method", "obs_mode", "sigma_px", "repetition", "split", "cv_train_views", "cv_subset"]
#: checked metrics and their direction: +1 lower is better, -1 higher is better
CHECKED = {
    "rmse_train_px": +1,
    "rmse_heldout_px": +1,
    "ray_angle_error_deg": +1,
    "ray_angle_max_deg": +1,
    "f_rel_err": +1,
    "xi_abs_err": +1,
    "alpha_abs_err": +1,
    "c_err_px": +1,
    "heldout_invalid_frac": +1,
    "model_valid_frac": -1,
    "views_used": -1,
}
#: library versions recorded with a baseline and compared by the check
VERSION_COLUMNS = ["python_version", "numpy_version", "scipy_version", "opencv_version", "mitsuba_version",
                   "drjit_version"]
_PX = ("rmse_train_px", "rmse_heldout_px", "c_err_px")
_DEG = ("ray_angle_error_deg", "ray_angle_max_deg")
_ONE = ("f_rel_err", "xi_abs_err", "alpha_abs_err", "heldout_invalid_frac", "model_valid_frac")


def _mode_tolerances(rel: float, px: float, deg: float, one: float) -> dict:
    tol = {m: {"rel": rel, "floor": px} for m in _PX}
    tol.update({m: {"rel": rel, "floor": deg} for m in _DEG})
    tol.update({m: {"rel": rel, "floor": one} for m in _ONE})
    tol["views_used"] = {"rel": 0.0, "floor": 0.0}
    return tol


#: per observation mode, per metric: ``{rel, floor}``. Points mode: the same numbers up to
#: floating-point reordering (a 2 % focal bias moves f_rel_err by 0.02, a pixel of centre shift
#: c_err_px by about 1 px); images mode: renders and detection on top; real corners ("corners"):
#: as points.
DEFAULT_TOLERANCES = {
    "points": _mode_tolerances(rel=1e-4, px=1e-6, deg=1e-6, one=1e-7),
    "corners": _mode_tolerances(rel=1e-4, px=1e-6, deg=1e-6, one=1e-7),
    "images": _mode_tolerances(rel=0.02, px=1e-3, deg=1e-3, one=1e-4),
}
VERDICTS_THAT_FAIL = ("worse", "changed", "missing")


def tolerances(suite=None) -> dict:
    """``{mode: {metric: {rel, floor}}}``: the defaults with the suite's ``[check]`` table on top."""
    out = {mode: {m: dict(t) for m, t in tol.items()} for mode, tol in DEFAULT_TOLERANCES.items()}
    for mode, table in (getattr(suite, "check", None) or {}).items():
        for metric, tol in table.items():
            for m in (out if mode == "*" else [mode]):
                out.setdefault(m, {}).setdefault(metric, {"rel": 0.0, "floor": 0.0}).update(tol)
    return out


def _identity(df) -> list[str]:
    return [c for c in IDENTITY if c in df.columns]


def baseline_table(df) -> "pd.DataFrame":
    """The columns of a results table that a baseline keeps."""
    keep = _identity(df) + ["status", "reason"] + [m for m in CHECKED if m in df.columns] \
        + [c for c in VERSION_COLUMNS if c in df.columns] + [c for c in ("git_commit",) if c in df.columns]
    return df[keep].copy()


_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def normalise_reason(reason) -> str:
    """A failure reason with its numbers masked (``#``), so that 97.3 px and 97.4 px read the same."""
    return _NUMBER.sub("#", str(reason or "")).strip()


def _isnan(x) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def compare_metric(metric: str, base, new, tol: dict) -> tuple[str, float]:
    """``(verdict, allowed change)`` of one metric: same, better, worse or new (no value in the baseline)."""
    if _isnan(base) and _isnan(new):
        return "same", 0.0
    if _isnan(base):
        return "new", 0.0
    if _isnan(new):
        return "worse", 0.0  # it had a value and lost it
    allowed = max(tol.get("rel", 0.0) * abs(base), tol.get("floor", 0.0))
    d = float(new) - float(base)
    if abs(d) <= allowed:
        return "same", allowed
    return ("worse" if CHECKED.get(metric, 1) * d > 0 else "better"), allowed


def version_changes(new_df, base_df) -> list[str]:
    """``"numpy 1.26.4 -> 2.1.0"`` for every library whose version differs from the baseline's."""
    out = []
    for c in VERSION_COLUMNS:
        if c in new_df.columns and c in base_df.columns and len(new_df) and len(base_df):
            b, n = str(base_df[c].iloc[0]), str(new_df[c].iloc[0])
            if b != n:
                out.append(f"{c.removesuffix('_version')} {b} -> {n}")
    return out


def compare(new_df, base_df, tol: dict) -> tuple["pd.DataFrame", bool]:
    """Every compared (run, metric) with base, new and verdict; and whether the check fails.

    ``tol``: from :func:`tolerances`. Runs are matched on :data:`IDENTITY`.
    """
    import pandas as pd

    ident = [c for c in _identity(base_df) if c in new_df.columns]

    def run_key(r) -> tuple:  # NaN never equals NaN: identity values compare as text
        return tuple("nan" if _isnan(r[c]) else (float(r[c]) if isinstance(r[c], (int, float)) else r[c])
                     for c in ident)

    new = {run_key(r): r for r in new_df.to_dict("records")}
    rows = []

    def add(ident_row, metric, base, new_value, verdict, allowed=np.nan, note=""):
        rows.append({**{c: ident_row[c] for c in ident}, "metric": metric, "base": base, "new": new_value,
                     "verdict": verdict, "allowed": allowed, "note": note})

    seen = set()
    for b in base_df.to_dict("records"):
        k = run_key(b)
        seen.add(k)
        n = new.get(k)
        if n is None:
            add(b, "status", b["status"], None, "missing", note="not in the re-run")
            continue
        bs, ns = b["status"], n["status"]
        if bs != "ok" or ns != "ok":
            if bs == ns and normalise_reason(b.get("reason")) == normalise_reason(n.get("reason")):
                verdict, note = "same", ""
            elif bs == "ok":
                verdict, note = "worse", f"now {ns}: {n.get('reason', '')}"
            elif ns == "ok":
                verdict, note = "better", f"was {bs}: {b.get('reason', '')}"
            else:
                verdict, note = "changed", f"was {bs}: {b.get('reason', '')} | now {ns}: {n.get('reason', '')}"
            add(b, "status", bs, ns, verdict, note=note)
            continue
        add(b, "status", bs, ns, "same")
        mode_tol = tol.get(b.get("obs_mode"), tol.get("points", {}))
        for m in CHECKED:
            if m not in base_df.columns:
                continue
            verdict, allowed = compare_metric(m, b.get(m), n.get(m), mode_tol.get(m, {"rel": 0.0, "floor": 0.0}))
            add(b, m, b.get(m), n.get(m), verdict, allowed)
    for k, n in new.items():
        if k not in seen:
            add(n, "status", None, n["status"], "new", note="not in the baseline")
    table = pd.DataFrame(rows)
    fails = bool(len(table)) and table["verdict"].isin(VERDICTS_THAT_FAIL).any()
    return table, bool(fails)


def _fmt(x) -> str:
    if _isnan(x):
        return "nan" if not isinstance(x, str) else x
    if isinstance(x, str):
        return x
    return f"{x:.6g}"


def _change(metric, base, new) -> str:
    if metric == "status" or _isnan(base) or _isnan(new) or isinstance(base, str):
        return ""
    d = float(new) - float(base)
    ratio = f" ({float(new) / float(base):.3g}x)" if float(base) != 0 else ""
    return f"{d:+.3g}{ratio}"


def format_changes(table, all_rows: bool = False) -> str:
    """The check's report: worse, changed, missing, better and new runs apart (or everything)."""
    if table.empty:
        return "nothing to compare"
    sections = [("WORSE", "worse"), ("CHANGED (fails differently)", "changed"), ("MISSING from the re-run", "missing"),
                ("BETTER (re-record the baseline to keep it)", "better"), ("NEW (not in the baseline)", "new")]
    if all_rows:
        sections.append(("SAME", "same"))
    out = []
    for title, verdict in sections:
        t = table[table["verdict"] == verdict]
        if t.empty:
            continue
        out.append(f"{title}: {len(t)}")
        out.append(f"  {'rig':22s} {'method':22s} {'obs':7s} {'sigma':>5s} {'rep':>3s} {'metric':20s} "
                   f"{'base':>11s} {'new':>11s} {'change':>18s} {'allowed':>9s}")
        for _, r in t.iterrows():
            split = "" if r.get("split", "main") in ("main", None) else f" [{r['split']} {r.get('cv_train_views')}" \
                f"#{r.get('cv_subset')}]"
            allowed = "" if _isnan(r["allowed"]) or r["metric"] == "status" else f"{r['allowed']:.2g}"
            out.append(f"  {str(r['rig']) + split:22s} {str(r['method']):22s} {str(r['obs_mode']):7s} "
                       f"{float(r['sigma_px']):5.2g} {int(r.get('repetition', 0)):3d} {r['metric']:20s} "
                       f"{_fmt(r['base']):>11s} {_fmt(r['new']):>11s} {_change(r['metric'], r['base'], r['new']):>18s} "
                       f"{allowed:>9s}")
            if r["note"]:
                out.append(f"      {r['note']}")
    return "\n".join(out) if out else "no metric changed beyond its tolerance"
