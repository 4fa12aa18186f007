"""Coded targets (AprilGrid, ChArUco): textures against OpenCV's own boards, Kalibr's point order and
YAML, and their ordered detectors on renders through a fisheye and a mirror (decoded only flipped)."""

import cv2
import numpy as np
import pytest

from omnibench.detect.aprilgrid import (decode_markers, detect_aprilgrid_points, detector_parameters, read_bits,
                                        tag_corner_ids)
from omnibench.detect.charuco import detect_charuco_points
from omnibench.errors import ConfigError
from omnibench.renderers.rigs import load_rig
from omnibench.renderers.targets import AprilGrid, Charuco, kalibr_target, load_target

FISHEYE = {"kind": "fisheye", "width": 640, "height": 480, "f": 150.0, "cx": 319.5, "cy": 239.5}
APRILGRID = {"kind": "aprilgrid", "tags": [4, 3], "tag_size_m": 0.06}
CHARUCO = {"kind": "charuco", "squares": [6, 5]}
APRILTAGS = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)


def test_charuco_texture_is_opencvs_board():
    t = Charuco({"border_m": 0.0})
    assert t.spec["squares"] == [8, 6] and t._k == 6  # 0.04 / 0.03 m, 7 bits: 1/6 bit puts every edge on texels
    front = t.front_image(per_bit=6)
    board = cv2.aruco.CharucoBoard((8, 6), 0.04, 0.03, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100))
    ref = board.generateImage((front.shape[1], front.shape[0]), marginSize=0, borderBits=1)
    assert front.shape == (6 * 56, 8 * 56)
    np.testing.assert_array_equal(front > 0.5, ref > 127)
    # corners: OpenCV's ids and coordinates, moved to the first inner corner
    np.testing.assert_allclose(t.points, board.getChessboardCorners() - [0.04, 0.04, 0.0], atol=1e-7)  # float32
    # the panel faces -z; its texture is the front view with x reversed (column 0 at x = xmax)
    (S, tex), = t.panels(64)
    x0, x1, y0, y1 = t.extent
    np.testing.assert_allclose(S @ [-1, -1, 0, 1], [x1, y0, 0, 1])
    np.testing.assert_allclose(S[:3, 2], [0, 0, -1])
    assert t.faces[0][1] @ t.view_axis == pytest.approx(1.0)
    per_bit = round(tex.shape[1] * t.bit / (x1 - x0))
    assert per_bit % t._k == 0
    np.testing.assert_array_equal(tex, t.front_image(per_bit=per_bit)[:, ::-1])


def test_aprilgrid_layout_is_kalibrs():
    t = AprilGrid()
    cols, rows, s, p = 6, 6, 0.088, 0.088 * 1.3
    pts = t.points
    assert pts.shape == (4 * cols * rows, 3)
    # Kalibr: point r * 2 cols + c at ((c // 2) pitch + (c % 2) size, (r // 2) pitch + (r % 2) size)
    np.testing.assert_allclose(pts[1], [s, 0, 0])
    np.testing.assert_allclose(pts[2 * cols], [0, s, 0])
    np.testing.assert_allclose(pts[2 * cols * 2 + 2], [p, p, 0])
    tc = t.tag_corners()
    np.testing.assert_array_equal(tc[0], [2 * cols, 2 * cols + 1, 1, 0])  # TL, TR, BR, BL seen from the front
    np.testing.assert_array_equal(tc, tag_corner_ids(cols, rows))
    # every tag corner is an X-junction: dark tag and corner square diagonally, light gaps between
    img = t.front_image(per_bit=4)
    x0, x1, y0, y1 = t.extent
    u = t.bit / 4

    def at(x, y):
        return img[int((y1 - y) / u), int((x - x0) / u)]

    d = 0.5 * t.gap
    for k in (0, 7, 2 * cols * 2 + 2, len(pts) - 1):
        x, y, _ = pts[k]
        vals = [at(x + a * d, y + b * d) for a, b in ((1, 1), (-1, -1), (1, -1), (-1, 1))]
        assert (vals[0] < 0.5) == (vals[1] < 0.5) != (vals[2] < 0.5) == (vals[3] < 0.5), (k, vals)


