"""Tables of a results table: per-rig run tables and the per-method summary.

Every number is a column of the results (reports never recompute a metric);
tables are written as Markdown (for report.md), CSV and LaTeX (booktabs).
"""

from __future__ import annotations

import math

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


def main_rows(df):
    """The main split's rows (cross-validation stages are reported as curves)."""
    return df[df["split"] == "main"] if "split" in df.columns else df


def run_table(g):
    """One rig's runs: a DataFrame with display headers."""
    import pandas as pd

    out = {}
    for col, head in RUN_COLUMNS:
        if col == "obs":
            out[head] = [obs_label(r) for _, r in g.iterrows()]
        else:
            out[head] = list(g[col]) if col in g.columns else [np.nan] * len(g)
    return pd.DataFrame(out)


def method_summary(df):
    """The measured counterpart of Caron's Table 3.2, one row per method.

    Model, pattern, criterion, solver; the largest rig field of view it
    calibrated with held-out RMSE under 1 px; median held-out RMSE and mean
    ray-angle error over its successful main-split runs; median time;
    failure rate (runs attempted whose status is not ok; ``skipped`` runs, where
    the rig or target could not supply what the method needs, are counted
    apart). The pattern is the target kind of the runs attempted.
    """
    import pandas as pd

    d = main_rows(df)
    rows = []
    for m, all_runs in d.groupby("method", sort=True):
        g = all_runs[all_runs["status"] != "skipped"]
        ok = g[g["status"] == "ok"]
        good = ok[ok["rmse_heldout_px"] < 1.0] if "rmse_heldout_px" in ok else ok.iloc[0:0]
        rows.append({
            "method": m,
            "model": all_runs["model"].iloc[0],
            "pattern": (", ".join(sorted(set(g["target_kind"].dropna()))) or "-") if "target_kind" in g
                       else "chessboard",
            "criterion": (all_runs["method_criterion"].iloc[0]
                          if "method_criterion" in all_runs and all_runs["method_criterion"].iloc[0]
                          else "reprojection error"),
            "solver": all_runs["method_solver"].iloc[0] if "method_solver" in all_runs else "",
            "largest FOV < 1 px [deg]": float(good["rig_fov_deg"].max()) if len(good) and "rig_fov_deg" in good else np.nan,
            "held-out RMSE [px] (median)": float(ok["rmse_heldout_px"].median()) if len(ok) else np.nan,
            "ray angle [deg] (mean)": float(ok["ray_angle_error_deg"].mean()) if len(ok) and "ray_angle_error_deg" in ok else np.nan,
            "time [s] (median)": float(ok["time_s"].median()) if len(ok) else np.nan,
            "failure rate": float((g["status"] != "ok").mean()) if len(g) else np.nan,
            "runs": len(g),
            "skipped": int((all_runs["status"] == "skipped").sum()),
        })
    return pd.DataFrame(rows)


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
