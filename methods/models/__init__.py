"""Camera models, one per file; :data:`MODELS` lists them by name.

See :mod:`omnibench.methods.models.base` for the interface and the checklist
to add one.
"""

from omnibench.registry import Registry

from .base import CalibrationExample, CameraModel, DomainExample

MODELS: Registry[type[CameraModel]] = Registry("camera model")

from . import kannala_brandt, mei  # noqa: E402,F401  (registration)
from . import double_sphere, eucm, fov, pinhole_radtan, pinhole_rational, splined, ucm  # noqa: E402,F401
from . import hyperbolic_noncentral, scaramuzza, ucm_tilt_brown  # noqa: E402,F401  (issue 4: the papers' models)

__all__ = ["MODELS", "CalibrationExample", "CameraModel", "DomainExample"]
