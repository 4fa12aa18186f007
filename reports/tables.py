"""Tables of a results table: per-rig run tables and the per-method summary.

Every number is a column of the results (reports never recompute a metric);
tables are written as Markdown (for report.md), CSV and LaTeX (booktabs).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

RUN_COLUMNS = [
    ("method", "method"),
    ("obs", "observations"),
    ("status", "status"),
    ("views_used", "views used"),
    ("rmse_train_px", "train RMSE [px]"),
    ("rmse_heldout_px", "held-out RMSE [px]"),
    ("ray_angle_error_deg", "ray angle mean [deg]"),
    ("ray_angle_max_deg", "ray angle max [deg]"),
    ("projection_diff_px", "halves diff [px]"),
    ("xi_abs_err", "xi abs err"),
    ("f_rel_err", "f rel err"),
    ("c_err_px", "c err [px]"),
    ("obs_rmse_px", "obs vs truth [px]"),
    ("time_s", "time [s]"),
]


def obs_label(row) -> str:
    if row["obs_mode"] in ("images", "corners"):  # detected / a toolbox's corners: no added noise
        return str(row["obs_mode"])
    return f"{row['obs_mode']} sigma={row['sigma_px']:g}"


def obs_labels(df):
    """:func:`obs_label` of every row, as a Series on ``df``'s index (one pass over the distinct pairs)."""
    import pandas as pd

    if df.empty:
        return pd.Series([], index=df.index, dtype=object)
    pairs = list(zip(df["obs_mode"], df["sigma_px"]))
    label = {p: obs_label({"obs_mode": p[0], "sigma_px": p[1]}) for p in set(pairs)}
    return pd.Series([label[p] for p in pairs], index=df.index, dtype=object)


def fmt(x) -> str:
    if x is None or (isinstance(x, (float, np.floating)) and math.isnan(x)):
        return "-"
    if isinstance(x, (float, np.floating)):
        if x == 0:
            return "0"
        if abs(x) < 1e-3 or abs(x) >= 1e4:
            return f"{x:.2e}"
        return f"{x:.4g}"
    return str(x)


def number(x) -> float:
    """``x`` as a float, NaN where it is none (None, a string, a missing cell)."""
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def read_stage(results_dir, name: str):
    """A stage's own table ``results_dir/name`` (CSV, as a DataFrame), None when the stage did not run."""
    import pandas as pd

    path = Path(results_dir) / name
    return pd.read_csv(path) if path.is_file() else None


def main_rows(df):
    """The main split's rows (cross-validation stages are reported as curves)."""
    return df[df["split"] == "main"] if "split" in df.columns else df


def run_table(g):
    """One rig's runs: a DataFrame with display headers."""
    import pandas as pd

    out = {}
    for col, head in RUN_COLUMNS:
        if col == "obs":
            out[head] = list(obs_labels(g))
        else:
            out[head] = list(g[col]) if col in g.columns else [np.nan] * len(g)
    return pd.DataFrame(out)


#: The method table's columns and what each means, in table order: the one place they are defined
#: (report.md and report.html print them under the table, after :data:`METHOD_RUNS`).
METHOD_RUNS = ("Each row pools the method's main-split runs: every rig, observation mode and repetition "
               "(the cross-validation stages are left out).")
METHOD_COLUMNS = {
    "method": "the method's name (`omnibench methods`, or the suite's `[[methods]]` name)",
    "model": "the camera model it fits",
    "pattern": "the target kinds of its attempted runs (chessboard, circle-grid, corner-cube, aprilgrid, charuco)",
    "criterion": "what it minimises",
    "solver": "how it minimises it",
    "largest FOV < 1 px [deg]": "the widest rig field of view (`rig_fov_deg`, from the rig's exact geometry) "
                                "among its successful runs with held-out RMSE under 1 px; "
                                "\"-\" when there is none (real sets have no known field of view)",
    "held-out RMSE [px] (median)": "median `rmse_heldout_px` of its successful runs: the held-out views "
                                   "posed with the calibrated intrinsics fixed",
    "ray angle [deg] (mean)": "mean `ray_angle_error_deg` of its successful runs: the angle between each "
                              "pixel's calibrated and true ray, averaged over the image (synthetic rigs only)",
    "time [s] (median)": "median wall-clock calibration time `time_s` of its successful runs",
    "failure rate": "the share of its attempted runs whose status is not ok (failed, error, timeout)",
    "runs": "its attempted runs (skipped ones not counted)",
    "skipped": "its runs skipped because the rig or target cannot supply what it needs "
               "(or the method is not installed)",
}


def _summary_row(method: str, all_runs) -> dict:
    """The :data:`METHOD_COLUMNS` of one method from its main-split rows."""
    g = all_runs[all_runs["status"] != "skipped"]
    ok = g[g["status"] == "ok"]
    good = ok[ok["rmse_heldout_px"] < 1.0] if "rmse_heldout_px" in ok else ok.iloc[0:0]
    criterion = all_runs["method_criterion"].iloc[0] if "method_criterion" in all_runs else ""
    return {
        "method": method,
        "model": all_runs["model"].iloc[0],
        "pattern": (", ".join(sorted(set(g["target_kind"].dropna()))) or "-") if "target_kind" in g
                   else "chessboard",
        "criterion": criterion or "reprojection error",
        "solver": all_runs["method_solver"].iloc[0] if "method_solver" in all_runs else "",
        "largest FOV < 1 px [deg]": float(good["rig_fov_deg"].max()) if len(good) and "rig_fov_deg" in good else np.nan,
        "held-out RMSE [px] (median)": float(ok["rmse_heldout_px"].median()) if len(ok) else np.nan,
        "ray angle [deg] (mean)": (float(ok["ray_angle_error_deg"].mean())
                                   if len(ok) and "ray_angle_error_deg" in ok else np.nan),
        "time [s] (median)": float(ok["time_s"].median()) if len(ok) else np.nan,
        "failure rate": float((g["status"] != "ok").mean()) if len(g) else np.nan,
        "runs": len(g),
        "skipped": int((all_runs["status"] == "skipped").sum()),
    }


def method_summary(df):
    """The measured counterpart of Caron's Table 3.2, one row per method: :data:`METHOD_COLUMNS`."""
    import pandas as pd

    rows = [_summary_row(m, g) for m, g in main_rows(df).groupby("method", sort=True)]
    return pd.DataFrame(rows, columns=list(METHOD_COLUMNS))


def column_definitions_markdown(definitions: dict) -> str:
    """A Markdown list, one ``- **column**: definition`` line per column."""
    return "\n".join(f"- **{col}**: {text}" for col, text in definitions.items())


def to_markdown(t) -> str:
    cols = list(t.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, r in t.iterrows():
        lines.append("| " + " | ".join(fmt(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def _tex_escape(s: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
                 ("$", r"\$"), ("{", r"\{"), ("}", r"\}")):
        s = s.replace(a, b)
    return s


def to_latex(t, caption: str = "") -> str:
    """A booktabs table (needs ``\\usepackage{booktabs}``)."""
    cols = list(t.columns)
    align = "".join("l" if t[c].dtype == object else "r" for c in cols)
    lines = [r"\begin{table}[t]", r"\centering", rf"\begin{{tabular}}{{{align}}}", r"\toprule",
             " & ".join(_tex_escape(str(c)) for c in cols) + r" \\", r"\midrule"]
    for _, r in t.iterrows():
        lines.append(" & ".join(_tex_escape(fmt(r[c])) for c in cols) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    if caption:
        lines.append(rf"\caption{{{_tex_escape(caption)}}}")
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"
