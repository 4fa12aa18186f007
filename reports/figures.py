"""Figures of a results table (PNG and PDF), from its columns only.

Colours are fixed per method across every figure (:func:`method_colors`).
Every axis says what it shows and its unit.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from .tables import main_rows, obs_label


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


def _save(fig, out_dir: Path, name: str) -> Path:
    plt = _plt()
    png = out_dir / f"{name}.png"
    fig.savefig(png, dpi=110, bbox_inches="tight")
    fig.savefig(out_dir / f"{name}.pdf", bbox_inches="tight")
    plt.close(fig)
    return png


def heldout_bars(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    plt = _plt()
    d = main_rows(df).copy()
    d["obs"] = d.apply(obs_label, axis=1)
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
    for ax, rig in zip(axes.flat, rigs):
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
        ax.set_title(rig, fontsize=9)
        ax.set_xlabel("observations")
        ax.set_ylabel("held-out RMSE [px]")
        ax.grid(axis="y", alpha=0.3)
    for ax in list(axes.flat)[len(rigs):]:
        ax.set_visible(False)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(methods), 5), fontsize=8, frameon=False)
    fig.suptitle("held-out reprojection RMSE (intrinsics fixed, pose re-estimated)", fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return [(_save(fig, out_dir, "heldout_rmse"), "Held-out RMSE per rig, method and observation mode (log scale); "
             "runs without a bar are labelled with their status.")]


def crossval_curves(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    """Gasparini et al. 2009, Figure 4 style: RMSE and xi against the number of calibration images."""
    if "split" not in df.columns or not (df["split"] == "crossval").any():
        return []
    plt = _plt()
    cv = df[(df["split"] == "crossval") & (df["status"] == "ok")].copy()
    cv["obs"] = cv.apply(obs_label, axis=1)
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
        axes[0].set_title("calibration images", fontsize=9)
        axes[1].set_title("validation images", fontsize=9)
        for ax in axes[:2]:
            ax.set_ylim(bottom=0.0)  # an RMSE is not negative: a std bar below 0 says "spread", not "< 0"
            ax.set_xlabel("number of calibration images")
            ax.set_ylabel("RMSE [px] (mean +- std)")
            ax.grid(alpha=0.3)
        if has_xi:
            axes[2].set_xlabel("number of calibration images")
            axes[2].set_ylabel("estimated xi (mean +- std)")
            axes[2].set_title("xi", fontsize=9)
            axes[2].grid(alpha=0.3)
        axes[1].legend(fontsize=7)
        from matplotlib.ticker import MaxNLocator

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
    d["obs"] = d.apply(obs_label, axis=1)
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
                ax.set_title(obs, fontsize=9)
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


def _pick_obs(g):
    labels = list(dict.fromkeys(g.apply(obs_label, axis=1)))
    return "images" if "images" in labels else labels[0]


def _pixel_map_rows(df, column: str):
    """``(rig, obs, rows, maps)`` per rig: its successful main-split rows holding a per-pixel map in
    ``column`` (JSON ``u``, ``v`` and values), of one observation mode (images where there are any)."""
    if column not in df.columns:
        return
    d = main_rows(df)
    d = d[(d["status"] == "ok") & d[column].notna()]
    for rig, g in d.groupby("rig", sort=False):
        obs = _pick_obs(g)
        g = g[g.apply(obs_label, axis=1) == obs]
        if not g.empty:
            yield rig, obs, g, [json.loads(s) for s in g[column]]


def _pixel_map_figure(g, maps, key: str, title_of, norm, cmap: str, ncol_max: int, panel: tuple, label: str,
                      clip_low: bool = False):
    """Image-shaped scatter panels, one per method, on one colour scale; the figure."""
    plt = _plt()
    n = len(g)
    ncol = min(n, ncol_max)
    nrow = -(-n // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(panel[0] * ncol, panel[1] * nrow), squeeze=False)
    sc = None
    for ax, (_, r), m in zip(axes.flat, g.iterrows(), maps):
        vals = np.array(m[key], dtype=float)
        sc = ax.scatter(m["u"], m["v"], c=np.clip(vals, norm.vmin, None) if clip_low else vals, s=4, marker="s",
                        cmap=cmap, norm=norm)
        ax.set_title(title_of(r), fontsize=8)
        ax.set_aspect("equal")
        ax.invert_yaxis()
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    if sc is not None:
        fig.colorbar(sc, ax=axes.ravel().tolist(), label=label)
    return fig


def ray_angle_maps(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    from matplotlib.colors import Normalize

    out = []
    for rig, obs, g, maps in _pixel_map_rows(df, "ray_angle_map"):
        allv = np.concatenate([np.array(m["deg"], dtype=float) for m in maps])
        vmax = float(np.nanmax(allv)) if np.isfinite(allv).any() else 1.0
        fig = _pixel_map_figure(g, maps, "deg", lambda r: f"{r['method']}\nmean {r['ray_angle_error_deg']:.3g} deg",
                                Normalize(vmin=0, vmax=vmax), "viridis", len(g), (4.2, 3.6), "ray-angle error [deg]")
        fig.suptitle(f"ray-angle error over the image: {rig} ({obs})", fontsize=10)
        out.append((_save(fig, out_dir, _slug(f"rayangle_{rig}")), f"Ray-angle error per pixel on {rig} ({obs}): "
                    "the angle between each pixel's calibrated and true ray, after the best aligning rotation."))
    return out


def projection_diff_maps(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    """mrcal-style heat maps: per pixel, how far two calibrations from disjoint halves of the views disagree."""
    from matplotlib.colors import LogNorm

    out = []
    for rig, obs, g, maps in _pixel_map_rows(df, "projection_diff_map"):
        allv = np.concatenate([np.array(m["px"], dtype=float) for m in maps])
        fin = allv[np.isfinite(allv) & (allv > 0)]
        # a log scale: good and bad calibrations differ by orders of magnitude; the 1st-99th
        # percentiles, so that a few wild pixels do not wash the rest out
        lo, hi = (np.percentile(fin, [1, 99]) if fin.size else (1e-3, 1.0))
        norm = LogNorm(vmin=max(float(lo), 1e-4), vmax=max(float(hi), 2 * max(float(lo), 1e-4)))
        fig = _pixel_map_figure(g, maps, "px", lambda r: f"{r['method']}\nmean {r['projection_diff_px']:.3g} px",
                                norm, "magma", 6, (3.6, 3.2), "projection difference [px] (log scale)", clip_low=True)
        fig.suptitle(f"projection difference of two half-calibrations: {rig} ({obs})", fontsize=10)
        out.append((_save(fig, out_dir, _slug(f"projdiff_{rig}")), f"Projection difference on {rig} ({obs}), "
                    "mrcal-style: each pixel unprojected by the calibration from the even training views, "
                    "rotated by the best aligning rotation and projected by the one from the odd views."))
    return out


def residual_plots(df, out_dir: Path, colors) -> list[tuple[Path, str]]:
    if "heldout_residuals" not in df.columns:
        return []
    plt = _plt()
    d = main_rows(df)
    d = d[(d["status"] == "ok") & d["heldout_residuals"].notna()]
    out = []
    for rig, g in d.groupby("rig", sort=False):
        obs = _pick_obs(g)
        g = g[g.apply(obs_label, axis=1) == obs]
        if g.empty:
            continue
        fig, axes = plt.subplots(1, len(g), figsize=(4.2 * len(g), 3.6), squeeze=False)
        for ax, (_, r) in zip(axes[0], g.iterrows()):
            res = np.array(json.loads(r["heldout_residuals"]), dtype=float).reshape(-1, 4)
            if len(res):
                mag = np.hypot(res[:, 2], res[:, 3])
                scale = max(float(np.nanpercentile(mag, 95)), 1e-12) / 25.0  # 95th percentile -> 25 px arrow
                ax.quiver(res[:, 0], res[:, 1], res[:, 2], res[:, 3], color=colors[r["method"]],
                          angles="xy", scale_units="xy", scale=scale, width=0.004)
                ax.text(0.02, 0.02, f"arrow x{1 / scale:.3g}", transform=ax.transAxes, fontsize=7)
            ax.set_title(f"{r['method']}\nheld-out {r['rmse_heldout_px']:.3g} px", fontsize=8)
            ax.set_aspect("equal")
            if "image_w" in r and r["image_w"] == r["image_w"]:
                ax.set_xlim(-0.5, r["image_w"] - 0.5)
                ax.set_ylim(-0.5, r["image_h"] - 0.5)
            ax.invert_yaxis()
            ax.set_xlabel("u [px]")
            ax.set_ylabel("v [px]")
        fig.suptitle(f"held-out residuals: {rig} ({obs})", fontsize=10)
        fig.tight_layout()
        out.append((_save(fig, out_dir, _slug(f"residuals_{rig}")), f"Held-out reprojection residual vectors on "
                    f"{rig} ({obs}), magnified (factor in each panel)."))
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
    one["obs"] = one.apply(obs_label, axis=1)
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
            ax.set_title(m, fontsize=9)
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
