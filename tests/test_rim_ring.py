"""Jeng and Tsai's rim ring: geometry, dataset, observations, rendering and detection, Tsai's start.

Ground truth is the ``hypercatadioptric`` rig: the calibration points on the
rim circle (``ring_points_base``), their pixels through the camera alone
(``ring_project``) and what each pixel sees of the ring (``ring_radiance``).
Run as a script (``.venv/bin/python tests/test_rim_ring.py``) it prints the
start and final errors of ``jeng-tsai-2008`` from the ring and from the
central fit.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from omnibench.dataset import load_dataset
from omnibench.errors import CalibrationFailed
from omnibench.methods import METHODS
from omnibench.methods.jeng_tsai.ring import ring_gauge, ring_pixels, ring_start_params
from omnibench.methods.jeng_tsai.tsai_coplanar import tsai_coplanar
from omnibench.methods.models import MODELS
from omnibench.observations import RIM_RING, Observations, PointBlock
from omnibench.observe import observe
from omnibench.renderers.render import render_dataset
from omnibench.renderers.rigs import RIGS
from omnibench.renderers.targets import Chessboard

import board_views

HYPER = RIGS.get("hypercatadioptric")
MODEL = MODELS.get("hyperbolic-noncentral")
TARGET = {"inner_corners": [9, 6], "square_m": 0.04}
#: a camera tilted 11.5 degrees: the central fit's start does not reach the rig (measured below)
TILTED = {"misalignment": {"rotation": [0.0, 0.2, 0.0], "translation": [0.012, 0.0, 0.0]}}


def rig_params(rig) -> np.ndarray:
    s = rig.spec
    cam, mis = s["camera"], s["misalignment"]
    return np.array([cam["fx"], cam["fy"], cam["cx"], cam["cy"], 0.0, s["a"], s["b"], s["rim_radius"],
                     *mis["rotation"], *mis["translation"]])


def ring_observation(rig, sigma=0.0, seed=0) -> PointBlock:
    q, v = rig.ring_project()
    noise = sigma * np.random.default_rng(seed).standard_normal((int(v.sum()), 2))
    return PointBlock(rig.ring_points_base()[v], q[v] + noise, np.flatnonzero(v),
                      {"marks": rig.ring["marks"], "base_z_m": rig.base_z})


def pose_errors(params, truth) -> tuple[float, float]:
    """Camera position (mm) and rotation (deg) errors of model parameters."""
    R = MODEL._camera(params)[0] @ MODEL._camera(truth)[0].T
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(params[11:14] - truth[11:14]) * 1e3), float(angle)


# -- geometry ---------------------------------------------------------------------
@pytest.mark.parametrize("example", list(HYPER.examples))
def test_ring_points_lie_on_the_rim_and_project_as_the_model(example):
    rig = HYPER(HYPER.examples[example])
    P = rig.ring_points_base() + [0.0, 0.0, rig.base_z]
    assert len(P) == 16
    np.testing.assert_allclose(np.hypot(P[:, 0], P[:, 1]), rig.rim, rtol=1e-14)
    np.testing.assert_allclose(P, rig.mirror_point(P[:, :2]), atol=1e-15)  # the rim circle is the mirror's edge
    q, visible = rig.ring_project()
    assert visible.sum() >= 8
    np.testing.assert_array_equal(visible, rig.in_image(q))  # nothing hides the rim from a camera below it
    # the method's model of a direct view agrees with the rig
    np.testing.assert_allclose(ring_pixels(MODEL, rig_params(rig), rig.ring_points_base()), q, atol=1e-9)


def test_the_papers_rig_sees_12_of_16_marks():
    q, visible = HYPER(HYPER.examples["jeng-tsai-2008"]).ring_project()
    assert visible.sum() == 12  # their Fig. 4
    assert np.all(np.abs(q[~visible, 1] - 239.5) > 240)  # the hidden four: above and below the image


def test_ring_radiance_around_a_calibration_point():
    rig = HYPER(HYPER.examples["strongly-misaligned"])
    q, _ = rig.ring_project()
    centre = np.array([rig.cx, rig.cy])
    out = (q - centre) / np.linalg.norm(q - centre, axis=1, keepdims=True)
    side = out[:, ::-1] * [1.0, -1.0]
    mark, paper = 0.04, 0.85
    np.testing.assert_allclose(rig.ring_radiance(q + 3.0 * out), mark)  # along the mark
    np.testing.assert_allclose(rig.ring_radiance(q + 3.0 * out + 8.0 * side), paper)  # beside it
    assert np.isnan(rig.ring_radiance(q - 3.0 * out)).all()  # inside: the mirror
    assert rig.sees_mirror(q - 0.5 * out).all() and not rig.sees_mirror(q + 0.5 * out).any()


def test_no_ring():
    rig = HYPER({"ring": {"marks": 0}})
    assert len(rig.ring_points_base()) == 0 and np.isnan(rig.ring_radiance(np.zeros((3, 2)))).all()


# -- dataset and observations -------------------------------------------------------
@pytest.fixture(scope="module")
def papers_dataset(tmp_path_factory):
    """The paper's rig rendered: 5 board views and the ring's image."""
    rig = HYPER(HYPER.examples["jeng-tsai-2008"])
    return render_dataset(rig, Chessboard(TARGET), 5, 3, tmp_path_factory.mktemp("ring") / "jt", spp=16)


def test_dataset_records_the_ring(papers_dataset):
    ds = load_dataset(papers_dataset)
    ring = ds.rim_ring
    rig = HYPER(HYPER.examples["jeng-tsai-2008"])
    q, visible = rig.ring_project()
    np.testing.assert_allclose(ring["points"], rig.ring_points_base())
    np.testing.assert_array_equal(np.isfinite(ring["q_true"][:, 0]), visible)
    np.testing.assert_allclose(ring["q_true"][visible], q[visible])
    assert ring["image"] == "ring.png" and (papers_dataset / "ring.png").is_file()


def test_datasets_without_a_ring_still_load_and_observe(papers_dataset, tmp_path):
    meta = json.loads((papers_dataset / "dataset.json").read_text())
    meta.pop("rim_ring")
    (tmp_path / "dataset.json").write_text(json.dumps(meta))
    old = load_dataset(tmp_path)
    assert old.rim_ring is None
    a, b = observe(old, "points", 0.5, seed=4), observe(load_dataset(papers_dataset), "points", 0.5, seed=4)
    assert RIM_RING not in a.extra and len(b.extra[RIM_RING]) == 12
    for va, vb in zip(a.views, b.views):  # the ring's noise comes from a stream of its own
        np.testing.assert_array_equal(va.image_points, vb.image_points)
    assert b.subset(b.view_ids[:1]).extra[RIM_RING] is b.extra[RIM_RING]


def test_observations_refuse_unknown_blocks_naming_the_known_ones():
    with pytest.raises(ValueError, match="unknown observation block 'ring'; valid: rim_ring"):
        Observations((640, 480), [], {}, extra={"ring": ring_observation(HYPER(HYPER.examples["misaligned"]))})


def test_conic_fit_distance_and_line_crossing_on_an_exact_ellipse():
    from omnibench.detect.conic import conic_line_crossing, conic_residual, fit_conic

    t = np.linspace(0.0, 2 * np.pi, 50, endpoint=False)
    c, (a, b), rot = np.array([310.0, 250.0]), (120.0, 80.0), 0.3
    R = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    p = c + np.stack([a * np.cos(t), b * np.sin(t)], -1) @ R.T
    k = fit_conic(p)
    assert np.abs(conic_residual(k, p)).max() < 1e-9
    near = p[0] + np.outer([0.5, -0.5], R[:, 0])  # half a pixel outside and inside, at the major vertex
    d = conic_residual(k, near)
    assert d[0] * d[1] < 0 and np.abs(np.abs(d) - 0.5).max() < 1e-2  # a first-order distance with its side
    # from the centre along the major axis, the crossing nearest is the vertex
    np.testing.assert_allclose(conic_line_crossing(k, c, R[:, 0]), p[0], atol=1e-9)
    assert conic_line_crossing(k, c + [1000.0, 0.0], np.array([0.0, 1.0])) is None  # a line that misses it


def test_points_mode_adds_the_modes_noise(papers_dataset):
    ds = load_dataset(papers_dataset)
    exact = observe(ds, "points", 0.0).extra[RIM_RING]
    noisy = observe(ds, "points", 0.5, seed=1).extra[RIM_RING]
    np.testing.assert_array_equal(exact.image_points, ds.rim_ring["q_true"][exact.point_ids])
    d = noisy.image_points - exact.image_points
    assert 0.2 < d.std() < 0.9
    assert not np.array_equal(noisy.image_points, observe(ds, "points", 0.5, seed=2).extra[RIM_RING].image_points)


def test_marks_are_detected_in_the_rendered_ring_image(papers_dataset):
    ds = load_dataset(papers_dataset)
    ring = observe(ds, "images").extra[RIM_RING]
    assert len(ring) == 12 and ring.info["unmatched"] == 0
    err = np.linalg.norm(ring.image_points - ds.rim_ring["q_true"][ring.point_ids], axis=1)
    assert err.max() < 0.1, err  # measured 0.024 px RMS, 0.041 px max


# -- Tsai's coplanar start ------------------------------------------------------------
@pytest.mark.parametrize("example", ["jeng-tsai-2008", "strongly-misaligned"])
def test_tsai_recovers_the_ring_pose_exactly(example):
    rig = HYPER(HYPER.examples[example])
    ring = ring_observation(rig)
    W, H = rig.image_size
    t = tsai_coplanar(ring.object_points, ring.image_points, ((W - 1) / 2, (H - 1) / 2), (rig.fx, rig.fy))
    params = ring_start_params(MODEL, t, rig.a, rig.b, rig.rim, (W - 1) / 2, (H - 1) / 2)
    np.testing.assert_allclose(params[8:], rig_params(rig)[8:], atol=1e-9)  # rz included: the marks fix it
    assert abs(t["kappa"]) < 1e-9 and t["rms_px"] < 1e-8


def test_a_ring_seen_along_its_axis_does_not_give_f():
    """Why the start takes ``f`` from elsewhere (as the paper does): measured on the paper's rig."""
    rig = HYPER(HYPER.examples["jeng-tsai-2008"])
    W, H = rig.image_size
    pp = ((W - 1) / 2, (H - 1) / 2)
    moved_free, moved_known = [], []
    for seed in range(5):
        ring = ring_observation(rig, 0.5, seed)
        for focal, out in ((None, moved_free), ((rig.fx, rig.fy), moved_known)):
            t = tsai_coplanar(ring.object_points, ring.image_points, pp, focal, distortion=False)
            out.append(pose_errors(ring_start_params(MODEL, t, rig.a, rig.b, rig.rim, *pp), rig_params(rig))[0])
    assert np.median(moved_free) > 10.0  # mm: f and T_z trade
    assert np.median(moved_known) < 1.0


