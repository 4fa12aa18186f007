"""Render and ground-truth throughput of the rigs, measured in one run.

    .venv/bin/python bench/perf_render.py [--spp 16] [--repeats 3] [--points 20000] [--out DIR]

Prints three tables (timings are printed, never asserted: machines are shared):

1. Rays per second of the analytic ``omnibench_rig`` sensor against Mitsuba's
   own ``perspective`` sensor: the same board scene (the board 0.5 m straight
   ahead, filling most of a 90 degree view), the same film (1024 x 768), the
   same spp; the analytic sensor runs an equidistant fisheye looking the same
   way, then every other kind's rig with the board where that rig sees it.
   ``ratio`` is time / perspective time (the target is <= 1.5).
2. Seconds per 1024 x 768 view at ``--spp`` for each rig file in
   ``bench/rigs/`` (the first view, which compiles the kernel, apart).
3. Ground-truth projection throughput (points per second) of ``project`` for
   the non-central rigs, whose projection is a solve (reflection or
   refraction law), on points they see.
"""

from __future__ import annotations

import argparse
import glob
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent


def _board_ahead(rig, target, distance: float) -> np.ndarray:
    """A pose putting the board's centre ``distance`` along the rig's central pixel ray, facing it."""
    from omnibench.conventions import make_T

    q = rig.valid_region(step=8).mean(axis=0)
    o, d, ok = rig.trace(q[None])
    assert ok[0], "the rig sees nothing at its image centre"
    z = -d[0]
    x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    x0, x1, y0, y1 = target.extent
    return make_T(R, o[0] + distance * d[0] - R @ np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0]))


def _time_renders(scene, T, repeats: int) -> float:
    scene.render(T, seed=0)  # compile
    t0 = time.perf_counter()
    for i in range(repeats):
        scene.render(T, seed=i + 1)
    return (time.perf_counter() - t0) / repeats


def rays_per_second(spp: int, repeats: int) -> list[dict]:
    from omnibench.bench.suite import load_rig_file
    from omnibench.renderers.mitsuba_env import mitsuba
    from omnibench.renderers.rigs import load_rig
    from omnibench.renderers.scene import TargetScene
    from omnibench.renderers.targets import Chessboard

    mi = mitsuba()
    board = Chessboard({"inner_corners": [9, 6], "square_m": 0.06})
    fisheye = load_rig({"kind": "fisheye"})
    T = _board_ahead(fisheye, board, 0.5)
    # Mitsuba's perspective camera looks along its local +z; at the origin, aligned with the rig frame
    persp = {"type": "perspective", "fov": 90.0, "fov_axis": "x",
             "to_world": mi.ScalarTransform4f.look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, -1, 0])}
    rows = []
    n_rays = fisheye.width * fisheye.height * spp
    with TargetScene(fisheye, board, spp=spp, sensor=persp) as scene:
        t_ref = _time_renders(scene, T, repeats)
    rows.append({"sensor": "mitsuba perspective (90 deg)", "rig": "-", "s_per_view": t_ref,
                 "Mrays_per_s": n_rays / t_ref / 1e6, "ratio": 1.0})
    cases = [("fisheye equidistant", fisheye)]
    for f in ("hyper-misaligned", "para-misaligned", "ellipsoidal-misaligned", "parabolic-spherical",
              "lens-muller-fisheye", "fisheye-kannala-brandt-195"):
        _, rig = load_rig_file(ROOT / "rigs" / f"{f}.toml")
        cases.append((f, rig))
    for name, rig in cases:
        with TargetScene(rig, board, spp=spp) as scene:
            t = _time_renders(scene, _board_ahead(rig, board, 0.5), repeats)
        rows.append({"sensor": "omnibench_rig (analytic)", "rig": name, "s_per_view": t,
                     "Mrays_per_s": rig.width * rig.height * spp / t / 1e6, "ratio": t / t_ref})
    return rows


