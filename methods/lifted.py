"""Lifted coordinates: the second-order Veronese map and lifted linear maps.

Gasparini, Sturm and Barreto 2009, section 2 (after Sturm and Barreto 2008).
For ``q`` in ``P^n`` the lifting is the symmetric vectorisation of ``q q^T``,
the lower triangle row by row::

    v_sym(U) = (U_11, U_21, U_22, U_31, U_32, U_33, ...)
    q_hat = v_sym(q q^T) = (q1^2, q1 q2, q2^2, q1 q3, q2 q3, q3^2)   (n = 2)

A linear map ``r = A q`` (``A`` m x n, any shape) lifts to ``A_hat`` with
``r_hat = A_hat q_hat``: the matrix of ``U -> A U A^T`` on symmetric ``U``
in ``v_sym`` coordinates (``D^-1 S (A kron A) S^T`` in the paper). Lifting is
multiplicative, ``(A B)_hat = A_hat B_hat``, and ``(A^-1)_hat = A_hat^-1``.

The bilinear form of two symmetric matrices is ``sum U_ij W_ij =
v_sym(U)^T D v_sym(W)`` with ``D`` = 1 on the diagonal entries and 2 on the
others (:func:`pair_weights`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from omnibench.so3 import skew


@lru_cache(maxsize=None)
def sym_pairs(n: int) -> tuple[tuple[int, int], ...]:
    """Index pairs ``(i, j)``, ``i >= j``, of ``v_sym`` for ``n x n`` matrices, in order."""
    return tuple((i, j) for i in range(n) for j in range(i + 1))


def v_sym(U: np.ndarray) -> np.ndarray:
    """``v_sym`` of symmetric matrices ``(..., n, n)`` -> ``(..., n (n + 1) / 2)``."""
    n = U.shape[-1]
    i, j = np.array(sym_pairs(n)).T
    return U[..., i, j]


def un_v_sym(v: np.ndarray, n: int) -> np.ndarray:
    """The symmetric matrices ``(..., n, n)`` whose ``v_sym`` is ``v``."""
    i, j = np.array(sym_pairs(n)).T
    U = np.zeros(v.shape[:-1] + (n, n))
    U[..., i, j] = v
    U[..., j, i] = v
    return U


def pair_weights(n: int) -> np.ndarray:
    """``D``: 1 for the diagonal entries of ``v_sym``, 2 for the off-diagonal ones."""
    return np.array([1.0 if i == j else 2.0 for i, j in sym_pairs(n)])


def lift_points(q: np.ndarray) -> np.ndarray:
    """``q_hat = v_sym(q q^T)`` of points ``(..., n)`` -> ``(..., n (n + 1) / 2)``."""
    i, j = np.array(sym_pairs(q.shape[-1])).T
    return q[..., i] * q[..., j]


def lift_matrix(A: np.ndarray) -> np.ndarray:
    """``A_hat`` of matrices ``A (..., m, n)`` -> ``(..., m (m + 1) / 2, n (n + 1) / 2)``."""
    m, n = A.shape[-2:]
    pm, pn = np.array(sym_pairs(m)), np.array(sym_pairs(n))
    # column (k, l) of A_hat is v_sym(A E_kl A^T), E_kl with ones at (k, l) and (l, k):
    # entry (i, j) = A_ik A_jl + A_il A_jk (halved on the diagonal k = l)
    i, j = pm[:, 0], pm[:, 1]
    k, l = pn[:, 0], pn[:, 1]
    Aik = A[..., i[:, None], k[None, :]]
    Ajl = A[..., j[:, None], l[None, :]]
    Ail = A[..., i[:, None], l[None, :]]
    Ajk = A[..., j[:, None], k[None, :]]
    out = Aik * Ajl + Ail * Ajk
    return out * np.where(k == l, 0.5, 1.0)


def quadratic_form_coeffs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Coefficients over ``x_hat`` of ``(a . x)(b . x)``: ``c`` with ``c . x_hat = (a . x)(b . x)``."""
    pairs = np.array(sym_pairs(a.shape[-1]))
    i, j = pairs[:, 0], pairs[:, 1]
    c = a[..., i] * b[..., j] + a[..., j] * b[..., i]
    return c * np.where(i == j, 0.5, 1.0)


def form_matrix(c: np.ndarray, n: int) -> np.ndarray:
    """The symmetric ``S (..., n, n)`` with ``x^T S x = c . x_hat`` (off-diagonal entries halved)."""
    return un_v_sym(c / pair_weights(n), n)


