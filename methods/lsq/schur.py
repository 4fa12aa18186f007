"""Levenberg-Marquardt with the poses eliminated by the Schur complement (the ``schur-lm`` solver).

The normal equations ``[U W; W^T V] [d_i; d_p] = -[g_i; g_p]`` of a
:class:`~omnibench.methods.lsq.problem.ReprojectionProblem` have a
block-diagonal ``V`` (6 x 6 per view), so each step solves only an
``n_free x n_free`` system: the cost of a step grows with the corners, not
with the square of the views (MINPACK's dense QR does), and the step is
exact, so that the strongly correlated intrinsics converge in a few steps.
The problem's extra rows (priors, a rim ring) touch the intrinsics only and
add to ``U`` and ``g_i``.
"""

from __future__ import annotations

import numpy as np


def _normal_equations(problem, x, r, starts):
    """``(U, g_i, V (V, 6, 6), W (V, n_free, 6), g_p (V, 6))`` of ``J^T J`` and ``J^T r`` at ``x``."""
    J_i, J_p = problem.corner_blocks(x)
    n_rows = 2 * len(J_i)
    rr, r_extra = r[:n_rows].reshape(-1, 2), r[n_rows:]
    J_extra = problem.extra_jacobian(x)
    U = np.einsum("nka,nkb->ab", J_i, J_i) + J_extra.T @ J_extra
    g_i = np.einsum("nka,nk->a", J_i, rr) + J_extra.T @ r_extra
    V = np.add.reduceat(np.einsum("nka,nkb->nab", J_p, J_p), starts)
    W = np.add.reduceat(np.einsum("nka,nkb->nab", J_i, J_p), starts)
    g_p = np.add.reduceat(np.einsum("nka,nk->na", J_p, rr), starts)
    return U, g_i, V, W, g_p


def _damped_step(U, g_i, V, W, g_p, lam):
    """``(d_i, d_p (V, 6))`` of the system damped by ``lam`` times Marquardt's diagonal scaling.

    Raises LinAlgError where the damped system is singular.
    """
    dU = np.maximum(np.diag(U), 1e-30)
    dV = np.maximum(np.diagonal(V, axis1=1, axis2=2), 1e-30)
    Vinv = np.linalg.inv(V + lam * dV[:, :, None] * np.eye(6))
    WVi = W @ Vinv  # (V, nf, 6)
    S = U + lam * np.diag(dU) - np.einsum("vak,vbk->ab", WVi, W)
    b = -g_i + np.einsum("vak,vk->a", WVi, g_p)
    d_i = np.linalg.solve(S, b) if len(U) else np.zeros(0)
    d_p = -np.einsum("vkl,vl->vk", Vinv, g_p + np.einsum("vak,a->vk", W, d_i))
    return d_i, d_p


def _predicted_decrease(U, g_i, V, W, g_p, d_i, d_p):
    """Cost decrease the Gauss-Newton model predicts for the step ``(d_i, d_p)``."""
    linear = -(d_i @ g_i + d_p.ravel() @ g_p.ravel())
    quadratic = d_i @ U @ d_i + 2.0 * np.einsum("a,vak,vk->", d_i, W, d_p) + np.einsum("vk,vkl,vl->", d_p, V, d_p)
    return linear - 0.5 * quadratic


def _view_starts(problem):
    view = problem.view
    starts = np.flatnonzero(np.r_[True, np.diff(view) != 0])
    if not problem.optimise_poses:
        raise ValueError("schur-lm eliminates the poses: the problem must optimise them")
    if len(starts) != problem.n_views or np.any(view[starts] != np.arange(problem.n_views)):
        raise ValueError("corners must be grouped by view, in order")
    return starts


def levenberg_marquardt_schur(problem, max_iter: int = 200, tol: float = 1e-12):
    """Levenberg-Marquardt on ``problem``; see the module docstring.

    Marquardt's scaling (the diagonal of ``J^T J``) and Nielsen's damping
    update. Returns ``(x, n_evaluations, n_jacobians, status)``; status 1:
    converged (gradient, relative cost decrease or step below ``tol``), 0:
    ``max_iter`` reached, -1: the damping diverged.
    """
    starts = _view_starts(problem)
    x = problem.x0.copy()
    r = problem.residuals(x)
    cost = 0.5 * float(r @ r)
    lam, nu, n_f, n_j = 1e-4, 2.0, 1, 0
    for _ in range(max_iter):
        U, g_i, V, W, g_p = _normal_equations(problem, x, r, starts)
        n_j += 1
        if max(np.abs(g_i).max(initial=0.0), np.abs(g_p).max()) <= tol * max(cost, 1e-300):
            return x, n_f, n_j, 1
        while True:
            try:
                d_i, d_p = _damped_step(U, g_i, V, W, g_p, lam)
            except np.linalg.LinAlgError:
                lam, nu = lam * nu, nu * 2.0
                if lam > 1e16:
                    return x, n_f, n_j, -1
                continue
            step = np.concatenate([d_i, d_p.ravel()])
            r_new = problem.residuals(x + step)
            n_f += 1
            cost_new = 0.5 * float(r_new @ r_new)
            small = np.linalg.norm(step) <= tol * (np.linalg.norm(x) + tol)
            if cost_new < cost:
                pred = _predicted_decrease(U, g_i, V, W, g_p, d_i, d_p)
                rho = (cost - cost_new) / pred if pred > 0 else 0.0
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                done = small or (cost - cost_new) <= tol * cost
                x, r, cost = x + step, r_new, cost_new
                if done:
                    return x, n_f, n_j, 1
                break
            lam, nu = lam * nu, nu * 2.0
            if lam > 1e16 or small:
                return x, n_f, n_j, 1
    return x, n_f, n_j, 0


__all__ = ["levenberg_marquardt_schur"]
