"""The benchmark engine: cache, parallel and Dask runs, failure isolation, resume, checks."""

import ctypes
import math
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

from omnibench.bench.cli import main
from omnibench.bench.runner import TIMING_COLUMNS, run_suite
from omnibench.bench.suite import load_suite
from omnibench.errors import CalibrationFailed, ConfigError
from omnibench.methods import METHODS
from omnibench.methods.opencv_omnidir import OpenCVOmnidirUCM

from suite_text import suite_toml, write_suite_file

#: the engine's suite: two methods, two rigs, two noise levels (8 runs)
ENGINE = dict(seed=11, views=8, heldout_fraction=0.25, timeout_s=20)
RIGS = {"hyper": {"rig": {"kind": "hypercatadioptric"}}, "fish": {"rig": {"kind": "fisheye", "fov_deg": 170.0}}}
METHODS_OK = ["opencv-omnidir-ucm", "opencv-fisheye"]


def write_suite(tmp_path, methods=METHODS_OK, rigs=("hyper", "fish"), sigmas=(0.0, 0.5), **fields):
    """The engine's suite at ``tmp_path/s.toml``; ``fields`` replace [suite] fields or add tables (``target``)."""
    text = suite_toml("engine", **{**ENGINE, **fields}, methods=methods, observations=sigmas,
                      rigs={r: RIGS[r] for r in rigs})
    return write_suite_file(tmp_path, text)


def metric_columns(df):
    return [c for c in df.columns if c not in TIMING_COLUMNS and c not in ("info", "git_commit")]


def assert_same_results(a, b):
    cols = metric_columns(a)
    assert cols == metric_columns(b)
    pd.testing.assert_frame_equal(a[cols].reset_index(drop=True), b[cols].reset_index(drop=True))


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("engine")
    suite = write_suite(root)
    df = run_suite(load_suite(suite), root / "out1", quiet=True, jobs=1, cache_dir=root / "cache")
    return root, suite, df, None


def test_second_run_renders_and_calibrates_nothing(first_run):
    root, suite, df1, _ = first_run
    assert df1.attrs["calibrations_run"] == len(df1) == 2 * 2 * 2
    df2 = run_suite(load_suite(suite), root / "out2", quiet=True, cache_dir=root / "cache")
    assert df2.attrs["calibrations_run"] == 0
    assert df2.attrs["cache_misses"] == {"datasets": 0, "observations": 0, "calibrations": 0}
    assert df2["from_cache"].all() and not df1["from_cache"].any()
    assert_same_results(df1, df2)


def test_jobs_2_gives_the_same_table(first_run, tmp_path):
    root, suite, df1, _ = first_run
    df = run_suite(load_suite(suite), tmp_path / "out", quiet=True, jobs=2, use_cache=False)
    assert df.attrs["calibrations_run"] == len(df1)
    assert_same_results(df1, df)