# -- the method ----------------------------------------------------------------------
def board_observations(rig, n_views, seed, sigma=0.0):
    """Exact (or noisy) board views of ``rig`` carrying its priors (the mirror shape)."""
    return board_views.board_observations(rig, n_views, seed, sigma, with_priors=True)[0]


def test_method_starts_from_the_ring_and_fixes_the_gauge():
    rig = HYPER(HYPER.examples["strongly-misaligned"])
    obs = board_observations(rig, 6, seed=2)
    obs.extra[RIM_RING] = ring_observation(rig)
    # the paper's two stages (the ring only in the start), so that the gauge step runs
    cal = METHODS.get("jeng-tsai-2008")(ring_in_refinement=False).calibrate(obs)
    assert cal.info["start"].startswith("rim-ring") and "16 of 16" in cal.info["start"]
    assert cal.info["rmse_train_px"] < 1e-6 and cal.info["ring_gauge"]["ring_rms_px"] < 1e-6
    # no turn about the axis to align: the ring fixes it
    np.testing.assert_allclose(cal.param_vector[8:], rig_params(rig)[8:], atol=1e-7)
    start = np.array([cal.info["ring_start"]["params"][n] for n in MODEL.param_names])
    pos_mm, rot_deg = pose_errors(start, rig_params(rig))
    # noise-free, the ring rejects the central fit's f (20 px off) and gives f itself: the start is exact
    assert "f from the ring" in cal.info["start"]
    assert cal.info["ring_focal"]["ring_cost_px2"] < 1e-12 < cal.info["ring_focal"]["central_cost_px2"]
    assert pos_mm < 1e-6 and rot_deg < 1e-6
    assert cal.info["stages"][0]["nfev"] <= 3


