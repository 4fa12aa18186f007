"""A dataset folder to the layouts external calibrators read.

- :func:`export_kalibr`: ``OUT/cam0/<timestamp ns>.png`` (the folder layout
  ``kalibr_bagcreater --folder OUT`` turns into a bag, one image per second)
  and ``OUT/target.yaml``, Kalibr's target: ``checkerboard`` (``targetCols`` /
  ``targetRows``: inner corners; spacings in metres) or ``aprilgrid``
  (``tagCols``, ``tagRows``, ``tagSize``, ``tagSpacing``;
  :func:`omnibench.renderers.targets.kalibr_target`). An AprilGrid's point ids
  are Kalibr's own, so its export also writes ``OUT/corners.csv`` (the
  corners by point id, as :func:`export_corners_csv`), which a Kalibr run's
  detections can be compared with.
- :func:`export_ocamcalib`: ``OUT/img1.bmp ...`` (OCamCalib asks for a
  basename and one of its image formats, of which BMP is the lossless one
  every MATLAB reads), ``OUT/board.txt`` (the answers OCamCalib's
  ``Read names`` / ``Extract grid corners`` prompts want: basename, format,
  squares along X and Y, which count squares, i.e. inner corners + 1, and the
  square size in millimetres) and ``OUT/corners.json``, the corners in the
  toolbox layout of ``../shared/real`` (MATLAB 1-based pixels, board points
  in millimetres, X-major order), so ``omnibench ingest OUT --corners
  OUT/corners.json`` reads the same corners back.
- :func:`export_corners_csv`: ``corners.csv``, one row per observed corner:
  ``view, image, point_id, col, row, x_m, y_m, z_m, u_px, v_px`` (OpenCV
  pixel centres, metres; ``col``, ``row``: the point's place in its grid, for
  an AprilGrid Kalibr's ``2 tagCols x 2 tagRows`` grid of tag corners, for a
  ChArUco board its inner corners).

Which corners (CSV, OCamCalib): ``q_obs`` by default; ``q_true`` (synthetic
sets), ``q_toolbox`` or ``q_detected`` on request.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from omnibench.dataset import Dataset, load_dataset
from omnibench.errors import ConfigError

CORNER_SOURCES = ("q_obs", "q_true", "q_toolbox", "q_detected")
KALIBR_TIMESTAMP_STEP_NS = 1_000_000_000


def _dataset(ds) -> Dataset:
    return ds if isinstance(ds, Dataset) else load_dataset(ds)


def _chessboard(ds: Dataset) -> tuple[int, int, float]:
    t = ds.meta["target"]
    if t.get("kind", "chessboard") != "chessboard":
        raise ConfigError(f"{ds.root}: target kind {t.get('kind')!r}; only chessboards are exported")
    cols, rows = (int(x) for x in t["inner_corners"])
    return cols, rows, float(t["square_m"])


def _grid_cols(target: dict) -> int | None:
    """Points per row of a target's point grid (chessboard, aprilgrid, charuco), for col / row columns;
    None for the kinds whose points are no such grid."""
    kind = target.get("kind", "chessboard")
    if kind == "aprilgrid":
        return 2 * int(target["tags"][0])
    if kind == "charuco":
        return int(target["squares"][0]) - 1
    return int(target["inner_corners"][0]) if kind == "chessboard" else None


def view_corners(ds: Dataset, source: str = "q_obs") -> list[np.ndarray | None]:
    """Per view, the corners ``(N, 2)`` of ``source`` (NaN where not seen), or None where absent."""
    if source not in CORNER_SOURCES:
        raise ConfigError(f"corner source {source!r}; valid: {', '.join(CORNER_SOURCES)}")
    n = len(ds.points)
    out = []
    for v, raw in zip(ds.views, ds.meta["views"]):
        if source == "q_obs":
            q = v.q_obs
        elif source == "q_true":
            q = v.q_true if np.isfinite(v.q_true).any() else None
        else:
            q = raw.get(source)
            q = None if q is None else np.array([[np.nan, np.nan] if p is None else p for p in q], float).reshape(n, 2)
        out.append(q)
    return out


def default_source(ds: Dataset) -> str:
    return "q_obs" if any(v.q_obs is not None for v in ds.views) else "q_true"


def _read_gray(ds: Dataset, v):
    import cv2

    path = ds.image_path(v)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ConfigError(f"{path}: missing or unreadable image")
    return img


def export_kalibr(dataset, out) -> Path:
    """Kalibr's folder layout and target (module docstring); returns ``OUT/target.yaml``."""
    import cv2
    import yaml

    from omnibench.renderers.targets import kalibr_target

    ds = _dataset(dataset)
    target = kalibr_target(ds.meta["target"])
    out = Path(out)
    (out / "cam0").mkdir(parents=True, exist_ok=True)
    names = {}
    for k, v in enumerate(ds.views):
        if v.image is None:
            continue
        stamp = (k + 1) * KALIBR_TIMESTAMP_STEP_NS
        cv2.imwrite(str(out / "cam0" / f"{stamp}.png"), _read_gray(ds, v))
        names[f"{stamp}.png"] = v.index
    if not names:
        raise ConfigError(f"{ds.root}: no images to export (a points-only dataset)")
    (out / "target.yaml").write_text(yaml.safe_dump(target, sort_keys=False))
    (out / "views.json").write_text(json.dumps({"image_to_view": names}, indent=1))
    if target["target_type"] == "aprilgrid" and any(q is not None for q in view_corners(ds, default_source(ds))):
        export_corners_csv(ds, out / "corners.csv")
    return out / "target.yaml"


