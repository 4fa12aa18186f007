"""OCamCalib's calibration file ``calib_results.txt``: write it for a ``scaramuzza`` calibration, read it back.

The file is the text file Scaramuzza's OCamCalib toolbox exports for its C
functions (``ocam_functions.c``: ``get_ocam_model``, ``cam2world``,
``world2cam``). Five blocks, each a comment line (``#...``), a blank line and
one line of numbers:

1. the direct polynomial ``ss``: its length ``N + 1``, then ``a0 a1 ... aN``
   (ascending; pixel units, ``a0 < 0``, ``a1 = 0``);
2. the inverse polynomial ``invpol``: its length, then ``p0 p1 ...`` (ascending);
3. the centre ``xc yc``: row and column, 0-based (C convention);
4. the affine parameters ``c d e``;
5. the image size ``height width``.

OCamCalib's equations, in its frame (x along rows, y along columns, z out of
the lens towards the viewer, so a ray in front of the camera has z < 0):

- ``cam2world`` (a pixel ``(row, col)`` to a ray): ``[x; y] = [c d; e 1]^-1
  [row - xc; col - yc]``, ray ``(x, y, f(r))`` with ``r = |(x, y)|`` and
  ``f(r) = a0 + a1 r + ... + aN r^N``;
- ``world2cam`` (a point to a pixel): ``theta = atan(z / |(x, y)|)``, ``rho =
  p0 + p1 theta + ...``, ``(x, y) <- rho (x, y) / |(x, y)|``, ``row = c x + d y
  + xc``, ``col = e x + y + yc``.

omnibench's ``scaramuzza`` model (``methods/models/scaramuzza.py``: ``fx fy cx
cy a2..a6``, ray ``(m_x, m_y, g(rho))`` with ``g = 1 + a2 rho^2 + ...``) is the
same camera with OCamCalib's ``(x, y, z)`` = our ``(y, x, -z)``: ``xc = cy``,
``yc = cx``, ``c = fy / fx``, ``d = e = 0``, ``a0 = -fx``, ``a1 = 0`` and
``a_k' = -a_k fx^(1 - k)``. The direct polynomial is therefore exact both ways.
The inverse polynomial is a fit (OCamCalib's own, ``findinvpoly``, stops at
0.01 px): :func:`fit_inverse_polynomial` fits ``rho(theta)`` at Chebyshev nodes
over the rays that reach the image (up to its farthest corner, or the fold of
the model if nearer), raising the degree until the largest error is under
:data:`INVPOL_TOL_PX` (or taking the best degree up to
:data:`INVPOL_MAX_DEGREE`); the error reached is written in a comment line
after the five blocks (readers stop after the image size). Numbers are written
with all their digits (``repr``), which ``fscanf("%lf")`` reads.

Reading (:func:`read_calib_results`) accepts any file with the five blocks;
converting it to omnibench's model (:func:`scaramuzza_params`) refuses what
the model cannot hold: non-zero ``d`` or ``e``, ``a1 != 0``, degree over 6.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.polynomial import Chebyshev, Polynomial
from numpy.polynomial.polynomial import polyval

from omnibench.errors import ConfigError

INVPOL_TOL_PX = 1e-8
INVPOL_MAX_DEGREE = 40  # the C reader holds 64 coefficients (MAX_POL_LENGTH)
_FIT_NODES = 400
_CHECK_SAMPLES = 4001
_MODEL_DEGREE = 6
_ZERO_TOL = 1e-12
HEADERS = (
    "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). "
    "These are used by cam2world",
    "#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). "
    "These are used by world2cam",
    '#center: "row" and "column", starting from 0 (C convention)',
    '#affine parameters "c", "d", "e"',
    '#image size: "height" and "width"',
)


@dataclass
class OcamCalibFile:
    """The numbers of a ``calib_results.txt`` (module docstring): OCamCalib's names and frame."""

    pol: np.ndarray      # a0 .. aN, ascending
    invpol: np.ndarray   # p0 .. pM, ascending
    xc: float            # centre row, 0-based
    yc: float            # centre column, 0-based
    c: float
    d: float
    e: float
    height: int
    width: int
    comments: tuple[str, ...] = ()

    @property
    def image_size(self) -> tuple[int, int]:
        """``(width, height)``, omnibench's order."""
        return int(self.width), int(self.height)


