"""A folder of real calibration images to an ``omnibench.dataset/1`` folder.

Written (see ``docs/DATASET.md``): ``"real": true``, a ``rig`` description
(``{"kind": "real", "camera": ...}``), ``central: null`` (unknown), the target
(``inner_corners``, ``square_m``, ``points`` in metres; no
``border_squares``: the printed margin is unknown), and one view per image
with its path (relative to the dataset folder, so a committed dataset can
point into ``../shared/real`` instead of copying the images) and ``q_obs``:

- ``q_obs``: the observed corners the ``corners`` observation mode uses, one
  ``[u, v]`` or ``null`` per target point: the toolbox's corners when a
  corner file is given (``q_obs_source = "toolbox"``, the default then),
  otherwise omnibench's own detection (:func:`omnibench.detect.real_chessboard.detect_real`);
- ``q_toolbox`` / ``q_detected``: both corner sets where they exist, in the
  same point order, so that they compare point by point;
- ``detection``: per view, the attempt that found the board (or why none
  did) and, with toolbox corners, the RMS distance between the two sets.

``dataset.json`` also gets an ``ingest`` block: the inputs, the versions, and
the detection summary (fraction of images detected, RMS distance to the
toolbox corners over all matched corners, its median and the share within
1 px, and how many toolbox corners fail omnibench's X-junction check),
``skipped_images`` (each image that cannot be read, with why: it is left out,
the others are kept; also said on stderr) and ``warnings``.

A wrong ``--board`` (counted in squares instead of inner corners) finds no
board: with ``q_obs`` from the detector, a board found in no image is an error
and in under :data:`MIN_DETECTED_FRACTION` of them a warning; both say that
``COLSxROWS`` counts inner corners and try ``(COLS - 1) x (ROWS - 1)`` on up to
:data:`BOARD_HINT_TRIES` of the images without a board, naming it when it is
found. Nothing is written when ingest fails.

Toolbox corner files (``corners.json`` as in ``../shared/real``): per view
``pixels_xy_matlab_1based`` (MATLAB 1-based, so 1 is subtracted for OpenCV's
pixel centres) and ``board_points`` in millimetres. The board points are put
in omnibench's target order (row by row, ``row * cols + col``, origin at the
first inner corner, x along columns): a toolbox grid of ``cols x rows`` maps
directly, a ``rows x cols`` grid is transposed (a relabelling that any pose
absorbs); any other shape, or a spacing other than ``--square-mm``, is an
error. Omnibench's detections are relabelled by the grid symmetry (flips,
180-degree turn; also transposes for a square grid) that brings them closest
to the toolbox corners, so ``q_detected`` and ``q_toolbox`` share point ids.
"""

from __future__ import annotations

import json
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from omnibench import __version__
from omnibench.dataset import SCHEMA
from omnibench.errors import ConfigError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
#: with q_obs from the detector, a board found in fewer images than this share is a warning (none: an error)
MIN_DETECTED_FRACTION = 0.2
#: how many images without a board are tried with (cols - 1) x (rows - 1) inner corners
BOARD_HINT_TRIES = 5
_SIGNATURES = {".png": ("PNG", (b"\x89PNG\r\n\x1a\n",)), ".jpg": ("JPEG", (b"\xff\xd8\xff",)),
               ".jpeg": ("JPEG", (b"\xff\xd8\xff",)), ".bmp": ("BMP", (b"BM",)),
               ".tif": ("TIFF", (b"II*\x00", b"MM\x00*")), ".tiff": ("TIFF", (b"II*\x00", b"MM\x00*"))}


def parse_board(text: str) -> tuple[int, int]:
    """``"COLSxROWS"`` (inner corners, as OpenCV counts them) to ``(cols, rows)``."""
    try:
        cols, rows = (int(x) for x in str(text).lower().replace("*", "x").split("x"))
    except ValueError:
        raise ConfigError(f"--board {text!r}: expected COLSxROWS inner corners, e.g. 8x6") from None
    if cols < 2 or rows < 2:
        raise ConfigError(f"--board {text!r}: at least 2x2 inner corners")
    return cols, rows