def test_ring_gauge_turns_the_camera_and_boards_back():
    from omnibench.conventions import make_T, rotvec_to_matrix, transform_points

    rig = HYPER(HYPER.examples["misaligned"])
    truth = rig_params(rig)
    obs = board_observations(rig, 2, seed=1)
    poses = [make_T(np.eye(3), [0.05 * k, 0.0, 0.6]) for k in range(2)]  # any board poses, model frame
    Rz = make_T(rotvec_to_matrix([0.0, 0.0, 0.05]), [0.0, 0.0, 0.0])
    turned = MODEL.rotate_about_axis(truth, 0.05)
    params, back, record = ring_gauge(MODEL, turned, [Rz @ T for T in poses], ring_observation(rig))
    assert record["turn_rad"] == pytest.approx(-0.05, abs=1e-8) and record["ring_rms_px"] < 1e-6
    np.testing.assert_allclose(params, truth, atol=1e-9)
    for T, B in zip(poses, back):
        np.testing.assert_allclose(B, T, atol=1e-9)
    p = transform_points(poses[0], obs.views[0].object_points)  # board pixels do not see the turn
    np.testing.assert_allclose(MODEL.project(turned, transform_points(Rz, p))[0], MODEL.project(truth, p)[0],
                               atol=1e-8)


