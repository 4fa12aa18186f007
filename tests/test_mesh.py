"""mirror = "mesh": the mirror as scene geometry seen by a stock Mitsuba camera, against the analytic rig."""

import math

import numpy as np
import pytest

from omnibench.conventions import normalize, transform_points
from omnibench.errors import ConfigError
from omnibench.renderers.ops import NP
from omnibench.renderers.mirror_mesh import RADIANCE, SCENE_UNITS_PER_M, disc_rings, mount_hits
from omnibench.renderers.rigs import RIGS, load_rig

from rigcases import make_rig

# every mirror rig with a mesh mode gives a "misaligned-mesh" example
MESH_RIGS = [kind for kind, cls in RIGS.items() if "misaligned-mesh" in cls.examples]


def perspective(rig) -> bool:
    """A pinhole camera (focal lengths in px); else the paracatadioptric rig's orthographic one."""
    return hasattr(rig, "fx")


def analytic_twin(rig):
    return load_rig({**rig.to_dict(), "mirror": "analytic"})


def test_disc_rings_tile_the_disc():
    xy, tris = disc_rings(0.03, 20)
    assert len(tris) == 6 * 20**2 and len(xy) == 1 + 3 * 20 * 21
    assert np.abs(np.hypot(xy[:, 0], xy[:, 1])).max() <= 0.03 * (1 + 1e-12)
    a, b, c = (xy[tris[:, k]] for k in range(3))
    area = 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    assert np.all(np.abs(area) > 0)  # no degenerate triangle
    # they cover the inscribed 120-gon exactly, without overlap
    n = 120
    assert np.abs(area).sum() == pytest.approx(0.5 * n * 0.03**2 * math.sin(2 * math.pi / n), rel=1e-12)
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    assert count.max() == 2 and np.count_nonzero(count == 1) == n  # a manifold disc: only the rim is open


@pytest.mark.parametrize("kind", MESH_RIGS)
def test_mirror_mesh_lies_on_the_exact_surface_and_faces_the_camera(kind):
    rig = make_rig(kind, "misaligned-mesh")
    M, n, tris = rig.parts.mirror_mesh()
    assert len(tris) == rig.parts.triangle_count() == 6 * 150**2
    np.testing.assert_allclose(M, rig.mirror_point(M[:, :2]), atol=1e-15)
    np.testing.assert_allclose(n, rig.mirror_normal(M), atol=1e-15)
    a, b, c = (M[tris[:, k]] for k in range(3))
    face = np.cross(b - a, c - a)
    assert np.all(np.einsum("ij,ij->i", face, n[tris].mean(axis=1)) > 0)  # winding agrees with the normals
    assert np.all(np.einsum("ij,ij->i", n, normalize(rig.parts.viewpoint - M)) > 0)  # the camera sees the front


@pytest.mark.parametrize("kind", MESH_RIGS)
def test_stock_sensor_rays_are_the_rig_camera_rays(kind):
    """Mitsuba's sensor (mm scene units, its own frame and pixel convention) traces the rig's camera rays."""
    from omnibench.renderers.mitsuba_env import mitsuba

    mi = mitsuba()
    rig = make_rig(kind, "misaligned-mesh")
    w, h = rig.width, rig.height
    film = {"type": "hdrfilm", "width": w, "height": h}
    sensor = mi.load_dict({**rig.stock_sensor(mi, SCENE_UNITS_PER_M), "film": film})
    u, v = (g.ravel() for g in np.meshgrid(np.arange(0.0, w, 37.0), np.arange(0.0, h, 41.0)))
    # OpenCV pixel (u, v) is the centre of Mitsuba's film pixel [u, u + 1]
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f((u + 0.5) / w, (v + 0.5) / h), mi.Point2f(0.5, 0.5))
    o = np.array(ray.o, dtype=float).T / SCENE_UNITS_PER_M
    d = normalize(np.array(ray.d, dtype=float).T)
    if perspective(rig):
        expected = normalize(np.stack([(u - rig.cx) / rig.fx, (v - rig.cy) / rig.fy, np.ones_like(u)], -1) @ rig.R.T)
        start = rig.C
    else:
        expected = np.broadcast_to(rig.d_cam, d.shape)
        start = np.stack([(u - rig.cx) / rig.sx, (v - rig.cy) / rig.sy, np.zeros_like(u)], -1) @ rig.R.T + rig.t
    assert np.linalg.norm(np.cross(d, expected), axis=-1).max() < 3e-7  # radians
    assert np.linalg.norm(np.cross(o - start, d), axis=-1).max() < 1e-8  # metres off the rig's camera ray
    # and every ray starts in front of the camera but before the mirror
    M = rig.parts.mirror_mesh()[0]
    origin = rig.parts.origin  # the camera frame's origin
    ahead = (o - origin) @ rig.R[:, 2]
    assert ahead.min() > 0 if perspective(rig) else True
    assert ahead.max() < ((M - origin) @ rig.R[:, 2]).min()
    if not perspective(rig):
        np.testing.assert_allclose(ahead, -rig.spec["mesh"]["standoff"] + 1e-4, atol=1e-8)


