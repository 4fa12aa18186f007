"""Conics in the image: ``A x^2 + B xy + C y^2 + D x + E y + F = 0``, as ``k = (A, B, C, D, E, F)``.

Pixels in OpenCV's convention. Used by the rim-ring detector
(:mod:`omnibench.detect.rim_ring`): the image of a circle is a conic.
"""

from __future__ import annotations

import numpy as np


def fit_conic(p: np.ndarray) -> np.ndarray:
    """Conic ``k (6,)`` through points ``p (N, 2)``, N >= 5, pixels.

    Algebraic least squares on coordinates centred and scaled (Hartley), by
    SVD, then mapped back to pixel coordinates. ``k`` has unit norm in the
    scaled coordinates (its overall scale is arbitrary).
    """
    m, s = p.mean(axis=0), p.std()
    x, y = ((p - m) / s).T
    _, _, Vt = np.linalg.svd(np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], 1), full_matrices=False)
    A, B, C, D, E, F = Vt[-1]
    # back to pixel coordinates: x' = (u - mx) / s
    mx, my = m
    A2, B2, C2 = A / s**2, B / s**2, C / s**2
    D2 = D / s - 2 * A2 * mx - B2 * my
    E2 = E / s - 2 * C2 * my - B2 * mx
    F2 = F + A2 * mx**2 + B2 * mx * my + C2 * my**2 - D / s * mx - E / s * my
    return np.array([A2, B2, C2, D2, E2, F2])


def conic_residual(k: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Signed distance ``(N,)`` in pixels of ``p (N, 2)`` from conic ``k``, to first order.

    The algebraic value over its gradient's norm: exact near the curve,
    its sign tells the two sides apart.
    """
    A, B, C, D, E, F = k
    x, y = p[:, 0], p[:, 1]
    val = A * x * x + B * x * y + C * y * y + D * x + E * y + F
    gx, gy = 2 * A * x + B * y + D, B * x + 2 * C * y + E
    return val / np.maximum(np.hypot(gx, gy), 1e-300)


def conic_line_crossing(k: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
    """Where the line ``origin + t direction`` (``(2,)`` each, pixels) meets conic ``k``, or None.

    Of the two crossings, the one nearest ``origin`` (smallest ``|t|``);
    None when the line misses the conic or the conic is degenerate along it.
    """
    A, B, C, D, E, F = k
    mu, dvec = origin, direction
    # the conic along the line: qa t^2 + qb t + qc = 0
    qa = A * dvec[0] ** 2 + B * dvec[0] * dvec[1] + C * dvec[1] ** 2
    qb = 2 * A * mu[0] * dvec[0] + B * (mu[0] * dvec[1] + mu[1] * dvec[0]) + 2 * C * mu[1] * dvec[1] \
        + D * dvec[0] + E * dvec[1]
    qc = A * mu[0] ** 2 + B * mu[0] * mu[1] + C * mu[1] ** 2 + D * mu[0] + E * mu[1] + F
    disc = qb * qb - 4 * qa * qc
    if disc < 0 or qa == 0:
        return None
    ts = np.array([(-qb + np.sqrt(disc)) / (2 * qa), (-qb - np.sqrt(disc)) / (2 * qa)])
    return mu + ts[np.argmin(np.abs(ts))] * dvec
