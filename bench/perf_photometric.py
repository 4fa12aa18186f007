"""``omnibench perf --photometric``: the photometric refinement's time against its corner-based start.

The issue's setting: 1024x768 images, 12 views, 2 cores. One dataset per rig is rendered with the
photometric suite's settings (``bench/suites/photometric.toml``: its target, views, seed, spp, sampler
and realism, read from the suite, not copied), observed in images mode, and each
``photometric-<model>`` calibrates on all 12 views, in this process, after its start method alone on
the same observations; the ratio is photometric time over start time (the photometric time includes
its start). Printed, never asserted.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent
#: (rig file, photometric method) pairs timed by default: a fisheye and the non-central mirror
PAIRS = (("fisheye-double-sphere-195", "photometric-double-sphere"),
         ("hyper-misaligned", "photometric-hyperbolic-noncentral"))
#: the suite whose render settings the timing uses
SUITE = ROOT / "suites" / "photometric.toml"


def photometric_times(pairs=PAIRS) -> list[dict]:
    from omnibench.bench.suite import load_rig_file, load_suite
    from omnibench.dataset import load_dataset
    from omnibench.methods import METHODS
    from omnibench.methods.base import build_method
    from omnibench.observe import observe
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.targets import load_target

    suite = load_suite(SUITE)
    s, board = suite.spec, load_target(suite.target)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rig_file, name in pairs:
            _, rig = load_rig_file(ROOT / "rigs" / f"{rig_file}.toml")
            t0 = time.perf_counter()
            ds = load_dataset(render_dataset(rig, board, s["views"], s["seed"], Path(tmp) / rig_file,
                                             spp=s["spp"], realism=s["render"], sampler=s["sampler"]))
            render_s = time.perf_counter() - t0
            obs = observe(ds, "images")
            photometric = build_method(METHODS.get(name), {"kind": name})
            start = photometric.start_method
            t0 = time.perf_counter()
            start.calibrate(obs)
            t_start = time.perf_counter() - t0
            t0 = time.perf_counter()
            cal = photometric.calibrate(obs)
            t_photo = time.perf_counter() - t0
            rows.append({"rig": rig_file, "method": name, "start": photometric.start, "views": len(obs.views),
                         "render_s": render_s, "start_s": t_start, "photometric_s": t_photo,
                         "ratio": t_photo / t_start,
                         "pixels": sum(lv["pixels"] for lv in cal.info["levels"][-1:]),
                         "iterations": sum(lv["iterations"] for lv in cal.info["levels"])})
    return rows
