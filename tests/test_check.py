"""`omnibench check` gates: a broken calibrator fails the quick suite's check, an untouched tree passes.

The faults are the ones a held-out RMSE alone lets through (re-posed views absorb
a focal error into each board's depth): injected into ``ba-ucm`` after its solve,
checked against the committed baseline ``results/baselines/quick.parquet``
(the ba-ucm runs of the quick suite: three rigs x points sigma 0, 0.5, images).
"""

from pathlib import Path

import pandas as pd
import pytest

from omnibench.bench.baseline import IDENTITY, compare, format_changes, tolerances
from omnibench.bench.cli import main
from omnibench.methods import METHODS
from omnibench.methods.base import Calibration

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "bench" / "suites" / "quick.toml"
BASELINE = ROOT / "results" / "baselines" / "quick.parquet"
METHOD = "ba-ucm"


def _check(tmp_path, capsys, name="run"):
    code = main(["check", str(QUICK), "--baseline", str(BASELINE), "--methods", METHOD, "--quiet", "--jobs", "2",
                 "--run-dir", str(tmp_path / name)])
    return code, capsys.readouterr().out


def _with_params(cal, **change):
    params = dict(cal.params)
    for k, f in change.items():
        params[k] = f(params[k])
    return Calibration(cal.method, cal.model, params, cal.T_cam_target, cal.views_used, cal.info)


FAULTS = {
    "focal-bias-2pct": (lambda orig, self, obs: _with_params(orig(self, obs), fx=lambda f: 1.02 * f,
                                                               fy=lambda f: 1.02 * f), "f_rel_err"),
    "principal-point-1px": (lambda orig, self, obs: _with_params(orig(self, obs), cx=lambda c: c + 1.0),
                            "c_err_px"),
    "dropped-view": (lambda orig, self, obs: orig(self, obs.subset(obs.view_ids[1:])), "views_used"),
}


def test_untouched_tree_passes_twice(tmp_path, capsys):
    for name in ("first", "second"):
        code, out = _check(tmp_path, capsys, name)
        assert code == 0, out
        assert "WORSE" not in out and "CHANGED" not in out and "MISSING" not in out, out


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_injected_fault_fails_the_check(fault, tmp_path, capsys, monkeypatch):
    inject, metric = FAULTS[fault]
    cls = METHODS.get(METHOD)
    orig = cls.calibrate
    monkeypatch.setattr(cls, "calibrate", lambda self, obs: inject(orig, self, obs))  # forked children inherit it
    code, out = _check(tmp_path, capsys)
    assert code == 1, out
    worse = out.split("BETTER")[0]
    assert "WORSE" in worse
    lines = [ln for ln in worse.splitlines() if f" {metric} " in ln and METHOD in ln]
    assert lines, out
    if fault == "dropped-view":  # every run lost exactly one training view
        assert len(lines) == 9 and all(" -1 " in ln for ln in lines), out


def _table(**cols):
    base = {"rig": "r", "method": "m", "obs_mode": "points", "sigma_px": 0.0, "repetition": 0, "split": "main",
            "cv_train_views": 9, "cv_subset": 0, "status": "ok", "reason": ""}
    return pd.DataFrame([{**base, **cols}])


def test_exact_data_groups_have_a_floor_not_an_absolute_slack():
    tol = tolerances()
    same, _ = compare(_table(rmse_heldout_px=2e-13), _table(rmse_heldout_px=1e-13), tol)
    assert not same.verdict.isin(["worse"]).any()
    worse, fails = compare(_table(rmse_heldout_px=1e-3), _table(rmse_heldout_px=1e-13), tol)
    assert fails and "worse" in set(worse.verdict)  # a 1e10-fold regression is caught


def test_failure_reasons_are_compared():
    base = _table(status="failed", reason="training RMSE 97.3 px over 100 px")
    jitter = _table(status="failed", reason="training RMSE 97.4 px over 100 px")
    other = _table(status="failed", reason="cv2.error: the view is degenerate")
    assert not compare(jitter, base, tolerances())[1]  # numbers are masked
    table, fails = compare(other, base, tolerances())
    assert fails and "changed" in set(table.verdict)
    assert "CHANGED" in format_changes(table)
    table, fails = compare(_table(status="failed", reason="x"), _table(), tolerances())
    assert fails and "now failed: x" in format_changes(table)
    table, fails = compare(_table(), _table(status="failed", reason="x"), tolerances())
    assert not fails and "BETTER" in format_changes(table)


def test_committed_baseline_records_what_the_check_compares():
    base = pd.read_parquet(BASELINE)
    for col in IDENTITY + ["status", "reason", "rmse_train_px", "rmse_heldout_px", "ray_angle_error_deg",
                           "f_rel_err", "xi_abs_err", "c_err_px", "views_used", "numpy_version", "opencv_version"]:
        assert col in base.columns, col
    assert not base.duplicated(IDENTITY).any()
