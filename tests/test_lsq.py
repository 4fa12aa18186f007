"""The least-squares room: SO(3) helpers, the reprojection problem's Jacobian, the named solvers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omnibench import conventions, so3
from omnibench.conventions import transform_points
from omnibench.methods.lsq import (OUT_OF_DOMAIN_PX, SOLVERS, FunctionProblem, ReprojectionProblem, SolverChoiceError,
                                   pose_matrix, pose_vector, run, solve)
from omnibench.methods.models import MODELS
from omnibench.methods.synthetic import board_points, spread_poses, synthetic_observations

SIZE = (1024, 768)
DS_PARAMS = np.array([250.0, 251.0, 515.0, 380.0, -0.2, 0.6])
UCM_PARAMS = np.array([280.0, 281.0, 515.0, 380.0, 0.94])


def rotation_vectors():
    """Random, tiny (Taylor branch), zero and near-180-degree rotation vectors ``(K, 3)``."""
    rng = np.random.default_rng(0)
    axis = rng.standard_normal((6, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angles = np.array([0.3, 1.7, 3.0, 1e-8, 2e-7, np.pi - 1e-8])
    return np.concatenate([axis * angles[:, None], rng.uniform(-2, 2, (5, 3)), np.zeros((1, 3))])


# -- SO(3) ------------------------------------------------------------------------------
def test_rotations_match_scipy():
    r = rotation_vectors()
    R, _ = so3.rotations(r)
    np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-14)
    for rv, Rk in zip(r, R):  # the single-vector form: the same rotation to the last bits
        np.testing.assert_allclose(so3.rotvec_to_matrix(rv), Rk, atol=1e-15)


def test_matrix_to_rotvec_inverts_and_matches_scipy():
    for r in rotation_vectors():
        R = Rotation.from_rotvec(r).as_matrix()
        back = so3.matrix_to_rotvec(R)
        # at 180 degrees r and -r are the same rotation
        np.testing.assert_allclose(Rotation.from_rotvec(back).as_matrix(), R, atol=1e-12)
        if np.linalg.norm(r) < np.pi - 1e-3:
            np.testing.assert_allclose(back, Rotation.from_matrix(R).as_rotvec(), atol=1e-12)


def test_right_jacobian_matches_finite_differences():
    # Exp(r + dr) = Exp(r) Exp(J_r dr): J_r's column k is Log(Exp(r)^T Exp(r + h e_k)) / h
    h = 1e-7
    for r in rotation_vectors()[:-1]:
        if np.linalg.norm(r) > 3.0:
            continue  # Log's branch cut at pi
        R, J_r = (a[0] for a in so3.rotations(r[None]))
        J_num = np.stack([so3.matrix_to_rotvec(R.T @ so3.rotvec_to_matrix(r + h * e)) / h for e in np.eye(3)], 1)
        np.testing.assert_allclose(J_r, J_num, atol=1e-6)


def test_skew_is_the_cross_product():
    rng = np.random.default_rng(1)
    v, w = rng.standard_normal((2, 4, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", so3.skew(v), w), np.cross(v, w), atol=1e-15)


def test_conventions_delegate_rodrigues_to_so3():
    assert conventions.rotvec_to_matrix is so3.rotvec_to_matrix
    assert conventions.matrix_to_rotvec is so3.matrix_to_rotvec


def test_pose_vector_round_trip():
    T = pose_matrix([0.3, -0.2, 2.5, 0.1, -0.05, 0.4])
    np.testing.assert_allclose(pose_matrix(pose_vector(T)), T, atol=1e-14)


# -- the problem's Jacobian --------------------------------------------------------------
def views_of(model: str, params, n_views: int, sigma_px: float = 0.0, angle_deg: float = 100.0):
    poses = spread_poses(3 * n_views, np.radians(angle_deg), 0.35, board_points().mean(axis=0), seed=1)
    obs, kept = synthetic_observations(model, params, poses, SIZE, sigma_px=sigma_px, seed=2)
    return obs.views[:n_views], [poses[k] for k in kept[:n_views]]


def perturbed(poses, scale: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [pose_matrix(pose_vector(T) + scale * rng.standard_normal(6) * [1, 1, 1, 0.1, 0.1, 0.1]) for T in poses]


class FocalRatio:
    """An extra block: ``w (fx / fy - ratio)``, one row that touches two intrinsics."""

    def __init__(self, ratio: float, weight: float = 100.0):
        self.ratio, self.weight = ratio, weight

    def residuals(self, params):
        return np.array([self.weight * (params[0] / params[1] - self.ratio)])

    def jacobian(self, params, free):
        d = np.zeros((1, len(params)))
        d[0, 0], d[0, 1] = self.weight / params[1], -self.weight * params[0] / params[1] ** 2
        return d[:, free]


def numeric_jacobian(problem, x, h=1e-6):
    cols = []
    for e in np.eye(len(x)):
        step = h * max(1.0, float(np.abs(x @ e)))
        cols.append((problem.residuals(x + step * e) - problem.residuals(x - step * e)) / (2 * step))
    return np.stack(cols, axis=1)


CASES = {
    "free mask": dict(free=[True, True, True, True, True, False]),
    "extra block": dict(free=[True, True, False, False, True, True], extra=(FocalRatio(0.99),)),
    "pose only": dict(free=[False] * 6),
    "intrinsics only": dict(free=[True] * 6, optimise_poses=False),
    "relaxed folds": dict(free=[True] * 6, relax_folds=True),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_problem_jacobian_matches_finite_differences(case):
    options = dict(CASES[case])
    free = np.array(options.pop("free"))
    views, poses = views_of("double-sphere", DS_PARAMS, 3)
    problem = ReprojectionProblem.from_views(MODELS.get("double-sphere"), views, DS_PARAMS * 1.01, free,
                                             perturbed(poses, 0.02), **options)
    x = problem.x0
    J = problem.jacobian(x)
    J_num = numeric_jacobian(problem, x)
    np.testing.assert_allclose(J.toarray(), J_num, atol=1e-5 * np.abs(J_num).max())
    n_rows = 2 * sum(len(v) for v in views) + sum(len(b.residuals(DS_PARAMS)) for b in options.get("extra", ()))
    assert J.shape == (n_rows, len(x))
    # each corner's rows touch the free intrinsics and, where free, its own view's pose only
    per_row = int(free.sum()) + (6 if options.get("optimise_poses", True) else 0)
    assert J[: 2 * sum(len(v) for v in views)].nnz == 2 * sum(len(v) for v in views) * per_row


def test_out_of_domain_corner_gets_the_constant_and_a_zero_row():
    views, poses = views_of("ucm", UCM_PARAMS, 2)
    T = poses[0].copy()
    problem = ReprojectionProblem.from_views(MODELS.get("ucm"), views[:1], UCM_PARAMS, np.ones(5, bool), [T])
    x = problem.x0
    x[5 + 3:] = [0.0, 0.0, -5.0]  # the board far behind the camera: every corner beyond the UCM's domain
    assert not problem.valid(x).any()
    np.testing.assert_array_equal(problem.residuals(x), OUT_OF_DOMAIN_PX)
    assert not problem.jacobian(x).toarray().any()


# -- the named solvers -------------------------------------------------------------------
def as_solver_input(problem, solver: str):
    """``trf-fd-sparse`` differentiates numerically over a sparsity pattern: give it the problem's."""
    if solver == "trf-fd-sparse":
        return FunctionProblem(problem.x0, problem.residuals, jac_sparsity=problem.jacobian(problem.x0) != 0)
    return problem


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_solver_recovers_the_synthetic_solution(solver):
    views, poses = views_of("ucm", UCM_PARAMS, 4)
    start = UCM_PARAMS * [1.03, 0.98, 1.01, 0.99, 0.95]
    problem = ReprojectionProblem.from_views(MODELS.get("ucm"), views, start, np.ones(5, bool), perturbed(poses, 0.02))
    sol = run(as_solver_input(problem, solver), solver, max_nfev=500)
    params, found = problem.solution(sol.x)
    np.testing.assert_allclose(params, UCM_PARAMS, rtol=1e-7)
    for T, T_true in zip(found, poses):
        np.testing.assert_allclose(T, T_true, atol=1e-7)
    assert sol.cost < 1e-12


