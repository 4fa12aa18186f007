"""The report's section "Success over seeds", from the ``split == "seeds"`` rows only.

The seeds stage runs each method on ``K`` datasets of a rig (new random
poses, ``cv_subset = k``, ``dataset_seed`` set). Per rig x method: the success
rate (ok rows / all rows), the failures counted by ``failure_stage`` ("data",
"initialisation", "optimisation", "sanity", "timeout", "error", "skipped"),
the median ``ray_angle_error_deg`` and ``rmse_heldout_px`` of the successes;
pairs below :data:`TARGET_RATE` (99 %) are flagged. The figure: success rate
against the field of view for the field-of-view sweeps (sweep field holding
``fov``; the sweep value, else ``rig_fov_deg``), one line per method.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import html as H
from .figures import _plt, _save
from .tables import to_markdown

#: the issue's target: our bundle adjustment succeeds in at least 99 % of the seeds
TARGET_RATE = 0.99


def _seeds(df):
    return df[df["split"] == "seeds"] if "split" in df.columns else df.iloc[0:0]


def _median_ok(g, col):
    if col not in g.columns:
        return math.nan
    x = np.asarray(g[col], dtype=float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else math.nan


def success_table(df):
    """One row per rig x method of the seeds rows: seeds, ok, success rate, failures by stage, medians, flag."""
    import pandas as pd

    d = _seeds(df)
    rows = []
    for (rig, method), g in d.groupby(["rig", "method"], sort=False):
        ok = g[g["status"] == "ok"]
        bad = g[g["status"] != "ok"]
        stages = (bad["failure_stage"].fillna("").replace("", "unknown") if "failure_stage" in bad.columns
                  else pd.Series(["unknown"] * len(bad), dtype=object))
        counts = stages.value_counts()
        rate = len(ok) / len(g) if len(g) else math.nan
        rows.append({"rig": rig, "method": method, "seeds": len(g), "ok": len(ok), "success_rate": rate,
                     "failures": ", ".join(f"{k} {v}" for k, v in counts.items()) or "-",
                     "median ray_angle_error_deg": _median_ok(ok, "ray_angle_error_deg"),
                     "median rmse_heldout_px": _median_ok(ok, "rmse_heldout_px"),
                     "below 99 %": "yes" if rate < TARGET_RATE else ""})
    return pd.DataFrame(rows)


def _fov_of(g) -> float:
    """A seeds group's field of view, degrees: the FOV sweep's value, else the rig's measured ``rig_fov_deg``."""
    r = g.iloc[0]
    try:
        v = json.loads(r.get("sweep_value") or "null")
    except (TypeError, ValueError):
        v = None
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    return float(r["rig_fov_deg"]) if "rig_fov_deg" in g.columns and r["rig_fov_deg"] is not None else math.nan


def fov_figure(df, fig_dir: Path, slug):
    """Success rate against the field of view, one panel per FOV sweep, one line per method; or None."""
    d = _seeds(df)
    if d.empty or "sweep_field" not in d.columns:
        return None
    d = d[d["sweep_field"].fillna("").str.contains("fov")]
    if d.empty:
        return None
    plt = _plt()
    sweeps = list(dict.fromkeys(d["sweep"]))
    fig, axes = plt.subplots(1, len(sweeps), figsize=(4.6 * len(sweeps), 3.4), squeeze=False)
    for ax, sweep in zip(axes[0], sweeps):
        s = d[d["sweep"] == sweep]
        for method, gm in s.groupby("method", sort=False):
            pts = sorted((_fov_of(g), float((g["status"] == "ok").mean())) for _, g in gm.groupby("rig", sort=False))
            ax.plot([p[0] for p in pts], [100 * p[1] for p in pts], marker="o", ms=3, lw=1, label=method)
        ax.axhline(100 * TARGET_RATE, color="0.5", ls="--", lw=0.8)
        ax.set_xlabel("field of view [deg]")
        ax.set_ylabel("success rate [%]")
        ax.set_ylim(-3, 103)
        ax.set_title(f"sweep {sweep}", fontsize=9)
        ax.legend(fontsize=6)
    png = _save(fig, fig_dir, slug("success_fov"), tight=True)
    return png, ("Success rate over the seeds (random view sets) against the field of view, one line per method; "
                 f"dashed: the {100 * TARGET_RATE:g} % target.")


def success_section(df, fig_dir: Path, slug) -> tuple[list[str], str, list[tuple[Path, str]]] | None:
    """Markdown lines, HTML and figures of "Success over seeds"; None without seeds rows."""
    t = success_table(df)
    if t.empty:
        return None
    flagged = t[t["below 99 %"] == "yes"]
    line = (f"{len(t) - len(flagged)} of {len(t)} rig x method pairs succeed in at least {100 * TARGET_RATE:g} % "
            "of the seeds" + (": below it, " + ", ".join(f"{r['method']} on {r['rig']} "
                                                         f"({100 * r['success_rate']:.0f} %)"
                                                         for _, r in flagged.iterrows()) if len(flagged) else "")
            + ".")
    shown = t.assign(success_rate=[f"{100 * x:.1f} %" for x in t["success_rate"]])
    fig = fov_figure(df, fig_dir, slug)
    figs = [fig] if fig else []
    md = [line, "", to_markdown(shown), ""]
    for png, cap in figs:
        md += [f"![{png.stem}](figures/{png.name})", "", f"*{cap}*", ""]
    html = (f"<p>{H.html.escape(line)}</p>" + H.table_html(shown)
            + "".join(H.image_html(p, c) for p, c in figs))
    return md, html, figs
