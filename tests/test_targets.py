"""Targets: chessboard, circle grid, corner cube, AprilGrid and ChArUco; their points, textures, poses and detectors (the
detection room's registry, one render per kind)."""

import numpy as np
import pytest

from omnibench.conventions import transform_points
from omnibench.detect import DETECTORS
from omnibench.errors import ConfigError
from omnibench.renderers.poses import PoseSampler
from omnibench.renderers.rigs import load_rig
from omnibench.renderers.targets import KINDS, Chessboard, load_target

SMALL_FISHEYE = {"kind": "fisheye", "width": 512, "height": 384, "f": 115.0, "cx": 255.5, "cy": 191.5}
TARGETS = {
    "chessboard": {"inner_corners": [6, 5], "square_m": 0.05},
    "circle-grid": {"kind": "circle-grid", "grid": [6, 5], "spacing_m": 0.05, "radius_m": 0.015},
    "circle-grid-asymmetric": {"kind": "circle-grid", "grid": [4, 7], "spacing_m": 0.04, "radius_m": 0.01,
                               "asymmetric": True},
    "corner-cube": {"kind": "corner-cube", "inner_corners": [4, 4], "square_m": 0.04},
    "aprilgrid": {"kind": "aprilgrid", "tags": [4, 3], "tag_size_m": 0.05},
    "charuco": {"kind": "charuco", "squares": [5, 4], "square_m": 0.04, "marker_m": 0.03},
}


def texture_at(target, panel: int, p_target: np.ndarray, texels: int = 64) -> np.ndarray:
    """Texture values of a panel at target-frame points ``(N, 3)`` on it (nearest texel)."""
    S, tex = target.panels(texels)[panel]
    local = np.linalg.solve(S, np.concatenate([p_target, np.ones((len(p_target), 1))], -1).T).T
    assert np.abs(local[:, 2]).max() < 1e-12 and np.abs(local[:, :2]).max() <= 1
    h, w = tex.shape
    col = np.clip(((local[:, 0] + 1) / 2 * w).astype(int), 0, w - 1)
    row = np.clip(((local[:, 1] + 1) / 2 * h).astype(int), 0, h - 1)
    return tex[row, col]


def test_chessboard_is_unchanged():
    b = Chessboard()
    assert b.to_dict()["kind"] == "chessboard" and len(b.points) == 54
    (S, tex), = b.panels(64)
    x0, x1, y0, y1 = b.extent
    np.testing.assert_allclose(S @ [-1, -1, 0, 1], [x0, y0, 0, 1])
    np.testing.assert_allclose(S @ [1, 1, 0, 1], [x1, y1, 0, 1])
    np.testing.assert_array_equal(tex, b.texture(64))
    s = b.square  # square (0, 0) dark, (1, 0) light
    np.testing.assert_array_equal(texture_at(b, 0, np.array([[0.5 * s, 0.5 * s, 0], [1.5 * s, 0.5 * s, 0]])),
                                  np.array([0.05, 0.9], np.float32))
    assert len(b.neighbours) == 8 * 6 + 9 * 5


