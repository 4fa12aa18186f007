"""The report's section "Detectors by incidence angle", from ``OUT/detectors.csv`` (and ``detectors_real.csv``) only.

``bench/detectors_step.py`` writes one row per (rig, target, detector,
blur_px, noise, angle_bin); this module shows, at the base realism level
(``base`` rows), the yield and the errors per detector and angle bin
(:func:`base_table`), which detector wins each bin (:func:`winners_line`:
most yield, then fewest wrong detections, then lowest RMS), yield and RMS against the ray angle
(:func:`angle_figures`) and against blur and noise (:func:`sweep_figures`,
the ``"all"`` rows of each sweep), and the real sets (:func:`real_table`).
Nothing is recomputed: every number is a column of those tables.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import html as H
from .tables import number, read_stage, to_markdown

HEAD = "Detectors by incidence angle"
READING = ("Every detector variant ran on the same renders (per rig, one seed: the same poses for targets of one "
           "size); a corner is found when the detector returned it within 3 px of its true pixel (ordered "
           "detectors: by point id; the others matched by nearest). `angle`: the angle of the corner's true ray "
           "from the rig's axis (ray_axis_angle_deg: the optical axis of a fisheye, the mirror axis of a mirror "
           "rig). `yield`: found / visible corners; RMS, p95 and max: the found corners' Euclidean errors "
           "against q_true; `wrong`: detections that are no true corner (mis-decoded or spurious). Base "
           "level: blur {blur} px, noise x{noise}.")


def _bins_in_order(df) -> list[str]:
    from .metrics import ANGLE_BINS

    present = set(df["angle_bin"].astype(str))
    return [b for b in ANGLE_BINS if b in present]


def base_rows(df):
    """The base level's per-bin rows (``base`` True, not ``"all"``)."""
    base = df["base"].astype(str).isin(["True", "true", "1"])
    return df[base & (df["angle_bin"].astype(str) != "all")]


def base_table(df):
    """The displayed table: rig, target, detector, angle bin, corners found/visible, yield %, RMS, p95, max, wrong."""
    import pandas as pd

    b = base_rows(df)
    order = {k: i for i, k in enumerate(_bins_in_order(df))}
    b = b.assign(_o=b["angle_bin"].astype(str).map(order)).sort_values(["rig", "target", "detector", "_o"],
                                                                          kind="stable")
    return pd.DataFrame({
        "rig": b["rig"], "target": b["target"], "detector": b["detector"], "angle (deg)": b["angle_bin"],
        "found / visible": [f"{int(f)}/{int(v)}" for f, v in zip(b["corners_found"], b["corners_visible"])],
        "yield %": [100 * number(y) for y in b["yield"]],
        "RMS px": [number(x) for x in b["rms_px"]], "p95 px": [number(x) for x in b["p95_px"]],
        "max px": [number(x) for x in b["max_px"]], "bias px": [number(x) for x in b["bias_px"]],
        "wrong": [int(x) for x in b["corners_wrong"]],
    }).reset_index(drop=True)


def winners(df) -> list[tuple[str, str, str, str, float, float]]:
    """Per rig and angle bin at the base level: ``(rig, bin, detector, target, yield, rms)`` of the detector
    with the most yield, ties broken by the fewest wrong detections (``corners_wrong``), then by the
    lowest RMS (rows without visible corners left out)."""
    out = []
    b = base_rows(df)
    for rig, g in b.groupby("rig", sort=False):
        for label in _bins_in_order(g):
            s = g[(g["angle_bin"].astype(str) == label) & (g["corners_visible"] > 0)]
            if s.empty:
                continue
            y = np.array([number(v) for v in s["yield"]])
            r = np.array([number(v) for v in s["rms_px"]])
            w = np.array([number(v) for v in s["corners_wrong"]]) if "corners_wrong" in s else np.zeros(len(s))
            key = sorted(range(len(s)), key=lambda i: (-np.nan_to_num(y[i], nan=-1), np.nan_to_num(w[i], nan=0.0),
                                                       r[i] if np.isfinite(r[i]) else math.inf))
            i = key[0]
            out.append((str(rig), label, str(s["detector"].iloc[i]), str(s["target"].iloc[i]), y[i], r[i]))
    return out


