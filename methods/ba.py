"""``omnibench-ba``: one bundle adjustment for every camera model.

Every ``ba-<model>`` method runs the same pipeline, so that models are
compared on equal footing (same start, same solver, same loss); only the
projection differs:

1. start (:mod:`~omnibench.methods.ba_init`): a UCM with ``xi = 1`` from a
   focal-length scan with linear poses, then the UCM and all poses refined
   jointly (Huber loss);
2. the target model from the UCM (``CameraModel.starts_from_ucm``: one
   start, or a few where the model has local minima, the best final cost
   wins); for models that cannot see behind the camera (pinholes) each view
   takes the better of the UCM's pose and a linear pose from the model's own
   bearings (``views_reposed``), the others keep the UCM's poses;
   the intrinsics are fitted with these poses fixed (corners outside the
   model's domain at that point are excluded from here on and counted in
   ``info["corners_excluded"]``: a pinhole model cannot see corners 90
   degrees off axis);
3. joint refinement of the free intrinsics and all poses.

Every stage is the least-squares room's reprojection problem
(:class:`~omnibench.methods.lsq.ReprojectionProblem`, analytic sparse
Jacobian, iterating on the models' relaxed domain) solved by the named solver
``trf-lsmr-whitened`` (trust region reflective in whitened variables, lsmr
steps with tight tolerances; ``jacobian="dense"``: ``trf-exact-whitened``, the
exact SVD steps, slow where BLAS threads compete for cores),
with ``x_scale="jac"``, an optional robust loss
(``loss``, ``f_scale_px``, per residual component) and per-parameter fixing
(``fixed``: names kept at their start values, or at ``values``).
``Calibration.info`` records per stage the iterations (``nfev``, ``njev``),
the final cost (``0.5 sum rho(r^2)``, px^2) and the time; ``iterations`` and
``final_cost`` are those of the joint stage kept, ``seconds`` the whole call.
"""

from __future__ import annotations

import time

import numpy as np

from omnibench.errors import CalibrationFailed
from omnibench.observations import Observations

from . import METHODS
from .ba_init import scan_focal
from .base import Calibration, Method
from .lsq import ReprojectionProblem, pose_matrix, solve, stack_views
from .models import MODELS
from .pose import pose_from_bearings, solve_pose

_MIN_POINTS_PER_VIEW = 6
_INIT_F_SCALE_PX = 5.0
# the start stages only need to get close: the joint stage finishes the job
_INIT_MAX_NFEV = 50
_REPOSE_CAP_PX = 50.0
# the named solver (methods/lsq/solvers.py) of each ``jacobian`` choice: the
# trust region in whitened variables, lsmr steps on the sparse Jacobian or
# exact ones on the dense (slow where BLAS threads compete for cores)
SOLVER_BY_JACOBIAN = {"sparse": "trf-lsmr-whitened", "dense": "trf-exact-whitened"}


