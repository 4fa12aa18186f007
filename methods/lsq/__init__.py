"""The least-squares room: one reprojection problem, named solvers, the pose-only solve's engine.

- :mod:`.problem`: :class:`ReprojectionProblem` (free mask over the
  intrinsics, optional poses, the model's priors, extra residual blocks) and
  :data:`OUT_OF_DOMAIN_PX`, the residual of a corner outside the model's domain;
- :mod:`.solvers`: the registry of named solvers (``schur-lm``,
  ``minpack-lm``, ``trf-lsmr-whitened``, ...); every caller pins one by name;
- :mod:`.schur`: the Schur-complement Levenberg-Marquardt;
- :mod:`.fit`: :func:`refine`, a problem built from views, solved and checked.

Rotations (rotation vectors, right Jacobians) are in :mod:`omnibench.so3`.

How to add a solver: write ``_name(problem, settings) -> Solution`` in
``solvers.py``, add it to ``SOLVERS`` and to the table in that module's
docstring; ``tests/test_lsq.py`` then runs it on its synthetic problem.
"""

from .fit import refine
from .problem import (OUT_OF_DOMAIN_PX, ExtraResiduals, ModelPriors, ReprojectionProblem, pose_matrix, pose_vector,
                      stack_views)
from .solvers import SOLVERS, FunctionProblem, SolverChoiceError, run, solve

__all__ = ["OUT_OF_DOMAIN_PX", "SOLVERS", "ExtraResiduals", "FunctionProblem", "ModelPriors", "ReprojectionProblem",
           "SolverChoiceError", "pose_matrix", "pose_vector", "refine", "run", "solve", "stack_views"]
