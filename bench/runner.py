"""The suite runner: datasets, observations, calibration tasks, one results row each.

Phases (each cached, see :mod:`omnibench.bench.cache`):

1. datasets: per rig and repetition, render (or reuse) a dataset folder,
   linked from ``OUT/datasets/<rig>-rep<k>``;
2. observations: per dataset and observation mode (detection runs here);
3. calibration tasks: per dataset x mode x method, in forked children with the
   suite's time limit (``local`` executor, ``--jobs N``; or ``dask``). A task
   calibrates on the training views and evaluates (:func:`evaluate`).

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
import time
import traceback
from pathlib import Path

import numpy as np

from omnibench import __version__
from omnibench.dataset import load_dataset
from omnibench.errors import CalibrationFailed
from omnibench.observe import observe
from omnibench.reports.metrics import (
    observation_rmse_px,
    parameter_errors,
    projection_diff,
    percentile,
    ray_angle_errors,
    reprojection_errors,
    rmse_px,
)

from .cache import Cache, atomic_write_bytes, default_cache_dir, key
from .executors import make_executor

#: bump when the meaning of a results row or of a rendered dataset changes
RUNNER_VERSION = "3"
RENDER_VERSION = "4"  # 3: the rim ring (dataset.json rim_ring); 4: its image ring.png beside images/
OBSERVE_VERSION = "4"  # 3: Observations.rim_ring; 4: the planar_target / 3d_target priors
TIMING_COLUMNS = ("time_s", "from_cache")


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


def split_views(n: int, heldout_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Training and held-out view indices (a seeded permutation)."""
    perm = np.random.default_rng(seed).permutation(n)
    k = int(round(heldout_fraction * n))
    return sorted(perm[k:].tolist()), sorted(perm[:k].tolist())


def evaluate(method, train_obs, heldout_obs, equivalent: dict, rays: dict | None = None,
             maps: bool = False, diff: bool = False) -> dict:
    """Calibrate on ``train_obs``; metrics of the training and held-out views.

    ``rays``: the rig's true bearings on a pixel grid (``renderers/truth.py``)
    for the ray-angle metrics; None for real images. ``maps`` adds the
    per-pixel ray-angle map and the held-out residual vectors (for the
    report's figures). ``diff`` adds the projection difference of two
    calibrations from disjoint halves of the training views.

    ``status`` is ``ok``, ``failed`` (the method raised CalibrationFailed: a
    result, with its reason) or ``error`` (anything else: a bug, with the
    exception).
    """
    row = {"status": "ok", "reason": "", "views_train": len(train_obs.views), "views_heldout": len(heldout_obs.views)}
    if len(train_obs.views) < method.min_views:
        return {**row, "status": "failed", "reason": f"{len(train_obs.views)} training views, method needs {method.min_views}"}
    t0 = time.perf_counter()
    try:
        cal = method.calibrate(train_obs)
    except CalibrationFailed as e:
        return {**row, "status": "failed", "reason": e.reason, "time_s": time.perf_counter() - t0}
    except Exception as e:  # noqa: BLE001  (recorded, the suite goes on)
        return {**row, "status": "error", "reason": f"{type(e).__name__}: {e}", "time_s": time.perf_counter() - t0,
                "traceback": traceback.format_exc(limit=5)}
    row["time_s"] = time.perf_counter() - t0
    row["views_used"] = len(cal.views_used)
    used = [v for v in train_obs.views if v.view in cal.T_cam_target]
    e_train, _ = reprojection_errors(cal, used, cal.T_cam_target)
    row["rmse_train_px"] = rmse_px(e_train)
    poses, pose_failures = {}, []
    for v in heldout_obs.views:
        try:
            poses[v.view] = cal.solve_pose(v)
        except CalibrationFailed as e:
            pose_failures.append(f"view {v.view}: {e.reason}")
    posed = [v for v in heldout_obs.views if v.view in poses]
    e_held, n_invalid = reprojection_errors(cal, posed, poses)
    row["rmse_heldout_px"] = rmse_px(e_held)
    row["heldout_median_px"] = percentile(e_held, 50)
    row["heldout_p95_px"] = percentile(e_held, 95)
    per_view, k = [], 0
    for v in posed:
        per_view.append(rmse_px(e_held[k:k + len(v)]))
        k += len(v)
    row["heldout_view_rmse_px"] = json.dumps(per_view)
    if maps:
        res = []
        for v in posed:
            q_hat, valid = cal.project_view(poses[v.view], v.object_points)
            d = np.where(valid[:, None], q_hat - v.image_points, np.nan)
            res += [[round(float(a), 2), round(float(b), 2), round(float(c), 5), round(float(e), 5)]
                    for (a, b), (c, e) in zip(v.image_points, d)]
        row["heldout_residuals"] = json.dumps(res)
    if rays is not None:
        ra = ray_angle_errors(cal, rays["q"], rays["v"], per_pixel=maps)
        if maps:
            ang = ra.pop("angles_deg")
            row["ray_angle_map"] = json.dumps({"u": rays["q"][:, 0].tolist(), "v": rays["q"][:, 1].tolist(),
                                               "deg": [None if not np.isfinite(a) else round(float(a), 5) for a in ang]})
        row.update(ra)
    n_held = sum(len(v) for v in heldout_obs.views)
    row["heldout_invalid_frac"] = (n_invalid + sum(len(v) for v in heldout_obs.views if v.view not in poses)) / max(n_held, 1)
    if pose_failures:
        row["reason"] = "; ".join(pose_failures)
    row.update(parameter_errors(cal.model, cal.params, equivalent))
    row["params"] = json.dumps(cal.params)
    if len(cal.params) <= 16:  # one column per parameter; generic models (splined) only in "params"
        for k, val in cal.params.items():
            row[f"p_{k}"] = val
    row["info"] = json.dumps(cal.info, default=str)
    if diff:
        row.update(_halves_diff(method, train_obs, rays, maps))
    return row


