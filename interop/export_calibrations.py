"""``omnibench export-calibrations``: every calibration of a results table, in the files other tools read.

For each row of ``RESULTS/results.parquet`` (file stem
``<rig>__<mode>__<method>__rep<k>[__sigma<s>][__<split><n>-<i>]``):

=====================  ============================  =================================================
format                 file                          models
=====================  ============================  =================================================
OpenCV FileStorage     ``<stem>.opencv.yaml``        :data:`~.calibio.OPENCV_MODELS`
Kalibr camchain        ``<stem>.camchain.yaml``      :data:`~.calibio.KALIBR_MODELS` (no skew, no k3)
OCamCalib              ``<stem>.calib_results.txt``  ``scaramuzza`` (:mod:`~.ocamcalib_file`)
=====================  ============================  =================================================

Kalibr and OCamCalib files need the image size (the row's ``image_w`` /
``image_h``, else ``RESULTS/datasets/<rig>-rep<k>/dataset.json``). A row is
*skipped* when no file could be written for it: it is not ``ok``, no format
holds its model (``ucm-tilt-brown``, ``hyperbolic-noncentral``, ``splined``),
or every format that holds it refused it (Kalibr with a non-zero ``k3``, a
missing image size). ``OUT/index.csv`` lists every row: its stem, the files
written, and why it was skipped or which formats refused it.
"""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from omnibench.errors import ConfigError

from .calibio import KALIBR_MODELS, OPENCV_MODELS, write_camchain, write_opencv_yaml
from .ocamcalib_file import write_calib_results

INDEX_NAME = "index.csv"
_ROW_KEYS = ("rig", "obs_mode", "method", "model", "repetition", "sigma_px", "split", "status")


@dataclass(frozen=True)
class CalibrationFormat:
    """One file format: its name, file suffix, the models it holds and its writer ``(cal, path, size)``."""

    name: str
    suffix: str
    models: tuple[str, ...]
    needs_size: bool
    write: Callable


FORMATS: tuple[CalibrationFormat, ...] = (
    CalibrationFormat("OpenCV YAML", ".opencv.yaml", tuple(OPENCV_MODELS), False, write_opencv_yaml),
    CalibrationFormat("Kalibr camchain", ".camchain.yaml", tuple(KALIBR_MODELS), True, write_camchain),
    CalibrationFormat("OCamCalib calib_results.txt", ".calib_results.txt", ("scaramuzza",), True,
                      write_calib_results),
)


@dataclass
class RowExport:
    """What became of one results row: the files written and, per format that refused it, why."""

    stem: str
    row: dict
    files: list[str] = field(default_factory=list)
    refusals: list[str] = field(default_factory=list)

    @property
    def skipped(self) -> bool:
        return not self.files

    @property
    def reason(self) -> str:
        """Why no file was written (empty when some were)."""
        return "; ".join(self.refusals) if self.skipped else ""


@dataclass
class ExportReport:
    """Every row's :class:`RowExport`, the output folder and the index file."""

    rows: list[RowExport]
    out: Path
    index: Path

    @property
    def written(self) -> list[Path]:
        return [self.out / f for r in self.rows for f in r.files]

    @property
    def skipped(self) -> list[RowExport]:
        return [r for r in self.rows if r.skipped]

    @property
    def partial(self) -> list[RowExport]:
        """Rows written in some formats but refused by another that holds their model."""
        return [r for r in self.rows if r.files and r.refusals]


def _safe(s) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", str(s)).strip("-") or "x"


def _is_set(value) -> bool:
    return value is not None and value == value  # not None, not NaN


def _int(value) -> int:
    return int(value) if _is_set(value) else 0


def file_stem(row: dict) -> str:
    """``<rig>__<mode>__<method>__rep<k>[__sigma<s>][__<split><n>-<i>]`` of a results row."""
    rep = _int(row.get("repetition"))
    stem = "__".join(_safe(row.get(k)) for k in ("rig", "obs_mode", "method")) + f"__rep{rep}"
    if _is_set(row.get("sigma_px")) and row["sigma_px"]:
        stem += f"__sigma{row['sigma_px']:g}"
    split = row.get("split")
    if _is_set(split) and split != "main":
        stem += f"__{_safe(split)}{_int(row.get('cv_train_views'))}-{_int(row.get('cv_subset'))}"
    return stem


