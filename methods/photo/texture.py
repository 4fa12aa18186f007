"""A board of constant-shade cells seen through a separable Gaussian blur, with its derivatives.

The image of the printed board at a pixel is the pattern blurred by the
pixel's footprint and the lens's point-spread function (a Gaussian of
``sigma`` pixels), mapped onto the board by the local affine map ``A`` (board
metres per pixel). Its board-frame covariance ``s A A^T`` is kept along the
board's axes only (variances ``sx^2``, ``sy^2``): exact for every edge of a
board whose edges all run along its axes (the marginal across an edge is
what it sees), an approximation only where two edges meet, where it moves no
symmetric junction. With cell edges ``x_i`` and ``Phi`` the normal CDF, the
blurred shade at ``(a, b)`` is ``sum_ij cells[j, i] wx_i wy_j`` with
``wx_i = Phi((x_{i+1} - a) / sx) - Phi((x_i - a) / sx)`` (and ``wy`` alike):
exact for the Gaussian, analytic in ``a, b, sx, sy``.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from omnibench.appearance import cell_size

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)
#: the window covers the blur out to this many standard deviations on each side (the coverage test
#: asks tails below 1e-4, 3.7 sigmas)
WINDOW_SIGMAS = 4.0


def window_cells(sigma_cells: np.ndarray, cap: int = 24) -> int:
    """The window width (cells per axis) for blurs of ``sigma_cells`` (a cell's side as unit): enough
    for the 98th percentile, at most ``cap`` (pixels needing more are left out by :func:`blurred`)."""
    s = float(np.percentile(sigma_cells, 98)) if np.size(sigma_cells) else 1.0
    return int(min(cap, 2 * np.ceil(WINDOW_SIGMAS * s) + 2))


def _weights(x, s, edge0, du, n_cells, K):
    """Cell indices ``(N, K)`` along one axis, their weights ``(N, K)`` and the weights' derivatives
    over the position and over ``s``; ``covered (N,)``: the window holds the blur and stays on the board."""
    t = (x - edge0) / du
    first = np.floor(t).astype(np.int64) - (K - 1) // 2
    idx = first[:, None] + np.arange(K)[None, :]
    # the K + 1 cell edges of the window, in blur units: each weight is a difference of neighbours
    e = (edge0 + (first[:, None] + np.arange(K + 1)[None, :]) * du - x[:, None]) / s[:, None]
    c = ndtr(e)
    p = np.exp(-0.5 * e * e) * _INV_SQRT_2PI
    pe = p * e
    w = c[:, 1:] - c[:, :-1]
    d_w_d_x = -(p[:, 1:] - p[:, :-1]) / s[:, None]
    d_w_d_s = -(pe[:, 1:] - pe[:, :-1]) / s[:, None]
    # the window must hold the blur (tails beyond it below 1e-4), and cells off the printed board weigh
    # no more than that
    tail = c[:, 0] + (1.0 - c[:, -1])
    off = (idx < 0) | (idx >= n_cells)
    covered = (tail < 1e-4) & (np.sum(np.where(off, w, 0.0), axis=1) < 1e-4)
    return np.clip(idx, 0, n_cells - 1), w, d_w_d_x, d_w_d_s, covered


def blurred(cells: np.ndarray, extent, a, b, sx, sy, K: int, derivatives: bool = True):
    """The blurred shade at board points ``(a, b)`` (metres) under standard deviations ``(sx, sy)``.

    Returns ``(value (N,), d_value (N, 4) over (a, b, sx, sy) or None, covered (N,))``; ``covered``
    false where the window of ``K`` cells cannot hold the blur or leaves the board (the value is then
    unusable).
    """
    x0, _, y0, _ = extent
    H, W = cells.shape
    du, dv = cell_size(cells, extent)
    ix, wx, wx_a, wx_s, cov_x = _weights(np.asarray(a, float), np.asarray(sx, float), x0, du, W, K)
    iy, wy, wy_b, wy_s, cov_y = _weights(np.asarray(b, float), np.asarray(sy, float), y0, dv, H, K)
    P = cells[iy[:, :, None], ix[:, None, :]]  # (N, K rows, K cols)
    if not derivatives:
        value = np.einsum("nj,nj->n", wy, np.matmul(P, wx[:, :, None])[:, :, 0])
        return value, None, cov_x & cov_y
    Pw = np.matmul(P, np.stack([wx, wx_a, wx_s], -1))  # (N, K rows, 3): the rows against wx and its derivatives
    Pwx = Pw[:, :, 0]
    d = np.empty((len(a), 4))
    value = np.einsum("nj,nj->n", wy, Pwx)
    d[:, 0] = np.einsum("nj,nj->n", wy, Pw[:, :, 1])
    d[:, 1] = np.einsum("nj,nj->n", wy_b, Pwx)
    d[:, 2] = np.einsum("nj,nj->n", wy, Pw[:, :, 2])
    d[:, 3] = np.einsum("nj,nj->n", wy_s, Pwx)
    return value, d, cov_x & cov_y
