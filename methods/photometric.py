"""``photometric-<model>``: calibration by inverse rendering, fitted to the images themselves.

Every corner-based calibrator throws the image away after corner detection, so the detector sets its
floor. This family starts from a corner-based calibration (the ``start`` option names the method;
default ``ba-<model>``, ``scaramuzza-2006``, ``gasparini-2009`` or ``jeng-tsai-2008`` by model) and
then fits the model's intrinsics, every training view's pose and per-view photometric nuisances
(blur, gain with a linear gradient across the board, offset), plus the shared vignetting and gamma,
to the pixels near the target: the target's known appearance rendered under the calibration
(:mod:`omnibench.methods.photo`) against the observed image, coarse to fine, with a robust loss.

It sees what a method may see: the images (prior ``images``), the target's points and printed
appearance (``target_appearance``, from the dataset's target block), and the corners the start used;
never the rig. Where its model's equations allow, the same analytic projection Jacobians as the
bundle adjustment's give the image's derivatives (implicit differentiation of the board point
under each pixel: :mod:`omnibench.methods.photo.image_model`), for central and non-central models
alike.

Options: ``start`` (a method name), ``start_options`` (a table for it), ``perturb_focal`` (relative,
e.g. 0.02) and ``perturb_centre_px`` (applied to the start's intrinsics, its poses re-solved from the
corners: a convergence test), ``gamma`` (the starting encoding gamma, 2.2), ``fit_gamma``,
``fit_vignetting``, ``levels`` (``[[sigma_extra_px, stride, max_iterations], ...]``).
``Calibration.info`` holds the start (method, parameters, training RMSE, seconds), each level's
pixels, iterations and costs, the nuisances per view, the vignetting and gamma, and
``photometric_rms`` (the final residual in grey levels of 255).
"""

from __future__ import annotations

import time

import numpy as np

from omnibench.errors import CalibrationFailed, ConfigError
from omnibench.observations import Observations

from . import METHODS
from .base import Calibration, Method, build_method
from .models import MODELS
from .photo.fit import DEFAULT_LEVELS, Level, PhotometricFit, ViewData
from .photo.image_model import GLOBAL_NAMES, NUISANCE_NAMES, Board
from .lsq import ModelPriors
from .uncertainty import free_mask, held_names

#: the corner-based start of each model where it is not ``ba-<model>``
OTHER_STARTS = {"scaramuzza": "scaramuzza-2006", "ucm-tilt-brown": "gasparini-2009",
                "hyperbolic-noncentral": "jeng-tsai-2008"}
_MIN_POINTS = 6


def default_start(model: str) -> str:
    """The corner-based method a ``photometric-<model>`` starts from unless told: ``ba-<model>`` or
    :data:`OTHER_STARTS`."""
    return OTHER_STARTS.get(model, f"ba-{model}")

#: a view's region: the hull of its corners on the board dilated by this many point spacings (a chessboard's outer
#: squares reach one spacing beyond its corners; partial views keep some way from what they do not show)
REGION_MARGIN = 1.25


def read_image(path) -> np.ndarray:
    """A view's image as grey values in [0, 1] ``(H, W)`` float32 (8 or 16 bits, colour to grey)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
    if img is None:
        raise CalibrationFailed(f"cannot read image {path}", stage="data")
    top = 65535.0 if img.dtype == np.uint16 else 255.0
    return (img.astype(np.float32) / np.float32(top))


def _hull(points_2d: np.ndarray) -> np.ndarray:
    import cv2

    h = cv2.convexHull(points_2d.astype(np.float32)).reshape(-1, 2).astype(float)
    # counter-clockwise in the (a, b) plane
    area = 0.5 * np.sum(h[:, 0] * np.roll(h[:, 1], -1) - np.roll(h[:, 0], -1) * h[:, 1])
    return h if area > 0 else h[::-1]


def _block_sigma(block, params) -> float:
    """A residual block's own scale (px): the RMS of its rows at the start, at least 0.05 px."""
    r = np.asarray(block.residuals(params), dtype=float)
    return max(float(np.sqrt(np.mean(r * r))) if len(r) else 0.0, 0.05)


