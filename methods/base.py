"""The method interface: every calibrator, ours or a peer's, derives from :class:`Method`.

A method is a class deriving from :class:`Method` that sets ``name`` (the
registry and CLI name), ``model`` (the camera model it estimates, a key of
:data:`~omnibench.methods.models.MODELS`) and ``description`` (one line, for
``omnibench methods``), and implements one call::

    calibrate(observations: Observations) -> Calibration

Everything else has a documented default in :class:`Method` (``needs``,
``min_views``, ``solver``, ``criterion``, ``version``, ``max_angle_deg``, ``fixed_at_zero``,
:meth:`~Method.skip`, :meth:`~Method.from_table`,
:meth:`~Method.code_identity`); the runner, the evaluation and the CLI read
them directly. Failures raise :class:`~omnibench.errors.CalibrationFailed`
with a reason; the runner records it. A method never sees the rig.

How to add a method:

1. Create ``methods/<name>.py`` with one class deriving from :class:`Method`;
   set ``name``, ``model`` (a registered camera model) and ``description``;
   override only the defaults that differ (``needs``, ``min_views``,
   ``solver``, ...; see :class:`Method`). Options of the method are
   keyword arguments of ``__init__``: a suite's ``[[methods]]`` table passes
   them (unknown keys are a ConfigError listing the valid ones).
2. In ``calibrate``, start with ``views, skipped =
   self.usable_views(observations, min_points)`` and end with
   ``return self.result(observations, params, poses, info)``: the shared
   prologue (enough views with enough corners, or CalibrationFailed) and
   epilogue (the :class:`Calibration`, with its training RMSE in ``info``).
3. Register it with ``@METHODS.register(name)`` above the class and import the
   module in ``methods/__init__.py``.
4. Run ``tests/test_methods.py``: it calibrates every registered method on
   exact synthetic observations of its own model (the model's
   ``calibration_example``) and checks the fit; a method whose ``skip``
   gives a reason on them is skipped with that reason. ``omnibench methods``
   now lists it.
5. To benchmark it, add its name to a suite's ``methods`` (e.g.
   ``bench/suites/quick.toml``) and re-record that suite's baseline
   (``omnibench baseline SUITE --out results/baselines/<suite>.parquet``):
   until then ``omnibench check --strict`` fails on its new rows.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from omnibench.errors import CalibrationFailed, ConfigError
from omnibench.observations import Observations, ViewObservation

from .common import split_views, training_rmse
from .models import MODELS, CameraModel


class Method:
    """Base of every registered method: the defaults of every optional attribute, the skip hook,
    the shared prologue and epilogue of ``calibrate``.

    Subclasses set ``name``, ``model`` and ``description`` and implement
    :meth:`calibrate`; the class attributes below are the defaults.
    """

    #: the registry and CLI name (``external`` takes it per instance, from the suite)
    name: str = ""
    #: the camera model it estimates, a key of :data:`~omnibench.methods.models.MODELS` (``external``: per
    #: instance, what it was told or read)
    model: str = ""
    #: one line, for ``omnibench methods``
    description: ClassVar[str] = ""
    #: declared priors: names that must be keys of ``Observations.priors`` (the runner skips the method with a
    #: reason where they are missing). Default: a planar target, since most calibrators start from board
    #: homographies; a method that works with any target sets ``()``
    needs: ClassVar[tuple[str, ...]] = ("planar_target",)
    #: the fewest training views it can calibrate from (an instance may lower it, e.g. a single-image option)
    min_views: int = 3
    #: how it solves and what it minimises, one line each, for the report's method table ("": not said)
    solver: ClassVar[str] = ""
    criterion: ClassVar[str] = ""
    #: part of the calibration cache key: bump it to re-run cached results when the code's meaning changed
    #: in a way its import closure does not show
    version: ClassVar[str] = "1"
    #: the largest angle off the optical axis (degrees) at which it can use corners where that is narrower
    #: than its model's domain (cv2.fisheye projects through x / z); None: the model's domain.
    #: ``tests/test_methods.py`` keeps its synthetic corners inside it
    max_angle_deg: ClassVar[float | None] = None
    #: parameters of its model it does not estimate and returns as 0 (cv2.omnidir's fixed skew); the
    #: synthetic scene of ``tests/test_methods.py`` has them at 0
    fixed_at_zero: ClassVar[tuple[str, ...]] = ()

    def calibrate(self, observations: Observations) -> "Calibration":
        """A :class:`Calibration` of ``self.model`` from ``observations``; CalibrationFailed with a reason."""
        raise NotImplementedError(f"{type(self).__name__} does not implement calibrate")

    def skip(self, priors: dict) -> str | None:
        """Why this method cannot run here on observations that supply ``priors``, or None.

        The runner records the reason in a ``skipped`` row instead of running
        the task. Default: the declared ``needs`` that ``priors`` lacks. A
        method that also needs a peer package (mrcal) or a prior of one kind
        (a hyperboloidal mirror) overrides it, starting with
        ``super().skip(priors)``.
        """
        missing = [n for n in self.needs if n not in priors]
        return f"needs {', '.join(missing)}, which this rig or target cannot supply" if missing else None

    @classmethod
    def from_table(cls, table: dict) -> "Method":
        """The instance a suite's ``[[methods]]`` table describes (see :func:`build_method`).

        Default: the keys other than ``name`` and ``kind`` are keyword
        arguments of the constructor; an unknown key is a ConfigError that
        lists the valid ones. A method with other fields (``external``)
        overrides it.
        """
        kwargs = {k: v for k, v in table.items() if k not in ("name", "kind")}
        valid = [n for n, p in inspect.signature(cls.__init__).parameters.items()
                 if n != "self" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        bad = sorted(set(kwargs) - set(valid))
        if bad:
            raise ConfigError(f"method {cls.name!r} has no option {bad[0]!r}; valid: {', '.join(valid) or 'none'}",
                              bad[0])
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"method {cls.name!r}: {e}", None) from None

    def code_identity(self) -> str:
        """What the method runs beyond its import closure, for the cache key ("": nothing; ``external``: its
        command's files)."""
        return ""

    def extra_residuals(self, calibration: "Calibration", observations: Observations) -> tuple:
        """The residual blocks its fit had beside the boards' reprojection (the least-squares room's
        ``ExtraResiduals``: e.g. jeng-tsai-2008's rim ring), for the re-linearisation of its result
        (``methods/uncertainty.py``); default none."""
        return ()

    # -- the shared prologue and epilogue of calibrate ---------------------------------------
    def usable_views(self, observations: Observations, min_points: int):
        """``(views, skipped)``: the views with at least ``min_points`` corners and ``[(view id, reason)]``
        for the others; CalibrationFailed when fewer than ``min_views`` remain."""
        views, skipped = split_views(observations, min_points)
        if len(views) < self.min_views:
            raise CalibrationFailed(f"{self.name}: {len(views)} usable views, need {self.min_views}", stage="data")
        return views, skipped

    def result(self, observations: Observations, params, poses: dict, info: dict,
               views_used: list[int] | None = None, model: str | None = None) -> "Calibration":
        """The :class:`Calibration` of ``model`` (default ``self.model``), with its training RMSE.

        params: by name, or a vector in the model's ``param_names`` order;
        poses: ``{view id: T_cam_target}``; views_used: default the posed
        views, in order. ``info`` gains ``rmse_train_px`` and
        ``corners_outside_domain`` (:func:`~omnibench.methods.common.training_rmse`).
        """
        model = model or self.model
        if not isinstance(params, dict):
            params = MODELS.get(model).params_to_dict(params)
        cal = Calibration(method=self.name, model=model, params=params, T_cam_target=poses,
                          views_used=list(poses) if views_used is None else views_used, info=info)
        cal.info["rmse_train_px"], cal.info["corners_outside_domain"] = training_rmse(cal, observations)
        return cal


@dataclass
class Calibration:
    """The result of a calibration: a camera model with parameters.

    method: the method's name; model: the camera model's name.
    params: parameters by name (``fx fy cx cy ...``; pixels, radians).
    T_cam_target: training poses by dataset view index (4x4, see
      :mod:`omnibench.conventions`).
    views_used: dataset view indices the method actually used (OpenCV's
      omnidir silently drops some: this says which).
    info: anything else worth recording (iterations, the tool's own RMS,
      dropped views with reasons).
    """

    method: str
    model: str
    params: dict[str, float]
    T_cam_target: dict[int, np.ndarray] = field(default_factory=dict)
    views_used: list[int] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self._model: type[CameraModel] = MODELS.get(self.model)
        self._vec = self._model.params_from_dict(self.params)
        if not np.all(np.isfinite(self._vec)):
            raise CalibrationFailed(f"{self.method}: non-finite parameters {self.params}")

    @property
    def param_vector(self) -> np.ndarray:
        return self._vec.copy()

    def project(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame points ``(..., 3)`` to pixels ``(..., 2)``, validity ``(...)``."""
        return self._model.project(self._vec, p_cam)

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(..., 2)`` to unit bearings ``(..., 3)``, validity ``(...)``."""
        return self._model.unproject(self._vec, q)

    def rays(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels ``(..., 2)`` to rays: origins ``(..., 3)`` (m), unit directions ``(..., 3)``, validity ``(...)``.

        In the calibration's camera frame (the model's frame). A central model's
        rays all start at the frame's origin, their directions are
        :meth:`unproject`; a non-central one gives each ray's own origin (the
        mirror model: the reflection point on the mirror), through the model's
        ``unproject_rays`` hook. Invalid rays may hold NaN or garbage.
        """
        return self._model.unproject_rays(self._vec, q)

    def project_view(self, T_cam_target: np.ndarray, object_points: np.ndarray):
        """Target points ``(N, 3)`` seen from pose ``T_cam_target`` to pixels ``(N, 2)``."""
        from omnibench.conventions import transform_points

        return self.project(transform_points(T_cam_target, object_points))

    def solve_pose(self, view: ViewObservation) -> np.ndarray:
        """Pose ``T_cam_target`` of a held-out view with the intrinsics fixed.

        Pixels are lifted to unit bearings with the model (not to ``x/z``, which
        mirrors corners more than 90 degrees off axis), a linear pose from the
        bearings starts a Gauss-Newton refinement of the reprojection error.
        Raises CalibrationFailed when the view cannot be posed.
        """
        from .pose import solve_pose

        return solve_pose(self, view.object_points, view.image_points)


def build_method(cls: type[Method], table: dict | None = None) -> Method:
    """An instance of method class ``cls`` configured by a suite's ``[[methods]]`` table.

    ``table`` holds ``name`` (the display name), ``kind`` (the registry name)
    and the method's options, e.g. ``{name = "gasparini-2009-single",
    kind = "gasparini-2009", iac = "para-null-space"}``; the class parses it
    (:meth:`Method.from_table`).
    """
    return cls.from_table(dict(table or {}))