def test_aprilgrid_tags_decode_from_the_flat_texture():
    """Every tag reads as printed from the front (no flip), to its own id, with its corners on its points."""
    t = load_target({"kind": "aprilgrid", "tags": [6, 6]})
    per_bit, pad = 4, 20
    img = cv2.copyMakeBorder((t.front_image(per_bit) * 255).astype(np.uint8), pad, pad, pad, pad,
                             cv2.BORDER_CONSTANT, value=230)
    x0, x1, y0, y1 = t.extent
    u = t.bit / per_bit
    px = np.stack([(t.points[:, 0] - x0) / u - 0.5 + pad, (y1 - t.points[:, 1]) / u - 0.5 + pad], -1)
    tc = t.tag_corners()
    for tid in range(36):
        hit = read_bits(img, px[tc[tid]], APRILTAGS, 2, 0.0)
        assert hit is not None and hit[0] == tid and hit[2] == 0
        # the same tag seen mirror-reversed (its quad clockwise in the flipped image) is no tag
        quad = np.stack([img.shape[1] - 1 - px[tc[tid], 0], px[tc[tid], 1]], -1)[[1, 0, 3, 2]]
        assert read_bits(img[:, ::-1].copy(), quad, APRILTAGS, 2, 0.6) is None
    found = decode_markers(img, "DICT_APRILTAG_36h11", detector_parameters(2), 36, saddle=True, flips=(False,))
    assert sorted(found) == list(range(36))
    err = np.concatenate([np.linalg.norm(c - px[tc[i]], axis=1) for i, c in found.items()])
    assert err.max() < 0.05


def test_kalibr_target_yaml():
    assert kalibr_target(AprilGrid().to_dict()) == {"target_type": "aprilgrid", "tagCols": 6, "tagRows": 6,
                                                    "tagSize": 0.088, "tagSpacing": 0.3}
    assert kalibr_target({"inner_corners": [9, 6], "square_m": 0.04})["target_type"] == "checkerboard"
    with pytest.raises(ConfigError, match="aprilgrid and checkerboard"):
        kalibr_target(Charuco().to_dict())


def test_coded_target_errors():
    with pytest.raises(ConfigError, match="dictionary"):
        load_target({"kind": "charuco", "dictionary": "DICT_NOPE"})
    with pytest.raises(ConfigError, match="marker_m"):
        load_target({"kind": "charuco", "marker_m": 0.05})
    with pytest.raises(ConfigError, match="36h11"):
        load_target({"kind": "aprilgrid", "tags": [30, 30]})


def _mirror_rig():
    from pathlib import Path

    from omnibench.bench.suite import load_rig_file

    return load_rig_file(Path(__file__).parents[1] / "bench" / "rigs" / "hyper-central.toml")[1]


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    from omnibench.dataset import load_dataset
    from omnibench.renderers.render import render_dataset

    root = tmp_path_factory.mktemp("coded")
    out = {}
    for rig_name, rig in (("fisheye", load_rig(FISHEYE)), ("mirror", _mirror_rig())):
        for name, table in (("aprilgrid", APRILGRID), ("charuco", CHARUCO)):
            out[rig_name, name] = load_dataset(render_dataset(rig, load_target(table), 3, 5, root / f"{rig_name}-{name}",
                                                              spp=4))
    return out


DETECT = {"aprilgrid": detect_aprilgrid_points, "charuco": detect_charuco_points}