def factor_sphere_rows(N: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    """``(G (3, n), xi^2)`` from ``N ~ X_xi lift(G)`` (``N`` 6 x ``n_hat``; ``G`` up to scale and sign).

    The sphere model's lifted projection after ``K_hat^-1``: ``N = K_hat^-1
    H_cata`` for a plane (Gasparini et al. 2009, ``n = 3``, ``G = [r1 r2 t]``)
    or ``K_hat^-1 P_cata`` for 3D points (Puig et al. 2011, ``n = 4``, ``G =
    [R t]``). Rows in ``v_sym`` order (0,0) (1,0) (1,1) (2,0) (2,1) (2,2); the
    first five are the quadratic forms ``(g_i . x)(g_k . x)`` of the rows of
    ``G``: ``g0`` and ``g1`` are the rank-one factors of rows (0,0) and (1,1)
    (their relative sign from row (1,0)), ``g2`` is linear in rows (2,0) and
    (2,1); the last row, ``(g2 . x)^2 - xi^2 |G x|^2``, then gives ``xi^2``
    by least squares.
    """
    e0, W0 = np.linalg.eigh(form_matrix(N[0], n))
    i0 = int(np.argmax(np.abs(e0)))
    sign = np.sign(e0[i0])
    g0 = np.sqrt(abs(e0[i0])) * W0[:, i0]
    e1, W1 = np.linalg.eigh(form_matrix(N[2], n))
    i1 = int(np.argmax(np.abs(e1)))
    g1 = np.sqrt(abs(e1[i1])) * W1[:, i1]
    if sign * N[1] @ quadratic_form_coeffs(g1, g0) < 0:
        g1 = -g1
    eye = np.eye(n)
    B = np.concatenate([np.stack([quadratic_form_coeffs(eye[j], g0) for j in range(n)], axis=1),
                        np.stack([quadratic_form_coeffs(eye[j], g1) for j in range(n)], axis=1)])
    g2 = np.linalg.lstsq(sign * B, np.concatenate([N[3], N[4]]), rcond=None)[0]
    P22 = sign * quadratic_form_coeffs(g2, g2)
    total = P22 + sign * (quadratic_form_coeffs(g0, g0) + quadratic_form_coeffs(g1, g1))
    xi2 = -float((N[5] - P22) @ total / (total @ total))
    return np.stack([g0, g1, g2]), xi2


def hartley_normaliser(points: np.ndarray) -> np.ndarray:
    """Similarity ``(d + 1, d + 1)`` of points ``(N, d)``: centroid to the origin, RMS distance sqrt(d)."""
    d = points.shape[1]
    c = points.mean(axis=0)
    rms = np.sqrt(np.mean(np.sum((points - c) ** 2, axis=1)))
    s = np.sqrt(d) / rms if rms > 0 else 1.0
    M = np.eye(d + 1)
    M[:d, :d] *= s
    M[:d, d] = -s * c
    return M


def homogeneous(x: np.ndarray) -> np.ndarray:
    """``(N, d)`` points to ``(N, d + 1)`` with a last coordinate 1."""
    return np.concatenate([x, np.ones((len(x), 1))], axis=1)


def lifted_dlt(points: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, float]:
    """The lifted catadioptric projection ``(6, n_hat)`` from target points ``(N, d)`` and pixels ``q (N, 2)``.

    ``d = 2``: board coordinates, Gasparini et al.'s 6 x 6 ``H_cata``; ``d = 3``:
    3D points, Puig et al.'s 6 x 10 ``P_cata``. Each image point generates its
    pair's dual conic ``Omega``, so ``lift([q]x) M p_hat = 0`` (6 equations of
    rank 3 per point); both point sets are normalised first (Hartley) and the
    lifting carries it back: ``M = N_hat^-1 M_n T_hat``. Returns ``(M, ratio)``:
    unit Frobenius norm, sign arbitrary; ``ratio`` is the smallest singular value
    of the DLT over the second smallest (0 on exact data; near 1 where the
    solution is not unique).
    """
    T, Nq = hartley_normaliser(points), hartley_normaliser(q)
    x = homogeneous(points) @ T.T
    qh = homogeneous(q) @ Nq.T
    L = lift_matrix(skew(qh))  # (N, 6, 6), rank 3 each
    Xh = lift_points(x)
    A = np.einsum("nra,nb->nrab", L, Xh).reshape(-1, 6 * Xh.shape[1])
    # the null vector from the normal matrix: LAPACK's SVD of the tall A is 100x slower where
    # BLAS threads compete for cores; squaring the condition costs about 1e-6 relative on exact
    # data, which the refinements remove
    e, W = np.linalg.eigh(A.T @ A)
    M = lift_matrix(np.linalg.inv(Nq)) @ W[:, 0].reshape(6, Xh.shape[1]) @ lift_matrix(T)
    return M / np.linalg.norm(M), float(np.sqrt(max(e[0], 0.0) / e[1]))


__all__ = ["sym_pairs", "v_sym", "un_v_sym", "pair_weights", "lift_points", "lift_matrix",
           "quadratic_form_coeffs", "form_matrix", "factor_sphere_rows", "hartley_normaliser", "homogeneous",
           "lifted_dlt"]