def _halves_diff(method, train_obs, rays, maps: bool = False) -> dict:
    """Projection difference between calibrations on the even and the odd training views.

    ``maps`` adds the per-pixel difference (``projection_diff_map``: ``u``,
    ``v``, ``px``) for the report's heat maps.
    """
    ids = train_obs.view_ids
    halves = [train_obs.subset(ids[0::2]), train_obs.subset(ids[1::2])]
    if min(len(h.views) for h in halves) < method.min_views:
        return {"projection_diff_px": float("nan"), "diff_note": "too few views for two halves"}
    try:
        cal_a, cal_b = (method.calibrate(h) for h in halves)
    except CalibrationFailed as e:
        return {"projection_diff_px": float("nan"), "diff_note": f"a half failed: {e.reason}"}
    if rays is not None:
        q = rays["q"]
    else:
        w, h = train_obs.image_size
        q = np.stack(np.meshgrid(np.arange(8, w, 16.0), np.arange(8, h, 16.0)), -1).reshape(-1, 2)
    d = projection_diff(cal_a, cal_b, q)
    px = d.pop("diff_px")
    if maps:
        d["projection_diff_map"] = json.dumps({"u": q[:, 0].tolist(), "v": q[:, 1].tolist(),
                                               "px": [None if not np.isfinite(x) else round(float(x), 5) for x in px]})
    return d


def run_task(payload: dict) -> dict:
    """One calibration task (module-level so that executors can ship it)."""
    from omnibench.methods import METHODS
    from omnibench.methods.base import build_method

    cls = METHODS.get(payload["method"])
    kwargs = payload.get("method_kwargs", {})
    method = build_method(cls, {"kind": payload["method"], **kwargs})
    return evaluate(method, payload["train"], payload["heldout"], payload["equivalent"], payload.get("rays"),
                    payload.get("maps", False), payload.get("diff", False))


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


def _dataset_key(entry, target, s, pose, seed, images) -> str:
    import importlib.metadata as md

    try:
        mitsuba_version = md.version("mitsuba")
    except md.PackageNotFoundError:
        mitsuba_version = "absent"
    return key("dataset", RENDER_VERSION, __version__, mitsuba_version, entry.rig.to_dict(), target.spec,
               pose, s["views"], s["spp"], seed, images, s["render"])


