"""The spine end to end: suite -> datasets -> methods -> metrics -> results and report."""

import json

import numpy as np
import pandas as pd
import pytest

from omnibench.bench.cli import main
from omnibench.bench.runner import run_suite, split_views
from omnibench.bench.suite import load_suite

from suite_text import suite_toml

SPINE = dict(name="spine", seed=5, views=12, heldout_fraction=0.25,
             methods=["opencv-omnidir-ucm", "opencv-omnidir", "opencv-fisheye"], observations=[0.0, 0.5])
RIGS = {"hyper-central": {"rig": {"kind": "hypercatadioptric"}},
        "fisheye": {"rig": {"kind": "fisheye", "fov_deg": 170.0}}}
SUITE = suite_toml(**SPINE, rigs=RIGS)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("spine")
    (root / "s.toml").write_text(SUITE)
    df = run_suite(load_suite(root / "s.toml"), root / "out", quiet=True)
    return root, df


def row(df, rig, method, sigma):
    r = df[(df.rig == rig) & (df.method == method) & (df.sigma_px == sigma)]
    assert len(r) == 1
    return r.iloc[0]


def test_ucm_recovers_the_central_hyperbolic_rig_exactly(results):
    _, df = results
    r = row(df, "hyper-central", "opencv-omnidir-ucm", 0.0)
    assert r.status == "ok", r.reason
    assert r.xi_abs_err < 1e-3
    assert r.f_rel_err < 1e-3
    assert r.c_err_px < 1e-2
    assert r.rmse_train_px < 1e-3 and r.rmse_heldout_px < 1e-3
    assert r.views_used == r.views_train == 9


def test_noise_floor_is_sigma_sqrt2(results):
    """Euclidean per-corner RMSE: sigma = 0.5 px per axis gives about 0.71 px held out."""
    _, df = results
    r = row(df, "hyper-central", "opencv-omnidir-ucm", 0.5)
    assert r.status == "ok"
    assert abs(r.rmse_heldout_px / (0.5 * np.sqrt(2)) - 1) < 0.2
    assert abs(r.obs_rmse_px / (0.5 * np.sqrt(2)) - 1) < 0.1


def test_free_distortion_trades_xi_against_k1(results):
    """opencv-omnidir fits exact points but its xi moves away from the truth: reported, not hidden."""
    _, df = results
    r = row(df, "hyper-central", "opencv-omnidir", 0.0)
    assert r.status == "ok"
    assert r.rmse_train_px < 1e-2
    assert np.isfinite(r.xi_abs_err)


def test_fisheye_method_on_its_own_model(results):
    _, df = results
    r = row(df, "fisheye", "opencv-fisheye", 0.0)
    assert r.status == "ok", r.reason
    assert r.f_rel_err < 1e-3 and r.rmse_heldout_px < 1e-3
    assert np.isnan(r.xi_abs_err)  # Kannala-Brandt has no xi


def test_failures_are_rows_with_reasons(results):
    _, df = results
    assert set(df.status) <= {"ok", "failed"}
    failed = df[df.status == "failed"]
    assert (failed.reason.str.len() > 0).all()
    # cv2.fisheye cannot see past 90 degrees, where many of the hyperbolic rig's
    # boards are: it either fails, saying so, or fits far above the noise floor
    for sigma in (0.0, 0.5):
        r = row(df, "hyper-central", "opencv-fisheye", sigma)
        assert (r.status == "failed" and "90 degrees" in r.reason) or r.rmse_train_px > 1.0


def test_results_table_records_environment(results):
    root, df = results
    assert len(df) == 2 * 2 * 3
    for col in ("numpy_version", "opencv_version", "mitsuba_version", "git_commit", "seed", "suite_sha256"):
        assert col in df.columns and df[col].notna().all()
    csv = pd.read_csv(root / "out" / "results.csv")
    pq = pd.read_parquet(root / "out" / "results.parquet")
    assert len(csv) == len(pq) == len(df)
    assert json.loads(df.iloc[0].params)