def test_dask_local_cluster_gives_the_same_table(first_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    root, suite, df1, _ = first_run
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        df = run_suite(load_suite(suite), tmp_path / "out", quiet=True, executor="dask",
                       scheduler=cluster.scheduler_address, use_cache=False)
    assert df.attrs["calibrations_run"] == len(df1)
    assert_same_results(df1, df)


# -- failure isolation: methods that misbehave in every way ------------------------------
class _Bad(OpenCVOmnidirUCM):
    description = "test method"

    def calibrate(self, observations):
        mode = self.name.split("-", 1)[1]
        if mode == "hang":  # waits without computing: only the wall-clock cap stops it
            time.sleep(600)
        if mode == "spin":  # computes forever: the CPU-time limit stops it
            while True:
                pass
        if mode == "raise":
            raise RuntimeError("a bug in the method")
        if mode == "nan":
            cal = super().calibrate(observations)
            cal.params["fx"] = math.nan
            return type(cal)(cal.method, cal.model, cal.params, cal.T_cam_target, cal.views_used)
        if mode == "segfault":
            ctypes.string_at(0)
        if mode == "exit":
            os._exit(3)
        raise CalibrationFailed("declined")


BAD = ["bad-hang", "bad-spin", "bad-raise", "bad-nan", "bad-segfault", "bad-exit", "bad-declines"]


@pytest.fixture(scope="module")
def bad_methods():
    for name in BAD:
        if name not in METHODS:
            METHODS.add(name, type(name, (_Bad,), {"name": name}))
    yield
    for name in BAD:
        METHODS._items.pop(name, None)


def test_misbehaving_methods_become_rows(bad_methods, tmp_path):
    """A 2 s CPU-time limit (the reference method needs about 0.3 s of CPU, whatever the machine's load)."""
    methods = ["opencv-omnidir-ucm"] + [b for b in BAD if b != "bad-hang"]
    suite = write_suite(tmp_path, methods, rigs=("hyper",), sigmas=(0.0,), timeout_s=2)
    df = run_suite(load_suite(suite), tmp_path / "out", quiet=True, jobs=2, use_cache=False)
    by = {m: g for m, g in df.groupby("method")}
    assert (by["opencv-omnidir-ucm"].status == "ok").all()
    assert (by["bad-spin"].status == "timeout").all()
    assert by["bad-spin"].reason.str.contains("CPU time limit of 2 s").all()
    assert (by["bad-spin"].cpu_s > 1.0).all()  # about its budget (the kernel and rusage count ticks differently)
    assert (by["bad-raise"].status == "error").all()
    assert by["bad-raise"].reason.str.contains("RuntimeError: a bug in the method").all()
    assert (by["bad-nan"].status == "failed").all() and by["bad-nan"].reason.str.contains("non-finite").all()
    assert (by["bad-segfault"].status == "failed").all()
    assert by["bad-segfault"].reason.str.contains("signal 11").all()
    assert (by["bad-exit"].status == "failed").all() and by["bad-exit"].reason.str.contains("code 3").all()
    assert (by["bad-declines"].status == "failed").all() and (by["bad-declines"].reason == "declined").all()
    assert len(df) == 7


def test_wall_clock_cap_stops_a_method_that_waits(bad_methods, tmp_path):
    suite = write_suite(tmp_path, ["bad-hang"], rigs=("hyper",), sigmas=(0.0,), wall_timeout_s=3)
    df = run_suite(load_suite(suite), tmp_path / "out", quiet=True, jobs=1, use_cache=False)
    assert (df.status == "timeout").all() and df.reason.str.contains("wall-clock limit of 3 s").all()
    assert (df.cpu_s < 20).all()


def _sleep_then_return(seconds):
    time.sleep(seconds)
    return "done"


def test_time_limit_counts_cpu_time_not_waiting():
    """A call that waits 3 s but computes little is not stopped by a 1 s CPU limit (load stretches waits)."""
    from omnibench.bench.isolate import call_isolated

    out = call_isolated(_sleep_then_return, 3.0, cpu_s=1.0, wall_s=120.0)
    assert out.status == "ok" and out.value == "done"
    assert out.seconds >= 3.0 and out.cpu_seconds < 1.0


def test_killed_run_resumes_without_redoing(first_run, tmp_path):
    """Killed (SIGKILL) after a few tasks, resumed: nothing finished is redone; the table is a clean run's."""
    _, _, clean, _ = first_run
    suite = write_suite(tmp_path)  # the module's suite: first_run is the clean reference
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "omnibench.bench.cli", "run", str(suite), "--out", str(out), "--quiet",
           "--no-cache", "--jobs", "1"]
    proc = subprocess.Popen(cmd, start_new_session=True)
    deadline = time.time() + 300  # a bound on waiting, not a timing assertion
    while time.time() < deadline and proc.poll() is None:
        if len(list((out / "tasks").glob("*.json"))) >= 3:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = {p.name: p.stat().st_mtime_ns for p in (out / "tasks").glob("*.json")}
    assert 3 <= len(done) < len(clean), f"{len(done)} tasks were done when killed"
    assert not (out / "results.parquet").exists()
    assert main(["run", str(suite), "--out", str(out), "--quiet", "--no-cache", "--resume"]) == 0
    for name, mtime in done.items():
        assert (out / "tasks" / name).stat().st_mtime_ns == mtime  # not redone
    log = (out / "run.log").read_text()
    assert f"resume: {len(done)} of {len(clean)} tasks already done" in log
    resumed = pd.read_parquet(out / "results.parquet")
    assert_same_results(clean, resumed)


