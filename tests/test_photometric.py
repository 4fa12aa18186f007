"""The photometric room (methods/photo) and its method family (methods/photometric.py).

- the blurred texture: exact values where the answer is known, derivatives against central differences;
- the image model, for every model of the family (:data:`PHOTOMETRIC_MODELS`): the board point under a
  pixel round-trips, its implicit derivative ``-A J_theta`` and every Jacobian block of ``predict``
  against central differences (exact with the blur's footprint frozen, as the fit freezes it);
- the fit on images the image model itself made: it must recover the intrinsics from a perturbed start;
- the family's registry, options and skips; one run through Mitsuba's images end to end.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from omnibench.appearance import target_appearance
from omnibench.errors import ConfigError
from omnibench.methods import METHODS
from omnibench.methods.base import Calibration, build_method
from omnibench.methods.models import MODELS
from omnibench.methods.photo.fit import PhotometricFit, ViewData
from omnibench.methods.photo.image_model import Board, board_points, predict
from omnibench.methods.photo.texture import WINDOW_SIGMAS, blurred, window_cells
from omnibench.methods.photometric import PHOTOMETRIC_MODELS, default_start
from omnibench.methods.synthetic import EXAMPLE_DISTANCE_M, EXAMPLE_IMAGE_SIZE, example_observations, spread_poses
from omnibench.renderers.targets import load_target, printed_appearance
from omnibench.so3 import rotvec_to_matrix

#: the board of methods/synthetic.py's example scene: 9 x 6 inner corners, 40 mm squares
SQUARE = 0.04
BOARD_SPEC = {"kind": "chessboard", "inner_corners": [9, 6], "square_m": SQUARE}


@functools.lru_cache(maxsize=None)
def example_board() -> Board:
    look = target_appearance(load_target(BOARD_SPEC).to_dict())
    return Board(look.cells, look.extent)


# -- texture.blurred ----------------------------------------------------------------------------------
def _near_edges(rng, n, extent, du, dv, spread):
    """Board points ``(n, 2)`` within about ``spread`` (m) of the cell edges (where the blur matters)."""
    x0, x1, y0, y1 = extent
    a = rng.uniform(x0 + 3 * du, x1 - 3 * du, n)
    b = rng.uniform(y0 + 3 * dv, y1 - 3 * dv, n)
    h = n // 2
    a[:h] = x0 + du * np.round((a[:h] - x0) / du) + rng.normal(0.0, spread, h)
    b[h:] = y0 + dv * np.round((b[h:] - y0) / dv) + rng.normal(0.0, spread, n - h)
    return a, b


@pytest.mark.parametrize("kind", ["chessboard", "aprilgrid"])
def test_blurred_derivatives_against_central_differences(kind):
    spec = BOARD_SPEC if kind == "chessboard" else {"kind": "aprilgrid", "tags": [2, 2], "tag_size_m": 0.05}
    look = (target_appearance(load_target(spec).to_dict()) if kind == "chessboard"
            else printed_appearance(load_target(spec)))
    du, dv = look.cell_size
    rng = np.random.default_rng(3)
    n = 400
    a, b = _near_edges(rng, n, look.extent, du, dv, 0.3 * du)
    sx = rng.uniform(0.05, 0.6, n) * du
    sy = rng.uniform(0.05, 0.6, n) * dv
    K = window_cells(np.maximum(sx / du, sy / dv))
    value, d, covered = blurred(look.cells, look.extent, a, b, sx, sy, K)
    assert covered.all()
    assert np.mean(np.abs(d[:, :2]).max(axis=1) > 1.0) > 0.5  # most points see an edge (shade per metre)
    args = [a, b, sx, sy]
    h = 1e-4 * np.minimum(sx, sy)  # per point: the truncation error goes as (h / s)^2
    for j in range(4):
        up = [x + h if k == j else x for k, x in enumerate(args)]
        dn = [x - h if k == j else x for k, x in enumerate(args)]
        num = (blurred(look.cells, look.extent, *up, K, derivatives=False)[0]
               - blurred(look.cells, look.extent, *dn, K, derivatives=False)[0]) / (2 * h)
        scale = np.abs(d[:, j]).max()
        np.testing.assert_allclose(d[:, j], num, rtol=0, atol=1e-6 * scale,
                                   err_msg=f"d value / d {('a', 'b', 'sx', 'sy')[j]}")
    # the value without derivatives is the same (to rounding: the two paths sum in different orders)
    np.testing.assert_allclose(blurred(look.cells, look.extent, a, b, sx, sy, K, derivatives=False)[0], value,
                               rtol=0, atol=1e-12)


def test_blurred_values_where_they_are_known():
    board = example_board()
    du, dv = board.cell_size
    # every inner corner of a chessboard, under a small (unequal) blur: half grey by symmetry
    j, i = np.mgrid[0:6, 0:9]
    a, b = (i.ravel() * SQUARE).astype(float), (j.ravel() * SQUARE).astype(float)
    sx, sy = np.full(a.shape, 0.05 * du), np.full(a.shape, 0.08 * dv)
    value, _, covered = blurred(board.cells, board.extent, a, b, sx, sy, 4)
    assert covered.all()
    np.testing.assert_allclose(value, 0.5, atol=1e-12)
    # far inside a square: its own shade (square (0, 0) of the target frame is dark, (1, 0) light)
    a = np.array([0.5, 1.5, 4.5, 8.5]) * SQUARE
    b = np.array([0.5, 0.5, 2.5, 5.5]) * SQUARE
    s = np.full(4, 0.05 * du)
    value, d, covered = blurred(board.cells, board.extent, a, b, s, s, 4)
    x0, _, y0, _ = board.extent
    cells = board.cells[((b - y0) / dv).astype(int), ((a - x0) / du).astype(int)]
    np.testing.assert_allclose(cells, [0.0, 1.0, 0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(value, cells, atol=1e-9)
    np.testing.assert_allclose(d, 0.0, atol=1e-9)
    assert covered.all()


def test_blurred_covered_only_where_the_window_holds_the_blur_on_the_board():
    board = example_board()
    du, dv = board.cell_size
    x0, x1, y0, y1 = board.extent
    mid = 0.5 * (y0 + y1)
    # half a cell from the board's left edge: a small blur stays on the board, a big one leaves it
    a, b = np.array([x0 + 0.5 * du] * 2), np.array([mid] * 2)
    s = np.array([0.05, 1.0]) * du
    _, _, covered = blurred(board.cells, board.extent, a, b, s, s, 24)
    assert covered.tolist() == [True, False]
    # far inside a large board, a blur of 1.5 cells: a 4-cell window is too small, window_cells' width holds it
    cells = (np.indices((40, 40)).sum(axis=0) % 2).astype(float)
    extent = (0.0, 40 * SQUARE, 0.0, 40 * SQUARE)
    a, b, s = np.array([20.3 * SQUARE]), np.array([19.6 * SQUARE]), np.array([1.5 * SQUARE])
    assert not blurred(cells, extent, a, b, s, s, 4)[2][0]
    K = window_cells(np.array([1.5]))
    assert K >= 2 * WINDOW_SIGMAS * 1.5 and blurred(cells, extent, a, b, s, s, K)[2][0]
    assert window_cells(np.array([100.0]), cap=24) == 24


# up to 2.75 cells the window (WINDOW_SIGMAS a side) stays under window_cells' cap of 24 cells
@pytest.mark.parametrize("sigma_cells", [0.5, 4 / 7, 1.0, 8 / 7, 1.5, 2.0, 2.5])
def test_window_cells_holds_its_blur_at_every_position(sigma_cells):
    """``window_cells(s)`` is "enough" for a blur of ``s`` cells: ``blurred`` covers it wherever the point
    lies within a cell (far from the board's edges)."""
    cells = (np.indices((60, 60)).sum(axis=0) % 2).astype(float)
    extent = (0.0, 60.0, 0.0, 60.0)  # cells of 1 m
    K = window_cells(np.array([sigma_cells]))
    a = 30.0 + np.linspace(0.0, 1.0, 100, endpoint=False)
    b = np.full_like(a, 30.5)
    covered = blurred(cells, extent, a, b, np.full_like(a, sigma_cells), np.full_like(a, 0.01), K)[2]
    assert covered.all(), f"K = {K}: {int((~covered).sum())} of {len(a)} positions not covered"


# -- image_model ---------------------------------------------------------------------------------------
#: nuisances (blur_var_px2, gain, gain_u, gain_v, offset) and globals (vignetting_k, gamma) of these tests
NUIS = np.array([0.4, 0.8, 0.05, -0.04, 0.06])
GLOB = np.array([0.1, 2.2])
EXTRA_VAR = 0.5
#: at most this many intrinsics' columns are differenced (the splined model has ~200)
MAX_COLUMNS = 16


@functools.lru_cache(maxsize=None)
def model_scene(name: str):
    """``(model, params, T_cam_target, q (N, 2) pixels, ab (N, 2) their board points)``: a view of the
    model's ``calibration_example`` scene (methods/synthetic.py: boards its domain sees, around the mirror
    for the non-central model), its pixels taken near the board's edges."""
    cls = MODELS.get(name)
    params, poses, train, _ = example_observations(name)
    T = poses[train.views[1].view]
    rng = np.random.default_rng(0)
    n = 300
    a = rng.uniform(-0.5 * SQUARE, 8.5 * SQUARE, n)
    b = rng.uniform(-0.5 * SQUARE, 5.5 * SQUARE, n)
    h = n // 3
    a[:h] = SQUARE * rng.integers(0, 9, h) + rng.normal(0.0, 0.002, h)
    b[h:2 * h] = SQUARE * rng.integers(0, 6, h) + rng.normal(0.0, 0.002, h)
    ab = np.stack([a, b], -1)
    X = np.concatenate([ab, np.zeros((n, 1))], 1) @ T[:3, :3].T + T[:3, 3]
    q, ok = cls.project(params, X)
    W, H = EXAMPLE_IMAGE_SIZE
    ok &= (q[:, 0] > 0) & (q[:, 0] < W - 1) & (q[:, 1] > 0) & (q[:, 1] < H - 1)
    assert ok.sum() > 200, f"{name}: {int(ok.sum())} of the scene's pixels in view"
    return cls, params, T, q[ok], ab[ok]


def _columns(name: str, n_params: int, d: np.ndarray) -> list[int]:
    """The intrinsics to difference: all, or for a model with many, fx..cy, those ``d (N, ., P)`` depends
    on most and a few others."""
    if n_params <= MAX_COLUMNS:
        return list(range(n_params))
    weight = np.abs(d).max(axis=tuple(range(d.ndim - 1)))
    strongest = [int(j) for j in np.argsort(-weight) if j >= 4][:MAX_COLUMNS - 8]
    others = [j for j in range(4, n_params) if j not in strongest]
    return [0, 1, 2, 3] + strongest + list(np.random.default_rng(1).choice(others, 4, replace=False))


def _step(x: float) -> float:
    return 1e-6 * max(abs(x), 1.0)


def _assert_columns(ana, num, rtol, what):
    """Each column of ``ana (N, P)`` against ``num`` within ``rtol`` of the column's largest magnitude."""
    for j in range(ana.shape[1]):
        scale = max(np.abs(ana[:, j]).max(), np.abs(num[:, j]).max())
        err = np.abs(ana[:, j] - num[:, j]).max()
        assert err <= rtol * scale + 1e-14, f"{what} column {j}: error {err:.3g} of {scale:.3g}"


@pytest.mark.parametrize("name", PHOTOMETRIC_MODELS)
def test_board_points_round_trip(name):
    cls, params, T, q, ab = model_scene(name)
    ab2, X, valid = board_points(cls, params, T, q)
    assert valid.all()
    np.testing.assert_allclose(ab2, ab, atol=1e-9)
    q2, ok = cls.project(params, X)
    assert ok.all()
    np.testing.assert_allclose(q2, q, atol=1e-6)
    np.testing.assert_allclose(X @ T[:3, :3][:, 2] - T[:3, 3] @ T[:3, :3][:, 2], 0.0, atol=1e-9)  # on the plane


@pytest.mark.parametrize("name", PHOTOMETRIC_MODELS)
def test_board_point_derivative_under_a_fixed_pixel(name):
    """``d(a, b) / d theta = -A J_theta`` (the image model's implicit derivative) against central
    differences of :func:`board_points` under the same pixels."""
    cls, params, T, q, _ = model_scene(name)
    ab, X, valid = board_points(cls, params, T, q)
    _, J_p, J_th, ok = cls.project_jac(params, X)
    A = np.linalg.inv(J_p @ T[:3, :2])
    d_ab = -(A @ J_th)  # (N, 2, P)
    cols = _columns(name, len(params), d_ab)
    ana, num = [], []
    for j in cols:
        h = _step(params[j])
        p1, p0 = params.copy(), params.copy()
        p1[j] += h
        p0[j] -= h
        a1, _, v1 = board_points(cls, p1, T, q)
        a0, _, v0 = board_points(cls, p0, T, q)
        assert (v1 & v0 & valid & ok).all()
        ana.append(d_ab[:, :, j].reshape(-1))
        num.append(((a1 - a0) / (2 * h)).reshape(-1))
    _assert_columns(np.stack(ana, 1), np.stack(num, 1), 1e-5, f"{name} d(a, b)/d {[cls.param_names[j] for j in cols]}")


def _predict(cls, params, T, q, nuis=NUIS, glob=GLOB, footprint=None, jac=False):
    board = example_board()
    return predict(cls, params, T, nuis, glob, q, board, EXAMPLE_IMAGE_SIZE, EXTRA_VAR, 24, jac=jac,
                   footprint=footprint)


@functools.lru_cache(maxsize=None)
def reference_prediction(name):
    cls, params, T, q, _ = model_scene(name)
    P = _predict(cls, params, T, q, jac=True)
    assert P.valid.sum() > 200 and (P.edge[P.valid] > 0.01).sum() > 100, "too few pixels see an edge"
    return P


def _difference(f, n, h, valid):
    """Central differences of ``f(k, +-h) -> Prediction`` over ``n`` directions, on the rows valid
    throughout (``valid`` narrowed in place)."""
    cols = []
    for k in range(n):
        up, dn = f(k, h[k]), f(k, -h[k])
        valid &= up.valid & dn.valid
        cols.append((up.value - dn.value) / (2 * h[k]))
    return np.stack(cols, 1)


@pytest.mark.parametrize("name", PHOTOMETRIC_MODELS)
def test_predict_nuisance_and_global_jacobians(name):
    cls, params, T, q, _ = model_scene(name)
    P = reference_prediction(name)
    valid = P.valid.copy()

    def nuis(k, h):
        x = NUIS.copy()
        x[k] += h
        return _predict(cls, params, T, q, nuis=x)

    def glob(k, h):
        x = GLOB.copy()
        x[k] += h
        return _predict(cls, params, T, q, glob=x)

    num_n = _difference(nuis, 5, [1e-6] * 5, valid)
    num_g = _difference(glob, 2, [1e-6] * 2, valid)
    assert valid.sum() > 200
    _assert_columns(P.J_nuis[valid], num_n[valid], 1e-6, f"{name} J_nuis")
    _assert_columns(P.J_glob[valid], num_g[valid], 1e-6, f"{name} J_glob")
    assert np.all(np.abs(P.J_nuis[valid]).max(axis=0) > 0)


@pytest.mark.parametrize("name", PHOTOMETRIC_MODELS)
def test_predict_pose_and_intrinsics_jacobians(name):
    """With the footprint frozen (as the fit freezes it) ``J_pose`` and ``J_int`` are exact: the pose
    perturbed in the camera frame, ``T -> (exp(w) R, exp(w) t + t')``, rotation first."""
    cls, params, T, q, _ = model_scene(name)
    P = reference_prediction(name)
    foot = P.footprint
    valid = P.valid.copy()

    def pose(k, h):
        d = np.zeros(6)
        d[k] = h
        Rw = rotvec_to_matrix(d[:3])
        T2 = np.eye(4)
        T2[:3, :3] = Rw @ T[:3, :3]
        T2[:3, 3] = Rw @ T[:3, 3] + d[3:]
        return _predict(cls, params, T2, q, footprint=foot)

    num_pose = _difference(pose, 6, [1e-6] * 3 + [1e-7] * 3, valid)
    cols = _columns(name, len(params), P.J_int[P.valid][:, None, :])

    def intrinsics(k, h):
        p = params.copy()
        p[cols[k]] += h
        return _predict(cls, p, T, q, footprint=foot)

    num_int = _difference(intrinsics, len(cols), [_step(params[j]) for j in cols], valid)
    assert valid.sum() > 200
    _assert_columns(P.J_pose[valid], num_pose[valid], 1e-4, f"{name} J_pose")
    _assert_columns(P.J_int[valid][:, cols], num_int[valid], 1e-4,
                    f"{name} J_int {[cls.param_names[j] for j in cols]}")
    assert np.all(np.abs(P.J_pose[valid]).max(axis=0) > 0)


# -- the fit on the image model's own images ---------------------------------------------------------
#: the example scene's images scaled to this size (fx, fy, cx, cy scaled alike)
FIT_IMAGE_SIZE = (512, 384)
FIT_VIEWS = 6
#: per-pixel image noise (stored values, 0-1). At 0.01 the fitted focal length scatters by up to ~0.09 %
#: over noise seeds (6 views: fx and xi / alpha correlate), too close to the 0.1 % asked below
FIT_NOISE = 0.005
FIT_GLOB = np.array([0.05, 2.2])


def synthetic_fit_views(name, swapped=()):
    """``(model, params, poses, images)``: ``FIT_VIEWS`` views of the example scene whose whole board is in
    the ``FIT_IMAGE_SIZE`` image, each image ``predict``ed at every pixel (background 0.5) plus noise; the
    views in ``swapped`` show the chessboard with its squares' colours swapped (its appearance's alternative)."""
    cls = MODELS.get(name)
    example = cls.calibration_example
    scale = FIT_IMAGE_SIZE[0] / EXAMPLE_IMAGE_SIZE[0]
    params = np.array(example.params, dtype=float)
    params[:4] *= scale
    W, H = FIT_IMAGE_SIZE
    target = load_target(BOARD_SPEC)
    outline = target.outline_dense(12)
    poses = []
    for T in spread_poses(40, np.radians(example.board_angle_deg), EXAMPLE_DISTANCE_M,
                          target.points.mean(axis=0), seed=1):
        q, ok = cls.project(params, outline @ T[:3, :3].T + T[:3, 3])
        if ok.all() and (q.min(axis=0) > 3).all() and (q[:, 0] < W - 4).all() and (q[:, 1] < H - 4).all():
            poses.append(T)
    assert len(poses) >= FIT_VIEWS
    poses = poses[:FIT_VIEWS]
    board = example_board()
    look = target_appearance(load_target(BOARD_SPEC).to_dict())
    swapped_board = Board(look.alternatives[0], look.extent)
    rng = np.random.default_rng(5)
    uu, vv = np.meshgrid(np.arange(W), np.arange(H))
    q_all = np.stack([uu.ravel(), vv.ravel()], -1).astype(float)
    images = []
    for i, T in enumerate(poses):
        nuis = np.array([0.3, 0.8 + 0.05 * i, 0.05, -0.04, 0.05])
        q_out, _ = cls.project(params, outline @ T[:3, :3].T + T[:3, 3])
        lo, hi = q_out.min(axis=0) - 3, q_out.max(axis=0) + 3
        sel = np.all((q_all >= lo) & (q_all <= hi), axis=1)
        coarse = predict(cls, params, T, nuis, FIT_GLOB, q_all[sel][::50], board, FIT_IMAGE_SIZE, 0.0, 24, jac=False)
        K = window_cells(np.sqrt(nuis[0] + 1 / 12) * np.max(coarse.footprint / board.cell_size, axis=1))
        P = predict(cls, params, T, nuis, FIT_GLOB, q_all[sel], swapped_board if i in swapped else board,
                    FIT_IMAGE_SIZE, 0.0, K, jac=False)
        img = np.full(W * H, 0.5)
        img[sel] = np.where(P.valid, P.value, 0.5)
        images.append((img.reshape(H, W) + FIT_NOISE * rng.standard_normal((H, W))).astype(np.float32))
    return cls, params, poses, images


@pytest.mark.parametrize("name", ["double-sphere", "ucm"])
def test_fit_recovers_the_intrinsics_from_its_own_images(name):
    cls, truth, poses, images = synthetic_fit_views(name)
    hull = np.array([[0.0, 0.0], [8 * SQUARE, 0.0], [8 * SQUARE, 5 * SQUARE], [0.0, 5 * SQUARE]])  # ccw corners
    views = [ViewData(k, img, hull, 1.25 * SQUARE) for k, img in enumerate(images)]
    start = truth.copy()
    start[:2] *= 1.01
    start[2] += 2.0
    rng = np.random.default_rng(11)
    moved = []
    for T in poses:
        T = T.copy()
        T[:3, :3] = rotvec_to_matrix(rng.normal(0.0, 0.003, 3)) @ T[:3, :3]
        T[:3, 3] += rng.normal(0.0, 0.002, 3)
        moved.append(T)
    fit = PhotometricFit(cls, start, np.ones(len(truth), bool), moved, views, example_board(), FIT_IMAGE_SIZE)
    st = fit.run()
    names = cls.param_names
    rel_f = np.abs(st.params[:2] / truth[:2] - 1.0)
    err_c = np.abs(st.params[2:4] - truth[2:4])
    assert (rel_f < 1e-3).all(), f"{name}: fx, fy off by {rel_f * 100} % ({dict(zip(names, st.params))})"
    assert (err_c < 0.1).all(), f"{name}: cx, cy off by {err_c} px ({dict(zip(names, st.params))})"
    assert abs(st.glob[1] - FIT_GLOB[1]) < 0.05 and abs(st.glob[0] - FIT_GLOB[0]) < 0.1
    assert [lev["sigma_extra_px"] for lev in fit.info["levels"]] == [lev.sigma_extra_px for lev in fit.levels]


def test_fit_takes_each_views_chessboard_colours_from_its_image():
    """Views whose chessboard shows its squares' colours swapped (a toolbox numbering another view from another
    corner) take the appearance's alternative at the start, and the intrinsics are recovered as before."""
    cls, truth, poses, images = synthetic_fit_views("ucm", swapped=(1, 3))
    hull = np.array([[0.0, 0.0], [8 * SQUARE, 0.0], [8 * SQUARE, 5 * SQUARE], [0.0, 5 * SQUARE]])
    views = [ViewData(k, img, hull, 1.25 * SQUARE) for k, img in enumerate(images)]
    start = truth.copy()
    start[:2] *= 1.005
    look = target_appearance(load_target(BOARD_SPEC).to_dict())
    fit = PhotometricFit(cls, start, np.ones(len(truth), bool), poses, views, example_board(), FIT_IMAGE_SIZE,
                         alternatives=[Board(look.alternatives[0], look.extent)])
    st = fit.run()
    assert fit.info["boards"] == [1 if k in (1, 3) else 0 for k in range(len(views))]
    assert (st.nuis[:, 1] > 0).all()  # every view's gain positive: its board, not an inverted one
    assert (np.abs(st.params[:2] / truth[:2] - 1.0) < 1e-3).all() and (np.abs(st.params[2:4] - truth[2:4]) < 0.1).all()


# -- the method family ---------------------------------------------------------------------------------
FAMILY = sorted(n for n in METHODS.names() if n.startswith("photometric-"))


def test_the_family_covers_every_model_with_a_start():
    central = [m for m in MODELS.names() if MODELS.get(m).central]
    assert set(central) <= set(PHOTOMETRIC_MODELS) and "hyperbolic-noncentral" in PHOTOMETRIC_MODELS
    expected = sorted(f"photometric-{m}" for m in PHOTOMETRIC_MODELS if default_start(m) in METHODS)
    assert FAMILY == expected and "photometric-double-sphere" in FAMILY
    for name in FAMILY:
        cls = METHODS.get(name)
        assert cls.name == name and cls.model == name[len("photometric-"):]
        assert set(cls.needs) >= {"planar_target", "images", "target_appearance"}


@pytest.mark.parametrize("name", FAMILY)
def test_family_skips_points_mode(name):
    method = build_method(METHODS.get(name), {"kind": name})
    model = name[len("photometric-"):]
    assert method.start == default_start(model)
    reason = method.skip({"planar_target": True})
    assert reason and "images" in reason


def test_family_start_option_is_checked():
    cls = METHODS.get("photometric-double-sphere")
    with pytest.raises(ConfigError) as e:
        build_method(cls, {"kind": cls.name, "start": "no-such-method"})
    assert "no-such-method" in str(e.value) and "ba-double-sphere" in str(e.value) and "valid" in str(e.value)
    with pytest.raises(ConfigError, match="ucm"):
        build_method(cls, {"kind": cls.name, "start": "ba-ucm"})
    assert build_method(cls, {"kind": cls.name, "start": "ba-double-sphere"}).start == "ba-double-sphere"


# -- end to end through Mitsuba -----------------------------------------------------------------------
#: bench/rigs/fisheye-double-sphere-195.toml scaled from 1024 x 768 to 320 x 240
E2E_SCALE = 320 / 1024
E2E_RIG = {"kind": "fisheye", "projection": "double-sphere", "width": 320, "height": 240,
           "f": 190.0 * E2E_SCALE, "fy": 191.5 * E2E_SCALE, "cx": (510.6 + 0.5) * E2E_SCALE - 0.5,
           "cy": (382.2 + 0.5) * E2E_SCALE - 0.5, "xi": -0.18, "alpha": 0.59, "fov_deg": 195.0}
INFO_KEYS = {"start_method", "start_params", "start_seconds", "start_rmse_train_px", "free", "extra_blocks",
             "perturb_focal", "perturb_centre_px", "levels", "photometric_seconds", "photometric_rms",
             "photometric_pixels", "corners_train", "nuisances", "vignetting_k", "gamma", "seconds"}
LEVEL_KEYS = {"sigma_extra_px", "stride", "pixels", "window_cells", "robust_sigma", "cost_start", "trimmed",
              "iterations", "cost_end", "pixels_used"}


@pytest.mark.render
def test_photometric_double_sphere_on_rendered_images(tmp_path):
    from omnibench.dataset import load_dataset
    from omnibench.observe import observe
    from omnibench.renderers.render import render_dataset
    from omnibench.renderers.rigs import load_rig
    from omnibench.renderers.truth import ray_grid
    from omnibench.reports.metrics import ray_angle_errors

    rig = load_rig(E2E_RIG)
    target = load_target({"kind": "chessboard", "inner_corners": [5, 4], "square_m": SQUARE})
    ds = load_dataset(render_dataset(rig, target, 6, 3, tmp_path / "ds", spp=16, sampler="stratified"))
    obs = observe(ds, "images")
    assert len(obs.views) == 6
    name = "photometric-double-sphere"
    cal = build_method(METHODS.get(name), {"kind": name}).calibrate(obs)
    assert isinstance(cal, Calibration) and cal.model == "double-sphere"
    info = cal.info
    assert INFO_KEYS <= set(info), f"missing {sorted(INFO_KEYS - set(info))}"
    assert info["start_method"] == "ba-double-sphere" and info["levels"]
    assert all(LEVEL_KEYS <= set(lev) for lev in info["levels"])
    assert set(info["nuisances"]) == {str(v) for v in cal.views_used}
    assert np.isfinite(info["photometric_rms"]) and 0 < info["photometric_rms"] < 10.0
    depth = float(np.median([np.linalg.norm(v.T_rig_target[:3, 3]) for v in ds.views]))
    rays = ray_grid(rig, step=8, depth_m=depth)
    start = Calibration(method=info["start_method"], model=cal.model, params=info["start_params"])
    err_start = ray_angle_errors(start, rays)["ray_angle_error_deg"]
    err = ray_angle_errors(cal, rays)["ray_angle_error_deg"]
    assert np.isfinite(err_start) and err <= 1.5 * err_start, (err, err_start)


# -- an independent check of the image derivatives: Dr.Jit's automatic differentiation through the rig's own
#    sensor equations (Rig.trace_components, what the Mitsuba sensor renders with) --------------------------------
@pytest.mark.parametrize("rig_file, model", [("fisheye-double-sphere-195.toml", "double-sphere"),
                                             ("fisheye-ucm-190.toml", "ucm")])
def test_board_point_derivatives_agree_with_drjit_ad_through_the_rig_sensor(rig_file, model):
    """The photometric fit's derivative of the board point under a fixed pixel (implicit differentiation of the
    model's analytic projection Jacobian, ``-A J_theta``) against forward-mode AD of the same board point traced
    with the rig's pixel-to-ray equations on Dr.Jit arrays, over each intrinsic that the rig and the model share
    (the rig is exactly the model here). Float32 AD: agreement to 1e-5 of the column's scale."""
    from pathlib import Path

    from omnibench.bench.suite import load_rig_file
    from omnibench.renderers.mitsuba_env import mitsuba

    mi = mitsuba()
    if not mi.variant().startswith("llvm_ad"):
        pytest.skip(f"Dr.Jit's LLVM AD backend is not available (variant {mi.variant()})")
    import drjit as dr
    from drjit.llvm.ad import Float

    from omnibench.renderers.ops import drjit_ops

    _, rig = load_rig_file(Path(__file__).resolve().parents[1] / "bench" / "rigs" / rig_file)
    cls = MODELS.get(model)
    params = cls.params_from_dict(rig.equivalent()[model])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotvec_to_matrix([0.3, -0.5, 0.1]), [-0.2, -0.05, 0.4]
    board = np.array([[x, y, 0.0] for x in np.linspace(0, 0.32, 9) for y in np.linspace(0, 0.2, 6)])
    q, ok = cls.project(params, board @ T[:3, :3].T + T[:3, 3])
    q = q[ok] + 0.3
    ab, X, valid = board_points(cls, params, T, q)
    assert valid.all()
    _, J_p, J_th, _ = cls.project_jac(params, X)
    ours = -(np.linalg.inv(J_p @ T[:3, :3][:, :2]) @ J_th)  # (N, 2, n_params)
    R, t = T[:3, :3].tolist(), T[:3, 3].tolist()  # Python floats: numpy scalars would take Dr.Jit arrays out of AD
    n = [R[k][2] for k in range(3)]
    ops = drjit_ops()
    checked = []
    for j, name in enumerate(cls.param_names):
        if not isinstance(getattr(rig, name, None), float):
            continue
        saved = getattr(rig, name)
        x = Float(saved)
        dr.enable_grad(x)
        setattr(rig, name, x)
        try:
            (ox, oy, oz), (dx, dy, dz), _ = rig.trace_components(ops, Float(q[:, 0]), Float(q[:, 1]))
        finally:
            setattr(rig, name, saved)
        lam = ((t[0] - ox) * n[0] + (t[1] - oy) * n[1] + (t[2] - oz) * n[2]) / (dx * n[0] + dy * n[1] + dz * n[2])
        P = [o + lam * d - t[k] for k, (o, d) in enumerate(zip((ox, oy, oz), (dx, dy, dz)))]
        a = P[0] * R[0][0] + P[1] * R[1][0] + P[2] * R[2][0]
        b = P[0] * R[0][1] + P[1] * R[1][1] + P[2] * R[2][1]
        np.testing.assert_allclose(np.stack([np.array(a), np.array(b)], -1), ab, rtol=0, atol=1e-6)
        dr.forward(x)
        ad = np.stack([np.array(dr.grad(a)), np.array(dr.grad(b))], -1)
        scale = np.abs(ours[:, :, j]).max()
        np.testing.assert_allclose(ad, ours[:, :, j], rtol=0, atol=1e-5 * scale, err_msg=name)
        checked.append(name)
    assert set(checked) == set(cls.param_names)
