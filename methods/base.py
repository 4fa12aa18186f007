"""The method interface: every calibrator, ours or a peer's, behind one shape.

A method is a class with ``name`` (the registry and CLI name), ``model`` (the
camera model name it estimates, a key of :data:`~omnibench.methods.models.MODELS`),
``description`` (one line, for ``omnibench methods``), ``needs`` (declared
priors, e.g. ``("mirror_shape",)``; the runner skips the method with a reason
where the observations cannot supply them) and ``min_views``; optionally
``solver`` and ``criterion`` (one line each, for the report's method table)
and ``unavailable()`` (a reason when the method cannot run on this machine,
e.g. a missing peer package: its rows are then ``skipped``) and
``priors_unusable(priors)`` (a reason when a declared prior is present but
says the method does not apply, e.g. a mirror of the wrong shape: skipped
too); and one call::

    calibrate(observations: Observations) -> Calibration

Failures raise :class:`~omnibench.errors.CalibrationFailed` with a reason; the
runner records it. A method never sees the rig.

How to add a method:

1. Create ``methods/<name>.py`` with one class implementing :class:`Method`.
2. Return a :class:`Calibration` built from a registered camera model.
3. Register it with ``@METHODS.register(name)`` and import the module in
   ``methods/__init__.py``; ``tests/test_methods.py`` then smoke-runs it.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np

from omnibench.errors import CalibrationFailed, ConfigError
from omnibench.observations import Observations, ViewObservation

from .models import MODELS, CameraModel


class Method(Protocol):
    name: ClassVar[str]
    model: ClassVar[str]
    description: ClassVar[str]
    needs: ClassVar[tuple[str, ...]]
    min_views: ClassVar[int]

    def calibrate(self, observations: Observations) -> "Calibration": ...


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


def build_method(cls, table: dict | None = None):
    """An instance of method class ``cls`` configured by a suite's ``[[methods]]`` table.

    ``table`` holds ``name`` (the display name), ``kind`` (the registry name)
    and the method's constructor arguments, e.g. ``{name = "gasparini-2009-single",
    kind = "gasparini-2009", iac = "para-null-space"}``. A class with its own
    ``from_table`` (``external``) parses the table itself; any other gets the
    remaining keys as keyword arguments of its constructor, and an unknown key
    is a ConfigError that lists the valid ones.
    """
    table = dict(table or {})
    if hasattr(cls, "from_table"):
        return cls.from_table(table)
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
