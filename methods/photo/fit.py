"""Coarse-to-fine robust Levenberg-Marquardt of intrinsics, poses and photometric nuisances on images.

The unknowns: the model's free intrinsics and the shared ``(k, gamma)`` (:mod:`.image_model`), and per
view its pose and 5 nuisances. The normal equations have an arrow structure (each view's 11 unknowns
touch only its own pixels), so every step eliminates the views by their Schur complement and solves a
system of the shared unknowns only (Marquardt's damping; a step is kept when the cost drops; a level
ends when it drops by less than 1e-6 of itself, or after its ``max_iterations``).

Levels: each blurs the observed image by ``sigma_extra`` pixels (and the model by the same, in its
blur's variance) and samples every ``stride``-th pixel, widening the basin first; the last is the
image itself. :meth:`PhotometricFit.run` skips the coarse levels that blur by more than
:data:`LEVEL_RMSE_RATIO` times the start's corner RMSE (a good start needs no wide basin). Each level
fixes at its start:

- its pixels: those whose board point lies in the view's region (the convex hull of the view's
  observed corners on the board, dilated by a margin the method sets: where the target is known to be
  seen), not clipped by the sensor (:data:`SATURATED`, :data:`CRUSHED`), and at full resolution only
  those that see an edge (``|d tau / d q|`` above :data:`EDGE_MIN`) plus a sparse grid of the others
  (for gain and offset); then those whose residual exceeds :data:`OUTLIER_SCALES` times the level's
  scale leave it (an occluder, the mirror's rim, a hidden part of a partial view);
- each pixel's blur footprint on the board (``predict(footprint=...)``), so that the Jacobians are exact
  for the cost the level minimises.

The loss is Huber's at :data:`HUBER_K` times the level's scale (:func:`robust_scale`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from omnibench.so3 import rotvec_to_matrix

from .image_model import PIXEL_BOX_VAR, Board, N_NUISANCES, blur_variance, predict
from .texture import window_cells

#: per-pixel edge strength (shade per pixel) above which a full-resolution pixel is kept
EDGE_MIN = 0.01
#: at full resolution, pixels that see no edge are kept on this grid only
FLAT_STRIDE = 4
HUBER_K = 2.0
#: stored values at or beyond these (of 1) are clipped by the sensor: such pixels are left out
SATURATED, CRUSHED = 1.0 - 0.5 / 255.0, 0.5 / 255.0
#: a pixel whose residual at a level's start exceeds this many times the level's scale (RMS) leaves it
OUTLIER_SCALES = 4.0
#: a level blurring by more than this times the start's corner RMSE is skipped (its basin is not needed)
LEVEL_RMSE_RATIO = 4.0
#: the view's blur variance may go below 0 (a sharper pixel than the box's 1/12), to this
MIN_BLUR_VAR = 0.01 - PIXEL_BOX_VAR


def robust_scale(r) -> float:
    """The residuals' scale for the loss and the trimming: their RMS. (Their MAD is dominated by the many
    pixels that see no edge, whose noise is the sensor's alone: it would down-weight most edge pixels,
    which carry the geometry, and slow the iterations to a crawl.)"""
    return float(np.sqrt(np.mean(r * r)))


@dataclass
class Level:
    sigma_extra_px: float
    stride: int
    max_iterations: int


DEFAULT_LEVELS = (Level(3.0, 3, 10), Level(1.5, 2, 8), Level(0.0, 1, 25))


@dataclass
class ViewData:
    """One training view: its image (stored values in [0, 1]) and its region on the board."""

    view: int
    image: np.ndarray
    hull: np.ndarray          # (K, 2) convex hull of its corners on the board (target metres), ccw
    margin: float             # dilation of the hull (metres)
    levels: dict = field(default_factory=dict)   # sigma -> blurred image


@dataclass
class State:
    params: np.ndarray
    poses: list               # 4x4 per view
    nuis: np.ndarray          # (V, 5)
    glob: np.ndarray          # (2,)


def _inside(hull, margin, ab):
    """Board points ``ab (N, 2)`` within ``margin`` of the convex polygon ``hull`` (ccw), mitred."""
    d = np.roll(hull, -1, axis=0) - hull
    n = np.stack([d[:, 1], -d[:, 0]], -1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    off = np.einsum("kd,kd->k", n, hull)
    return np.all(ab @ n.T - off[None, :] <= margin, axis=1)


def _candidate_pixels(model, params, T, vd: ViewData, image_size, stride):
    """Pixels (on the level's grid) whose board point lies in the view's region."""
    import cv2

    W, H = image_size
    # the dilated region's boundary, densely, projected: its filled image bounds the candidates
    ring = np.concatenate([vd.hull, vd.hull[:1]])
    pts = []
    for p0, p1 in zip(ring[:-1], ring[1:]):
        s = np.linspace(0.0, 1.0, 40, endpoint=False)[:, None]
        pts.append(p0 + s * (p1 - p0))
    pts = np.concatenate(pts)
    c = pts.mean(axis=0)
    pts = c + (pts - c) * (1.0 + 1.5 * vd.margin / np.maximum(np.linalg.norm(pts - c, axis=1, keepdims=True), 1e-9))
    Xw = np.concatenate([pts, np.zeros((len(pts), 1))], 1) @ T[:3, :3].T + T[:3, 3]
    q, ok = model.project(params, Xw)
    mask = np.zeros((H, W), np.uint8)
    if ok.sum() >= 3:
        cv2.fillPoly(mask, [np.round(q[ok]).astype(np.int32)], 1)
        mask = cv2.dilate(mask, np.ones((7, 7), np.uint8))
    vv, uu = np.nonzero(mask)
    keep = (uu % stride == 0) & (vv % stride == 0)
    return np.stack([uu[keep], vv[keep]], -1).astype(float)


class PhotometricFit:
    """The fit of one calibration (see the module docstring); :meth:`run` does it."""

    def __init__(self, model, params, free, poses, views: list[ViewData], board: Board, image_size,
                 gamma: float = 2.2, fit_gamma: bool = True, fit_vignetting: bool = True,
                 levels=DEFAULT_LEVELS, extra=(), alternatives=()):
        self.model, self.board, self.image_size = model, board, tuple(image_size)
        # the boards a view may show (the first, and the appearance's alternatives: a chessboard with its
        # squares' colours swapped); each view takes the one its image fits best at the start
        self.boards = [board] + list(alternatives)
        self.view_board = [0] * len(views)
        self.free = np.asarray(free, dtype=bool)
        self.views = views
        self.levels = levels
        self.fit_glob = np.array([fit_vignetting, fit_gamma])
        # residual blocks of the intrinsics beside the images (the start's, e.g. a rim ring), each with its
        # scale in px: weighed as the images' robust scale over it (set per level)
        self.extra = list(extra)
        self._extra_w = [0.0] * len(self.extra)
        nv = len(views)
        self.state = State(np.asarray(params, float).copy(), [np.asarray(T, float).copy() for T in poses],
                           np.tile([0.25, 1.0, 0.0, 0.0, 0.0], (nv, 1)), np.array([0.0, float(gamma)]))
        self.info = {"levels": []}

    # -- evaluation ------------------------------------------------------------------------
    def _image(self, vd: ViewData, sigma):
        if sigma not in vd.levels:
            import cv2

            vd.levels[sigma] = (cv2.GaussianBlur(vd.image, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
                                if sigma > 0 else vd.image)
        return vd.levels[sigma]

    def _eval(self, st: State, i, q, obs, extra_var, K, jac, foot=None):
        P = predict(self.model, st.params, st.poses[i], st.nuis[i], st.glob, q, self.boards[self.view_board[i]],
                    self.image_size, extra_var, K, jac=jac, footprint=foot)
        r = np.where(P.valid, obs - P.value, 0.0)
        return P, r

    def _cost(self, st, pix, extra_var, K, c):
        total = 0.0
        for _, r in self._residuals(st, pix, extra_var, K):
            a = np.abs(r)
            total += float(np.sum(np.where(a <= c, 0.5 * r * r, c * (a - 0.5 * c))))
        return total + self._prior_cost(st)

    def _prior(self, params):
        """Rows beside the images (weighted) and their Jacobian over the free intrinsics: the extra blocks
        (the start's, a regularised model's priors)."""
        rows, jacs = [np.zeros(0)], [np.zeros((0, int(self.free.sum())))]
        for (block, _), w in zip(self.extra, self._extra_w):
            rows.append(w * np.asarray(block.residuals(params), dtype=float))
            jacs.append(w * np.asarray(block.jacobian(params, self.free), dtype=float))
        return np.concatenate(rows), np.concatenate(jacs)

    def _prior_cost(self, st):
        r, _ = self._prior(st.params)
        return 0.5 * float(r @ r)

    # -- one level ----------------------------------------------------------------------------
    def _level_pixels(self, lev: Level, extra_var):
        st = self.state
        pix = []
        for i, vd in enumerate(self.views):
            q = _candidate_pixels(self.model, st.params, st.poses[i], vd, self.image_size, lev.stride)
            P = predict(self.model, st.params, st.poses[i], st.nuis[i], st.glob, q, self.boards[self.view_board[i]],
                        self.image_size, extra_var, None, jac=False, edge=True)
            keep = P.valid & _inside(vd.hull, vd.margin, P.ab)
            if lev.stride == 1 and lev.sigma_extra_px == 0:
                flat = (q[:, 0] % FLAT_STRIDE == 0) & (q[:, 1] % FLAT_STRIDE == 0)
                keep &= (P.edge > EDGE_MIN) | flat
            # pixels the sensor clipped (saturated white, crushed black) tell only a bound: left out
            raw = vd.image[q[:, 1].astype(int), q[:, 0].astype(int)]
            keep &= (raw < SATURATED) & (raw > CRUSHED)
            q = q[keep]
            img = self._image(vd, lev.sigma_extra_px)
            obs = img[q[:, 1].astype(int), q[:, 0].astype(int)].astype(float)
            pix.append((q, obs, P.footprint[keep]))
        return pix

    def _init_photometry(self, pix, extra_var) -> bool:
        """Each view's board (of :attr:`boards`) and its gain and offset, from a linear fit of the
        linearised image on the predicted shade: the board with a positive gain and the smallest residual.
        Returns whether a view took another board than the first (its pixels are then chosen again)."""
        st = self.state
        moved = False
        for i, (q, obs, foot) in enumerate(pix):
            fits = []
            for k, board in enumerate(self.boards):
                P = predict(self.model, st.params, st.poses[i], st.nuis[i], st.glob, q, board, self.image_size,
                            extra_var, None, jac=False, footprint=foot)
                ok = P.valid
                if ok.sum() < 10:
                    continue
                lin = obs[ok] ** st.glob[1]
                A = np.stack([P.tau[ok], np.ones(ok.sum())], -1)
                (g, o), *_ = np.linalg.lstsq(A, lin, rcond=None)
                fits.append((g <= 0, float(np.sum((A @ [g, o] - lin) ** 2)), k, g, o))
            if fits:
                _, _, k, g, o = min(fits)
                st.nuis[i, 1], st.nuis[i, 4] = g, o
                moved |= k != self.view_board[i]
                self.view_board[i] = k
        self.info["boards"] = list(self.view_board)
        return moved

    def _residuals(self, st, pix, extra_var, K=None):
        """``[(Prediction, residuals)]`` per view of ``pix`` at ``st`` (no Jacobians)."""
        return [self._eval(st, i, q, obs, extra_var, K, jac=False, foot=foot) for i, (q, obs, foot) in enumerate(pix)]

    def _trim(self, st, pix, extra_var):
        """``(pix, trimmed, scale)``: ``pix`` without the pixels whose residual at ``st`` exceeds
        :data:`OUTLIER_SCALES` times the residuals' scale (:func:`robust_scale` over the valid pixels), how many
        left, and the scale of those kept; one evaluation serves both scales."""
        res = self._residuals(st, pix, extra_var)
        valid = [r[P.valid] for P, r in res]
        limit = OUTLIER_SCALES * (robust_scale(np.concatenate(valid) if valid else np.zeros(1)) + 1e-6)
        out, kept, n = [], [], 0
        for (q, obs, foot), (P, r) in zip(pix, res):
            keep = ~P.valid | (np.abs(r) <= limit)
            n += int((~keep).sum())
            out.append((q[keep], obs[keep], foot[keep]))
            kept.append(r[keep & P.valid])
        return out, n, robust_scale(np.concatenate(kept) if kept else np.zeros(1)) + 1e-6

    def _normal_equations(self, st, pix, extra_var, K, c):
        nf = int(self.free.sum()) + int(self.fit_glob.sum())
        nl = 6 + N_NUISANCES
        U = np.zeros((nf, nf))
        bg = np.zeros(nf)
        Vs, Ws, bls = [], [], []
        n_used = 0
        for i, (q, obs, foot) in enumerate(pix):
            P, r = self._eval(st, i, q, obs, extra_var, K, jac=True, foot=foot)
            a = np.abs(r)
            w = np.where(a <= c, 1.0, c / np.maximum(a, 1e-30)) * P.valid
            n_used += int(P.valid.sum())
            Jg = np.concatenate([P.J_int[:, self.free], P.J_glob[:, self.fit_glob]], axis=1)
            Jl = np.concatenate([P.J_pose, P.J_nuis], axis=1)
            Jgw, Jlw = Jg * w[:, None], Jl * w[:, None]
            U += Jg.T @ Jgw
            bg += Jgw.T @ r
            Vs.append(Jl.T @ Jlw)
            Ws.append(Jgw.T @ Jl)
            bls.append(Jlw.T @ r)
        rp, Jpf = self._prior(st.params)
        if len(rp):
            U[: Jpf.shape[1], : Jpf.shape[1]] += Jpf.T @ Jpf
            bg[: Jpf.shape[1]] -= Jpf.T @ rp
        return U, bg, Vs, Ws, bls, n_used

    @staticmethod
    def _solve(U, bg, Vs, Ws, bls, lam):
        S = U + lam * np.diag(np.maximum(np.diag(U), 1e-12))
        rhs = bg.copy()
        Vinv = []
        for V, W_, bl in zip(Vs, Ws, bls):
            Vd = V + lam * np.diag(np.maximum(np.diag(V), 1e-12))
            Vi = np.linalg.inv(Vd)
            Vinv.append(Vi)
            S -= W_ @ Vi @ W_.T
            rhs -= W_ @ Vi @ bl
        dg = np.linalg.solve(S, rhs)
        dls = [Vi @ (bl - W_.T @ dg) for Vi, W_, bl in zip(Vinv, Ws, bls)]
        return dg, dls

    def _apply(self, st: State, dg, dls) -> State:
        params = st.params.copy()
        nfi = int(self.free.sum())
        params[self.free] += dg[:nfi]
        glob = st.glob.copy()
        glob[self.fit_glob] += dg[nfi:]
        glob[0] = max(glob[0], -0.5)  # (1 + k rho^2) stays positive; k < 0 where noise says so
        glob[1] = float(np.clip(glob[1], 0.3, 5.0))
        poses, nuis = [], st.nuis.copy()
        for i, dl in enumerate(dls):
            Rd = rotvec_to_matrix(dl[:3])
            T = np.eye(4)
            T[:3, :3] = Rd @ st.poses[i][:3, :3]
            T[:3, 3] = Rd @ st.poses[i][:3, 3] + dl[3:6]
            poses.append(T)
            nuis[i] += dl[6:]
            nuis[i, 0] = float(np.clip(nuis[i, 0], MIN_BLUR_VAR, 100.0))
        return State(params, poses, nuis, glob)

    def run(self, start_rmse_px: float | None = None) -> State:
        """Fit; ``start_rmse_px`` (the start's corner RMSE) skips the levels far coarser than its error:
        those blurring by more than :data:`LEVEL_RMSE_RATIO` times it (the last level always runs)."""
        t0 = time.perf_counter()
        first = True
        levels = list(self.levels)
        if start_rmse_px is not None and np.isfinite(start_rmse_px):
            levels = [lev for lev in levels[:-1] if lev.sigma_extra_px <= LEVEL_RMSE_RATIO * start_rmse_px] + levels[-1:]
        for lev in levels:
            extra_var = lev.sigma_extra_px ** 2
            pix = self._level_pixels(lev, extra_var)
            if first:
                if self._init_photometry(pix, extra_var):
                    pix = self._level_pixels(lev, extra_var)
                first = False
            st = self.state
            # the robust scale at the level's start; pixels that see something else (an occluder, the mirror's
            # rim, a hidden part of a partial view) leave the level: residuals beyond OUTLIER_SCALES times it
            pix, trimmed, scale = self._trim(st, pix, extra_var)
            c = HUBER_K * scale
            self._extra_w = [scale / sigma for _, sigma in self.extra]
            K = self._window(st, pix, extra_var)
            cost = self._cost(st, pix, extra_var, K, c)
            lam, it, n_used = 1e-3, 0, 0
            rec = {"sigma_extra_px": lev.sigma_extra_px, "stride": lev.stride, "pixels": int(sum(len(q) for q, _, _ in pix)),
                   "window_cells": K, "robust_sigma": scale, "cost_start": cost, "trimmed": trimmed}
            while it < lev.max_iterations:
                U, bg, Vs, Ws, bls, n_used = self._normal_equations(st, pix, extra_var, K, c)
                it += 1
                improved = False
                for _ in range(6):
                    try:
                        dg, dls = self._solve(U, bg, Vs, Ws, bls, lam)
                    except np.linalg.LinAlgError:
                        lam *= 10
                        continue
                    cand = self._apply(st, dg, dls)
                    new = self._cost(cand, pix, extra_var, K, c)
                    if new < cost:
                        improved = True
                        rel = (cost - new) / max(cost, 1e-30)
                        st, cost, lam = cand, new, max(lam / 3.0, 1e-7)
                        break
                    lam *= 4.0
                if not improved or rel < 1e-6:
                    break
            self.state = st
            self._last = (pix, extra_var, K)
            rec.update(iterations=it, cost_end=cost, pixels_used=n_used)
            self.info["levels"].append(rec)
        self.info["seconds"] = time.perf_counter() - t0
        return self.state

    def _window(self, st, pix, extra_var):
        """The texture window (cells) for this level's blurs: the pixels' board-frame blur in cells."""
        du, dv = self.board.cell_size
        sig = [np.sqrt(blur_variance(st.nuis[i, 0], extra_var)) * np.max(foot / [du, dv], axis=1)
               for i, (q, obs, foot) in enumerate(pix) if len(q)]
        return window_cells(np.concatenate(sig) if sig else np.ones(1))

    def residual_rms(self):
        """RMS of the stored-value residuals (0-1 scale) over the last level's pixels, and their count."""
        pix, extra_var, K = self._last
        rs = [r[P.valid] for P, r in self._residuals(self.state, pix, extra_var, K)]
        r = np.concatenate(rs) if rs else np.zeros(0)
        return float(np.sqrt(np.mean(r * r))) if len(r) else float("nan"), int(len(r))