def export_ocamcalib(dataset, out, source: str | None = None) -> Path:
    """OCamCalib's images, board description and a toolbox corner file; returns ``OUT/board.txt``."""
    import cv2

    ds = _dataset(dataset)
    cols, rows, square = _chessboard(ds)
    source = source or default_source(ds)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    corners = view_corners(ds, source)
    # X-major order, as the toolboxes list their board points
    order = [r * cols + c for c in range(cols) for r in range(rows)]
    board_mm = [[c * square * 1e3, r * square * 1e3, 0.0] for c in range(cols) for r in range(rows)]
    images, views = [], []
    for k, (v, q) in enumerate(zip(ds.views, corners)):
        if v.image is None:
            continue
        name = f"img{k + 1}.bmp"
        cv2.imwrite(str(out / name), _read_gray(ds, v))
        images.append(name)
        if q is None:
            continue
        keep = [i for i, pid in enumerate(order) if np.all(np.isfinite(q[pid]))]
        if not keep:
            continue
        views.append({"image": name, "view": v.index,
                      "pixels_xy_matlab_1based": [[float(q[order[i], 0] + 1.0), float(q[order[i], 1] + 1.0)]
                                                  for i in keep],
                      "board_points": [board_mm[i] for i in keep]})
    if not images:
        raise ConfigError(f"{ds.root}: no images to export (a points-only dataset)")
    doc = {"source": f"omnibench export of {ds.root}", "camera": ds.rig.get("camera", ds.rig.get("kind")),
           "images": images,
           "note": "pixels are (x, y) in MATLAB 1-based image coordinates (x along columns); "
                   "board points in millimetres",
           "corners_from": source,
           "squares": {"dX": square * 1e3, "dY": square * 1e3, "n_sq_x": cols + 1, "n_sq_y": rows + 1},
           "views": views}
    (out / "corners.json").write_text(json.dumps(doc, indent=1))
    board = (
        "# OCamCalib: answers to the toolbox's prompts\n"
        "basename: img\n"
        "image_format: b   # bmp\n"
        f"n_images: {len(images)}\n"
        f"squares_along_x: {cols + 1}   # squares, i.e. inner corners + 1\n"
        f"squares_along_y: {rows + 1}\n"
        f"square_size_mm: {square * 1e3:g}\n"
        f"inner_corners: {cols} x {rows}\n"
    )
    (out / "board.txt").write_text(board)
    return out / "board.txt"