def winners_line(df) -> str:
    """"Which detector wins per angle bin", one sentence per rig."""
    parts = {}
    for rig, label, det, target, y, r in winners(df):
        rms = f", {r:.3g} px" if np.isfinite(r) else ""
        parts.setdefault(rig, []).append(f"{label} deg: {det} ({target}, {100 * y:.0f} %{rms})")
    if not parts:
        return "No detector found a corner at the base level."
    return "Winner per angle bin (most yield, then fewest wrong detections, then lowest RMS): " + "; ".join(
        f"{rig}: " + ", ".join(p) for rig, p in parts.items()) + "."


def _bin_centre(lo, hi) -> float:
    lo, hi = number(lo), number(hi)
    return lo + 5.0 if not np.isfinite(hi) else (lo + hi) / 2


_MARKERS = "osD^vP*X<>"
_DASHES = ("-", "--", ":", "-.")


def line_styles(df) -> dict[tuple[str, str], dict]:
    """One colour, marker and dash per (target, detector), the same in every panel and figure."""
    from .figures import _plt

    cmap = _plt().get_cmap("tab10")
    keys = sorted({(str(t), str(d)) for t, d in zip(df["target"], df["detector"])})
    return {k: {"color": cmap(i % 10), "marker": _MARKERS[i % len(_MARKERS)], "ls": _DASHES[i % len(_DASHES)],
                "label": f"{k[1]} ({k[0]})"} for i, k in enumerate(keys)}


def _legend(fig, axes) -> None:
    """One legend for the figure, right of the panels: every line once."""
    handles = {}
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    if handles:
        fig.legend(list(handles.values()), list(handles), fontsize=6, loc="center left", bbox_to_anchor=(1.0, 0.5))


def angle_figures(df, fig_dir: Path, slug) -> list[tuple[Path, str]]:
    """Yield and RMS against the ray angle at the base level, one panel per rig, one line per target/detector."""
    from .figures import _plt, _save

    b = base_rows(df)
    if b.empty:
        return []
    plt = _plt()
    rigs = list(dict.fromkeys(b["rig"]))
    styles = line_styles(df)
    figs = []
    for col, label, scale, name in (("yield", "yield (%)", 100.0, "detectors_yield_vs_angle"),
                                    ("rms_px", "RMS error (px)", 1.0, "detectors_rms_vs_angle")):
        fig, axes = plt.subplots(1, len(rigs), figsize=(4.2 * len(rigs) + 1.5, 3.2), squeeze=False)
        for ax, rig in zip(axes[0], rigs):
            g = b[b["rig"] == rig]
            for (target, det), s in g.groupby(["target", "detector"], sort=True):
                x = [_bin_centre(lo, hi) for lo, hi in zip(s["angle_lo_deg"], s["angle_hi_deg"])]
                y = [scale * number(v) for v in s[col]]
                order = np.argsort(x)
                ax.plot(np.array(x)[order], np.array(y)[order], ms=4, mfc="none", lw=1.2,
                        **styles[(str(target), str(det))])
            ax.set_xlim(0, 120)
            ax.set_title(rig, fontsize=8)
            ax.set_xlabel("ray angle from the axis (deg)", fontsize=7)
            ax.set_ylabel(label, fontsize=7)
            ax.tick_params(labelsize=6)
            ax.grid(alpha=0.3)
        _legend(fig, axes)
        png = _save(fig, fig_dir, slug(name))
        figs.append((png, f"Detectors: {label} against the angle of the corner's ray from the rig's axis, at the "
                          "base realism level; one line per detector (target); points at the bins' centres."))
    return figs


