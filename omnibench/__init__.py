"""omnibench: a benchmarking harness for omnidirectional camera calibration.

The package is split into rooms (see ``docs/ARCHITECTURE.md``):

- ``omnibench.renderers``: rigs with exact geometry, targets, Mitsuba scenes,
  the dataset writer.
- ``omnibench.methods``: camera models, calibration methods, the registry.
- ``omnibench.reports``: metrics (each defined once), tables, plots.
- ``omnibench.bench``: CLI, suites, runner.

Shared by all of them: :mod:`omnibench.conventions` (frames, pixels, units),
:mod:`omnibench.registry`, :mod:`omnibench.errors`, :mod:`omnibench.dataset`
(the ``omnibench.dataset/1`` folder format), :mod:`omnibench.observations`
and the detection room :mod:`omnibench.detect` (one detector per target kind).
"""

__version__ = "0.1.0"
