"""Rig geometry: exact round trips, hand-checked points, the reflection law."""

import math

import numpy as np
import pytest

from omnibench.conventions import normalize
from omnibench.errors import ConfigError
from omnibench.renderers.rigs import RIGS, load_rig
from omnibench.renderers.rigs.base import FRAMES
from omnibench.renderers.rigs.mirror import MirrorRig

from rigcases import RIG_EXAMPLES, make_rig

# single-mirror rigs: the base's Fermat project (not a rig of several mirrors with its own solve)
ONE_MIRROR_EXAMPLES = [(kind, name) for kind, name in RIG_EXAMPLES
                       if issubclass(RIGS.get(kind), MirrorRig) and RIGS.get(kind).project is MirrorRig.project]


def test_every_rig_kind_has_examples():
    assert RIGS.names()
    for kind, cls in RIGS.items():
        assert cls.examples, f"rig kind {kind} has no examples to test"
        assert cls.description
        assert cls.frame in FRAMES, f"rig kind {kind} declares no known frame"
    assert {"spherical", "conical"} <= {k for k, _ in ONE_MIRROR_EXAMPLES}


@pytest.mark.parametrize("kind,example", RIG_EXAMPLES)
@pytest.mark.parametrize("distance", [0.05, 1.0, 20.0])
def test_project_inverts_trace(kind, example, distance):
    """Ground truth is exact: project(trace(q)) == q on a dense grid, central or not (1e-6 px)."""
    rig = make_rig(kind, example)
    q = rig.valid_region(step=12)
    assert len(q) > 500
    o, d, valid = rig.trace(q)
    assert valid.all()
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    q2, ok = rig.project(o + distance * d)
    assert ok.all()
    assert np.max(np.linalg.norm(q2 - q, axis=-1)) < 1e-6


@pytest.mark.parametrize("kind,example", RIG_EXAMPLES)
def test_outside_the_field_of_view_is_invalid(kind, example):
    rig = make_rig(kind, example)
    corners = np.array([[0.0, 0.0], [rig.width - 1.0, rig.height - 1.0]])
    _, _, valid = rig.trace(corners)
    assert not valid.any()  # image corners are outside the mirror / lens circle
    # the point the rig declares blind (behind a lens, above a mirror, between two lenses)
    assert rig.blind_point.shape == (3,)
    assert not rig.project(rig.blind_point[None])[1].any()


@pytest.mark.parametrize("kind,example", ONE_MIRROR_EXAMPLES)
def test_reflection_law_at_every_mirror_point(kind, example, rng):
    """Every one-mirror rig: the solved mirror point lies on the surface, the normal bisects the
    directions to the camera and to the point, and the pixel's traced ray starts there."""
    rig = make_rig(kind, example)
    q = rig.valid_region(step=16)
    o, d, _ = rig.trace(q)
    p = o + rng.uniform(0.05, 5.0, size=(len(o), 1)) * d
    M, conv = rig.mirror_points(p)
    assert conv.all()
    _, _, F = rig.ray_quadratic(tuple(M.T), (0.0, 0.0, 0.0))  # the implicit surface at M
    assert np.abs(F).max() < 1e-9 and np.all(rig.on_mirror(np, tuple(M.T)))
    n = rig.mirror_normal(M)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
    incoming, to_point = rig.incoming(M), normalize(p - M)
    np.testing.assert_allclose(to_point, incoming - 2 * np.einsum("ij,ij->i", incoming, n)[:, None] * n, atol=1e-9)
    np.testing.assert_allclose(M, o, atol=1e-10)
    # the pixel where the camera sees itself (or the mirror's singular apex) is in the image
    assert rig.in_image(rig.blind_pixel[None]).all()


@pytest.mark.parametrize("kind,example", RIG_EXAMPLES)
def test_unknown_field_lists_valid_ones(kind, example):
    with pytest.raises(ConfigError, match="valid: .*"):
        load_rig({"kind": kind, "no_such_field": 1.0})


def test_unknown_kind_lists_valid_kinds():
    with pytest.raises(ConfigError, match="fisheye, hypercatadioptric"):
        load_rig({"kind": "hyperbolic"})


def test_equidistant_fisheye_point_by_hand():
    rig = load_rig({"kind": "fisheye", "f": 200.0, "cx": 500.0, "cy": 400.0})
    # 60 degrees off axis, in the x-z plane: r = f theta = 200 pi / 3 to the right
    p = np.array([math.sin(math.pi / 3), 0.0, math.cos(math.pi / 3)]) * 2.5
    q, ok = rig.project(p)
    assert ok
    np.testing.assert_allclose(q, [500.0 + 200.0 * math.pi / 3, 400.0], atol=1e-9)
    # 100 degrees off axis, straight down in the image (y down)
    p = np.array([0.0, math.sin(math.radians(100)), math.cos(math.radians(100))])
    q, ok = rig.project(p)
    assert not ok  # the default field of view is 180 degrees
    rig200 = load_rig({"kind": "fisheye", "f": 200.0, "cx": 500.0, "cy": 400.0, "fov_deg": 200.0, "height": 1200})
    q, ok = rig200.project(p)
    assert ok
    np.testing.assert_allclose(q, [500.0, 400.0 + 200.0 * math.radians(100)], atol=1e-9)