def target_points(cols: int, rows: int, square_m: float) -> np.ndarray:
    """Inner corners ``(cols * rows, 3)``, row by row, metres (the chessboard target's order)."""
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel() * square_m, j.ravel() * square_m, np.zeros(i.size)], -1)


def list_images(folder) -> tuple[Path, list[Path]]:
    """The image folder (``FOLDER`` or ``FOLDER/images``) and its images, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(f"{folder}: not a folder")
    for root in (folder, folder / "images"):
        if root.is_dir():
            images = sorted(p for p in root.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if images:
                return root, images
    raise ConfigError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in it or in its images/ folder")


def read_toolbox_corners(path, cols: int, rows: int, square_m: float) -> tuple[dict, dict]:
    """A toolbox corner file: ``{image name: (cols * rows, 2) pixels, NaN where absent}``, and facts about it.

    Pixels are converted to OpenCV's 0-based pixel centres; board points are
    checked against the ``cols x rows`` target of ``square_m`` and used to put
    each corner at its target point id (see the module docstring).
    """
    path = Path(path)
    doc = _read_json(path)
    views = doc.get("views")
    if not isinstance(views, list):
        raise ConfigError(f"{path}: no 'views' list")
    out, transposed = {}, set()
    for i, v in enumerate(views):
        where = f"{path}: views[{i}]"
        name, q, board_m = _toolbox_view(v, where)
        ids, is_transposed = _board_point_ids(board_m, cols, rows, square_m, where)
        if is_transposed:
            transposed.add(name)
        grid = np.full((cols * rows, 2), np.nan)
        grid[ids] = q
        out[name] = grid
    info = {"views": len(out), "transposed_views": sorted(transposed)}
    for k in ("source", "camera", "note", "squares"):
        if k in doc:
            info[k] = doc[k]
    return out, info


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}:{e.lineno}: malformed JSON: {e.msg}") from None


def _toolbox_view(v, where: str) -> tuple[str, np.ndarray, np.ndarray]:
    """One view of a corner file: its image name, pixels ``(N, 2)`` (0-based) and board points ``(N, 3)``, m."""
    try:
        q = np.asarray(v["pixels_xy_matlab_1based"], dtype=float).reshape(-1, 2) - 1.0
        board_m = np.asarray(v["board_points"], dtype=float).reshape(-1, 3) * 1e-3  # mm -> m
        name = str(v["image"])
    except (KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"{where}: needs image, pixels_xy_matlab_1based (N x 2) and board_points "
                          f"(N x 3, mm) ({e})") from None
    if len(q) != len(board_m):
        raise ConfigError(f"{where}: {len(q)} pixels but {len(board_m)} board points")
    return name, q, board_m


def _board_point_ids(board_m: np.ndarray, cols: int, rows: int, square_m: float,
                     where: str) -> tuple[np.ndarray, bool]:
    """Target point ids ``(N,)`` of toolbox board points ``(N, 3)`` (metres), and whether the grid is transposed.

    The points must lie on the ``square_m`` grid in z = 0 and span ``cols x
    rows`` corners, or ``rows x cols`` (transposed: columns become rows).
    """
    gx, gy = board_m[:, 0] / square_m, board_m[:, 1] / square_m
    ix, iy = np.round(gx).astype(int), np.round(gy).astype(int)
    if np.max(np.abs(gx - ix)) > 1e-3 or np.max(np.abs(gy - iy)) > 1e-3 or np.any(np.abs(board_m[:, 2]) > 1e-9):
        raise ConfigError(f"{where}: board points are not on a {square_m * 1e3:g} mm grid in z = 0 "
                          "(check --square-mm)")
    ix, iy = ix - ix.min(), iy - iy.min()
    nx, ny = ix.max() + 1, iy.max() + 1
    if (nx, ny) == (cols, rows):
        ids, transposed = iy * cols + ix, False
    elif (nx, ny) == (rows, cols):
        ids, transposed = ix * cols + iy, True
    else:
        raise ConfigError(f"{where}: the toolbox grid is {nx} x {ny} corners, the board "
                          f"{cols} x {rows} (check --board)")
    if len(np.unique(ids)) != len(ids):
        raise ConfigError(f"{where}: two corners at the same board point")
    return ids, transposed


def grid_symmetries(cols: int, rows: int) -> list[tuple[str, np.ndarray]]:
    """Relabellings of a ``cols x rows`` grid that keep it a grid: ``[(name, perm)]``.

    ``corners[perm]`` is the relabelled set (index = row * cols + col).
    """
    idx = np.arange(cols * rows).reshape(rows, cols)
    out = [("identity", idx), ("flip columns", idx[:, ::-1]), ("flip rows", idx[::-1, :]),
           ("turn 180", idx[::-1, ::-1])]
    if cols == rows:
        out += [(f"transpose, {n}", p.T) for n, p in out]
    return [(n, p.ravel()) for n, p in out]


def align_to(reference: np.ndarray, corners: np.ndarray, cols: int, rows: int) -> tuple[np.ndarray, str]:
    """``corners`` relabelled by the grid symmetry closest to ``reference`` (median distance)."""
    best = None
    for name, perm in grid_symmetries(cols, rows):
        c = corners[perm]
        d = np.linalg.norm(c - reference, axis=1)
        d = d[np.isfinite(d)]
        if len(d) == 0:
            continue
        score = float(np.median(d))
        if best is None or score < best[0]:
            best = (score, c, name)
    return (corners, "identity") if best is None else (best[1], best[2])


def corner_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances ``(M,)`` between corresponding corners seen in both sets, pixels."""
    d = np.linalg.norm(a - b, axis=1)
    return d[np.isfinite(d)]