@pytest.mark.render
@pytest.mark.parametrize("rig_name", ["fisheye", "mirror"])
@pytest.mark.parametrize("name", ["aprilgrid", "charuco"])
def test_coded_targets_are_found_through_fisheye_and_mirror(renders, rig_name, name):
    ds = renders[rig_name, name]
    found = visible = 0
    errors = []
    for v in ds.views:
        gray = cv2.imread(str(ds.image_path(v)), cv2.IMREAD_GRAYSCALE)
        det = DETECT[name](gray, ds.target)
        assert det is not None and det.shape == (len(ds.points), 2)
        ok = np.all(np.isfinite(det), axis=1)
        vis = np.all(np.isfinite(v.q_true), axis=1)
        assert not (ok & ~vis).any()
        errors.append(np.linalg.norm(det[ok] - v.q_true[ok], axis=1))
        found, visible = found + ok.sum(), visible + vis.sum()
        # a mirror reverses the image: its tags decode only flipped; a fisheye's only as they are
        only = DETECT[name](gray, ds.target, flips=(rig_name == "fisheye",))
        assert only is None or not np.isfinite(only).any(), f"view {v.index} decoded the wrong way round"
    e = np.concatenate(errors)
    rms = float(np.sqrt(np.mean(e**2)))
    assert found >= 0.9 * visible, f"{found} of {visible} points found"
    assert rms <= 0.15 and e.max() < 1.0, f"{rms:.3f} px RMS, max {e.max():.2f}"


@pytest.mark.render
def test_observe_takes_ordered_rows_and_the_kalibr_files(renders, tmp_path):
    import yaml

    from omnibench.interop.export import export_kalibr, read_corners_csv
    from omnibench.observe import observe

    ds = renders["fisheye", "aprilgrid"]
    assert yaml.safe_load((ds.root / "kalibr_target.yaml").read_text())["target_type"] == "aprilgrid"
    obs = observe(ds, "images")
    assert len(obs.views) + len({d[0] for d in obs.dropped}) >= len(ds.views)
    for ov in obs.views:
        q_true = ds.views[ov.view].q_true[ov.point_ids]
        assert np.linalg.norm(ov.image_points - q_true, axis=1).max() < 0.5
        np.testing.assert_allclose(ov.object_points, ds.points[ov.point_ids])
    target = export_kalibr(ds, tmp_path / "kalibr")
    assert yaml.safe_load(target.read_text())["tagCols"] == 4
    corners = read_corners_csv(tmp_path / "kalibr" / "corners.csv")
    assert set(corners) == {v.index for v in ds.views}
    assert not (ds.root.parent / "fisheye-charuco" / "kalibr_target.yaml").exists()


def test_charuco_corners_are_a_regular_grid_for_the_priors():
    from omnibench.observe import target_priors

    assert target_priors(Charuco().points)["grid_target"] == {"cols": 7, "rows": 5, "spacing_m": 0.04}
    assert "grid_target" not in target_priors(AprilGrid().points)


def test_benchmark_variants_of_the_coded_targets():
    """The detector benchmark's variants: OpenCV's own corners and omnibench's, rows in point order."""
    from omnibench.detect.variants import detectors_for

    t = load_target({"kind": "aprilgrid", "tags": [3, 2]})
    img = cv2.copyMakeBorder((t.front_image(4) * 255).astype(np.uint8), 20, 20, 20, 20, cv2.BORDER_CONSTANT,
                             value=230)
    variants = {d.name: d for d in detectors_for("aprilgrid")}
    assert set(variants) == {"opencv-aprilgrid", "omnibench-aprilgrid"}
    for d in variants.values():
        rows = d.detect(img, t.to_dict())
        assert d.ordered and rows.shape == (24, 2) and np.isfinite(rows).all(), d.name
    assert {d.name for d in detectors_for("charuco")} == {"opencv-charuco", "omnibench-charuco"}


