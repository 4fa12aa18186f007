"""Exports and imports: dataset layouts, OpenCV FileStorage YAML, Kalibr camchain, the external method."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from omnibench.conventions import make_T, rotvec_to_matrix
from omnibench.dataset import load_dataset
from omnibench.errors import CalibrationFailed, ConfigError
from omnibench.interop.calibio import (KALIBR_MODELS, OPENCV_MODELS, from_camchain, read_calibration,
                                       to_camchain, write_camchain, write_opencv_yaml)
from omnibench.interop.export import (export_corners_csv, export_kalibr, export_ocamcalib, read_corners_csv,
                                      write_observations_folder)
from omnibench.interop.ingest import dumps_compact, ingest, target_points
from omnibench.methods import METHODS
from omnibench.methods.base import Calibration
from omnibench.methods.external import ExternalMethod
from omnibench.methods.models import MODELS
from omnibench.observations import Observations, ViewObservation

# one plausible parameter set per model that a file format can carry
PARAMS = {
    "mei": {"fx": 300.5, "fy": 301.25, "cx": 640.125, "cy": 512.75, "xi": 1.1, "k1": -0.12, "k2": 0.013,
            "p1": 1.5e-4, "p2": -2.5e-4, "s": 0.0},
    "ucm": {"fx": 300.5, "fy": 301.25, "cx": 640.125, "cy": 512.75, "xi": 0.95},
    "kannala-brandt": {"fx": 190.5, "fy": 190.25, "cx": 376.5, "cy": 240.25, "k1": 0.012, "k2": -0.0021,
                       "k3": 3.1e-4, "k4": -1.7e-5},
    "double-sphere": {"fx": 155.0, "fy": 155.5, "cx": 376.0, "cy": 240.0, "xi": -0.21, "alpha": 0.59},
    "eucm": {"fx": 250.0, "fy": 250.5, "cx": 376.0, "cy": 240.0, "alpha": 0.62, "beta": 1.07},
    "pinhole-radtan": {"fx": 500.0, "fy": 501.0, "cx": 320.0, "cy": 240.0, "k1": -0.28, "k2": 0.07,
                       "p1": 1e-3, "p2": -2e-4, "k3": 0.0},
    "pinhole-rational": {"fx": 500.0, "fy": 501.0, "cx": 320.0, "cy": 240.0, "k1": -0.28, "k2": 0.07,
                         "p1": 1e-3, "p2": -2e-4, "k3": 0.01, "k4": 0.1, "k5": -0.02, "k6": 0.003},
    "fov": {"fx": 250.0, "fy": 250.5, "cx": 376.0, "cy": 240.0, "w": 0.93},
}
POSES = {2: make_T(rotvec_to_matrix([0.1, -0.2, 0.3]), [0.05, -0.1, 0.6]),
         7: make_T(rotvec_to_matrix([-0.4, 0.1, 2.0]), [-0.2, 0.15, 0.9])}


def _calibration(model, poses=None):
    return Calibration(method="test", model=model, params=dict(PARAMS[model]), T_cam_target=poses or {})


# ---------------------------------------------------------------- OpenCV FileStorage


@pytest.mark.parametrize("model", OPENCV_MODELS)
def test_opencv_yaml_round_trip(tmp_path, model):
    if model not in MODELS:
        pytest.skip(f"model {model} not registered")
    cal = _calibration(model, POSES)
    path = write_opencv_yaml(cal, tmp_path / "cal.yaml", (1280, 1024), rms=0.25)
    back = read_calibration(path)
    assert back.model == model and back.info["format"] == "opencv-yaml"
    assert back.info["image_size"] == (1280, 1024)
    assert set(back.params) == set(cal.params)
    for k, v in cal.params.items():
        assert back.params[k] == pytest.approx(v, rel=1e-15, abs=1e-15), k
    assert sorted(back.T_cam_target) == sorted(POSES)
    for i, T in POSES.items():
        np.testing.assert_allclose(back.T_cam_target[i], T, atol=1e-14)


def test_opencv_yaml_keys_are_opencvs(tmp_path):
    write_opencv_yaml(_calibration("mei"), tmp_path / "omni.yaml", (1280, 1024))
    fs = cv2.FileStorage(str(tmp_path / "omni.yaml"), cv2.FILE_STORAGE_READ)
    K, D, xi = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat(), fs.getNode("xi").real()
    fs.release()
    assert K.shape == (3, 3) and K[0, 0] == 300.5 and K[1, 2] == 512.75 and D.shape == (1, 4) and xi == 1.1
    write_opencv_yaml(_calibration("kannala-brandt"), tmp_path / "fish.yaml", (752, 480))
    fs = cv2.FileStorage(str(tmp_path / "fish.yaml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("fisheye_model").real() == 1 and fs.getNode("distortion_coefficients").mat().shape == (4, 1)
    fs.release()


def test_reads_an_opencv4_omni_calibration_sample_file(tmp_path):
    """The layout opencv_contrib's omni_calibration sample writes (OpenCV 4: %YAML:1.0, 1x4 D, used_imgs)."""
    text = """%YAML:1.0
---
calibration_time: "Fri Dec 12 10:00:00 2025"
nFrames: 2
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 286.8, 0.01, 515.5, 0., 286.3, 384.8, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 4
   dt: d
   data: [ 0.0898, 0.0449, 0.00104, 0.0019 ]
xi: 1.176
used_imgs:
   - "VMRImage0.jpg"
   - "VMRImage1.jpg"
rms: 0.334
"""
    (tmp_path / "sample.yml").write_text(text)
    cal = read_calibration(tmp_path / "sample.yml")
    assert cal.model == "mei" and cal.params["xi"] == 1.176 and cal.params["s"] == 0.01
    assert cal.params["p2"] == 0.0019 and cal.T_cam_target == {}