_NUMBER_LIST = re.compile(r"\[\s*((?:-?[0-9.eE+-]+|null)(?:,\s*(?:-?[0-9.eE+-]+|null))*)\s*\]")


def dumps_compact(doc) -> str:
    """JSON with one line per innermost list of numbers (a corner, a point): short, diff-friendly."""
    return _NUMBER_LIST.sub(lambda m: "[" + re.sub(r",\s+", ", ", m.group(1)) + "]", json.dumps(doc, indent=1))


def _q_json(q):
    if q is None:
        return None
    return [None if not np.all(np.isfinite(p)) else [round(float(p[0]), 6), round(float(p[1]), 6)] for p in q]


def _warn_stderr(message: str) -> None:
    print(f"omnibench: warning: {message}", file=sys.stderr, flush=True)


def _signature_note(suffix: str, head: bytes) -> str:
    kind, signatures = _SIGNATURES.get(suffix.lower(), ("", ()))
    if signatures and not head.startswith(signatures):
        return f"; it does not start with the {kind} signature"
    return ""


def read_gray(path) -> tuple[np.ndarray | None, str]:
    """An image as 8-bit grey ``(H, W)``, or ``(None, why it cannot be read)``."""
    import cv2

    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(16)
        n_bytes = path.stat().st_size
    except OSError as e:
        return None, f"cannot read it: {e.strerror}"
    if n_bytes == 0:
        return None, "empty file"
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        return None, f"OpenCV cannot decode it as an image ({n_bytes} bytes{_signature_note(path.suffix, head)})"
    return gray, ""


@dataclass
class _Settings:
    """What every view of one ingest needs (see :func:`ingest`)."""

    cols: int
    rows: int
    square_m: float
    source: str
    detect: bool
    attempts: tuple
    toolbox: dict


@dataclass
class _Tally:
    """Counts and corner distances over the views, for the ``detection`` summary."""

    detected: int = 0
    toolbox_views: int = 0
    toolbox_detected: int = 0
    xcheck_fail: int = 0
    xcheck_total: int = 0
    distances: list = field(default_factory=list)
    not_detected: list = field(default_factory=list)  # image paths


