"""A calibration to and from the files other tools read: OpenCV FileStorage YAML, Kalibr camchain YAML.

(OCamCalib's ``calib_results.txt``, for the ``scaramuzza`` model: :mod:`omnibench.interop.ocamcalib_file`;
:func:`read_calibration` reads all three.)

OpenCV FileStorage YAML (written and read with ``cv2.FileStorage``, so the
file is exactly what OpenCV's own samples produce):

- Mei / unified (``mei``, and ``ucm`` written with zero distortion): the keys
  of opencv_contrib's ``omni_calibration`` sample: ``camera_matrix`` (3x3,
  skew at ``[0, 1]``), ``distortion_coefficients`` (1x4: ``k1 k2 p1 p2``),
  ``xi`` (a real), ``flags``, ``rms``;
- Kannala-Brandt (``kannala-brandt``): the keys of OpenCV's
  ``camera_calibration`` tutorial with ``fisheye_model: 1``:
  ``camera_matrix``, ``distortion_coefficients`` (4x1: ``k1..k4``);
- pinhole (``pinhole-radtan``, ``pinhole-rational``): the same tutorial's
  keys with ``fisheye_model: 0``, ``distortion_coefficients`` 1x5
  (``k1 k2 p1 p2 k3``) or 1x8 (``... k4 k5 k6``), as ``calibrateCamera``
  returns them.

Both also get ``image_width``, ``image_height``, and, when the calibration
has training poses, ``extrinsic_parameters`` (one row ``rvec | tvec`` per
view, OpenCV's layout; translations in metres) with ``omnibench_views`` (the
dataset view index of each row), and ``omnibench_model`` (the model name, so
that ``ucm`` comes back as ``ucm``). Reading needs only ``camera_matrix`` and
``distortion_coefficients`` (plus ``xi`` for omnidir or ``fisheye_model``).

Kalibr camchain YAML (``cam0:`` with ``camera_model``, ``intrinsics``,
``distortion_model``, ``distortion_coeffs``, ``resolution``, ``rostopic``),
for the models Kalibr knows (:data:`KALIBR_MODELS`):

=================  ============  ===========================  ================
omnibench model    camera_model  intrinsics                   distortion
=================  ============  ===========================  ================
mei                omni          xi fu fv pu pv               radtan k1 k2 r1 r2
ucm                omni          xi fu fv pu pv               none
kannala-brandt     pinhole       fu fv pu pv                  equidistant k1..k4
double-sphere      ds            xi alpha fu fv pu pv         none
eucm               eucm          alpha beta fu fv pu pv       none
pinhole-radtan     pinhole       fu fv pu pv                  radtan k1 k2 r1 r2
fov                pinhole       fu fv pu pv                  fov w
=================  ============  ===========================  ================

Kalibr has no skew and no ``k3``: a ``mei`` calibration with a non-zero
``s`` or a ``pinhole-radtan`` one with a non-zero ``k3`` is refused (and
both read back as 0). Kalibr's ``omni`` with ``none`` reads back as ``ucm``
when that model is registered, else as ``mei`` with zero distortion. The conversions work on
``(model name, params)`` so that they do not need the model registered;
:func:`read_calibration` builds a :class:`~omnibench.methods.base.Calibration`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from omnibench.errors import ConfigError

# omnibench model -> (camera_model, intrinsics names, distortion_model, distortion names,
#                     parameters Kalibr lacks, which must be 0)
KALIBR_MODELS: dict[str, tuple[str, tuple[str, ...], str, tuple[str, ...], tuple[str, ...]]] = {
    "mei": ("omni", ("xi", "fx", "fy", "cx", "cy"), "radtan", ("k1", "k2", "p1", "p2"), ("s",)),
    "ucm": ("omni", ("xi", "fx", "fy", "cx", "cy"), "none", (), ()),
    "kannala-brandt": ("pinhole", ("fx", "fy", "cx", "cy"), "equidistant", ("k1", "k2", "k3", "k4"), ()),
    "double-sphere": ("ds", ("xi", "alpha", "fx", "fy", "cx", "cy"), "none", (), ()),
    "eucm": ("eucm", ("alpha", "beta", "fx", "fy", "cx", "cy"), "none", (), ()),
    "pinhole-radtan": ("pinhole", ("fx", "fy", "cx", "cy"), "radtan", ("k1", "k2", "p1", "p2"), ("k3",)),
    "fov": ("pinhole", ("fx", "fy", "cx", "cy"), "fov", ("w",), ()),
}
OPENCV_MODELS = ("mei", "ucm", "kannala-brandt", "pinhole-radtan", "pinhole-rational")
_PINHOLE_D = {"pinhole-radtan": ("k1", "k2", "p1", "p2", "k3"),
              "pinhole-rational": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")}
_SKEW_TOL = 1e-9


def _need(params: dict, names, model: str, fmt: str) -> list[float]:
    missing = [n for n in names if n not in params]
    if missing:
        raise ConfigError(f"{fmt}: {model} parameters lack {', '.join(missing)}")
    return [float(params[n]) for n in names]


# ---------------------------------------------------------------- Kalibr camchain


def to_camchain(model: str, params: dict, resolution, rostopic: str = "/cam0/image_raw") -> dict:
    """A Kalibr camchain document ``{"cam0": {...}}`` for one camera."""
    if model not in KALIBR_MODELS:
        raise ConfigError(f"Kalibr camchain: no Kalibr model for {model!r}; Kalibr knows "
                          f"{', '.join(KALIBR_MODELS)}")
    camera_model, intr, dist_model, dist, zeros = KALIBR_MODELS[model]
    for z in zeros:
        if abs(float(params.get(z, 0.0))) > _SKEW_TOL:
            raise ConfigError(f"Kalibr camchain: Kalibr's {camera_model}-{dist_model} has no {z}, this {model} "
                              f"calibration has {z} = {params[z]}")
    cam = {
        "camera_model": camera_model,
        "intrinsics": _need(params, intr, model, "Kalibr camchain"),
        "distortion_model": dist_model,
        "distortion_coeffs": _need(params, dist, model, "Kalibr camchain") if dist else [],
        "resolution": [int(resolution[0]), int(resolution[1])],
        "rostopic": rostopic,
    }
    return {"cam0": cam}


def from_camchain(doc: dict, camera: str = "cam0", registered=None) -> tuple[str, dict, tuple[int, int] | None]:
    """``(model, params, resolution)`` of one camera of a camchain document.

    registered: the model names available (default: the MODELS registry);
    used to read ``omni`` + ``none`` as ``ucm`` when there is one.
    """
    if registered is None:
        from omnibench.methods.models import MODELS

        registered = MODELS.names()
    if not isinstance(doc, dict) or camera not in doc:
        raise ConfigError(f"Kalibr camchain: no camera {camera!r} (found {', '.join(map(str, doc or {})) or 'none'})")
    cam = doc[camera]
    try:
        camera_model = str(cam["camera_model"])
        intr = [float(x) for x in cam["intrinsics"]]
        dist_model = str(cam.get("distortion_model", "none"))
        dist = [float(x) for x in cam.get("distortion_coeffs", []) or []]
    except (KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"Kalibr camchain: {camera} needs camera_model, intrinsics and distortion ({e})") from None
    if camera_model == "omni" and dist_model == "none" and "ucm" not in registered:
        camera_model, dist_model, dist = "omni", "radtan", [0.0, 0.0, 0.0, 0.0]
    matches = [m for m, (cm, _, dm, _, _) in KALIBR_MODELS.items() if cm == camera_model and dm == dist_model]
    if not matches:
        known = ", ".join(f"{cm}-{dm}" for cm, _, dm, _, _ in KALIBR_MODELS.values())
        raise ConfigError(f"Kalibr camchain: {camera} is {camera_model}-{dist_model}; omnibench reads {known}")
    model = matches[0]
    _, intr_names, _, dist_names, zeros = KALIBR_MODELS[model]
    if len(intr) != len(intr_names) or len(dist) != len(dist_names):
        raise ConfigError(f"Kalibr camchain: {camera_model}-{dist_model} takes {len(intr_names)} intrinsics and "
                          f"{len(dist_names)} distortion coefficients, got {len(intr)} and {len(dist)}")
    params = dict(zip(intr_names, intr)) | dict(zip(dist_names, dist)) | {z: 0.0 for z in zeros}
    res = cam.get("resolution")
    return model, params, (int(res[0]), int(res[1])) if res else None


def write_camchain(calibration, path, resolution) -> Path:
    import yaml

    path = Path(path)
    doc = to_camchain(calibration.model, calibration.params, resolution)
    path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    return path


def read_camchain(path, camera: str = "cam0") -> tuple[str, dict, tuple[int, int] | None]:
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: malformed YAML: {e}") from None
    try:
        return from_camchain(doc, camera)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


# ---------------------------------------------------------------- OpenCV FileStorage


def write_opencv_yaml(calibration, path, image_size=None, rms: float | None = None, flags: int = 0) -> Path:
    """OpenCV FileStorage YAML of a calibration whose model OpenCV has (:data:`OPENCV_MODELS`; module docstring)."""
    import cv2

    from omnibench.conventions import matrix_to_rotvec

    model, p = calibration.model, calibration.params
    if model not in OPENCV_MODELS:
        raise ConfigError(f"OpenCV YAML: OpenCV has no model for {model!r}; it writes {', '.join(OPENCV_MODELS)}")
    path = Path(path)
    K = np.array([[p["fx"], p.get("s", 0.0), p["cx"]], [0.0, p["fy"], p["cy"]], [0.0, 0.0, 1.0]])
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        if image_size is not None:
            fs.write("image_width", int(image_size[0]))
            fs.write("image_height", int(image_size[1]))
        fs.write("flags", int(flags))
        if model == "kannala-brandt" or model in _PINHOLE_D:
            fs.write("fisheye_model", int(model == "kannala-brandt"))
        fs.write("camera_matrix", K)
        if model == "kannala-brandt":
            fs.write("distortion_coefficients", np.array([[p[k]] for k in ("k1", "k2", "k3", "k4")], dtype=float))
        elif model in _PINHOLE_D:
            fs.write("distortion_coefficients", np.array([[p[k] for k in _PINHOLE_D[model]]], dtype=float))
        else:
            D = [p.get(k, 0.0) for k in ("k1", "k2", "p1", "p2")]
            fs.write("distortion_coefficients", np.array([D], dtype=float))
            fs.write("xi", float(p["xi"]))
        poses = calibration.T_cam_target
        if poses:
            ids = sorted(poses)
            rows = [np.concatenate([matrix_to_rotvec(poses[i][:3, :3]), poses[i][:3, 3]]) for i in ids]
            fs.write("extrinsic_parameters", np.array(rows, dtype=float))
            fs.write("omnibench_views", np.array([ids], dtype=np.int32))
        if rms is not None:
            fs.write("rms", float(rms))
        fs.write("omnibench_model", model)
    finally:
        fs.release()
    return path


def read_opencv_yaml(path):
    """``(model, params, image_size or None, T_cam_target)`` from an OpenCV FileStorage file."""
    import cv2

    from omnibench.conventions import make_T, rotvec_to_matrix

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:  # the Python binding raises SystemError around a parse error
        cause = e.__cause__ or e.__context__ or e
        why = (str(cause).strip().splitlines() or [type(cause).__name__])[-1]
        raise ConfigError(f"{path}: not an OpenCV FileStorage file ({why})") from None
    try:
        if not fs.isOpened():
            raise ConfigError(f"{path}: not an OpenCV FileStorage file")
        K = fs.getNode("camera_matrix").mat()
        D = fs.getNode("distortion_coefficients").mat()
        if K is None or K.shape != (3, 3) or D is None:
            raise ConfigError(f"{path}: needs camera_matrix (3x3) and distortion_coefficients")
        D = np.ravel(D).astype(float)
        xi_node, fisheye_node, model_node = fs.getNode("xi"), fs.getNode("fisheye_model"), fs.getNode("omnibench_model")
        named = model_node.string() if not model_node.empty() else ""
        base = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
        if not xi_node.empty():
            if len(D) != 4:
                raise ConfigError(f"{path}: omnidir distortion_coefficients must hold k1 k2 p1 p2, got {len(D)}")
            xi = float(xi_node.real()) if xi_node.isReal() or xi_node.isInt() else float(np.ravel(xi_node.mat())[0])
            params = base | {"xi": xi}
            if named == "ucm" and not np.any(D):
                model = "ucm"
            else:
                model = "mei"
                params |= {"k1": D[0], "k2": D[1], "p1": D[2], "p2": D[3], "s": K[0, 1]}
        elif not fisheye_node.empty() and int(fisheye_node.real()) == 1:
            if len(D) != 4:
                raise ConfigError(f"{path}: fisheye distortion_coefficients must hold k1..k4, got {len(D)}")
            model = "kannala-brandt"
            params = base | {"k1": D[0], "k2": D[1], "k3": D[2], "k4": D[3]}
            if abs(K[0, 1]) > _SKEW_TOL:
                raise ConfigError(f"{path}: omnibench's kannala-brandt has no skew (camera_matrix[0][1] = {K[0, 1]})")
        else:
            by_len = {len(v): k for k, v in _PINHOLE_D.items()}
            if len(D) not in by_len and len(D) != 4:
                raise ConfigError(f"{path}: a pinhole calibration with {len(D)} distortion coefficients; omnibench "
                                  "reads 4 or 5 (pinhole-radtan) and 8 (pinhole-rational)")
            model = by_len.get(len(D), "pinhole-radtan")
            names = _PINHOLE_D[model]
            D = np.concatenate([D, np.zeros(len(names) - len(D))])
            params = base | dict(zip(names, D))
            if abs(K[0, 1]) > _SKEW_TOL:
                raise ConfigError(f"{path}: omnibench's {model} has no skew (camera_matrix[0][1] = {K[0, 1]})")
        w, h = fs.getNode("image_width"), fs.getNode("image_height")
        size = (int(w.real()), int(h.real())) if not w.empty() and not h.empty() else None
        poses = {}
        E, V = fs.getNode("extrinsic_parameters").mat(), fs.getNode("omnibench_views").mat()
        if E is not None and V is not None and E.shape[0] == np.ravel(V).size:
            for i, row in zip(np.ravel(V).astype(int), np.asarray(E, dtype=float)):
                poses[int(i)] = make_T(rotvec_to_matrix(row[:3]), row[3:6])
    finally:
        fs.release()
    return model, {k: float(v) for k, v in params.items()}, size, poses


# ---------------------------------------------------------------- either


def read_calibration(path, method: str = "imported"):
    """A :class:`~omnibench.methods.base.Calibration` from an OpenCV YAML, a Kalibr camchain or an OCamCalib file.

    The format is recognised from the content: a camchain has a ``cam0:``
    entry; OCamCalib's ``calib_results.txt`` starts with its direct-polynomial
    comment (:mod:`omnibench.interop.ocamcalib_file`); anything else is read
    with ``cv2.FileStorage``.
    """
    from omnibench.methods.base import Calibration

    from .ocamcalib_file import looks_like_calib_results, read_calib_results_calibration

    path = Path(path)
    text = path.read_text(errors="replace") if path.is_file() else ""
    if looks_like_calib_results(text):
        return read_calib_results_calibration(path, method=method)
    if any(line.startswith("cam0:") for line in text.splitlines()):
        model, params, size = read_camchain(path)
        poses, fmt = {}, "kalibr-camchain"
    else:
        model, params, size, poses = read_opencv_yaml(path)
        fmt = "opencv-yaml"
    cal = Calibration(method=method, model=model, params=params, T_cam_target=poses, views_used=sorted(poses),
                      info={"imported_from": str(path), "format": fmt, "image_size": size})
    return cal


__all__ = ["KALIBR_MODELS", "OPENCV_MODELS", "from_camchain", "read_calibration", "read_camchain",
           "read_opencv_yaml", "to_camchain", "write_camchain", "write_opencv_yaml"]