def image_size(row: dict, results_dir: Path) -> tuple[int, int] | None:
    """``(width, height)`` from the row, else from the run's dataset folder, else None."""
    if _is_set(row.get("image_w")) and _is_set(row.get("image_h")):
        return int(row["image_w"]), int(row["image_h"])
    ds_json = results_dir / "datasets" / f"{row.get('rig')}-rep{_int(row.get('repetition'))}" / "dataset.json"
    if ds_json.is_file():
        size = json.loads(ds_json.read_text()).get("image_size")
        return (int(size[0]), int(size[1])) if size else None
    return None


def _no_format_reason(model: str) -> str:
    held = sorted({m for f in FORMATS for m in f.models})
    return f"no file format holds model {model} (the formats hold {', '.join(held)})"


def _calibration(row: dict):
    """``(Calibration, "")`` of a results row, or ``(None, why not)``."""
    from omnibench.methods.base import Calibration

    try:
        params = json.loads(row.get("params") or "null")
    except (TypeError, json.JSONDecodeError):
        params = None
    if not isinstance(params, dict) or not params:
        return None, "no parameters in the row"
    try:
        return Calibration(method=str(row.get("method")), model=str(row.get("model")), params=params), ""
    except (KeyError, ValueError, TypeError) as e:  # ConfigError is a ValueError
        return None, f"parameters that do not fit model {row.get('model')}: {type(e).__name__}: {e}"


def export_row(row: dict, results_dir: Path, out: Path, stem: str) -> RowExport:
    """Write one results row in every format that holds its model; record what was refused and why."""
    rec = RowExport(stem=stem, row={k: row.get(k) for k in _ROW_KEYS})
    status, model = row.get("status"), str(row.get("model"))
    formats = [f for f in FORMATS if model in f.models]
    if status != "ok":
        why = row.get("reason")
        rec.refusals.append(f"status {status}" + (f": {why}" if _is_set(why) and why else ""))
        return rec
    if not formats:
        rec.refusals.append(_no_format_reason(model))
        return rec
    cal, why = _calibration(row)
    if cal is None:
        rec.refusals.append(why)
        return rec
    size = image_size(row, results_dir)
    for fmt in formats:
        if fmt.needs_size and size is None:
            rec.refusals.append(f"{fmt.name}: no image size (image_w/image_h, or datasets/<rig>-rep<k>/dataset.json)")
            continue
        try:
            rec.files.append(fmt.write(cal, out / f"{stem}{fmt.suffix}", size).name)
        except ConfigError as e:  # the writers' messages mostly name their format already
            msg = str(e)
            rec.refusals.append(msg if msg.startswith(fmt.name.split()[0]) else f"{fmt.name}: {msg}")
    return rec


def write_index(rows: list[RowExport], path: Path) -> Path:
    """``index.csv``: one line per results row (stem, row keys, files written, skipped reason, refusals)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["stem", *_ROW_KEYS, "files", "skipped", "reason", "refused_by"])
        for r in rows:
            refused_by = "; ".join(r.refusals) if r.files else ""
            w.writerow([r.stem, *(r.row.get(k) for k in _ROW_KEYS), " ".join(r.files), int(r.skipped), r.reason,
                        refused_by])
    return path


def _read_results(results_dir: Path):
    import pandas as pd

    table = results_dir / "results.parquet"
    if not table.is_file():
        raise ConfigError(f"{results_dir}: no results.parquet")
    df = pd.read_parquet(table)
    if "status" not in df or "params" not in df:
        raise ConfigError(f"{table}: no status/params columns")
    return df


def _unique(stem: str, used: set[str]) -> str:
    k, candidate = 2, stem
    while candidate in used:
        candidate, k = f"{stem}__{k}", k + 1
    used.add(candidate)
    return candidate


def export_calibrations(results_dir, out) -> ExportReport:
    """Every row of ``results_dir/results.parquet`` in the formats that hold it; writes ``out/index.csv``."""
    results_dir, out = Path(results_dir), Path(out)
    df = _read_results(results_dir)
    out.mkdir(parents=True, exist_ok=True)
    used: set[str] = set()  # stems of rows that write files: two such rows never share a file name
    rows = [export_row(row, results_dir, out,
                       _unique(file_stem(row), used) if row.get("status") == "ok" else file_stem(row))
            for row in df.to_dict("records")]
    return ExportReport(rows=rows, out=out, index=write_index(rows, out / INDEX_NAME))


__all__ = ["FORMATS", "INDEX_NAME", "CalibrationFormat", "ExportReport", "RowExport", "export_calibrations",
           "export_row", "file_stem", "image_size", "write_index"]