# -- bad input: clear errors, no partial output --------------------------------------------
def test_board_no_view_can_see(tmp_path):
    suite = write_suite(tmp_path, target={"inner_corners": [120, 90]})
    with pytest.raises(ConfigError, match="no board pose found"):
        run_suite(load_suite(suite), tmp_path / "out", quiet=True, use_cache=False)
    assert not (tmp_path / "out" / "results.parquet").exists()


def test_corrupt_or_missing_image(tmp_path):
    from omnibench.dataset import load_dataset
    from omnibench.observe import observe
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.rigs import load_rig
    from omnibench.renderers.targets import Chessboard

    ds_dir = render_dataset(load_rig({"kind": "fisheye", "width": 320, "height": 240, "f": 70.0, "cx": 159.5,
                                      "cy": 119.5}), Chessboard({"inner_corners": [5, 4]}), 2, 0, tmp_path / "ds",
                            spp=4)
    (ds_dir / "images" / "0001.png").write_bytes(b"not a png")
    with pytest.raises(ConfigError, match=r"0001.png: missing or unreadable image"):
        observe(load_dataset(ds_dir), "images")
    (ds_dir / "images" / "0001.png").unlink()
    with pytest.raises(ConfigError, match=r"0001.png: missing or unreadable image"):
        observe(load_dataset(ds_dir), "images")
    (ds_dir / "dataset.json").write_text("{ broken")
    with pytest.raises(ConfigError, match=r"dataset.json:1: malformed JSON"):
        load_dataset(ds_dir)


def test_too_few_views_for_a_method(tmp_path):
    suite = write_suite(tmp_path, views=3, heldout_fraction=0.4)
    df = run_suite(load_suite(suite), tmp_path / "out", quiet=True, use_cache=False)
    assert (df.status == "failed").all()
    assert df.reason.str.contains("2 training views, method needs 3").all()


def test_baseline_and_check(first_run, tmp_path, capsys):
    root, suite, _, _ = first_run
    base = tmp_path / "base.parquet"
    args = [str(suite), "--cache", str(root / "cache"), "--quiet", "--run-dir", str(tmp_path / "run")]
    assert main(["baseline", *args, "--out", str(base)]) == 0
    assert main(["check", *args, "--baseline", str(base)]) == 0
    assert "no metric changed beyond its tolerance" in capsys.readouterr().out
    # a baseline that was better: the check fails and says where, worse and better apart
    b = pd.read_parquet(base)
    sel = (b.method == "opencv-omnidir-ucm") & (b.sigma_px == 0.5)
    b.loc[sel, "rmse_heldout_px"] *= 0.5
    b.loc[sel & (b.rig == "hyper"), "c_err_px"] *= 2.0
    fish = b.method == "opencv-fisheye"
    assert (b.loc[fish & (b.rig == "fish"), "status"] == "ok").all()
    b.loc[fish & (b.rig == "fish") & (b.sigma_px == 0.0), "status"] = "failed"
    b.to_parquet(base)
    assert main(["check", *args, "--baseline", str(base)]) == 1
    out = capsys.readouterr().out
    worse, better = out.split("BETTER")
    assert "WORSE" in worse and "rmse_heldout_px" in worse and "opencv-omnidir-ucm" in worse
    assert "c_err_px" in better and "rmse_heldout_px" not in better
    assert "was failed" in better and "opencv-fisheye" in better
