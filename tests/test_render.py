"""Renders agree with the rigs' exact geometry."""

import numpy as np
import pytest

from omnibench.dataset import SCHEMA, load_dataset
from omnibench.observe import observe
from omnibench.renderers.mitsuba_env import find_libllvm, mitsuba
from omnibench.renderers.render import render_dataset
from omnibench.renderers.targets import Chessboard

from omnibench.conventions import normalize

from rigcases import RIG_EXAMPLES, make_rig

pytestmark = pytest.mark.render

CASES = [("hypercatadioptric", "central"), ("hypercatadioptric", "misaligned"), ("fisheye", "equidistant-180")]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("render")
    out = {}
    for kind, example in CASES:
        out[(kind, example)] = load_dataset(
            render_dataset(make_rig(kind, example), Chessboard(), 5, seed=11, out_dir=root / f"{kind}-{example}")
        )
    return out


def test_llvm_backend_is_used():
    """With libLLVM >= 16 present (make setup installs it) Mitsuba runs its LLVM variant."""
    if find_libllvm() is None:
        pytest.skip("no libLLVM >= 16 on this machine: scalar_rgb fallback")
    assert mitsuba().variant() == "llvm_ad_rgb"


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(c))
def test_detected_corners_match_q_true(datasets, case):
    """Every view is detected and its corners lie within 0.1 px RMS of the exact pixels."""
    ds = datasets[case]
    obs = observe(ds, "images")
    assert obs.dropped == []
    assert len(obs.views) == 5
    err = np.concatenate([np.linalg.norm(v.image_points - ds.views[v.view].q_true[v.point_ids], axis=-1)
                          for v in obs.views])
    assert len(err) == 5 * 54
    rms = float(np.sqrt(np.mean(err**2)))
    assert rms < 0.1, f"detected corners {rms:.3f} px RMS from q_true"
    assert err.max() < 0.4


def test_image_is_black_outside_the_mirror(datasets):
    ds = datasets[("hypercatadioptric", "central")]
    import cv2

    img = cv2.imread(str(ds.image_path(ds.views[0])), cv2.IMREAD_GRAYSCALE)
    rig = make_rig("hypercatadioptric", "central")
    _, _, valid = rig.trace(np.array([[5.0, 5.0], [1015.0, 760.0]]))
    assert not valid.any()
    assert img[5, 5] == 0 and img[760, 1015] == 0
    assert img.max() > 200  # the white board is there


def test_board_pixel_values_follow_the_pattern(datasets):
    """Where q_true says a dark square's centre is, the image is dark; a light square light."""
    import cv2

    from omnibench.conventions import transform_points

    ds = datasets[("fisheye", "equidistant-180")]
    rig = make_rig("fisheye", "equidistant-180")
    board = Chessboard()
    s = board.square
    for view in ds.views:
        img = cv2.imread(str(ds.image_path(view)), cv2.IMREAD_GRAYSCALE).astype(float)
        # centres of squares (i, j) = (0, 0) (dark, i + j even) and (1, 0) (light)
        centres = np.array([[0.5 * s, 0.5 * s, 0.0], [1.5 * s, 0.5 * s, 0.0]])
        q, ok = rig.project(transform_points(view.T_rig_target, centres))
        assert ok.all()
        dark, light = (img[int(round(v)), int(round(u))] for u, v in q)
        assert dark < 40 and light > 200


def test_dataset_json_format(datasets):
    ds = datasets[("hypercatadioptric", "central")]
    m = ds.meta
    assert m["schema"] == SCHEMA
    assert m["image_size"] == [1024, 768]
    assert m["rig"]["kind"] == "hypercatadioptric" and m["rig"]["camera"]["fx"] == 780.0
    assert m["target"]["inner_corners"] == [9, 6] and len(m["target"]["points"]) == 54
    assert set(m["equivalent"]) == {"ucm"}
    v = m["views"][0]
    assert v["image"] == "images/0000.png" and np.array(v["T_rig_target"]).shape == (4, 4)
    assert (ds.root / v["image"]).is_file()
    assert "equivalent" not in datasets[("hypercatadioptric", "misaligned")].meta
    assert datasets[("hypercatadioptric", "misaligned")].meta["central"] is False


# -- the rig zoo: every kind renders where its ground truth says ----------------------
ZOO_CASES = [("paracatadioptric", "misaligned"), ("lens-prescription", "muller-fisheye"), ("ellipsoidal", "misaligned"),
             ("fisheye", "double-sphere-195"), ("fisheye", "kannala-brandt-195"), ("dual-fisheye", "offset"),
             ("spherical", "misaligned"), ("conical", "misaligned")]
# views the chessboard detector may miss: near a sphere's rim its image is squeezed radially (a few pixels
# per square), and OpenCV's detector gives up on the second view of this seed (measured); what it finds still
# lies on q_true
MAY_DROP = {("spherical", "misaligned"): 1}


