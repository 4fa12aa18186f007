"""The rig interface: a physical camera with exact geometry.

A rig maps pixels to rays (``trace``) and points to pixels (``project``),
both exact. Its pixel-to-ray equations are written once, in
:meth:`Rig.trace_components`, against an ``ops`` namespace
(:mod:`omnibench.renderers.ops`): NumPy evaluates them for ground truth, Dr.Jit
inside the Mitsuba sensor. ``project`` is the exact inverse (closed form for
central rigs, a solve of the reflection law for non-central ones); tests
check ``project(trace(q)) == q``.

How to add a rig kind (every file you touch is named):

1. Create ``renderers/rigs/<kind>.py`` with one :class:`Rig` subclass. A
   camera looking at one mirror of revolution subclasses
   :class:`~omnibench.renderers.rigs.mirror.MirrorRig` instead and gives only
   its surface (that module's checklist; ``spherical.py`` and ``conical.py``
   are short examples); ``rigs/pixel_solve.py`` inverts any other trace.
2. Set ``kind``, ``description`` (one line) and ``fields`` (a nested dict of
   :class:`~omnibench.spec.Field`, sub-tables as nested dicts; defaults and
   units documented per field).
3. Define the rig frame in the module docstring and set ``frame`` (a key of
   :data:`FRAMES`); where the frame's default :attr:`Rig.blind_point` is
   seen by the rig, override it with a point it cannot see. Implement
   ``trace_components``, ``project``, ``central`` and ``equivalent`` (and
   ``priors`` where a user knows something, e.g. the mirror's shape); give
   ``examples`` (named specs; include the hard cases, e.g. misaligned).
4. Register it with ``@RIGS.register(kind)`` and add the module to the
   import list in ``renderers/rigs/__init__.py``. The registry-parametrised
   tests then cover every example: ``tests/test_rigs.py`` (round trip,
   field of view, blind point, field errors), ``tests/test_render.py``
   (Dr.Jit against NumPy) and, for mirror rigs, the reflection law.
5. Write the kind's oracle test (its geometry checked independently of its
   own code) in ``tests/test_rig_zoo.py``; for a render-vs-truth test add a
   case to ``ZOO_CASES`` in ``tests/test_render.py`` (a mirror rig with a
   ``misaligned-mesh`` example is in ``tests/test_mesh.py`` already).
6. Add a rig file ``bench/rigs/<name>.toml`` (a ``[rig]`` table) and list it
   in ``bench/suites/zoo.toml`` (the zoo runs every rig file); leave
   ``quick.toml`` and ``paper.toml`` alone unless their baselines are re-recorded.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from omnibench.spec import fill_spec

from ..ops import NP


#: the rig frames a rig kind may declare (its module docstring says where the origin is)
FRAMES = {
    "camera": "the camera frame: x right, y down, z forward along the optical axis (OpenCV); origin at the "
              "centre of projection or entrance pupil",
    "mirror": "a mirror frame: z along the mirror axis, from the camera towards the mirror; origin at the "
              "mirror's focus, centre or apex",
}


class Rig:
    kind: ClassVar[str] = ""
    #: the rig frame's kind, a key of :data:`FRAMES` (the module docstring defines the frame itself)
    frame: ClassVar[str] = "camera"
    description: ClassVar[str] = ""
    fields: ClassVar[dict] = {}
    #: named example specs (tests run every one; at least one per kind)
    examples: ClassVar[dict[str, dict]] = {}
    #: the rig frame's upward direction as the rig is usually mounted (orients the background room):
    #: -y for a camera frame (y down), +z for a mirror frame (mirror on top)
    up: ClassVar[tuple[float, float, float]] = (0.0, -1.0, 0.0)

    def __init__(self, spec: dict | None = None, where: str = ""):
        self.spec = fill_spec(self.fields, dict(spec or {}), where)
        self.setup()

    def setup(self) -> None:
        """Derive geometry from ``self.spec`` (and validate it)."""

    # -- image -----------------------------------------------------------------
    @property
    def _image_table(self) -> dict:
        # the image size lives in the [camera] sub-table for the mirror rigs, at the top level otherwise
        return self.spec["camera"] if isinstance(self.spec.get("camera"), dict) else self.spec

    @property
    def width(self) -> int:
        return self._image_table["width"]

    @property
    def height(self) -> int:
        return self._image_table["height"]

    @property
    def image_size(self) -> tuple[int, int]:
        return (self.width, self.height)

    def in_image(self, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Pixels ``(..., 2)`` inside the image, ``margin`` pixels from its edges."""
        q = np.asarray(q, dtype=float)
        return (
            (q[..., 0] >= -0.5 + margin)
            & (q[..., 0] <= self.width - 0.5 - margin)
            & (q[..., 1] >= -0.5 + margin)
            & (q[..., 1] <= self.height - 0.5 - margin)
        )

    # -- geometry --------------------------------------------------------------
    @property
    def central(self) -> bool:
        """True when every ray passes through one point (the rig's viewpoint)."""
        raise NotImplementedError

    def trace_components(self, ops, u, v):
        """Pixel ``(u, v)`` to a ray: ``((ox, oy, oz), (dx, dy, dz), valid)``.

        Rig frame, unit direction. ``u, v`` are arrays of the ``ops`` kind.
        ``valid`` is False where the pixel sees no ray (outside the mirror or
        the lens's field of view). Pixels outside the image are not rejected
        here; see :meth:`in_image`.
        """
        raise NotImplementedError

    def trace(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels ``(..., 2)`` to ray origins ``(..., 3)``, unit directions ``(..., 3)``, validity."""
        q = np.asarray(q, dtype=float)
        with np.errstate(all="ignore"):
            o, d, valid = self.trace_components(NP, q[..., 0], q[..., 1])
        shape = q.shape[:-1]
        o = np.stack([np.broadcast_to(np.asarray(c, dtype=float), shape) for c in o], axis=-1)
        d = np.stack([np.broadcast_to(np.asarray(c, dtype=float), shape) for c in d], axis=-1)
        return o, d, np.broadcast_to(np.asarray(valid, dtype=bool), shape).copy()

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rig-frame points ``(..., 3)`` to exact pixels ``(..., 2)`` and validity.

        Valid means: the point is seen (by the mirror or lens, inside the image).
        """
        raise NotImplementedError

    def equivalent(self) -> dict | None:
        """Exactly equivalent calibration models, ``{model: {param: value}}``, or None."""
        return None

    def priors(self) -> dict:
        """Prior knowledge a real user of this rig has, ``{name: value}``.

        E.g. ``mirror_shape`` (the manufacturer's mirror data). A method may
        read only the priors it declares in ``needs``; the runner skips it,
        with the reason, where the rig cannot supply them. Never the camera's
        pose or intrinsics.
        """
        return {}

    def to_dict(self) -> dict:
        """The rig table with defaults filled (as recorded in ``dataset.json``)."""
        return {"kind": self.kind, **self.spec}

    @property
    def blind_point(self) -> np.ndarray:
        """A rig-frame point ``(3,)`` the rig cannot see: by default, 1 m straight behind the lens (camera
        frame) or above the mirror, behind it (mirror frame). Rigs that see there override it."""
        return np.array([0.0, 0.0, -1.0]) if self.frame == "camera" else np.array([0.0, 0.0, 1.0])

    def valid_region(self, step: int = 8) -> np.ndarray:
        """Pixel grid ``(M, 2)`` (every ``step`` px) whose pixels see a ray."""
        us = np.arange(0, self.width, step, dtype=float)
        vs = np.arange(0, self.height, step, dtype=float)
        q = np.stack(np.meshgrid(us, vs), axis=-1).reshape(-1, 2)
        _, _, valid = self.trace(q)
        return q[valid]