def test_schur_lm_takes_extra_blocks_like_minpack():
    views, poses = views_of("double-sphere", DS_PARAMS, 4, sigma_px=0.5)
    free = np.ones(6, bool)

    def solved(solver):
        problem = ReprojectionProblem.from_views(MODELS.get("double-sphere"), views, DS_PARAMS * 1.01, free,
                                                 perturbed(poses, 0.01), extra=(FocalRatio(0.99),))
        return problem.unpack(run(problem, solver, max_nfev=500).x)[0]

    schur, minpack = solved("schur-lm"), solved("minpack-lm")
    np.testing.assert_allclose(schur, minpack, rtol=1e-6)  # a flat valley: xi, alpha and f trade
    assert abs(schur[0] / schur[1] - 0.99) < abs(DS_PARAMS[0] / DS_PARAMS[1] - 0.99)  # the block pulled


def test_unknown_solver_lists_the_valid_ones():
    views, poses = views_of("ucm", UCM_PARAMS, 2)
    problem = ReprojectionProblem.from_views(MODELS.get("ucm"), views, UCM_PARAMS, np.ones(5, bool), poses)
    with pytest.raises(SolverChoiceError) as e:
        solve(problem, "gauss-newton", "stage", {}, "test")
    for name in SOLVERS:
        assert name in str(e.value)


def test_solver_refuses_settings_it_does_not_take():
    views, poses = views_of("ucm", UCM_PARAMS, 2)
    problem = ReprojectionProblem.from_views(MODELS.get("ucm"), views, UCM_PARAMS, np.ones(5, bool), poses)
    for solver in ("schur-lm", "minpack-lm"):
        with pytest.raises(SolverChoiceError, match="trf-exact"):
            run(problem, solver, loss="huber")


def test_solve_records_the_stage():
    views, poses = views_of("ucm", UCM_PARAMS, 3)
    problem = ReprojectionProblem.from_views(MODELS.get("ucm"), views, UCM_PARAMS * 1.01, np.ones(5, bool), poses)
    info = {}
    solve(problem, "schur-lm", "joint", info, "test")
    (stage,) = info["stages"]
    assert stage["stage"] == "joint" and stage["solver"] == "schur-lm" and stage["status"] == 1
    assert stage["cost"] < 1e-12


def test_pose_only_solve_is_the_problem_with_intrinsics_fixed():
    views, poses = views_of("ucm", UCM_PARAMS, 1)
    p, q = views[0].object_points, views[0].image_points
    problem = ReprojectionProblem(MODELS.get("ucm"), p, q, np.zeros(len(p), int), UCM_PARAMS, np.zeros(5, bool),
                                  perturbed(poses, 0.05))
    sol = run(problem, "minpack-lm", max_nfev=None, tol=1e-15)
    params, (T,) = problem.solution(sol.x)
    np.testing.assert_array_equal(params, UCM_PARAMS)
    np.testing.assert_allclose(T, poses[0], atol=1e-9)
    q_hat, ok = MODELS.get("ucm").project(UCM_PARAMS, transform_points(T, p))
    assert ok.all() and np.abs(q_hat - q).max() < 1e-7