def test_method_falls_back_to_the_central_fit_without_a_ring():
    rig = HYPER(HYPER.examples["misaligned"])
    obs = board_observations(rig, 4, seed=1)
    cal = METHODS.get("jeng-tsai-2008")().calibrate(obs)
    assert cal.info["start"].startswith("central fit") and "no rim ring" in cal.info["start"]
    with pytest.raises(CalibrationFailed, match="no rim ring"):
        METHODS.get("jeng-tsai-2008")(start="rim-ring").calibrate(obs)
    obs.extra[RIM_RING] = ring_observation(rig)
    assert METHODS.get("jeng-tsai-2008")(start="central").calibrate(obs).info["start"] == \
        "central fit (gasparini-2009, unified model): asked for"


def test_the_ring_start_reaches_a_tilted_camera_the_central_start_misses():
    rig = HYPER(TILTED)
    obs = board_observations(rig, 8, seed=2)
    obs.extra[RIM_RING] = ring_observation(rig)
    truth = rig_params(rig)
    ring = METHODS.get("jeng-tsai-2008")().calibrate(obs)
    assert "f from the ring" in ring.info["start"]  # the central fit's f is 156 px off: the ring rejects it
    assert pose_errors(ring.param_vector, truth)[0] < 1e-4 and ring.info["rmse_train_px"] < 1e-6
    central = METHODS.get("jeng-tsai-2008")(start="central").calibrate(obs)
    assert central.info["rmse_train_px"] > 0.1  # noise-free data: a local minimum (measured 0.83 px)


