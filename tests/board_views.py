"""Chessboard views of a rig for method tests, with corners from the rig's exact geometry.

One helper for every test that calibrates on a rig's points without a
dataset folder (no render, no detector): the poses come from the rig's
pose sampler, the corners from ``ground_truth`` (the rig's own projection).
And one held-out RMSE for the tests that judge a calibration on views it
did not see.
"""

from __future__ import annotations

import numpy as np

from omnibench.observations import Observations, ViewObservation
from omnibench.renderers.poses import PoseSampler
from omnibench.renderers.render import ground_truth
from omnibench.renderers.targets import Chessboard

#: the board of these views: 9 x 6 inner corners, 40 mm squares
BOARD = {"inner_corners": [9, 6], "square_m": 0.04}


def board_observations(rig, n_views: int, seed: int, sigma_px: float = 0.0,
                       with_priors: bool = False) -> tuple[Observations, list[np.ndarray]]:
    """``n_views`` board views of ``rig`` and their true poses ``T_rig_target`` (4 x 4 each).

    The poses are drawn with ``default_rng(seed)``; the corners ``(54, 2)``
    per view, in pixels, get per-axis Gaussian noise of ``sigma_px`` drawn
    with ``default_rng(seed + 1000)`` (view after view). with_priors: the
    observations carry the rig's declared priors (``rig.priors()``), as a
    dataset of the rig would; otherwise none.
    """
    target = Chessboard(BOARD)
    poses = PoseSampler(rig, target).sample(n_views, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1000)
    views = []
    for k, g in enumerate(ground_truth(rig, target, poses)):
        q = g["q"] + sigma_px * rng.standard_normal(g["q"].shape)
        views.append(ViewObservation(k, target.points, q, np.arange(len(target.points))))
    obs = Observations(image_size=rig.image_size, views=views, target={"kind": "chessboard"},
                       priors=rig.priors() if with_priors else {})
    return obs, poses


def heldout_rmse_px(cal, held) -> float:
    """Euclidean per-corner RMSE (pixels) over the held-out views, each posed by ``cal.solve_pose``.

    held: an :class:`Observations` or a sequence of its views. The intrinsics
    stay fixed; every corner must project (asserted).
    """
    squared = []
    for v in (held.views if isinstance(held, Observations) else held):
        q, ok = cal.project_view(cal.solve_pose(v), v.object_points)
        assert ok.all(), f"view {v.view}: {int((~ok).sum())} held-out corners outside the model"
        squared.append(np.sum((q - v.image_points) ** 2, axis=1))
    return float(np.sqrt(np.mean(np.concatenate(squared))))