@pytest.mark.parametrize("asymmetric", [False, True])
def test_circle_grid_points_and_texture(asymmetric):
    t = load_target(TARGETS["circle-grid-asymmetric" if asymmetric else "circle-grid"])
    cols, rows = t.spec["grid"]
    p = t.points
    assert p.shape == (cols * rows, 3) and np.all(p[:, 2] == 0)
    s = t.spacing
    expect_x = [(2 * i + j % 2) * s if asymmetric else i * s for j in range(rows) for i in range(cols)]
    np.testing.assert_allclose(p[:, 0], expect_x)
    np.testing.assert_allclose(p[:, 1], [j * s for j in range(rows) for _ in range(cols)])
    # dark at every centre, light half-way to a neighbour
    assert np.all(texture_at(t, 0, p) < 0.1)
    a, b = t.neighbours.T
    assert np.all(texture_at(t, 0, 0.5 * (p[a] + p[b])) > 0.85)
    # each disc's darkness is centred on its point and has the disc's area
    (S, tex), = t.panels(64)
    h, w = tex.shape
    x0, x1, y0, y1 = t.extent
    xs = x0 + (np.arange(w) + 0.5) * (x1 - x0) / w
    ys = y0 + (np.arange(h) + 0.5) * (y1 - y0) / h
    X, Y = np.meshgrid(xs, ys)
    dark = (0.9 - tex) / 0.85
    texel = (x1 - x0) / w * (y1 - y0) / h
    for k in (0, len(p) // 2, len(p) - 1):
        near = (X - p[k, 0]) ** 2 + (Y - p[k, 1]) ** 2 < (0.5 * s) ** 2
        m = dark * near
        centroid = [(m * X).sum() / m.sum(), (m * Y).sum() / m.sum()]
        np.testing.assert_allclose(centroid, p[k, :2], atol=1e-5)  # float32 texels of 0.8 mm
        assert m.sum() * texel == pytest.approx(np.pi * t.radius**2, rel=0.01)


def test_corner_cube_faces():
    t = load_target(TARGETS["corner-cube"])
    n = 16
    p = t.points
    assert p.shape == (3 * n, 3)
    for k in range(3):  # face k lies in the plane where coordinate (k + 2) % 3 is zero, inside its quadrant
        face = p[k * n:(k + 1) * n]
        assert np.all(face[:, (k + 2) % 3] == 0) and np.all(face[:, [k, (k + 1) % 3]] > 0)
    centres_normals = t.faces
    assert len(centres_normals) == 3
    for c, nrm in centres_normals:
        assert np.all(nrm >= 0) and nrm.sum() == pytest.approx(1.0)  # each faces the positive octant
    # the printed faces are chessboards: the squares next to a face's first inner corner alternate
    s = t.square
    for k in range(3):
        a, b, _ = t.AXES[k]
        c0 = p[k * n]
        vals = texture_at(t, k, np.array([c0 - 0.5 * s * (a + b), c0 + 0.5 * s * (a - b), c0 + 0.5 * s * (a + b)]))
        np.testing.assert_array_equal(vals, np.array([0.05, 0.9, 0.05], np.float32))
    # edges meet at the corner: every face's outline touches the origin
    outline = t.outline_dense(8).reshape(3, -1, 3)
    assert all(np.linalg.norm(o, axis=-1).min() < 1e-12 for o in outline)


def test_target_errors_name_the_valid_choices():
    with pytest.raises(ConfigError, match="valid: " + ", ".join(KINDS)):
        load_target({"kind": "aruco"})
    with pytest.raises(ConfigError, match="overlap"):
        load_target({"kind": "circle-grid", "spacing_m": 0.02, "radius_m": 0.01})
    with pytest.raises(ConfigError, match="grid"):
        load_target({"kind": "circle-grid", "grid": [1, 4]})
    with pytest.raises(ConfigError, match="unknown field"):
        load_target({"kind": "corner-cube", "grid": [4, 4]})


@pytest.mark.parametrize("name", list(TARGETS))
def test_pose_sampler_shows_every_face_from_the_front(name):
    rig = load_rig(SMALL_FISHEYE)
    t = load_target(TARGETS[name])
    poses = PoseSampler(rig, t).sample(4, np.random.default_rng(2))
    for T in poses:
        q, ok = rig.project(transform_points(T, t.points))
        assert ok.all()
        for c, nrm in t.faces:
            assert (T[:3, :3] @ nrm) @ (-transform_points(T, c)) > 0  # the rig (origin) is in front
        a, b = t.neighbours.T
        assert np.linalg.norm(q[a] - q[b], axis=-1).min() >= 7.0 * t.spacing_factor


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    from omnibench.dataset import load_dataset
    from omnibench.renderers.render import render_dataset

    root = tmp_path_factory.mktemp("targets")
    rig = load_rig(SMALL_FISHEYE)
    return {name: load_dataset(render_dataset(rig, load_target(TARGETS[name]), 3, 4, root / name)) for name in TARGETS}


def test_every_target_kind_has_a_detector_and_a_render():
    assert DETECTORS.names() == sorted(KINDS)
    assert {t.get("kind", "chessboard") for t in TARGETS.values()} == set(KINDS)


@pytest.mark.render
@pytest.mark.parametrize("kind", DETECTORS.names())
def test_every_detector_finds_every_point(rendered, kind):
    """Through the registry, as ``observe`` calls it: every point of every view matched to its
    ``q_true`` (corner cube: all three faces' corners), within 0.15 px RMS; ordered detectors (coded
    targets): rows in point order, each within 3 px of its own ``q_true``, >= 90 % of the points."""
    import cv2

    from omnibench.detect import detect_target
    from omnibench.observe import match_to_truth

    names = [name for name, t in TARGETS.items() if t.get("kind", "chessboard") == kind]
    ordered = getattr(DETECTORS.get(kind), "ordered", False)
    for name in names:
        ds = rendered[name]
        assert ds.target["kind"] == kind
        errors, found = [], 0
        for v in ds.views:
            det = detect_target(cv2.imread(str(ds.image_path(v)), cv2.IMREAD_GRAYSCALE), ds.target)
            assert det is not None, f"{name}, view {v.index}: not detected"
            if ordered:  # coded targets: one row per point, each checked against its own q_true
                assert det.shape == (len(ds.points), 2)
                ids = np.flatnonzero(np.all(np.isfinite(det), axis=1))
                e = np.linalg.norm(det[ids] - v.q_true[ids], axis=-1)
                assert np.all(e < 3.0), f"{name}, view {v.index}: mis-decoded points {ids[~(e < 3.0)]}"
                errors.append(e)
                found += len(ids)
                continue
            ids, q = match_to_truth(det, v.q_true, 3.0)
            assert len(ids) == len(det) and sorted(ids) == list(range(len(ds.points))), \
                f"{name}, view {v.index}: {len(ids)} of {len(ds.points)} matched, {len(det)} detected"
            errors.append(np.linalg.norm(q - v.q_true[ids], axis=-1))
        rms = float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))
        assert rms < 0.15, f"{name}: {rms:.3f} px RMS"
        if ordered:  # the sampler keeps every tag bit resolvable: nearly all points decode
            assert found >= 0.9 * len(ds.points) * len(ds.views), f"{name}: {found} points found"


