"""Generic camera-model tests, parametrised over the MODELS registry.

Every registered model declares, in its own file (see the checklist in
``methods/models/base.py``), ``examples``: a few parameter sets, each with the
angle off axis out to which every direction must be valid and round trip,
and (where the domain ends before 180 degrees) an angle beyond which
directions must be flagged invalid; ``calibration_example`` (for the method
tests) and ``family`` (for the report's parameter errors).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from omnibench.methods.models import MODELS, CalibrationExample, DomainExample
from omnibench.methods.models.base import CameraModel

W, H = 1024, 768
DECLARED = {
    "examples": "examples = {id: DomainExample(params, valid_to_deg, invalid_from_deg)}",
    "calibration_example": "calibration_example = CalibrationExample(params, board_angle_deg)",
    "family": "family = <a rig's equivalent() block its fx fy xi alpha mean the same as, or None>",
}


def declared(cls, attribute: str) -> bool:
    return any(attribute in vars(k) for k in cls.__mro__ if k is not CameraModel)


def examples(name: str) -> list[tuple[str, DomainExample]]:
    """The model's declared examples (none for a model that declares none: the declaration test fails it)."""
    cls = MODELS.get(name)
    return list(cls.examples.items()) if declared(cls, "examples") else []


def case_params(name: str, cid: str) -> np.ndarray:
    return np.array(MODELS.get(name).examples[cid].params)


ALL = [pytest.param(name, np.array(e.params), e.valid_to_deg, e.invalid_from_deg, id=f"{name}-{cid}")
       for name in MODELS.names() for cid, e in examples(name)]
WITH_CASES = [n for n in MODELS.names() if examples(n)]  # test_every_model_declares_its_examples flags the others


@pytest.mark.parametrize("name", MODELS.names())
def test_every_model_declares_its_examples(name):
    cls = MODELS.get(name)
    missing = [a for a in DECLARED if not declared(cls, a)]
    assert not missing, (f"model {name!r} ({cls.__module__}) declares no {', '.join(missing)}; add to the class: "
                         + "; ".join(DECLARED[a] for a in missing))
    assert cls.name == name
    assert cls.param_names[:4] == ("fx", "fy", "cx", "cy")
    assert cls.examples and all(isinstance(e, DomainExample) for e in cls.examples.values())
    for cid, e in cls.examples.items():
        assert len(e.params) == len(cls.param_names), f"{name} example {cid}: {len(e.params)} parameters"
    example = cls.calibration_example
    assert isinstance(example, CalibrationExample) and len(example.params) == len(cls.param_names)
    assert cls.family is None or cls.family in MODELS, f"{name}: family {cls.family!r} is no registered model"


def directions(theta_deg_max: float, n_theta: int = 60, n_phi: int = 36, theta_deg_min: float = 0.0):
    theta = np.radians(np.linspace(theta_deg_min, theta_deg_max, n_theta))
    phi = np.linspace(0.0, 2 * np.pi, n_phi, endpoint=False)
    T, P = np.meshgrid(theta, phi, indexing="ij")
    return np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], axis=-1)


@pytest.mark.parametrize("name, params, valid_deg, invalid_deg", ALL)
def test_round_trip_directions(name, params, valid_deg, invalid_deg):
    cls = MODELS.get(name)
    v = directions(valid_deg)
    dist = np.array([0.01, 1.0, 250.0])[:, None, None, None]  # any depth along the ray
    q, ok = cls.project(params, v[None] * dist)
    assert ok.all()
    assert np.isfinite(q).all()
    v_back, ok_back = cls.unproject(params, q)
    assert ok_back.all()
    np.testing.assert_allclose(v_back, np.broadcast_to(v, v_back.shape), atol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(v_back, axis=-1), 1.0, atol=1e-12)


@pytest.mark.parametrize("name, params, valid_deg, invalid_deg", ALL)
def test_round_trip_pixels(name, params, valid_deg, invalid_deg):
    cls = MODELS.get(name)
    u, w = np.meshgrid(np.linspace(-0.5, W - 0.5, 33), np.linspace(-0.5, H - 0.5, 25))
    q = np.stack([u, w], axis=-1)
    v, ok = cls.unproject(params, q)
    assert ok.any()
    q_back, ok_back = cls.project(params, v[ok])
    assert ok_back.all()
    np.testing.assert_allclose(q_back, q[ok], atol=1e-7)


