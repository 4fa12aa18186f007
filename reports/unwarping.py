"""The report's unwarping section (Jeng and Tsai's Figs. 12-13), from ``OUT/unwarp`` only.

``bench/unwarp_step.py`` writes the views and ``unwarp.json``; this module
draws them (a grid: rows the truth, the non-central calibration, the
single-viewpoint ones; columns the top view and the four side views) and
tabulates the numbers it measured. Nothing is recomputed here.
"""

from __future__ import annotations

import json
from pathlib import Path

from . import html as H
from .figures import _plt, _save
from .tables import to_markdown

_KIND_LABEL = {"truth": "the rig's true geometry", "non-central": "non-central calibration",
               "central": "single viewpoint, calibrated", "nominal": "single viewpoint, nominal (paper eq. 1)"}
_SUMMARY_COLS = ["calibration", "kind", "omni_px_mean", "omni_px_max", "ray_deg_mean", "ray_deg_max", "lines",
                 "straight_px_rms", "straight_px_max", "slant_deg_mean", "slant_deg_max", "shift_px_mean"]
_VIEW_TITLES = {"top": "top view R_T", "side-a": "side (a) 1.5-2.0 pi", "side-b": "side (b) 1.0-1.5 pi",
                "side-c": "side (c) 0.5-1.0 pi", "side-d": "side (d) 0-0.5 pi"}


def _grid(doc: dict, folder: Path, fig_dir: Path, slug) -> list[tuple[Path, str]]:
    import matplotlib.image as mpimg

    plt = _plt()
    names = [c["name"] for c in doc["calibrations"]]
    kinds = {c["name"]: c["kind"] for c in doc["calibrations"]}
    views = list(doc["views"])
    summary = {r["calibration"]: r for r in doc["rows"] if r["view"] == "all"}
    h, w = doc["views"][views[0]]
    fig, axes = plt.subplots(len(names), len(views), figsize=(2.6 * len(views), 2.6 * h / w * len(names) + 0.6),
                             squeeze=False)
    for i, n in enumerate(names):
        for j, v in enumerate(views):
            ax = axes[i][j]
            ax.imshow(mpimg.imread(folder / f"{slug(n)}__{v}.png"), cmap="gray", vmin=0, vmax=1)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(_VIEW_TITLES.get(v, v), fontsize=8)
        s = summary.get(n, {})
        ray, slant = s.get("ray_deg_mean", float("nan")), s.get("slant_deg_mean", float("nan"))
        axes[i][0].set_ylabel(f"{n}\n{_KIND_LABEL.get(kinds[n], kinds[n])}\nray {ray:.3g} deg, slant {slant:.3g} deg",
                              fontsize=7)
    fig.suptitle(f"Unwarped views of the pseudo scene through {doc['rig']} (Jeng and Tsai Figs. 12-13)", fontsize=10)
    fig.tight_layout()
    grid = _save(fig, fig_dir, slug(f"unwarp_views_{doc['rig']}"))
    cap = ("Top view and four side views unwarped from the rendered omni-image of Jeng and Tsai's pseudo scene "
           "(20 x 20 m of 1 m tiles, an L-shaped wall 1 m high with 2.8 m sides, the ground "
           f"{doc['spec']['ground_depth_m']:g} m below the mirror), one row per unwarping; the wall stands in side "
           "views (b) and (c), whose vertical lines a correct calibration keeps vertical. Row labels: mean "
           "ray-angle error and mean slant of the wall's lines.")
    fig, ax = plt.subplots(figsize=(5.0, 5.0 * doc["image_size"][1] / doc["image_size"][0]))
    ax.imshow(mpimg.imread(folder / "omni.png"), cmap="gray", vmin=0, vmax=1)
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    ax.set_title(f"omni-image of the pseudo scene ({doc['rig']}, {doc['spec']['spp']} spp)", fontsize=9)
    omni = _save(fig, fig_dir, slug(f"unwarp_omni_{doc['rig']}"))
    return [(omni, f"The pseudo scene rendered through {doc['rig']} by its exact sensor (Jeng and Tsai Fig. 10)."),
            (grid, cap)]


def unwarp_section(results_dir, fig_dir: Path, slug) -> tuple[list[str], str, list[tuple[Path, str]]] | None:
    """Markdown lines, HTML and the figures of ``results_dir/unwarp``; None when there is none."""
    import pandas as pd

    folder = Path(results_dir) / "unwarp"
    if not (folder / "unwarp.json").is_file():
        return None
    doc = json.loads((folder / "unwarp.json").read_text())
    figs = _grid(doc, folder, fig_dir, slug)
    rows = pd.DataFrame(doc["rows"])
    summary = rows[rows["view"] == "all"][[c for c in _SUMMARY_COLS if c in rows.columns]]
    per_view = rows[rows["view"] != "all"][[c for c in ["view"] + _SUMMARY_COLS if c in rows.columns]]
    units = "; ".join(f"`{k}` [{u['unit']}]: {u['doc']}" for k, u in doc["numbers"].items())
    intro = (f"Calibrations of {doc['rig']} ({doc['obs_mode']} observations, main split) unwarp its image of the "
             f"pseudo scene; numbers against the rig's true geometry, all views pooled (`view = all`), in "
             f"{doc['seconds']['total']:.1f} s.")
    skipped = [f"- {k}: not unwarped: {v}" for k, v in doc.get("skipped", {}).items()]
    md = [intro, ""]
    for png, cap in figs:
        md += [f"![{png.stem}](figures/{png.name})", "", f"*{cap}*", ""]
    md += [to_markdown(summary), ""] + skipped + ([""] if skipped else [])
    md += ["Per view:", "", to_markdown(per_view), "", units, ""]
    html = (f"<p>{H.html.escape(intro)}</p>" + "".join(H.image_html(p, c) for p, c in figs)
            + H.table_html(summary) + ("<ul>" + "".join(f"<li>{H.html.escape(s[2:])}</li>" for s in skipped)
                                       + "</ul>" if skipped else "")
            + "<p>Per view:</p>" + H.table_html(per_view) + f"<p>{H.html.escape(units)}</p>")
    return md, html, figs
