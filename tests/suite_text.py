"""Suite files for tests: one builder, so that each test states only what it varies.

``suite_toml`` writes the tables in the order a person would::

    [suite]                      name, seed, views, heldout_fraction, ..., methods
    [suite.crossval]             each dict field of [suite] becomes its sub-table
    [[suite.observations]]       one per entry of ``observations``
    [target]                     when given
    [[rigs]]                     one per entry of ``rigs``
    [[sweeps]] / [[methods]]     when given

with a blank line between tables (not between a table and its sub-tables),
so that a test may also edit the text (``.replace``) or point at its lines.
"""

from __future__ import annotations

import json
from pathlib import Path

#: the central hyperbolic rig most suites run: ``rigs=HYPER``
HYPER = {"hyper": {"rig": {"kind": "hypercatadioptric"}}}


def suite_toml(name: str, *, seed: int, views: int, methods, heldout_fraction: float | None = None,
               observations=(0.5,), rigs=None, target: dict | None = None, sweeps=(), method_tables=(),
               **suite_fields) -> str:
    """The text of a suite file.

    methods: ``suite.methods`` names; heldout_fraction: omitted when None
    (the suite's default applies). observations: per entry a number (points
    mode with that ``sigma_px``) or a table. rigs: ``{name: entry}``, an
    entry being ``{"rig": {...}}``, ``{"file": path}`` and/or
    ``{"target": {...}}`` (None: :data:`HYPER`; ``{}``: none). target: the suite's
    ``[target]``. sweeps, method_tables: ``[[sweeps]]`` and ``[[methods]]``
    tables. suite_fields: further ``[suite]`` fields, written before
    ``methods`` (a dict, e.g. ``crossval``, becomes a ``[suite.NAME]``
    sub-table).
    """
    suite = {"name": name, "seed": seed, "views": views, "heldout_fraction": heldout_fraction, **suite_fields,
             "methods": list(methods)}
    blocks = [_table("[suite]", "suite", suite)]
    blocks += [_table("[[suite.observations]]", "suite.observations",
                      o if isinstance(o, dict) else {"mode": "points", "sigma_px": o}) for o in observations]
    if target is not None:
        blocks.append(_table("[target]", "target", target))
    rigs = HYPER if rigs is None else rigs
    blocks += [_table("[[rigs]]", "rigs", {"name": n, **entry}) for n, entry in rigs.items()]
    blocks += [_table("[[sweeps]]", "sweeps", s) for s in sweeps]
    blocks += [_table("[[methods]]", "methods", m) for m in method_tables]
    return "\n".join(blocks)


def write_suite_file(folder: Path, text: str, name: str = "s.toml") -> Path:
    """``text`` written to ``folder/name``; returns the file's path."""
    path = Path(folder) / name
    path.write_text(text)
    return path


def _table(header: str, dotted: str, fields: dict) -> str:
    """``header`` and its ``key = value`` lines (None values left out), then its dict fields as sub-tables."""
    lines = [header]
    lines += [f"{k} = {_value(v)}" for k, v in fields.items() if v is not None and not isinstance(v, dict)]
    text = "\n".join(lines) + "\n"
    for k, v in fields.items():
        if isinstance(v, dict):
            text += _table(f"[{dotted}.{k}]", f"{dotted}.{k}", v)
    return text


def _value(v) -> str:
    """A TOML value: booleans, numbers (``repr``, so 170.0 stays a float), strings and lists of them."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"no TOML value for {v!r}")
