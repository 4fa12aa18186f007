"""``omnibench perf``: render and calibration timings, measured in one run.

Timings are printed, never asserted (machines are shared and noisy). The
calibration timings use a points-only dataset of the central hyperbolic rig
(``bench/rigs/hyper-central.toml``) with sigma = 0.5 px noise, and the
fisheye rig for the methods that cannot see past 90 degrees; each method
calibrates on all views, in this process (no fork), once per view count.
"""

from __future__ import annotations

import glob
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent


def _render_times(rig_files, n_views: int) -> list[dict]:
    from omnibench.bench.perf_render import first_and_steady_render_s
    from omnibench.bench.suite import load_rig_file
    from omnibench.renderers.poses import PoseSampler
    from omnibench.renderers.targets import Chessboard

    rows = []
    board = Chessboard()
    for f in rig_files:
        _, rig = load_rig_file(f)
        poses = PoseSampler(rig, board).sample(n_views, np.random.default_rng(0))
        first, steady = first_and_steady_render_s(rig, board, poses, spp=16)
        rows.append({"rig": Path(f).stem, "kind": rig.kind, "size": f"{rig.width}x{rig.height}", "spp": 16,
                     "first_view_s": first, "per_view_s": steady})
    return rows


def _calibration_times(methods, view_counts) -> list[dict]:
    from omnibench.bench.suite import load_rig_file
    from omnibench.dataset import load_dataset
    from omnibench.errors import CalibrationFailed
    from omnibench.methods import METHODS
    from omnibench.observe import observe
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.targets import Chessboard

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        data = {}
        for rig_file in ("hyper-central", "fisheye-equidistant-180"):
            _, rig = load_rig_file(ROOT / "rigs" / f"{rig_file}.toml")
            ds = load_dataset(render_dataset(rig, Chessboard(), max(view_counts), 0, Path(tmp) / rig_file,
                                             images=False))
            obs = observe(ds, "points", 0.5, seed=1)
            data[rig_file] = obs
        for name in methods:
            cls = METHODS.get(name)
            obs_all = data["fisheye-equidistant-180" if cls.model in ("kannala-brandt",) else "hyper-central"]
            row = {"method": name, "data": "fisheye-180" if cls.model == "kannala-brandt" else "hyper-central"}
            reason = cls().skip(obs_all.priors)
            if reason:  # e.g. the photometric methods: points carry no images (omnibench perf --photometric)
                rows.append({**row, "note": f"skipped: {reason}"})
                continue
            for n in view_counts:
                obs = obs_all.subset(list(range(n)))
                t0 = time.perf_counter()
                try:
                    cls().calibrate(obs)
                    row[f"t{n}_s"] = time.perf_counter() - t0
                except CalibrationFailed as e:
                    row[f"t{n}_s"] = float("nan")
                    row["note"] = f"failed at {n} views: {e.reason[:60]}"
            for a, b in zip(view_counts, view_counts[1:]):
                row[f"ratio_{b}/{a}"] = row[f"t{b}_s"] / row[f"t{a}_s"]
            rows.append(row)
    return rows


def _print_table(title: str, rows: list[dict]) -> None:
    print(f"\n## {title}\n")
    if not rows:
        print("(nothing)")
        return
    cols = list(dict.fromkeys(k for r in rows for k in r))
    print("| " + " | ".join(cols) + " |")
    print("|" + "|".join("---" for _ in cols) + "|")
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c, "")
            cells.append(f"{v:.3g}" if isinstance(v, float) else str(v))
        print("| " + " | ".join(cells) + " |")


def main(args) -> int:
    import pandas as pd

    from omnibench.methods import METHODS

    rig_files = args.rigs or sorted(glob.glob(str(ROOT / "rigs" / "*.toml")))
    methods = args.methods or METHODS.names()
    t0 = time.perf_counter()
    renders = _render_times(rig_files, args.render_views)
    _print_table("render time per 1024x768-class view (16 spp)", renders)
    calibs = _calibration_times(methods, sorted(args.views))
    _print_table(f"calibration time per method (sigma 0.5 px points; views {sorted(args.views)})", calibs)
    photometric = []
    if getattr(args, "photometric", False):
        from omnibench.bench.perf_photometric import photometric_times

        photometric = photometric_times()
        _print_table("photometric calibration against its corner-based start (1024x768, 12 views, images)",
                     photometric)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak memory (this process): {peak:.0f} MiB; total {time.perf_counter() - t0:.1f} s")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(renders).to_csv(out / "perf_render.csv", index=False)
        pd.DataFrame(calibs).to_csv(out / "perf_calibration.csv", index=False)
        if photometric:
            pd.DataFrame(photometric).to_csv(out / "perf_photometric.csv", index=False)
    return 0