@pytest.mark.parametrize("kind", MESH_RIGS)
def test_rim_mount_and_body_hide_nothing_the_ground_truth_calls_valid(kind):
    rig = make_rig(kind, "misaligned-mesh")
    o, d, valid = rig.trace(rig.valid_region(step=3))
    assert valid.all() and len(o) > 20000
    assert not mount_hits(rig.parts, o, d).any()
    assert not rig.parts.blocks(NP, tuple(o.T), tuple(d.T)).any()


@pytest.mark.parametrize("kind", MESH_RIGS)
def test_the_camera_sees_its_own_body_at_its_blind_pixel(kind):
    rig = make_rig(kind, "misaligned-mesh")
    twin = analytic_twin(rig)
    centre = rig.blind_pixel[None]  # near the image centre: the misalignment moves it
    assert np.linalg.norm(centre - [rig.cx, rig.cy]) < 40.0
    assert twin.trace(centre)[2].all() and not rig.trace(centre)[2].any()
    below = np.array([[0.0, 0.0, -2.0]])  # straight below the mirror: behind the camera's body
    assert twin.project(below)[1].all() and not rig.project(below)[1].any()
    # elsewhere the two agree exactly
    q = twin.valid_region(step=16)
    keep = rig.trace(q)[2]
    assert 0.9 < keep.mean() < 1.0
    for a, b in zip(rig.trace(q[keep]), twin.trace(q[keep])):
        np.testing.assert_array_equal(a, b)


def test_mesh_mode_errors():
    with pytest.raises(ConfigError, match="square pixels"):
        load_rig({"kind": "hypercatadioptric", "mirror": "mesh", "camera": {"fy": 781.0}})
    with pytest.raises(ConfigError, match="standoff"):
        load_rig({"kind": "paracatadioptric", "mirror": "mesh", "mesh": {"standoff": 0.005}})
    with pytest.raises(ConfigError, match="not one of"):
        load_rig({"kind": "hypercatadioptric", "mirror": "glass"})


# -- renders ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def renders():
    """Two views per rig, rendered through the mesh (stock sensor) and the analytic sensor, same seeds."""
    from omnibench.renderers.poses import PoseSampler
    from omnibench.renderers.scene import TargetScene, to_uint8
    from omnibench.renderers.targets import Chessboard

    board = Chessboard()
    out = {}
    for kind in MESH_RIGS:
        rig = make_rig(kind, "misaligned-mesh")
        poses = PoseSampler(rig, board).sample(2, np.random.default_rng(3))
        images = {}
        for mode, r in (("mesh", rig), ("analytic", analytic_twin(rig))):
            with TargetScene(r, board) as scene:
                images[mode] = [to_uint8(scene.render(T, seed=i)) for i, T in enumerate(poses)]
        truth = [rig.project(transform_points(T, board.points)) for T in poses]
        out[kind] = (rig, images, truth)
    return out


