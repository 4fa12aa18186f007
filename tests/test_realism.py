"""Image realism: noise, blur, vignetting, gamma, bit depth and the background room, all seeded."""

import json
import math

import numpy as np
import pytest

from omnibench.errors import ConfigError
from omnibench.renderers.realism import (
    REALISM_FIELDS, apply_realism, is_identity, realism_spec, room_environment, vignetting_gain,
)
from omnibench.renderers.scene import to_uint8


def spec(**kw):
    return realism_spec(kw)


def test_defaults_change_nothing():
    img = np.random.default_rng(0).uniform(-0.1, 1.1, size=(48, 64)).astype(np.float32)
    out = apply_realism(img, spec(), np.random.default_rng(1))
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out, to_uint8(img))
    assert is_identity(spec()) and not is_identity(spec(gamma=2.2))
    assert set(REALISM_FIELDS) >= {"background", "defocus_sigma_px", "vignetting", "shot_noise", "read_noise_e",
                                   "gamma", "bit_depth"}


def test_shot_and_read_noise_have_their_stated_size():
    flat = np.full((400, 400), 0.5, np.float32)
    well = 4000.0
    shot = apply_realism(flat, spec(shot_noise=True, full_well_e=well, bit_depth=16), np.random.default_rng(2))
    expected = math.sqrt(0.5 * well) / well * 65535  # Poisson: sqrt(N) electrons
    assert shot.astype(float).std() == pytest.approx(expected, rel=0.03)
    assert shot.astype(float).mean() == pytest.approx(0.5 * 65535, rel=1e-3)
    read = apply_realism(flat, spec(read_noise_e=20.0, full_well_e=well, bit_depth=16), np.random.default_rng(3))
    assert read.astype(float).std() == pytest.approx(20.0 / well * 65535, rel=0.03)
    # seeded: the same generator state gives the same image, another one another image
    a = apply_realism(flat, spec(shot_noise=True), np.random.default_rng(5))
    b = apply_realism(flat, spec(shot_noise=True), np.random.default_rng(5))
    c = apply_realism(flat, spec(shot_noise=True), np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)


def test_vignetting_follows_the_cos4_law():
    g = vignetting_gain(640, 480, 0.6)
    assert g[0, 0] == pytest.approx(0.6, rel=1e-5) and g[-1, -1] == pytest.approx(0.6, rel=1e-5)
    assert g.max() == pytest.approx(1.0, abs=1e-5)
    r = math.hypot(319.5, 239.5)
    r_v = r / math.sqrt(0.6**-0.5 - 1)
    u = 100  # on the middle row, 219.5 px left of the centre
    assert g[240, u] == pytest.approx((1 + ((319.5 - u) ** 2 + 0.25) / r_v**2) ** -2, rel=1e-5)
    out = apply_realism(np.full((480, 640), 0.8, np.float32), spec(vignetting=0.6), np.random.default_rng(0))
    assert out[0, 0] == round(0.8 * 0.6 * 255)


def test_gamma_bit_depth_exposure_and_clipping():
    x = np.array([[0.0, 0.25, 0.5, 1.2]], np.float32)
    out = apply_realism(x, spec(gamma=2.2, bit_depth=16), np.random.default_rng(0))
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, np.rint(np.clip(x, 0, 1) ** (1 / 2.2) * 65535).astype(np.uint16))
    out = apply_realism(x, spec(exposure=2.0), np.random.default_rng(0))
    np.testing.assert_array_equal(out, [[0, 128, 255, 255]])


