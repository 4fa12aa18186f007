"""The AprilGrid detector's yield and accuracy by ray angle, against ``q_true`` (issue 16's target).

Usage::

    .venv/bin/python bench/measure_aprilgrid.py [--rig bench/rigs/fisheye-double-sphere-195.toml]
        [--tags 4 4] [--tag-size 0.088] [--views 12] [--partial 0.5] [--angular 35 60]
        [--blur 0.6] [--flat] [--seed 7] [--spp 16] [--data DIR]

Renders the rig (once; kept under ``--data``, default
``~/.cache/omnibench/measure-aprilgrid``) with the detector benchmark's base
realism (``bench/suites/detectors.toml``: the room, gamma 2.2, vignetting
0.7, shot and read noise) and a defocus blur of ``--blur`` px (``--flat``: no
realism), ``partial_share`` of the views partial, runs the ``aprilgrid``
detector on every view and prints, per 10-degree bin of the angle between the
corner's ray (the bearing of the board point from the rig's origin) and the
rig's +z axis, the corners found over the corners visible, for two
denominators: every visible corner, and the corners of tags whose four
corners are all visible ("whole": a tag cut by the image's edge cannot be
decoded); the RMS, p95 and max distance to ``q_true`` (px); the rows
mis-decoded (over 3 px from ``q_true`` or on a hidden point); seconds per
image. A benchmark command: nothing is asserted.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def _options(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", default="bench/rigs/fisheye-double-sphere-195.toml")
    ap.add_argument("--tags", type=int, nargs=2, default=[4, 4], help="tags [cols rows]")
    ap.add_argument("--tag-size", type=float, default=0.088, help="tag_size_m")
    ap.add_argument("--views", type=int, default=12)
    ap.add_argument("--partial", type=float, default=0.5, help="pose partial_share")
    ap.add_argument("--angular", type=float, nargs=2, default=None, help="pose angular_size_deg")
    ap.add_argument("--blur", type=float, default=0.6, help="defocus sigma, px")
    ap.add_argument("--flat", action="store_true", help="no realism (no room, noise or blur)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--data", default=str(Path.home() / ".cache" / "omnibench" / "measure-aprilgrid"))
    return ap.parse_args(argv)


def _dataset(a):
    from omnibench.bench.suite import load_rig_file
    from omnibench.dataset import load_dataset
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.targets import load_target

    rig = load_rig_file(a.rig)[1]
    target = load_target({"kind": "aprilgrid", "tags": a.tags, "tag_size_m": a.tag_size})
    pose = {"partial_share": a.partial, **({"angular_size_deg": list(a.angular)} if a.angular else {})}
    realism = None if a.flat else {"background": "room", "gamma": 2.2, "vignetting": 0.7, "shot_noise": True,
                                   "full_well_e": 20000.0, "read_noise_e": 5.0, "defocus_sigma_px": a.blur}
    name = "-".join([Path(a.rig).stem, f"tags{a.tags[0]}x{a.tags[1]}", f"size{a.tag_size:g}", f"v{a.views}",
                     f"p{a.partial:g}", f"s{a.seed}", "flat" if a.flat else f"blur{a.blur:g}", f"spp{a.spp}"]
                    + ([f"ang{a.angular[0]:g}-{a.angular[1]:g}"] if a.angular else []))
    out = Path(a.data) / name
    if not (out / "dataset.json").is_file():
        render_dataset(rig, target, a.views, a.seed, out, spp=a.spp, pose=pose, realism=realism)
    return load_dataset(out), target


def _line(name, sel, found, err):
    if not sel.any():
        return
    e = err[sel & found]
    s = f"{name:>12}: {int((sel & found).sum()):5d} / {int(sel.sum()):5d} found = {100 * found[sel].mean():5.1f} %"
    if len(e):
        s += f", RMS {np.sqrt(np.mean(e ** 2)):.3f} px, p95 {np.percentile(e, 95):.3f}, max {e.max():.3f}"
    print(s)


def main(argv=None) -> int:
    import cv2

    from omnibench.conventions import transform_points
    from omnibench.detect.aprilgrid import detect_aprilgrid_points
    from omnibench.observe import MATCH_MAX_PX

    a = _options(argv)
    ds, target = _dataset(a)
    print(f"dataset {ds.root}; partial views: {ds.meta['render'].get('partial_views')}")
    pts, tags = ds.points, target.tag_corners()
    angles, errors, found, whole, secs, wrong = [], [], [], [], [], 0
    for v in ds.views:
        gray = cv2.imread(str(ds.image_path(v)), cv2.IMREAD_GRAYSCALE)
        t0 = time.perf_counter()
        det = detect_aprilgrid_points(gray, ds.target, saddle=True)
        secs.append(time.perf_counter() - t0)
        det = np.full((len(pts), 2), np.nan) if det is None else det
        visible = np.all(np.isfinite(v.q_true), axis=1)
        p = transform_points(np.asarray(v.T_rig_target), pts)
        theta = np.degrees(np.arccos(np.clip(p[:, 2] / np.linalg.norm(p, axis=1), -1.0, 1.0)))
        rows = np.all(np.isfinite(det), axis=1)
        e = np.linalg.norm(det - np.where(np.isfinite(v.q_true), v.q_true, 1e9), axis=1)
        bad = rows & ~(e <= MATCH_MAX_PX)
        wrong += int(bad.sum())
        good = rows & visible & ~bad
        tag_whole = np.zeros(len(pts), bool)
        for corners in tags:
            tag_whole[corners] = visible[corners].all()
        angles.append(theta[visible])
        errors.append(np.where(good, e, np.nan)[visible])
        found.append(good[visible])
        whole.append(tag_whole[visible])
    angles, errors, found, whole = map(np.concatenate, (angles, errors, found, whole))
    print(f"{len(ds.views)} views, {np.mean(secs):.2f} s per image (max {np.max(secs):.2f})")
    _line("<= 100 deg", angles <= 100, found, errors)
    _line("  whole tags", (angles <= 100) & whole, found, errors)
    for lo in range(0, 120, 10):
        band = (angles >= lo) & (angles < lo + 10)
        _line(f"{lo}-{lo + 10} deg", band, found, errors)
        _line("  whole tags", band & whole, found, errors)
    print(f"mis-decoded rows (over {MATCH_MAX_PX:g} px from q_true, or on a hidden point): {wrong}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
