"""Figures of a results table (PNG and PDF), from its columns only.

Colours are fixed per method across every figure (:func:`method_colors`).
Every axis says what it shows and its unit. The per-rig figures (ray-angle and
projection-difference heat maps, held-out residuals) have one panel per method
(its median run over the repetitions), in rows of at most :data:`PANELS_PER_ROW`,
on one log colour scale or one arrow magnification per figure; each figure is
drawn once, parsing only the JSON cells it draws.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
from matplotlib.ticker import MaxNLocator

from .tables import main_rows, obs_labels

#: Panels per row of the per-rig figures: a wider figure shrinks every panel on the page.
PANELS_PER_ROW = 4
#: One panel's plot area [inches], 4:3 like most rigs' images (figures are saved at :data:`DPI`).
PANEL_IN = (3.0, 2.25)
#: The panel grid's margins [inches]: left (v ticks and label), right, bottom (u ticks and label), top
#: (the figure's title and the first row's two-line panel titles), between columns, between rows
#: (the panel titles); the colour bar's strip on the right.
_MARGIN_IN = {"left": 0.65, "right": 0.2, "bottom": 0.5, "top": 0.8, "col": 0.3, "row": 0.45}
_COLORBAR_IN = 1.0
DPI = 110
#: The arrow length [image px] of the median panel's 95th-percentile held-out residual.
ARROW_PX = 30.0
#: Axes titles at a fixed height: matplotlib's automatic placement measures every tick label of the axes.
TITLE_Y = 1.0
ONE_PANEL_PER_METHOD = "one panel per method: its run with the median held-out RMSE over the repetitions."


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def method_colors(df) -> dict[str, tuple]:
    """One colour per method (sorted by name), the same in every figure of a report."""
    plt = _plt()
    methods = sorted(df["method"].unique())
    if len(methods) <= 10:
        palette = list(plt.get_cmap("tab10").colors)
    else:  # tab20, then tab20b: 40 distinct colours before any repeats
        palette = list(plt.get_cmap("tab20").colors) + list(plt.get_cmap("tab20b").colors)
    return {m: palette[i % len(palette)] for i, m in enumerate(methods)}


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_")


def _save(fig, out_dir: Path, name: str, tight: bool = True) -> Path:
    """PNG and PDF; ``tight=False`` for a figure laid out in inches (:func:`_panel_grid`): as drawn."""
    plt = _plt()
    png = out_dir / f"{name}.png"
    bbox = "tight" if tight else None
    fig.savefig(png, dpi=DPI, bbox_inches=bbox)
    fig.savefig(out_dir / f"{name}.pdf", bbox_inches=bbox)
    plt.close(fig)
    return png


def heldout_bars(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    plt = _plt()
    d = main_rows(df).copy()
    d["obs"] = obs_labels(d)
    ok = d[d["status"] == "ok"]
    if ok.empty:
        return []
    floor = float(np.nanmin(ok["rmse_heldout_px"].clip(lower=1e-14)))
    rigs = list(dict.fromkeys(d["rig"]))
    methods = list(dict.fromkeys(d["method"]))
    obs_modes = list(dict.fromkeys(d["obs"]))
    ncol = min(len(rigs), 3)
    nrow = -(-len(rigs) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.8 * ncol, 3.8 * nrow), squeeze=False, sharey=True)
    width = 0.8 / max(len(methods), 1)
    for i, (ax, rig) in enumerate(zip(axes.flat, rigs)):
        g = ok[ok["rig"] == rig].groupby(["obs", "method"])["rmse_heldout_px"].mean()
        status = d[d["rig"] == rig].groupby(["obs", "method"])["status"].first()
        for mi, m in enumerate(methods):
            x = np.arange(len(obs_modes)) + (mi - (len(methods) - 1) / 2) * width
            ax.bar(x, [g.get((o, m), np.nan) for o in obs_modes], width, label=m, color=colors[m])
            for xi, o in zip(x, obs_modes):  # runs without a number say why
                st = status.get((o, m))
                if st is not None and st != "ok":
                    ax.text(xi, floor, st, rotation=90, ha="center", va="bottom", fontsize=7, color=colors[m])
        ax.set_yscale("log")
        ax.set_xticks(np.arange(len(obs_modes)), obs_modes, rotation=15, fontsize=8)
        ax.set_title(rig, fontsize=9, y=TITLE_Y)
        if i + ncol >= len(rigs):  # outer labels only: the panels share their axes
            ax.set_xlabel("observations")
        if i % ncol == 0:
            ax.set_ylabel("held-out RMSE [px]")
        ax.grid(axis="y", alpha=0.3)
    for ax in list(axes.flat)[len(rigs):]:
        ax.set_visible(False)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(methods), 5), fontsize=8, frameon=False)
    fig.suptitle("held-out reprojection RMSE (intrinsics fixed, pose re-estimated)", fontsize=10)
    legend_in, title_in = 0.1 + 0.17 * -(-len(methods) // 5), 0.2  # [inches] kept clear of the panels
    fig.tight_layout(rect=(0, legend_in / (3.8 * nrow), 1, 1 - title_in / (3.8 * nrow)))
    return [(_save(fig, out_dir, "heldout_rmse"), "Held-out RMSE per rig, method and observation mode (log scale); "
             "runs without a bar are labelled with their status.")]


def crossval_curves(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    """Gasparini et al. 2009, Figure 4 style: RMSE and xi against the number of calibration images."""
    if "split" not in df.columns or not (df["split"] == "crossval").any():
        return []
    plt = _plt()
    cv = df[(df["split"] == "crossval") & (df["status"] == "ok")].copy()
    cv["obs"] = obs_labels(cv)
    out = []
    for (rig, obs), g in cv.groupby(["rig", "obs"], sort=False):
        has_xi = "p_xi" in g.columns and g["p_xi"].notna().any()
        fig, axes = plt.subplots(1, 3 if has_xi else 2, figsize=(13 if has_xi else 9, 3.8), squeeze=False)
        axes = axes[0]
        for m, gm in g.groupby("method"):
            s = gm.groupby("cv_train_views").agg(
                tr_mean=("rmse_train_px", "mean"), tr_std=("rmse_train_px", "std"),
                va_mean=("rmse_heldout_px", "mean"), va_std=("rmse_heldout_px", "std"))
            k = s.index.values
            axes[0].errorbar(k, s.tr_mean, yerr=s.tr_std.fillna(0), color=colors[m], marker="o", ms=3, capsize=2, label=m)
            axes[1].errorbar(k, s.va_mean, yerr=s.va_std.fillna(0), color=colors[m], marker="o", ms=3, capsize=2, label=m)
            if has_xi and gm["p_xi"].notna().any():
                x = gm.groupby("cv_train_views")["p_xi"].agg(["mean", "std"])
                axes[2].errorbar(x.index.values, x["mean"], yerr=x["std"].fillna(0), color=colors[m], marker="o",
                                 ms=3, capsize=2, label=m)
        axes[0].set_title("calibration images", fontsize=9, y=TITLE_Y)
        axes[1].set_title("validation images", fontsize=9, y=TITLE_Y)
        for ax in axes[:2]:
            ax.set_ylim(bottom=0.0)  # an RMSE is not negative: a std bar below 0 says "spread", not "< 0"
            ax.set_xlabel("number of calibration images")
            ax.set_ylabel("RMSE [px] (mean +- std)")
            ax.grid(alpha=0.3)
        if has_xi:
            axes[2].set_xlabel("number of calibration images")
            axes[2].set_ylabel("estimated xi (mean +- std)")
            axes[2].set_title("xi", fontsize=9, y=TITLE_Y)
            axes[2].grid(alpha=0.3)
        axes[1].legend(fontsize=7)
        for ax in axes:
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        fig.suptitle(f"cross-validation: {rig}, {obs}", fontsize=10)
        fig.tight_layout()
        name = _slug(f"crossval_{rig}_{obs}")
        out.append((_save(fig, out_dir, name), f"Cross-validation on {rig} ({obs}): train and validation RMSE "
                    "(mean and standard deviation over random subsets) and estimated xi against the number of "
                    "calibration images."))
    return out


def _sweep_x(value: str) -> float:
    v = json.loads(value)
    return float(np.linalg.norm(v)) if isinstance(v, list) else float(v)


def sweep_plots(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    """One figure per sweep: a row per observation mode, held-out RMSE and ray-angle error, a line per method.

    Markers cycle with the colours so that methods sharing a colour (more
    than 20) still differ.
    """
    if "sweep" not in df.columns or not (df["sweep"] != "").any():
        return []
    plt = _plt()
    d = main_rows(df)
    d = d[(d["sweep"] != "") & (d["status"] == "ok")].copy()
    d["obs"] = obs_labels(d)
    d["x"] = d["sweep_value"].map(_sweep_x)
    out = []
    markers = "osD^v<>ph*"
    order = {m: i for i, m in enumerate(sorted(colors))}
    for sweep, g in d.groupby("sweep", sort=False):
        field = g["sweep_field"].iloc[0]
        if field == "sigma_px":  # a noise sweep: the observation mode is the swept value, one line per method
            g = g.assign(obs="points")
        metrics = [m for m in ("rmse_heldout_px", "ray_angle_error_deg") if m in g and g[m].notna().any()]
        modes = list(dict.fromkeys(g["obs"]))
        fig, axes = plt.subplots(len(modes), len(metrics), figsize=(5.5 * len(metrics), 3.4 * len(modes)),
                                 squeeze=False)
        for row, obs in zip(axes, modes):
            go = g[g["obs"] == obs]
            for ax, metric in zip(row, metrics):
                for m, gm in go.groupby("method"):
                    sm = gm.groupby("x")[metric].mean()
                    ax.plot(sm.index, sm.values, "-", marker=markers[(order.get(m, 0) // 10) % len(markers)], ms=3,
                            color=colors[m], label=m)
                unit = {"translation": " [m]", "rotation": " [rad]"}.get(field.split(".")[-1], "")
                ax.set_xlabel(f"{field}, norm{unit}" if g["sweep_value"].str.startswith("[").any()
                              else "corner noise sigma [px]" if field == "sigma_px"
                              else "field of view [deg]" if field.endswith("fov_deg") else field)
                ax.set_ylabel({"rmse_heldout_px": "held-out RMSE [px]",
                               "ray_angle_error_deg": "ray-angle error [deg]"}[metric])
                ax.set_title(obs, fontsize=9, y=TITLE_Y)
                ax.set_yscale("log")
                ax.grid(alpha=0.3)
        by_label = {}
        for ax in axes.flat:
            for h, lab in zip(*ax.get_legend_handles_labels()):
                by_label.setdefault(lab, h)
        fig.suptitle(f"sweep: {sweep}", fontsize=10)
        fig.tight_layout()
        fig.legend(list(by_label.values()), list(by_label.keys()), loc="center left", bbox_to_anchor=(1.0, 0.5),
                   fontsize=7, frameon=False)
        out.append((_save(fig, out_dir, _slug(f"sweep_{sweep}")), f"Sweep {sweep}: error against {field}, "
                    "one row per observation mode, one line per method."))
    return out


def _pick_obs(labels) -> str:
    """The observation mode a per-rig figure shows: images where there are any, else the first."""
    labels = list(dict.fromkeys(labels))
    return "images" if "images" in labels else labels[0]


def _representatives(g):
    """One row per method (first-seen order): its run with the median held-out RMSE.

    A suite with repetitions has several runs per method and rig; a figure
    shows one panel per method, whatever the number of repetitions.
    """
    keep = []
    for _, gm in g.groupby("method", sort=False):
        ranked = gm.sort_values("rmse_heldout_px", kind="stable", na_position="last")
        keep.append(ranked.index[(len(ranked) - 1) // 2])
    return g.loc[keep]


def _panel_rows(df, column: str):
    """``(rig, obs, rows)`` per rig: one successful main-split row per method (:func:`_representatives`)
    holding ``column``, of one observation mode (images where there are any). Nothing is parsed here."""
    if column not in df.columns:
        return
    d = main_rows(df)
    d = d[(d["status"] == "ok") & d[column].notna()]
    labels = obs_labels(d)
    for rig, g in d.groupby("rig", sort=False):
        obs = _pick_obs(labels[g.index])
        yield rig, obs, _representatives(g[labels[g.index] == obs])


def _num(x) -> str:
    """A panel title's number: 3 significant digits, "-" for none."""
    return f"{x:.3g}" if x is not None and np.isfinite(x) else "-"


