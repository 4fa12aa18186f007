"""Real image sets and the calibration ecosystem: ingest, export, import.

The chessboard detector for real omnidirectional images (lens-circle mask,
contrast normalisation, perspective patches, corner checks) lives in the
detection room: :mod:`omnibench.detect.real_chessboard`.

- :mod:`.ingest`: a folder of real images (plus, optionally, a toolbox's
  ``corners.json``) to an ``omnibench.dataset/1`` folder with ``"real": true``.
- :mod:`.export`: a dataset to Kalibr-, OCamCalib- and CSV-style folders.
- :mod:`.calibio`: a :class:`~omnibench.methods.base.Calibration` to and from
  OpenCV FileStorage YAML and Kalibr camchain YAML.
- :mod:`.ocamcalib_file`: a ``scaramuzza`` calibration to and from OCamCalib's
  ``calib_results.txt``.
- :mod:`.export_calibrations`: every calibration of a results table in those
  formats, with an index that lists each row written or skipped and why.
- :mod:`.cli`: ``omnibench ingest``, ``export``, ``export-calibrations`` and
  ``convert-calibration``.
"""