def test_defocus_is_a_gaussian_psf_that_keeps_corners_in_place():
    import cv2

    impulse = np.zeros((61, 61), np.float32)
    impulse[30, 30] = 1.0
    blurred = apply_realism(impulse * 1000, spec(defocus_sigma_px=2.0, bit_depth=16), np.random.default_rng(0))
    psf = cv2.GaussianBlur(impulse, (0, 0), 2.0)
    y, x = np.mgrid[:61, :61]
    var = float((psf * (x - 30) ** 2).sum() / psf.sum())
    assert var == pytest.approx(4.0, rel=0.02)
    assert blurred[30, 30] == 65535  # the impulse itself, clipped: blur happens before the sensor saturates
    # a saddle (two squares meeting) stays where it was: a corner on a pixel centre keeps the
    # image point-symmetric about it (a shifted kernel would break that), and the detector finds it there
    from omnibench.detect.saddle import refine_saddle

    u0, v0 = 40, 38
    ys, xs = np.mgrid[:80, :80]
    sub = np.linspace(-0.5, 0.5, 8, endpoint=False) + 1 / 16  # 8 x 8 supersampling per pixel
    acc = np.zeros((80, 80))
    for dy in sub:
        for dx in sub:
            acc += (((xs + dx - u0) > 0) ^ ((ys + dy - v0) > 0)) * 0.85 + 0.05
    board = (acc / len(sub) ** 2).astype(np.float32)
    for sigma in (0.0, 1.5, 3.0):
        img = apply_realism(board, spec(defocus_sigma_px=sigma, bit_depth=16), np.random.default_rng(0))
        patch = img[v0 - 20:v0 + 21, u0 - 20:u0 + 21].astype(int)
        assert np.abs(patch - patch[::-1, ::-1]).max() <= 1  # rounding
        c = refine_saddle(img.astype(np.float32), np.array([[41.0, 37.0]]))[0]
        assert np.linalg.norm(c - [u0, v0]) < 0.02, (sigma, c)  # the saddle fit: three steps from 1.4 px away


def test_bad_realism_tables_name_the_field():
    with pytest.raises(ConfigError, match="render.blur"):
        realism_spec({"blur": 1.0})
    with pytest.raises(ConfigError, match="bit_depth"):
        realism_spec({"bit_depth": 12})
    with pytest.raises(ConfigError, match="vignetting"):
        realism_spec({"vignetting": 0.0})
    with pytest.raises(ConfigError, match="background"):
        realism_spec({"background": "forest"})


def test_room_environment_is_seeded_and_has_its_level():
    a = room_environment(np.random.default_rng(4), level=0.3, width=256)
    b = room_environment(np.random.default_rng(4), level=0.3, width=256)
    c = room_environment(np.random.default_rng(5), level=0.3, width=256)
    assert a.shape == (128, 256) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    assert a.mean() == pytest.approx(0.3, rel=1e-4) and a.min() >= 0
    assert a.std() > 0.05  # clutter, not a flat grey


@pytest.mark.render
def test_render_dataset_with_a_room_noise_and_blur(tmp_path):
    """A small fisheye set through every option: recorded, seeded, detectable, the room around the board."""
    import cv2

    from omnibench.dataset import load_dataset
    from omnibench.observe import observe
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.rigs import load_rig
    from omnibench.renderers.targets import Chessboard

    rig = load_rig({"kind": "fisheye", "width": 512, "height": 384, "f": 115.0, "cx": 255.5, "cy": 191.5})
    look = {"background": "room", "defocus_sigma_px": 0.7, "vignetting": 0.7, "shot_noise": True,
            "read_noise_e": 5.0, "gamma": 2.2, "bit_depth": 16}
    board = Chessboard({"inner_corners": [6, 5], "square_m": 0.05})
    ds = load_dataset(render_dataset(rig, board, 2, 3, tmp_path / "a", realism=look))
    meta = json.loads((ds.root / "dataset.json").read_text())
    assert meta["render"]["realism"] == realism_spec(look)
    img = cv2.imread(str(ds.image_path(ds.views[0])), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.shape == (384, 512)
    # inside the image circle but off the board: the room (not black); outside the circle: black
    q = rig.valid_region(step=8)
    assert np.median(img[q[:, 1].astype(int), q[:, 0].astype(int)]) > 0.2 * 65535
    assert img[:20, :20].max() < 0.1 * 65535  # read noise only (5 e- of 4000, at gamma 2.2)
    obs = observe(ds, "images")
    assert len(obs.views) == 2
    err = np.concatenate([np.linalg.norm(v.image_points - ds.views[v.view].q_true[v.point_ids], axis=-1)
                          for v in obs.views])
    assert np.sqrt(np.mean(err**2)) < 0.15
    # the same seed gives the same images; the poses do not depend on the realism table
    plain = load_dataset(render_dataset(rig, board, 2, 3, tmp_path / "b", images=False))
    for v, w in zip(ds.views, plain.views):
        np.testing.assert_array_equal(v.T_rig_target, w.T_rig_target)
