"""Real image sets: toolbox corner files, the real-image detector, ``omnibench ingest``.

Tests that read ``../shared/real`` skip where it is absent.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from omnibench.dataset import load_dataset
from omnibench.errors import ConfigError
from omnibench.interop.ingest import (align_to, grid_symmetries, ingest, parse_board, read_toolbox_corners,
                                      target_points)
from omnibench.interop.real import REAL_SETS, default_shared
from omnibench.observe import observe

REPO = Path(__file__).resolve().parent.parent
SHARED = default_shared()
needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/real is not available")


def _toolbox_file(tmp_path, views, name="corners.json"):
    path = tmp_path / name
    path.write_text(json.dumps({"views": views}))
    return path


def _toolbox_view(image, cols, rows, square_mm, transpose=False):
    """A toolbox view in the toolboxes' X-major order; pixel = 100 + 10 * (col, row) + (0.25, 0.5), 1-based."""
    pix, board = [], []
    nx, ny = (rows, cols) if transpose else (cols, rows)
    for x in range(nx):
        for y in range(ny):
            col, row = (y, x) if transpose else (x, y)
            pix.append([100 + 10 * col + 0.25 + 1, 100 + 10 * row + 0.5 + 1])
            board.append([x * square_mm, y * square_mm, 0.0])
    return {"image": image, "pixels_xy_matlab_1based": pix, "board_points": board}


@pytest.mark.parametrize("text, expected", [("8x6", (8, 6)), ("7X6", (7, 6)), ("9*4", (9, 4))])
def test_parse_board(text, expected):
    assert parse_board(text) == expected


@pytest.mark.parametrize("text", ["8", "8x", "axb", "1x6", "8x6x2"])
def test_parse_board_rejects(text):
    with pytest.raises(ConfigError, match="COLSxROWS|2x2"):
        parse_board(text)