class OmnibenchBA(Method):
    """Bundle adjustment of one camera model; see the module docstring."""

    name = "omnibench-ba"
    model = "ucm"
    description = "omnibench bundle adjustment"
    solver = "scipy least_squares, analytic sparse Jacobian, Huber loss"
    loss = "huber"
    f_scale_px = 2.0
    fixed: tuple[str, ...] = ()
    jacobian = "sparse"
    # evaluations per stage; a mis-specified model (a pinhole on a fisheye, FOV
    # on a misaligned mirror) can crawl to the limit: stages record status 0
    max_nfev = 300

    def __init__(self, model: str | None = None, loss: str | None = None, f_scale_px: float | None = None,
                 fixed=None, values: dict | None = None, jacobian: str | None = None, max_nfev: int | None = None):
        if model is not None:
            self.model = model
        self.cls = MODELS.get(self.model)
        self.loss = loss or self.loss
        self.f_scale_px = float(f_scale_px or self.f_scale_px)
        self.fixed = tuple(self.fixed if fixed is None else fixed)
        self.values = dict(values or {})
        self.jacobian = jacobian or self.jacobian
        self.max_nfev = int(max_nfev or self.max_nfev)
        if self.jacobian not in SOLVER_BY_JACOBIAN:
            raise ValueError(f"{self.name}: jacobian must be one of {', '.join(SOLVER_BY_JACOBIAN)}, "
                             f"got {self.jacobian!r}")
        unknown = [n for n in (*self.fixed, *self.values) if n not in self.cls.param_names]
        if unknown:
            raise ValueError(f"{self.name}: {unknown} are not parameters of {self.model}: {self.cls.param_names}")

    # -- one least-squares stage -------------------------------------------------------
    def _solve(self, problem: ReprojectionProblem, loss: str, f_scale: float, stage: str, info: dict,
               max_nfev=None):
        """One stage with the solver that ``jacobian`` names (:data:`SOLVER_BY_JACOBIAN`)."""
        return solve(problem, SOLVER_BY_JACOBIAN[self.jacobian], stage, info, self.name, loss=loss,
                     f_scale_px=f_scale, max_nfev=max_nfev or self.max_nfev)

    def _ucm_stage(self, views, image_size, info):
        ucm = MODELS.get("ucm")
        params, poses, init_info = scan_focal(views, image_size)
        info.update(init_info)
        posed = sorted(poses)
        sub = [views[i] for i in posed]
        problem = ReprojectionProblem.from_views(ucm, sub, params, np.ones(5, bool), [poses[i] for i in posed],
                                                 relax_folds=True)
        x = self._solve(problem, "huber", _INIT_F_SCALE_PX, "ucm", info, _INIT_MAX_NFEV)
        params, pose_vecs = problem.unpack(x)
        poses = {i: pose_matrix(pv) for i, pv in zip(posed, pose_vecs)}
        if len(poses) < len(views):
            cal = Calibration(method=self.name, model="ucm", params=ucm.params_to_dict(params))
            for i, v in enumerate(views):
                if i not in poses:
                    try:
                        poses[i] = solve_pose(cal, v.object_points, v.image_points)
                    except CalibrationFailed:
                        pass
        return params, poses

    @staticmethod
    def _repose(cls, params, views, poses, info):
        """For a model that cannot see behind the camera: per view, the better of
        the UCM's pose and a linear pose from the model's own bearings.

        The UCM's poses are the true geometry, and models that see past 90
        degrees keep them (re-posing sent ``fov`` and ``kannala-brandt`` on a
        misaligned paraboloid to worse minima). A pinhole model started from
        them sees corners near 90 degrees off axis at huge pixel radii, or
        behind it, and cannot recover; posing the view with the model's
        bearings instead (OpenCV's pinhole start does the same with
        homographies) puts every corner in front of it. Score: mean
        reprojection error, capped at ``_REPOSE_CAP_PX`` per corner (outside
        the domain: the cap).
        """
        if cls.can_project_behind_camera:
            info["views_reposed"] = 0
            return poses

        def score(T, v):
            q, ok = cls.project(params, v.object_points @ T[:3, :3].T + T[:3, 3])
            e = np.where(ok, np.linalg.norm(q - v.image_points, axis=1), np.inf)
            return float(np.mean(np.minimum(e, _REPOSE_CAP_PX)))

        out, reposed = {}, 0
        for i, v in enumerate(views):
            candidates = [poses[i]] if i in poses else []
            bearings, ok = cls.unproject(params, v.image_points)
            if ok.sum() >= _MIN_POINTS_PER_VIEW:
                try:
                    candidates.append(pose_from_bearings(v.object_points[ok], bearings[ok]))
                except CalibrationFailed:
                    pass
            if candidates:
                scores = [score(T, v) for T in candidates]
                out[i] = candidates[int(np.argmin(scores))]
                reposed += int(i not in poses or np.argmin(scores) > 0)
        info["views_reposed"] = reposed
        return out

    def calibrate(self, observations: Observations) -> Calibration:
        t_start = time.perf_counter()
        views, skipped = self.usable_views(observations, _MIN_POINTS_PER_VIEW)
        info = {"loss": self.loss, "f_scale_px": self.f_scale_px, "fixed": list(self.fixed),
                "jacobian": self.jacobian, "views_dropped": list(skipped)}
        ucm_params, poses = self._ucm_stage(views, observations.image_size, info)
        info["ucm_params"] = MODELS.get("ucm").params_to_dict(ucm_params)

        cls = self.cls
        starts = cls.starts_from_ucm(*ucm_params) if self.model != "ucm" else [ucm_params.copy()]
        for params in starts:
            for name, value in self.values.items():
                params[cls.param_names.index(name)] = value
        params = starts[0]
        free = np.array([n not in self.fixed for n in cls.param_names])

        if self.model != "ucm":
            poses = self._repose(cls, params, views, poses, info)
        # corners the target model can project from these poses; views with too few are dropped
        keep, used = [], []
        for i, v in enumerate(views):
            if i not in poses:
                info["views_dropped"].append((v.view, "could not be posed by the UCM start"))
                continue
            ok = cls.project(params, v.object_points @ poses[i][:3, :3].T + poses[i][:3, 3])[1]
            if ok.sum() < _MIN_POINTS_PER_VIEW:
                info["views_dropped"].append((v.view, f"{int(ok.sum())} corners inside the {self.model} domain"))
                continue
            keep.append(ok)
            used.append(i)
        if len(used) < self.min_views:
            raise CalibrationFailed(f"{self.name}: {len(used)} views with corners inside the {self.model} "
                                    f"domain after the UCM start, need {self.min_views}", stage="initialisation")
        sub = [views[i] for i in used]
        info["corners_excluded"] = int(sum((~k).sum() for k in keep))
        P, q, idx = stack_views(sub, keep)
        start_poses = [poses[i] for i in used]
        best = None
        for k, params in enumerate(starts):
            tag = f" (start {k})" if len(starts) > 1 else ""
            if self.model != "ucm":
                problem = ReprojectionProblem(cls, P, q, idx, params, free, start_poses, optimise_poses=False,
                                              relax_folds=True)
                params, _ = problem.unpack(self._solve(problem, "linear", _INIT_F_SCALE_PX, "intrinsics" + tag,
                                                         info, _INIT_MAX_NFEV))
            problem = ReprojectionProblem(cls, P, q, idx, params, free, start_poses, relax_folds=True)
            x = self._solve(problem, self.loss, self.f_scale_px, "joint" + tag, info)
            if best is None or info["stages"][-1]["cost"] < best[0]["cost"]:
                best = (info["stages"][-1], problem, x)
        last, problem, x = best
        params, pose_vecs = problem.unpack(x)
        # corners past a fold at the solution are a result (a pinhole model on a
        # fisheye), not a failure: training_rmse counts them (corners_outside_domain)
        info.update(iterations=last["nfev"], nfev_total=sum(s["nfev"] for s in info["stages"]),
                    final_cost=last["cost"], seconds=time.perf_counter() - t_start)
        return self.result(observations, params, {v.view: pose_matrix(pv) for v, pv in zip(sub, pose_vecs)}, info)


# one registered method per model: (parameters kept at their start, evaluations per stage)
BA_MODELS = {
    "ucm": ((), 300), "eucm": ((), 300), "double-sphere": ((), 300), "kannala-brandt": ((), 300),
    "fov": ((), 300), "pinhole-radtan": ((), 300), "pinhole-rational": ((), 300), "splined": ((), 300),
    # Mei's xi-k1-f valley takes ~700 evaluations from the UCM start on exact points
    "mei": (("s",), 1000),
}


def _register(model: str, fixed: tuple[str, ...], max_nfev: int):
    fixed_note = f" ({', '.join(fixed)} fixed at 0)" if fixed else ""
    cls = type(f"BA_{model.replace('-', '_')}", (OmnibenchBA,), {
        "name": f"ba-{model}", "model": model, "fixed": fixed, "max_nfev": max_nfev,
        "description": f"omnibench-ba: UCM start, joint sparse least squares of the {model} model{fixed_note}",
        "__doc__": f"omnibench-ba with the {model} model.",
    })
    METHODS.add(cls.name, cls)
    return cls


for _model, (_fixed, _max_nfev) in BA_MODELS.items():
    _register(_model, _fixed, _max_nfev)

__all__ = ["OmnibenchBA", "BA_MODELS"]