def export_corners_csv(dataset, out_file, source: str | None = None) -> Path:
    """``corners.csv``: one row per observed corner (module docstring); returns its path."""
    ds = _dataset(dataset)
    cols = _grid_cols(ds.meta["target"]) or _chessboard(ds)[0]  # other kinds: _chessboard's error
    source = source or default_source(ds)
    pts = ds.points
    out_file = Path(out_file)
    out_file.parent.mkdir(parents=True, exist_ok=True)
    n_rows = 0
    with open(out_file, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["view", "image", "point_id", "col", "row", "x_m", "y_m", "z_m", "u_px", "v_px"])
        for v, q in zip(ds.views, view_corners(ds, source)):
            if q is None:
                continue
            for pid in np.flatnonzero(np.all(np.isfinite(q), axis=1)):
                x, y, z = pts[pid]
                w.writerow([v.index, v.image or "", int(pid), int(pid % cols), int(pid // cols),
                            repr(float(x)), repr(float(y)), repr(float(z)), repr(float(q[pid, 0])),
                            repr(float(q[pid, 1]))])
                n_rows += 1
    if n_rows == 0:
        raise ConfigError(f"{ds.root}: no {source} corners to write")
    return out_file


def read_corners_csv(path) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``{view: (point_ids (N,), object_points (N, 3), image_points (N, 2))}`` from a corners.csv."""
    path = Path(path)
    views: dict[int, list] = {}
    try:
        with open(path, newline="") as f:
            for i, row in enumerate(csv.DictReader(f), 2):
                try:
                    views.setdefault(int(row["view"]), []).append(
                        (int(row["point_id"]), float(row["x_m"]), float(row["y_m"]), float(row["z_m"]),
                         float(row["u_px"]), float(row["v_px"])))
                except (KeyError, TypeError, ValueError) as e:
                    raise ConfigError(f"{path}:{i}: malformed corners.csv row ({e})") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    out = {}
    for v, rows in sorted(views.items()):
        a = np.array(rows, dtype=float)
        out[v] = (a[:, 0].astype(int), a[:, 1:4], a[:, 4:6])
    return out


__all__ = ["CORNER_SOURCES", "export_corners_csv", "export_kalibr", "export_ocamcalib", "read_corners_csv",
           "view_corners"]


def write_observations_folder(observations, folder) -> Path:
    """What an external calibrator gets: ``Observations`` as a corners-only dataset folder.

    ``FOLDER/dataset.json`` (``omnibench.dataset/1``, ``"real": true``,
    ``q_obs`` per view, view indices kept in ``views[i].view``),
    ``FOLDER/corners.csv`` (:func:`export_corners_csv`), ``FOLDER/target.yaml``
    (Kalibr's target: checkerboard or aprilgrid; none for a ChArUco board,
    which Kalibr does not read) and, for chessboards, ``FOLDER/corners.json``
    (toolbox layout, as :func:`export_ocamcalib` writes it). No images: a
    method sees corners only. Any planar target of
    :mod:`omnibench.renderers.targets` whose points the observations match;
    a corner cube or circle grid is refused. Returns ``FOLDER/dataset.json``.
    """
    import yaml

    from omnibench.dataset import SCHEMA
    from omnibench.renderers.targets import kalibr_target, load_target

    from .ingest import dumps_compact

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    t = {k: v for k, v in observations.target.items() if k != "points"}
    kind = t.get("kind", "chessboard")
    if kind not in ("chessboard", "aprilgrid", "charuco"):
        raise ConfigError(f"target kind {kind!r}; only chessboards, AprilGrids and ChArUco boards are exported")
    target = load_target(t)
    pts, cols = target.points, _grid_cols(target.spec)
    views = []
    for v in observations.views:
        if np.any(v.point_ids >= len(pts)) or not np.allclose(pts[v.point_ids], v.object_points, atol=1e-9):
            raise ConfigError(f"view {v.view}: object points are not the {kind} target's")
        q = [None] * len(pts)
        for pid, (u, w) in zip(v.point_ids, v.image_points):
            q[int(pid)] = [float(u), float(w)]
        views.append({"view": int(v.view), "q_obs": q})
    doc = {"schema": SCHEMA, "real": True, "rig": {"kind": "observations", "mode": observations.mode},
           "central": None, "image_size": [int(x) for x in observations.image_size],
           "target": {**target.spec, "points": pts.tolist()},
           "views": views}
    (folder / "dataset.json").write_text(dumps_compact(doc))
    ds = load_dataset(folder)
    # corners.csv with the original view indices
    with open(folder / "corners.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["view", "image", "point_id", "col", "row", "x_m", "y_m", "z_m", "u_px", "v_px"])
        for v in observations.views:
            for pid, (x, y, z), (u, vv) in zip(v.point_ids, v.object_points, v.image_points):
                w.writerow([v.view, "", int(pid), int(pid % cols), int(pid // cols), repr(float(x)), repr(float(y)),
                            repr(float(z)), repr(float(u)), repr(float(vv))])
    if kind != "charuco":
        (folder / "target.yaml").write_text(yaml.safe_dump(kalibr_target(target.spec), sort_keys=False))
    if kind != "chessboard":
        return folder / "dataset.json"
    rows = int(t["inner_corners"][1])
    square = float(t["square_m"])
    order = [r * cols + c for c in range(cols) for r in range(rows)]
    tb_views = []
    for v, raw in zip(ds.views, doc["views"]):
        keep = [pid for pid in order if np.all(np.isfinite(v.q_obs[pid]))]
        tb_views.append({"image": f"view{raw['view']}", "view": raw["view"],
                         "pixels_xy_matlab_1based": [[float(v.q_obs[p, 0] + 1), float(v.q_obs[p, 1] + 1)]
                                                     for p in keep],
                         "board_points": [[float(pts[p, 0] * 1e3), float(pts[p, 1] * 1e3), 0.0] for p in keep]})
    (folder / "corners.json").write_text(json.dumps({
        "note": "pixels are (x, y) in MATLAB 1-based image coordinates (x along columns); board points in mm",
        "squares": {"dX": square * 1e3, "dY": square * 1e3, "n_sq_x": cols + 1, "n_sq_y": rows + 1},
        "views": tb_views}, indent=1))
    return folder / "dataset.json"


__all__ += ["write_observations_folder"]
