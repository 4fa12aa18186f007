"""The report's section "Does the method know how wrong it is?", from ``OUT/montecarlo*`` only.

``bench/montecarlo_step.py`` writes ``montecarlo.csv`` (one row per rig and
method: the Monte-Carlo ratio of empirical to predicted projection spread, the
two spreads, the truth bias) and the per-pixel maps
``montecarlo/ratio_map-<rig>-<method>.json``. This module tabulates the first
and draws the second (the ratio over the image, a diverging colour map on a
log scale from 0.5 to 2, centred at 1). Nothing is recomputed here.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import html as H
from .figures import _gridded, _plt, _save
from .tables import number, read_stage, to_markdown

#: the issue's target for the median ratio
TARGET = (0.8, 1.25)
_PANELS_PER_ROW = 4

READING = ("`uncertainty_ratio`: per grid pixel, the empirical worst-direction 1-sigma of the projection over "
           "the noise seeds (gauge-mapped, as the prediction is) divided by the mean predicted sigma; the median "
           "over the image and its 5th-95th percentiles. 1 is right; above 1 the calibration is over-confident, "
           "below 1 too cautious. `bias_px`: the noise-free reference calibration's error against the rig's true "
           "rays, which no noise-driven prediction can know; `represents`: bias below a tenth of the empirical "
           "spread (the ratio target applies to those pairs).")


def summary_table(mc):
    """The displayed table of ``montecarlo.csv`` rows: model x rig, ratio (p05-p95), spreads, bias, seeds."""
    import pandas as pd

    def rng(r):
        a, b = number(r["uncertainty_ratio_p05"]), number(r["uncertainty_ratio_p95"])
        return "-" if not (np.isfinite(a) and np.isfinite(b)) else f"{a:.3g}-{b:.3g}"

    return pd.DataFrame({
        "model": mc["model"], "method": mc["method"], "rig": mc["rig"],
        "uncertainty_ratio": [number(x) for x in mc["uncertainty_ratio"]],
        "ratio p05-p95": [rng(r) for _, r in mc.iterrows()],
        "sigma_predicted_px": [number(x) for x in mc["sigma_predicted_px"]],
        "sigma_empirical_px": [number(x) for x in mc["sigma_empirical_px"]],
        "bias_px": [number(x) for x in mc["bias_px"]],
        "represents": ["-" if str(x) in ("", "nan", "None", "<NA>") else str(x) for x in mc["represents"]],
        "seeds ok": [f"{int(number(a))}/{int(number(b))}" if np.isfinite(number(b)) else "-"
                     for a, b in zip(mc["seeds_ok"], mc["seeds"])],
        "note": ["" if str(x) in ("nan", "None") else str(x) for x in mc["note"]],
    })


def target_line(mc) -> str:
    """How many pairs have a median ratio within :data:`TARGET`, overall and among those that represent the rig."""
    ratio = np.array([number(x) for x in mc["uncertainty_ratio"]])
    rep = np.array([str(x) == "True" for x in mc["represents"]])
    inside = np.isfinite(ratio) & (ratio >= TARGET[0]) & (ratio <= TARGET[1])
    measured = int(np.isfinite(ratio).sum())
    return (f"{int(inside.sum())} of {measured} measured pairs have a median ratio within "
            f"{TARGET[0]}-{TARGET[1]}; {int((inside & rep).sum())} of the {int((rep & np.isfinite(ratio)).sum())} "
            "whose model represents the rig (bias under a tenth of the spread) do"
            + (f" ({len(mc) - measured} pairs not measured: see their notes)." if measured < len(mc) else "."))


def ratio_maps_figure(folder: Path, fig_dir: Path, slug):
    """One small ratio map per pair, wrapped, on the shared log colour scale 0.5-2; ``(png, caption)`` or None."""
    from matplotlib.colors import LogNorm

    docs = [json.loads(p.read_text()) for p in sorted(folder.glob("ratio_map-*.json"))]
    docs = [d for d in docs if d.get("u")]
    if not docs:
        return None
    plt = _plt()
    ncol = min(len(docs), _PANELS_PER_ROW)
    nrow = -(-len(docs) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.8 * ncol + 0.8, 2.4 * nrow + 0.5), squeeze=False)
    norm = LogNorm(vmin=0.5, vmax=2.0)
    im = None
    for ax, d in zip(axes.ravel(), docs):
        grid = _gridded(d, "ratio")
        if grid is not None:
            im = ax.imshow(np.clip(grid[0], 0.5, 2.0), extent=grid[1], norm=norm, cmap="RdBu_r",
                           interpolation="nearest")
        if d.get("image_w") and d.get("image_h"):
            ax.set_xlim(0, float(d["image_w"]))
            ax.set_ylim(float(d["image_h"]), 0)
        ratio = np.array(d["ratio"], dtype=float)
        med = np.nanmedian(ratio) if np.isfinite(ratio).any() else math.nan
        ax.set_title(f"{d['method']}\non {d['rig']}\nmedian {med:.3g}, {d['seeds_ok']}/{d['seeds']} seeds", fontsize=6)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[len(docs):]:
        ax.axis("off")
    if im is not None:
        bar = fig.colorbar(im, ax=axes.ravel().tolist(), label="empirical / predicted sigma", shrink=0.8)
        ticks = [0.5, TARGET[0], 1.0, TARGET[1], 2.0]
        bar.set_ticks(ticks, labels=[f"{t:g}" for t in ticks])
        bar.minorticks_off()
    fig.suptitle("Does the method know how wrong it is? Monte-Carlo / predicted projection spread", fontsize=9)
    png = _save(fig, fig_dir, slug("montecarlo_ratio_maps"), tight=True)
    return png, ("Per pixel, the empirical worst-direction 1-sigma of the projection over the noise seeds divided "
                 "by the predicted one (blue: the calibration is too cautious, red: over-confident, white: right); "
                 "log colour scale 0.5-2, values outside drawn at its ends.")


def montecarlo_section(results_dir, fig_dir: Path, slug) -> tuple[list[str], str, list[tuple[Path, str]]] | None:
    """Markdown lines, HTML and the figures of ``results_dir/montecarlo.csv``; None when there is none."""
    mc = read_stage(results_dir, "montecarlo.csv")
    if mc is None:
        return None
    if mc.empty:
        return H.note_section("The Monte-Carlo stage ran but produced no rig x method pair.")
    t = summary_table(mc)
    line = target_line(mc)
    fig = ratio_maps_figure(Path(results_dir) / "montecarlo", fig_dir, slug)
    figs = [fig] if fig else []
    md = [line, "", to_markdown(t), "", READING, ""]
    for png, cap in figs:
        md += [f"![{png.stem}](figures/{png.name})", "", f"*{cap}*", ""]
    html = (f"<p>{H.html.escape(line)}</p>" + H.table_html(t) + f"<p>{H.html.escape(READING)}</p>"
            + "".join(H.image_html(p, c) for p, c in figs))
    return md, html, figs