def _check_options(board, square_m, corners, detect, q_obs_source) -> tuple[int, int, float, str]:
    cols, rows = parse_board(board) if isinstance(board, str) else (int(board[0]), int(board[1]))
    square_m = float(square_m)
    if not square_m > 0:
        raise ConfigError("--square-mm must be positive")
    source = q_obs_source or ("toolbox" if corners else "detected")
    if source not in ("toolbox", "detected"):
        raise ConfigError(f"q_obs source {source!r}; valid: toolbox, detected")
    if source == "toolbox" and not corners:
        raise ConfigError("q_obs from the toolbox needs a corner file (--corners)")
    if source == "detected" and not detect:
        raise ConfigError("q_obs from omnibench's detector needs detection (drop --no-detect)")
    return cols, rows, square_m, source


def _detect_view(gray, path, q_tb, settings: _Settings, tally: _Tally, say) -> tuple[dict, np.ndarray | None]:
    """omnibench's detection on one image: the view's ``detection`` block and its corners (or None)."""
    from omnibench.detect.real_chessboard import detect_real

    det = detect_real(gray, (settings.cols, settings.rows), settings.attempts)
    info = {"ok": det.ok, "attempt": det.attempt, "tried": det.tried}
    q_det = None
    if det.ok:
        tally.detected += 1
        q_det, info["corners"] = det.corners, det.n_seen
        if q_tb is not None:
            q_det, info["relabelling"] = align_to(q_tb, q_det, settings.cols, settings.rows)
            d = corner_distances(q_det, q_tb)
            tally.distances.append(d)
            info["rms_to_toolbox_px"] = float(np.sqrt(np.mean(d ** 2))) if len(d) else None
            info["max_to_toolbox_px"] = float(d.max()) if len(d) else None
    else:
        tally.not_detected.append(path)
    if q_tb is not None:
        tally.toolbox_views += 1
        tally.toolbox_detected += int(det.ok)
    rms = info.get("rms_to_toolbox_px")
    say(f"{path.name}: " + (f"{det.n_seen} corners ({det.attempt})" if det.ok else "not detected")
        + (f", {rms:.3f} px RMS to the toolbox" if rms is not None else ""))
    return info, q_det


def _view(gray, path, rel: str, settings: _Settings, tally: _Tally, say) -> dict:
    """One view of the dataset: image path, and q_obs / q_toolbox / q_detected / detection where they exist."""
    from omnibench.detect.real_chessboard import non_xjunctions

    view = {"image": rel, "source_image": path.name}
    q_tb, q_det = settings.toolbox.get(path.name), None
    if q_tb is not None:
        tally.xcheck_fail += int(non_xjunctions(gray, q_tb, settings.cols, settings.rows).sum())
        tally.xcheck_total += int(np.all(np.isfinite(q_tb), axis=1).sum())
    if settings.detect:
        view["detection"], q_det = _detect_view(gray, path, q_tb, settings, tally, say)
    q_obs = q_tb if settings.source == "toolbox" else q_det
    for key, q in (("q_obs", q_obs), ("q_toolbox", q_tb), ("q_detected", q_det)):
        if q is not None:
            view[key] = _q_json(q)
    return view


def _board_hint(paths, cols: int, rows: int, attempts) -> str:
    """Whether the board is found as ``(cols - 1) x (rows - 1)`` inner corners in a few images (one line)."""
    from omnibench.detect.real_chessboard import detect_real

    alt_cols, alt_rows = cols - 1, rows - 1
    if min(alt_cols, alt_rows) < 2 or not paths:
        return ""
    tried = paths[:BOARD_HINT_TRIES]
    found = sum(detect_real(read_gray(p)[0], (alt_cols, alt_rows), attempts).ok for p in tried)
    alt = f"--board {alt_cols}x{alt_rows}"
    if found:
        return f"found with {alt} in {found} of {len(tried)} tried images: did you count squares?"
    return f"not found with {alt} either ({len(tried)} images tried)"