def _load_json(text: str):
    """One JSON cell (a per-pixel map, residual vectors): the figures parse each drawn cell once, here."""
    return json.loads(text)


def _panel_grid(n: int, colorbar: bool = False):
    """``n`` image-shaped panels in rows of at most :data:`PANELS_PER_ROW`, placed in inches (a layout
    engine would measure every tick label several times per figure); ``(fig, axes, ncol, colorbar axes)``."""
    plt = _plt()
    ncol = min(n, PANELS_PER_ROW)
    nrow = -(-n // ncol)
    (pw, ph), m = PANEL_IN, _MARGIN_IN
    bar = _COLORBAR_IN if colorbar else 0.0
    width = m["left"] + ncol * pw + (ncol - 1) * m["col"] + m["right"] + bar
    height = m["top"] + nrow * ph + (nrow - 1) * m["row"] + m["bottom"]
    fig = plt.figure(figsize=(width, height))
    axes = []
    for i in range(n):
        row, col = divmod(i, ncol)
        left = m["left"] + col * (pw + m["col"])
        bottom = height - m["top"] - (row + 1) * ph - row * m["row"]
        axes.append(fig.add_axes((left / width, bottom / height, pw / width, ph / height)))
    cax = None
    if colorbar:
        cax = fig.add_axes(((width - bar + 0.2) / width, m["bottom"] / height, 0.15 / width,
                            (height - m["top"] - m["bottom"]) / height))
    return fig, axes, ncol, cax


def _image_size(row) -> tuple[float, float] | None:
    w, h = row.get("image_w"), row.get("image_h")
    return (float(w), float(h)) if w is not None and h is not None and np.isfinite([w, h]).all() else None


def _frame_panels(axes, ncol: int, row) -> None:
    """Every panel on the rig's whole image (v down); ticks and axis labels on the outer panels only (the
    frames are the same), so that no label runs into a neighbour and no tick is built in vain."""
    from matplotlib.ticker import NullLocator

    n, size = len(axes), _image_size(row)
    for i, ax in enumerate(axes):
        if size:
            ax.set_xlim(-0.5, size[0] - 0.5)
            ax.set_ylim(size[1] - 0.5, -0.5)
        elif not ax.yaxis_inverted():
            ax.invert_yaxis()
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        outer = {"x": i + ncol >= n, "y": i % ncol == 0}
        for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            axis.set_major_locator(MaxNLocator(4) if outer[name] else NullLocator())
        if outer["x"]:
            ax.set_xlabel("u [px]", fontsize=8)
        if outer["y"]:
            ax.set_ylabel("v [px]", fontsize=8)


def _grid_step(u, v) -> float:
    steps = np.concatenate([np.diff(np.unique(u)), np.diff(np.unique(v))])
    steps = steps[steps > 0]
    return float(steps.min()) if steps.size else 16.0


def _gridded(m: dict, key: str):
    """A per-pixel map (JSON ``u``, ``v``, values on a regular grid) as an image, NaN where it has no
    value, and its extent in pixels; None for an empty map."""
    u, v = np.asarray(m["u"], dtype=float), np.asarray(m["v"], dtype=float)
    if u.size == 0:
        return None
    step = _grid_step(u, v)
    iu = np.rint((u - u.min()) / step).astype(int)
    iv = np.rint((v - v.min()) / step).astype(int)
    img = np.full((iv.max() + 1, iu.max() + 1), np.nan)
    img[iv, iu] = np.array(m[key], dtype=float)
    half = step / 2
    return img, (u.min() - half, u.max() + half, v.max() + half, v.min() - half)


def _log_norm(maps: list[dict], key: str):
    """One log colour scale for a figure's maps: good and bad calibrations differ by orders of magnitude;
    the 1st-99th percentiles of the pooled values, so that a few wild pixels do not wash the rest out."""
    from matplotlib.colors import LogNorm

    allv = np.concatenate([np.array(m[key], dtype=float) for m in maps] or [np.array([])])
    fin = allv[np.isfinite(allv) & (allv > 0)]
    lo, hi = (np.percentile(fin, [1, 99]) if fin.size else (1e-3, 1.0))
    lo = max(float(lo), 1e-5)
    return LogNorm(vmin=lo, vmax=max(float(hi), 2 * lo))


def _pixel_map_figure(rows, column: str, key: str, title_of, cmap: str, label: str):
    """Image-shaped heat maps, one panel per row, wrapped, on one log colour scale; the figure.
    Values below the scale are drawn at its bottom colour (exact calibrations give 0)."""
    maps = [_load_json(s) for s in rows[column]]
    norm = _log_norm(maps, key)
    fig, axes, ncol, cax = _panel_grid(len(rows), colorbar=True)
    im = None
    for ax, (_, r), m in zip(axes, rows.iterrows(), maps):
        grid = _gridded(m, key)
        if grid is None:
            ax.text(0.5, 0.5, "no valid pixel", ha="center", va="center", fontsize=8, transform=ax.transAxes)
        else:
            im = ax.imshow(np.clip(grid[0], norm.vmin, None), extent=grid[1], norm=norm, cmap=cmap,
                           interpolation="nearest")
        ax.set_title(title_of(r), fontsize=8, y=TITLE_Y)
    _frame_panels(axes, ncol, rows.iloc[0])
    if im is not None:
        fig.colorbar(im, cax=cax, label=label)
    return fig


def ray_angle_maps(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    out = []
    for rig, obs, rows in _panel_rows(df, "ray_angle_map"):
        fig = _pixel_map_figure(rows, "ray_angle_map", "deg",
                                lambda r: f"{r['method']}\nmean {_num(r['ray_angle_error_deg'])} deg",
                                "viridis", "ray-angle error [deg] (log scale)")
        fig.suptitle(f"ray-angle error over the image: {rig} ({obs})", fontsize=10)
        png = _save(fig, out_dir, _slug(f"rayangle_{rig}"), tight=False)
        out.append((png, f"Ray-angle error per pixel on {rig} ({obs}): "
                    "the angle between each pixel's calibrated and true ray, after the best aligning rotation; "
                    f"one log colour scale for every panel; {ONE_PANEL_PER_METHOD}"))
    return out


def projection_diff_maps(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    """mrcal-style heat maps: per pixel, how far two calibrations from disjoint halves of the views disagree."""
    out = []
    for rig, obs, rows in _panel_rows(df, "projection_diff_map"):
        fig = _pixel_map_figure(rows, "projection_diff_map", "px",
                                lambda r: f"{r['method']}\nmean {_num(r['projection_diff_px'])} px",
                                "magma", "projection difference [px] (log scale)")
        fig.suptitle(f"projection difference of two half-calibrations: {rig} ({obs})", fontsize=10)
        png = _save(fig, out_dir, _slug(f"projdiff_{rig}"), tight=False)
        out.append((png, f"Projection difference on {rig} ({obs}), "
                    "mrcal-style: each pixel unprojected by the calibration from the even training views, "
                    "rotated by the best aligning rotation and projected by the one from the odd views; "
                    f"one log colour scale for every panel; {ONE_PANEL_PER_METHOD}"))
    return out


def _nice(x: float) -> float:
    """``x`` rounded down to 1, 2 or 5 times a power of ten (a magnification a reader can take in)."""
    p = 10.0 ** np.floor(np.log10(x))
    return float(max(f for f in (1.0, 2.0, 5.0, 10.0) if f * p <= x * (1 + 1e-9)) * p)


def _magnification(residuals: list) -> float:
    """One arrow magnification for a figure: the median panel's 95th-percentile residual becomes a
    :data:`ARROW_PX` px arrow (a worse panel's arrows run long, a better one's short: comparable)."""
    p95 = [float(np.nanpercentile(np.hypot(r[:, 2], r[:, 3]), 95)) for r in residuals if len(r)]
    p95 = [p for p in p95 if np.isfinite(p) and p > 0]
    return _nice(ARROW_PX / float(np.median(p95))) if p95 else 1.0


def residual_plots(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    out = []
    for rig, obs, rows in _panel_rows(df, "heldout_residuals"):
        residuals = [np.array(_load_json(s), dtype=float).reshape(-1, 4) for s in rows["heldout_residuals"]]
        mag = _magnification(residuals)
        fig, axes, ncol, _ = _panel_grid(len(rows))
        for ax, (_, r), res in zip(axes, rows.iterrows(), residuals):
            if len(res):
                ax.quiver(res[:, 0], res[:, 1], mag * res[:, 2], mag * res[:, 3], color=colors[r["method"]],
                          angles="xy", scale_units="xy", scale=1.0, width=0.005, rasterized=True)
            else:
                ax.text(0.5, 0.5, "no held-out corner reprojected", ha="center", va="center", fontsize=8,
                        transform=ax.transAxes)
            ax.set_title(f"{r['method']}\nheld-out {_num(r['rmse_heldout_px'])} px", fontsize=8, y=TITLE_Y)
        _frame_panels(axes, ncol, rows.iloc[0])
        fig.suptitle(f"held-out residuals: {rig} ({obs}); arrows magnified x{mag:g} in every panel", fontsize=10)
        png = _save(fig, out_dir, _slug(f"residuals_{rig}"), tight=False)
        out.append((png, f"Held-out reprojection residual vectors on "
                    f"{rig} ({obs}), magnified x{mag:g} (the same in every panel); {ONE_PANEL_PER_METHOD}"))
    return out


def single_image(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    """Gasparini et al. 2009, Figure 4c: calibration from one image, for the methods that can.

    From the cross-validation stage with one calibration image (each view in
    turn): per method and view, the RMSE on that image and the RMSE of the
    other images posed with its intrinsics (mean and standard deviation of
    their per-view RMSE).
    """
    if "split" not in df.columns or not ((df["split"] == "crossval") & (df["cv_train_views"] == 1)).any():
        return []
    plt = _plt()
    one = df[(df["split"] == "crossval") & (df["cv_train_views"] == 1)].copy()
    one["obs"] = obs_labels(one)
    out = []
    for (rig, obs), g in one.groupby(["rig", "obs"], sort=False):
        methods = list(dict.fromkeys(g["method"]))
        fig, axes = plt.subplots(1, len(methods), figsize=(5.0 * len(methods), 3.6), squeeze=False)
        for ax, m in zip(axes[0], methods):
            gm = g[g["method"] == m].sort_values("cv_subset")
            views = [json.loads(t)[0] if isinstance(t, str) and t else j
                     for t, j in zip(gm.get("train_view_ids", gm["cv_subset"]), gm["cv_subset"])]
            x = np.arange(len(gm))
            ok = (gm["status"] == "ok").values
            tr = np.where(ok, gm["rmse_train_px"].values.astype(float), np.nan)
            va_mean, va_std = [], []
            for st, per in zip(gm["status"], gm["heldout_view_rmse_px"]):
                e = np.array(json.loads(per) if st == "ok" and isinstance(per, str) else [], dtype=float)
                va_mean.append(float(np.mean(e)) if e.size else np.nan)
                va_std.append(float(np.std(e)) if e.size else np.nan)
            ax.bar(x - 0.2, tr, 0.4, color=colors[m], label="calibration image")
            ax.bar(x + 0.2, va_mean, 0.4, yerr=va_std, color=colors[m], alpha=0.45, hatch="//", capsize=2,
                   label="other images (mean +- std)")
            for xi in x[~ok]:
                ax.text(xi, 0.0, str(gm["status"].values[xi]), rotation=90, ha="center", va="bottom", fontsize=7)
            ax.set_xticks(x, [str(v) for v in views], fontsize=8)
            ax.set_xlabel("calibration image (dataset view)")
            ax.set_ylabel("RMSE [px]")
            ax.set_title(m, fontsize=9, y=TITLE_Y)
            ax.grid(axis="y", alpha=0.3)
            ax.legend(fontsize=7)
        fig.suptitle(f"single-image calibration: {rig}, {obs}", fontsize=10)
        fig.tight_layout()
        out.append((_save(fig, out_dir, _slug(f"single_image_{rig}_{obs}")),
                    f"Single-image calibration on {rig} ({obs}), Gasparini et al. Fig. 4c style: RMSE on the one "
                    "calibration image and on the other images (posed with its intrinsics), per image; failed "
                    "calibrations are labelled."))
    return out


ALL = (heldout_bars, crossval_curves, single_image, sweep_plots, ray_angle_maps, projection_diff_maps,
       residual_plots)