@pytest.mark.render
@pytest.mark.parametrize("kind", MESH_RIGS)
def test_mesh_and_analytic_renders_give_the_same_corners(renders, kind):
    """Detected corners agree within 0.05 px RMS (measured: about 0.003 px, 135 000 triangles)."""
    from omnibench.detect.chessboard import detect_chessboard
    from omnibench.observe import match_to_truth

    rig, images, truth = renders[kind]
    diffs = []
    for k, (q, ok) in enumerate(truth):
        assert ok.all()
        q = np.where(ok[:, None], q, np.nan)
        found = {}
        for mode in ("mesh", "analytic"):
            det = detect_chessboard(images[mode][k], (9, 6))
            assert det is not None, f"{mode} view {k} not detected"
            ids, pts = match_to_truth(det, q, 3.0)
            assert len(ids) == 54
            found[mode] = pts[np.argsort(ids)]
        diffs.append(np.linalg.norm(found["mesh"] - found["analytic"], axis=-1))
    rms = float(np.sqrt(np.mean(np.concatenate(diffs) ** 2)))
    assert rms < 0.05, f"mesh vs analytic: {rms:.4f} px RMS"


@pytest.mark.render
@pytest.mark.parametrize("kind", MESH_RIGS)
def test_mesh_render_shows_the_rig_itself(renders, kind):
    rig, images, _ = renders[kind]
    mesh, analytic = images["mesh"][0], images["analytic"][0]
    u, v = (int(round(x)) for x in rig.blind_pixel)
    own = {round(255 * RADIANCE[k]) for k in ("lens", "body")}
    assert analytic[v, u] == 0 and mesh[v, u] in own  # its own lens or body, reflected
    # beyond the rim band the mount's dark grey, where the analytic render is black
    q = _rim_pixels(rig, radius=1.5)
    mount = [mesh[int(round(y)), int(round(x))] for x, y in q]
    assert len(q) > 4 and np.median(mount) == round(255 * RADIANCE["mount"])
    assert max(analytic[int(round(y)), int(round(x))] for x, y in q) == 0
    # the rim band: a bright ring just outside the mirror's image
    ring = [mesh[int(round(q[1])), int(round(q[0]))] for q in _rim_pixels(rig)]
    assert np.median(ring) == round(255 * RADIANCE["rim"])


def _rim_pixels(rig, radius=1.04, n=32):
    """Pixels of the circle ``radius`` rims out on the rim band and mount (default: the middle of the band)."""
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    m = rig.parts.mount_profile()
    r = radius * rig.rim
    M = np.stack([r * np.cos(phi), r * np.sin(phi), np.full(n, m["z_rim"] + (r - rig.rim) * m["slope"])], -1)
    if perspective(rig):
        p = (M - rig.C) @ rig.R
        q = np.stack([rig.fx * p[:, 0] / p[:, 2] + rig.cx, rig.fy * p[:, 1] / p[:, 2] + rig.cy], -1)
    else:
        p = (M - rig.t) @ rig.R
        q = np.stack([rig.sx * p[:, 0] + rig.cx, rig.sy * p[:, 1] + rig.cy], -1)
    return q[rig.in_image(q, 2.0)]


def test_poses_fill_the_annulus_around_the_cameras_own_reflection():
    """In mesh mode the valid region has a hole (the camera's reflection): twelve views still fit around it."""
    from omnibench.renderers.poses import PoseSampler
    from omnibench.renderers.targets import Chessboard

    rig = make_rig("paracatadioptric", "misaligned-mesh")
    board = Chessboard()
    sampler = PoseSampler(rig, board)
    assert sampler.r_holes[0] > 0.1 * sampler.r_maxes[0]
    poses = sampler.sample(12, np.random.default_rng(0))
    radii = []
    for T in poses:
        q, ok = rig.project(transform_points(T, board.points))
        assert ok.all()
        radii.append(np.linalg.norm(q - sampler.centres[0], axis=-1).min())
    assert min(radii) > sampler.r_holes[0] and min(radii) < 0.5 * sampler.r_maxes[0]  # close in, not on it