@pytest.mark.parametrize("name, params, valid_deg, invalid_deg", ALL)
def test_outside_domain_is_invalid(name, params, valid_deg, invalid_deg):
    cls = MODELS.get(name)
    # the origin and the backward axis (theta = 180 deg) are never valid
    _, ok = cls.project(params, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
    assert not ok.any()
    # shapes are kept, no exception on garbage
    q, ok = cls.project(params, np.full((2, 3, 3), np.nan))
    assert q.shape == (2, 3, 2) and ok.shape == (2, 3) and not ok.any()
    v, ok = cls.unproject(params, np.full((4, 2), np.nan))
    assert v.shape == (4, 3) and not ok.any()
    if invalid_deg is None:
        return
    v = directions(179.9, theta_deg_min=invalid_deg)
    _, ok = cls.project(params, v)
    assert not ok.any()


@pytest.mark.parametrize("name, params, valid_deg, invalid_deg", ALL)
def test_optical_axis_lands_on_principal_point(name, params, valid_deg, invalid_deg):
    cls = MODELS.get(name)
    q, ok = cls.project(params, np.array([0.0, 0.0, 2.5]))
    assert ok
    np.testing.assert_allclose(q, params[2:4], atol=1e-12)
    v, ok = cls.unproject(params, params[2:4])
    assert ok
    np.testing.assert_allclose(v, [0.0, 0.0, 1.0], atol=1e-12)


def test_mei_worked_example():
    # p = (0, 3, 4): x_s = (0, 0.6, 0.8); xi = 0.7: m = (0, 0.6 / 1.5) = (0, 0.4)
    # r2 = 0.16, radial = 1 + 0.1 * 0.16 + 0.01 * 0.0256 = 1.016256
    # d_x = 0 + 0 + p2 * (r2 + 0) = 0.002 * 0.16 = 0.00032
    # d_y = 0.4 * 1.016256 + p1 * (r2 + 2 * 0.16) = 0.4065024 + 0.00048 = 0.4069824
    # u = 300 * 0.00032 + 0.5 * 0.4069824 + 500 = 500.2994912
    # v = 310 * 0.4069824 + 400 = 526.164544
    params = np.array([300.0, 310.0, 500.0, 400.0, 0.7, 0.1, 0.01, 0.001, 0.002, 0.5])
    q, ok = MODELS.get("mei").project(params, np.array([0.0, 3.0, 4.0]))
    assert ok
    np.testing.assert_allclose(q, [500.2994912, 526.164544], atol=1e-9)


def test_mei_ninety_degrees_with_xi_one():
    # x_s = (1, 0, 0), xi = 1: m = (1, 0); radial 1 + 0.1 = 1.1; u = 300 * 1.1 + 500
    params = np.array([300.0, 300.0, 500.0, 400.0, 1.0, 0.1, 0.0, 0.0, 0.0, 0.0])
    q, ok = MODELS.get("mei").project(params, np.array([5.0, 0.0, 0.0]))
    assert ok
    np.testing.assert_allclose(q, [830.0, 400.0], atol=1e-12)


def test_mei_unproject_outside_sphere_image_is_invalid():
    # xi = 1.8: the image of the sphere is r2 <= 1 / (xi^2 - 1) = 0.446, i.e. r <= 267.3 px at f = 400
    params = case_params("mei", "xi1.8")
    _, ok = MODELS.get("mei").unproject(params, np.array([[512.0 + 260.0, 384.0], [512.0 + 275.0, 384.0]]))
    assert ok.tolist() == [True, False]


def test_kannala_brandt_worked_example():
    # p = (0, 1, 1): theta = pi / 4 along +y; k1 = 0.1:
    # theta_d = pi/4 (1 + 0.1 pi^2 / 16) = 0.78539816 * 1.06168503 = 0.83384545
    # u = cx = 500, v = 310 * 0.83384545 + 400 = 658.4920895
    params = np.array([300.0, 310.0, 500.0, 400.0, 0.1, 0.0, 0.0, 0.0])
    q, ok = MODELS.get("kannala-brandt").project(params, np.array([0.0, 1.0, 1.0]))
    assert ok
    np.testing.assert_allclose(q, [500.0, 658.4920895], atol=1e-6)


def test_kannala_brandt_fold_pixels_are_invalid():
    params = case_params("kannala-brandt", "fold")
    cls = MODELS.get("kannala-brandt")
    t_max = cls.theta_max(params[4:])
    np.testing.assert_allclose(t_max, 20.0 ** 0.25, rtol=1e-9)
    r_max = params[0] * t_max * (1 - 0.01 * t_max**4)
    _, ok = cls.unproject(params, np.array([[512.0 + 0.99 * r_max, 384.0], [512.0 + 1.01 * r_max, 384.0]]))
    assert ok.tolist() == [True, False]


def _random_points(n, max_deg, seed=0):
    rng = np.random.default_rng(seed)
    theta = np.radians(rng.uniform(0, max_deg, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    d = rng.uniform(0.2, 5.0, n)[:, None]
    return d * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)


@pytest.mark.parametrize("case", examples("mei")[:3], ids=lambda c: c[0])
def test_mei_matches_cv2_omnidir(case):
    params, valid_deg = case[1].params, case[1].valid_to_deg
    fx, fy, cx, cy, xi, k1, k2, p1, p2, s = params
    p = _random_points(200, valid_deg)
    K = np.array([[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    D = np.array([[k1, k2, p1, p2]])
    q_cv, _ = cv2.omnidir.projectPoints(p.reshape(1, -1, 3), np.zeros(3), np.zeros(3), K, xi, D)
    q, ok = MODELS.get("mei").project(np.array(params), p)
    assert ok.all()
    np.testing.assert_allclose(q, q_cv.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize("case", examples("kannala-brandt")[:3], ids=lambda c: c[0])
def test_kannala_brandt_matches_cv2_fisheye_in_front(case):
    params = case[1].params
    fx, fy, cx, cy, *k = params
    p = _random_points(200, 89.0, seed=1)  # cv2.fisheye goes through x / z: z > 0 only
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    q_cv, _ = cv2.fisheye.projectPoints(p.reshape(1, -1, 3), np.zeros(3), np.zeros(3), K, np.array(k))
    q, ok = MODELS.get("kannala-brandt").project(np.array(params), p)
    assert ok.all()
    np.testing.assert_allclose(q, q_cv.reshape(-1, 2), atol=1e-8)


def _numeric_jacobians(cls, params, p, step=1e-6):
    """Central differences of ``project``, steps relative to each input's scale."""
    def diff(f, x, j, h):
        dx = np.zeros_like(x)
        dx[..., j] = h
        return (f(x + dx) - f(x - dx)) / (2 * np.asarray(h)[..., None])
    scale = np.linalg.norm(p, axis=-1)
    d_q_d_p = np.stack([diff(lambda x: cls.project(params, x)[0], p, j, step * scale) for j in range(3)], axis=-1)
    cols = []
    for j in range(len(params)):
        h = step * max(1.0, abs(params[j]))
        dx = np.zeros_like(params)
        dx[j] = h
        up, ok_up = cls.project(params + dx, p)
        down, ok_down = cls.project(params - dx, p)
        if ok_up.all() and ok_down.all():
            cols.append((up - down) / (2 * h))
        else:  # a parameter on the edge of its range (alpha = 1): one-sided, second order
            sign = 1.0 if ok_up.all() else -1.0
            q0 = cls.project(params, p)[0]
            q1, q2 = cls.project(params + sign * dx, p)[0], cls.project(params + 2 * sign * dx, p)[0]
            cols.append(sign * (-3 * q0 + 4 * q1 - q2) / (2 * h))
    return d_q_d_p, np.stack(cols, axis=-1)


@pytest.mark.parametrize("name, params, valid_deg, invalid_deg", ALL)
def test_jacobians_match_finite_differences(name, params, valid_deg, invalid_deg):
    cls = MODELS.get(name)
    p = _random_points(200, valid_deg, seed=3)
    p = np.concatenate([p, [[0.0, 0.0, 2.0], [1e-9, 0.0, 1.0]]])  # the axis and next to it
    q, d_q_d_p, d_q_d_params, ok = cls.project_jac(params, p)
    q0, ok0 = cls.project(params, p)
    assert ok.all() and np.array_equal(ok, ok0)
    np.testing.assert_allclose(q, q0, rtol=0, atol=1e-9)
    assert d_q_d_p.shape == (len(p), 2, 3) and d_q_d_params.shape == (len(p), 2, len(params))
    num_p, num_params = _numeric_jacobians(cls, params, p)
    # errors relative to each corner's largest derivative (the columns differ by orders of magnitude)
    scale_p = np.abs(num_p).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(d_q_d_p / scale_p, num_p / scale_p, atol=1e-6)
    scale = np.abs(num_params).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(d_q_d_params / scale, num_params / scale, atol=1e-6)


@pytest.mark.parametrize("name", WITH_CASES)
def test_default_numeric_jacobian_agrees(name):
    # the interface's numeric default, used by models without analytic Jacobians
    cls = MODELS.get(name)
    typical = next(iter(cls.examples.values()))
    params = np.array(typical.params)
    p = _random_points(20, typical.valid_to_deg, seed=4)
    _, jp, jk, _ = cls.project_jac(params, p)
    _, np_, nk, _ = CameraModel.project_jac.__func__(cls, params, p)
    np.testing.assert_allclose(jp, np_, rtol=1e-5, atol=1e-6 * np.abs(jp).max())
    np.testing.assert_allclose(jk, nk, rtol=1e-5, atol=1e-5 * np.abs(jk).max())


@pytest.mark.parametrize("name", WITH_CASES)
def test_from_ucm_agrees_near_the_axis(name):
    # the bundle adjustment's start: a UCM turned into this model matches it near the axis
    cls, ucm = MODELS.get(name), MODELS.get("ucm")
    ucm_params = np.array([300.0, 302.0, 512.0, 384.0, 0.8])
    params = cls.from_ucm(*ucm_params)
    assert len(params) == len(cls.param_names)
    p = directions(3.0, n_theta=4)
    q, ok = cls.project(params, p)
    q_ucm, _ = ucm.project(ucm_params, p)
    assert ok.all()
    np.testing.assert_allclose(q, q_ucm, atol=0.05)


@pytest.mark.parametrize("name, params", [
    ("ucm", [280.0, 281.0, 515.0, 380.0, 0.94]),
    ("eucm", [280.0 / 1.94, 281.0 / 1.94, 515.0, 380.0, 0.94 / 1.94, 1.0]),
    ("double-sphere", [280.0 / 1.94, 281.0 / 1.94, 515.0, 380.0, 0.0, 0.94 / 1.94]),
])
def test_unified_family_equals_mei(name, params):
    # UCM = Mei without distortion; EUCM with beta = 1 and DS with xi = 0 are the UCM
    mei = np.array([280.0, 281.0, 515.0, 380.0, 0.94, 0.0, 0.0, 0.0, 0.0, 0.0])
    p = _random_points(200, 150.0, seed=5)
    q, ok = MODELS.get(name).project(np.array(params), p)
    q_mei, ok_mei = MODELS.get("mei").project(mei, p)
    assert ok.all() and ok_mei.all()
    np.testing.assert_allclose(q, q_mei, atol=1e-9)


def test_double_sphere_domain_ends_where_the_projection_folds():
    # the radius of the image point stops increasing exactly at the domain's edge
    cls = MODELS.get("double-sphere")
    for xi, alpha in [(-0.2, 0.6), (0.5, 0.7), (0.8, 0.9), (-0.2, 0.3), (1.5, 0.6)]:
        params = np.array([300.0, 300.0, 512.0, 384.0, xi, alpha])
        edge = np.arccos(cls._cos_min(xi, alpha))
        theta = edge + np.array([-2e-3, -1e-3])
        q, ok = cls.project(params, np.stack([np.sin(theta), 0 * theta, np.cos(theta)], axis=-1))
        assert ok.all() and q[1, 0] > q[0, 0]
        _, ok = cls.project(params, np.array([np.sin(edge + 1e-3), 0.0, np.cos(edge + 1e-3)]))
        assert not ok
        # just past the edge the radius decreases (a fold) or the denominator is gone
        theta = edge + np.array([1e-3, 2e-3])
        d1, zp = 1.0, np.cos(theta) + xi
        den = alpha * np.sqrt(np.sin(theta) ** 2 + zp**2) + (1 - alpha) * zp
        r = np.sin(theta) / den
        assert (den[1] <= 0) or (r[1] < r[0]) or (r[0] <= 0)


def test_double_sphere_worked_example():
    # p = (0, 3, 4), |p| = 5, xi = 0.5: z' = 4 + 2.5 = 6.5, d2 = sqrt(9 + 42.25) = 7.1589105
    # alpha = 0.6: den = 0.6 * 7.1589105 + 0.4 * 6.5 = 6.8953463; m_y = 3 / den = 0.43507693
    params = np.array([300.0, 310.0, 500.0, 400.0, 0.5, 0.6])
    q, ok = MODELS.get("double-sphere").project(params, np.array([0.0, 3.0, 4.0]))
    assert ok
    np.testing.assert_allclose(q, [500.0, 400.0 + 310.0 * 3.0 / (0.6 * np.sqrt(51.25) + 0.4 * 6.5)], atol=1e-9)


def test_fov_worked_example():
    # p = (1, 0, 1): r_u = 1; w = pi/2: r_d = atan(2 tan(pi/4)) / (pi/2) = atan(2) * 2 / pi
    params = np.array([300.0, 310.0, 500.0, 400.0, np.pi / 2])
    q, ok = MODELS.get("fov").project(params, np.array([1.0, 0.0, 1.0]))
    assert ok
    np.testing.assert_allclose(q, [500.0 + 300.0 * np.arctan(2.0) * 2 / np.pi, 400.0], atol=1e-9)


@pytest.mark.parametrize("name, n_k", [("pinhole-radtan", 5), ("pinhole-rational", 8)])
def test_pinhole_models_match_cv2_project_points(name, n_k):
    for _, example in examples(name):
        params = np.array(example.params)
        p = _random_points(200, example.valid_to_deg, seed=6)
        K = np.array([[params[0], 0.0, params[2]], [0.0, params[1], params[3]], [0.0, 0.0, 1.0]])
        q_cv, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, params[4:4 + n_k])
        q, ok = MODELS.get(name).project(params, p)
        assert ok.all()
        np.testing.assert_allclose(q, q_cv.reshape(-1, 2), rtol=1e-10, atol=1e-8)


@pytest.mark.parametrize("name", WITH_CASES)
def test_params_dict_round_trip(name):
    cls = MODELS.get(name)
    p = np.array(next(iter(cls.examples.values())).params)
    d = cls.params_to_dict(p)
    assert list(d) == list(cls.param_names)
    np.testing.assert_array_equal(cls.params_from_dict(d), p)
    with pytest.raises(ValueError):
        cls.params_to_dict(p[:-1])


def _fisheye_examples():
    from omnibench.renderers.rigs import RIGS

    cls = RIGS.get("fisheye")
    return [pytest.param(cls, fields, id=name) for name, fields in cls.examples.items()]


@pytest.mark.parametrize("rig_cls, fields", _fisheye_examples())
def test_models_equal_the_ideal_fisheye_rigs(rig_cls, fields):
    # the renderers' ideal lenses and their equivalent models: the same projection
    rig = rig_cls(fields)
    p = _random_points(300, np.degrees(rig.theta_max), seed=7)
    q_rig, ok_rig = rig.project(p)
    assert ok_rig.sum() > 100
    for name, block in rig.equivalent().items():
        cls = MODELS.get(name)
        params = cls.params_from_dict({**{k: 0.0 for k in cls.param_names}, **block})
        q, ok = cls.project(params, p[ok_rig])
        assert ok.all(), name
        np.testing.assert_allclose(q, q_rig[ok_rig], atol=1e-9, err_msg=name)
        v, ok = cls.unproject(params, q_rig[ok_rig])
        assert ok.all(), name
        np.testing.assert_allclose(v, p[ok_rig] / np.linalg.norm(p[ok_rig], axis=1, keepdims=True), atol=1e-9)