def test_central_hyperbolic_point_by_hand():
    """The mirror vertex is seen at the principal point; a point on the rim as computed by hand."""
    rig = load_rig({"kind": "hypercatadioptric", "a": 0.02, "b": 0.02, "rim_radius": 0.03})
    c = math.sqrt(0.02**2 + 0.02**2)
    q, ok = rig.project(np.array([0.0, 0.0, -3.0]))  # straight below the mirror
    assert ok
    np.testing.assert_allclose(q, [511.5, 383.5], atol=1e-9)
    # A point seen along the direction from the inner focus through the mirror
    # point at r = 0.025, z = -c + b sqrt(1 + r^2/a^2): it images where the
    # camera (at z = -2c) sees that mirror point.
    r = 0.025
    zm = -c + 0.02 * math.sqrt(1 + r**2 / 0.02**2)
    p = 4.0 * np.array([r, 0.0, zm]) / math.hypot(r, zm)
    q, ok = rig.project(p)
    assert ok
    np.testing.assert_allclose(q, [511.5 + 780.0 * r / (zm + 2 * c), 383.5], atol=1e-9)


def test_central_hyperbolic_equals_unified_model():
    """Aligned, the rig is the unified model xi = 2bc/(b^2+c^2), f_u = f a^2/(b^2+c^2), z reversed."""
    rig = load_rig({"kind": "hypercatadioptric", "a": 0.03, "b": 0.018})
    eq = rig.equivalent()["ucm"]
    q = rig.valid_region(step=16)
    o, d, _ = rig.trace(q)
    v = normalize(o + 2.0 * d)  # bearing from the viewpoint (the inner focus, the origin)
    x, y, z = v[:, 0], v[:, 1], -v[:, 2]  # the unified model's frame has z reversed
    q_ucm = np.stack([eq["fx"] * x / (z + eq["xi"]) + eq["cx"], eq["fy"] * y / (z + eq["xi"]) + eq["cy"]], -1)
    assert np.max(np.linalg.norm(q_ucm - q, axis=-1)) < 1e-8
    # every traced ray passes through the inner focus
    dist = np.linalg.norm(np.cross(o, d), axis=-1)
    assert dist.max() < 1e-12


@pytest.mark.parametrize("example", ["misaligned", "strongly-misaligned"])
def test_reflection_law_at_solved_mirror_point(example, rng):
    """At the mirror point project() solves for, the normal bisects the directions to camera and point."""
    rig = make_rig("hypercatadioptric", example)
    assert not rig.central and rig.equivalent() is None
    dirs = normalize(rng.normal(size=(400, 3)) * [1, 1, 0.3] - [0, 0, 0.3])
    p = dirs * rng.uniform(0.2, 5.0, size=(400, 1))
    q, ok = rig.project(p)
    assert ok.sum() > 100
    M, conv = rig.mirror_points(p[ok])
    assert conv.all()
    n = rig.mirror_normal(M)
    to_cam, to_point = normalize(rig.C - M), normalize(p[ok] - M)
    # equal angles, coplanar with the normal
    np.testing.assert_allclose(np.einsum("ij,ij->i", to_cam, n), np.einsum("ij,ij->i", to_point, n), atol=1e-10)
    np.testing.assert_allclose(np.einsum("ij,ij->i", np.cross(to_cam, to_point), n), 0.0, atol=1e-10)
    # M is on the mirror, and the camera sees M at the projected pixel
    np.testing.assert_allclose(M[:, 2], rig._mirror_height(M[:, 0] ** 2 + M[:, 1] ** 2), atol=1e-14)
    o, d, valid = rig.trace(q[ok])
    assert valid.all()
    np.testing.assert_allclose(o, M, atol=1e-9)


def test_misaligned_rig_is_not_central():
    rig = make_rig("hypercatadioptric", "misaligned")
    o, d, _ = rig.trace(rig.valid_region(step=16))
    # distance of the rays to the inner focus: millimetres, not zero
    dist = np.linalg.norm(np.cross(o, d), axis=-1)
    assert dist.max() > 1e-4


def test_camera_inside_mirror_is_rejected():
    with pytest.raises(ConfigError, match="inside or above the mirror"):
        load_rig({"kind": "hypercatadioptric", "misalignment": {"translation": [0.0, 0.0, 0.06]}})