def seconds_per_view(spp: int, n_views: int) -> list[dict]:
    from omnibench.bench.suite import load_rig_file
    from omnibench.renderers.poses import PoseSampler
    from omnibench.renderers.targets import Chessboard

    rows, board = [], Chessboard()
    for f in sorted(glob.glob(str(ROOT / "rigs" / "*.toml"))):
        _, rig = load_rig_file(f)
        poses = PoseSampler(rig, board).sample(n_views + 1, np.random.default_rng(0))
        first, steady = first_and_steady_render_s(rig, board, poses, spp)
        rows.append({"rig": Path(f).stem, "kind": rig.kind, "size": f"{rig.width}x{rig.height}", "spp": spp,
                     "first_view_s": first, "s_per_view": steady})
    return rows


def first_and_steady_render_s(rig, board, poses, spp: int) -> tuple[float, float]:
    """Seconds of the first render of ``poses[0]`` (it compiles the kernel) and per view of the rest.

    The rest are rendered with seeds 1, 2, ...; with one pose the second number is 0.
    """
    from omnibench.renderers.scene import TargetScene

    with TargetScene(rig, board, spp=spp) as scene:
        t0 = time.perf_counter()
        scene.render(poses[0])
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i, T in enumerate(poses[1:], 1):
            scene.render(T, seed=i)
        steady = (time.perf_counter() - t0) / max(len(poses) - 1, 1)
    return first, steady


def projection_throughput(n_points: int) -> list[dict]:
    from omnibench.bench.suite import load_rig_file

    rows = []
    rng = np.random.default_rng(0)
    for f in sorted(glob.glob(str(ROOT / "rigs" / "*.toml"))):
        _, rig = load_rig_file(f)
        if rig.central:
            continue
        q = rig.valid_region(step=2)
        q = q[rng.choice(len(q), n_points)] + rng.uniform(-1, 1, size=(n_points, 2))
        o, d, ok = rig.trace(q)
        p = (o + rng.uniform(0.1, 10.0, size=(n_points, 1)) * d)[ok]
        rig.project(p[:100])  # warm up
        t0 = time.perf_counter()
        q2, valid = rig.project(p)
        t = time.perf_counter() - t0
        err = np.linalg.norm(q2[valid] - q[ok][valid], axis=-1)
        rows.append({"rig": Path(f).stem, "kind": rig.kind, "points": len(p), "seconds": t,
                     "points_per_s": len(p) / t, "valid": float(valid.mean()), "max_err_px": float(err.max())})
    return rows


def _print_table(title: str, rows: list[dict]) -> None:
    print(f"\n## {title}\n")
    cols = list(dict.fromkeys(k for r in rows for k in r))
    print("| " + " | ".join(cols) + " |")
    print("|" + "|".join("---" for _ in cols) + "|")
    for r in rows:
        print("| " + " | ".join(f"{r.get(c, ''):.3g}" if isinstance(r.get(c), float) else str(r.get(c, ""))
                                for c in cols) + " |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3, help="timed renders per sensor (after one to compile)")
    ap.add_argument("--views", type=int, default=2, help="timed views per rig file")
    ap.add_argument("--points", type=int, default=20000, help="points projected per non-central rig")
    ap.add_argument("--out", help="also write the tables as CSV files into this folder")
    args = ap.parse_args(argv)
    from omnibench.renderers.mitsuba_env import mitsuba

    mi = mitsuba()
    import drjit as dr

    print(f"Mitsuba {mi.__version__} ({mi.variant()}), Dr.Jit {dr.__version__}, "
          f"{dr.thread_count()} threads")
    tables = {
        "rays": rays_per_second(args.spp, args.repeats),
        "views": seconds_per_view(args.spp, args.views),
        "projection": projection_throughput(args.points),
    }
    _print_table(f"rays per second: analytic sensor vs Mitsuba's perspective (1024x768, {args.spp} spp)",
                 tables["rays"])
    _print_table(f"seconds per view, {args.spp} spp", tables["views"])
    _print_table("ground-truth projection of the non-central rigs", tables["projection"])
    if args.out:
        import pandas as pd

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for name, rows in tables.items():
            pd.DataFrame(rows).to_csv(out / f"perf_render_{name}.csv", index=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