# ---------------------------------------------------------------- omnibench model <-> file


def _params_vector(params: dict) -> np.ndarray:
    from omnibench.methods.models.scaramuzza import ScaramuzzaModel

    missing = [n for n in ScaramuzzaModel.param_names if n not in params and not n.startswith("a")]
    if missing:
        raise ConfigError(f"OCamCalib: scaramuzza parameters lack {', '.join(missing)}")
    return np.array([float(params.get(n, 0.0)) for n in ScaramuzzaModel.param_names])


def direct_polynomial(params: dict) -> np.ndarray:
    """OCamCalib's ``a0 .. aN`` (ascending, pixels) of a scaramuzza calibration; trailing zeros dropped."""
    vec = _params_vector(params)
    fx, a = vec[0], vec[4:]
    pol = np.concatenate([[-fx, 0.0], [-a_k * fx ** (1 - k) for k, a_k in enumerate(a, start=2)]])
    nonzero = np.flatnonzero(pol[2:])
    return pol[: 3 + (int(nonzero[-1]) if len(nonzero) else 0)]


def _rho_px_of_theta(vec: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The image radius (pixels, along columns) of rays at OCamCalib's ``theta``, by the model's projection."""
    from omnibench.methods.models.scaramuzza import ScaramuzzaModel

    off_axis = theta + np.pi / 2  # the angle from our +z
    p = np.stack([np.sin(off_axis), np.zeros_like(off_axis), np.cos(off_axis)], axis=-1)
    q, _ = ScaramuzzaModel.project(vec, p)
    return q[:, 0] - vec[2]


def theta_range(params: dict, image_size) -> tuple[float, float, float]:
    """``(theta_lo, theta_hi, rho_max_px)``: the rays that reach the image, in OCamCalib's ``theta``."""
    from omnibench.methods.models.scaramuzza import ScaramuzzaModel

    vec = _params_vector(params)
    fx, fy, cx, cy = vec[:4]
    w, h = (int(s) for s in image_size)
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    rho_image = float(np.max(np.hypot((corners[:, 0] - cx) / fx, (corners[:, 1] - cy) / fy)))
    rho = min(rho_image, (1.0 - 1e-9) * ScaramuzzaModel.fold_rho(vec[4:]))
    g = 1.0 + sum(a_k * rho ** k for k, a_k in enumerate(vec[4:], start=2))
    return -np.pi / 2, float(np.arctan2(-g, rho)), rho * fx


def fit_inverse_polynomial(params: dict, image_size) -> tuple[np.ndarray, float, float]:
    """``(invpol ascending, largest error px, rho_max px)``: world2cam's polynomial for a scaramuzza calibration."""
    vec = _params_vector(params)
    lo, hi, rho_max = theta_range(params, image_size)
    k = np.arange(_FIT_NODES)
    nodes = lo + (hi - lo) * (1.0 - np.cos(np.pi * (k + 0.5) / _FIT_NODES)) / 2.0
    check = np.linspace(lo, hi, _CHECK_SAMPLES)
    rho_nodes, rho_check = _rho_px_of_theta(vec, nodes), _rho_px_of_theta(vec, check)
    best = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", np.exceptions.RankWarning)
        for degree in range(2, INVPOL_MAX_DEGREE + 1):
            coef = Chebyshev.fit(nodes, rho_nodes, degree).convert(kind=Polynomial).coef
            err = float(np.max(np.abs(polyval(check, coef) - rho_check)))
            if best is None or err < best[1]:
                best = (coef, err)
            if err < INVPOL_TOL_PX:
                break
    return best[0], best[1], rho_max


def to_calib_file(params: dict, image_size) -> OcamCalibFile:
    """The ``calib_results.txt`` numbers of a scaramuzza calibration (module docstring for the mapping)."""
    vec = _params_vector(params)
    if not np.all(np.isfinite(vec)) or vec[0] <= 0 or vec[1] <= 0:
        raise ConfigError(f"OCamCalib: scaramuzza parameters must be finite with fx, fy > 0, got {params}")
    invpol, err, rho_max = fit_inverse_polynomial(params, image_size)
    note = (f"#omnibench: inverse polynomial of degree {len(invpol) - 1}, largest error {err:.2g} px "
            f"for rays up to {rho_max:.1f} px from the centre (the farthest image corner or the fold)")
    w, h = (int(s) for s in image_size)
    return OcamCalibFile(pol=direct_polynomial(params), invpol=invpol, xc=float(vec[3]), yc=float(vec[2]),
                         c=float(vec[1] / vec[0]), d=0.0, e=0.0, height=h, width=w, comments=(note,))


def scaramuzza_params(ocam: OcamCalibFile, where: str = "OCamCalib") -> dict:
    """omnibench's ``scaramuzza`` parameters of a calibration file; ConfigError for what the model lacks."""
    pol = np.asarray(ocam.pol, dtype=float)
    if abs(ocam.d) > _ZERO_TOL or abs(ocam.e) > _ZERO_TOL:
        raise ConfigError(f"{where}: omnibench's scaramuzza model has no affine terms d, e "
                          f"(this file: d = {ocam.d:g}, e = {ocam.e:g})")
    if len(pol) < 1 or not pol[0] < 0:
        raise ConfigError(f"{where}: the direct polynomial must start with a0 < 0, got {pol[:1].tolist()}")
    if len(pol) > 1 and abs(pol[1]) > _ZERO_TOL * abs(pol[0]):
        raise ConfigError(f"{where}: omnibench's scaramuzza model has a1 = 0, this file has a1 = {pol[1]:g}")
    if len(pol) > _MODEL_DEGREE + 1 and np.any(pol[_MODEL_DEGREE + 1:]):
        raise ConfigError(f"{where}: a direct polynomial of degree {len(pol) - 1}; omnibench's scaramuzza "
                          f"model holds degree {_MODEL_DEGREE} at most")
    if not ocam.c > 0:
        raise ConfigError(f"{where}: affine parameter c must be positive, got {ocam.c:g}")
    fx = -pol[0]
    params = {"fx": fx, "fy": ocam.c * fx, "cx": float(ocam.yc), "cy": float(ocam.xc)}
    for k in range(2, _MODEL_DEGREE + 1):
        params[f"a{k}"] = float(-pol[k] * fx ** (k - 1)) if k < len(pol) else 0.0
    return params


# ---------------------------------------------------------------- the text file


def _numbers_line(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def format_calib_results(ocam: OcamCalibFile) -> str:
    """The text of a ``calib_results.txt``."""
    lines = [f"{len(ocam.pol)} {_numbers_line(ocam.pol)}", f"{len(ocam.invpol)} {_numbers_line(ocam.invpol)}",
             _numbers_line([ocam.xc, ocam.yc]), _numbers_line([ocam.c, ocam.d, ocam.e]),
             f"{int(ocam.height)} {int(ocam.width)}"]
    blocks = [f"{header}\n\n{line}\n" for header, line in zip(HEADERS, lines)]
    return "\n".join(blocks) + "".join(f"\n{c}\n" for c in ocam.comments)


def write_calib_results(calibration, path, image_size) -> Path:
    """``calib_results.txt`` of a ``scaramuzza`` calibration; image_size ``(width, height)``."""
    if calibration.model != "scaramuzza":
        raise ConfigError(f"OCamCalib calib_results.txt: holds the scaramuzza model, not {calibration.model!r}")
    if image_size is None:
        raise ConfigError("OCamCalib calib_results.txt: needs the image size")
    path = Path(path)
    path.write_text(format_calib_results(to_calib_file(calibration.params, image_size)))
    return path


def looks_like_calib_results(text: str) -> bool:
    """Whether a file's text starts as OCamCalib's ``calib_results.txt`` does."""
    first = next((line.strip() for line in text.splitlines() if line.strip()), "")
    return first.startswith("#") and "DIRECT mapping function" in first


class _Numbers:
    """The numbers of a text, comment lines (``#``) skipped, read one at a time."""

    def __init__(self, text: str, where: str):
        self.where = where
        self.tokens = [t for line in text.splitlines() if not line.lstrip().startswith("#") for t in line.split()]
        self.pos = 0

    def take(self, n: int, what: str) -> list[float]:
        chunk = self.tokens[self.pos:self.pos + n]
        try:
            values = [float(t) for t in chunk]
        except ValueError:
            raise ConfigError(f"{self.where}: {what}: not a number in {' '.join(chunk)!r}") from None
        if len(values) < n:
            raise ConfigError(f"{self.where}: {what}: expected {n} numbers, the file ends after {len(values)}")
        self.pos += n
        return values

    def length(self, what: str) -> int:
        (n,) = self.take(1, f"length of {what}")
        if n != int(n) or not 1 <= n <= 64:
            raise ConfigError(f"{self.where}: length of {what} must be an integer from 1 to 64, got {n:g}")
        return int(n)


def parse_calib_results(text: str, where: str = "calib_results.txt") -> OcamCalibFile:
    """The numbers of a ``calib_results.txt`` text (module docstring)."""
    nums = _Numbers(text, where)
    pol = nums.take(nums.length("the direct polynomial"), "the direct polynomial")
    invpol = nums.take(nums.length("the inverse polynomial"), "the inverse polynomial")
    xc, yc = nums.take(2, "the centre (row, column)")
    c, d, e = nums.take(3, "the affine parameters c d e")
    height, width = nums.take(2, "the image size (height, width)")
    comments = tuple(line.strip() for line in text.splitlines() if line.strip().startswith("#omnibench"))
    return OcamCalibFile(np.array(pol), np.array(invpol), xc, yc, c, d, e, int(height), int(width), comments)


def read_calib_results(path) -> OcamCalibFile:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file") from None
    return parse_calib_results(text, str(path))


def read_calib_results_calibration(path, method: str = "imported"):
    """A scaramuzza :class:`~omnibench.methods.base.Calibration` from a ``calib_results.txt``."""
    from omnibench.methods.base import Calibration

    ocam = read_calib_results(path)
    return Calibration(method=method, model="scaramuzza", params=scaramuzza_params(ocam, str(path)),
                       info={"imported_from": str(path), "format": "ocamcalib", "image_size": ocam.image_size})


# ---------------------------------------------------------------- OCamCalib's own equations


def ocam_world2cam(ocam: OcamCalibFile, p: np.ndarray) -> np.ndarray:
    """Pixels ``(..., 2)`` (u = column, v = row) of points ``p (..., 3)`` in omnibench's camera frame.

    OCamCalib's ``world2cam`` (the inverse polynomial); a point on the axis goes to the centre.
    """
    p = np.asarray(p, dtype=float)
    x, y, z = p[..., 1], p[..., 0], -p[..., 2]  # OCamCalib's frame
    norm = np.hypot(x, y)
    on_axis = norm == 0
    safe = np.where(on_axis, 1.0, norm)
    rho = np.where(on_axis, 0.0, polyval(np.arctan(z / safe), np.asarray(ocam.invpol)))
    x, y = x / safe * rho, y / safe * rho
    row = x * ocam.c + y * ocam.d + ocam.xc
    col = x * ocam.e + y + ocam.yc
    return np.stack([col, row], axis=-1)


def ocam_cam2world(ocam: OcamCalibFile, q: np.ndarray) -> np.ndarray:
    """Unit rays ``(..., 3)`` in omnibench's camera frame of pixels ``q (..., 2)``: OCamCalib's ``cam2world``."""
    q = np.asarray(q, dtype=float)
    drow, dcol = q[..., 1] - ocam.xc, q[..., 0] - ocam.yc
    inv_det = 1.0 / (ocam.c - ocam.d * ocam.e)
    x = inv_det * (drow - ocam.d * dcol)
    y = inv_det * (-ocam.e * drow + ocam.c * dcol)
    z = polyval(np.hypot(x, y), np.asarray(ocam.pol))
    v = np.stack([y, x, -z], axis=-1)  # back to omnibench's frame
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


__all__ = ["INVPOL_TOL_PX", "OcamCalibFile", "direct_polynomial", "fit_inverse_polynomial",
           "format_calib_results", "looks_like_calib_results", "ocam_cam2world", "ocam_world2cam",
           "parse_calib_results", "read_calib_results", "read_calib_results_calibration", "scaramuzza_params",
           "theta_range", "to_calib_file", "write_calib_results"]
