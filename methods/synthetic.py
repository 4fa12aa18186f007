"""Exact synthetic observations from a camera model, for method tests.

Not a rig and not ground truth for the benchmark (that comes from the
renderers); this is a small generator so that methods can be checked against
known parameters: a chessboard's inner corners seen from poses spread over the
field of view, projected through a registered camera model.
"""

from __future__ import annotations

import numpy as np

from omnibench.conventions import make_T, normalize, rotvec_to_matrix, transform_points
from omnibench.observations import Observations, ViewObservation
from omnibench.observe import target_priors

from .models import MODELS


def board_points(cols: int = 9, rows: int = 6, square_m: float = 0.04) -> np.ndarray:
    """Inner corners ``(rows * cols, 3)`` in the target frame, row-major (id = row * cols + col)."""
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel() * square_m, j.ravel() * square_m, np.zeros(i.size)], axis=1)


def corner_cube_points(n: int = 5, square_m: float = 0.04) -> np.ndarray:
    """Inner corners ``(3 n^2, 3)`` of three ``n x n`` boards on the inner faces of a cube's corner (a 3D target).

    The frame has its origin at the corner and its z axis along the corner's
    diagonal, so that :func:`board_pose` turns the three faces towards the
    camera as it does a board. Ids: face by face, row-major.
    """
    a, b = (x.ravel() * square_m for x in np.mgrid[1:n + 1, 1:n + 1])
    zero = np.zeros_like(a)
    faces = np.concatenate([np.stack([a, b, zero], 1), np.stack([zero, a, b], 1), np.stack([b, zero, a], 1)])
    e3 = np.ones(3) / np.sqrt(3.0)
    e1 = np.array([1.0, -1.0, 0.0]) / np.sqrt(2.0)
    return faces @ np.stack([e1, np.cross(e3, e1), e3]).T  # columns: the new axes in cube coordinates


