"""Partial views (issue 16): boards that leave the image, pass behind the mirror's rim or lie past the
lens's field of view.

The pose sampler's ``partial_share`` (share respected, hidden points null in q_true, visible fraction at
least ``min_visible_fraction``; with 0 the poses of the sampler before partial views, pinned below), the
truth against what the rig's pixels see (every hidden point is seen by no pixel, every visible one is,
and a render shows the board's corners there), a suite's per-rig ``[rigs.pose]`` (parsed, merged over the
suite's ``[pose]``, in the dataset's cache key only where a rig has one), and every registered method on
a partial-view points-mode dataset.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from omnibench.bench.evaluate import GATE_TRAIN_FLOOR_PX, GATE_TRAIN_NOISE_FACTOR, evaluate, split_views
from omnibench.bench.suite import load_rig_file, parse_suite
from omnibench.conventions import transform_points
from omnibench.dataset import load_dataset
from omnibench.errors import ConfigError
from omnibench.methods import METHODS
from omnibench.observe import observe
from omnibench.renderers.poses import PARTIAL_FIELDS, POSE_FIELDS, PoseSampler, pose_identity
from omnibench.renderers.render import render_dataset
from omnibench.renderers.targets import load_target
from omnibench.spec import fill_spec

from suite_text import suite_toml

RIGS = ("fisheye-double-sphere-195", "hyper-misaligned")
BOARD = {"kind": "chessboard", "inner_corners": [7, 5], "square_m": 0.04}

# The sampler's poses before partial views existed (computed from the code of commit f2f99da):
# 6 views, seed 3, the 7 x 5 board; sha256 of the poses rounded to 1e-9, their translations (m) and the
# generator's next uniform draw (the sampler must consume exactly the same draws).
PINNED = {
    "fisheye-double-sphere-195": (
        "56ec84b4a9360678",
        [[-0.082789, -0.634415, 0.5494], [0.485492, -0.719772, 0.060717], [-0.846856, -0.225669, 0.047043],
         [-0.351518, 0.397783, 0.409972], [0.567578, 0.391414, 0.232929], [0.317604, 0.056592, 0.818189]],
        0.8940218566072141),
    "hyper-misaligned": (
        "ee23c7bebf76f182",
        [[-0.08683, -0.841704, -0.015339], [0.902843, -0.669396, 0.149261], [-0.893996, -0.507668, 0.045792],
         [-0.419215, 0.560288, -0.396259], [0.568286, 1.021717, -0.137231], [0.466781, -0.094226, -0.423119]],
        0.47422977297005264),
}
#: the [pose] fields before partial views: datasets without them record (and key) exactly these
OLD_POSE_FIELDS = ("angular_size_deg", "max_tilt_deg", "margin_px", "min_corner_spacing_px", "attempts")


def _rig(name):
    return load_rig_file(f"bench/rigs/{name}.toml")[1]


@pytest.fixture(scope="module")
def rigs():
    return {name: _rig(name) for name in RIGS}


@pytest.mark.parametrize("name", RIGS)
@pytest.mark.parametrize("table", [None, {"partial_share": 0.0}])
def test_no_partial_share_keeps_the_old_poses(rigs, name, table):
    digest, translations, next_draw = PINNED[name]
    rng = np.random.default_rng(3)
    sampler = PoseSampler(rigs[name], load_target(BOARD), table)
    poses = np.stack(sampler.sample(6, rng))
    assert hashlib.sha256(np.round(poses, 9).tobytes()).hexdigest()[:16] == digest
    np.testing.assert_allclose(poses[:, :3, 3], translations, atol=1e-6)
    assert rng.uniform() == next_draw
    assert sampler.partial == [False] * 6
    assert tuple(pose_identity(sampler.spec)) == OLD_POSE_FIELDS


def test_pose_identity_keeps_the_partial_fields_when_they_matter():
    spec = fill_spec(POSE_FIELDS, {"partial_share": 0.25})
    assert set(PARTIAL_FIELDS) <= set(pose_identity(spec))
    assert pose_identity(spec) == spec


def _spacing_ok(q, visible, pairs, limit):
    pairs = pairs[visible[pairs].all(axis=1)]
    return np.linalg.norm(q[pairs[:, 0]] - q[pairs[:, 1]], axis=-1).min() >= limit


@pytest.mark.parametrize("name", RIGS)
def test_partial_views_keep_the_share_and_enough_points(rigs, name):
    rig, target = rigs[name], load_target({"kind": "chessboard", "inner_corners": [9, 6], "square_m": 0.04})
    sampler = PoseSampler(rig, target, {"partial_share": 0.5, "min_visible_fraction": 0.35})
    poses = sampler.sample(10, np.random.default_rng(5))
    assert sum(sampler.partial) == 5
    limit = sampler.spec["min_corner_spacing_px"] * target.spacing_factor
    for T, partial in zip(poses, sampler.partial):
        q, visible = rig.project(transform_points(T, target.points))
        if partial:
            assert not visible.all() and visible.sum() >= max(8, math.ceil(0.35 * len(visible)))
        else:
            assert visible.all()
        assert _spacing_ok(q, visible, target.neighbours, limit)
    # another seed puts the partial views elsewhere in the dataset
    again = PoseSampler(rig, target, {"partial_share": 0.5})
    again.sample(10, np.random.default_rng(6))
    assert again.partial != sampler.partial and sum(again.partial) == 5


def test_partial_share_is_checked(rigs):
    with pytest.raises(ConfigError, match="partial_share"):
        PoseSampler(rigs["hyper-misaligned"], load_target(BOARD), {"partial_share": 1.5})
    with pytest.raises(ConfigError, match="min_visible_fraction"):
        _suite("[rigs.pose]\nmin_visible_fraction = 2.0\n")


@pytest.fixture(scope="module")
def partial_datasets(tmp_path_factory, rigs):
    """Per rig a points-only dataset of 8 views, half of them partial."""
    root = tmp_path_factory.mktemp("partial")
    return {name: load_dataset(render_dataset(rig, load_target(BOARD), 8, 13, root / name, images=False,
                                              pose={"partial_share": 0.5}))
            for name, rig in rigs.items()}


@pytest.mark.parametrize("name", RIGS)
def test_q_true_is_null_where_the_rig_does_not_see(rigs, partial_datasets, name):
    ds, rig = partial_datasets[name], rigs[name]
    partial = ds.meta["render"]["partial_views"]
    assert len(partial) == 4 and ds.meta["render"]["pose"]["partial_share"] == 0.5
    for v in ds.views:
        _, valid = rig.project(transform_points(v.T_rig_target, ds.points))
        np.testing.assert_array_equal(v.visible, valid)
        assert v.visible.all() == (v.index not in partial)


def _board_hits(rig, T, extent, step=1.0):
    """Target-frame (x, y) of the board point each pixel's ray meets (rays that see the printed board)."""
    W, H = rig.image_size
    us, vs = np.meshgrid(np.arange(0, W, step), np.arange(0, H, step))
    o, d, valid = rig.trace(np.stack([us.ravel(), vs.ravel()], -1))
    o, d = o[valid], d[valid]
    R, t = T[:3, :3], T[:3, 3]
    o_t, d_t = (o - t) @ R, d @ R  # target frame
    s = -o_t[:, 2] / d_t[:, 2]
    p = o_t[:, :2] + s[:, None] * d_t[:, :2]
    x0, x1, y0, y1 = extent
    on = (s > 0) & (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
    return p[on]


@pytest.mark.parametrize("name", RIGS)
def test_hidden_points_are_seen_by_no_pixel(rigs, partial_datasets, name):
    """The truth against the rig's own pixels: a pixel ray reaches every visible point (within the footprint
    of a pixel) and comes nowhere near a hidden one."""
    ds, rig = partial_datasets[name], rigs[name]
    target = load_target(BOARD)
    square = BOARD["square_m"]
    for k in ds.meta["render"]["partial_views"][:2]:
        v = ds.views[k]
        hits = _board_hits(rig, v.T_rig_target, target.extent)
        d = np.linalg.norm(ds.points[:, None, :2] - hits[None], axis=-1).min(axis=1)
        assert d[v.visible].max() < 0.1 * square, f"view {k}: a visible point no pixel sees"
        assert d[~v.visible].min() > 0.02 * square, f"view {k}: a hidden point a pixel sees"


def test_rendered_partial_view_shows_corners_only_where_visible(tmp_path):
    """A render of partial views: every visible point has the board's contrast around it; pixels that see
    no ray (nor their neighbours: a pixel's samples spread over its area) are black."""
    import cv2

    rig = _rig("fisheye-double-sphere-195")
    ds = load_dataset(render_dataset(rig, load_target(BOARD), 2, 21, tmp_path / "ds", spp=2,
                                     pose={"partial_share": 1.0}))
    assert ds.meta["render"]["partial_views"] == [0, 1]
    W, H = rig.image_size
    us, vs = np.meshgrid(np.arange(W), np.arange(H))
    _, _, sees = rig.trace(np.stack([us, vs], -1).astype(float))
    near = cv2.dilate(sees.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)  # a pixel's samples spread
    for v in ds.views:
        img = cv2.imread(str(ds.root / v.image), cv2.IMREAD_GRAYSCALE).astype(float)
        assert not v.visible.all() and v.visible.sum() >= 8
        for u, w in np.round(v.q_true[v.visible]).astype(int):
            patch = img[max(w - 2, 0):w + 3, max(u - 2, 0):u + 3]
            assert patch.max() - patch.min() > 100, f"view {v.index}: no corner at ({u}, {w})"
        assert img[~near].max() == 0


def _suite(pose_table: str = ""):
    rigs = {"hyper": {"rig": {"kind": "hypercatadioptric"}}, "fish": {"file": "../rigs/fisheye-equidistant-180.toml"}}
    text = suite_toml("p", seed=1, views=6, methods=["ba-ucm"], rigs=rigs) + "\n[pose]\nmax_tilt_deg = 30.0\n"
    if pose_table:
        text = text.replace('file = "../rigs/fisheye-equidistant-180.toml"\n',
                            'file = "../rigs/fisheye-equidistant-180.toml"\n' + pose_table)
    import tomllib

    return parse_suite(tomllib.loads(text), text, "bench/suites/p.toml")


def test_rig_pose_table_merges_over_the_suites():
    suite = _suite("[rigs.pose]\npartial_share = 0.5\n")
    hyper, fish = suite.rigs
    assert hyper.pose is None
    assert fish.pose["partial_share"] == 0.5 and fish.pose["max_tilt_deg"] == 30.0
    assert fish.pose["angular_size_deg"] == POSE_FIELDS["angular_size_deg"].default
    with pytest.raises(ConfigError, match="partial_sharee"):
        _suite("[rigs.pose]\npartial_sharee = 0.5\n")


def test_rig_pose_table_enters_the_dataset_key_only_where_given():
    from omnibench.bench.runner import _dataset_key
    from omnibench.renderers.targets import load_target as target_of

    plain, given = _suite(), _suite("[rigs.pose]\npartial_share = 0.5\n")
    codes: dict = {}

    def key(suite, i):
        entry = suite.rigs[i]
        pose = entry.pose if entry.pose is not None else suite.pose
        return _dataset_key(entry, target_of(suite.target), suite.spec, pose_identity(pose), 3, False, codes)

    old_pose = {k: plain.pose[k] for k in OLD_POSE_FIELDS}  # the table as keys held it before partial views
    entry = plain.rigs[1]
    assert key(plain, 1) == _dataset_key(entry, target_of(plain.target), plain.spec, old_pose, 3, False, codes)
    assert key(given, 0) == key(plain, 0)
    assert key(given, 1) != key(plain, 1)


def test_runner_renders_the_rigs_own_partial_views(tmp_path):
    from omnibench.bench.cache import Cache
    from omnibench.bench.runner import prepare_datasets

    suite = _suite("[rigs.pose]\npartial_share = 0.5\n")
    out = prepare_datasets(suite, tmp_path / "run", Cache(None), lambda msg: None)
    by_rig = {d["entry"].name: d["dataset"] for d in out}
    assert len(by_rig["fish"].meta["render"]["partial_views"]) == 3
    assert "partial_views" not in by_rig["hyper"].meta["render"]
    assert set(by_rig["hyper"].meta["render"]["pose"]) == set(OLD_POSE_FIELDS)


# -- every method on partial views ---------------------------------------------------------------------
METHOD_RIG = "hyper-misaligned"
#: the sanity gate's training-RMSE limit at this noise (bench/evaluate.py: max(10 px, 20 x 0.707 px))
GATE_LIMIT_PX = max(GATE_TRAIN_FLOOR_PX, GATE_TRAIN_NOISE_FACTOR * 0.5 * math.sqrt(2))


@pytest.fixture(scope="module")
def method_data(tmp_path_factory, rigs):
    """Training and held-out points (sigma 0.5 px) of full and of partial views on the misaligned mirror."""
    root = tmp_path_factory.mktemp("methods")
    out = {}
    for share in (0.0, 0.5):
        ds = load_dataset(render_dataset(rigs[METHOD_RIG], load_target(BOARD), 8, 17, root / f"s{share}",
                                         images=False, pose={"partial_share": share}))
        train, held = split_views(len(ds.views), 0.25, 17)
        out[share] = (observe(ds, "points", 0.5, seed=1, views=train), observe(ds, "points", 0.5, seed=2, views=held),
                      ds.meta.get("equivalent") or {})
    return out


@pytest.mark.parametrize("name", METHODS.names())
def test_every_method_copes_with_partial_views(method_data, name):
    method = METHODS.get(name)()
    train, held, equivalent = method_data[0.5]
    reason = method.skip(train.priors)
    if reason:
        pytest.skip(f"{name}: {reason}")
    assert len({len(v) for v in train.views}) > 1, "the training views should differ in corner counts"
    partial = evaluate(method, train, held, equivalent, noise_px=0.5 * math.sqrt(2))
    assert partial["status"] != "error", f"{name}: {partial['reason']}"
    full = evaluate(method, *method_data[0.0][:2], method_data[0.0][2], noise_px=0.5 * math.sqrt(2))
    # a method that ran on the full views, well inside the sanity gate (not a closed form at its edge), runs on
    # the partial ones too, or says that it lacks data
    if full["status"] == "ok" and full["rmse_train_px"] < 0.5 * GATE_LIMIT_PX:
        assert partial["status"] == "ok" or partial.get("failure_stage") == "data", \
            f"{name}: ran on full views, not on partial ones: {partial['reason']}"


def test_grid_methods_skip_targets_that_are_no_grid(tmp_path, rigs):
    """mrcal's board model is a regular grid: skipped with the reason on an AprilGrid (tag corners), not on a
    chessboard; the other methods take any planar target."""
    reasons = {}
    for kind, table in (("aprilgrid", {"kind": "aprilgrid", "tags": [3, 2]}), ("chessboard", BOARD)):
        ds = load_dataset(render_dataset(rigs["hyper-misaligned"], load_target(table), 3, 4, tmp_path / kind,
                                         images=False))
        priors = observe(ds, "points").priors
        reasons[kind] = {n: METHODS.get(n)().skip(priors) for n in METHODS.names()}
    from omnibench.methods.mrcal_peer import mrcal_missing

    for name in ("mrcal-opencv8", "mrcal-splined"):
        if mrcal_missing():
            assert "mrcal" in reasons["aprilgrid"][name]
        else:
            assert "grid_target" in reasons["aprilgrid"][name] and reasons["chessboard"][name] is None
    others = {n for n, r in reasons["chessboard"].items() if r is None and not n.startswith("mrcal")}
    assert others and all(reasons["aprilgrid"][n] is None for n in others)


def test_render_command_takes_target_and_pose_fields(tmp_path):
    """`omnibench render --target KEY=VALUE --pose KEY=VALUE`: an AprilGrid dataset with partial views
    (points only), its Kalibr target beside it; a malformed pair is a ConfigError naming the option."""
    from omnibench.bench.cli import _key_values, main
    from omnibench.dataset import load_dataset

    out = tmp_path / "ds"
    rc = main(["render", "bench/rigs/fisheye-double-sphere-195.toml", "--views", "4", "--no-images", "--out", str(out),
               "--target", "kind=aprilgrid", "--target", "tags=[4, 4]", "--pose", "partial_share=0.5"])
    assert rc == 0
    ds = load_dataset(out)
    assert ds.target["kind"] == "aprilgrid" and ds.target["tags"] == [4, 4] and len(ds.points) == 64
    assert len(ds.meta["render"]["partial_views"]) == 2
    assert (out / "kalibr_target.yaml").is_file()
    assert _key_values(["kind=aprilgrid", "tag_size_m=0.05"], "--target") == {"kind": "aprilgrid", "tag_size_m": 0.05}
    with pytest.raises(ConfigError, match="--target"):
        _key_values(["tags"], "--target")