@pytest.fixture(scope="module")
def zoo_datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("zoo")
    return {case: load_dataset(render_dataset(make_rig(*case), Chessboard(), 3, seed=5, out_dir=root / "-".join(case)))
            for case in ZOO_CASES}


@pytest.mark.parametrize("case", ZOO_CASES, ids=lambda c: "-".join(c))
def test_zoo_detected_corners_match_q_true(zoo_datasets, case):
    ds = zoo_datasets[case]
    obs = observe(ds, "images")
    assert len(obs.dropped) <= MAY_DROP.get(case, 0) and len(obs.views) == 3 - len(obs.dropped)
    err = np.concatenate([np.linalg.norm(v.image_points - ds.views[v.view].q_true[v.point_ids], axis=-1)
                          for v in obs.views])
    assert len(err) == len(obs.views) * 54
    rms = float(np.sqrt(np.mean(err**2)))
    assert rms < 0.1, f"detected corners {rms:.3f} px RMS from q_true"


def test_zoo_dataset_records_equivalents(zoo_datasets):
    para = zoo_datasets[("paracatadioptric", "misaligned")].meta
    assert para["central"] is False and "equivalent" not in para
    # instead, the caustic's extent: the rays' closest points to the mirror axis spread over millimetres
    assert para["caustic"]["axis"] == "z" and 3e-4 < para["caustic"]["radial_max_m"] < 3e-3
    assert "caustic" not in zoo_datasets[("fisheye", "double-sphere-195")].meta
    dual = zoo_datasets[("dual-fisheye", "offset")].meta
    assert dual["central"] is False and dual["image_size"] == [1600, 800] and "caustic" in dual
    lens = zoo_datasets[("lens-prescription", "muller-fisheye")].meta
    assert lens["central"] is False and lens["rig"]["prescription"] == "muller-fisheye-10mm"
    ds = zoo_datasets[("fisheye", "double-sphere-195")].meta
    assert ds["equivalent"]["double-sphere"]["alpha"] == 0.59 and ds["rig"]["fy"] == 191.5
    for kind in ("spherical", "conical"):  # never central: the caustic instead of an equivalent model
        meta = zoo_datasets[(kind, "misaligned")].meta
        assert meta["central"] is False and "equivalent" not in meta and meta["caustic"]["miss_max_m"] > 1e-3
    assert zoo_datasets[("conical", "misaligned")].meta["image_size"] == [1600, 1200]


@pytest.mark.parametrize("kind,example", RIG_EXAMPLES)
def test_drjit_trace_matches_numpy(kind, example):
    """The sensor's Dr.Jit (float32) evaluation of trace_components agrees with NumPy's."""
    mi = mitsuba()
    from omnibench.renderers.ops import drjit_ops

    rig = make_rig(kind, example)
    us, vs = np.meshgrid(np.arange(0.0, rig.width, 9.0), np.arange(0.0, rig.height, 9.0))
    u, v = us.ravel(), vs.ravel()
    o, d, valid = rig.trace_components(drjit_ops(), mi.Float(u), mi.Float(v))
    o = np.stack([np.array(x, dtype=float) for x in o], -1)
    d = normalize(np.stack([np.array(x, dtype=float) for x in d], -1))
    valid = np.array(valid, dtype=bool)
    o64, d64, v64 = rig.trace(np.stack([u, v], -1))
    assert np.count_nonzero(valid != v64) <= 2  # at most a pixel or two on the rim, from rounding
    both = valid & v64
    assert both.sum() > 1000
    assert np.linalg.norm(np.cross(d[both], d64[both]), axis=-1).max() < 1e-5  # radians, ~2 arcsec
    assert np.abs(o[both] - o64[both]).max() < 1e-7  # metres


def test_contact_sheet_shows_every_view_with_its_corners(zoo_datasets):
    import cv2

    from omnibench.renderers.contact_sheet import GREEN, write_contact_sheet

    ds = zoo_datasets[("fisheye", "kannala-brandt-195")]
    path = write_contact_sheet(ds.root, detect=False, tile_width=256, columns=3)
    assert path == ds.root / "contact_sheet.png"
    sheet = cv2.imread(str(path), cv2.IMREAD_COLOR)
    scale = 256 / 1024
    assert sheet.shape == (4 + 192 + 4, 4 + 3 * (256 + 4), 3)
    for k, view in enumerate(ds.views):  # an exact corner of each view is drawn green on its tile
        u, v = view.q_true[np.all(np.isfinite(view.q_true), axis=-1)][0]
        x, y = 4 + k * 260 + round((u + 0.5) * scale - 0.5), 4 + round((v + 0.5) * scale - 0.5)
        np.testing.assert_array_equal(sheet[y, x], GREEN)