def test_images_mode_end_to_end(papers_dataset):
    obs = observe(load_dataset(papers_dataset), "images")
    assert len(obs.views) == 5 and len(obs.extra[RIM_RING]) == 12
    rig = HYPER(HYPER.examples["jeng-tsai-2008"])
    truth = rig_params(rig)
    cal = METHODS.get("jeng-tsai-2008")(ring_in_refinement=True).calibrate(obs)
    assert cal.info["start"].startswith("rim-ring") and cal.info["rmse_train_px"] < 0.1
    pos_mm, rot_deg = pose_errors(cal.param_vector, truth)  # no gauge to align: the ring fixes it
    assert pos_mm < 0.5 and rot_deg < 0.1, (pos_mm, rot_deg)


def test_the_ring_in_the_refinement_pins_the_camera():
    """The paper's second stage (boards only) lets the tilt trade against the principal point under noise."""
    rig = HYPER(HYPER.examples["jeng-tsai-2008"])
    obs = board_observations(rig, 8, seed=2, sigma=0.5)
    obs.extra[RIM_RING] = ring_observation(rig, 0.5, seed=100)
    truth = rig_params(rig)
    boards = METHODS.get("jeng-tsai-2008")(ring_in_refinement=False).calibrate(obs)
    both = METHODS.get("jeng-tsai-2008")(ring_in_refinement=True).calibrate(obs)
    assert "rz free" in both.info["gauge"] and both.info["ring_rms_px"] < 1.0
    assert pose_errors(both.param_vector, truth)[1] < 0.5  # deg; measured 0.18 (median of 3 noise draws)
    assert pose_errors(boards.param_vector, truth)[1] > 2.0  # measured 11.2


# -- measurements (not a test) ----------------------------------------------------------
def _measure(examples=("jeng-tsai-2008", "strongly-misaligned", "tilted"), reps=3, views=8):
    from scipy.optimize import minimize_scalar

    def gauge(params, truth):
        cost = lambda al: float(np.sum((MODEL.rotate_about_axis(params, al)[8:] - truth[8:]) ** 2))  # noqa: E731
        return MODEL.rotate_about_axis(params, minimize_scalar(cost, bounds=(-0.3, 0.3), method="bounded").x)

    print("rig | sigma px | start | start pos mm | start rot deg | final pos mm | final rot deg | "
          "final intrinsics px | raw rz deg | LM evaluations | s")
    for ex in examples:
        rig = HYPER(TILTED if ex == "tilted" else HYPER.examples[ex])
        truth = rig_params(rig)
        for sigma in (0.0, 0.5):
            for start in ("auto", "central", "auto+ring"):
                rows = []
                for rep in range(reps if sigma else 1):
                    obs = board_observations(rig, views, seed=2 + rep, sigma=sigma)
                    obs.extra[RIM_RING] = ring_observation(rig, sigma, seed=100 + rep)
                    t0 = time.perf_counter()
                    try:
                        cal = METHODS.get("jeng-tsai-2008")(start=start.split("+")[0],
                                                            ring_in_refinement=start.endswith("+ring")).calibrate(obs)
                    except CalibrationFailed:
                        rows.append([np.nan] * 9)
                        continue
                    dt = time.perf_counter() - t0
                    st = cal.info.get("ring_start", {}).get("params")
                    s_err = pose_errors(np.array([st[n] for n in MODEL.param_names]), truth) if st else (np.nan,) * 2
                    est = gauge(cal.param_vector, truth)
                    raw_rz = np.degrees(abs(cal.param_vector[10] - truth[10])) if start != "central" else np.nan
                    rows.append([*s_err, *pose_errors(est, truth), np.abs(est[:4] - truth[:4]).max(), raw_rz,
                                 sum(g["nfev"] for g in cal.info["stages"]), dt, 0])
                r = np.array(rows, dtype=float)
                fails = int(np.isnan(r[:, 2]).sum())
                m = np.nanmedian(r, axis=0) if fails < len(r) else np.full(9, np.nan)
                print(f"{ex} | {sigma} | {start} | {m[0]:.3f} | {m[1]:.3f} | {m[2]:.4f} | {m[3]:.4f} | {m[4]:.3f} | "
                      f"{m[5]:.4f} | {m[6]:.0f} | {m[7]:.1f}" + (f" | {fails}/{len(r)} failed" if fails else ""))


