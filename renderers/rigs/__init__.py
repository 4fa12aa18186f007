"""Rigs by kind; :data:`RIGS` is the registry, :func:`load_rig` the entry point.

See :mod:`omnibench.renderers.rigs.base` for the interface and the checklist
to add one.
"""

from __future__ import annotations

from omnibench.errors import ConfigError
from omnibench.registry import Registry

from .base import Rig

RIGS: Registry[type[Rig]] = Registry("rig kind")

from . import (  # noqa: E402,F401  (registration)
    conical, dual_fisheye, ellipsoidal, fisheye, hypercatadioptric, lens_prescription, parabolic_spherical,
    paracatadioptric, spherical,
)


def load_rig(table: dict, where: str = "") -> Rig:
    """Build a rig from a ``[rig]`` table (``kind`` plus the kind's fields)."""
    at = f"{where}: " if where else ""
    if not isinstance(table, dict) or "kind" not in table:
        raise ConfigError(f"{at}a rig table needs 'kind'; valid kinds: {', '.join(RIGS.names())}")
    table = dict(table)
    kind = table.pop("kind")
    return RIGS.get(kind, where)(table, where)


__all__ = ["RIGS", "Rig", "load_rig"]
