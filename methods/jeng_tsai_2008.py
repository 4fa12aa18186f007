"""``jeng-tsai-2008``: a hypercatadioptric camera calibrated without the single-viewpoint assumption.

Jeng and Tsai, "Analytic image unwarping by a systematic calibration method
for omni-directional cameras with hyperbolic-shaped mirrors", Image and
Vision Computing 26 (2008). The mirror's shape (``a, b``, the rim) is the
manufacturer's (the ``mirror_shape`` prior); the camera's pose relative to
the mirror, its intrinsics and its radial distortion are estimated, and the
image formation is the exact reflection: no viewpoint is assumed
(:class:`~omnibench.methods.models.hyperbolic_noncentral.HyperbolicNonCentralModel`).

What this implements, and how it departs from the paper:

- **Initialisation** (``start``, sec. 3.2-3.3). ``"auto"`` (default): the
  paper's, where the observations hold the rim ring
  (``extra["rim_ring"]``, a :class:`~omnibench.observations.PointBlock`: 16 marks on a
  paper ring on the mirror's rim, seen directly, some outside the image),
  else the central fit, with the reason in ``info["start"]``; ``"rim-ring"``
  (fails without a ring) or ``"central"`` force one. The ring's start:
  Tsai's single-view coplanar method
  (:func:`~omnibench.methods.jeng_tsai.tsai_coplanar.tsai_coplanar`) gives the
  base plane's pose ``p_cam = R p_base + T`` (eq. 4, 9), turned into the
  camera's pose in the mirror frame (eqs. 10-11,
  :func:`~omnibench.methods.jeng_tsai.ring.ring_start_params`;
  the ring's marks also fix the turn about the axis). As in the paper ``f``
  is known, not estimated: from the central fit below (``f = f_u (b^2 +
  c^2) / a^2``), because a ring seen nearly along its axis gives only
  ``f / T_z`` (with ``f`` free, 0.5 px of noise moved the camera by 63 mm on
  the ``jeng-tsai-2008`` rig); the principal point at the image centre, as
  the paper's ``C_x = w / 2``. ``kappa`` is estimated from the ring only with
  ``distortion=True``: the ring's points, all on one circle, image at
  almost one radius, so ``kappa`` trades against ``T_z`` (0.5 px of noise: 7 mm). Each board is
  then posed through the exact model. The central start: the unified model
  by :class:`~omnibench.methods.gasparini_2009.Gasparini2009` (tilt and
  distortion fixed), the camera at the outer focus, aligned, and its board
  poses.
- **Refinement** (the paper's "second" stage in issue 4): the focal lengths,
  principal point, the camera's rotation (``rx ry``) and position
  (``tx ty tz``) relative to the mirror and every board pose, by
  Levenberg-Marquardt on the reprojection error through the exact
  reflection (analytic Jacobians). ``kappa`` (Tsai's radial distortion) is
  **fixed at 0 by default** (``distortion=True`` frees it): the rigs have none.
  The mirror is symmetric about its axis, so turning the camera and every
  board about it changes no pixel: ``rz`` is held at its start (the ring's,
  or 0 from the central fit) to fix that gauge; from the ring start
  :func:`~omnibench.methods.jeng_tsai.ring.ring_gauge` then turns the
  result to fit the ring again and the calibration is the rig's; from the
  central start, only up to a turn about the axis
  (:meth:`HyperbolicNonCentralModel.rotate_about_axis`).
- **Not in the paper** (``ring_in_refinement=True``, the default where a
  ring is observed; ``False`` is the two stages as described): the ring's
  points join the boards' corners in the refinement
  (:class:`~omnibench.methods.jeng_tsai.ring_problem.RingResiduals`,
  ``rz`` then free), which pins the camera's
  pose where the boards alone let its tilt trade against the principal point
  (0.5 px on the ``jeng-tsai-2008`` rig, 8 views: boards only end 3.5 mm /
  11.2 deg / 127 px from the truth, boards + ring 0.39 mm / 0.18 deg / 4 px;
  the paper's own calibration used the ring alone, with no boards at all).
- **Partial views** (issue 16, not in the paper): where the views differ in
  corner counts (boards cut by the rim) and the rim-ring result's boards
  reproject worse than ``RING_RESULT_FACTOR`` times the central fit's
  training RMSE, ``"auto"`` falls back to the central start (the reason in
  ``info["start"]``), and a corner that the boards' refinement puts just
  outside the rim is left out and the refinement repeated
  (``info["corners_left_out"]``); views of full boards do neither.
- **Back-projection** (sec. 4, eqs. 13-28): the paper's analytic formulas,
  transcribed in :mod:`omnibench.methods.jeng_tsai.back_projection` (two
  typos fixed, the root choices it leaves open made); the model's own
  ``unproject_rays`` is the same ray in vector form.
- **Unwarping** (sec. 5): :mod:`omnibench.bench.unwarp_views` resamples an
  omni-image onto perspective view planes placed in the world, for any
  calibration, central or not (the suite's ``[suite.unwarp]`` step).

Where the parts are (:mod:`omnibench.methods.jeng_tsai`): ``tsai_coplanar.py``
(Tsai's method), ``ring.py`` (the ring's pixels, the start's parameters, the
gauge), ``ring_start.py`` (the start and the board poses), ``ring_problem.py``
(the refinement with the ring), ``back_projection.py``; this file is the
method: the central fit, the choice of start and the refinement.
"""

