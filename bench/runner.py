"""The suite runner: datasets, observations, calibration tasks, one results row each.

Phases (each cached, see :mod:`omnibench.bench.cache`):

1. datasets: per rig and repetition, render (or reuse) a dataset folder,
   linked from ``OUT/datasets/<rig>-rep<k>``; the seeds stage's point sets
   (no images) as ``OUT/datasets/<rig>-seed<k>``;
2. observations: per dataset and observation mode (detection runs here); the
   Monte-Carlo stage's noise draws;
3. calibration tasks: per dataset x mode x method, in forked children with the
   suite's time limit (``local`` executor, ``--jobs N``; or ``dask``). A task
   calibrates on the training views and evaluates (:func:`evaluate`).

Rows by ``split``: "main" (the rig's train/held-out split, with the predicted
uncertainty map), "crossval" (``[suite.crossval]``), "montecarlo"
(``[suite.montecarlo]``: the main split of rep 0, ``cv_subset`` k the noise
draw, -1 the exact reference with ``sigma_px`` 0) and "seeds"
(``[suite.seeds]``: ``cv_subset`` k the rig's k-th new view set,
``dataset_seed`` its seed). Every row has ``failure_stage`` ("" when ok; see
:data:`omnibench.errors.FAILURE_STAGES`).

Each finished task is written at once to ``OUT/tasks/<task_id>.json``
(atomically), so an interrupted run resumes with ``--resume`` and nothing
finished is redone. ``OUT/results.parquet`` and ``OUT/results.csv`` are
written at the end, atomically; ``OUT/run.log`` logs every task. A run is a
pure function of the suite file, its seed and the versions in the
environment; every row records all three.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from omnibench import __version__
from omnibench.dataset import load_dataset
from omnibench.errors import ConfigError
from omnibench.observe import image_priors, observe
from omnibench.reports.metrics import observation_rmse_px

from omnibench.fingerprint import code_fingerprint

from .cache import Cache, atomic_write_bytes, default_cache_dir, key
from .evaluate import run_task, split_views
from .executors import make_executor
from .isolate import raise_if_interrupted

#: bump when the meaning of a results row or of a rendered dataset changes
RUNNER_VERSION = "3"
RENDER_VERSION = "4"  # 3: the rim ring (dataset.json rim_ring); 4: its image ring.png beside images/
OBSERVE_VERSION = "4"  # 3: Observations.rim_ring; 4: the planar_target / 3d_target priors
TIMING_COLUMNS = ("time_s", "cpu_s", "from_cache")
# The code behind each cached kind (omnibench.fingerprint): editing any module of these import
# closures is a cache miss; the version numbers above are only a manual override.
DATASET_CODE = ("omnibench.renderers.render",)  # plus the rig's and the target's classes
OBSERVE_CODE = ("omnibench.observe", "omnibench.reports.metrics")
CALIBRATION_CODE = ("omnibench.bench.evaluate", "omnibench.reports.metrics", "omnibench.methods.pose")


def derived_seed(*parts) -> int:
    """A 31-bit seed from any parts (stable across runs and machines)."""
    h = hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).digest()
    return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


def environment() -> dict:
    """Versions that determine a run, recorded in every row."""
    import cv2
    import scipy

    env = {
        "omnibench_version": __version__,
        "python_version": platform.python_version(),
        "numpy_version": np.__version__,
        "scipy_version": scipy.__version__,
        "opencv_version": cv2.__version__,
        "git_commit": git_commit(),
    }
    try:
        from importlib.metadata import version

        env["mitsuba_version"] = version("mitsuba")
        env["drjit_version"] = version("drjit")
    except Exception:  # noqa: BLE001  (not installed: recorded as such)
        env["mitsuba_version"] = env["drjit_version"] = "absent"
    return env


def git_commit() -> str:
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        commit = out.stdout.strip() or "unknown"
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return commit + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class _Log:
    def __init__(self, path: Path, quiet: bool):
        self.f = open(path, "a", buffering=1)
        self.quiet = quiet
        self.bar = None

    def __call__(self, msg: str) -> None:
        self.f.write(time.strftime("%H:%M:%S ") + msg + "\n")
        if not self.quiet:
            if self.bar is not None:
                self.bar.write(msg, file=sys.stderr)
            else:
                print(msg, file=sys.stderr, flush=True)

    def close(self):
        self.f.close()


def rig_realism(entry, s: dict) -> dict:
    """The filled realism table of ``entry``'s renders: its own (``[rigs.render]`` or a ``render.<name>``
    sweep's value, merged over ``[suite.render]`` by the suite) where it has one, else the suite's ``s["render"]``."""
    return entry.render if getattr(entry, "render", None) is not None else s["render"]


def _dataset_key(entry, target, s, pose, seed, images, codes: dict) -> str:
    """``codes``: the renderer's fingerprint by (rig class, target class), filled once per suite run.

    The realism is :func:`rig_realism`: a rig without a render table of its own keys exactly as before
    ``[rigs.render]`` existed (``s["render"]`` in the same place).
    """
    import importlib.metadata as md

    try:
        mitsuba_version = md.version("mitsuba")
    except md.PackageNotFoundError:
        mitsuba_version = "absent"
    classes = (type(entry.rig), type(target))
    if classes not in codes:
        codes[classes] = code_fingerprint(*classes, modules=DATASET_CODE)
    code = codes[classes]
    return key("dataset", RENDER_VERSION, code, __version__, mitsuba_version, entry.rig.to_dict(), target.spec,
               pose, s["views"], s["spp"], seed, images, rig_realism(entry, s),
               *(() if s["sampler"] == "independent" else (s["sampler"],)))


def method_code(method) -> str:
    """The code identity of a method: its classes' import closure, the evaluation's, and what it runs.

    A method that runs code the import closure cannot see (``external``: a
    command) says what that is with ``code_identity()``.
    """
    return key(code_fingerprint(method, modules=CALIBRATION_CODE), method.code_identity())


def prepare_datasets(suite, out_dir: Path, cache: Cache, log) -> list[dict]:
    """Render or reuse every dataset of the suite; ``[{entry, rep, dataset, key, seed, stage, k}]``.

    ``stage`` "main": the rig's repetitions (``OUT/datasets/<rig>-rep<k>``); "seeds": the seeds stage's
    datasets (``OUT/datasets/<rig>-seed<k>``, new random poses from the seed (suite seed, rig, "seeds", k),
    points only: no image is rendered).
    """
    s = suite.spec
    codes: dict = {}  # the renderer's code fingerprint by (rig class, target class)
    need_images = {e.name: any(o["mode"] == "images" for o in (e.observations or suite.observations))
                   for e in suite.rigs}
    out = []
    for entry in suite.rigs:
        for rep in range(s["repetitions"]):
            link = out_dir / "datasets" / f"{entry.name}-rep{rep}"
            if entry.dataset is not None:  # an existing folder (real images), used as it is
                ds = load_dataset(entry.dataset)
                digest = hashlib.sha256((Path(entry.dataset) / "dataset.json").read_bytes()).hexdigest()
                out.append({"entry": entry, "rep": rep, "dataset": ds, "key": key("given", digest), "seed": None,
                            "stage": "main", "k": rep})
                continue
            seed = derived_seed(s["seed"], entry.name, rep, "dataset")
            ds, k = _dataset(suite, entry, link, seed, need_images[entry.name], cache, codes, log, f"rep {rep}")
            out.append({"entry": entry, "rep": rep, "dataset": ds, "key": k, "seed": seed, "stage": "main", "k": rep})
    for entry in _stage_rigs(suite, "seeds"):
        for j in range(s["seeds"]["seeds"]):
            seed = derived_seed(s["seed"], entry.name, "seeds", j)
            link = out_dir / "datasets" / f"{entry.name}-seed{j}"
            ds, k = _dataset(suite, entry, link, seed, False, cache, codes, log, f"seed {j}")
            out.append({"entry": entry, "rep": 0, "dataset": ds, "key": k, "seed": seed, "stage": "seeds", "k": j})
    return out


def _stage_rigs(suite, stage: str) -> list:
    """The rigs of ``[suite.<stage>]`` (montecarlo, seeds): none when it is off, else its ``rigs`` (empty: every
    rig with a rig model; a dataset folder has no truth to draw new poses or exact points from)."""
    spec = suite.spec.get(stage, {})
    if not spec.get("enabled"):
        return []
    return [e for e in suite.rigs if e.rig is not None and (not spec["rigs"] or e.name in spec["rigs"])]


def _dataset(suite, entry, link: Path, seed: int, images: bool, cache: Cache, codes: dict, log, label: str):
    """``(dataset, key)``: the dataset of ``entry`` drawn from ``seed``, from the cache or rendered, as ``link``."""
    from omnibench.renderers.poses import pose_identity
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.targets import load_target

    s = suite.spec
    target = load_target(entry.target or suite.target)
    pose = entry.pose if entry.pose is not None else suite.pose  # the rig's own [rigs.pose] merged, or the suite's
    # without partial views the key holds the pose table as it was before them (pose_identity)
    k = _dataset_key(entry, target, s, pose_identity(pose), seed, images, codes)
    folder = cache.dataset_dir(k) or link
    if link.is_symlink():  # a run folder of an older version linked its datasets into the cache
        link.unlink()
    if (folder / "dataset.json").is_file():
        cache.hits["datasets"] += 1
    else:
        cache.misses["datasets"] += 1
        t0 = time.perf_counter()
        render = lambda where: render_dataset(  # noqa: E731
            entry.rig, target, s["views"], seed, where, spp=s["spp"], images=images,
            pose=pose, realism=rig_realism(entry, s), sampler=s["sampler"])
        try:
            render(folder)
        except OSError as e:
            if folder == link:
                raise
            cache.disable(f"cannot write the dataset into it ({e.strerror or e})")
            folder = link
            render(folder)
        if images or label.startswith("rep"):  # the seeds stage's point sets: too many, too cheap to log
            log(f"[{entry.name} {label}] rendered {s['views']} views in {time.perf_counter() - t0:.1f} s")
    if folder != link:
        link_dataset(folder, link)
    return load_dataset(link), k


def link_dataset(src: Path, dst: Path) -> None:
    """``dst``: the dataset ``src`` (a cache entry) as a folder of the run's own, files hard-linked.

    Hard links cost no space and, unlike a symbolic link, survive the cache's
    removal (``rm -rf ~/.cache/omnibench`` leaves every run folder whole);
    across file systems the files are copied.
    """
    if dst.is_symlink():
        dst.unlink()
    elif dst.exists():
        if (dst / "dataset.json").is_file() and (dst / "dataset.json").samefile(src / "dataset.json"):
            return
        shutil.rmtree(dst)  # the run folder's own earlier copy (datasets/ is the run's)
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)

    def link_or_copy(a, b):
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    shutil.copytree(src, tmp, copy_function=link_or_copy)
    os.replace(tmp, dst)


def plan_tasks(suite, datasets: list[dict], cache: Cache, log) -> list[dict]:
    """Observations (cached) and the tasks: per dataset x observation mode x method (x split), then the
    Monte-Carlo stage's and the seeds stage's (:func:`_montecarlo_tasks`, :func:`_seeds_tasks`)."""
    env = environment()
    lib_versions = {k: env[k] for k in ("omnibench_version", "numpy_version", "scipy_version", "opencv_version")}
    observe_code = code_fingerprint(modules=OBSERVE_CODE)
    methods = _configured_methods(suite)
    tasks = []
    for d in datasets:
        entry, rep, ds = d["entry"], d["rep"], d["dataset"]
        rays = _true_rays(entry, ds)
        if d.get("stage", "main") == "seeds":
            tasks += _seeds_tasks(suite, d, rays, methods, observe_code, lib_versions, cache, log)
            continue
        train, held = split_views(len(ds.views), suite.spec["heldout_fraction"],
                                  derived_seed(suite.spec["seed"], entry.name, rep, "split"))
        for oi, o in enumerate(entry.observations or suite.observations):
            context = _observed(suite, d, oi, o, rays, observe_code, lib_versions, cache, log)
            for name, (method_config, method, code) in methods.items():
                ident = _task_identity(suite, context, name, method, len(train))
                tasks += _method_tasks(suite, context, name, method_config, method, code, ident, train, held)
        if rep == 0 and entry.name in {e.name for e in _stage_rigs(suite, "montecarlo")}:
            tasks += _montecarlo_tasks(suite, d, rays, train, held, methods, observe_code, lib_versions, cache, log)
    _warn_large(tasks, suite, log)
    return tasks


def _stage_methods(suite, stage: str, methods: dict) -> dict:
    """The methods of ``[suite.<stage>]`` (its ``methods``; empty: every suite method), in suite order."""
    names = suite.spec[stage]["methods"]
    return {n: m for n, m in methods.items() if not names or n in names}


def _montecarlo_tasks(suite, d: dict, rays, train: list[int], held: list[int], methods: dict, observe_code: str,
                      lib_versions: dict, cache: Cache, log) -> list[dict]:
    """``[suite.montecarlo]`` on dataset ``d`` (a rig's rep 0) and its main split: per selected method one
    task per noise draw k (points mode, ``sigma_px``, noise seed (suite seed, rig, "mc", k); ``cv_subset`` k)
    and the exact reference (sigma 0, ``cv_subset`` -1). Their rows carry the training poses and the
    predicted uncertainty on a ``grid_step_px`` grid (payload ``uncertainty``)."""
    mc = suite.spec["montecarlo"]
    entry = d["entry"]
    chosen = _stage_methods(suite, "montecarlo", methods)
    uncertainty = {"grid_step": mc["grid_step_px"], "poses": True}
    tasks = []
    for j in [-1, *range(mc["seeds"])]:
        o = {"mode": "points", "sigma_px": 0.0 if j < 0 else float(mc["sigma_px"])}
        seed = derived_seed(suite.spec["seed"], entry.name, "mc", j)
        context = _observed(suite, d, f"mc{j}", o, rays, observe_code, lib_versions, cache, log, seed=seed)
        for name, (method_config, method, code) in chosen.items():
            ident = _task_identity(suite, context, name, method, len(train))
            tasks.append(_task(suite, context, name, method_config, method, code, ident, "montecarlo",
                               len(train), j, train, held, uncertainty=uncertainty,
                               label=f"montecarlo #{j}" if j >= 0 else "montecarlo reference (sigma 0)"))
    return tasks


def _seeds_tasks(suite, d: dict, rays, methods: dict, observe_code: str, lib_versions: dict, cache: Cache,
                 log) -> list[dict]:
    """``[suite.seeds]`` on dataset ``d`` (seeds dataset k of its rig): points-mode observations of
    ``sigma_px`` (noise seed (suite seed, rig, "seeds", k, "noise")), the main split's rule (its own draw,
    seed (suite seed, rig, "seeds", k, "split")), one task per selected method (``cv_subset`` k); no
    uncertainty, no maps."""
    entry, ds, j = d["entry"], d["dataset"], d["k"]
    o = {"mode": "points", "sigma_px": float(suite.spec["seeds"]["sigma_px"])}
    seed = derived_seed(suite.spec["seed"], entry.name, "seeds", j, "noise")
    context = _observed(suite, d, f"seeds{j}", o, rays, observe_code, lib_versions, cache, log, seed=seed)
    train, held = split_views(len(ds.views), suite.spec["heldout_fraction"],
                              derived_seed(suite.spec["seed"], entry.name, "seeds", j, "split"))
    tasks = []
    for name, (method_config, method, code) in _stage_methods(suite, "seeds", methods).items():
        ident = _task_identity(suite, context, name, method, len(train))
        tasks.append(_task(suite, context, name, method_config, method, code, ident, "seeds", len(train), j,
                           train, held, label="seeds"))
    return tasks


def _configured_methods(suite) -> dict[str, tuple[dict, object, str]]:
    """Per method name of the suite: its configuration (``{"kind", "kwargs"}``), an instance and its code
    identity (:func:`method_code`)."""
    from omnibench.methods import METHODS
    from omnibench.methods.base import build_method

    out = {}
    for name in suite.methods:
        method_config = suite.method_specs.get(name, {"kind": name, "kwargs": {}})
        cls = METHODS.get(method_config["kind"])
        method = build_method(cls, {"kind": method_config["kind"], **method_config["kwargs"]})
        out[name] = (method_config, method, method_code(method))
    return out


def _cached_observations(suite, d: dict, oi, o: dict, observe_code: str, cache: Cache, log, seed: int | None = None):
    """``(key, observations, their RMS distance to the truth)`` of dataset ``d`` in observation mode ``o``.

    ``seed``: the noise seed (default: from the suite seed, the rig, the repetition and ``oi``, the index of
    the mode); the key holds it, the mode and its sigma.
    """
    entry, rep, ds = d["entry"], d["rep"], d["dataset"]
    obs_seed = derived_seed(suite.spec["seed"], entry.name, rep, "noise", oi) if seed is None else seed
    obs_key = key("obs", OBSERVE_VERSION, observe_code, d["key"], o, obs_seed)
    cached = cache.get_pickle("observations", obs_key)
    if cached is None:
        t0 = time.perf_counter()
        obs = observe(ds, o["mode"], o["sigma_px"], seed=obs_seed)
        cached = (obs, observation_rmse_px(obs, ds))
        cache.put_pickle("observations", obs_key, cached)
        if o["mode"] == "images":
            log(f"[{entry.name} rep {rep}] detected corners in {len(obs.views)}/{len(ds.views)} views "
                f"in {time.perf_counter() - t0:.1f} s")
    obs, obs_rmse = cached
    if "images" in obs.priors:  # cached observations may come from a copy of this dataset elsewhere
        obs.priors = {**obs.priors, **image_priors(ds, o["mode"])}
    return obs_key, obs, obs_rmse


def _observed(suite, d: dict, oi, o: dict, rays, observe_code: str, lib_versions: dict, cache: Cache, log,
              seed: int | None = None) -> dict:
    """The context of dataset ``d``'s tasks in observation mode ``o``: its observations (cached,
    :func:`_cached_observations`; ``oi`` and ``seed`` as there) with their key and RMS distance to the truth,
    the dataset, the true rays and the library versions."""
    obs_key, obs, obs_rmse = _cached_observations(suite, d, oi, o, observe_code, cache, log, seed=seed)
    return {"dataset": d, "obs_index": oi, "obs_mode": o, "obs_key": obs_key, "obs": obs, "obs_rmse": obs_rmse,
            "rays": rays, "lib_versions": lib_versions}


def _task_identity(suite, context: dict, name: str, method, n_train: int) -> dict:
    """The columns that say which run a row is (its main split; the splits overwrite theirs), in ``context``
    (:func:`_observed`)."""
    d, o, obs, obs_rmse, rays = (context[k] for k in ("dataset", "obs_mode", "obs", "obs_rmse", "rays"))
    entry, ds = d["entry"], d["dataset"]
    sweep = entry.sweep or {}
    return {
        "suite": suite.name, "rig": entry.name, "rig_kind": entry.kind,
        "central": entry.central, "method": name, "model": method.model,
        "obs_mode": o["mode"], "sigma_px": o["sigma_px"], "repetition": d["rep"],
        "seed": suite.spec["seed"], "dataset_seed": d["seed"], "views": len(ds.views),
        "target_kind": ds.target.get("kind", "chessboard"),
        "views_dropped": len(obs.dropped), "obs_rmse_px": obs_rmse,
        "rig_fov_deg": rays["fov_deg"] if rays else np.nan,
        "image_w": ds.image_size[0], "image_h": ds.image_size[1],
        "sweep": sweep.get("name", ""), "sweep_field": sweep.get("field", ""),
        "sweep_value": json.dumps(sweep.get("value")) if sweep else "",
        "method_solver": method.solver, "method_criterion": method.criterion,
        "split": "main", "cv_train_views": n_train, "cv_subset": 0,
    }


def _method_tasks(suite, context: dict, name: str, method_config: dict, method, code: str, ident: dict,
                  train: list[int], held: list[int]) -> list[dict]:
    """The tasks of one method on one dataset's observations: the main split and the cross-validation.

    The main split's rows carry the predicted uncertainty on a 16 px grid (payload ``uncertainty``), the
    per-pixel maps and, where the suite asks, the halves' projection difference.
    """
    s = suite.spec
    d = context["dataset"]
    entry, rep, ds = d["entry"], d["rep"], d["dataset"]
    diff_here = s["projection_diff"] and (not s["projection_diff_rigs"] or entry.name in s["projection_diff_rigs"])
    tasks = []
    for split, k, j, train_ids, held_ids in _splits(suite, name, method, entry, rep, len(ds.views), train, held):
        main = split == "main"
        tasks.append(_task(suite, context, name, method_config, method, code, ident, split, k, j, train_ids,
                           held_ids, uncertainty=MAIN_UNCERTAINTY if main else None, maps=main,
                           diff=main and diff_here, label=f"cv {k} views #{j}" if split == "crossval" else ""))
    return tasks


#: the main split's predicted uncertainty: its map on this grid, no training poses in the row
MAIN_UNCERTAINTY = {"grid_step": 16, "poses": False}


def _task(suite, context: dict, name: str, method_config: dict, method, code: str, ident: dict, split: str,
          k: int, j: int, train_ids: list[int], held_ids: list[int], *, uncertainty: dict | None = None,
          maps: bool = False, diff: bool = False, label: str = "") -> dict:
    """One calibration task: ``method`` on ``train_ids`` of the context's observations, validated on
    ``held_ids``; its row is ``ident`` with ``split``, ``cv_train_views`` ``k`` and ``cv_subset`` ``j``.

    The calibration's cache key holds everything that changes the row: the observations' key, the split,
    the method (configuration, version, code), the libraries and the payload's options (maps, diff,
    uncertainty).
    """
    d, oi, o, obs = context["dataset"], context["obs_index"], context["obs_mode"], context["obs"]
    entry, rep, ds = d["entry"], d["rep"], d["dataset"]
    stage = d.get("stage", "main")  # the dataset's: "main" (a repetition) or "seeds"
    where = f"rep {rep}" if stage == "main" else f"seed {d['k']}"
    # a prior can be missing or present and unusable (jeng-tsai on a paraboloid), or a peer not installed
    skip = method.skip(obs.priors)
    return {
        "task_id": (key("task", suite.name, entry.name, rep, oi, name, split, k, j) if stage == "main"
                    else key("task", suite.name, entry.name, stage, d["k"], oi, name, split, k, j)),
        "ident": {**ident, "split": split, "cv_train_views": k, "cv_subset": j,
                  "train_view_ids": json.dumps([int(i) for i in train_ids])},
        "calib_key": key("calib", RUNNER_VERSION, context["obs_key"], train_ids, held_ids, name, method_config,
                         method.version, code, context["lib_versions"], diff, maps, uncertainty),
        "skip": skip or None,
        "payload": {"method": method_config["kind"], "method_kwargs": method_config["kwargs"],
                    "train": obs.subset(train_ids), "heldout": obs.subset(held_ids),
                    "equivalent": ds.equivalent, "rays": context["rays"], "maps": maps,
                    "noise_px": context["obs_rmse"], "diff": diff, "uncertainty": uncertainty},
        "label": f"[{entry.name} {where}] {o['mode']} sigma={o['sigma_px']} {name}" + (f" {label}" if label else ""),
    }


#: training corners per calibration above which the suite is warned about time and memory (the issue that
#: set it: 500 views of 54 corners, 27000 corners, timed out in two methods at 1.6 GB within 120 s)
LARGE_TRAINING_CORNERS = 10_000


def _warn_large(tasks: list[dict], suite, log) -> None:
    sizes = [sum(len(v) for v in t["payload"]["train"].views) for t in tasks if not t["skip"]]
    if sizes and max(sizes) > LARGE_TRAINING_CORNERS:
        log(f"warning: calibrations of up to {max(sizes)} training corners (over {LARGE_TRAINING_CORNERS}): "
            f"some methods (OpenCV's omnidir, mrcal, the bundle adjustments' dense steps) need minutes and GBs "
            f"at this size and may not finish within timeout_s = {suite.spec['timeout_s']:g} s of CPU time; "
            "measure first with `omnibench perf --views N`, or use fewer views")


def _splits(suite, name: str, method, entry, rep: int, n: int, train: list[int], held: list[int]):
    """``(split, k, subset, train, held)``: the main split, then the cross-validation stages.

    Stage k calibrates on k of the n views (``subsets`` random draws; one at
    k = n, with nothing to validate on) and validates on the other n - k. The
    single-image stage (k = 1, for methods whose ``min_views`` allows it)
    calibrates on every view in turn instead of random draws.
    """
    yield "main", len(train), 0, train, held
    cv = suite.spec["crossval"]
    if (not cv["enabled"] or (cv["rigs"] and entry.name not in cv["rigs"])
            or (cv["methods"] and name not in cv["methods"])):
        return
    lo = max(cv["min_views"] or method.min_views, 1)
    for k in range(n, lo - 1, -1):
        if k == 1:  # single-image calibration (Gasparini et al. Fig. 4c): every view once, in order
            for j in range(n):
                yield "crossval", 1, j, [j], [i for i in range(n) if i != j]
            continue
        for j in range(1 if k == n else cv["subsets"]):
            perm = np.random.default_rng(derived_seed(suite.spec["seed"], entry.name, rep, "cv", k, j)).permutation(n)
            yield "crossval", k, j, sorted(perm[:k].tolist()), sorted(perm[k:].tolist())


def _true_rays(entry, ds) -> dict | None:
    """The rig's true rays and bearings on a 16 px grid (:func:`~omnibench.renderers.truth.ray_grid`; None for
    real images), with ``"depths_m"``: the suite's board distances, ``[min, median, max]`` over the dataset's
    views of ``|t|`` of ``T_rig_target`` (m; ``[1.0]`` without poses), the median also as ``"depth_m"``."""
    from omnibench.renderers.truth import ray_grid

    if entry.rig is None:
        return None
    depths = [float(np.linalg.norm(v.T_rig_target[:3, 3])) for v in ds.views if v.T_rig_target is not None]
    rays = ray_grid(entry.rig, step=16, depth_m=float(np.median(depths)) if depths else 1.0)
    rays["depths_m"] = [float(np.min(depths)), rays["depth_m"], float(np.max(depths))] if depths else [1.0]
    axis = rays["v"].mean(axis=0)
    axis /= np.linalg.norm(axis)
    # full field of view: twice the largest angle of a true ray from the mean direction
    rays["fov_deg"] = 2 * float(np.degrees(np.arccos(np.clip(rays["v"] @ axis, -1, 1)).max()))
    return rays


def _row_from_outcome(outcome) -> dict:
    if outcome.status == "ok":
        return {**outcome.value, "cpu_s": outcome.cpu_seconds}
    status = "timeout" if outcome.status == "timeout" else "failed"
    reason = outcome.reason if outcome.status != "error" else f"error outside the method: {outcome.reason}"
    return {"status": status, "reason": reason, "time_s": outcome.seconds, "cpu_s": outcome.cpu_seconds,
            "failure_stage": "timeout" if outcome.status == "timeout" else "error"}


def failure_stage(result: dict) -> str:
    """The row's ``failure_stage`` (:data:`omnibench.errors.FAILURE_STAGES`; "" for an ok row): the one the
    task set (evaluate: the method's exception, "data", "sanity"; the runner: "timeout", "error"), else
    from the status ("skipped", "timeout", "error"; a failed row without one: "optimisation", the
    exception's default)."""
    if result.get("status") == "ok":
        return ""
    if result.get("failure_stage"):
        return result["failure_stage"]
    return {"skipped": "skipped", "timeout": "timeout", "error": "error"}.get(result.get("status"), "optimisation")


def check_run_folder(out_dir: Path, suite, resume: bool) -> None:
    """``out_dir`` can take this run: a folder (made if missing) we may write; with ``resume``, of this suite.

    ConfigError otherwise, with what to do. A resumed folder must have been made
    by the same suite file (its sha256), or its finished tasks would be kept
    under a suite they do not belong to.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a folder; choose another --out")
    cannot = _cannot_write(out_dir)
    if cannot:
        raise ConfigError(f"--out {out_dir}: cannot write there ({cannot})")
    made_by = out_dir / "suite.toml"
    if resume and made_by.is_file():
        old = hashlib.sha256(made_by.read_bytes()).hexdigest()
        if old != suite.sha256:
            raise ConfigError(
                f"--resume {out_dir}: the folder was made by another suite file (sha256 {old[:12]}, this one "
                f"{suite.sha256[:12]}); its finished tasks would not match. Run into a new folder, or without "
                "--resume to start this folder over")


def usable_cache_root(root: Path | None, log) -> Path | None:
    """``root`` when the cache can be written there; else None, with a warning (the run goes on without it)."""
    cannot = _cannot_write(root) if root is not None else None
    if cannot:
        log(f"warning: the cache folder {root} cannot be written ({cannot}): running without the cache")
        return None
    return root


def _cannot_write(folder: Path) -> str | None:
    """Why no file can be made in ``folder`` (made if missing), or None."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.NamedTemporaryFile(dir=folder, prefix=".omnibench-probe-", delete=True).close()
        return None
    except OSError as e:
        return str(e.strerror or e)


def run_suite(suite, out_dir, *, quiet: bool = False, jobs: int | None = None, executor: str = "local",
              scheduler: str | None = None, cache_dir=None, use_cache: bool = True, resume: bool = False,
              cache_calibrations: bool = True):
    """Run every task of ``suite``; returns the results table (pandas).

    ``use_cache`` False: neither read nor write the cache; ``cache_calibrations``
    False: renders and observations come from the cache, calibrations are all
    run (``omnibench check`` and ``baseline``: the code under test must run).
    """
    out_dir = Path(out_dir)
    tasks_dir = _open_run_folder(out_dir, suite, resume)
    log = _Log(out_dir / "run.log", quiet)
    root = (Path(cache_dir) if cache_dir else default_cache_dir()) if use_cache else None
    cache = Cache(usable_cache_root(root, log), off=() if cache_calibrations else ("calibrations",), warn=log)
    t_start = time.perf_counter()
    log(f"suite {suite.name} ({suite.path}), sha256 {suite.sha256[:12]}, cache {cache.root or 'off'}")
    atomic_write_bytes(out_dir / "suite.toml", suite.text.encode())  # the report shows what ran
    run = {"suite": suite, "env": environment(), "tasks_dir": tasks_dir, "cache": cache, "log": log}
    stats = {}
    ex = None
    try:
        ex = make_executor(executor, jobs, scheduler, log)  # before rendering: an unreachable scheduler fails now
        datasets = prepare_datasets(suite, out_dir, cache, log)
        stats["datasets_s"] = time.perf_counter() - t_start
        tasks = plan_tasks(suite, datasets, cache, log)
        stats["planned_s"] = time.perf_counter() - t_start
        rows, todo = _rows_known_without_running(run, tasks, resume)
        stats["calibrations_s"] = _run_calibrations(run, ex, todo, rows, quiet)
        stats["calibrations_run"] = len(todo)
        return _write_table(run, out_dir, tasks, rows, stats, t_start)
    finally:
        if ex is not None:
            ex.close()
        log.close()


def _open_run_folder(out_dir: Path, suite, resume: bool) -> Path:
    """Check ``out_dir`` (:func:`check_run_folder`) and return its ``tasks/`` folder, emptied unless resuming."""
    check_run_folder(out_dir, suite, resume)
    tasks_dir = out_dir / "tasks"
    if tasks_dir.exists() and not resume:
        shutil.rmtree(tasks_dir)  # the folder's own task files (check_run_folder: it is a run folder)
    tasks_dir.mkdir(exist_ok=True)
    return tasks_dir


def _rows_known_without_running(run: dict, tasks: list[dict], resume: bool) -> tuple[dict[str, dict], list[dict]]:
    """Rows by task id of the tasks already done (``resume``), skipped or cached; and the tasks to run."""
    rows: dict[str, dict] = {}
    todo = []
    for t in tasks:
        done = run["tasks_dir"] / f"{t['task_id']}.json"
        if resume and done.is_file():
            rows[t["task_id"]] = json.loads(done.read_text())
            continue
        if t["skip"]:
            result = {"status": "skipped", "reason": t["skip"]}
        else:
            result = run["cache"].get_pickle("calibrations", t["calib_key"])
            if result is None:
                todo.append(t)
                continue
            result = {**result, "from_cache": True}
        rows[t["task_id"]] = _finish(t, result, run["env"], run["suite"], run["tasks_dir"])
    if resume and rows:
        run["log"](f"resume: {len(rows)} of {len(tasks)} tasks already done or cached")
    return rows, todo


def _run_calibrations(run: dict, ex, todo: list[dict], rows: dict[str, dict], quiet: bool) -> float:
    """Run the tasks ``todo`` on the executor, each row into ``rows`` as it finishes; the seconds taken."""
    from tqdm import tqdm

    suite, cache, log = run["suite"], run["cache"], run["log"]
    failures = 0
    # a progress bar only on a terminal: in a log file its redraws are noise (the task lines remain)
    bar = tqdm(total=len(todo), disable=quiet or not todo or not sys.stderr.isatty(), file=sys.stderr,
               unit="task", desc=f"{suite.name}: calibrations")
    log.bar = bar
    try:
        t_cal = time.perf_counter()
        for i, outcome in ex.map(run_task, [t["payload"] for t in todo], suite.spec["timeout_s"],
                                 suite.spec["wall_timeout_s"] or None):
            t = todo[i]
            result = {**_row_from_outcome(outcome), "from_cache": False}
            if result["status"] in ("ok", "failed") and outcome.status == "ok":
                cache.put_pickle("calibrations", t["calib_key"], result)  # deterministic outcomes only
            rows[t["task_id"]] = row = _finish(t, result, run["env"], suite, run["tasks_dir"])
            failures += row["status"] != "ok"
            bar.update(1)
            bar.set_postfix(failed=failures)
            log(f"{t['label']}: {_outcome_line(row)}")
        seconds = time.perf_counter() - t_cal
        raise_if_interrupted()  # a Ctrl-C during the last task: the run stops here too (resume goes on)
        return seconds
    finally:
        bar.close()
        log.bar = None


def _outcome_line(row: dict) -> str:
    """The log's account of one finished task."""
    if row["status"] == "ok":
        return f"ok train {row['rmse_train_px']:.3g} px, held-out {row['rmse_heldout_px']:.3g} px"
    return f"{row['status']}: {row['reason']}"


def _write_table(run: dict, out_dir: Path, tasks: list[dict], rows: dict[str, dict], stats: dict, t_start: float):
    """The results table, in task order, written to ``out_dir`` (and the unwarping step where asked)."""
    import pandas as pd

    suite, cache, log = run["suite"], run["cache"], run["log"]
    df = pd.DataFrame([rows[t["task_id"]] for t in tasks])
    stats["wall_s"] = time.perf_counter() - t_start
    stats["cache_hits"], stats["cache_misses"] = dict(cache.hits), dict(cache.misses)
    df.attrs.update(stats)
    write_results(df, out_dir)
    if suite.spec.get("unwarp", {}).get("rig"):  # Jeng and Tsai's Figs. 12-13 from the rows just written
        from .unwarp_step import run_unwarp

        run_unwarp(suite, df, out_dir, log)
    if "split" in df.columns and (df["split"] == "montecarlo").any():  # the Monte-Carlo stage's summary
        from .montecarlo_step import run_montecarlo

        run_montecarlo(suite, df, out_dir, log)
    if suite.spec.get("detectors", {}).get("enabled"):  # issue 16: the detector benchmark on its own renders
        from .detectors_step import run_detectors

        run_detectors(suite, out_dir, log)
    log(f"done: {len(df)} rows, {stats['calibrations_run']} calibrations run, wall {stats['wall_s']:.1f} s; "
        f"cache hits {cache.hits}, misses {cache.misses}")
    return df


def _finish(task: dict, result: dict, env: dict, suite, tasks_dir: Path) -> dict:
    row = {"task_id": task["task_id"], **task["ident"], **result, "failure_stage": failure_stage(result), **env,
           "suite_sha256": suite.sha256}
    atomic_write_bytes(tasks_dir / f"{task['task_id']}.json", json.dumps(row, default=_json_default).encode())
    return row


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.bool_):
        return bool(x)
    return str(x)


def write_results(df, out_dir: Path) -> None:
    for name, writer in (("results.parquet", lambda p: df.to_parquet(p, index=False)),
                         ("results.csv", lambda p: df.to_csv(p, index=False))):
        tmp = out_dir / (name + ".tmp")
        writer(tmp)
        os.replace(tmp, out_dir / name)
