"""The detection room: finding a target's points in an image.

:data:`DETECTORS` holds one detector per target kind (the kinds of
:mod:`omnibench.renderers.targets`); :func:`detect_target` dispatches by the
dataset's ``target`` block. Every caller goes through it:
:func:`omnibench.observe.observe` (``images`` mode), the renderers' contact
sheet; interop's ingest calls the real-image chessboard detector
(:func:`omnibench.detect.real_chessboard.detect_real`) for its full record.

One job per file:

- :mod:`.base`: the registry and the detector contract (arguments, order,
  pixel convention, None and NaN);
- :mod:`.saddle`: sub-pixel chessboard corners by a saddle-point fit;
- :mod:`.chessboard`: one board, or several of one size in an image;
- :mod:`.real_chessboard`: chessboards on real omnidirectional photographs;
- :mod:`.circle_grid`: dark dots and OpenCV's grid order;
- :mod:`.corner_cube`: a corner cube's three faces;
- :mod:`.aprilgrid`: Kalibr's AprilGrid (AprilTags 36h11 through OpenCV's aruco);
- :mod:`.aprilgrid_grid`: its grid pass (corners of undecoded tags from decoded neighbours);
- :mod:`.tag_junctions`: coded targets' corners refined to their X-junctions;
- :mod:`.charuco`: OpenCV's ChArUco boards;
- :mod:`.variants`: every corner detector variant the detector benchmark compares;
- :mod:`.conic`: conic fit, distance, line crossing;
- :mod:`.rim_ring`: Jeng and Tsai's calibration ring on a mirror's rim (not a
  target kind: an extra observation block, see :mod:`omnibench.observations`).

What this room may import: numpy, OpenCV (inside functions, so that
importing the room stays cheap) and, of omnibench, only
:mod:`omnibench.registry`, :mod:`omnibench.errors` and
:mod:`omnibench.conventions` (with what it builds on). Never
:mod:`omnibench.observe`, the dataset, ``renderers``, ``interop``,
``methods``, ``bench`` or ``reports``: they import from here, so the imports
stay one-way (``tests/test_targets.py`` checks it). Matching detections to
target points is not a detector's job
(:func:`omnibench.observe.match_to_truth`).

Adding a detector for a new target kind:

1. Add the kind to ``renderers/targets.py`` (``KINDS``, its class).
2. Write ``omnibench/detect/<kind>.py`` with a function
   ``(gray, target, real) -> (N, 2) | None`` following :mod:`.base`'s
   contract, decorated ``@DETECTORS.register("<kind>")``.
3. Import the module below (registration; the cache fingerprint of the
   observer follows these imports, so a changed detector re-runs the
   observations).
4. Add a render of the kind to ``TARGETS`` in ``tests/test_targets.py``:
   ``test_every_detector_finds_every_point`` is parametrised over the registry.
"""

from .base import DETECTORS, detect_target
from . import aprilgrid, charuco, chessboard, circle_grid, corner_cube  # noqa: E402,F401  (registration)
from .rim_ring import detect_rim_ring
from .variants import CORNER_DETECTORS, detectors_for  # noqa: E402,F401  (the detector benchmark's variants)

__all__ = ["DETECTORS", "detect_rim_ring", "detect_target"]