def test_opencv_yaml_refuses_models_opencv_lacks(tmp_path):
    if "double-sphere" not in MODELS:
        pytest.skip("no double-sphere model")
    with pytest.raises(ConfigError, match="OpenCV has no model"):
        write_opencv_yaml(_calibration("double-sphere"), tmp_path / "x.yaml")


# ---------------------------------------------------------------- Kalibr camchain


@pytest.mark.parametrize("model", sorted(KALIBR_MODELS))
def test_camchain_dict_round_trip(model):
    params = PARAMS[model]
    doc = to_camchain(model, params, (752, 480))
    cam = doc["cam0"]
    assert cam["resolution"] == [752, 480] and cam["rostopic"] == "/cam0/image_raw"
    back_model, back, res = from_camchain(doc, registered=list(KALIBR_MODELS))
    assert back_model == model and res == (752, 480)
    assert back == pytest.approx(params)


@pytest.mark.parametrize("model", sorted(KALIBR_MODELS))
def test_camchain_file_round_trip(tmp_path, model):
    if model not in MODELS:
        pytest.skip(f"model {model} not registered")
    path = write_camchain(_calibration(model), tmp_path / "camchain.yaml", (752, 480))
    back = read_calibration(path)
    assert back.model == model and back.info["format"] == "kalibr-camchain"
    assert back.params == pytest.approx(PARAMS[model], rel=1e-15)


def test_camchain_layout_is_kalibrs():
    cam = to_camchain("mei", PARAMS["mei"], (1280, 1024))["cam0"]
    assert cam["camera_model"] == "omni" and cam["distortion_model"] == "radtan"
    assert cam["intrinsics"] == [1.1, 300.5, 301.25, 640.125, 512.75]  # xi fu fv pu pv
    ds = to_camchain("double-sphere", PARAMS["double-sphere"], (752, 480))["cam0"]
    assert ds["camera_model"] == "ds" and ds["intrinsics"][:2] == [-0.21, 0.59]  # xi alpha fu fv pu pv
    eu = to_camchain("eucm", PARAMS["eucm"], (752, 480))["cam0"]
    assert eu["intrinsics"][:2] == [0.62, 1.07]  # alpha beta fu fv pu pv
    kb = to_camchain("kannala-brandt", PARAMS["kannala-brandt"], (752, 480))["cam0"]
    assert (kb["camera_model"], kb["distortion_model"]) == ("pinhole", "equidistant")


