"""The ``omnibench`` command line."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from omnibench.errors import ConfigError


def _key_values(pairs: list[str] | None, option: str) -> dict:
    """``KEY=VALUE`` options as a table, each VALUE read as a TOML value (``4``, ``[4, 4]``, ``"aprilgrid"``;
    a bare word is taken as a string)."""
    import tomllib

    table = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{option} {pair!r}: expected KEY=VALUE, e.g. {option} kind=aprilgrid")
        try:
            table[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            table[key.strip()] = value
    return table


def _cmd_render(args) -> int:
    from omnibench.bench.suite import load_rig_file
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.targets import load_target

    if args.views < 1:
        raise ConfigError(f"--views {args.views}: a dataset needs at least one view")
    if args.spp < 1:
        raise ConfigError(f"--spp {args.spp}: at least one sample per pixel")
    if args.sampler == "stratified" and round(args.spp ** 0.5) ** 2 != args.spp:
        raise ConfigError(f"--spp {args.spp}: the stratified sampler needs a square (a sqrt(spp) x sqrt(spp) grid)")
    _, rig = load_rig_file(args.rig)
    target = load_target(_key_values(args.target, "--target"), "--target")
    pose = _key_values(args.pose, "--pose") if args.pose else None  # the pose sampler checks it
    t0 = time.perf_counter()
    out = render_dataset(rig, target, args.views, args.seed, args.out, spp=args.spp,
                         images=not args.no_images, force=args.force, pose=pose, sampler=args.sampler)
    if not args.no_images:
        from omnibench.renderers.contact_sheet import write_contact_sheet

        write_contact_sheet(out)
    print(f"wrote {out} ({args.views} views, {time.perf_counter() - t0:.1f} s)")
    return 0


def _cmd_run(args) -> int:
    from omnibench.bench.runner import run_suite
    from omnibench.bench.suite import load_suite
    from omnibench.reports.report import write_report

    suite = load_suite(args.suite)  # fully validated before anything is written
    t0 = time.perf_counter()
    df = run_suite(suite, args.out, quiet=args.quiet, jobs=args.jobs, executor=args.executor,
                   scheduler=args.scheduler, cache_dir=args.cache, use_cache=not args.no_cache,
                   resume=args.resume)
    report = write_report(args.out, suite_text=suite.text)
    counts = ", ".join(f"{k} {v}" for k, v in df["status"].value_counts().items())
    print(f"{len(df)} runs ({counts}) in {time.perf_counter() - t0:.1f} s")
    print(f"results: {Path(args.out) / 'results.parquet'}")
    print(f"report: {report}")
    return 0


def _run_for_check(args):
    """Run the (restricted) suite for ``baseline`` or ``check``; without --run-dir in a folder removed after."""
    import shutil
    import tempfile

    from omnibench.bench.runner import run_suite
    from omnibench.bench.suite import load_suite, restrict

    suite = restrict(load_suite(args.suite), args.rigs, args.methods)
    run_dir = args.run_dir or tempfile.mkdtemp(prefix=f"omnibench-{suite.name}-")
    try:
        df = run_suite(suite, run_dir, quiet=args.quiet, jobs=args.jobs, executor=args.executor,
                       scheduler=args.scheduler, cache_dir=args.cache, use_cache=not args.no_cache,
                       cache_calibrations=args.cache_calibrations)
    finally:
        if not args.run_dir:
            shutil.rmtree(run_dir, ignore_errors=True)
    return suite, df, (run_dir if args.run_dir else "a temporary folder, removed; --run-dir keeps it")


def _cmd_baseline(args) -> int:
    import io

    from omnibench.bench.baseline import baseline_table
    from omnibench.bench.cache import atomic_write_bytes

    suite, df, run_dir = _run_for_check(args)
    table = baseline_table(df)
    buf = io.BytesIO()
    table.to_parquet(buf, index=False)
    out = Path(args.out)
    atomic_write_bytes(out, buf.getvalue())
    counts = ", ".join(f"{k} {v}" for k, v in table["status"].value_counts().items())
    print(f"baseline of suite {suite.name}: {len(table)} runs ({counts}) -> {out} (run in {run_dir})")
    return 0


def _cmd_check(args) -> int:
    import pandas as pd

    from omnibench.bench.baseline import compare, format_changes, tolerances, version_changes

    base_path = Path(args.baseline)
    if not base_path.is_file():
        raise ConfigError(f"{base_path}: no such baseline (record one with `omnibench baseline`)")
    base = pd.read_parquet(base_path)
    suite, df, run_dir = _run_for_check(args)
    base = base[base["rig"].isin([r.name for r in suite.rigs]) & base["method"].isin(suite.methods)]
    changed = version_changes(df, base)
    if changed:
        print("note: library versions differ from the baseline's (numbers may move for that reason alone): "
              + "; ".join(changed))
    table, fails = compare(df, base, tolerances(suite))
    print(format_changes(table, all_rows=args.all))
    n = table["verdict"].value_counts().to_dict() if len(table) else {}
    print(f"check of suite {suite.name} against {base_path}: {len(base)} runs; "
          + ", ".join(f"{k} {v}" for k, v in sorted(n.items())) + f" (run in {run_dir})")
    better = bool(n.get("better"))
    if fails or (args.strict and (better or n.get("new"))):
        why = "some runs got worse, fail differently or are missing" if fails else \
            "--strict: some runs changed (better or new)"
        print(f"omnibench check: FAILED: {why}", file=sys.stderr)
        return 1
    if better:
        print("omnibench check: passed; some runs got better: re-record the baseline "
              f"(omnibench baseline {args.suite} --out {args.baseline}) to keep the gain")
    return 0


def _cmd_detectors(args) -> int:
    from omnibench.bench.detectors_step import run_detectors
    from omnibench.bench.suite import load_suite
    from omnibench.reports.detectors import write_detectors_report

    suite = load_suite(args.suite)  # fully validated before anything is written
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(out / "detectors.log", "a", buffering=1) as f:
        def log(msg: str) -> None:
            f.write(time.strftime("%H:%M:%S ") + msg + "\n")
            if not args.quiet:
                print(msg, file=sys.stderr, flush=True)

        table = run_detectors(suite, out, log, jobs=args.jobs)
    report = write_detectors_report(out)
    print(f"{len(table)} detector rows in {time.perf_counter() - t0:.1f} s")
    print(f"results: {out / 'detectors.csv'}")
    print(f"report: {report}")
    return 0


def _cmd_perf(args) -> int:
    from omnibench.bench.perf import main as perf_main

    return perf_main(args)


def _cmd_report(args) -> int:
    from omnibench.reports.report import write_report

    if not (Path(args.results) / "results.parquet").is_file():
        raise ConfigError(f"{args.results}: no results.parquet here (write one with `omnibench run SUITE --out "
                          f"{args.results}`)")

    print(f"report: {write_report(args.results, args.out)}")
    return 0


def _cmd_rigs(args) -> int:
    from omnibench.renderers.rigs import RIGS
    from omnibench.spec import describe_fields

    for name, cls in RIGS.items():
        print(f"{name:20s} {cls.description}")
        if args.fields:
            for line in describe_fields(cls.fields):
                print(f"    {line}")
    return 0


def _cmd_methods(args) -> int:
    from omnibench.methods import METHODS

    for name, cls in METHODS.items():
        needs = f" (needs {', '.join(cls.needs)})" if cls.needs else ""
        print(f"{name:22s} {cls.model:16s} {cls.description}{needs}")
    return 0


def _cmd_metrics(args) -> int:
    from omnibench.reports.metrics import METRICS

    for name, m in METRICS.items():
        print(f"{name:22s} [{m.unit}] {m.doc}")
    return 0


def _add_run_options(r) -> None:
    r.add_argument("--quiet", action="store_true", help="no progress bar or lines (the log file is still written)")
    r.add_argument("--jobs", type=int, default=None, help="calibrations at once (local executor; default: all cores)")
    r.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="local forked processes (default) or a Dask distributed cluster")
    r.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://127.0.0.1:8786 (with --executor dask)")
    r.add_argument("--cache", help="cache folder (default $OMNIBENCH_CACHE or ~/.cache/omnibench)")
    r.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")
    r.add_argument("--resume", action="store_true",
                   help="keep the finished tasks of an interrupted run in --out and run only the rest")


def _add_check_options(r) -> None:
    r.add_argument("--run-dir", help="where the run's outputs go (default: a temporary folder)")
    r.add_argument("--rigs", nargs="+", help="only these rigs of the suite")
    r.add_argument("--methods", nargs="+", help="only these methods of the suite")
    r.add_argument("--cache-calibrations", action="store_true",
                   help="take calibrations from the cache too (default: run them: the code under test must run)")
    _add_run_options(r)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="omnibench",
        description="Benchmark omnidirectional camera calibration: render rigs with exact ground truth, "
        "run calibrators on the same images, report against the truth.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    for add in (_add_render_parser, _add_run_parser, _add_baseline_parser, _add_check_parser, _add_perf_parser,
                _add_report_parser, _add_listing_parsers, _add_detectors_parser, _add_room_parsers):
        add(sub)
    return p


def _add_render_parser(sub) -> None:
    r = sub.add_parser("render", help="render a dataset folder (images + exact ground truth) for a rig file",
                       description="Sample board poses covering the rig's field of view, render them with "
                       "Mitsuba and write an omnibench.dataset/1 folder (images/*.png, dataset.json).")
    r.add_argument("rig", help="rig file (TOML with a [rig] table); see `omnibench rigs --fields`")
    r.add_argument("--views", type=int, default=12, help="number of views (default 12)")
    r.add_argument("--seed", type=int, default=0, help="seed of the pose sampler and renderer (default 0)")
    r.add_argument("--out", required=True, help="dataset folder to write")
    r.add_argument("--spp", type=int, default=16, help="samples per pixel (default 16)")
    r.add_argument("--sampler", choices=("independent", "stratified"), default="independent",
                   help="Mitsuba pixel sampler: independent (default) or stratified (a jittered grid, spp a square: "
                        "far less noise at edges)")
    r.add_argument("--no-images", action="store_true", help="ground truth only (for points observations)")
    r.add_argument("--force", action="store_true",
                   help="write into a non-empty folder that holds no omnibench dataset (nothing is deleted)")
    r.add_argument("--target", action="append", metavar="KEY=VALUE",
                   help="a [target] field, repeatable (default: the 9 x 6 chessboard), e.g. --target kind=aprilgrid "
                   "--target tags=[4,4]; values are TOML")
    r.add_argument("--pose", action="append", metavar="KEY=VALUE",
                   help="a [pose] field, repeatable, e.g. --pose partial_share=0.5 (renderers/poses.py)")
    r.set_defaults(func=_cmd_render)


def _add_run_parser(sub) -> None:
    r = sub.add_parser("run", help="run a suite: render, calibrate, evaluate, write results and report",
                       description="Run every rig x method x observation mode x repetition of a suite file; "
                       "write OUT/results.parquet, OUT/results.csv and OUT/report.md.")
    r.add_argument("suite", help="suite file (TOML), e.g. bench/suites/quick.toml")
    r.add_argument("--out", required=True, help="output folder")
    _add_run_options(r)
    r.set_defaults(func=_cmd_run)


def _add_baseline_parser(sub) -> None:
    r = sub.add_parser("baseline", help="run a suite and record its results as a regression baseline",
                       description="Run SUITE (every calibration run anew; renders and observations may "
                       "come from the cache) and write each run's status and checked metrics, with the "
                       "library versions, to --out (Parquet), e.g. results/baselines/quick.parquet.")
    r.add_argument("suite", help="suite file")
    r.add_argument("--out", required=True, help="baseline file to write (.parquet)")
    _add_check_options(r)
    r.set_defaults(func=_cmd_baseline)


def _add_check_parser(sub) -> None:
    r = sub.add_parser("check", help="re-run a suite and fail when a run got worse than its baseline",
                       description="Re-run SUITE (every calibration run anew) and compare each run with "
                       "the baseline: status and failure reason, training and held-out RMSE, ray-angle, "
                       "f, xi, alpha and centre errors, views used, with per-observation-mode tolerances "
                       "(bench/baseline.py; a suite's [check] table overrides them). Exit 1 and print "
                       "what changed, worse and better apart, when any run got worse, fails "
                       "differently or is missing.")
    r.add_argument("suite", help="suite file")
    r.add_argument("--baseline", required=True, help="baseline file (from `omnibench baseline`)")
    r.add_argument("--all", action="store_true", help="print every compared metric, not only the changes")
    r.add_argument("--strict", action="store_true", help="also fail when a run got better or is new "
                   "(to prove that a refactoring changed no number)")
    _add_check_options(r)
    r.set_defaults(func=_cmd_check)


def _add_detectors_parser(sub) -> None:
    r = sub.add_parser("detectors", help="benchmark the corner detectors of a suite's [suite.detectors] stage",
                       description="Render the stage's rigs and targets at every realism level (blur and noise "
                       "sweeps), run every corner detector variant on every image, compare with q_true by ray "
                       "angle from the rig's axis; write OUT/detectors.csv (+ .parquet), OUT/detectors_real.csv "
                       "(the real sets) and OUT/detectors/report.md with its figures. Runs no calibration.")
    r.add_argument("suite", help="suite file with a [suite.detectors] table, e.g. bench/suites/detectors.toml")
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--jobs", type=int, default=None, help="accepted for symmetry with run; the stage runs in one "
                   "process")
    r.add_argument("--quiet", action="store_true", help="no progress lines (OUT/detectors.log is still written)")
    r.set_defaults(func=_cmd_detectors)


def _add_perf_parser(sub) -> None:
    r = sub.add_parser("perf", help="measure render and calibration times, and their growth with views",
                       description="Print, in one run: render time per view per rig, calibration time per "
                       "method on a fixed dataset, and the time ratio when the views double (20 -> 40 -> 80).")
    r.add_argument("--rigs", nargs="*", help="rig files (default: bench/rigs/*.toml)")
    r.add_argument("--methods", nargs="*", help="methods (default: all registered)")
    r.add_argument("--views", type=int, nargs="*", default=[20, 40, 80], help="view counts (default 20 40 80)")
    r.add_argument("--render-views", type=int, default=3, help="views rendered per rig for timing (default 3)")
    r.add_argument("--photometric", action="store_true",
                   help="also time photometric calibration against its corner-based start on rendered images "
                        "(1024x768, 12 views; bench/perf_photometric.py; renders for about a minute)")
    r.add_argument("--out", help="also write the tables as CSV files into this folder")
    r.set_defaults(func=_cmd_perf)


def _add_report_parser(sub) -> None:
    r = sub.add_parser("report", help="write report.md and plots from a results folder",
                       description="Read RESULTS/results.parquet and write report.md and PNG plots.")
    r.add_argument("results", help="folder holding results.parquet")
    r.add_argument("--out", help="where to write (default: the results folder)")
    r.set_defaults(func=_cmd_report)


def _add_listing_parsers(sub) -> None:
    """``rigs``, ``methods``, ``metrics``: the registries, one line per entry."""
    r = sub.add_parser("rigs", help="list rig kinds (name, description)",
                       description="List the registered rig kinds, one line each.")
    r.add_argument("--fields", action="store_true", help="also list each kind's fields with defaults and units")
    r.set_defaults(func=_cmd_rigs)
    r = sub.add_parser("methods", help="list calibration methods (name, model, description)",
                       description="List the registered calibration methods, one line each.")
    r.set_defaults(func=_cmd_methods)
    r = sub.add_parser("metrics", help="list the metrics of a results table with units",
                       description="List every metric column with its unit and definition.")
    r.set_defaults(func=_cmd_metrics)


def _add_room_parsers(sub) -> None:
    """Subcommands that live with their room (each module: ``add_parsers(sub)``); a room not installed has none."""
    import importlib

    for module in ("omnibench.interop.cli",):
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name and module.startswith(e.name):
                continue  # that room is not installed
            raise
        mod.add_parsers(sub)


def main(argv=None) -> int:
    """The command line; errors are one line on stderr, never a traceback.

    Exit status: 0 ok, 1 a check that failed or a file that could not be
    written (disk full, read-only), 2 a configuration error, 130 interrupted.
    """
    import signal

    from omnibench.bench.isolate import INTERRUPTED, on_sigint

    args = build_parser().parse_args(argv)
    INTERRUPTED.clear()
    previous = signal.signal(signal.SIGINT, on_sigint) if _main_thread() else None
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"omnibench: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        resume = ""
        if args.command == "run":
            resume = f"; resume with: omnibench run {args.suite} --out {args.out} --resume"
        print(f"omnibench: interrupted{resume}", file=sys.stderr)
        return 130
    except OSError as e:
        where = f" {e.filename}" if e.filename else ""
        print(f"omnibench: error: cannot write or read{where}: {e.strerror or e}", file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":
    sys.exit(main())