def test_points_mode_is_deterministic(results, tmp_path):
    """The same suite again, without the cache: the same numbers (the regression check relies on it)."""
    from omnibench.bench.suite import restrict

    root, df = results
    methods = ["opencv-omnidir-ucm", "opencv-fisheye"]  # opencv-omnidir, the slow one, is left out for time
    df2 = run_suite(restrict(load_suite(root / "s.toml"), methods=methods), tmp_path / "again", quiet=True,
                    use_cache=False)
    mine = df[df.method.isin(methods)].reset_index(drop=True)
    assert df2.attrs["calibrations_run"] == len(mine) == 8
    cols = ["rmse_train_px", "rmse_heldout_px", "xi_abs_err", "f_rel_err", "c_err_px", "params"]
    pd.testing.assert_frame_equal(mine[cols], df2[cols].reset_index(drop=True))


def test_split_is_disjoint_and_seeded():
    tr, held = split_views(12, 0.25, 3)
    assert len(held) == 3 and not set(tr) & set(held) and sorted(tr + held) == list(range(12))
    assert split_views(12, 0.25, 3) == (tr, held)


def test_cli_run_and_report(results, tmp_path, capsys):
    root, _ = results
    suite = (root / "s.toml").read_text().replace('"opencv-omnidir", "opencv-fisheye"', '"opencv-fisheye"')
    (tmp_path / "s.toml").write_text(suite.replace("views = 12", "views = 6"))
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "report:" in out
    md = (tmp_path / "o" / "report.md").read_text()
    assert "## hyper-central (hypercatadioptric, central)" in md and "held-out RMSE [px]" in md
    assert (tmp_path / "o" / "figures" / "heldout_rmse.png").stat().st_size > 1000


def test_cli_bad_suite_writes_nothing(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(SUITE.replace('"opencv-fisheye"', '"opencv-fishy"'))
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "s.toml:6: unknown method 'opencv-fishy'; valid:" in err
    assert not (tmp_path / "o").exists()


def test_cli_lists_registries(capsys):
    assert main(["rigs"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    from omnibench.renderers.rigs import RIGS

    assert [ln.split()[0] for ln in lines] == RIGS.names()
    assert {"fisheye", "hypercatadioptric"} <= set(RIGS.names())
    assert main(["methods"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    names = [ln.split()[0] for ln in lines]
    assert {"opencv-omnidir", "opencv-omnidir-ucm", "opencv-fisheye"} <= set(names)
    assert all(len(ln.split()) >= 3 for ln in lines)  # name, model, description


def test_configured_external_method_runs_in_a_suite(tmp_path):
    """A [[methods]] table names a command line calibrator; its rows carry the table's name."""
    external = {"name": "my-omnidir", "kind": "external", "timeout_s": 60,
                "command": "{python} -m omnibench.interop.example_calibrator {input} {output}"}
    text = suite_toml(**{**SPINE, "methods": ["opencv-omnidir"], "views": 8},
                      rigs={"hyper-central": RIGS["hyper-central"]}, method_tables=[external])
    (tmp_path / "s.toml").write_text(text)
    suite = load_suite(tmp_path / "s.toml")
    assert suite.methods == ["opencv-omnidir", "my-omnidir"]
    df = run_suite(suite, tmp_path / "out", quiet=True, use_cache=False)
    ext = df[df.method == "my-omnidir"]
    ref = df[df.method == "opencv-omnidir"]
    assert len(ext) == 2 and (ext.status == "ok").all(), ext.reason.tolist()
    assert (ext.model == "mei").all()
    # the bundled command is cv2.omnidir in another process: the same numbers
    np.testing.assert_allclose(ext.rmse_heldout_px.values, ref.rmse_heldout_px.values, rtol=1e-4, atol=1e-6)


def test_bad_methods_table_is_located(tmp_path):
    from omnibench.errors import ConfigError

    text = suite_toml(**SPINE, rigs=RIGS, method_tables=[{"name": "x", "kind": "external", "comand": "true"}])
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(ConfigError, match=r"s.toml:\d+: .*comand"):
        load_suite(tmp_path / "s.toml")