def _check_board_found(n_images: int, image_dir, settings: _Settings, tally: _Tally, warnings: list) -> None:
    """Raise when the detector found the board in no image; warn when in under MIN_DETECTED_FRACTION."""
    if not settings.detect or tally.detected >= MIN_DETECTED_FRACTION * n_images:
        return
    if settings.source == "toolbox":  # the toolbox grid already matched --board: the detector is what failed
        warnings.append(f"omnibench's detector found the board in {tally.detected} of {n_images} images "
                        "(q_obs comes from the toolbox corners)")
        return
    cols, rows = settings.cols, settings.rows
    counts = (f"--board COLSxROWS counts inner corners, the squares minus one along each side (a board of "
              f"{cols} x {rows} squares is --board {cols - 1}x{rows - 1})")
    hint = _board_hint(tally.not_detected, cols, rows, settings.attempts)
    if tally.detected == 0:
        raise ConfigError(f"no {cols}x{rows} chessboard found in any of the {n_images} images of {image_dir}; "
                          f"{counts}" + (f"; {hint}" if hint else ""))
    warnings.append(f"the {cols}x{rows} chessboard was found in only {tally.detected} of {n_images} images "
                    f"({100 * tally.detected / n_images:.0f} %); {counts}" + (f"; {hint}" if hint else ""))


def _summary(n_images: int, n_unreadable: int, settings: _Settings, tally: _Tally) -> dict:
    d = np.concatenate(tally.distances) if tally.distances else np.zeros(0)
    return {
        "images": n_images,
        "unreadable_images": n_unreadable,
        "detected": tally.detected if settings.detect else None,
        "detected_fraction": (tally.detected / n_images) if settings.detect else None,
        "toolbox_views": len(settings.toolbox),
        "toolbox_views_detected": tally.toolbox_detected if settings.detect and settings.toolbox else None,
        "corners_compared": int(len(d)),
        "rms_to_toolbox_px": float(np.sqrt(np.mean(d ** 2))) if len(d) else None,
        "median_to_toolbox_px": float(np.median(d)) if len(d) else None,
        "within_1px_fraction": float(np.mean(d <= 1.0)) if len(d) else None,
        "toolbox_corners_not_xjunctions": f"{tally.xcheck_fail} of {tally.xcheck_total}" if settings.toolbox else None,
    }


def _rel_or_abs(p, out: Path) -> str:
    try:
        return Path(os.path.relpath(Path(p).resolve(), out.resolve())).as_posix()
    except ValueError:  # another drive
        return str(Path(p).resolve())