def prepare_datasets(suite, out_dir: Path, cache: Cache, log) -> list[dict]:
    """Render or reuse every dataset of the suite; ``[{entry, rep, dataset, key}]``."""
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.targets import load_target

    s = suite.spec
    need_images = {e.name: any(o["mode"] == "images" for o in (e.observations or suite.observations))
                   for e in suite.rigs}
    out = []
    for entry in suite.rigs:
        for rep in range(s["repetitions"]):
            link = out_dir / "datasets" / f"{entry.name}-rep{rep}"
            if entry.dataset is not None:  # an existing folder (real images), used as it is
                ds = load_dataset(entry.dataset)
                digest = hashlib.sha256((Path(entry.dataset) / "dataset.json").read_bytes()).hexdigest()
                out.append({"entry": entry, "rep": rep, "dataset": ds, "key": key("given", digest), "seed": None})
                continue
            seed = derived_seed(s["seed"], entry.name, rep, "dataset")
            target = load_target(entry.target or suite.target)
            k = _dataset_key(entry, target, s, suite.pose, seed, need_images[entry.name])
            folder = cache.dataset_dir(k) or (out_dir / "datasets" / f"{entry.name}-rep{rep}")
            if (folder / "dataset.json").is_file():
                cache.hits["datasets"] += 1
            else:
                cache.misses["datasets"] += 1
                t0 = time.perf_counter()
                render_dataset(entry.rig, target, s["views"], seed, folder, spp=s["spp"],
                               images=need_images[entry.name], pose=suite.pose, realism=s["render"])
                log(f"[{entry.name} rep {rep}] rendered {s['views']} views in {time.perf_counter() - t0:.1f} s")
            if folder != link:
                link.parent.mkdir(parents=True, exist_ok=True)
                if link.is_symlink() or link.exists():
                    link.unlink() if link.is_symlink() else shutil.rmtree(link)
                link.symlink_to(folder.resolve(), target_is_directory=True)
            out.append({"entry": entry, "rep": rep, "dataset": load_dataset(folder), "key": k, "seed": seed})
    return out


