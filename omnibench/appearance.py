"""A target's printed appearance, as a method may know it: cells of constant shade on the board.

Inverse-rendering calibration (``photometric-<model>``) compares images with
the target rendered under a calibration, so it needs what the target looks
like, not only where its points are: for a board whose printed edges all run
along its x and y axes (chessboard, AprilGrid, ChArUco) that is a grid of
cells of constant shade. :func:`target_appearance` gives it from a dataset's
``target`` block (the same pattern the renderer prints, at the coarsest
resolution that keeps every printed edge on a cell boundary); a real set's
chessboard is described by the same block (inner corners, square size; its
white border beyond the outer squares is assumed, and a method should only
trust the region its corners span).

Cell convention: ``cells[r, c]`` is the shade (0 black, 1 white) of the
target-frame rectangle ``a in [x0 + c du, x0 + (c + 1) du]``, ``b in [y0 + r
dv, y0 + (r + 1) dv]`` (metres, z = 0), ``du = (x1 - x0) / W``, ``dv = (y1 -
y0) / H``; beyond ``extent`` the appearance is unknown.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

#: the renderer's radiance of the printed black and white (renderers/targets.py defaults)
_BLACK, _WHITE = 0.05, 0.9


@dataclass(frozen=True)
class TargetAppearance:
    """The printed board: ``cells (H, W)`` in [0, 1] and their ``extent (x0, x1, y0, y1)`` (metres)."""

    kind: str
    cells: np.ndarray
    extent: tuple[float, float, float, float]
    #: other cells the same print may show given the same points: a chessboard's with its squares' colours
    #: swapped (its corners' order does not say which colour the first square has, and a toolbox may number
    #: another view from another corner); a method chooses per view by fit
    alternatives: tuple = ()

    @property
    def cell_size(self) -> tuple[float, float]:
        """``(du, dv)``: a cell's side along target x and y (metres)."""
        x0, x1, y0, y1 = self.extent
        H, W = self.cells.shape
        return (x1 - x0) / W, (y1 - y0) / H


def target_appearance(target: dict) -> TargetAppearance | None:
    """The appearance of a dataset's ``target`` block, or None for targets that are not one board of
    axis-aligned cells (circle grids, the corner cube) or whose block cannot be read."""
    from omnibench.errors import ConfigError
    from omnibench.renderers.targets import load_target

    spec = {k: v for k, v in dict(target).items() if k != "points"}
    kind = spec.get("kind", "chessboard")
    if kind not in ("chessboard", "aprilgrid", "charuco"):
        return None
    try:
        board = load_target(spec, "target")
    except (ConfigError, KeyError, TypeError, ValueError):
        return None
    texels = 1
    if kind == "chessboard":  # a fractional white border needs finer cells
        texels = Fraction(float(board.spec["border_squares"])).limit_denominator(64).denominator
    (S, tex), = board.panels(texels)
    cells = (np.asarray(tex, dtype=float) - _BLACK) / (_WHITE - _BLACK)
    # the panel maps Mitsuba's rectangle ([-1, 1]^2; bitmap row 0 at y = -1, column 0 at x = -1) into the
    # target frame by a diagonal scale: a negative one runs the bitmap against the target's axis
    if S[0, 0] < 0:
        cells = cells[:, ::-1]
    if S[1, 1] < 0:
        cells = cells[::-1]
    x0, x1, y0, y1 = (float(e) for e in board.extent)
    cells = np.round(np.clip(cells, 0.0, 1.0), 6)  # the renderer's float32 shades, back to exactly 0 and 1
    alternatives = ()
    if kind == "chessboard":  # the squares span [-s, cols s] x [-s, rows s]; the white border stays
        s, (cols, rows) = float(board.square), (board.cols, board.rows)
        H, W = cells.shape
        xc = x0 + (np.arange(W) + 0.5) * (x1 - x0) / W
        yc = y0 + (np.arange(H) + 0.5) * (y1 - y0) / H
        squares = ((yc[:, None] > -s) & (yc[:, None] < rows * s)) & ((xc[None, :] > -s) & (xc[None, :] < cols * s))
        alternatives = (np.ascontiguousarray(np.where(squares, 1.0 - cells, cells)),)
    return TargetAppearance(kind, np.ascontiguousarray(cells), (x0, x1, y0, y1), alternatives)