@pytest.mark.parametrize("transpose", [False, True])
def test_toolbox_corners_go_to_target_order(tmp_path, transpose):
    cols, rows, s = 5, 3, 30.0
    path = _toolbox_file(tmp_path, [_toolbox_view("a.png", cols, rows, s, transpose)])
    grids, info = read_toolbox_corners(path, cols, rows, s * 1e-3)
    q = grids["a.png"]
    ids = np.arange(cols * rows)
    if not transpose:  # pixel (0-based) = 100 + 10 * (col, row) + (0.25, 0.5)
        np.testing.assert_allclose(q, np.stack([100 + 10 * (ids % cols) + 0.25, 100 + 10 * (ids // cols) + 0.5], 1))
        assert info["transposed_views"] == []
    else:
        assert info["transposed_views"] == ["a.png"]
        assert np.all(np.isfinite(q))
    # target points: row by row, origin at the first inner corner, metres
    pts = target_points(cols, rows, s * 1e-3)
    np.testing.assert_allclose(pts[cols + 2], [2 * 0.03, 0.03, 0.0])


@pytest.mark.parametrize("cols, rows, square, match", [(6, 3, 0.03, "grid is 5 x 3"), (5, 3, 0.025, "mm grid")])
def test_toolbox_corners_checked_against_board(tmp_path, cols, rows, square, match):
    path = _toolbox_file(tmp_path, [_toolbox_view("a.png", 5, 3, 30.0)])
    with pytest.raises(ConfigError, match=match):
        read_toolbox_corners(path, cols, rows, square)


def test_grid_symmetries_and_alignment(rng):
    cols, rows = 4, 3
    ref = rng.normal(size=(cols * rows, 2)) * 50
    assert len(grid_symmetries(cols, rows)) == 4 and len(grid_symmetries(3, 3)) == 8
    for name, perm in grid_symmetries(cols, rows):
        shuffled = np.empty_like(ref)
        shuffled[perm] = ref  # shuffled[perm] == ref
        aligned, how = align_to(ref, shuffled, cols, rows)
        np.testing.assert_allclose(aligned, ref)


@needs_shared
@pytest.mark.parametrize("name", sorted(REAL_SETS))
def test_shared_corner_files_match_their_boards(name):
    board, square_mm = REAL_SETS[name]
    cols, rows = parse_board(board)
    grids, _ = read_toolbox_corners(SHARED / name / "corners.json", cols, rows, square_mm * 1e-3)
    assert grids and all(np.all(np.isfinite(q)) for q in grids.values())


@needs_shared
def test_detector_rejects_a_grid_shifted_onto_the_board_edge():
    """VMRImage6: findChessboardCornersSB alone returns a grid one column off (outer L-corners)."""
    import cv2

    from omnibench.detect.real_chessboard import detect_real

    folder = SHARED / "ocamcalib-vmr-catadioptric"
    gray = cv2.imread(str(folder / "images" / "VMRImage6.jpg"), cv2.IMREAD_GRAYSCALE)
    det = detect_real(gray, (7, 6))
    assert det.ok and det.attempt == "mask+clahe"
    assert "plain: rejected" in det.tried[0] and "not X-junctions" in det.tried[0]
    grids, _ = read_toolbox_corners(folder / "corners.json", 7, 6, 0.03)
    aligned, _ = align_to(grids["VMRImage6.jpg"], det.corners, 7, 6)
    d = np.linalg.norm(aligned - grids["VMRImage6.jpg"], axis=1)
    assert np.sqrt(np.mean(d ** 2)) < 0.4 and d.max() < 1.0


@needs_shared
def test_detector_finds_a_190_degree_board_through_a_perspective_patch():
    import cv2

    from omnibench.detect.real_chessboard import detect_real

    gray = cv2.imread(str(SHARED / "ocamcalib-fisheye190" / "images" / "Fisheye190deg8.jpg"), cv2.IMREAD_GRAYSCALE)
    det = detect_real(gray, (7, 6))
    assert det.ok and "perspective" in det.attempt
    assert det.n_seen >= 0.75 * 42
    assert det.circle is not None and 250 < det.circle[2] < 320  # the lens circle, about 283 px


@needs_shared
def test_ingest_with_toolbox_corners_and_detection(tmp_path):
    src = SHARED / "ocamcalib-vmr-catadioptric"
    folder = tmp_path / "set"
    (folder / "images").mkdir(parents=True)
    for name in ("VMRImage0.jpg", "VMRImage6.jpg"):
        (folder / "images" / name).symlink_to(src / "images" / name)
    corners = json.loads((src / "corners.json").read_text())
    corners["views"] = [v for v in corners["views"] if v["image"] in ("VMRImage0.jpg", "VMRImage6.jpg")]
    (folder / "corners.json").write_text(json.dumps(corners))

    out = tmp_path / "ds"
    ingest(folder, "7x6", 0.03, out, corners=folder / "corners.json")
    ds = load_dataset(out)
    assert ds.real and ds.image_size == (1024, 768) and len(ds.views) == 2
    assert ds.target["inner_corners"] == [7, 6] and ds.points.shape == (42, 3)
    assert all(v.T_rig_target is None and v.q_obs is not None for v in ds.views)
    assert ds.image_path(ds.views[0]).is_file()  # referenced, not copied
    assert not (out / "images").exists()
    summary = ds.meta["ingest"]["detection"]
    assert summary["detected"] == 2 and summary["detected_fraction"] == 1.0
    assert summary["corners_compared"] == 84 and summary["rms_to_toolbox_px"] < 0.3
    assert ds.meta["ingest"]["q_obs"] == "toolbox"
    # q_obs is the toolbox file minus one pixel
    grids, _ = read_toolbox_corners(folder / "corners.json", 7, 6, 0.03)
    np.testing.assert_allclose(ds.views[0].q_obs, grids["VMRImage0.jpg"], atol=1e-6)
    obs = observe(ds, "corners")
    assert len(obs.views) == 2 and all(len(v) == 42 for v in obs.views)

    out2 = tmp_path / "ds-detected"
    ingest(folder, "7x6", 0.03, out2, corners=folder / "corners.json", q_obs_source="detected")
    d2 = load_dataset(out2)
    np.testing.assert_allclose(d2.views[1].q_obs, np.array(ds.meta["views"][1]["q_detected"], float), atol=1e-6)


def test_ingest_errors(tmp_path):
    with pytest.raises(ConfigError, match="no images"):
        ingest(tmp_path, "7x6", 0.03, tmp_path / "out")
    with pytest.raises(ConfigError, match="needs a corner file"):
        ingest(tmp_path, "7x6", 0.03, tmp_path / "out", q_obs_source="toolbox")


@needs_shared
@pytest.mark.parametrize("name", sorted(REAL_SETS))
def test_committed_datasets_hold_the_toolbox_corners(name):
    """datasets/<set> (committed) agrees with ../shared/real/<set>/corners.json and finds its images."""
    ds = load_dataset(REPO / "datasets" / name)
    board, square_mm = REAL_SETS[name]
    cols, rows = parse_board(board)
    grids, _ = read_toolbox_corners(SHARED / name / "corners.json", cols, rows, square_mm * 1e-3)
    assert ds.real and ds.meta["ingest"]["q_obs"] == "toolbox"
    for v, raw in zip(ds.views, ds.meta["views"]):
        assert ds.image_path(v).is_file()
        expected = grids.get(raw["source_image"])
        if expected is None:
            assert v.q_obs is None
        else:
            np.testing.assert_allclose(v.q_obs, expected, atol=1e-6)


def test_cli_ingest_help_says_inner_corners(capsys):
    from omnibench.bench.cli import main

    with pytest.raises(SystemExit):
        main(["ingest", "--help"])
    assert "inner corners" in capsys.readouterr().out


def _board_image(cols=6, rows=4, square=24, margin=40, dark=30, light=220):
    """An axis-aligned chessboard of ``cols x rows`` inner corners inside a disc; corners at known pixels."""
    import cv2

    h = (rows + 1) * square + 2 * margin + 200
    w = (cols + 1) * square + 2 * margin + 200
    img = np.full((h, w), 8, np.uint8)
    cv2.circle(img, (w // 2, h // 2), min(h, w) // 2 - 4, 120, -1)  # the "lens circle"
    x0, y0 = w // 2 - (cols + 1) * square // 2, h // 2 - (rows + 1) * square // 2
    cv2.rectangle(img, (x0 - square, y0 - square), (x0 + (cols + 2) * square, y0 + (rows + 2) * square), light, -1)
    for i in range(cols + 1):
        for j in range(rows + 1):
            if (i + j) % 2 == 0:
                cv2.rectangle(img, (x0 + i * square, y0 + j * square),
                              (x0 + (i + 1) * square - 1, y0 + (j + 1) * square - 1), dark, -1)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    # inner corner (c, r) sits between pixels: x0 + (c + 1) * square - 0.5 in pixel-centre coordinates
    jj, ii = np.mgrid[0:rows, 0:cols]
    truth = np.stack([x0 + (ii.ravel() + 1) * square - 0.5, y0 + (jj.ravel() + 1) * square - 0.5], -1)
    return img, truth


def test_detector_on_a_synthetic_board():
    from omnibench.detect.real_chessboard import detect_real, lens_circle, screen_corners

    img, truth = _board_image()
    det = detect_real(img, (6, 4))
    assert det.ok and det.attempt == "plain" and det.n_seen == 24
    aligned, _ = align_to(truth, det.corners, 6, 4)
    assert np.abs(aligned - truth).max() < 0.1
    h, w = img.shape
    cx, cy, r = lens_circle(img)
    assert abs(cx - w / 2) < 2 and abs(cy - h / 2) < 2 and abs(r - (min(h, w) // 2 - 4)) < 3
    # the same grid shifted by one row onto the board's edge: L-junctions, rejected
    g = truth.reshape(4, 6, 2)
    shifted = np.concatenate([g[1:], g[-1:] + (g[-1:] - g[-2:-1])]).reshape(-1, 2)
    corners, why = screen_corners(img, shifted, 6, 4)
    assert corners is None and "last row" in why


def test_real_suites_load():
    from omnibench.bench.suite import load_suite

    suite = load_suite(REPO / "bench" / "suites" / "real.toml")
    assert {r.name for r in suite.rigs} == set(REAL_SETS)
    assert {o["mode"] for o in suite.observations} == {"corners", "images"}
    assert load_suite(REPO / "bench" / "suites" / "real-crossval.toml").spec["crossval"]["enabled"]


def _board_folder(folder, n=3, cols=6, rows=4):
    """``n`` images of one synthetic ``cols x rows`` board, turned and shifted a little, all the same size."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    img, _ = _board_image(cols, rows)
    h, w = img.shape
    for k in range(n):
        turn = cv2.getRotationMatrix2D((w / 2, h / 2), 6.0 * (k - 1), 1.0)
        turn[0, 2] += 8 * (k - 1)
        cv2.imwrite(str(folder / f"view{k}.png"), cv2.warpAffine(img, turn, (w, h), borderValue=8))
    return folder


@pytest.fixture
def plain_detector(monkeypatch):
    """The detector's first attempt only: an image without the board costs one finder call, not sixteen."""
    from omnibench.detect import real_chessboard

    monkeypatch.setattr(real_chessboard, "ATTEMPTS", real_chessboard.ATTEMPTS[:1])


def test_ingest_skips_unreadable_images(tmp_path, capsys, plain_detector):
    from omnibench.bench.cli import main

    folder = _board_folder(tmp_path / "set")
    (folder / "x.png").write_bytes(b"garbage bytes, not an image")
    (folder / "y.jpg").write_bytes(b"")
    out = tmp_path / "ds"
    assert main(["ingest", str(folder), "--board", "6x4", "--square-mm", "30", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "3 images (2 unreadable skipped: x.png, y.jpg)" in captured.out
    assert "detected the board in 3 (100 %)" in captured.out
    assert ("omnibench: warning: skipped x.png: OpenCV cannot decode it as an image (27 bytes; it does not "
            "start with the PNG signature)") in captured.err
    assert "omnibench: warning: skipped y.jpg: empty file" in captured.err
    ds = load_dataset(out)
    assert [raw["source_image"] for raw in ds.meta["views"]] == ["view0.png", "view1.png", "view2.png"]
    assert all(v.q_obs is not None and np.isfinite(v.q_obs).all() for v in ds.views)
    block = ds.meta["ingest"]
    assert [(s["image"], s["reason"][:13]) for s in block["skipped_images"]] == [("x.png", "OpenCV cannot"),
                                                                                 ("y.jpg", "empty file")]
    assert block["detection"]["images"] == 3 and block["detection"]["unreadable_images"] == 2
    assert block["warnings"] == []


def test_ingest_of_unreadable_images_only_writes_nothing(tmp_path):
    (tmp_path / "set").mkdir()
    (tmp_path / "set" / "x.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(ConfigError, match=r"none of its 1 images could be read \(x.png: OpenCV cannot decode"):
        ingest(tmp_path / "set", "6x4", 0.03, tmp_path / "ds")
    assert not (tmp_path / "ds").exists()


def test_ingest_board_counted_in_squares_is_an_error_with_a_hint(tmp_path, capsys, plain_detector):
    """--board 7x5 for a board of 7 x 5 squares (6x4 inner corners): no board found, exit 2, the right count named."""
    from omnibench.bench.cli import main

    folder = _board_folder(tmp_path / "set")
    out = tmp_path / "ds"
    assert main(["ingest", str(folder), "--board", "7x5", "--square-mm", "30", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("omnibench: error: no 7x5 chessboard found in any of the 3 images of ")
    assert "--board COLSxROWS counts inner corners, the squares minus one" in err
    assert "a board of 7 x 5 squares is --board 6x4" in err
    assert err.rstrip().endswith("found with --board 6x4 in 3 of 3 tried images: did you count squares?")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_ingest_board_in_few_images_is_a_warning(tmp_path, capsys, plain_detector):
    import cv2

    folder = _board_folder(tmp_path / "set", n=1)
    shape = cv2.imread(str(folder / "view0.png"), cv2.IMREAD_GRAYSCALE).shape
    rng = np.random.default_rng(2)
    for k in range(5):  # no board in these
        cv2.imwrite(str(folder / f"wall{k}.png"), rng.integers(100, 140, size=shape, dtype=np.uint8))
    ds = load_dataset(ingest(folder, "6x4", 0.03, tmp_path / "ds").parent)
    warnings = ds.meta["ingest"]["warnings"]
    assert len(warnings) == 1
    assert warnings[0].startswith("the 6x4 chessboard was found in only 1 of 6 images (17 %)")
    assert warnings[0].endswith("not found with --board 5x3 either (5 images tried)")
    assert f"omnibench: warning: {warnings[0]}" in capsys.readouterr().err
    assert sum(v.q_obs is not None for v in ds.views) == 1