def plan_tasks(suite, datasets: list[dict], cache: Cache, log) -> list[dict]:
    """Observations (cached) and one task per dataset x observation mode x method."""
    from omnibench.methods import METHODS
    from omnibench.methods.base import build_method

    s = suite.spec
    env = environment()
    lib_versions = {k: env[k] for k in ("omnibench_version", "numpy_version", "scipy_version", "opencv_version")}
    tasks = []
    unavailable: dict[str, str | None] = {}
    for d in datasets:
        entry, rep, ds = d["entry"], d["rep"], d["dataset"]
        rays = _true_rays(entry, ds)
        train, held = split_views(len(ds.views), s["heldout_fraction"], derived_seed(s["seed"], entry.name, rep, "split"))
        diff_here = s["projection_diff"] and (not s["projection_diff_rigs"] or entry.name in s["projection_diff_rigs"])
        for oi, o in enumerate(entry.observations or suite.observations):
            obs_seed = derived_seed(s["seed"], entry.name, rep, "noise", oi)
            ok_ = key("obs", OBSERVE_VERSION, d["key"], o, obs_seed)
            cached = cache.get_pickle("observations", ok_)
            if cached is None:
                t0 = time.perf_counter()
                obs = observe(ds, o["mode"], o["sigma_px"], seed=obs_seed)
                cached = (obs, observation_rmse_px(obs, ds))
                cache.put_pickle("observations", ok_, cached)
                if o["mode"] == "images":
                    log(f"[{entry.name} rep {rep}] detected corners in {len(obs.views)}/{len(ds.views)} views "
                        f"in {time.perf_counter() - t0:.1f} s")
            obs, obs_rmse = cached
            for name in suite.methods:
                mspec = suite.method_specs.get(name, {"kind": name, "kwargs": {}})
                cls = METHODS.get(mspec["kind"])
                inst = build_method(cls, {"kind": mspec["kind"], **mspec["kwargs"]})
                model = inst.model
                sweep = entry.sweep or {}
                ident = {
                    "suite": suite.name, "rig": entry.name, "rig_kind": entry.kind,
                    "central": entry.central, "method": name, "model": model,
                    "obs_mode": o["mode"], "sigma_px": o["sigma_px"], "repetition": rep,
                    "seed": s["seed"], "dataset_seed": d["seed"], "views": len(ds.views),
                    "target_kind": ds.target.get("kind", "chessboard"),
                    "views_dropped": len(obs.dropped), "obs_rmse_px": obs_rmse,
                    "rig_fov_deg": rays["fov_deg"] if rays else np.nan,
                    "image_w": ds.image_size[0], "image_h": ds.image_size[1],
                    "sweep": sweep.get("name", ""), "sweep_field": sweep.get("field", ""),
                    "sweep_value": json.dumps(sweep.get("value")) if sweep else "",
                    "method_solver": getattr(cls, "solver", ""), "method_criterion": getattr(cls, "criterion", ""),
                    "split": "main", "cv_train_views": len(train), "cv_subset": 0,
                }
                missing = [n for n in getattr(cls, "needs", ()) if n not in obs.priors]
                # a prior can be present and still unusable (jeng-tsai on a paraboloid): the method says why
                unusable = None if missing or not hasattr(cls, "priors_unusable") else cls.priors_unusable(obs.priors)
                if mspec["kind"] not in unavailable:  # e.g. mrcal not installed: asked once per method
                    unavailable[mspec["kind"]] = cls.unavailable() if hasattr(cls, "unavailable") else None
                absent = unavailable[mspec["kind"]]
                for split, k, j, tr, he in _splits(suite, name, inst, entry, rep, len(ds.views), train, held):
                    tasks.append({
                        "task_id": key("task", suite.name, entry.name, rep, oi, name, split, k, j),
                        "ident": {**ident, "split": split, "cv_train_views": k, "cv_subset": j,
                                  "train_view_ids": json.dumps([int(i) for i in tr])},
                        "calib_key": key("calib", RUNNER_VERSION, ok_, tr, he, name, mspec, getattr(cls, "version", "1"),
                                         lib_versions, diff_here and split == "main"),
                        "skip": (f"needs {', '.join(missing)}, which this rig or target cannot supply" if missing
                                 else unusable or absent or None),
                        "payload": {"method": mspec["kind"], "method_kwargs": mspec["kwargs"],
                                    "train": obs.subset(tr), "heldout": obs.subset(he),
                                    "equivalent": ds.equivalent, "rays": rays, "maps": split == "main",
                                    "diff": split == "main" and diff_here},
                        "label": f"[{entry.name} rep {rep}] {o['mode']} sigma={o['sigma_px']} {name}"
                                 + (f" cv {k} views #{j}" if split == "crossval" else ""),
                    })
    return tasks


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
    lo = max(cv["min_views"] or getattr(method, "min_views", 1), 1)
    for k in range(n, lo - 1, -1):
        if k == 1:  # single-image calibration (Gasparini et al. Fig. 4c): every view once, in order
            for j in range(n):
                yield "crossval", 1, j, [j], [i for i in range(n) if i != j]
            continue
        for j in range(1 if k == n else cv["subsets"]):
            perm = np.random.default_rng(derived_seed(suite.spec["seed"], entry.name, rep, "cv", k, j)).permutation(n)
            yield "crossval", k, j, sorted(perm[:k].tolist()), sorted(perm[k:].tolist())


def _true_rays(entry, ds) -> dict | None:
    """The rig's true bearings on a 16 px grid (None for real images)."""
    from omnibench.renderers.truth import ray_grid

    if entry.rig is None:
        return None
    depths = [float(np.linalg.norm(v.T_rig_target[:3, 3])) for v in ds.views if v.T_rig_target is not None]
    rays = ray_grid(entry.rig, step=16, depth_m=float(np.median(depths)) if depths else 1.0)
    axis = rays["v"].mean(axis=0)
    axis /= np.linalg.norm(axis)
    # full field of view: twice the largest angle of a true ray from the mean direction
    rays["fov_deg"] = 2 * float(np.degrees(np.arccos(np.clip(rays["v"] @ axis, -1, 1)).max()))
    return rays


def _row_from_outcome(outcome) -> dict:
    if outcome.status == "ok":
        return outcome.value
    status = "timeout" if outcome.status == "timeout" else "failed"
    reason = outcome.reason if outcome.status != "error" else f"error outside the method: {outcome.reason}"
    return {"status": status, "reason": reason, "time_s": outcome.seconds}


