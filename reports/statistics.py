"""The report's section "Is this RMS good?": measured errors against their statistical expectations.

From the results rows only (main split), per rig (and real set) x method:
the training RMSE against its expectation ``train_rmse_expected_px``
(``sigma * sqrt(2) * sqrt(1 - p / (2N))``) and their ratio
``train_rmse_ratio``, the held-out RMSE against its expectation
(``heldout_rmse_expected_px``, ``heldout_rmse_ratio``), the parameter errors
in units of their predicted sigma (``param_error_sigmas``), and the predicted
mean projection uncertainty (``uncertainty_mean_px``) beside the measured
difference of two half-calibrations (``projection_diff_px``). The figure puts
the predicted uncertainty map (``uncertainty_map``) beside the halves'
projection difference map (``projection_diff_map``) for the rows that have
both. Every number is a column of the results (``bench/evaluate.py``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import html as H
from .figures import _gridded, _plt, _save
from .tables import main_rows, obs_labels, to_markdown

#: (column, header) of the table, in order; a column the results lack is left out
COLUMNS = [("rmse_train_px", "train RMSE px"), ("train_rmse_expected_px", "train expected px"),
           ("train_rmse_ratio", "train ratio"), ("rmse_heldout_px", "held-out RMSE px"),
           ("heldout_rmse_expected_px", "held-out expected px"), ("heldout_rmse_ratio", "held-out ratio"),
           ("param_error_sigmas", "param error / sigma"), ("uncertainty_mean_px", "predicted sigma px"),
           ("projection_diff_px", "halves' diff px"), ("uncertainty_note", "note")]
#: the section appears when the results have any of these
NEW_COLUMNS = ("train_rmse_ratio", "heldout_rmse_ratio", "param_error_sigmas", "uncertainty_mean_px")
_MAX_MAP_ROWS = 12

READING = ("How to read it: each ratio is measured / expected, so 1 is right. Training RMSE expected: "
           "sigma * sqrt(2) * sqrt(1 - p / (2N)) (sigma the noise, p the parameters, N the training corners): "
           "a ratio above 1 says the model cannot follow the data (model error) or the noise is larger than "
           "estimated; below 1 the model fits the noise (over-fitting). Held-out ratio above 1: the calibration is "
           "worse on new views than its noise explains. `param_error_sigmas` (truth known): the parameter errors "
           "in units of their predicted sigma, about 1 when the covariance is honest, above 1 over-confident. "
           "The predicted projection sigma should be of the order of the halves' difference divided by sqrt(2) "
           "(each half has its own noise).")


def statistics_table(df):
    """The section's table: one row per rig x method x observation mode of the main split's successful runs
    that have any of :data:`NEW_COLUMNS`: the median over its repetitions (``runs``: how many; the note: the
    first non-empty one)."""
    import pandas as pd

    d = main_rows(df)
    d = d[d["status"] == "ok"] if "status" in d.columns else d
    have = [c for c in NEW_COLUMNS if c in d.columns]
    if not have:
        return None
    d = d[d[have].notna().any(axis=1)].assign(obs=lambda x: list(obs_labels(x)))
    rows = []
    for (rig, method, obs), g in d.groupby(["rig", "method", "obs"], sort=False):
        row = {"rig": rig, "method": method, "obs": obs, "runs": len(g)}
        for col, head in COLUMNS:
            if col not in g.columns:
                continue
            if col == "uncertainty_note":
                notes = [n for n in g[col] if isinstance(n, str) and n]
                row[head] = notes[0] if notes else ""
            else:
                row[head] = float(pd.to_numeric(g[col], errors="coerce").median())
        rows.append(row)
    return pd.DataFrame(rows, columns=["rig", "method", "obs", "runs"]
                        + [head for col, head in COLUMNS if col in d.columns])


def _map(text):
    return json.loads(text) if isinstance(text, str) and text else None


def uncertainty_vs_diff_figure(df, fig_dir: Path, slug):
    """Predicted uncertainty map beside the halves' projection difference, one row per run with both."""
    from matplotlib.colors import LogNorm

    if "uncertainty_map" not in df.columns or "projection_diff_map" not in df.columns:
        return None
    d = main_rows(df)
    d = d[(d["status"] == "ok") & d["uncertainty_map"].notna() & d["projection_diff_map"].notna()].head(_MAX_MAP_ROWS)
    pairs = [(r, _map(r["uncertainty_map"]), _map(r["projection_diff_map"])) for _, r in d.iterrows()]
    pairs = [(r, a, b) for r, a, b in pairs if a and b and a.get("u") and b.get("u")]
    if not pairs:
        return None
    vals = np.concatenate([np.array(m["px"], dtype=float) for _, a, b in pairs for m in (a, b)])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if vals.size == 0:
        return None
    lo, hi = np.percentile(vals, [1, 99])
    norm = LogNorm(vmin=lo, vmax=max(hi, lo * 1.01))
    plt = _plt()
    fig, axes = plt.subplots(len(pairs), 2, figsize=(6.4, 2.3 * len(pairs) + 0.6), squeeze=False)
    im = None
    for i, (r, a, b) in enumerate(pairs):
        for j, (m, what) in enumerate(((a, "predicted 1-sigma"), (b, "halves' difference"))):
            ax = axes[i][j]
            grid = _gridded(m, "px")
            if grid is not None:
                im = ax.imshow(np.clip(grid[0], norm.vmin, None), extent=grid[1], norm=norm, cmap="magma",
                               interpolation="nearest")
            w, h = r.get("image_w"), r.get("image_h")
            if w and h and np.isfinite(w) and np.isfinite(h):
                ax.set_xlim(0, float(w))
                ax.set_ylim(float(h), 0)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=6)
            ax.set_title(f"{r['method']} on {r['rig']}: {what}", fontsize=7)
    if im is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(), label="px (log scale)", shrink=0.8)
    fig.suptitle("Predicted projection uncertainty beside the measured difference of two half-calibrations",
                 fontsize=9)
    png = _save(fig, fig_dir, slug("uncertainty_vs_projdiff"), tight=True)
    return png, ("Left: the predicted worst-direction 1-sigma projection uncertainty per pixel (uncertainty_map); "
                 "right: the projection difference between calibrations from the even and the odd training views "
                 "(projection_diff_map); one log colour scale. Where the prediction is honest the difference is "
                 "about sqrt(2) times the sigma of one half-calibration.")


def statistics_section(df, fig_dir: Path, slug) -> tuple[list[str], str, list[tuple[Path, str]]] | None:
    """Markdown lines, HTML and figures of "Is this RMS good?"; None when the results have none of its columns."""
    t = statistics_table(df)
    if t is None:
        return None
    if t.empty:
        note = "No successful main-split run has the statistical columns."
        return [note, ""], f"<p>{H.html.escape(note)}</p>", []
    fig = uncertainty_vs_diff_figure(df, fig_dir, slug)
    figs = [fig] if fig else []
    md = [to_markdown(t), "", READING, ""]
    for png, cap in figs:
        md += [f"![{png.stem}](figures/{png.name})", "", f"*{cap}*", ""]
    html = H.table_html(t) + f"<p>{H.html.escape(READING)}</p>" + "".join(H.image_html(p, c) for p, c in figs)
    return md, html, figs

