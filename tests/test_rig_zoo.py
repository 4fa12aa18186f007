"""The rig zoo: ideal fisheyes against their closed-form models, the parabolic
mirror against the unified model and the reflection law, the real lens against
paraxial optics and an independent Snell retrace."""

import math

import numpy as np
import pytest

from omnibench.conventions import normalize
from omnibench.errors import ConfigError
from omnibench.renderers.rigs import RIGS, load_rig

from rigcases import make_rig

FISHEYES = list(RIGS.get("fisheye").examples)


# -- the camera models, written out from their papers (independent of the rigs) -------
def model_project(model: str, P: dict, v: np.ndarray) -> np.ndarray:
    """Pixels of camera-frame bearings ``v (N, 3)`` under ``model`` with parameters ``P``."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    rho = np.linalg.norm(v, axis=-1)
    if model == "kannala-brandt":
        r = np.hypot(x, y)
        t = np.arctan2(r, z)
        td = t * (1 + P["k1"] * t**2 + P["k2"] * t**4 + P["k3"] * t**6 + P["k4"] * t**8)
        mx, my = td * x / r, td * y / r
    else:
        if model == "ucm":  # Mei / Geyer-Daniilidis
            den = z + P["xi"] * rho
        elif model == "eucm":  # Khomutenko et al. 2016
            a, b = P["alpha"], P["beta"]
            den = a * np.sqrt(b * (x * x + y * y) + z * z) + (1 - a) * z
        elif model == "double-sphere":  # Usenko et al. 2018
            xi, a = P["xi"], P["alpha"]
            d2 = np.sqrt(x * x + y * y + (xi * rho + z) ** 2)
            den = a * d2 + (1 - a) * (xi * rho + z)
        else:
            raise AssertionError(model)
        mx, my = x / den, y / den
    return np.stack([P["fx"] * mx + P["cx"], P["fy"] * my + P["cy"]], -1)


@pytest.mark.parametrize("example", FISHEYES)
def test_ideal_fisheye_equals_its_models(example):
    rig = make_rig("fisheye", example)
    eq = rig.equivalent()
    assert eq, "every ideal lens has an exactly equal model"
    q = rig.valid_region(step=10)
    _, v, valid = rig.trace(q)
    assert valid.all()
    for model, params in eq.items():
        assert list(params)[:4] == ["fx", "fy", "cx", "cy"]
        err = np.linalg.norm(model_project(model, params, v) - q, axis=-1)
        assert err.max() < 1e-8, f"{example} as {model}: {err.max():.2e} px"


@pytest.mark.parametrize("example", FISHEYES)
def test_ideal_fisheye_matches_the_methods_models(example):
    """Where methods/models has the model, its project() agrees (names and formula)."""
    from omnibench.methods.models import MODELS

    rig = make_rig("fisheye", example)
    q = rig.valid_region(step=16)
    _, v, _ = rig.trace(q)
    checked = 0
    for model, params in rig.equivalent().items():
        if model not in MODELS:
            continue
        cls = MODELS.get(model)
        q2, ok = cls.project(cls.params_from_dict(params), v)
        inside = np.cos(np.radians(89.0)) < v[:, 2]  # cv2-style models may stop at 90 degrees
        assert ok[inside].all()
        assert np.max(np.linalg.norm(q2[ok] - q[ok], axis=-1)) < 1e-7
        checked += 1
    if not checked:
        pytest.skip("none of this rig's equivalent models is registered in methods/models yet")


@pytest.mark.parametrize("projection,theta_deg,r_over_f", [
    ("equidistant", 60.0, math.pi / 3),
    ("equisolid", 60.0, 1.0),  # 2 sin 30
    ("stereographic", 90.0, 2.0),  # 2 tan 45
    ("orthographic", 30.0, 0.5),  # sin 30
    ("ucm", 90.0, 1.0),  # sin 90 / (cos 90 + xi), xi = 1 (the default)
])
def test_fisheye_point_by_hand(projection, theta_deg, r_over_f):
    rig = load_rig({"kind": "fisheye", "projection": projection, "f": 150.0, "cx": 500.0, "cy": 400.0,
                    "fov_deg": 179.0 if projection == "orthographic" else 180.0})
    t = math.radians(theta_deg)
    q, ok = rig.project(np.array([0.0, math.sin(t), math.cos(t)]) * 3.0)  # straight down in the image
    assert ok
    np.testing.assert_allclose(q, [500.0, 400.0 + 150.0 * r_over_f], atol=1e-9)


def test_kannala_brandt_fisheye_by_hand():
    k = [0.02, -0.003, 0.0004, -0.00002]
    rig = load_rig({"kind": "fisheye", "projection": "kannala-brandt", "f": 200.0, "fy": 210.0,
                    **{f"k{i + 1}": k[i] for i in range(4)}})
    t = math.radians(80.0)
    td = t * (1 + k[0] * t**2 + k[1] * t**4 + k[2] * t**6 + k[3] * t**8)
    q, ok = rig.project(np.array([math.sin(t), 0.0, math.cos(t)]))
    assert ok
    np.testing.assert_allclose(q, [511.5 + 200.0 * td, 383.5], atol=1e-9)
    assert rig.spec["fx"] == 200.0 and rig.spec["fy"] == 210.0  # dataset.json records both


@pytest.mark.parametrize("table,match", [
    ({"projection": "orthographic", "fov_deg": 190.0}, "domain"),
    ({"projection": "ucm", "xi": 0.1, "fov_deg": 195.0}, "domain"),  # needs fov <= 2 acos(-0.1) = 191.5
    ({"projection": "eucm", "alpha": 1.3}, "alpha"),
    ({"projection": "double-sphere", "alpha": -0.1}, "alpha"),
    ({"projection": "kannala-brandt", "k1": -0.5, "fov_deg": 200.0}, "domain"),  # theta_d folds back
    ({"projection": "pinhole"}, "not one of"),
])
def test_fisheye_rejects_parameters_outside_the_domain(table, match):
    with pytest.raises(ConfigError, match=match):
        load_rig({"kind": "fisheye", **table})


# -- paracatadioptric --------------------------------------------------------------
def test_central_parabolic_equals_unified_model_xi_1():
    """Aligned: the unified model xi = 1 with fx_u = scale_x h, in the mirror frame with z reversed."""
    h, sx, sy = 0.021, 11500.0, 11800.0
    rig = load_rig({"kind": "paracatadioptric", "h": h, "camera": {"scale_x": sx, "scale_y": sy}})
    eq = rig.equivalent()
    assert eq["ucm"]["xi"] == 1.0 and eq["ucm"]["fx"] == pytest.approx(sx * h) and eq["ucm"]["fy"] == pytest.approx(sy * h)
    q = rig.valid_region(step=12)
    o, d, valid = rig.trace(q)
    assert valid.all() and len(q) > 500
    assert np.linalg.norm(np.cross(o, d), axis=-1).max() < 1e-15  # every ray through the focus
    v = normalize(o + 3.0 * d) * [1, 1, -1]
    for model, params in eq.items():
        err = np.linalg.norm(model_project(model, params, v) - q, axis=-1)
        assert err.max() < 1e-8, f"{model}: {err.max():.2e} px"
        from omnibench.methods.models import MODELS

        if model in MODELS:  # and the methods' own implementation of it, where it exists
            cls = MODELS.get(model)
            q2, ok = cls.project(cls.params_from_dict(params), v)
            assert ok.all() and np.max(np.linalg.norm(q2 - q, axis=-1)) < 1e-7
    assert rig.priors()["mirror_shape"] == {"kind": "paraboloid", "h": h, "rim_radius": 0.03}
    # by hand: the mirror point at the focus height (r = h) reflects the horizon; it is
    # seen h * scale pixels from the axis
    p = np.array([[5.0, 0.0, 0.0], [0.0, -7.0, 0.0]])
    q, ok = rig.project(p)
    assert ok.all()
    np.testing.assert_allclose(q, [[511.5 + sx * h, 383.5], [511.5, 383.5 - sy * h]], atol=1e-9)


@pytest.mark.parametrize("example", ["misaligned", "strongly-misaligned"])
def test_parabolic_reflection_law_at_solved_mirror_point(example, rng):
    rig = make_rig("paracatadioptric", example)
    assert not rig.central and rig.equivalent() is None
    p = normalize(rng.normal(size=(400, 3)) * [1, 1, 0.4] - [0, 0, 0.3]) * rng.uniform(0.1, 5.0, size=(400, 1))
    q, ok = rig.project(p)
    assert ok.sum() > 100
    M, conv = rig.mirror_points(p[ok])
    assert conv.all()
    n = rig.mirror_normal(M)
    incoming = rig.d_cam  # parallel rays from the orthographic camera
    to_point = normalize(p[ok] - M)
    np.testing.assert_allclose(to_point, incoming - 2 * (n @ incoming)[:, None] * n, atol=1e-10)
    np.testing.assert_allclose(M[:, 2], rig.mirror_height(M[:, 0] ** 2 + M[:, 1] ** 2), atol=1e-15)
    # the pixel's parallel ray meets the mirror at M
    o, d, valid = rig.trace(q[ok])
    assert valid.all()
    np.testing.assert_allclose(o, M, atol=1e-10)
    # and the rays miss the focus by millimetres: not central
    o, d, _ = rig.trace(rig.valid_region(step=16))
    assert np.linalg.norm(np.cross(o, d), axis=-1).max() > 1e-4


def test_parabolic_axial_shift_keeps_it_central():
    rig = load_rig({"kind": "paracatadioptric", "misalignment": {"translation": [0.0, 0.0, 0.05]}})
    assert rig.central
    o, d, _ = rig.trace(rig.valid_region(step=16))
    assert np.linalg.norm(np.cross(o, d), axis=-1).max() < 1e-15


# -- lens-prescription ---------------------------------------------------------------
def _retrace_forward(rig, o, d):
    """Light from the scene along -d through every surface to the sensor, in 3D, independently.

    Returns where it crosses the stop plane and where it meets the sensor (lens frame, m).
    """
    P = o + np.array([0.0, 0.0, rig._z_pupil]) + 1e-3 * d  # start in front of the lens
    D = -d
    stop_hit = None
    for s in rig.lens.surfaces:
        if s.curvature == 0.0:
            t = (s.z - P[:, 2]) / D[:, 2]
            X, N = P + t[:, None] * D, np.tile([0.0, 0.0, 1.0], (len(P), 1))
        else:
            R = 1.0 / s.curvature
            C = np.array([0.0, 0.0, s.z - R])
            b = np.einsum("ij,ij->i", D, P - C)
            disc = b * b - (np.einsum("ij,ij->i", P - C, P - C) - R * R)
            ts = np.stack([-b - np.sqrt(disc), -b + np.sqrt(disc)], -1)
            Xs = P[:, None] + ts[..., None] * D[:, None]
            # the cap around the vertex: on the vertex's side of the centre
            pick = np.argmin(np.abs(Xs[..., 2] - s.z), axis=-1)
            X = Xs[np.arange(len(P)), pick]
            N = normalize(X - C) * np.sign(R)  # points toward +z near the vertex
        assert np.all(np.hypot(X[:, 0], X[:, 1]) <= s.half_aperture + 1e-12)
        if s.is_stop:
            stop_hit = X
        # Snell: n1 sin(i) = n2 sin(t), in the plane of D and N
        eta = s.n_before / s.n_after
        cos_i = -np.einsum("ij,ij->i", D, N)
        cos_t = np.sqrt(1 - eta**2 * (1 - cos_i**2))
        D = eta * D + (eta * cos_i - cos_t)[:, None] * N
        P = X
    t = (rig.z_sensor - P[:, 2]) / D[:, 2]
    return stop_hit, P + t[:, None] * D


@pytest.mark.parametrize("example", list(RIGS.get("lens-prescription").examples))
def test_lens_chief_rays_obey_snell_and_pass_the_stop_centre(example):
    rig = make_rig("lens-prescription", example)
    q = rig.valid_region(step=24)
    o, d, valid = rig.trace(q)
    assert valid.all() and len(q) > 200
    stop_hit, sensor_hit = _retrace_forward(rig, o, d)
    assert np.abs(stop_hit[:, :2]).max() < 1e-12  # the chief ray: through the stop centre
    expected = np.stack([(rig.cx - q[:, 0]) * rig.pitch_x, (rig.cy - q[:, 1]) * rig.pitch_y], -1)
    err_px = np.abs(sensor_hit[:, :2] - expected) / [rig.pitch_x, rig.pitch_y]
    assert err_px.max() < 1e-9


def test_muller_lens_paraxial_and_real_ray_figures():
    """EFL 9.99 mm, BFD 23.16 mm; chief ray height within 0.65 % of f theta to 70 deg;
    the chief ray clipped past about 75 deg; the entrance pupil moves by millimetres."""
    rig = make_rig("lens-prescription", "muller-fisheye")
    assert rig.lens.efl == pytest.approx(9.991e-3, abs=2e-6)
    assert rig.lens.bfd == pytest.approx(23.161e-3, abs=2e-6)
    assert not rig.central
    f = rig.lens.efl
    for deg in (10.0, 30.0, 50.0, 60.0, 70.0):
        t = math.radians(deg)
        q, ok = rig.project(np.array([math.sin(t), 0.0, math.cos(t)]) * 1e3)  # far away, to the right
        assert ok
        assert abs(q[1] - rig.cy) < 1e-9 and q[0] > rig.cx  # upright image, on the horizontal line
        r = (q[0] - rig.cx) * rig.pitch_x
        assert abs(r / (f * t) - 1) < 0.0065, f"{deg} deg: {r / (f * t) - 1:+.4f}"
    theta, shift = rig.pupil_shift()
    assert 73.0 < math.degrees(theta.max()) < 76.0
    assert 1e-3 < shift.max() < 5e-3
    edge = math.radians(77.0)
    assert not rig.project(np.array([math.sin(edge), 0.0, math.cos(edge)]))[1]
    unclipped = load_rig({"kind": "lens-prescription", "clip_apertures": False})
    assert unclipped.project(np.array([math.sin(edge), 0.0, math.cos(edge)]))[1]


def test_lens_prescription_file_errors(tmp_path):
    crossing = tmp_path / "crossing.dat"
    crossing.write_text("# radius sep n aperture\n20 0 1.5 10\n-20 5 1 10\n0 5 0 4\n")
    with pytest.raises(ConfigError, match="cross"):
        load_rig({"kind": "lens-prescription", "prescription": str(crossing)})
    bad = tmp_path / "bad.dat"
    bad.write_text("20 2 1.5\n")
    with pytest.raises(ConfigError, match="bad.dat:1: expected 4 numbers"):
        load_rig({"kind": "lens-prescription", "prescription": str(bad)})
    with pytest.raises(ConfigError, match="shipped: muller-fisheye-10mm"):
        load_rig({"kind": "lens-prescription", "prescription": "no-such-lens"})


# -- ellipsoidal ---------------------------------------------------------------------
def test_central_ellipsoidal_equals_unified_model():
    """Aligned: every ray through the upper focus; ucm with the hyperbola's formulas in the
    frame p_ucm = -p_mirror."""
    a, b = 0.021, 0.033
    rig = load_rig({"kind": "ellipsoidal", "a": a, "b": b, "rim_radius": 0.019})
    c = math.sqrt(b * b - a * a)
    eq = rig.equivalent()["ucm"]
    assert eq["xi"] == pytest.approx(2 * b * c / (b * b + c * c)) and eq["fx"] == pytest.approx(700 * a * a / (b * b + c * c))
    q = rig.valid_region(step=12)
    o, d, valid = rig.trace(q)
    assert valid.all() and len(q) > 500
    assert np.linalg.norm(np.cross(o, d), axis=-1).max() < 1e-15
    err = np.linalg.norm(model_project("ucm", eq, -d) - q, axis=-1)
    assert err.max() < 1e-8
    # by hand: the vertex reflects the camera's axis straight back down, to the principal point
    q0, ok = rig.project(np.array([0.0, 0.0, -2.0]))
    assert ok
    np.testing.assert_allclose(q0, [511.5, 383.5], atol=1e-9)


def test_ellipsoidal_reflection_law_at_solved_mirror_point(rng):
    rig = make_rig("ellipsoidal", "misaligned")
    assert not rig.central and rig.equivalent() is None
    p = normalize(rng.normal(size=(400, 3)) * [1, 1, 0.5] - [0, 0, 0.6]) * rng.uniform(0.1, 5.0, size=(400, 1))
    q, ok = rig.project(p)
    assert ok.sum() > 100
    M, conv = rig.mirror_points(p[ok])
    assert conv.all()
    n = rig.mirror_normal(M)
    incoming = normalize(M - rig.C)
    np.testing.assert_allclose(normalize(p[ok] - M), incoming - 2 * np.einsum("ij,ij->i", incoming, n)[:, None] * n,
                               atol=1e-10)
    o, d, valid = rig.trace(q[ok])
    assert valid.all()
    np.testing.assert_allclose(o, M, atol=1e-10)
    assert np.linalg.norm(np.cross(o, d), axis=-1).max() > 1e-4  # not central


def test_ellipsoidal_rejects_camera_outside():
    with pytest.raises(ConfigError, match="inside the ellipsoid"):
        load_rig({"kind": "ellipsoidal", "misalignment": {"translation": [0.0, 0.0, -0.02]}})


# -- the jeng-tsai-2008 preset ---------------------------------------------------------
def test_jeng_tsai_preset_reproduces_their_camera_pose():
    """Base-plane points map into the camera as their eq. 4 says (p_cam = R p_base + T),
    and 12 of the 16 rim marks fall inside the 640 x 480 image (their Fig. 4)."""
    import tomllib
    from pathlib import Path

    from omnibench.conventions import rotvec_to_matrix

    rig = make_rig("hypercatadioptric", "jeng-tsai-2008")
    toml = tomllib.loads((Path(__file__).parents[1] / "bench/rigs/hyper-jeng-tsai-2008.toml").read_text())
    assert load_rig(toml["rig"]).spec == rig.spec
    a, b, m = rig.a, rig.b, rig.rim
    d = b * math.sqrt(1 + m * m / (a * a)) - rig.c  # base plane height above the focus: (b + h) - c
    R = rotvec_to_matrix([0, 0, 0.007]) @ rotvec_to_matrix([0, 0.035, 0]) @ rotvec_to_matrix([0.013, 0, 0])
    T = np.array([-2.99e-3, 0.96e-3, 88.67e-3])
    phi = np.radians(11.25 + 22.5 * np.arange(16))
    p_base = np.stack([m * np.cos(phi), m * np.sin(phi), np.zeros(16)], -1)
    p_cam = (p_base + [0, 0, d] - rig.C) @ rig.R  # the rig's camera frame: R_mirror_cam^T (p - C)
    np.testing.assert_allclose(p_cam, p_base @ R.T + T, atol=1e-12)
    q = 580.0 * p_cam[:, :2] / p_cam[:, 2:] + [319.5, 239.5]
    assert np.count_nonzero(rig.in_image(q)) == 12
    assert not rig.central
    assert abs(rig.C[2] + 2 * rig.c) < 5e-4  # the camera sits near the outer focus


# -- parabolic-spherical ---------------------------------------------------------------
@pytest.mark.parametrize("example", list(RIGS.get("parabolic-spherical").examples))
def test_parabolic_spherical_reflects_twice_back_into_the_camera(example):
    """Undo both reflections independently: the light reaches the camera centre."""
    rig = make_rig("parabolic-spherical", example)
    q = rig.valid_region(step=16)
    o, d, valid = rig.trace(q)
    assert valid.all() and len(q) > 500
    h = rig.h
    np.testing.assert_allclose(o[:, 2], (o[:, 0] ** 2 + o[:, 1] ** 2 - h * h) / (2 * h), atol=1e-15)
    n = normalize(np.stack([o[:, 0], o[:, 1], np.full(len(o), -h)], -1))
    back = -(d - 2 * np.einsum("ij,ij->i", d, n)[:, None] * n)  # toward the sphere
    centre = np.array([0.0, 0.0, rig.zc])
    b = np.einsum("ij,ij->i", back, o - centre)
    t = -b + np.sqrt(b * b - (np.einsum("ij,ij->i", o - centre, o - centre) - rig.rs**2))
    S = o + t[:, None] * back
    ns = normalize(S - centre)
    to_cam = back - 2 * np.einsum("ij,ij->i", back, ns)[:, None] * ns
    miss = np.linalg.norm(np.cross(rig.C - S, to_cam), axis=-1)
    assert miss.max() < 1e-12 and np.all(np.einsum("ij,ij->i", rig.C - S, to_cam) > 0)
    # nearly central: the rays miss the paraboloid's focus by well under a millimetre, not by nothing
    dist = np.linalg.norm(np.cross(o, d), axis=-1)
    assert 1e-5 < dist.max() < 1e-3
    assert rig.equivalent() is None and not rig.central


# -- dual-fisheye ------------------------------------------------------------------------
@pytest.mark.parametrize("example", list(RIGS.get("dual-fisheye").examples))
def test_dual_fisheye_halves_are_its_two_lenses(example, rng):
    rig = make_rig("dual-fisheye", example)
    half = rig.width // 2
    q = rig.valid_region(step=10)
    left = q[:, 0] < half - 0.5
    assert 0.2 < left.mean() < 0.8
    o, d, valid = rig.trace(q)
    assert valid.all()
    # the left half is lens 0 (the rig frame), the right half lens 1 moved by R, t
    o0, d0, _ = rig.lenses[0].trace(q[left])
    np.testing.assert_allclose(d[left], d0, atol=1e-15)
    np.testing.assert_allclose(o[left], 0.0, atol=0)
    o1, d1, _ = rig.lenses[1].trace(q[~left] - [half, 0.0])
    np.testing.assert_allclose(d[~left], d1 @ rig.R.T, atol=1e-15)
    np.testing.assert_allclose(o[~left], np.broadcast_to(rig.t, o[~left].shape), atol=0)
    assert rig.central == (not np.any(rig.t))
    # points straight ahead of each lens land on its principal point
    s = rig.spec
    q, ok = rig.project(np.array([[0.0, 0.0, 3.0], rig.t + 3.0 * rig.R[:, 2]]))
    assert ok.all()
    np.testing.assert_allclose(q, [[s["lens0"]["cx"], s["lens0"]["cy"]], [s["lens1"]["cx"], s["lens1"]["cy"]]],
                               atol=1e-9)
    assert not rig.project(rig.blind_point[None])[1].any()
    # a far point on lens 0's image plane is seen by both (the overlap): not valid, one pixel per point
    far = np.array([[10.0, 0.0, 0.0]])
    assert rig.lenses[0].project(far)[1].all() and not rig.project(far)[1].any()


def test_dual_fisheye_default_is_back_to_back():
    rig = load_rig({"kind": "dual-fisheye"})
    np.testing.assert_allclose(rig.R, np.diag([-1.0, 1.0, -1.0]), atol=1e-15)
    assert rig.image_size == (2048, 1024) and not rig.central and rig.equivalent() is None
    # 195 degrees each: 7.5 degrees behind each lens's plane are seen by both
    t = math.radians(95.0)
    q, ok = rig.project(np.array([[math.sin(t), 0.0, math.cos(t)]]) * 50.0)
    assert not ok.any()
    t = math.radians(80.0)
    q, ok = rig.project(np.array([[math.sin(t), 0.0, math.cos(t)]]) * 50.0)
    assert ok.all() and q[0, 0] < 1024
    with pytest.raises(ConfigError, match="even"):
        load_rig({"kind": "dual-fisheye", "width": 2047})


# -- the caustic of non-central rigs ------------------------------------------------------
def test_caustic_extent():
    from omnibench.renderers.truth import caustic_extent

    central = caustic_extent(make_rig("hypercatadioptric", "central"))
    assert central["axial_extent_m"] < 1e-12 and central["radial_max_m"] < 1e-12 and central["miss_max_m"] < 1e-12
    # the real lens: chief rays cross the axis (radius 0) along the entrance pupil's path
    lens = make_rig("lens-prescription", "muller-fisheye")
    c = caustic_extent(lens, step=16)
    theta, shift = lens.pupil_shift()
    assert c["radial_max_m"] < 1e-12
    assert c["axial_m"][1] == pytest.approx(shift.max(), rel=0.1) and abs(c["axial_m"][0]) < 1e-4
    # misaligned mirrors: rays miss the axis by about a millimetre
    for kind in ("hypercatadioptric", "paracatadioptric"):
        c = caustic_extent(make_rig(kind, "misaligned"))
        assert 3e-4 < c["radial_max_m"] < 3e-3 and c["axial_5_95_m"][0] < c["axial_5_95_m"][1]
        assert c["axial_m"][0] <= c["axial_5_95_m"][0] and c["axial_5_95_m"][1] <= c["axial_m"][1]
    # the dual fisheye's two centres: on its axis, 20 mm apart
    c = caustic_extent(make_rig("dual-fisheye", "back-to-back"))
    assert c["axial_m"] == pytest.approx([-0.02, 0.0], abs=1e-12) and c["radial_max_m"] < 1e-12


# -- spherical and conical mirrors: checked against geometry written out here ----------------
def _camera_rays(rig, q):
    """The pinhole rays of pixels ``q (N, 2)`` in the rig frame, from the spec alone: origins, unit directions."""
    from omnibench.conventions import rotvec_to_matrix

    s = rig.spec
    cam, mis = s["camera"], s["misalignment"]
    R = rotvec_to_matrix(mis["rotation"])
    C = np.array(mis["translation"]) + [0.0, 0.0, -s["distance"]]
    m = np.stack([(q[:, 0] - cam["cx"]) / cam["fx"], (q[:, 1] - cam["cy"]) / cam["fy"], np.ones(len(q))], -1)
    return np.broadcast_to(C, m.shape), normalize(m @ R.T)


def _reflect(d, n):
    return d - 2 * np.einsum("ij,ij->i", d, n)[:, None] * n


@pytest.mark.parametrize("example", list(RIGS.get("spherical").examples))
def test_spherical_mirror_reflects_by_the_law_of_reflection(example):
    """Each pixel's ray meets the sphere where the closed-form line-sphere intersection says,
    leaves it mirrored about the radius, and the point it reaches projects back to the pixel."""
    rig = make_rig("spherical", example)
    R = rig.spec["sphere_radius"]
    q = rig.valid_region(step=16)
    o, d, valid = rig.trace(q)
    assert valid.all() and len(q) > 500
    C, v = _camera_rays(rig, q)
    b = np.einsum("ij,ij->i", C, v)
    t = -b - np.sqrt(b * b - (np.einsum("ij,ij->i", C, C) - R * R))  # the near intersection
    M = C + t[:, None] * v
    np.testing.assert_allclose(o, M, atol=1e-13)
    np.testing.assert_allclose(d, _reflect(v, M / R), atol=1e-12)
    q2, ok = rig.project(M + 0.8 * d)
    assert ok.all() and np.linalg.norm(q2 - q, axis=-1).max() < 1e-9
    # never central: the rays miss one another's best common point by millimetres
    from omnibench.renderers.truth import caustic_extent

    assert not rig.central and rig.equivalent() is None
    assert caustic_extent(rig, step=16)["miss_max_m"] > 1e-3
    if example == "aligned":  # by hand: the image centre sees straight down, back past the camera
        _, d0, ok0 = rig.trace(np.array([[rig.cx, rig.cy]]))
        assert ok0.all() and np.allclose(d0, [[0.0, 0.0, -1.0]], atol=1e-15)


def test_spherical_rejects_a_rim_beyond_the_silhouette():
    with pytest.raises(ConfigError, match="silhouette"):
        load_rig({"kind": "spherical", "rim_radius": 0.0295})


@pytest.mark.parametrize("example", list(RIGS.get("conical").examples))
def test_conical_mirror_reflects_on_its_flank(example):
    """Independent root finding (Brent's method on rho - z tan(alpha) along each camera ray) finds
    the rig's mirror point; the flank's normal, written from the cone's geometry, reflects the
    ray as the rig does; and the reached point projects back to the pixel."""
    from scipy.optimize import brentq

    rig = make_rig("conical", example)
    alpha = math.radians(rig.spec["half_angle_deg"])
    q = rig.valid_region(step=24)
    o, d, valid = rig.trace(q)
    assert valid.all() and len(q) > 400
    C, v = _camera_rays(rig, q)

    def flank(t, i):
        p = C[i] + t * v[i]
        return math.hypot(p[0], p[1]) - p[2] * math.tan(alpha)

    t = np.array([brentq(flank, 0.0, 1.0, args=(i,), xtol=1e-15) for i in range(len(q))])
    M = C + t[:, None] * v
    np.testing.assert_allclose(o, M, atol=1e-12)
    phi = np.arctan2(M[:, 1], M[:, 0])
    n = np.stack([math.cos(alpha) * np.cos(phi), math.cos(alpha) * np.sin(phi), np.full(len(q), -math.sin(alpha))], -1)
    np.testing.assert_allclose(d, _reflect(v, n), atol=1e-9)
    q2, ok = rig.project(M + 0.6 * d)
    assert ok.all() and np.linalg.norm(q2 - q, axis=-1).max() < 1e-6
    assert not rig.central and rig.equivalent() is None
    o_apex, _, ok_apex = rig.trace(rig.blind_pixel[None])  # the apex's pixel, where no normal exists
    assert np.abs(o_apex).max() < 1e-9  # a double root there: its rounding error is the square root's
    if example == "aligned":  # hit exactly: no reflection there
        assert not ok_apex.any()


def test_aligned_cone_rays_pass_through_the_cameras_images_in_its_flanks():
    """Aligned, the rays off the generator at azimuth phi all come from the camera centre mirrored in
    that flank's plane, on the circle of radius d sin(2 alpha) at height -d cos(2 alpha); they leave at
    2 alpha - theta from the axis (theta: the camera ray's angle from it)."""
    rig = load_rig({"kind": "conical", "half_angle_deg": 62.0, "distance": 0.025})
    alpha, dist = math.radians(62.0), 0.025
    q = rig.valid_region(step=16)
    o, d, _ = rig.trace(q)
    phi = np.arctan2(o[:, 1], o[:, 0])
    image = np.stack([-dist * math.sin(2 * alpha) * np.cos(phi), -dist * math.sin(2 * alpha) * np.sin(phi),
                      np.full(len(q), -dist * math.cos(2 * alpha))], -1)
    assert np.linalg.norm(np.cross(image - o, d), axis=-1).max() < 1e-11  # metres (near the apex: its rounding)
    theta = np.arctan2(np.hypot(o[:, 0], o[:, 1]), o[:, 2] + dist)
    np.testing.assert_allclose(np.arccos(np.clip(d[:, 2], -1, 1)), 2 * alpha - theta, atol=1e-12)


def test_zoo_suite_runs_every_rig_file():
    """bench/suites/zoo.toml lists every file of bench/rigs/ (a new rig file joins the zoo)."""
    import tomllib
    from pathlib import Path

    bench = Path(__file__).parents[1] / "bench"
    zoo = tomllib.loads((bench / "suites/zoo.toml").read_text())
    listed = {(bench / "suites" / r["file"]).resolve() for r in zoo["rigs"] if "file" in r}
    assert listed == {p.resolve() for p in (bench / "rigs").glob("*.toml")}