def run_suite(suite, out_dir, *, quiet: bool = False, jobs: int | None = None, executor: str = "local",
              scheduler: str | None = None, cache_dir=None, use_cache: bool = True, resume: bool = False):
    """Run every task of ``suite``; returns the results table (pandas)."""
    import pandas as pd
    from tqdm import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks_dir = out_dir / "tasks"
    if tasks_dir.exists() and not resume:
        shutil.rmtree(tasks_dir)
    tasks_dir.mkdir(exist_ok=True)
    cache = Cache((Path(cache_dir) if cache_dir else default_cache_dir()) if use_cache else None)
    log = _Log(out_dir / "run.log", quiet)
    t_start = time.perf_counter()
    log(f"suite {suite.name} ({suite.path}), sha256 {suite.sha256[:12]}, cache {cache.root or 'off'}")
    atomic_write_bytes(out_dir / "suite.toml", suite.text.encode())  # the report shows what ran
    env = environment()
    stats = {}
    try:
        datasets = prepare_datasets(suite, out_dir, cache, log)
        stats["datasets_s"] = time.perf_counter() - t_start
        tasks = plan_tasks(suite, datasets, cache, log)
        stats["planned_s"] = time.perf_counter() - t_start
        rows: dict[str, dict] = {}
        todo = []
        for t in tasks:
            done = tasks_dir / f"{t['task_id']}.json"
            if resume and done.is_file():
                rows[t["task_id"]] = json.loads(done.read_text())
                continue
            if t["skip"]:
                result = {"status": "skipped", "reason": t["skip"]}
            else:
                result = cache.get_pickle("calibrations", t["calib_key"])
                if result is None:
                    todo.append(t)
                    continue
                result = {**result, "from_cache": True}
            rows[t["task_id"]] = _finish(t, result, env, suite, tasks_dir)
        if resume and rows:
            log(f"resume: {len(rows)} of {len(tasks)} tasks already done or cached")
        failures = 0
        ex = make_executor(executor, jobs, scheduler)
        bar = tqdm(total=len(todo), disable=quiet or not todo, file=sys.stderr, unit="task",
                   desc=f"{suite.name}: calibrations")
        log.bar = bar
        try:
            t_cal = time.perf_counter()
            for i, outcome in ex.map(run_task, [t["payload"] for t in todo], suite.spec["timeout_s"]):
                t = todo[i]
                result = {**_row_from_outcome(outcome), "from_cache": False}
                if result["status"] in ("ok", "failed") and outcome.status == "ok":
                    cache.put_pickle("calibrations", t["calib_key"], result)  # deterministic outcomes only
                rows[t["task_id"]] = row = _finish(t, result, env, suite, tasks_dir)
                failures += row["status"] != "ok"
                bar.update(1)
                bar.set_postfix(failed=failures)
                msg = row["status"]
                if row["status"] == "ok":
                    msg += f" train {row['rmse_train_px']:.3g} px, held-out {row['rmse_heldout_px']:.3g} px"
                else:
                    msg += f": {str(row['reason'])[:120]}"
                log(f"{t['label']}: {msg}")
            stats["calibrations_s"] = time.perf_counter() - t_cal
        finally:
            bar.close()
            log.bar = None
            ex.close()
        stats["calibrations_run"] = len(todo)
        df = pd.DataFrame([rows[t["task_id"]] for t in tasks])
        stats["wall_s"] = time.perf_counter() - t_start
        stats["cache_hits"], stats["cache_misses"] = dict(cache.hits), dict(cache.misses)
        df.attrs.update(stats)
        write_results(df, out_dir)
        if suite.spec.get("unwarp", {}).get("rig"):  # Jeng and Tsai's Figs. 12-13 from the rows just written
            from .unwarp_step import run_unwarp

            run_unwarp(suite, df, out_dir, log)
        log(f"done: {len(df)} rows, {len(todo)} calibrations run, wall {stats['wall_s']:.1f} s; "
            f"cache hits {cache.hits}, misses {cache.misses}")
        return df
    finally:
        log.close()


def _finish(task: dict, result: dict, env: dict, suite, tasks_dir: Path) -> dict:
    row = {"task_id": task["task_id"], **task["ident"], **result, **env, "suite_sha256": suite.sha256}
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
