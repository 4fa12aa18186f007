"""Named least-squares solvers; every caller pins one by name.

A paper's reproduction names the solver it was tuned with, so that the bundle
adjustment's solver can change without moving the papers' numbers:

==========================  ====================================================================
``schur-lm``                Levenberg-Marquardt with the poses eliminated by the Schur complement
                            (:func:`levenberg_marquardt_schur`); linear loss, no bounds.
``minpack-lm``              MINPACK's Levenberg-Marquardt on the dense Jacobian (QR steps);
                            linear loss, no bounds.
``trf-exact``               scipy's trust region reflective, exact (dense SVD) steps; loss, bounds.
``trf-lsmr``                the same with ``lsmr`` steps on the sparse Jacobian.
``trf-exact-whitened``,     the two above in whitened variables ``x = x0 + S y``
``trf-lsmr-whitened``       (:func:`whitening_preconditioner`): the bundle adjustment's.
``trf-fd-sparse``           trust region on a Jacobian by finite differences over the problem's
                            ``jac_sparsity`` (for residuals without an analytic Jacobian).
``minpack-lm-fd``           MINPACK's Levenberg-Marquardt on its own forward-difference Jacobian
                            (small problems without an analytic Jacobian); linear loss, no bounds.
==========================  ====================================================================

A problem has ``x0`` and ``residuals(x)``, and ``jacobian(x)`` (sparse) or
``jac_sparsity``; ``schur-lm`` and the whitened solvers need a
:class:`~omnibench.methods.lsq.problem.ReprojectionProblem`. Run one with
:func:`solve` (records the stage, raises CalibrationFailed) or :func:`run`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from omnibench.errors import CalibrationFailed

from .schur import levenberg_marquardt_schur

# lsmr's default tolerances (1e-6) make the trust-region steps so inexact that
# the solver crawls (hundreds of evaluations); at 1e-12 it converges in a few
_LSMR_OPTIONS = {"atol": 1e-12, "btol": 1e-12, "maxiter": 2000}


@dataclass
class Settings:
    """What a caller may ask of a solver: loss ``"linear"``, ``"huber"``, ...; ``f_scale_px`` the
    loss's scale (pixels, per residual component); ``max_nfev`` (None: the solver's default);
    ``bounds`` ``(lo, hi)`` over the unknowns; ``tol`` for ``xtol``, ``ftol`` and ``gtol``."""

    loss: str = "linear"
    f_scale_px: float = 1.0
    max_nfev: int | None = 200
    bounds: tuple | None = None
    tol: float = 1e-12


@dataclass
class FunctionProblem:
    """A problem given by its functions, for residuals other than the reprojection error.

    x0 ``(n,)``; residuals ``x -> (m,)``; jacobian ``x -> (m, n)`` (sparse or
    dense) or None; jac_sparsity ``(m, n)`` for ``trf-fd-sparse``.
    """

    x0: np.ndarray
    residuals: object
    jacobian: object = None
    jac_sparsity: object = None


@dataclass
class Solution:
    """A solver's result: ``x`` and its bookkeeping (``cost`` = 0.5 sum rho(r^2), px^2).

    fun, jac: the residuals and the last Jacobian in the solver's own
    variables, where scipy reports them (None for ``schur-lm``).
    """

    x: np.ndarray
    nfev: int
    njev: int
    cost: float
    status: int
    message: str
    fun: np.ndarray | None = None
    jac: object = None


def _from_scipy(res, x=None) -> Solution:
    return Solution(res.x if x is None else x, int(res.nfev), int(res.njev or 0), float(res.cost), int(res.status),
                    str(res.message), res.fun, res.jac)


class SolverChoiceError(ValueError):
    """A solver name that is not registered, or settings the named solver does not take (a caller's bug)."""


def _linear_unbounded(name: str, s: Settings):
    if s.loss != "linear" or s.bounds is not None:
        raise SolverChoiceError(f"solver {name!r} takes neither a robust loss nor bounds (asked: loss {s.loss!r}, "
                         f"bounds {'given' if s.bounds is not None else 'none'}); use 'trf-exact' or 'trf-lsmr'")


def _schur_lm(problem, s: Settings) -> Solution:
    _linear_unbounded("schur-lm", s)
    x, nfev, njev, status = levenberg_marquardt_schur(problem, max_iter=s.max_nfev or 200, tol=s.tol)
    r = problem.residuals(x)
    message = {1: "converged", 0: "iteration limit", -1: "damping diverged"}[status]
    return Solution(x, nfev, njev, 0.5 * float(r @ r), status, message)


def _minpack_lm(problem, s: Settings) -> Solution:
    _linear_unbounded("minpack-lm", s)
    res = least_squares(problem.residuals, problem.x0, jac=lambda x: problem.jacobian(x).toarray(), method="lm",
                        x_scale="jac", max_nfev=s.max_nfev, xtol=s.tol, ftol=s.tol, gtol=s.tol)
    return _from_scipy(res)


def _minpack_lm_fd(problem, s: Settings) -> Solution:
    _linear_unbounded("minpack-lm-fd", s)
    res = least_squares(problem.residuals, problem.x0, method="lm", x_scale="jac", max_nfev=s.max_nfev,
                        xtol=s.tol, ftol=s.tol, gtol=s.tol)
    return _from_scipy(res)


def _trf(fun, jac, x0, s: Settings, tr_solver: str, **extra):
    lo_hi = s.bounds if s.bounds is not None else (-np.inf, np.inf)
    if s.bounds is not None:
        x0 = np.clip(x0, *lo_hi)
    return least_squares(fun, x0, jac=jac, bounds=lo_hi, method="trf", loss=s.loss, f_scale=s.f_scale_px,
                         x_scale="jac", max_nfev=s.max_nfev, tr_solver=tr_solver, xtol=s.tol, ftol=s.tol,
                         gtol=s.tol, **extra)


def _trf_exact(problem, s: Settings) -> Solution:
    return _from_scipy(_trf(problem.residuals, lambda x: problem.jacobian(x).toarray(), problem.x0, s, "exact"))


def _trf_lsmr(problem, s: Settings) -> Solution:
    return _from_scipy(_trf(problem.residuals, problem.jacobian, problem.x0, s, "lsmr", tr_options=_LSMR_OPTIONS))


def _trf_fd_sparse(problem, s: Settings) -> Solution:
    # jac "2-point" over the sparsity pattern: scipy's Jacobian is then sparse, its steps lsmr's
    return _from_scipy(_trf(problem.residuals, "2-point", problem.x0, s, "lsmr", jac_sparsity=problem.jac_sparsity))


def _whitening(G):
    """``L^-T`` for each symmetric positive semi-definite ``G (B, k, k)``, regularised where singular."""
    k = G.shape[-1]
    scale = np.trace(G, axis1=-2, axis2=-1)[:, None, None] / k
    G = G + (1e-12 * np.where(scale > 0, scale, 1.0)) * np.eye(k)
    L = np.linalg.cholesky(G)
    return np.linalg.inv(np.swapaxes(L, -1, -2))


def whitening_preconditioner(problem, x, max_dense: int = 16):
    """Block-diagonal change of variables ``S`` (sparse ``(n, n)``) with ``J S`` whitened at ``x``.

    Each pose block, and the intrinsics block when it has at most
    ``max_dense`` columns, becomes ``L^-T`` with ``L L^T = J_b^T J_b``: the
    blocks of ``J S`` are orthonormal, so lsmr meets a well-conditioned system
    (intrinsics such as ``xi``, ``k1`` and ``f`` are strongly correlated;
    rotation and translation too). Larger intrinsics blocks (the splined
    model) get their column norms only.
    """
    J = problem.jacobian(x).tocsc()
    nf = problem.n_free
    J_i = J[:, :nf]
    if nf <= max_dense:
        blocks = [_whitening((J_i.T @ J_i).toarray()[None])[0]]
    else:
        norms = np.sqrt(np.asarray(J_i.multiply(J_i).sum(axis=0)).ravel())
        blocks = [np.diag(1.0 / np.where(norms > 0, norms, 1.0))]
    if problem.optimise_poses:
        G = (J[:, nf:].T @ J[:, nf:]).toarray()
        idx = np.arange(problem.n_views)[:, None] * 6 + np.arange(6)
        blocks += list(_whitening(G[idx[:, :, None], idx[:, None, :]]))
    return sp.block_diag(blocks, format="csr")


def _whitened(tr_solver: str):
    def run_whitened(problem, s: Settings) -> Solution:
        x0 = problem.x0
        S = whitening_preconditioner(problem, x0)

        def jac(y):
            J = problem.jacobian(x0 + S @ y) @ S
            return J if tr_solver == "lsmr" else J.toarray()

        options = {"tr_options": _LSMR_OPTIONS} if tr_solver == "lsmr" else {}
        res = _trf(lambda y: problem.residuals(x0 + S @ y), jac, np.zeros(len(x0)), s, tr_solver, **options)
        return _from_scipy(res, x0 + S @ res.x)

    return run_whitened


SOLVERS = {
    "schur-lm": _schur_lm,
    "minpack-lm": _minpack_lm,
    "minpack-lm-fd": _minpack_lm_fd,
    "trf-exact": _trf_exact,
    "trf-lsmr": _trf_lsmr,
    "trf-exact-whitened": _whitened("exact"),
    "trf-lsmr-whitened": _whitened("lsmr"),
    "trf-fd-sparse": _trf_fd_sparse,
}


def run(problem, solver: str, **settings) -> Solution:
    """Minimise ``problem`` with the named ``solver``; ``settings``: the fields of :class:`Settings`.

    Raises SolverChoiceError (a ValueError) for an unknown solver name
    (listing the valid ones) or settings the solver does not take; scipy's
    errors pass through.
    """
    if solver not in SOLVERS:
        raise SolverChoiceError(f"unknown least-squares solver {solver!r}; valid: {', '.join(SOLVERS)}")
    return SOLVERS[solver](problem, Settings(**settings))


def solve(problem, solver: str, stage: str, info: dict, who: str, **settings) -> np.ndarray:
    """:func:`run`, recorded as one stage in ``info["stages"]``; returns the solution vector.

    Raises CalibrationFailed (``who: stage: ...``) when the solver fails or
    the solution is not finite.
    """
    t0 = time.perf_counter()
    try:
        sol = run(problem, solver, **settings)
    except SolverChoiceError:
        raise
    except (ValueError, np.linalg.LinAlgError) as e:  # scipy's: e.g. residuals not finite at the start
        raise CalibrationFailed(f"{who}: {stage}: least_squares failed ({e})") from None
    if not np.all(np.isfinite(sol.x)):
        raise CalibrationFailed(f"{who}: {stage}: non-finite solution")
    info.setdefault("stages", []).append({
        "stage": stage, "solver": solver, "nfev": sol.nfev, "njev": sol.njev, "cost": sol.cost,
        "status": sol.status, "message": sol.message, "seconds": time.perf_counter() - t0})
    return sol.x


__all__ = ["SOLVERS", "FunctionProblem", "Settings", "Solution", "SolverChoiceError", "run", "solve",
           "whitening_preconditioner"]