def _write_dataset(out: Path, doc: dict, copies: list[tuple[Path, str]]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    for src, rel in copies:
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_bytes(src.read_bytes())
    tmp = out / "dataset.json.tmp"
    tmp.write_text(dumps_compact(doc))
    os.replace(tmp, out / "dataset.json")
    return out / "dataset.json"


def _read_views(images, out: Path, settings: _Settings, copy_images: bool, say, warn):
    """Every readable image as a view; returns ``(views, image size, tally, skipped, copies)``."""
    size, views, tally, skipped, copies = None, [], _Tally(), [], []
    for path in images:
        gray, why = read_gray(path)
        if gray is None:
            skipped.append({"image": path.name, "reason": why})
            warn(f"skipped {path.name}: {why}")
            continue
        h, w = gray.shape
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise ConfigError(f"{path}: {w}x{h}, the first image is {size[0]}x{size[1]} (one camera per dataset)")
        rel = f"images/{len(views):04d}{path.suffix.lower()}" if copy_images else _rel_or_abs(path, out)
        if copy_images:
            copies.append((path, rel))
        views.append(_view(gray, path, rel, settings, tally, say))
    return views, size, tally, skipped, copies


def ingest(folder, board, square_m: float, out, *, corners=None, detect: bool = True,
           q_obs_source: str | None = None, camera: str | None = None, copy_images: bool = False,
           log=None, warn=None, attempts=None) -> Path:
    """Write an ``omnibench.dataset/1`` folder of real images at ``out``; returns ``out/dataset.json``.

    board: ``(cols, rows)`` inner corners or ``"COLSxROWS"``; square_m: the
    square side in metres; corners: a toolbox corner file (optional);
    detect: run omnibench's detector on every image; q_obs_source:
    ``"toolbox"`` or ``"detected"`` (default: toolbox when a corner file is
    given); copy_images: copy the images into ``out/images`` instead of
    referencing them by relative path; log: per-image lines; warn: skipped
    images and board warnings (default: stderr); attempts: the detector's
    attempts (default :data:`omnibench.detect.real_chessboard.ATTEMPTS`).

    An unreadable image is skipped (``ingest.skipped_images``: name and
    reason). With q_obs from the detector, no board in any image is a
    ConfigError (which says that ``--board`` counts inner corners and whether
    ``(cols - 1) x (rows - 1)`` finds it); a board in under
    :data:`MIN_DETECTED_FRACTION` of the images is a warning
    (``ingest.warnings``). Nothing is written when it fails.
    """
    from omnibench.detect.real_chessboard import ATTEMPTS

    cols, rows, square_m, source = _check_options(board, square_m, corners, detect, q_obs_source)
    image_dir, images = list_images(folder)
    toolbox, toolbox_info = (read_toolbox_corners(corners, cols, rows, square_m) if corners else ({}, {}))
    unknown = sorted(set(toolbox) - {p.name for p in images})
    if unknown:
        raise ConfigError(f"{corners}: views for images not in {image_dir}: {', '.join(unknown[:5])}")
    settings = _Settings(cols, rows, square_m, source, detect, tuple(attempts or ATTEMPTS), toolbox)
    out, warn = Path(out), warn or _warn_stderr
    views, size, tally, skipped, copies = _read_views(images, out, settings, copy_images, log or (lambda m: None), warn)
    if not views:
        raise ConfigError(f"{image_dir}: none of its {len(images)} images could be read "
                          f"({skipped[0]['image']}: {skipped[0]['reason']})")
    warnings: list[str] = []
    _check_board_found(len(views), image_dir, settings, tally, warnings)
    for w in warnings:
        warn(w)
    inputs = {"folder": _rel_or_abs(image_dir, out), "corners_file": _rel_or_abs(corners, out) if corners else None,
              "toolbox": toolbox_info or None}
    doc = _dataset_doc(views, size, camera or toolbox_info.get("camera", "unknown"), settings, inputs,
                       _summary(len(views), len(skipped), settings, tally), skipped, warnings)
    return _write_dataset(out, doc, copies)


def _dataset_doc(views, size, camera: str, settings: _Settings, inputs: dict, summary: dict, skipped, warnings) -> dict:
    import cv2

    return {
        "schema": SCHEMA,
        "real": True,
        "rig": {"kind": "real", "camera": camera},
        "central": None,
        "image_size": [int(size[0]), int(size[1])],
        "target": {"kind": "chessboard", "inner_corners": [settings.cols, settings.rows], "square_m": settings.square_m,
                   "points": target_points(settings.cols, settings.rows, settings.square_m).tolist()},
        "views": views,
        "ingest": {
            **inputs,
            "q_obs": settings.source,
            "detector": [a.name for a in settings.attempts] if settings.detect else None,
            "omnibench_version": __version__,
            "opencv_version": cv2.__version__,
            "detection": summary,
            "skipped_images": skipped,
            "warnings": warnings,
        },
    }


__all__ = ["BOARD_HINT_TRIES", "MIN_DETECTED_FRACTION", "align_to", "grid_symmetries", "ingest", "list_images",
           "parse_board", "read_gray", "read_toolbox_corners", "target_points"]