def test_camchain_refuses_what_kalibr_cannot_hold():
    with pytest.raises(ConfigError, match="no s"):
        to_camchain("mei", {**PARAMS["mei"], "s": 0.3}, (10, 10))
    with pytest.raises(ConfigError, match="no Kalibr model"):
        to_camchain("scaramuzza", {}, (10, 10))
    with pytest.raises(ConfigError, match="omnibench reads"):
        from_camchain({"cam0": {"camera_model": "omni", "intrinsics": [1, 2, 3, 4, 5],
                                "distortion_model": "equidistant", "distortion_coeffs": [0, 0, 0, 0]}})
    # omni-none without a ucm model: a mei model with zero distortion
    model, params, _ = from_camchain(to_camchain("ucm", PARAMS["ucm"], (8, 8)), registered=["mei"])
    assert model == "mei" and params["k1"] == 0 and params["xi"] == 0.95


# ---------------------------------------------------------------- dataset exports


def _fake_real_dataset(tmp_path, n_views=3, cols=5, rows=4, square=0.03):
    """A small real-style dataset: synthetic board images (random pixels) and known q_obs."""
    rng = np.random.default_rng(3)
    img_dir = tmp_path / "imgs"
    img_dir.mkdir()
    views = []
    for k in range(n_views):
        cv2.imwrite(str(img_dir / f"v{k}.png"), rng.integers(0, 255, size=(48, 64), dtype=np.uint8))
        q = rng.uniform(5, 60, size=(cols * rows, 2)).round(4)
        qj = [[float(u), float(v)] for u, v in q]
        if k == 1:
            qj[3] = None
        views.append({"image": f"../imgs/v{k}.png", "q_obs": qj})
    views.append({"image": "../imgs/v0.png"})  # a view without corners
    root = tmp_path / "ds"
    root.mkdir()
    doc = {"schema": "omnibench.dataset/1", "real": True, "rig": {"kind": "real", "camera": "test"},
           "central": None, "image_size": [64, 48],
           "target": {"kind": "chessboard", "inner_corners": [cols, rows], "square_m": square,
                      "points": target_points(cols, rows, square).tolist()},
           "views": views}
    (root / "dataset.json").write_text(dumps_compact(doc))
    return load_dataset(root)


def test_corners_csv_round_trip(tmp_path):
    ds = _fake_real_dataset(tmp_path)
    path = export_corners_csv(ds, tmp_path / "out" / "corners.csv")
    back = read_corners_csv(path)
    assert sorted(back) == [0, 1, 2]
    for v in ds.views[:3]:
        ids, obj, img = back[v.index]
        seen = np.flatnonzero(np.all(np.isfinite(v.q_obs), axis=1))
        np.testing.assert_array_equal(ids, seen)
        np.testing.assert_array_equal(img, v.q_obs[seen])
        np.testing.assert_array_equal(obj, ds.points[seen])


def test_ocamcalib_export_ingests_back(tmp_path):
    ds = _fake_real_dataset(tmp_path)
    board = export_ocamcalib(ds, tmp_path / "ocam")
    text = board.read_text()
    assert "squares_along_x: 6" in text and "square_size_mm: 30" in text
    assert sorted(p.name for p in (tmp_path / "ocam").glob("*.bmp")) == ["img1.bmp", "img2.bmp", "img3.bmp",
                                                                        "img4.bmp"]
    back = load_dataset(ingest(tmp_path / "ocam", "5x4", 0.03, tmp_path / "back",
                               corners=tmp_path / "ocam" / "corners.json", detect=False).parent)
    assert len(back.views) == 4
    for a, b in zip(ds.views, back.views):
        if a.q_obs is None:
            assert b.q_obs is None
        else:
            np.testing.assert_allclose(b.q_obs, a.q_obs, atol=1e-9)


