"""The camera-model interface, shared by every model file in this folder.

How to add a camera model (a checklist, COLMAP-style):

1. Create ``methods/models/<name>.py`` with one class deriving from
   :class:`CameraModel`.
2. Set ``name`` (stable, lower-case, dashes) and ``param_names`` (a tuple
   starting ``fx, fy, cx, cy``).
3. Write the projection formula and its valid domain in the class docstring.
4. Implement ``project(params, p) -> (q, valid)`` and
   ``unproject(params, q) -> (v, valid)`` on arrays ``(..., 3)`` / ``(..., 2)``
   in the camera frame of :mod:`omnibench.conventions`. Out-of-domain inputs
   give ``valid = False`` (and finite garbage or NaN in the output), never an
   exception.
5. Declare, beside the formulas, what the tests and the report need (the
   registry-parametrised ``test_every_model_declares_its_examples`` in
   ``tests/test_models.py`` names any that is missing):
   ``examples`` (id -> :class:`DomainExample`: a few parameter vectors with
   the angle out to which every direction is valid and the angle past which
   none is; the first is the typical one), ``calibration_example`` (a
   :class:`CalibrationExample`: exact parameters and a board scene a method
   of this model must recover them from) and ``family`` (the block of a rig's
   ``equivalent()`` whose ``fx fy``, ``xi``, ``alpha`` mean what this model's
   do, for the report's ``f_rel_err`` / ``xi_abs_err``; ``None`` where none
   does).
6. Register it with ``@MODELS.register(name)`` and import the module in
   ``methods/models/__init__.py``. The generic tests in
   ``tests/test_models.py`` then cover it (round trip, domain, Jacobians,
   the numeric-Jacobian default, ``from_ucm``), ``tests/test_methods.py``
   every method of this model on its ``calibration_example``.
7. For the bundle adjustment (``methods/ba.py``): override ``project_jac``
   with analytic Jacobians (the default is numeric, central differences;
   deriving from :class:`JointProjectionModel` instead, one ``_project``
   gives both ``project`` and ``project_jac``),
   ``from_ucm`` (or ``starts_from_ucm``) where the default start is poor,
   and ``prior_residuals`` for
   models that need regularisation (splined, pinhole-rational); set
   ``can_project_behind_camera = False`` for models that end at ``z > 0``
   (the bundle adjustment then re-poses views with the model). Parameter
   ranges are enforced by ``valid`` (out-of-range parameters make every
   point invalid), not by bounds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

# Relative step of the numeric Jacobians (central differences).
_NUMERIC_STEP = 1e-6


@dataclass(frozen=True)
class DomainExample:
    """A parameter vector of a model for the generic tests, with the domain it has.

    params: in ``param_names`` order (pixels, radians); valid_to_deg: every
    direction out to this angle off the optical axis is valid and round
    trips; invalid_from_deg: every direction past this angle is invalid
    (None: the domain reaches the backward axis).
    """

    params: tuple[float, ...]
    valid_to_deg: float
    invalid_from_deg: float | None


@dataclass(frozen=True)
class CalibrationExample:
    """A synthetic calibration scene of a model: what a method of it must recover.

    params: the exact parameters (``param_names`` order); board_angle_deg:
    the largest angle off axis of the board centres (the scene of
    :func:`~omnibench.methods.synthetic.example_observations`: a 9x6 board
    of 0.04 m squares about 0.35 m away, 1024x768 pixels, every corner of a
    view inside the image and the domain); training_views: how many views
    to calibrate on; priors: what the scene supplies besides its planar
    target (``mirror_shape`` for a model of a known mirror).
    """

    params: tuple[float, ...]
    board_angle_deg: float
    training_views: int = 12
    priors: dict = field(default_factory=dict)


class CameraModel:
    """A central camera model: pixels <-> unit bearings in the camera frame.

    Models are stateless: parameters are passed as a vector ordered as
    ``param_names``.
    """

    name: ClassVar[str] = ""
    param_names: ClassVar[tuple[str, ...]] = ()
    # False for models whose rays do not share one point (see ``unproject_rays``)
    central: ClassVar[bool] = True
    # False for models whose domain ends at z > 0 (pinholes; mrcal's name for it)
    can_project_behind_camera: ClassVar[bool] = True
    # Declared by every model, with no default (a missing one is an AttributeError, never a silent NaN;
    # tests/test_models.py says which to declare): see the checklist above.
    examples: ClassVar[dict[str, DomainExample]]
    calibration_example: ClassVar[CalibrationExample]
    family: ClassVar[str | None]

    @classmethod
    def project(cls, params: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame points ``(..., 3)`` to pixels ``(..., 2)`` and validity ``(...)``."""
        raise NotImplementedError

    @classmethod
    def unproject(cls, params: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(..., 2)`` to unit bearings ``(..., 3)`` and validity ``(...)``."""
        raise NotImplementedError

    @classmethod
    def unproject_rays(cls, params: np.ndarray, q: np.ndarray):
        """Pixels ``(..., 2)`` to rays: origins ``(..., 3)``, unit directions ``(..., 3)``, validity.

        The hook behind ``Calibration.rays`` (and the ray-angle metric at
        depth, ``reports/metrics.py``). Non-central models (``central =
        False``), whose :meth:`unproject` can only give a direction, override
        it with each ray's own origin (metres, the model's frame); this
        default is the central one: every ray starts at the origin of the
        camera frame, its direction is :meth:`unproject`.
        """
        v, valid = cls.unproject(params, q)
        return np.zeros_like(v), v, valid

    @classmethod
    def project_jac(cls, params: np.ndarray, p: np.ndarray, folds: bool = True):
        """Projection with Jacobians: ``(q, d_q_d_p, d_q_d_params, valid)``.

        Shapes ``(..., 2)``, ``(..., 2, 3)``, ``(..., 2, len(param_names))``,
        ``(...)``. This default differentiates :meth:`project` numerically
        (central differences); models override it with analytic Jacobians,
        which ``tests/test_models.py`` checks against this one.

        ``folds=False`` relaxes ``valid`` to where the formula is defined,
        ignoring the limits past which a model folds over (is no longer
        injective: a radial fold, ``theta_max``, ``xi > 1``). The bundle
        adjustment iterates with it, since a path to the solution may cross
        a fold, and checks the full domain at the end. Default: the full
        domain, as :meth:`project`.
        """
        params = np.asarray(params, dtype=float).reshape(-1)
        p = np.asarray(p, dtype=float)
        q, valid = cls.project(params, p)
        scale = np.linalg.norm(p, axis=-1, keepdims=True)
        d_q_d_p = np.empty(q.shape + (3,))
        for j in range(3):
            h = _NUMERIC_STEP * np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
            dp = np.zeros_like(p)
            dp[..., j] = h[..., 0]
            d_q_d_p[..., j] = (cls.project(params, p + dp)[0] - cls.project(params, p - dp)[0]) / (2 * h)
        d_q_d_params = np.empty(q.shape + (params.size,))
        for j in range(params.size):
            h = _NUMERIC_STEP * max(abs(params[j]), 1.0)
            dx = np.zeros_like(params)
            dx[j] = h
            d_q_d_params[..., j] = (cls.project(params + dx, p)[0] - cls.project(params - dx, p)[0]) / (2 * h)
        return q, d_q_d_p, d_q_d_params, valid

    @classmethod
    def from_ucm(cls, fx: float, fy: float, cx: float, cy: float, xi: float) -> np.ndarray:
        """A start for fitting this model, given a unified model (UCM) estimate.

        Exact where the model contains the UCM; otherwise it agrees near the
        axis. Default: focal lengths ``f / (1 + xi)`` (the UCM's slope at the
        principal point), the principal point, every other parameter 0.
        """
        rest = np.zeros(len(cls.param_names) - 4)
        return np.concatenate([[fx / (1.0 + xi), fy / (1.0 + xi), cx, cy], rest])

    @classmethod
    def starts_from_ucm(cls, fx: float, fy: float, cx: float, cy: float, xi: float) -> list[np.ndarray]:
        """Starts for the bundle adjustment (each is refined, the best final cost wins).

        Default: ``[from_ucm(...)]``; models with known local minima return a few.
        """
        return [cls.from_ucm(fx, fy, cx, cy, xi)]

    @classmethod
    def prior_residuals(cls, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Regularisation residuals ``(K,)`` (pixels) and their Jacobian ``(K, n_params)``.

        Added to the reprojection residuals by the bundle adjustment; none by
        default.
        """
        return np.zeros(0), np.zeros((0, len(cls.param_names)))

    @classmethod
    def params_to_dict(cls, params) -> dict[str, float]:
        params = np.asarray(params, dtype=float).reshape(-1)
        if params.size != len(cls.param_names):
            raise ValueError(f"{cls.name}: expected {len(cls.param_names)} parameters, got {params.size}")
        return {k: float(x) for k, x in zip(cls.param_names, params)}

    @classmethod
    def params_from_dict(cls, d: dict) -> np.ndarray:
        return np.array([float(d[k]) for k in cls.param_names])


class JointProjectionModel(CameraModel):
    """A model whose projection and analytic Jacobians come from one ``_project``.

    Subclasses implement ``_project(params, p, jac, folds=True) -> (q,
    d_q_d_p, d_q_d_params, valid)`` (the Jacobians ``None`` when ``jac`` is
    false), shapes as :meth:`CameraModel.project_jac`. ``relaxes_folds``:
    False for models whose domain is the same with or without folds (no
    ``folds`` argument is passed to their ``_project`` then).
    """

    relaxes_folds: ClassVar[bool] = True

    @classmethod
    def project(cls, params, p):
        q, _, _, valid = cls._project(params, p, jac=False)
        return q, valid

    @classmethod
    def project_jac(cls, params, p, folds: bool = True):
        if cls.relaxes_folds:
            return cls._project(params, p, jac=True, folds=folds)
        return cls._project(params, p, jac=True)
