"""Refine a model and its views' poses on the reprojection error: one call for the papers' methods."""

from __future__ import annotations

from omnibench.errors import CalibrationFailed

from .problem import ReprojectionProblem
from .solvers import solve


def refine(model, views, params, free, poses, stage: str, info: dict, who: str, solver: str, extra=(),
           **settings):
    """Refine ``params`` (the ``free`` entries) and ``poses`` (4x4 each, one per view) with the named ``solver``.

    extra: further residual blocks (:class:`~omnibench.methods.lsq.problem.ExtraResiduals`);
    settings: see :class:`~omnibench.methods.lsq.solvers.Settings`. Returns
    ``(params (n,), [4x4 T_cam_target])``. Raises CalibrationFailed when the
    solver fails or corners leave the model's domain at the solution.
    """
    problem = ReprojectionProblem.from_views(model, views, params, free, poses, extra=extra)
    x = solve(problem, solver, stage, info, who, **settings)
    if not problem.valid(x).all():
        raise CalibrationFailed(f"{who}: {stage}: corners left the {model.name} domain at the solution")
    return problem.solution(x)


__all__ = ["refine"]
