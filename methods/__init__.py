"""Calibration methods and camera models; :data:`METHODS` lists the methods by name.

See :mod:`omnibench.methods.base` for the method interface and the checklist
to add one, :mod:`omnibench.methods.models` for the camera models.
"""

from omnibench.registry import Registry

from .base import Calibration, Method

METHODS: Registry = Registry("method")

from . import opencv_fisheye, opencv_omnidir  # noqa: E402,F401  (registration)
from . import ba, mrcal_peer, opencv_pinhole  # noqa: E402,F401  (issue 5)
from . import gasparini_2009, jeng_tsai_2008, scaramuzza_2006  # noqa: E402,F401  (issue 4: the papers' methods)
from . import external  # noqa: E402,F401  (issue 8: any command as a method)
from . import puig_2011  # noqa: E402,F401  (Caron [39]: 3D-target DLT)

from . import photometric  # noqa: E402,F401  (issue 17: inverse rendering; registers after every start method)

__all__ = ["METHODS", "Calibration", "Method"]