from __future__ import annotations

import time

import numpy as np

from omnibench.errors import CalibrationFailed, ConfigError
from omnibench.observations import RIM_RING, Observations, ViewObservation

from . import METHODS
from .base import Calibration, Method
from .gasparini_2009 import Gasparini2009
from .jeng_tsai.ring import ring_gauge
from .jeng_tsai.ring_problem import RingResiduals
from .jeng_tsai.ring_start import RingStartFailed, pose_views, ring_start
from .lsq import refine
from .lsq.problem import ReprojectionProblem
from .lsq.solvers import solve
from .models import MODELS

_MIN_POINTS_PER_VIEW = 12
#: where the camera's pose starts: the paper's rim ring where observed (else the central fit), or either
STARTS = ("auto", "rim-ring", "central")
#: the parameters the refinement estimates (``kappa`` too with ``distortion``; ``rz`` too with the ring in it)
_REFINED = ("fx", "fy", "cx", "cy", "rx", "ry", "tx", "ty", "tz")
# the named solvers (methods/lsq/solvers.py) of the refinement, pinned: the
# boards alone by the Schur-complement Levenberg-Marquardt; with the ring's
# rows MINPACK's dense QR steps
REFINE_SOLVER = "schur-lm"
RING_REFINE_SOLVER = "minpack-lm"
#: views of different corner counts: the rim-ring result is kept while its boards' RMS (px) is within this
#: factor of the central fit's training RMSE, else the central start is used (``_worse_than_central``)
RING_RESULT_FACTOR = 3.0


def _mirror_shape(observations: Observations, method: str) -> tuple[float, float, float]:
    """``(a, b, rim_radius)`` (metres) of the ``mirror_shape`` prior; CalibrationFailed unless a hyperboloid."""
    shape = observations.priors.get("mirror_shape")
    if not shape:
        raise CalibrationFailed(f"{method}: needs the mirror_shape prior", stage="data")
    if shape.get("kind") != "hyperboloid":
        raise CalibrationFailed(f"{method}: the mirror is a {shape.get('kind')!r}, not a hyperboloid", stage="data")
    return float(shape["a"]), float(shape["b"]), float(shape["rim_radius"])


