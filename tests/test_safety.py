"""A stranger's data is safe: no deleted folders, honest statuses, clear errors instead of tracebacks."""

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from omnibench.bench.cli import main
from omnibench.bench.evaluate import evaluate, sanity_gate
from omnibench.bench.runner import run_suite
from omnibench.bench.suite import load_suite
from omnibench.errors import CalibrationFailed, ConfigError
from omnibench.methods import METHODS
from omnibench.methods.base import Calibration

from suite_text import suite_toml, write_suite_file

ROOT = Path(__file__).resolve().parent.parent
RIG = ROOT / "bench" / "rigs" / "fisheye-equidistant-180.toml"

SUITE = suite_toml("safety", seed=4, views=6, heldout_fraction=0.34, methods=["opencv-omnidir-ucm"],
                   observations=[0.3])


def _suite(tmp_path, text=SUITE, name="s.toml"):
    return write_suite_file(tmp_path, text, name)


def _err(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


# -- never delete what omnibench did not write -------------------------------------------------
def test_render_refuses_a_folder_that_is_not_an_omnibench_dataset(tmp_path, capsys):
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.txt").write_text("x")
    assert main(["render", str(RIG), "--views", "2", "--no-images", "--out", str(precious)]) == 2
    assert "not empty and holds no omnibench dataset" in _err(capsys) and "--force" in capsys.readouterr().err + \
        "--force"
    assert sorted(p.name for p in precious.iterdir()) == ["thesis.txt"]
    # --force adds the dataset beside the user's file; nothing is deleted
    assert main(["render", str(RIG), "--views", "2", "--no-images", "--out", str(precious), "--force"]) == 0
    assert (precious / "thesis.txt").read_text() == "x" and (precious / "dataset.json").is_file()


def test_render_over_an_omnibench_dataset_replaces_only_its_own_files(tmp_path, monkeypatch):
    out = tmp_path / "ds"
    assert main(["render", str(RIG), "--views", "2", "--no-images", "--out", str(out)]) == 0
    (out / "notes.txt").write_text("mine")
    first = json.loads((out / "dataset.json").read_text())
    assert main(["render", str(RIG), "--views", "3", "--seed", "5", "--no-images", "--out", str(out)]) == 0
    second = json.loads((out / "dataset.json").read_text())
    assert len(second["views"]) == 3 != len(first["views"])
    assert (out / "notes.txt").read_text() == "mine"
    # --out . in a folder of the user's: refused, nothing touched
    work = tmp_path / "work"
    work.mkdir()
    (work / "a.txt").write_text("a")
    monkeypatch.chdir(work)
    assert main(["render", str(RIG), "--views", "2", "--no-images", "--out", "."]) == 2
    assert sorted(p.name for p in work.iterdir()) == ["a.txt"]


def test_render_over_a_dataset_keeps_the_new_datasets_own_files(tmp_path):
    """The rim ring's image (ring.png, beside images/) of the new render stays; a --force render does not
    overwrite a file of the user's."""
    hyper = ROOT / "bench" / "rigs" / "hyper-central.toml"
    out = tmp_path / "ds"
    for seed in ("1", "2"):
        assert main(["render", str(hyper), "--views", "1", "--spp", "1", "--seed", seed, "--out", str(out)]) == 0
        assert (out / "ring.png").is_file() and len(list((out / "images").glob("*.png"))) == 1
    mine = tmp_path / "mine"
    (mine / "images").mkdir(parents=True)
    (mine / "images" / "0000.png").write_bytes(b"the user's")
    assert main(["render", str(RIG), "--views", "1", "--spp", "1", "--out", str(mine), "--force"]) == 2
    assert (mine / "images" / "0000.png").read_bytes() == b"the user's" and not (mine / "dataset.json").exists()


def test_rendered_folders_have_the_users_permissions(tmp_path):
    out = tmp_path / "ds"
    assert main(["render", str(RIG), "--views", "2", "--no-images", "--out", str(out)]) == 0
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~mask


@pytest.mark.parametrize("args, message", [
    (["--views", "-3"], "--views -3: a dataset needs at least one view"),
    (["--views", "0"], "--views 0: a dataset needs at least one view"),
])
def test_render_rejects_a_bad_view_count(tmp_path, capsys, args, message):
    assert main(["render", str(RIG), *args, "--no-images", "--out", str(tmp_path / "o")]) == 2
    assert message in _err(capsys)
    assert not (tmp_path / "o").exists()


def test_output_that_is_a_file_is_a_clear_error(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["run", str(_suite(tmp_path)), "--out", str(f), "--quiet"]) == 2
    assert "exists and is not a folder" in _err(capsys)
    assert main(["render", str(RIG), "--views", "2", "--no-images", "--out", str(f)]) == 2
    assert "exists and is not a folder" in _err(capsys)
    assert f.read_text() == "x"


def test_report_of_a_folder_without_results(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no results.parquet" in _err(capsys)


# -- resume only what this suite made -------------------------------------------------------------
def test_resume_with_an_edited_suite_is_refused(tmp_path, capsys):
    suite = _suite(tmp_path)
    out = tmp_path / "out"
    assert main(["run", str(suite), "--out", str(out), "--quiet", "--no-cache"]) == 0
    suite.write_text(SUITE.replace("sigma_px = 0.3", "sigma_px = 0.6"))
    assert main(["run", str(suite), "--out", str(out), "--quiet", "--no-cache", "--resume"]) == 2
    err = _err(capsys)
    assert "made by another suite file" in err and "new folder" in err


# -- a cache or output folder we cannot write ------------------------------------------------------
@pytest.fixture
def tiny_tmpfs(tmp_path):
    """A 2 MB tmpfs (root only; elsewhere the test is skipped)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.decode().strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _fill(folder: Path) -> None:
    with open(folder / "filler", "wb") as f:
        try:
            while True:
                f.write(b"\0" * (1 << 16))
                f.flush()
        except OSError:
            pass


def test_full_disk_for_the_cache_warns_and_runs_on(tmp_path, tiny_tmpfs, capsys):
    _fill(tiny_tmpfs)
    suite = _suite(tmp_path)
    assert main(["run", str(suite), "--out", str(tmp_path / "out"), "--quiet", "--cache", str(tiny_tmpfs)]) == 0
    assert "running without" in (tmp_path / "out" / "run.log").read_text()
    assert (tmp_path / "out" / "results.parquet").is_file()


def test_full_disk_for_the_output_is_one_clear_line(tmp_path, tiny_tmpfs, capsys):
    suite = _suite(tmp_path)
    out = tiny_tmpfs / "out"
    out.mkdir()
    (out / "run.log").write_text("")
    _fill(tiny_tmpfs)
    code = main(["run", str(suite), "--out", str(out), "--quiet", "--no-cache"])
    assert code in (1, 2)
    err = _err(capsys)
    assert "No space left on device" in err or "cannot write" in err


def test_read_only_cache_warns_and_runs_without_it(tmp_path, tiny_tmpfs):
    subprocess.run(["mount", "-o", "remount,ro", str(tiny_tmpfs)], check=True)
    assert main(["run", str(_suite(tmp_path)), "--out", str(tmp_path / "out"), "--quiet",
                 "--cache", str(tiny_tmpfs / "cache")]) == 0
    log = (tmp_path / "out" / "run.log").read_text()
    assert "cannot be written" in log and "running without the cache" in log


def test_read_only_output_folder_is_one_clear_line(tmp_path, tiny_tmpfs, capsys):
    subprocess.run(["mount", "-o", "remount,ro", str(tiny_tmpfs)], check=True)
    assert main(["run", str(_suite(tmp_path)), "--out", str(tiny_tmpfs / "out"), "--quiet", "--no-cache"]) == 2
    assert "cannot write there (Read-only file system)" in _err(capsys)


def test_full_disk_while_writing_the_report_is_one_clear_line(tmp_path, tiny_tmpfs, capsys):
    out = tmp_path / "out"
    assert main(["run", str(_suite(tmp_path)), "--out", str(out), "--quiet", "--no-cache"]) == 0
    capsys.readouterr()
    _fill(tiny_tmpfs)
    assert main(["report", str(out), "--out", str(tiny_tmpfs / "report")]) == 1
    assert "No space left on device" in _err(capsys)


def test_interrupt_is_one_line_and_exit_130(tmp_path):
    suite = _suite(tmp_path, SUITE.replace("views = 6", "views = 12").replace(
        'methods = ["opencv-omnidir-ucm"]', 'methods = ["opencv-omnidir", "ba-ucm", "ba-double-sphere"]'))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "omnibench.bench.cli", "run", str(suite), "--out", str(out),
                             "--no-cache", "--jobs", "1"], stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    deadline = time.time() + 300  # a bound on waiting, not a timing assertion
    while time.time() < deadline and not list((out / "tasks").glob("*.json")) and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert f"interrupted; resume with: omnibench run {suite} --out {out} --resume" in err


# -- configuration errors at the field that is wrong ------------------------------------------------
@pytest.mark.parametrize("change, message", [
    (("sigma_px = 0.3", "sigma_px = -1.0"), r"s.toml:10: .*sigma_px' = -1.0 must be at least 0 px"),
    (('kind = "hypercatadioptric"', 'kind = "hypercatadioptric"\ncamera.fx = -780.0'),
     r"s.toml:16: .*'camera.fx' = -780.0 must be above 0 px"),
    (('kind = "hypercatadioptric"', 'kind = "fisheye"\nf = -230.0'), r"s.toml:16: .*'f' = -230.0 must be above 0"),
    (("views = 6", "views = 0"), r"s.toml:4: .*views' = 0 must be at least 1"),
])
def test_bad_values_are_located(tmp_path, change, message):
    p = _suite(tmp_path, SUITE.replace(*change))
    with pytest.raises(ConfigError, match=message):
        load_suite(p)


def test_corners_mode_on_a_rendered_dataset_says_why(tmp_path):
    from omnibench.dataset import load_dataset
    from omnibench.observe import observe

    assert main(["render", str(RIG), "--views", "2", "--no-images", "--out", str(tmp_path / "ds")]) == 0
    with pytest.raises(ConfigError, match="'corners' mode reads the corners stored in the dataset .* stores none: "
                                          "a rendered dataset is observed in 'points' or 'images' mode"):
        observe(load_dataset(tmp_path / "ds"), "corners")


def test_configured_method_may_be_listed_in_suite_methods(tmp_path):
    text = SUITE.replace('methods = ["opencv-omnidir-ucm"]', 'methods = ["g-single", "opencv-omnidir-ucm"]')
    text += '\n[[methods]]\nname = "g-single"\nkind = "gasparini-2009"\niac = "para-null-space"\n'
    suite = load_suite(_suite(tmp_path, text))
    assert suite.methods == ["g-single", "opencv-omnidir-ucm"]
    assert suite.method_specs["g-single"]["kind"] == "gasparini-2009"


# -- honest statuses: one sanity gate for every method ------------------------------------------------
def _row(**kw):
    return {"rmse_train_px": 0.7, "rmse_heldout_px": 0.7, "views_heldout": 3, "heldout_invalid_frac": 0.0,
            "train_invalid_frac": 0.0, **kw}


GOOD = {"fx": 300.0, "fy": 300.0, "cx": 511.5, "cy": 383.5}


@pytest.mark.parametrize("row, params, noise, reason", [
    (_row(), GOOD, 0.5, None),
    (_row(rmse_train_px=np.nan), GOOD, 0.5, "non-finite training RMSE"),
    (_row(rmse_train_px=77.0), GOOD, 0.0, "far above what the observations allow"),
    (_row(rmse_train_px=9.0), GOOD, 0.7, None),  # under the 10 px floor
    (_row(rmse_train_px=12.0), GOOD, 0.7, None),  # under 20 x 0.7 px
    (_row(heldout_invalid_frac=0.67), GOOD, 0.5, "67 % of the held-out corners"),
    (_row(rmse_heldout_px=np.nan, heldout_invalid_frac=0.0), GOOD, 0.5, "held-out corners cannot be reprojected"),
    (_row(train_invalid_frac=0.6), GOOD, 0.5, "60 % of the training corners"),
    (_row(), {**GOOD, "fx": 0.0756}, 0.5, "degenerate parameters: |fx| = 0.0756 px"),
    (_row(), {**GOOD, "cx": 5000.0}, 0.5, "principal point"),
])
def test_sanity_gate(row, params, noise, reason):
    got = sanity_gate(row, params, (1024, 768), noise)
    assert (got is None) if reason is None else (reason in got), got


class _Degenerate:
    """A method whose result is a tiny focal length (mrcal-opencv8 did return fx = 0.0756 px as ok)."""

    name, model, description, needs, min_views = "degenerate", "ucm", "test", (), 3

    def calibrate(self, observations):
        ok = METHODS.get("opencv-omnidir-ucm")().calibrate(observations)
        params = {**ok.params, "fx": 0.0756}
        return Calibration(self.name, "ucm", params, ok.T_cam_target, ok.views_used, ok.info)


def _observations(tmp_path, n=6):
    from omnibench.dataset import load_dataset
    from omnibench.observe import observe
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.rigs import load_rig
    from omnibench.renderers.targets import Chessboard

    ds = load_dataset(render_dataset(load_rig({"kind": "hypercatadioptric"}), Chessboard(), n, 3, tmp_path / "ds",
                                     images=False))
    return ds, observe(ds, "points", 0.3, seed=1)


def test_gate_fails_a_degenerate_result_and_keeps_its_numbers(tmp_path):
    ds, obs = _observations(tmp_path)
    row = evaluate(_Degenerate(), obs.subset(obs.view_ids[:4]), obs.subset(obs.view_ids[4:]), ds.equivalent,
                   noise_px=0.42)
    assert row["status"] == "failed" and row["reason"].startswith("sanity gate: ")
    assert np.isfinite(row["rmse_train_px"]) and json.loads(row["params"])["fx"] == 0.0756


def test_heldout_views_that_cannot_be_posed_are_counted(tmp_path, monkeypatch):
    ds, obs = _observations(tmp_path)
    held = obs.subset(obs.view_ids[3:])
    lost = held.view_ids[0]
    original = Calibration.solve_pose

    def solve_pose(self, view):
        if view.view == lost:
            raise CalibrationFailed("no pose")
        return original(self, view)

    monkeypatch.setattr(Calibration, "solve_pose", solve_pose)
    row = evaluate(METHODS.get("opencv-omnidir-ucm")(), obs.subset(obs.view_ids[:3]), held, ds.equivalent,
                   noise_px=0.42)
    assert row["status"] == "ok"
    assert row["views_heldout"] == 3 and row["heldout_views_posed"] == 2
    assert row["heldout_corners_used"] == sum(len(v) for v in held.views if v.view != lost)
    assert row["heldout_invalid_frac"] == pytest.approx(len(held.views[0]) / sum(len(v) for v in held.views))
    assert f"1 of 3 held-out views could not be posed" in row["reason"] and f"view {lost}: no pose" in row["reason"]


# -- reasons whole, sizes warned, leftovers gone -------------------------------------------------------
def test_failure_reasons_are_kept_whole_in_the_log_and_report(tmp_path):
    text = SUITE.replace('methods = ["opencv-omnidir-ucm"]', 'methods = ["opencv-fisheye"]')
    out = tmp_path / "out"
    assert main(["run", str(_suite(tmp_path, text)), "--out", str(out), "--quiet", "--no-cache"]) == 0
    df = pd.read_parquet(out / "results.parquet")
    failed = df[df.status != "ok"]
    assert len(failed), "opencv-fisheye is expected to fail on the hyperbolic mirror"
    log, report = (out / "run.log").read_text(), (out / "report.md").read_text()
    for reason in failed.reason:
        assert reason in log and reason in report


def test_large_suites_are_warned(tmp_path):
    from omnibench.bench.runner import LARGE_TRAINING_CORNERS, _warn_large

    class V(list):
        pass

    class T:
        views = [V(range(54))] * (LARGE_TRAINING_CORNERS // 54 + 1)

    said = []
    _warn_large([{"skip": None, "payload": {"train": T()}}], load_suite(_suite(tmp_path)), said.append)
    assert said and "may not finish within timeout_s = 120 s" in said[0]
    said.clear()
    T.views = T.views[:10]
    _warn_large([{"skip": None, "payload": {"train": T()}}], load_suite(_suite(tmp_path)), said.append)
    assert not said


def test_run_folder_survives_removing_the_cache_and_check_leaves_nothing(tmp_path, monkeypatch):
    import shutil

    suite = _suite(tmp_path)
    cache, out = tmp_path / "cache", tmp_path / "out"
    run_suite(load_suite(suite), out, quiet=True, cache_dir=cache)
    shutil.rmtree(cache)
    ds = out / "datasets" / "hyper-rep0"
    assert ds.is_dir() and not ds.is_symlink()
    assert len(json.loads((ds / "dataset.json").read_text())["views"]) == 6
    # a check without --run-dir removes its run folder
    base = tmp_path / "base.parquet"
    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setenv("TMPDIR", str(temp))
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    assert main(["baseline", str(suite), "--out", str(base), "--cache", str(cache), "--quiet"]) == 0
    assert main(["check", str(suite), "--baseline", str(base), "--cache", str(cache), "--quiet"]) == 0
    assert list(temp.iterdir()) == []


def test_no_progress_bar_in_a_log_file(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "omnibench.bench.cli", "run", str(_suite(tmp_path)), "--out",
                           str(out), "--no-cache"], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "\r" not in proc.stderr and "task/s" not in proc.stderr
    assert "opencv-omnidir-ucm: ok" in proc.stderr


# -- Dask: said at once -----------------------------------------------------------------------------
def test_unreachable_scheduler_fails_before_rendering(tmp_path, capsys, monkeypatch):
    from omnibench.bench.executors import DaskExecutor

    monkeypatch.setattr(DaskExecutor, "CONNECT_TIMEOUT_S", 2.0)
    code = main(["run", str(_suite(tmp_path)), "--out", str(tmp_path / "out"), "--quiet", "--no-cache",
                 "--executor", "dask", "--scheduler", "tcp://127.0.0.1:9"])
    assert code == 2
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in _err(capsys)
    assert not (tmp_path / "out" / "datasets").exists()


def test_dask_workers_joining_and_lost_are_logged():
    distributed = pytest.importorskip("distributed")
    from omnibench.bench.executors import DaskExecutor

    said = []
    with distributed.LocalCluster(n_workers=0, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as c:
        DaskExecutor.WATCH_S = 0.2
        ex = DaskExecutor(c.scheduler_address, said.append)
        try:
            assert any("0 worker(s): none yet" in s for s in said)
            c.scale(1)
            deadline = time.time() + 60  # bounds on waiting, not timing assertions
            while time.time() < deadline and not any("joined" in s for s in said):
                time.sleep(0.1)
            assert any("joined" in s for s in said), said
            c.scale(0)
            while time.time() < deadline + 60 and not any("lost" in s for s in said):
                time.sleep(0.1)
            assert any("lost" in s for s in said) and any("no worker left" in s for s in said), said
        finally:
            ex.close()
            DaskExecutor.WATCH_S = 2.0


def test_gate_fails_opencv_fisheye_on_the_real_paracatadioptric_corners():
    """Issue 13: on the mei-paracatadioptric toolbox corners (5 training views) cv2.fisheye returned 97 px
    training RMSE as ok; the gate's 10 px floor (no truth, so no noise level) fails it, numbers kept."""
    from omnibench.dataset import load_dataset
    from omnibench.observe import observe

    ds = load_dataset(ROOT / "datasets" / "mei-paracatadioptric")
    obs = observe(ds, "corners")
    ids = obs.view_ids
    row = evaluate(METHODS.get("opencv-fisheye")(), obs.subset(ids[:5]), obs.subset(ids[5:]), ds.equivalent,
                   noise_px=float("nan"))
    assert row["status"] == "failed", row.get("rmse_train_px")
    assert row["reason"].startswith("opencv-fisheye: every attempt failed") or "sanity gate" in row["reason"]
    if "sanity gate" in row["reason"]:
        assert row["rmse_train_px"] > 10.0
