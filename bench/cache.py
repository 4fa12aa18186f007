"""A content-addressed cache of datasets, observations and calibration results.

Every entry is keyed by the SHA-256 of everything that determines it
(:func:`key`): a render by the rig spec, target, poses' settings, view
count, seed, spp and the renderer's versions; observations by their dataset's
key, the mode, noise and seed; a calibration by its observations' key, the
split, the method's name, configuration and code, and the numeric libraries'
versions. Every key holds the fingerprint of the code that computes the entry
(:mod:`omnibench.fingerprint`): an edited module is a miss without anyone
bumping a version (the version numbers stay as a manual override). A second
run of the same suite renders nothing and recalibrates nothing. Entries are
written atomically (write then rename), so a killed run leaves no half entry.

Location: ``--cache DIR``, else ``$OMNIBENCH_CACHE``, else
``~/.cache/omnibench``.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any


def default_cache_dir() -> Path:
    return Path(os.environ.get("OMNIBENCH_CACHE") or Path.home() / ".cache" / "omnibench")


def key(*parts: Any) -> str:
    """SHA-256 (hex, 24 chars) of a JSON rendering of ``parts``."""
    blob = json.dumps(parts, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class Cache:
    """``None`` root = disabled (every lookup misses, nothing is stored); ``off``: kinds never read nor written."""

    def __init__(self, root: Path | None, off: tuple[str, ...] = (), warn=None):
        self.root = Path(root) if root is not None else None
        self.off = set(off)
        self.warn = warn or (lambda msg: None)
        self.hits = {"datasets": 0, "observations": 0, "calibrations": 0}
        self.misses = {"datasets": 0, "observations": 0, "calibrations": 0}

    @property
    def enabled(self) -> bool:
        return self.root is not None

    def dataset_dir(self, k: str) -> Path | None:
        return self.root / "datasets" / k if self.root else None

    def _path(self, kind: str, k: str, ext: str) -> Path | None:
        return self.root / kind / k[:2] / f"{k}.{ext}" if self.root else None

    def get_pickle(self, kind: str, k: str):
        p = None if kind in self.off else self._path(kind, k, "pkl")
        if p is None or not p.is_file():
            self.misses[kind] += 1
            return None
        try:
            with open(p, "rb") as f:
                value = pickle.load(f)
        except Exception:  # noqa: BLE001  (a broken entry is a miss)
            self.misses[kind] += 1
            return None
        self.hits[kind] += 1
        return value

    def put_pickle(self, kind: str, k: str, value) -> None:
        p = None if kind in self.off else self._path(kind, k, "pkl")
        if p is not None:
            try:
                atomic_write_bytes(p, pickle.dumps(value))
            except OSError as e:  # a full disk or a folder gone read-only: the run goes on without the cache
                self.disable(f"cannot write it ({e.strerror or e})")

    def disable(self, why: str) -> None:
        """No cache from here on (every lookup misses), with a warning saying ``why``."""
        self.warn(f"warning: the cache at {self.root}: {why}: running without the cache from here on")
        self.root = None
