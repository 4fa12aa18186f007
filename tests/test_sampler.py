"""The pixel sampler: ``[suite] sampler`` (Mitsuba's ``independent`` or ``stratified``).

Validated with the suite (a stratified grid needs a square spp), part of a dataset's key only
where it is not the default (so "independent" datasets keep their keys), and recorded in
``dataset.json`` ``render.sampler`` by the renderer where it is not the default.
"""

import json
import tomllib

import cv2
import numpy as np
import pytest

from omnibench.bench.suite import SUITE_FIELDS, line_of, load_suite, parse_suite
from omnibench.errors import ConfigError
from omnibench.renderers.poses import pose_identity
from omnibench.renderers.render import render_dataset
from omnibench.renderers.rigs import load_rig
from omnibench.renderers.scene import SAMPLERS
from omnibench.renderers.targets import load_target

from suite_text import suite_toml, write_suite_file
from test_suite_render import old_dataset_key


def _text(**fields) -> str:
    return suite_toml("s", seed=1, views=6, methods=["ba-ucm"], **fields)


def _suite(**fields):
    text = _text(**fields)
    return parse_suite(tomllib.loads(text), text, "bench/suites/s.toml")


def test_the_suites_choices_are_the_renderers_samplers():
    assert SUITE_FIELDS["sampler"].choices == SAMPLERS
    assert SUITE_FIELDS["sampler"].default == "independent" == SAMPLERS[0]
    assert _suite().spec["sampler"] == "independent"


@pytest.mark.parametrize("sampler", SAMPLERS)
@pytest.mark.parametrize("spp", [1, 16, 64])
def test_every_sampler_loads_with_a_square_spp(sampler, spp):
    assert _suite(sampler=sampler, spp=spp).spec["sampler"] == sampler


def test_an_unknown_sampler_names_the_valid_ones(tmp_path):
    text = _text(sampler="sobol")
    with pytest.raises(ConfigError, match=rf"s.toml:{line_of(text, 'sampler')}: field 'suite.sampler' = 'sobol' "
                                          r"is not one of: independent, stratified"):
        load_suite(write_suite_file(tmp_path, text))


@pytest.mark.parametrize("spp", [2, 12, 50])
def test_stratified_needs_a_square_spp(tmp_path, spp):
    assert _suite(sampler="independent", spp=spp).spec["spp"] == spp  # any spp without the grid
    text = _text(sampler="stratified", spp=spp)
    with pytest.raises(ConfigError, match=rf"s.toml:{line_of(text, 'spp')}: suite.spp must be a square with "
                                          rf"sampler = 'stratified' .*not {spp}"):
        load_suite(write_suite_file(tmp_path, text))


def _key(suite, images=True) -> str:
    from omnibench.bench.runner import _dataset_key

    entry = suite.rigs[0]
    return _dataset_key(entry, load_target(suite.target), suite.spec, pose_identity(suite.pose), 3, images, {})


@pytest.mark.parametrize("images", [False, True])
def test_dataset_key_holds_the_sampler_only_where_it_is_not_the_default(images):
    plain, independent, stratified = _suite(spp=16), _suite(spp=16, sampler="independent"), \
        _suite(spp=16, sampler="stratified")
    old = old_dataset_key(plain.rigs[0], load_target(plain.target), plain.spec, pose_identity(plain.pose), 3, images)
    assert _key(plain, images) == _key(independent, images) == old
    assert _key(stratified, images) != old


# -- one tiny render per sampler ---------------------------------------------------------------------
TINY_FISHEYE = {"kind": "fisheye", "f": 15.0, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48, "fov_deg": 180.0}
#: a board of 4 x 3 squares that fits 64 x 48 pixels
TINY_POSE = {"angular_size_deg": [70.0, 90.0], "margin_px": 2.0, "min_corner_spacing_px": 3.0, "max_tilt_deg": 20.0}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One 64 x 48 fisheye view at 16 spp per sampler (and without one: "default"), the same pose and seeds:
    ``{sampler: dataset folder}``."""
    root = tmp_path_factory.mktemp("sampler")
    rig, target = load_rig(TINY_FISHEYE), load_target({"inner_corners": [3, 2], "square_m": 0.1})
    out = {s: render_dataset(rig, target, 1, 5, root / s, spp=16, pose=TINY_POSE, sampler=s) for s in SAMPLERS}
    out["default"] = render_dataset(rig, target, 1, 5, root / "default", spp=16, pose=TINY_POSE)
    return out


def test_dataset_json_records_a_sampler_other_than_the_default(tiny):
    meta = {s: json.loads((folder / "dataset.json").read_text()) for s, folder in tiny.items()}
    assert meta["stratified"]["render"]["sampler"] == "stratified"
    assert "sampler" not in meta["independent"]["render"] and "sampler" not in meta["default"]["render"]
    assert meta["stratified"]["views"][0]["q_true"] == meta["independent"]["views"][0]["q_true"]  # the same poses


def test_the_sampler_reaches_the_render(tiny):
    images = {s: cv2.imread(str(folder / "images" / "0000.png"), cv2.IMREAD_GRAYSCALE).astype(int)
              for s, folder in tiny.items()}
    assert np.array_equal(images["default"], images["independent"])  # the default is the independent sampler
    for img in images.values():
        assert img.shape == (48, 64) and img.max() - img.min() > 100  # the board is in view
    # same scene, same seed: only the sample positions differ, so only (some) pixels on edges do
    differ = images["stratified"] != images["independent"]
    assert 0 < differ.sum() < differ.size // 2


def test_runner_renders_with_the_suites_sampler(tmp_path):
    from omnibench.bench.cache import Cache
    from omnibench.bench.runner import prepare_datasets

    pose = "\n[pose]\n" + "".join(f"{k} = {v!r}\n" for k, v in TINY_POSE.items())
    text = suite_toml("s", seed=1, views=2, methods=["ba-ucm"], spp=4, sampler="stratified",
                      observations=({"mode": "images"},), rigs={"tiny": {"rig": TINY_FISHEYE}},
                      target={"inner_corners": [3, 2], "square_m": 0.1}) + pose
    suite = parse_suite(tomllib.loads(text), text, "bench/suites/s.toml")
    (d,) = prepare_datasets(suite, tmp_path / "run", Cache(None), lambda msg: None)
    assert d["dataset"].meta["render"]["sampler"] == "stratified"
    assert len(list((d["dataset"].root / "images").glob("*.png"))) == 2