def test_kalibr_export(tmp_path):
    import yaml

    ds = _fake_real_dataset(tmp_path)
    target = export_kalibr(ds, tmp_path / "kalibr")
    doc = yaml.safe_load(target.read_text())
    assert doc == {"target_type": "checkerboard", "targetCols": 5, "targetRows": 4,
                   "rowSpacingMeters": 0.03, "colSpacingMeters": 0.03}
    stamps = sorted(int(p.stem) for p in (tmp_path / "kalibr" / "cam0").glob("*.png"))
    assert stamps == [1_000_000_000, 2_000_000_000, 3_000_000_000, 4_000_000_000]
    img = cv2.imread(str(tmp_path / "kalibr" / "cam0" / "1000000000.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(img, cv2.imread(str(ds.image_path(ds.views[0])), cv2.IMREAD_GRAYSCALE))


def test_cli_export_and_convert(tmp_path, capsys):
    from omnibench.bench.cli import main

    ds = _fake_real_dataset(tmp_path)
    assert main(["export", str(ds.root), "--format", "csv", "--out", str(tmp_path / "csv")]) == 0
    assert (tmp_path / "csv" / "corners.csv").is_file()
    write_opencv_yaml(_calibration("mei"), tmp_path / "cal.yaml", (1280, 1024))
    assert main(["convert-calibration", str(tmp_path / "cal.yaml"), "--to", "kalibr",
                 "--out", str(tmp_path / "cc.yaml")]) == 0
    assert main(["convert-calibration", str(tmp_path / "cc.yaml"), "--to", "opencv",
                 "--out", str(tmp_path / "cal2.yaml")]) == 0
    assert read_calibration(tmp_path / "cal2.yaml").params == pytest.approx(PARAMS["mei"])


def _results_table(tmp_path, rows, image_size=(752, 480)):
    """A results folder with ``rows`` (method, model, status, params or None) and its dataset's image size."""
    import pandas as pd

    res = tmp_path / "res"
    (res / "datasets" / "cam-rep0").mkdir(parents=True)
    (res / "datasets" / "cam-rep0" / "dataset.json").write_text(json.dumps({"image_size": list(image_size)}))
    table = [{"rig": rig, "obs_mode": "corners", "method": m, "model": mod, "repetition": 0, "sigma_px": 0.0,
              "status": st, "reason": "it diverged" if st != "ok" else None,
              "params": json.dumps(par) if par is not None else None}
             for rig, m, mod, st, par in rows]
    pd.DataFrame(table).to_parquet(res / "results.parquet")
    return res


def test_export_calibrations_from_results(tmp_path):
    from omnibench.interop.cli import export_calibrations

    res = _results_table(tmp_path, [("cam", "opencv-omnidir", "mei", "ok", PARAMS["mei"]),
                                    ("cam", "opencv-fisheye", "kannala-brandt", "ok", PARAMS["kannala-brandt"]),
                                    ("cam", "opencv-fisheye", "kannala-brandt", "failed", None)])
    report = export_calibrations(res, tmp_path / "cals")
    assert sorted(p.name for p in report.written) == ["cam__corners__opencv-fisheye__rep0.camchain.yaml",
                                                      "cam__corners__opencv-fisheye__rep0.opencv.yaml",
                                                      "cam__corners__opencv-omnidir__rep0.camchain.yaml",
                                                      "cam__corners__opencv-omnidir__rep0.opencv.yaml"]
    assert all(p.is_file() for p in report.written)
    assert [(r.stem, r.reason) for r in report.skipped] == [
        ("cam__corners__opencv-fisheye__rep0", "status failed: it diverged")]
    # two ok rows with the same stem (settings the stem does not name) do not overwrite each other's files
    res2 = _results_table(tmp_path / "twice", [("cam", "opencv-omnidir", "mei", "ok", PARAMS["mei"])] * 2)
    assert [r.stem for r in export_calibrations(res2, tmp_path / "cals2").rows] == [
        "cam__corners__opencv-omnidir__rep0", "cam__corners__opencv-omnidir__rep0__2"]


SCARAMUZZA_FISHEYE = {"fx": 230.1, "fy": 230.2, "cx": 511.6, "cy": 383.6, "a2": -0.3613, "a3": 0.05521,
                      "a4": -0.05315, "a5": 0.0, "a6": 0.0}  # fisheye-180 of the quick suite, rounded
SCARAMUZZA_MIRROR = {"fx": 134.9, "fy": 135.2, "cx": 483.2, "cy": 414.5, "a2": -0.2357, "a3": -0.009663,
                     "a4": 0.002906, "a5": 0.0, "a6": 0.0}  # hyper-misaligned of the quick suite, rounded


def _pixel_grid(size, n=(33, 25)):
    u, v = np.meshgrid(np.linspace(0, size[0] - 1, n[0]), np.linspace(0, size[1] - 1, n[1]))
    return np.stack([u.ravel(), v.ravel()], axis=-1)


@pytest.mark.parametrize("params", [SCARAMUZZA_FISHEYE, SCARAMUZZA_MIRROR], ids=["fisheye", "mirror"])
def test_ocamcalib_file_reproduces_the_scaramuzza_projection(tmp_path, params):
    """calib_results.txt read back: the model's projection to < 1e-6 px on a grid over the whole image."""
    from omnibench.interop.ocamcalib_file import ocam_cam2world, ocam_world2cam, read_calib_results
    from omnibench.interop.ocamcalib_file import write_calib_results

    size = (1024, 768)
    model = MODELS.get("scaramuzza")
    vec = np.array([params[n] for n in model.param_names])
    path = write_calib_results(Calibration(method="t", model="scaramuzza", params=dict(params)),
                               tmp_path / "calib_results.txt", size)
    back = read_calibration(path)
    assert back.model == "scaramuzza" and back.info["format"] == "ocamcalib" and back.info["image_size"] == size
    assert back.params == pytest.approx(params, rel=1e-14, abs=1e-15)
    q = _pixel_grid(size)
    rays, ok = model.unproject(vec, q)
    assert ok.all()
    q_back, ok_back = model.project(np.array([back.params[n] for n in model.param_names]), rays)
    assert ok_back.all() and np.abs(q_back - q).max() < 1e-6
    # the file's own equations (OCamCalib's cam2world: the direct polynomial, exact; world2cam: the fitted
    # inverse polynomial, within the error the file states, and under 1e-6 px for the fisheye)
    ocam = read_calib_results(path)
    np.testing.assert_allclose(ocam_cam2world(ocam, q), rays, atol=1e-12)
    err = np.abs(ocam_world2cam(ocam, rays) - q).max()
    stated = float(ocam.comments[0].split("largest error ")[1].split(" px")[0])
    assert err <= 1.5 * stated + 1e-12 and err < (1e-6 if params is SCARAMUZZA_FISHEYE else 1e-4)


def test_ocamcalib_file_layout(tmp_path):
    """The toolbox's layout: five commented blocks; OCamCalib's a0 = -fx, a1 = 0, centre (row, column), c = fy/fx."""
    from omnibench.interop.ocamcalib_file import HEADERS, write_calib_results

    p = SCARAMUZZA_FISHEYE
    path = write_calib_results(Calibration(method="t", model="scaramuzza", params=dict(p)),
                               tmp_path / "calib_results.txt", (1024, 768))
    lines = path.read_text().splitlines()
    comments = [line for line in lines if line.startswith("#")]
    assert tuple(comments[:5]) == HEADERS and comments[5].startswith("#omnibench:")
    data = [line.split() for line in lines if line and not line.startswith("#")]
    assert [len(d) for d in data[2:]] == [2, 3, 2]
    pol = [float(x) for x in data[0][1:]]
    assert int(data[0][0]) == len(pol) == 5 and pol[0] == -p["fx"] and pol[1] == 0.0
    assert pol[2] == pytest.approx(-p["a2"] / p["fx"], rel=1e-15)
    assert pol[4] == pytest.approx(-p["a4"] / p["fx"] ** 3, rel=1e-15)
    assert int(data[1][0]) == len(data[1]) - 1
    assert [float(x) for x in data[2]] == [p["cy"], p["cx"]]
    assert [float(x) for x in data[3]] == [p["fy"] / p["fx"], 0.0, 0.0]
    assert data[4] == ["768", "1024"]


def _with_block(text, header_start, numbers):
    """``text`` with the numbers line after the comment starting ``header_start`` replaced."""
    lines = text.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith(header_start))
    lines[i + 2] = numbers
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("edit, match", [
    (lambda t: _with_block(t, "#affine", "1.0 0.001 0.0"), "no affine terms d, e"),
    (lambda t: _with_block(t, "#polynomial coefficients for the DIRECT", "3 -230 0.5 0.001"), "a1 = 0"),
    (lambda t: _with_block(t, "#polynomial coefficients for the DIRECT", "3 230 0 0.001"), "a0 < 0"),
    (lambda t: _with_block(t, "#polynomial coefficients for the DIRECT", "8 -230 0 0 0 0 0 0 1e-20"), "degree 7"),
    (lambda t: t.split("#center")[0], "the centre .* the file ends after 0"),
    (lambda t: _with_block(t, "#image size", "768 abc"), "not a number"),
])
def test_ocamcalib_file_errors(tmp_path, edit, match):
    from omnibench.interop.ocamcalib_file import write_calib_results

    path = write_calib_results(Calibration(method="t", model="scaramuzza", params=dict(SCARAMUZZA_FISHEYE)),
                               tmp_path / "calib_results.txt", (1024, 768))
    path.write_text(edit(path.read_text()))
    with pytest.raises(ConfigError, match=match):
        read_calibration(path)


def test_export_calibrations_lists_every_skipped_row(tmp_path, capsys):
    import csv

    from omnibench.bench.cli import main
    from omnibench.interop.ocamcalib_file import read_calib_results

    radtan_k3 = {**PARAMS["pinhole-radtan"], "k3": 0.02}
    res = _results_table(tmp_path, [
        ("cam", "scaramuzza-2006", "scaramuzza", "ok", SCARAMUZZA_FISHEYE),
        ("cam", "gasparini-2009", "ucm-tilt-brown", "ok", {"fx": 1.0}),
        ("cam", "jeng-tsai-2008", "hyperbolic-noncentral", "ok", {"a": 1.0}),
        ("cam", "opencv-pinhole", "pinhole-radtan", "ok", radtan_k3),
        ("other", "ba-double-sphere", "double-sphere", "ok", PARAMS["double-sphere"]),  # no image size
        ("cam", "opencv-fisheye", "kannala-brandt", "failed", None)], image_size=(1024, 768))
    out = tmp_path / "cals"
    assert main(["export-calibrations", str(res), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    err = captured.err
    assert "skipped cam__corners__gasparini-2009__rep0: no file format holds model ucm-tilt-brown" in err
    assert "skipped cam__corners__jeng-tsai-2008__rep0: no file format holds model hyperbolic-noncentral" in err
    assert "skipped other__corners__ba-double-sphere__rep0: Kalibr camchain: no image size" in err
    assert "skipped cam__corners__opencv-fisheye__rep0: status failed: it diverged" in err
    assert ("cam__corners__opencv-pinhole__rep0: wrote cam__corners__opencv-pinhole__rep0.opencv.yaml; "
            "not written: Kalibr camchain: Kalibr's pinhole-radtan has no k3") in err
    assert "wrote 2 files for 2 of 6 rows" in captured.out and "skipped 4 rows" in captured.out
    with open(out / "index.csv", newline="") as f:
        index = {r["stem"]: r for r in csv.DictReader(f)}
    assert len(index) == 6 and sum(r["skipped"] == "1" for r in index.values()) == 4
    assert index["cam__corners__gasparini-2009__rep0"]["reason"].startswith("no file format holds model")
    assert "has no k3" in index["cam__corners__opencv-pinhole__rep0"]["refused_by"]
    ocam_name = "cam__corners__scaramuzza-2006__rep0.calib_results.txt"
    assert index["cam__corners__scaramuzza-2006__rep0"]["files"] == ocam_name
    assert read_calib_results(out / ocam_name).image_size == (1024, 768)


def test_cli_convert_calibration_ocamcalib(tmp_path, capsys):
    from omnibench.bench.cli import main
    from omnibench.interop.ocamcalib_file import write_calib_results

    src = write_calib_results(Calibration(method="t", model="scaramuzza", params=dict(SCARAMUZZA_FISHEYE)),
                              tmp_path / "calib_results.txt", (1024, 768))
    assert main(["convert-calibration", str(src), "--to", "ocamcalib", "--out", str(tmp_path / "again.txt")]) == 0
    assert read_calibration(tmp_path / "again.txt").params == pytest.approx(SCARAMUZZA_FISHEYE, rel=1e-14)
    capsys.readouterr()
    assert main(["convert-calibration", str(src), "--to", "opencv", "--out", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("omnibench: error: OpenCV YAML: OpenCV has no model for 'scaramuzza'")
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    write_opencv_yaml(_calibration("mei"), tmp_path / "mei.yaml", (1280, 1024))
    assert main(["convert-calibration", str(tmp_path / "mei.yaml"), "--to", "ocamcalib",
                 "--out", str(tmp_path / "y.txt")]) == 2
    assert "holds the scaramuzza model, not 'mei'" in capsys.readouterr().err


# ---------------------------------------------------------------- the external method


def _observations(n_views=6, seed=5):
    """Exact projections of a board through a Mei camera (no noise): any fit must reach ~0 px."""
    cal = _calibration("mei")
    cols, rows, square = 6, 5, 0.04
    pts = target_points(cols, rows, square)
    rng = np.random.default_rng(seed)
    views = []
    for k in range(n_views):
        R = rotvec_to_matrix(rng.normal(scale=0.35, size=3))
        t = np.array([rng.uniform(-0.15, 0.05), rng.uniform(-0.15, 0.05), rng.uniform(0.35, 0.5)])
        q, ok = cal.project_view(make_T(R, t), pts)
        assert ok.all()
        views.append(ViewObservation(k, pts, q, np.arange(len(pts))))
    return Observations(image_size=(1280, 1024), views=views,
                        target={"kind": "chessboard", "inner_corners": [cols, rows], "square_m": square},
                        mode="points")


def test_observations_folder_is_a_dataset(tmp_path):
    obs = _observations(3)
    ds = load_dataset(write_observations_folder(obs, tmp_path / "in").parent)
    assert ds.real and ds.image_size == (1280, 1024) and [m["view"] for m in ds.meta["views"]] == [0, 1, 2]
    np.testing.assert_allclose(ds.views[1].q_obs, obs.views[1].image_points)
    assert (tmp_path / "in" / "corners.csv").is_file() and (tmp_path / "in" / "target.yaml").is_file()


def test_external_default_matches_in_process_opencv():
    obs = _observations()
    ext = METHODS.get("external")()
    cal = ext.calibrate(obs)
    ref = METHODS.get("opencv-omnidir")().calibrate(obs)
    assert cal.method == "external" and cal.model == "mei"
    assert cal.params == pytest.approx(ref.params, rel=1e-6, abs=1e-9)
    assert cal.info["poses"].startswith("estimated") and len(cal.T_cam_target) == len(obs.views)
    assert cal.info["rmse_train_px"] == pytest.approx(ref.info["rmse_train_px"], rel=1e-3, abs=1e-6)


def test_external_from_a_suite_table_writing_a_camchain(tmp_path):
    obs = _observations()
    src = write_camchain(_calibration("mei"), tmp_path / "truth.yaml", (1280, 1024))
    m = ExternalMethod.from_table({"name": "truth-oracle", "kind": "external", "model": "mei", "timeout_s": 30,
                                   "command": ["cp", str(src), "{output}/camchain.yaml"]})
    assert m.name == "truth-oracle" and m.model == "mei"
    cal = m.calibrate(obs)
    assert cal.method == "truth-oracle" and cal.info["format"] == "kalibr-camchain"
    assert cal.params == pytest.approx(PARAMS["mei"])
    assert cal.info["rmse_train_px"] < 1e-6  # the true camera, poses solved by omnibench


@pytest.mark.parametrize("command, match", [
    ("exit 3", "exited with status 3"),
    ("echo 'no such corners' >&2; exit 1", "no such corners"),
    ("sleep 30", "past its 1 s limit"),
    ("true", "wrote no calibration file"),
    ("echo garbage > {output}/calibration.yaml", "unreadable calibration file"),
    ("cp {input}/nothing {output}/ {nope}", "bad placeholder"),
])
def test_external_failures_are_calibration_failures(command, match):
    with pytest.raises(CalibrationFailed, match=match):
        ExternalMethod(command, name="x", timeout_s=1).calibrate(_observations(3))


def test_external_declared_model_is_checked(tmp_path):
    src = tmp_path / "kb.yaml"
    write_opencv_yaml(_calibration("kannala-brandt"), src, (1280, 1024))
    with pytest.raises(CalibrationFailed, match="declared model mei"):
        ExternalMethod(f"cp {src} {{output}}/calibration.yaml", model="mei").calibrate(_observations(3))


@pytest.mark.parametrize("table, match", [
    ({"name": "a"}, "needs a command"),
    ({"name": "a", "command": "x", "timeout": 3}, "unknown field methods.timeout"),
    ({"name": "a", "command": "x", "model": "nope"}, "unknown camera model"),
    ({"name": "a", "command": "x", "timeout_s": 0}, "positive"),
])
def test_external_table_errors(table, match):
    with pytest.raises(ConfigError, match=match):
        ExternalMethod.from_table(table)


def test_example_calibrator_is_standalone():
    """The example tool imports nothing of omnibench (it stands for a user's own tool)."""
    import ast
    import inspect

    from omnibench.interop import example_calibrator

    tree = ast.parse(inspect.getsource(example_calibrator))
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "." for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert names and not [n for n in names if n.startswith(("omnibench", "."))]
