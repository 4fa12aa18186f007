"""A target's printed appearance, as a method may know it: cells of constant shade on the board.

Inverse-rendering calibration (``photometric-<model>``) compares images with
the target rendered under a calibration, so it needs what the target looks
like, not only where its points are: for a board whose printed edges all run
along its x and y axes (chessboard, AprilGrid, ChArUco) that is a grid of
cells of constant shade. :func:`target_appearance` gives it for a dataset:

- a chessboard is drawn from its ``target`` block (inner corners, square size,
  white border in squares): rendered and real sets alike (a real print's white
  border beyond the outer squares is assumed; a method should only trust the
  region its corners span);
- a coded board (AprilGrid, ChArUco) is read from the file
  :data:`APPEARANCE_FILE` that the renderer writes into the dataset folder
  (``renderers/targets.py`` :func:`printed_appearance`: the pattern it prints, at
  the coarsest resolution that keeps every printed edge on a cell boundary).

The core draws nothing else and imports no renderer: the observer builds the
priors from the dataset alone.

Cell convention: ``cells[r, c]`` is the shade (0 black, 1 white) of the
target-frame rectangle ``a in [x0 + c du, x0 + (c + 1) du]``, ``b in [y0 + r
dv, y0 + (r + 1) dv]`` (metres, z = 0), ``du = (x1 - x0) / W``, ``dv = (y1 -
y0) / H``; beyond ``extent`` the appearance is unknown.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

#: the file in a rendered dataset's folder that holds a coded board's cells (``TargetAppearance.save``)
APPEARANCE_FILE = "target_appearance.npz"


def cell_size(cells: np.ndarray, extent) -> tuple[float, float]:
    """``(du, dv)``: the side of one of ``cells (H, W)`` along target x and y over ``extent`` (metres)."""
    x0, x1, y0, y1 = extent
    H, W = np.shape(cells)
    return (x1 - x0) / W, (y1 - y0) / H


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
        return cell_size(self.cells, self.extent)

    def save(self, folder) -> Path:
        """Write the cells into ``folder / APPEARANCE_FILE`` (8-bit shades, extent in metres)."""
        path = Path(folder) / APPEARANCE_FILE
        np.savez_compressed(path, kind=self.kind, cells=np.rint(self.cells * 255).astype(np.uint8),
                            extent=np.asarray(self.extent, dtype=float))
        return path

    @classmethod
    def load(cls, path) -> "TargetAppearance":
        with np.load(path) as f:
            return cls(str(f["kind"]), f["cells"].astype(float) / 255.0, tuple(float(x) for x in f["extent"]))


def chessboard_appearance(cols: int, rows: int, square: float, border_squares: float = 1.0) -> TargetAppearance:
    """The chessboard the renderer prints (``renderers/targets.py`` ``Chessboard.texture``): ``cols x rows``
    inner corners, square ``(i, j)`` (``i = -1 .. cols - 1``, ``j = -1 .. rows - 1``) spanning ``[i s, (i + 1) s]
    x [j s, (j + 1) s]`` dark where ``i + j`` is even, a white border of ``border_squares`` around them; one cell
    per square (finer where the border is a fraction of a square); its alternative swaps the squares' colours."""
    k = Fraction(float(border_squares)).limit_denominator(64).denominator
    n_border = int(round(border_squares * k))
    W, H = (cols + 1) * k + 2 * n_border, (rows + 1) * k + 2 * n_border
    c = (np.arange(W) - n_border) // k - 1  # square index of each cell column (-1 .. cols - 1 inside)
    r = (np.arange(H) - n_border) // k - 1
    inside = ((r[:, None] >= -1) & (r[:, None] <= rows - 1)) & ((c[None, :] >= -1) & (c[None, :] <= cols - 1))
    inside &= ((np.arange(H) >= n_border) & (np.arange(H) < H - n_border))[:, None]
    inside &= ((np.arange(W) >= n_border) & (np.arange(W) < W - n_border))[None, :]
    dark = inside & (((r[:, None] + c[None, :]) % 2) == 0)
    cells = np.where(dark, 0.0, 1.0)
    m = border_squares * square
    extent = (-square - m, cols * square + m, -square - m, rows * square + m)
    swapped = np.where(inside, 1.0 - cells, cells)
    return TargetAppearance("chessboard", cells, extent, (swapped,))


def target_appearance(target: dict, folder=None) -> TargetAppearance | None:
    """The appearance of a dataset's ``target`` block (a chessboard: drawn; a coded board: the dataset
    ``folder``'s :data:`APPEARANCE_FILE`), or None for targets that are not one board of axis-aligned cells
    (circle grids, the corner cube), a coded board without the file, or a block that cannot be read."""
    kind = dict(target).get("kind", "chessboard")
    if kind == "chessboard":
        try:
            cols, rows = (int(x) for x in target["inner_corners"])
            square = float(target["square_m"])
            border = float(target.get("border_squares", 1.0))
        except (KeyError, TypeError, ValueError):
            return None
        if cols < 2 or rows < 2 or square <= 0 or border < 0:
            return None
        return chessboard_appearance(cols, rows, square, border)
    if kind in ("aprilgrid", "charuco") and folder is not None and (Path(folder) / APPEARANCE_FILE).is_file():
        look = TargetAppearance.load(Path(folder) / APPEARANCE_FILE)
        return look if look.kind == kind else None
    return None