@METHODS.register("jeng-tsai-2008")
class JengTsai2008(Method):
    """Jeng and Tsai 2008: known hyperbolic mirror, camera pose and intrinsics by the exact reflection."""

    name = "jeng-tsai-2008"
    model = "hyperbolic-noncentral"
    description = ("Jeng-Tsai 2008: known hyperbolic mirror, camera pose from the rim ring (Tsai) refined through "
                   "the exact reflection (non-central; central-fit start without a ring, kappa fixed at 0)")
    solver = "Levenberg-Marquardt through the exact reflection"
    needs: tuple[str, ...] = ("mirror_shape",)
    version = "3"  # the cache key: 2 = the rim-ring start and the ring in the refinement; 3 = starts judged on 4 boards

    def __init__(self, distortion: bool = False, max_nfev: int = 200, start: str = "auto",
                 ring_in_refinement: bool = True):
        if start not in STARTS:
            raise ConfigError(f"{self.name}: start {start!r}; valid: {', '.join(STARTS)}", "start")
        self.distortion = bool(distortion)
        self.max_nfev = int(max_nfev)
        self.start = start
        self.ring_in_refinement = bool(ring_in_refinement)

    def skip(self, priors: dict) -> str | None:
        """As :meth:`Method.skip`, and a reason where the mirror is known but is not a hyperboloid."""
        kind = (priors.get("mirror_shape") or {}).get("kind")
        return super().skip(priors) or (
            None if kind == "hyperboloid" else f"needs a hyperboloidal mirror_shape, the rig's mirror is a {kind}")

    def extra_residuals(self, calibration: Calibration, observations: Observations) -> tuple:
        """The rim ring's block where the refinement had it (the ring in ``observations`` and ``rz`` freed by its
        marks: ``info["gauge"]`` says so), else none."""
        ring = observations.extra.get(RIM_RING)
        if ring is None or not str(calibration.info.get("gauge", "")).startswith("rz free"):
            return ()
        return (RingResiduals(MODELS.get(self.model), ring),)

    def calibrate(self, observations: Observations) -> Calibration:
        t_start = time.perf_counter()
        mirror = _mirror_shape(observations, self.name)
        views, skipped = self.usable_views(observations, _MIN_POINTS_PER_VIEW)
        cls = MODELS.get(self.model)
        info = {"views_dropped": list(skipped), "mirror_shape": dict(zip(("a", "b", "rim_radius"), mirror)),
                "distortion": "free" if self.distortion else "fixed at 0 (omnibench's rigs have none)",
                "gauge": "rz fixed at its start: the turn about the mirror axis is not observable on the boards"}
        central_params, central_poses = self._central_fit(cls, observations, views, mirror, info)
        free = np.array([n in _REFINED or (n == "kappa" and self.distortion) for n in cls.param_names])
        params = None
        if self.start != "central":
            params, poses = self._refine_from_ring(cls, observations, central_params, mirror, views, central_poses,
                                                   free, info)
        if params is None:
            if central_params is None:
                raise CalibrationFailed(f"{self.name}: the central fit failed ({info['central_fit']['failed']}) "
                                        f"and so did the rim-ring start ({info.get('ring_start_failed')})",
                                        stage="initialisation")
            info["start"] = ("central fit (gasparini-2009, unified model): " +
                             ("asked for" if self.start == "central" else info.pop("ring_start_failed")))
            poses = pose_views(self.name, cls, central_params, views, central_poses)
            params, poses = self._refine(cls, views, central_params, free, poses, None, info)
        info["seconds"] = time.perf_counter() - t_start
        return self.result(observations, params, {v.view: T for v, T in zip(views, poses)}, info,
                           views_used=[v.view for v in views])

    def _central_fit(self, cls, observations, views, mirror, info):
        """The unified-model fit (gasparini-2009, no tilt) as this model: ``(params or None, poses or Nones)``.

        The fallback start, and the focal length for the ring's. Where it
        fails the ring alone can start (``f`` from the ring, every board posed
        from its bearings); without a ring, or with ``start="central"``, that
        is the end.
        """
        t0 = time.perf_counter()
        try:
            central = Gasparini2009(tilt=False).calibrate(observations.subset([v.view for v in views]))
        except CalibrationFailed as e:
            if RIM_RING not in observations.extra or self.start == "central":
                raise CalibrationFailed(f"{self.name}: the central fit failed ({e.reason})",
                                        stage="initialisation") from None
            info["central_fit"] = {"failed": e.reason, "seconds": time.perf_counter() - t0}
            return None, [None for _ in views]
        u = central.params
        info["central_fit"] = {"params": {k: u[k] for k in ("fx", "fy", "cx", "cy", "xi")},
                               "rmse_train_px": central.info["rmse_train_px"],
                               "seconds": time.perf_counter() - t0, "mirror_xi": cls.ucm_equivalent(*mirror[:2])[0]}
        params = cls.from_ucm(u["fx"], u["fy"], u["cx"], u["cy"], u["xi"], *mirror)
        return params, [central.T_cam_target[v.view] for v in views]

    def _refine_from_ring(self, cls, observations, central_params, mirror, views, central_poses, free, info):
        """The rim-ring start and its refinement: ``(params, poses)``, or ``(None, None)`` with
        ``info["ring_start_failed"]`` where ``start="auto"`` falls back to the central fit."""
        try:
            params, poses = ring_start(self.name, cls, observations, central_params, mirror, views, central_poses,
                                       self.distortion, info)
        except RingStartFailed as e:
            if self.start == "rim-ring":
                raise CalibrationFailed(f"{self.name}: start 'rim-ring', but {e.reason}",
                                        stage="initialisation") from None
            info["ring_start_failed"] = e.reason
            return None, None
        gauge = info["gauge"]
        try:
            params, poses = self._refine(cls, views, params, free, poses, observations.extra.get(RIM_RING), info)
        except CalibrationFailed as e:
            if self.start == "rim-ring":
                raise
            info["ring_start_failed"] = f"the refinement from the rim-ring start failed ({e})"
            info.pop("stages", None)
            return None, None
        worse = self._worse_than_central(cls, views, params, poses, central_params, info)
        if worse and self.start == "auto":
            info["ring_start_failed"] = worse
            info["gauge"] = gauge
            for k in ("stages", "ring_rms_px", "ring_gauge"):
                info.pop(k, None)
            return None, None
        return params, poses

    def _refine_partial(self, cls, views, params, free, poses, info):
        """The boards' refinement where the views differ in corner counts (boards cut by the mirror's rim).

        A corner seen just inside the rim can fall just outside the model's rim
        at the solution (noise moves its board); such corners are left out and
        the refinement repeated from there (``info["corners_left_out"]``: per
        view, how many), instead of failing the calibration.
        """
        problem = ReprojectionProblem.from_views(cls, views, params, free, poses)
        x = solve(problem, REFINE_SOLVER, "exact reflection", info, self.name, max_nfev=self.max_nfev)
        inside = problem.valid(x)
        if inside.all():
            return problem.solution(x)
        keep = np.split(inside, np.cumsum([len(v) for v in views])[:-1])
        info["corners_left_out"] = {v.view: int((~k).sum()) for v, k in zip(views, keep) if not k.all()}
        kept = [ViewObservation(v.view, v.object_points[k], v.image_points[k], v.point_ids[k])
                for v, k in zip(views, keep)]
        params, poses = problem.solution(x)
        return refine(cls, kept, params, free, poses, "exact reflection, corners outside the rim left out", info,
                      self.name, REFINE_SOLVER, max_nfev=self.max_nfev)

    @staticmethod
    def _worse_than_central(cls, views, params, poses, central_params, info) -> str | None:
        """Why the rim-ring result is dropped for the central start, or None (kept).

        Only with views of different corner counts (partly hidden boards,
        issue 16): a board cut by the mirror's rim has corners at the rim,
        which a start off by a little puts outside the model's domain; its
        pose then stays in a wrong minimum (measured: one such board at 569 px,
        190 px RMS over the boards, where the central start ends at 0.6 px).
        Kept where its boards' RMS is within ``RING_RESULT_FACTOR`` of the
        central fit's training RMSE. Views of equal counts (full boards): always kept.
        """
        if central_params is None or len({len(v) for v in views}) == 1:
            return None
        cal = Calibration(method="", model=cls.name, params=cls.params_to_dict(params))
        sq = []
        for v, T in zip(views, poses):
            q, ok = cal.project(v.object_points @ T[:3, :3].T + T[:3, 3])
            sq.append(np.where(ok, np.sum((q - v.image_points) ** 2, axis=1), np.inf))
        rms = float(np.sqrt(np.mean(np.concatenate(sq))))
        limit = RING_RESULT_FACTOR * info["central_fit"]["rmse_train_px"]
        if rms <= limit:
            return None
        return (f"the refinement from the rim-ring start ended at {rms:.3g} px RMS over the boards, above "
                f"{RING_RESULT_FACTOR:g} x the central fit's {info['central_fit']['rmse_train_px']:.3g} px "
                "(views of partly hidden boards)")

    def _refine(self, cls, views, params, free, poses, ring, info):
        """The second stage: the boards through the exact reflection (and the ring, if asked and given)."""
        if ring is not None and self.ring_in_refinement:
            free = free | (np.array(cls.param_names) == "rz")  # the ring's marks see the turn about the axis
            ring_rows = RingResiduals(cls, ring)
            params, poses = refine(cls, views, params, free, poses, "exact reflection + rim ring", info, self.name,
                                   RING_REFINE_SOLVER, extra=(ring_rows,), max_nfev=self.max_nfev)
            info["gauge"] = "rz free: the ring's marks fix the turn about the mirror axis"
            info["ring_rms_px"] = float(np.sqrt(np.mean(ring_rows.residuals(params) ** 2)))
            return params, poses
        if len({len(v) for v in views}) == 1:
            params, poses = refine(cls, views, params, free, poses, "exact reflection", info, self.name,
                                   REFINE_SOLVER, max_nfev=self.max_nfev)
        else:
            params, poses = self._refine_partial(cls, views, params, free, poses, info)
        if ring is not None:  # the one angle the boards do not see, from the ring again
            params, poses, info["ring_gauge"] = ring_gauge(cls, params, poses, ring)
            info["gauge"] = "rz held in the refinement, then turned to fit the ring (ring_gauge)"
        return params, poses


__all__ = ["JengTsai2008", "STARTS"]