def _flat_aprilgrid(tags=(4, 3), per_bit=4, pad=20):
    """A 4 x 3 AprilGrid's texture, padded and lightly blurred, with its points' exact pixels."""
    t = load_target({"kind": "aprilgrid", "tags": list(tags)})
    img = cv2.copyMakeBorder((t.front_image(per_bit) * 255).astype(np.uint8), pad, pad, pad, pad,
                             cv2.BORDER_CONSTANT, value=230)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    x0, x1, y0, y1 = t.extent
    u = t.bit / per_bit
    px = np.stack([(t.points[:, 0] - x0) / u - 0.5 + pad, (y1 - t.points[:, 1]) / u - 0.5 + pad], -1)
    return t, img, px


@pytest.mark.parametrize("flipped", [False, True])
def test_aprilgrid_grid_pass_finds_undecodable_and_cut_tags(flipped):
    """Corners of a tag whose bits are unreadable, and of tags cut by the end of the image (past a
    fisheye's field of view: black), come from the decoded neighbours' layout, at the junctions; the
    corners next to the cut are not reported. On the mirror-reversed image alike."""
    t, img, px = _flat_aprilgrid()
    tc = t.tag_corners()
    inner = px[tc[5]]  # tag 5's bits painted black: its code no longer reads
    a, b = np.floor(inner.min(0) + 8).astype(int), np.ceil(inner.max(0) - 8).astype(int)
    img[a[1] : b[1], a[0] : b[0]] = img.min()
    cut = int(round(px[tc[0], 0].mean()))  # tags 0, 4, 8 cut in the middle: left of it no board
    img[:, :cut] = 0
    if flipped:
        img = np.ascontiguousarray(img[:, ::-1])
        px = np.stack([img.shape[1] - 1 - px[:, 0], px[:, 1]], -1)
    plain = detect_aprilgrid_points(img, t.to_dict(), grid=False)
    rows = detect_aprilgrid_points(img, t.to_dict())
    assert not np.isfinite(plain[tc[[0, 4, 5, 8]]]).any()  # none of them decodes
    ok = np.all(np.isfinite(rows), axis=1)
    lost = np.zeros(len(px), bool)
    lost[np.concatenate([tc[k][[0, 3]] for k in (0, 4, 8)])] = True  # TL, BL of the cut tags: no board there
    assert ok[~lost].all(), np.flatnonzero(~lost & ~ok)
    assert not ok[lost].any()
    err = np.linalg.norm(rows[ok] - px[ok], axis=1)
    assert err.max() < 0.1, err.max()


def test_aprilgrid_bits_read_along_bent_sides():
    """A tag whose sides bow by about a cell (a fisheye's rim) reads only with its cells placed
    along the bent sides (:func:`side_bows`), whose bows are measured to a fraction of a pixel."""
    from omnibench.detect.aprilgrid import side_bows

    t, img, px = _flat_aprilgrid(tags=(1, 1), per_bit=3, pad=20)
    quad = px[t.tag_corners()[0]]
    # bend: x moves by bow (1 - ((y - ym) / half)^2): 0 at the corners' rows, ``bow`` px midway
    ym, half, bow = quad[:, 1].mean(), np.ptp(quad[:, 1]) / 2, 2.5
    h, w = img.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    shift = bow * (1 - ((ys - ym) / half) ** 2)
    bent = cv2.remap(img, (xs - shift).astype(np.float32), ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    assert read_bits(img, quad, APRILTAGS, 2, 0.6)[0] == 0  # the straight tag reads
    assert read_bits(bent, quad, APRILTAGS, 2, 0.6) is None  # bent, its homography misplaces the cells
    b = side_bows(bent, quad)
    # OpenCV's corner order TL, TR, BR, BL: sides 1-2 and 3-0 are the vertical ones, moved by +bow in x
    np.testing.assert_allclose(b[[1, 3]], [[bow, 0], [bow, 0]], atol=0.15)
    np.testing.assert_allclose(b[[0, 2]], 0, atol=0.15)
    hit = read_bits(bent, quad, APRILTAGS, 2, 0.6, bows=b)
    assert hit is not None and hit[0] == 0