def board_pose(direction, distance_m: float, centre_target, tilt_rad=(0.0, 0.0), roll_rad: float = 0.0):
    """``T_cam_target`` placing the board centre at ``distance_m`` along ``direction``.

    The board faces the camera (its +z towards the camera centre), then is
    rolled about its normal by ``roll_rad`` and tilted about its own x and y
    axes by ``tilt_rad``.
    """
    d = normalize(np.asarray(direction, dtype=float))
    z_t = -d
    helper = np.array([0.0, 1.0, 0.0]) if abs(z_t[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x_t = normalize(np.cross(helper, z_t))
    y_t = np.cross(z_t, x_t)
    R = np.stack([x_t, y_t, z_t], axis=1)
    R = R @ rotvec_to_matrix([0.0, 0.0, roll_rad]) @ rotvec_to_matrix([tilt_rad[0], tilt_rad[1], 0.0])
    t = distance_m * d - R @ np.asarray(centre_target, dtype=float)
    return make_T(R, t)


def spread_poses(n_views: int, max_angle_rad: float, distance_m: float, centre_target, seed: int = 0):
    """``n_views`` poses whose board centres spiral out to ``max_angle_rad`` off axis."""
    rng = np.random.default_rng(seed)
    poses = []
    for k in range(n_views):
        angle = max_angle_rad * np.sqrt((k + 0.5) / n_views)
        azimuth = 2.39996 * k  # golden angle: azimuths do not repeat
        d = [np.sin(angle) * np.cos(azimuth), np.sin(angle) * np.sin(azimuth), np.cos(angle)]
        tilt = rng.uniform(-0.4, 0.4, size=2)
        roll = rng.uniform(-np.pi, np.pi)
        poses.append(board_pose(d, distance_m * rng.uniform(0.8, 1.2), centre_target, tilt, roll))
    return poses


def synthetic_observations(
    model: str,
    params,
    poses,
    image_size: tuple[int, int],
    cols: int = 9,
    rows: int = 6,
    square_m: float = 0.04,
    sigma_px: float = 0.0,
    seed: int = 0,
    require_all: bool = True,
    corner_cube: bool = False,
) -> tuple[Observations, list[int]]:
    """Observations of a board through ``model`` from each pose in ``poses``.

    ``corner_cube``: a 3D target instead, :func:`corner_cube_points` with
    ``cols`` corners a side (``rows`` unused).

    Returns the observations and the indices of the poses kept: with
    ``require_all`` a view is kept only when every corner is valid and inside
    the image (``u`` in ``[-0.5, W - 0.5)``, same for ``v``); otherwise the
    visible corners of each view are kept. View ids are pose indices.
    """
    cls = MODELS.get(model)
    params = np.asarray(params, dtype=float)
    p_t = corner_cube_points(cols, square_m) if corner_cube else board_points(cols, rows, square_m)
    ids = np.arange(len(p_t))
    rng = np.random.default_rng(seed)
    W, H = image_size
    views, kept = [], []
    for k, T in enumerate(poses):
        q, ok = cls.project(params, transform_points(T, p_t))
        ok &= (q[:, 0] >= -0.5) & (q[:, 0] < W - 0.5) & (q[:, 1] >= -0.5) & (q[:, 1] < H - 0.5)
        if (require_all and not ok.all()) or ok.sum() < 4:
            continue
        q = q + sigma_px * rng.standard_normal(q.shape) if sigma_px > 0 else q
        views.append(ViewObservation(view=k, object_points=p_t[ok], image_points=q[ok], point_ids=ids[ok]))
        kept.append(k)
    target = {"kind": "corner-cube" if corner_cube else "chessboard",
              "inner_corners": [cols, cols] if corner_cube else [cols, rows], "square_m": square_m}
    obs = Observations(image_size=tuple(image_size), views=views, target=target, mode="points", sigma_px=sigma_px)
    return obs, kept


#: the scene of :func:`example_observations` (a model's ``calibration_example`` gives the rest)
EXAMPLE_IMAGE_SIZE = (1024, 768)
EXAMPLE_DISTANCE_M = 0.35
EXAMPLE_POSES = 60  # candidate poses, of which the views with every corner visible are kept
EXAMPLE_MAX_HELDOUT_VIEWS = 8


def example_observations(model: str, sigma_px: float = 0.0, max_angle_deg: float | None = None,
                         zero: tuple[str, ...] = (), corner_cube: bool = False):
    """``(params, poses, train, heldout)``: observations of the model's ``calibration_example``.

    Board poses spiral out to the example's ``board_angle_deg``
    (:func:`spread_poses`); views with every corner valid and inside the
    image are kept, alternately for training (the example's
    ``training_views``) and held out (up to ``EXAMPLE_MAX_HELDOUT_VIEWS``).
    ``max_angle_deg`` drops the views with a corner further off axis (a
    method that cannot see that far); ``zero`` names parameters set to 0
    (those a method holds there, its ``fixed_at_zero``); ``corner_cube``
    observes a 3D target of three 5x5 boards instead (:func:`corner_cube_points`).
    Exact corners at ``sigma_px = 0``,
    else Gaussian noise per axis (px). The observations carry the planar
    target's priors (:func:`omnibench.observe.target_priors`: ``planar_target``
    and ``grid_target``, or ``3d_target``) and the example's ``priors``. params: the exact vector;
    poses: every candidate ``T_cam_target``, by view id.
    """
    cls = MODELS.get(model)
    example = cls.calibration_example
    params = np.array([0.0 if n in zero else x for n, x in zip(cls.param_names, example.params)])
    points = corner_cube_points() if corner_cube else board_points()
    poses = spread_poses(EXAMPLE_POSES, np.radians(example.board_angle_deg), EXAMPLE_DISTANCE_M,
                         points.mean(axis=0), seed=1)
    obs, kept = synthetic_observations(model, params, poses, EXAMPLE_IMAGE_SIZE, sigma_px=sigma_px, seed=2,
                                       **({"cols": 5, "corner_cube": True} if corner_cube else {}))
    if max_angle_deg is not None:
        kept = [k for k in kept if _largest_angle_deg(poses[k], points) < max_angle_deg]
    train = kept[::2][:example.training_views]
    held = [k for k in kept if k not in train][:EXAMPLE_MAX_HELDOUT_VIEWS]
    obs.priors = {**target_priors(points), **example.priors}
    return params, poses, obs.subset(train), obs.subset(held)


def _largest_angle_deg(T_cam_target, points) -> float:
    """The largest angle off the optical axis (deg) of target ``points (N, 3)`` seen from ``T_cam_target``."""
    p = transform_points(T_cam_target, points)
    return float(np.degrees(np.arccos(p[:, 2] / np.linalg.norm(p, axis=1))).max())