def _measure_images(examples=("jeng-tsai-2008", "strongly-misaligned", "tilted"), views=12):
    """Rendered datasets in ``images`` mode: detection of the marks, then the method."""
    import tempfile

    print("\nrig | render s | detect s | marks found / visible | detected vs true RMS, max px | "
          "start pos mm, rot deg | final pos mm, rot deg (boards / boards + ring)")
    for ex in examples:
        rig = HYPER(TILTED if ex == "tilted" else HYPER.examples[ex])
        truth = rig_params(rig)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            render_dataset(rig, Chessboard(TARGET), views, 5, f"{tmp}/ds", spp=16)
            t_render = time.perf_counter() - t0
            t0 = time.perf_counter()
            obs = observe(load_dataset(f"{tmp}/ds"), "images")
            t_detect = time.perf_counter() - t0
        info = obs.extra[RIM_RING].info
        cals = [METHODS.get("jeng-tsai-2008")(ring_in_refinement=r).calibrate(obs) for r in (False, True)]
        st = cals[0].info["ring_start"]["params"]
        s_err = pose_errors(np.array([st[n] for n in MODEL.param_names]), truth)
        f_err = [pose_errors(c.param_vector, truth) for c in cals]
        print(f"{ex} | {t_render:.1f} | {t_detect:.1f} | {len(obs.extra[RIM_RING])} / {info['visible']} | "
              f"{info['rms_to_truth_px']:.4f}, {info['max_to_truth_px']:.4f} | {s_err[0]:.3f}, {s_err[1]:.3f} | "
              f"{f_err[0][0]:.4f}, {f_err[0][1]:.4f} / {f_err[1][0]:.4f}, {f_err[1][1]:.4f}")


if __name__ == "__main__":
    import warnings

    warnings.simplefilter("ignore")
    _measure()
    _measure_images()


def test_uncertainty_counts_the_ring_as_observations():
    """jeng-tsai-2008's refinement fits the ring beside the boards: its re-linearisation has the ring's rows
    (in J, the SSR and the degrees of freedom) and the turn about the axis free, and the ring's information
    shrinks the predicted projection uncertainty against the boards alone (turn held as their gauge)."""
    from omnibench.methods.uncertainty import linearise, projection_covariance, worst_sigma

    rig = HYPER(HYPER.examples["strongly-misaligned"])
    obs = board_observations(rig, 6, seed=2, sigma=0.5)
    obs.extra[RIM_RING] = ring_observation(rig, sigma=0.5, seed=3)
    method = METHODS.get("jeng-tsai-2008")()
    cal = method.calibrate(obs)
    extra = method.extra_residuals(cal, obs)
    assert len(extra) == 1 and cal.info["gauge"].startswith("rz free")
    with_ring = linearise(cal, obs, hold_gauge=False, extra=extra)
    boards = linearise(cal, obs)
    assert "rz" in with_ring.free_names and "rz" not in boards.free_names
    assert with_ring.n_params == boards.n_params + 1
    n_ring = len(obs.extra[RIM_RING])
    ssr_boards = boards.sigma_hat_px ** 2 * (2 * boards.n_corners - boards.n_params)
    ssr_ring = with_ring.sigma_hat_px ** 2 * (2 * with_ring.n_corners + 2 * n_ring - with_ring.n_params)
    assert ssr_ring > ssr_boards  # the ring's residuals are in the SSR
    q = rig.valid_region(step=48)
    s_ring = worst_sigma(projection_covariance(cal, with_ring, q, 1.0))
    s_boards = worst_sigma(projection_covariance(cal, boards, q, 1.0))
    ok = np.isfinite(s_ring) & np.isfinite(s_boards)
    assert ok.mean() > 0.5 and np.median(s_ring[ok] / s_boards[ok]) < 0.95