def sweep_figures(df, fig_dir: Path, slug) -> list[tuple[Path, str]]:
    """Yield and RMS against blur (at the base noise) and against noise (at the base blur): the ``"all"`` rows."""
    from .figures import _plt, _save

    a = df[df["angle_bin"].astype(str) == "all"]
    base = a[a["base"].astype(str).isin(["True", "true", "1"])]
    if a.empty or base.empty:
        return []
    b_blur, b_noise = number(base["blur_px"].iloc[0]), number(base["noise"].iloc[0])
    plt = _plt()
    rigs = list(dict.fromkeys(a["rig"]))
    styles = line_styles(df)
    figs = []
    for axis, fixed, fixed_value, xlabel, name in (
            ("blur_px", "noise", b_noise, "defocus blur sigma (px)", "detectors_vs_blur"),
            ("noise", "blur_px", b_blur, "noise (x the base level)", "detectors_vs_noise")):
        sweep = a[np.isclose(a[fixed].astype(float), fixed_value)]
        if sweep[axis].nunique() < 2:
            continue
        fig, axes = plt.subplots(2, len(rigs), figsize=(4.2 * len(rigs) + 1.5, 5.6), squeeze=False)
        for j, rig in enumerate(rigs):
            g = sweep[sweep["rig"] == rig]
            for (target, det), s in g.groupby(["target", "detector"], sort=True):
                s = s.sort_values(axis)
                st = styles[(str(target), str(det))]
                axes[0][j].plot(s[axis], 100 * s["yield"].astype(float), ms=4, mfc="none", lw=1.2, **st)
                axes[1][j].plot(s[axis], s["rms_px"].astype(float), ms=4, mfc="none", lw=1.2,
                                **{**st, "label": None})
            axes[0][j].set_title(rig, fontsize=8)
            axes[0][j].set_ylabel("yield (%)", fontsize=7)
            axes[1][j].set_ylabel("RMS error (px)", fontsize=7)
            axes[1][j].set_xlabel(xlabel, fontsize=7)
            for ax in axes[:, j]:
                ax.tick_params(labelsize=6)
                ax.grid(alpha=0.3)
        _legend(fig, axes)
        png = _save(fig, fig_dir, slug(name))
        what = f"noise x{fixed_value:g}" if fixed == "noise" else f"blur {fixed_value:g} px"
        figs.append((png, f"Detectors: yield and RMS error of every corner against {xlabel}, at {what}; one line "
                          "per detector (target)."))
    return figs


def real_table(real):
    """The real sets: per dataset and detector, views and corners found (against the toolbox's corners)."""
    import pandas as pd

    return pd.DataFrame({
        "dataset": real["dataset"], "detector": real["detector"],
        "views found": [f"{int(a)}/{int(b)}" for a, b in zip(real["views_found"], real["views"])],
        "corners found": [f"{int(a)}/{int(b)}" for a, b in zip(real["corners_found"], real["corners_reference"])],
        "corner share %": [100 * number(x) for x in real["corner_share"]],
        "RMS px": [number(x) for x in real["rms_px"]], "p95 px": [number(x) for x in real["p95_px"]],
        "max px": [number(x) for x in real["max_px"]], "reference": real["reference"],
    })


def detectors_section(results_dir, fig_dir: Path, slug) -> tuple[list[str], str, list[tuple[Path, str]]] | None:
    """Markdown lines, HTML and the figures of ``results_dir/detectors.csv``; None when there is none."""
    df = read_stage(results_dir, "detectors.csv")
    if df is None:
        return None
    if df.empty:
        return H.note_section("The detector benchmark ran but measured nothing (no rig, target or detector; see "
                              "the log).")
    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    t = base_table(df)
    line = winners_line(df)
    base = df[df["base"].astype(str).isin(["True", "true", "1"])]
    reading = READING.format(blur=f"{number(base['blur_px'].iloc[0]):g}" if len(base) else "?",
                             noise=f"{number(base['noise'].iloc[0]):g}" if len(base) else "?")
    figs = angle_figures(df, fig_dir, slug) + sweep_figures(df, fig_dir, slug)
    md = [line, "", to_markdown(t), "", reading, ""]
    html = f"<p>{H.html.escape(line)}</p>" + H.table_html(t) + f"<p>{H.html.escape(reading)}</p>"
    real = read_stage(results_dir, "detectors_real.csv")
    if real is not None:
        rt = real_table(real)
        note = ("Real sets: the share of views where each detector found corners and of the reference corners "
                "(the toolbox's, `reference`) it found within 3 px, with their distance to the reference.")
        md += [note, "", to_markdown(rt), ""]
        html += f"<p>{H.html.escape(note)}</p>" + H.table_html(rt)
    for png, cap in figs:
        md += [f"![{png.stem}]({fig_dir.name}/{png.name})", "", f"*{cap}*", ""]
    html += "".join(H.image_html(p, c) for p, c in figs)
    return md, html, figs


def write_detectors_report(out_dir) -> Path:
    """``OUT/detectors/report.md`` (and its figures there) of a ``omnibench detectors`` run; returns its path."""
    import re

    out_dir = Path(out_dir)
    folder = out_dir / "detectors"
    folder.mkdir(parents=True, exist_ok=True)
    section = detectors_section(out_dir, folder, lambda s: re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_"))
    lines = [f"# {HEAD}", ""] + (section[0] if section else ["No detectors.csv here.", ""])
    # the figures lie beside report.md
    lines = [ln.replace(f"]({folder.name}/", "](") for ln in lines]
    path = folder / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