def _spacing(points: np.ndarray) -> float:
    """The median distance from a target point to its nearest other point (metres); ``points`` distinct."""
    p = points[:, :2]
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(axis=1)))


class Photometric(Method):
    """Inverse-rendering refinement of a corner-based calibration (module docstring)."""

    needs = ("planar_target", "images", "target_appearance")
    solver = "coarse-to-fine robust Levenberg-Marquardt (views eliminated by Schur complement) on pixels"
    criterion = "Huber loss of stored-value residuals near the target, from a corner-based start"

    def __init__(self, start: str | None = None, start_options: dict | None = None, perturb_focal: float = 0.0,
                 perturb_centre_px: float = 0.0, gamma: float = 2.2, fit_gamma: bool = True,
                 fit_vignetting: bool = True, levels: list | None = None):
        self.start = start or default_start(self.model)
        if self.start not in METHODS:
            raise ConfigError(f"start {self.start!r} is not a method; valid: {', '.join(METHODS.names())}", "start")
        self.start_method = build_method(METHODS.get(self.start), {"kind": self.start, **(start_options or {})})
        if self.start_method.model != self.model:
            raise ConfigError(f"start {self.start!r} estimates the {self.start_method.model} model, not {self.model}",
                              "start")
        self.perturb_focal, self.perturb_centre_px = float(perturb_focal), float(perturb_centre_px)
        self.gamma, self.fit_gamma, self.fit_vignetting = float(gamma), bool(fit_gamma), bool(fit_vignetting)
        self.levels = DEFAULT_LEVELS if levels is None else tuple(Level(float(s), int(k), int(n)) for s, k, n in levels)
        self.min_views = self.start_method.min_views

    def skip(self, priors: dict) -> str | None:
        return super().skip(priors) or self.start_method.skip(priors)

    def code_identity(self) -> str:
        return self.start_method.code_identity()

    def _start(self, observations: Observations):
        """The start calibration, perturbed where asked (its poses then re-solved from the corners)."""
        cal = self.start_method.calibrate(observations)
        model = MODELS.get(self.model)
        params = cal.param_vector
        poses = dict(cal.T_cam_target)
        if self.perturb_focal or self.perturb_centre_px:
            names = model.param_names
            params[names.index("fx")] *= 1.0 + self.perturb_focal
            params[names.index("fy")] *= 1.0 + self.perturb_focal
            params[names.index("cx")] += 0.6 * self.perturb_centre_px  # (0.6, 0.8): perturb_centre_px away
            params[names.index("cy")] += 0.8 * self.perturb_centre_px
            moved = type(cal)(method=cal.method, model=cal.model, params=model.params_to_dict(params),
                              T_cam_target=poses, views_used=cal.views_used, info={})
            by_id = {v.view: v for v in observations.views}
            for vid in list(poses):
                try:
                    poses[vid] = moved.solve_pose(by_id[vid])
                except CalibrationFailed:
                    poses.pop(vid)
        return cal, params, poses

    def _corner_rmse(self, model_params, poses, observations) -> float:
        """The start's corner RMSE (px) with these intrinsics and poses (what sets the coarsest level)."""
        from .common import training_rmse

        cal = Calibration(method=self.start, model=self.model, params=MODELS.get(self.model).params_to_dict(model_params),
                          T_cam_target=poses, views_used=list(poses))
        return float(training_rmse(cal, observations)[0])

    def calibrate(self, observations: Observations) -> "Calibration":
        missing = self.skip(observations.priors)
        if missing:  # the runner skips such tasks; a direct call fails with the reason
            raise CalibrationFailed(f"{self.name}: {missing}", stage="data")
        t0 = time.perf_counter()
        cal0, params0, poses0 = self._start(observations)
        t_start = time.perf_counter() - t0
        start_rmse = self._corner_rmse(model_params=params0, poses=poses0, observations=observations)
        model = MODELS.get(self.model)
        look = observations.priors["target_appearance"]
        images = observations.priors["images"]
        by_id = {v.view: v for v in observations.views}
        margin = REGION_MARGIN * _spacing(np.unique(np.concatenate([v.object_points for v in observations.views]), axis=0))
        vids = [vid for vid in poses0 if vid in by_id and len(by_id[vid]) >= _MIN_POINTS and vid in images]
        if len(vids) < self.min_views:
            raise CalibrationFailed(f"{self.name}: {len(vids)} posed views with images, need {self.min_views}",
                                    stage="data")
        views = [ViewData(vid, read_image(images[vid]), _hull(by_id[vid].object_points[:, :2]), margin)
                 for vid in vids]
        # what the start estimated (its declared holds, the parameters it left at exactly 0, a known mirror's
        # shape, the gauge the boards cannot see): the same model, refined on the images
        free = free_mask(cal0, held_names(self.start_method))
        extra = [(block, _block_sigma(block, params0)) for block in self.start_method.extra_residuals(cal0, observations)]
        if len(model.prior_residuals(params0)[0]):  # a regularised model (splined): its priors as in the BA,
            extra.append((ModelPriors(model), max(start_rmse, 0.05)))  # against corners of the start's RMSE
        n_corners = sum(len(by_id[v]) for v in vids)
        fit = PhotometricFit(model, params0, free, [poses0[v] for v in vids], views, Board(look.cells, look.extent),
                             observations.image_size, gamma=self.gamma, fit_gamma=self.fit_gamma,
                             fit_vignetting=self.fit_vignetting, levels=self.levels, extra=extra,
                             alternatives=[Board(c, look.extent) for c in look.alternatives])
        try:
            st = fit.run(start_rmse)
        except np.linalg.LinAlgError as e:
            raise CalibrationFailed(f"{self.name}: singular normal equations ({e})", stage="refine") from None
        rms, n_pix = fit.residual_rms()
        info = {
            "start_method": self.start, "start_params": cal0.params, "start_seconds": t_start,
            "free": [n for n, f in zip(model.param_names, free) if f], "extra_blocks": [type(b).__name__ for b, _ in extra],
            "start_rmse_train_px": cal0.info.get("rmse_train_px"),
            "perturb_focal": self.perturb_focal, "perturb_centre_px": self.perturb_centre_px,
            "levels": fit.info["levels"], "photometric_seconds": fit.info["seconds"],
            "boards": {str(v): ("as printed", "squares swapped")[k] if k < 2 else k
                       for v, k in zip(vids, fit.info.get("boards", []))},
            "photometric_rms": 255.0 * rms, "photometric_pixels": n_pix, "corners_train": n_corners,
            "nuisances": {str(v): dict(zip(NUISANCE_NAMES, map(float, st.nuis[i]))) for i, v in enumerate(vids)},
            **dict(zip(GLOBAL_NAMES, map(float, st.glob))),
            "seconds": time.perf_counter() - t0,
        }
        return self.result(observations, st.params, {v: st.poses[i] for i, v in enumerate(vids)}, info)


def _register(model: str):
    cls = type(f"Photometric_{model.replace('-', '_')}", (Photometric,), {
        "name": f"photometric-{model}", "model": model,
        "description": f"omnibench photometric: inverse rendering of the {model} model from a corner-based start "
                       f"(default {default_start(model)})",
        "__doc__": f"Photometric refinement of the {model} model.",
    })
    METHODS.add(cls.name, cls)
    return cls


PHOTOMETRIC_MODELS = [m for m in MODELS.names() if MODELS.get(m).central or m == "hyperbolic-noncentral"]
for _model in PHOTOMETRIC_MODELS:
    if default_start(_model) in METHODS:
        _register(_model)

__all__ = ["Photometric", "PHOTOMETRIC_MODELS", "default_start", "read_image"]
