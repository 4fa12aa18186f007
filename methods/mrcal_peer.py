"""mrcal (JPL's calibration library) as a peer: ``mrcal-opencv8`` and ``mrcal-splined``.

Debian's ``python3-mrcal`` (2.2) is importable by ``/usr/bin/python3`` only,
not by the project's venv, so the adapter writes the observations to a
temporary ``.npz``, runs :mod:`omnibench.methods.mrcal_worker` with that
interpreter (``OMNIBENCH_MRCAL_PYTHON`` overrides it) and reads its JSON
answer. mrcal runs as ``mrcal-calibrate-cameras`` would run it (stereographic
seed, its own solver, regularisation and outlier rejection); we only supply
the focal-length seeds that tool asks its user for, several of them
(``FOCAL_SEEDS`` times the image width), keeping the best.

The results are our models: ``LENSMODEL_OPENCV8`` is ``pinhole-rational``
(same parameters, same order), and ``LENSMODEL_SPLINED_STEREOGRAPHIC`` with
the knot grid of our ``splined`` model is that model, which re-implements
mrcal's projection exactly (``tests/test_mrcal.py`` compares them through
the worker), so project/unproject need no mrcal afterwards.

Its board model is a regular grid of points: the method needs the
``grid_target`` prior (:func:`omnibench.observe.target_priors`: the target's
points are ``(col, row) * spacing`` row by row, as a chessboard's or a
ChArUco board's inner corners; an AprilGrid's tag corners are not), so the
runner skips it with that reason elsewhere. Corners a view does not show
(partly hidden boards, issue 16) get weight -1 in mrcal's board array, as
mrcal marks missing corners; views with fewer than 6 corners are left out
(``info["views_dropped"]``). Where mrcal is missing the method is skipped;
where its worker fails it raises CalibrationFailed with that reason.
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

from omnibench.conventions import make_T, rotvec_to_matrix
from omnibench.errors import CalibrationFailed
from omnibench.observations import Observations

from . import METHODS
from .base import Calibration, Method
from .common import split_views
from .models import MODELS

WORKER = Path(__file__).with_name("mrcal_worker.py")
TIMEOUT_S = 600
# stereographic focal-length seeds, fractions of the image width
FOCAL_SEEDS = (0.1, 0.2, 0.4, 0.8, 1.6)
# the worker's BLAS/CHOLMOD threads: one, since cores are shared (as for our own solver)
_WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def mrcal_python() -> str:
    return os.environ.get("OMNIBENCH_MRCAL_PYTHON", "/usr/bin/python3")


@lru_cache(maxsize=4)
def _probe(python: str) -> str | None:
    """None when ``python`` imports mrcal, else the reason."""
    try:
        out = subprocess.run([python, "-c", "import mrcal"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as e:
        return f"cannot run {python} ({e})"
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["?"])[-1]
        return f"{python} cannot import mrcal ({last}); install Debian's python3-mrcal"
    return None


def mrcal_missing() -> str | None:
    """The reason mrcal cannot run here, or None."""
    return _probe(mrcal_python())


def board_grid(observations: Observations):
    """Observations as mrcal's board array ``(Nviews, rows, cols, 3)`` (weight -1 where a corner is not seen),
    the views used, the grid spacing (m) and the views left out ``[(view, reason)]``.

    The grid is the ``grid_target`` prior's (``cols``, ``rows``, ``spacing_m``).
    """
    grid_prior = observations.priors.get("grid_target")
    if not grid_prior:
        raise CalibrationFailed("mrcal: needs a chessboard-like target whose points are a regular grid (the "
                                f"grid_target prior), got a {observations.target.get('kind')!r} target", stage="data")
    cols, rows, spacing = int(grid_prior["cols"]), int(grid_prior["rows"]), float(grid_prior["spacing_m"])
    views, skipped = split_views(observations, 6)
    grid = np.zeros((len(views), rows, cols, 3))
    grid[..., 2] = -1.0
    for k, v in enumerate(views):
        r, c = np.divmod(v.point_ids, cols)
        expected = np.stack([c * spacing, r * spacing, np.zeros(len(v))], axis=1)
        if not np.allclose(v.object_points, expected, atol=1e-9):
            raise CalibrationFailed("mrcal: target points are not the grid (col, row) * spacing", stage="data")
        grid[k, r, c, :2] = v.image_points
        grid[k, r, c, 2] = 1.0
    return grid, views, spacing, skipped


def run_worker(arrays: dict, timeout_s: float = TIMEOUT_S) -> dict:
    """Run the worker on ``arrays`` (saved as its IN.npz); its JSON answer.

    Raises CalibrationFailed when mrcal is missing, the worker times out or
    exits without an answer.
    """
    missing = mrcal_missing()
    if missing:
        raise CalibrationFailed(f"mrcal unavailable: {missing}", stage="error")
    with tempfile.TemporaryDirectory(prefix="omnibench-mrcal-") as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.json"
        np.savez(src, **{k: np.asarray(v) for k, v in arrays.items()})
        try:
            run = subprocess.run([mrcal_python(), str(WORKER), str(src), str(dst)], capture_output=True,
                                 text=True, timeout=timeout_s, env={**os.environ, **_WORKER_ENV})
        except subprocess.TimeoutExpired:
            raise CalibrationFailed(f"mrcal worker ran past {timeout_s:g} s", stage="timeout") from None
        if not dst.is_file():
            tail = " ".join(run.stderr.strip().splitlines()[-3:])
            raise CalibrationFailed(f"mrcal worker exited {run.returncode} without a result: {tail}", stage="error")
        return json.loads(dst.read_text())


def mrcal_project(lensmodel: str, intrinsics, points) -> np.ndarray:
    """``mrcal.project`` through the worker: pixels ``(N, 2)`` of camera-frame points ``(N, 3)``."""
    out = run_worker({"task": "project", "lensmodel": lensmodel, "intrinsics": np.asarray(intrinsics, float),
                      "points": np.asarray(points, float)})
    if not out.get("ok"):
        raise CalibrationFailed(out.get("reason", "mrcal failed"))
    return np.asarray(out["q"], dtype=float)


class MrcalPeer(Method):
    """mrcal through its worker; subclasses set ``name``, ``model``, ``lensmodel`` and ``description``."""

    lensmodel = ""  # mrcal's name of the model, e.g. LENSMODEL_OPENCV8
    solver = "mrcal 2.2 optimizer (Debian package, subprocess)"
    needs = ("planar_target", "grid_target")  # mrcal's board model: a regular grid of points

    def skip(self, priors: dict) -> str | None:
        """The reason mrcal cannot run on this machine, or as :meth:`Method.skip` (a target that is no
        regular grid lacks ``grid_target``)."""
        return mrcal_missing() or super().skip(priors)

    def calibrate(self, observations: Observations) -> Calibration:
        grid, views, spacing, skipped = board_grid(observations)
        if len(views) < self.min_views:
            raise CalibrationFailed(f"{self.name}: {len(views)} usable views, need {self.min_views}", stage="data")
        W, H = (int(x) for x in observations.image_size)
        t0 = time.perf_counter()
        try:
            out = run_worker({"observations": grid, "image_size": np.array([W, H]), "spacing": spacing,
                              "lensmodel": self.lensmodel, "focal_seeds": np.array(FOCAL_SEEDS) * W})
        except CalibrationFailed as e:
            raise CalibrationFailed(f"{self.name}: {e.reason}", stage=e.stage) from None
        seconds = time.perf_counter() - t0
        if not out.get("ok"):
            raise CalibrationFailed(f"{self.name}: {out.get('reason', 'mrcal failed')}")
        cls = MODELS.get(self.model)
        poses = {v.view: make_T(rotvec_to_matrix(rt[:3]), rt[3:])
                 for v, rt in zip(views, np.asarray(out["frames_rt_toref"], dtype=float))}
        # mrcal's RMS is per residual component (per axis), ours per corner (Euclidean)
        info = {"lensmodel": self.lensmodel, "mrcal_rms_per_axis_px": out["rms_px"], "mrcal_outliers": out["noutliers"],
                "seed_focal_px": out["seed_focal_px"], "seeds": out["seeds"], "seconds": seconds,
                "worker_seconds": out["seconds"], "iterations": None}  # mrcal.optimize does not report them
        if skipped:
            info["views_dropped"] = skipped
        return self.result(observations, cls.params_to_dict(out["intrinsics"]), poses, info,
                           views_used=[v.view for v in views])


@METHODS.register("mrcal-opencv8")
class MrcalOpenCV8(MrcalPeer):
    """mrcal with LENSMODEL_OPENCV8 (our pinhole-rational)."""

    name = "mrcal-opencv8"
    model = "pinhole-rational"
    lensmodel = "LENSMODEL_OPENCV8"
    description = "mrcal 2.2 (Debian, subprocess): LENSMODEL_OPENCV8 = pinhole + rational distortion"


@METHODS.register("mrcal-splined")
class MrcalSplined(MrcalPeer):
    """mrcal with LENSMODEL_SPLINED_STEREOGRAPHIC on our splined model's knot grid."""

    name = "mrcal-splined"
    model = "splined"
    lensmodel = MODELS.get("splined").mrcal_lensmodel()
    description = f"mrcal 2.2 (Debian, subprocess): {lensmodel}"


__all__ = ["MrcalOpenCV8", "MrcalSplined", "mrcal_missing", "mrcal_project", "mrcal_python", "run_worker"]
