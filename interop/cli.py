"""The interop subcommands of ``omnibench``: ingest, export, export-calibrations, convert-calibration.

``omnibench.bench.cli`` imports this module and calls :func:`add_parsers`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from omnibench.errors import ConfigError


def _cmd_ingest(args) -> int:
    from .ingest import ingest

    say = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    path = ingest(args.folder, args.board, args.square_mm * 1e-3, args.out, corners=args.corners,
                  detect=not args.no_detect, q_obs_source=args.q_obs, camera=args.camera,
                  copy_images=args.copy_images, log=say)
    block = json.loads(path.read_text())["ingest"]
    detection, skipped = block["detection"], block.get("skipped_images") or []
    line = f"wrote {path}: {detection['images']} images"
    if skipped:
        line += f" ({len(skipped)} unreadable skipped: {', '.join(x['image'] for x in skipped)})"
    if detection["detected"] is not None:
        line += (f", omnibench detected the board in {detection['detected']} "
                 f"({100 * detection['detected_fraction']:.0f} %)")
    if detection["rms_to_toolbox_px"] is not None:
        line += (f"; {detection['corners_compared']} corners, {detection['rms_to_toolbox_px']:.3f} px RMS "
                 f"(median {detection['median_to_toolbox_px']:.3f} px) from the toolbox's")
    print(line)
    return 0


def _cmd_export(args) -> int:
    from .export import export_corners_csv, export_kalibr, export_ocamcalib

    if args.format == "kalibr":
        path = export_kalibr(args.dataset, args.out)
    elif args.format == "ocamcalib":
        path = export_ocamcalib(args.dataset, args.out, source=args.corners)
    else:
        out = Path(args.out)
        path = export_corners_csv(args.dataset, out if out.suffix == ".csv" else out / "corners.csv",
                                  source=args.corners)
    print(f"wrote {path}")
    return 0


def _shorten(text: str, limit: int = 200) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def export_calibrations(results_dir, out):
    """See :func:`omnibench.interop.export_calibrations.export_calibrations` (kept here for callers)."""
    from .export_calibrations import export_calibrations as export

    return export(results_dir, out)


def _cmd_export_calibrations(args) -> int:
    report = export_calibrations(args.results, args.out)
    for r in report.skipped:
        print(f"skipped {r.stem}: {_shorten(r.reason)}", file=sys.stderr)
    for r in report.partial:
        print(f"{r.stem}: wrote {' '.join(r.files)}; not written: {_shorten('; '.join(r.refusals))}",
              file=sys.stderr)
    n_rows, n_skipped = len(report.rows), len(report.skipped)
    print(f"wrote {len(report.written)} files for {n_rows - n_skipped} of {n_rows} rows to {report.out}; "
          f"skipped {n_skipped} rows (listed above with the reason, and in {report.index})")
    return 0


def _cmd_convert(args) -> int:
    from .calibio import read_calibration, write_camchain, write_opencv_yaml
    from .ocamcalib_file import write_calib_results

    cal = read_calibration(args.input)
    size = cal.info.get("image_size")
    if args.to == "opencv":
        path = write_opencv_yaml(cal, args.out, size)
    else:
        if size is None:
            what = "a camchain needs (resolution)" if args.to == "kalibr" else "calib_results.txt needs"
            raise ConfigError(f"{args.input}: no image size, which {what}")
        writer = write_camchain if args.to == "kalibr" else write_calib_results
        path = writer(cal, args.out, size)
    print(f"wrote {path} ({cal.model})")
    return 0


def add_parsers(sub) -> None:
    r = sub.add_parser(
        "ingest", help="turn a folder of real calibration images into a dataset folder (no ground truth)",
        description="Write an omnibench.dataset/1 folder with \"real\": true for a folder of chessboard images "
        "(FOLDER or FOLDER/images): the board's target points, one view per image (referenced by relative "
        "path), and observed corners q_obs from omnibench's detector or from a toolbox corner file. With "
        "both, dataset.json's \"ingest\" block records the detection rate and the RMS distance between "
        "omnibench's corners and the toolbox's. An unreadable image is skipped (named on stderr and in "
        "\"ingest\".\"skipped_images\"); with detected corners, a board found in no image is an error (exit 2) "
        "and in under 20 % of them a warning, both trying --board (COLS-1)x(ROWS-1) in case squares were counted.")
    r.add_argument("folder", help="folder of images (or holding an images/ folder)")
    r.add_argument("--board", required=True, metavar="COLSxROWS",
                   help="inner corners of the chessboard, as OpenCV counts them (a board of 9 x 7 squares "
                   "has 8x6 inner corners); COLS along the target's x axis")
    r.add_argument("--square-mm", type=float, required=True, metavar="S", help="side of one square, millimetres")
    r.add_argument("--out", required=True, help="dataset folder to write")
    r.add_argument("--corners", metavar="corners.json",
                   help="toolbox corner file (pixels_xy_matlab_1based, board_points in mm; as in ../shared/real)")
    r.add_argument("--q-obs", choices=("toolbox", "detected"),
                   help="which corners become q_obs (default: toolbox with --corners, else detected)")
    r.add_argument("--no-detect", action="store_true", help="do not run omnibench's detector (toolbox corners only)")
    r.add_argument("--camera", help="free-text camera description for the rig block")
    r.add_argument("--copy-images", action="store_true",
                   help="copy the images into OUT/images instead of referencing them by relative path")
    r.add_argument("--quiet", action="store_true", help="no per-image lines")
    r.set_defaults(func=_cmd_ingest)

    r = sub.add_parser(
        "export", help="export a dataset for external calibrators (Kalibr, OCamCalib, corners.csv)",
        description="kalibr: OUT/cam0/<ns>.png + OUT/target.yaml (checkerboard); ocamcalib: OUT/img<k>.bmp + "
        "OUT/board.txt + OUT/corners.json (toolbox layout); csv: OUT/corners.csv (one row per corner).")
    r.add_argument("dataset", help="dataset folder (omnibench.dataset/1)")
    r.add_argument("--format", required=True, choices=("kalibr", "ocamcalib", "csv"))
    r.add_argument("--out", required=True, help="output folder (csv: a folder or a .csv file)")
    r.add_argument("--corners", choices=("q_obs", "q_true", "q_toolbox", "q_detected"),
                   help="which corners to write (default: q_obs, or q_true for a synthetic dataset)")
    r.set_defaults(func=_cmd_export)

    r = sub.add_parser(
        "export-calibrations",
        help="write every calibration of a results folder as OpenCV YAML / Kalibr camchain / OCamCalib file",
        description="For each ok row of RESULTS/results.parquet: <rig>__<mode>__<method>__rep<k>.opencv.yaml "
        "(models OpenCV has: omnidir, fisheye, pinhole), .camchain.yaml (models Kalibr knows: omni, ds, eucm, "
        "pinhole-equi, pinhole-radtan, pinhole-fov) and .calib_results.txt (OCamCalib: scaramuzza). Rows with "
        "no file (not ok, a model no format holds, refused) are listed on stderr with the reason; OUT/index.csv "
        "lists every row, its files and why it was skipped.")
    r.add_argument("results", help="folder holding results.parquet")
    r.add_argument("--out", required=True, help="output folder")
    r.set_defaults(func=_cmd_export_calibrations)

    r = sub.add_parser(
        "convert-calibration",
        help="convert a calibration between OpenCV FileStorage YAML, Kalibr camchain and OCamCalib's file",
        description="Read an OpenCV FileStorage YAML (omnidir, fisheye or pinhole keys), a Kalibr camchain or "
        "OCamCalib's calib_results.txt (scaramuzza, d = e = 0) and write it in the format --to names, where "
        "that format holds the model (ocamcalib: scaramuzza only).")
    r.add_argument("input", help="calibration file (format recognised from the content)")
    r.add_argument("--to", required=True, choices=("opencv", "kalibr", "ocamcalib"))
    r.add_argument("--out", required=True, help="file to write")
    r.set_defaults(func=_cmd_convert)


__all__ = ["add_parsers", "export_calibrations"]