def test_unknown_target_kinds_and_real_corner_cubes_are_refused_with_reasons():
    from omnibench.detect import detect_target

    gray = np.full((40, 60), 128, np.uint8)
    with pytest.raises(ConfigError, match="unknown target kind 'aruco'; valid: " + ", ".join(sorted(KINDS))):
        detect_target(gray, {"kind": "aruco"})
    with pytest.raises(ConfigError, match="without q_true"):
        detect_target(gray, load_target(TARGETS["corner-cube"]).to_dict(), real=True)
    assert detect_target(gray, {"inner_corners": [6, 5]}) is None  # a board's default kind; nothing to find


def test_the_detection_room_imports_one_way():
    """The room imports none of the rooms that use it, nor the observer; the observer (core) no renderers,
    interop or methods: they import the room, never the other way."""
    from omnibench.fingerprint import closure

    users = ("omnibench.renderers", "omnibench.interop", "omnibench.methods", "omnibench.bench", "omnibench.reports")
    room = closure("omnibench.detect")
    assert not [m for m in room if m.startswith(users + ("omnibench.observe", "omnibench.dataset"))], list(room)
    assert not [m for m in closure("omnibench.observe") if m.startswith(users)]


def test_the_observers_cache_fingerprint_covers_every_detector():
    """Observations are cached under the fingerprint of the observer's import closure: every registered
    detector's module (and the real-image and rim-ring detectors) must be in it, or a changed detector
    would hand out stale cached observations."""
    from omnibench.fingerprint import closure

    observer = set(closure("omnibench.observe"))
    needed = {fn.__module__ for _, fn in DETECTORS.items()} | {"omnibench.detect.real_chessboard",
                                                               "omnibench.detect.rim_ring"}
    assert needed <= observer, sorted(needed - observer)
