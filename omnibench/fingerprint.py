"""Code identity: a fingerprint of the source a computation runs, for cache keys.

A cache keyed by hand-bumped version numbers returns stale results as soon as
somebody forgets to bump one. Instead every cache key holds the fingerprint of
the package source that the cached computation can execute:

- :func:`closure` follows the imports of a module, statically (the AST, so also
  the imports inside functions), through every module of the ``omnibench``
  package it reaches: ``import omnibench.x``, ``from omnibench.x import y``
  (and ``omnibench.x.y`` when that is a module), ``from . import y``. A
  package's ``__init__`` is part of the closure of anything imported from it,
  and so are the modules it imports: registries (``METHODS``, ``MODELS``,
  ``RIGS``) hand out classes by name, which no import analysis can follow, so
  importing a registry means depending on all of its entries.
- Code that runs in another process is named by a string, not imported: a
  string constant that is the dotted name of a package module
  (``"omnibench.interop.example_calibrator"``, for ``python -m``) or the file
  name of a sibling module (``"mrcal_worker.py"``) counts as an import too.
- :func:`fingerprint` hashes the normalised source of every module of the
  closure: ``ast.dump`` of the parsed file without docstrings, so comments,
  blank lines, formatting and docstrings do not change it; any change of a
  statement, a name or a constant does.

Modules outside the package (numpy, OpenCV, ...) are identified by their
versions, which the runner puts into the keys separately.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import re
from functools import lru_cache
from pathlib import Path

PACKAGE = "omnibench"
_DOTTED = re.compile(r"^omnibench(\.[A-Za-z_][A-Za-z0-9_]*)+$")
_SIBLING = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\.py$")


@lru_cache(maxsize=None)
def module_file(name: str) -> Path | None:
    """The source file of package module ``name`` (None: not a module of the package)."""
    if name != PACKAGE and not name.startswith(PACKAGE + "."):
        return None
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError, AttributeError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                node.body = body[1:] or [ast.Pass()]
    return tree


_PARSED: dict[tuple[Path, str, str | None], tuple[str, tuple[str, ...]]] = {}


def _parsed(path: Path, name: str | None = None) -> tuple[str, tuple[str, ...]]:
    """(normalised source digest, package modules it names) of the file of module ``name``.

    Parsed once per content; ``name`` (None: only the digest is wanted)
    resolves its relative imports.
    """
    data = path.read_bytes()
    k = (path, hashlib.sha256(data).hexdigest(), name)
    if k not in _PARSED:
        tree = ast.parse(data.decode("utf-8"), filename=str(path))
        names = _named_modules(tree, path, name) if name is not None else set()
        digest = hashlib.sha256(ast.dump(_strip_docstrings(tree), include_attributes=False).encode()).hexdigest()
        _PARSED[k] = (digest, tuple(sorted(names)))
    return _PARSED[k]


def _named_modules(tree: ast.AST, path: Path, me: str) -> set[str]:
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                out.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            parts = mod.split(".")
            out.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
            out.update(f"{mod}.{a.name}" for a in node.names if a.name != "*")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if _DOTTED.match(node.value):
                out.add(node.value)
            m = _SIBLING.match(node.value)
            if m and not m.group(1).startswith("__") and (path.parent / node.value).is_file() and package:
                out.add(f"{package}.{m.group(1)}")
    return {n for n in out if n == PACKAGE or n.startswith(PACKAGE + ".")}


def _walk(*modules: str) -> dict[str, tuple[Path, str]]:
    """``{dotted name: (file, normalised digest)}`` of every package module reachable from ``modules``."""
    todo, seen = list(modules), {}
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = module_file(name)
        if path is None:
            continue
        digest, named = _parsed(path, name)
        seen[name] = (path, digest)
        todo.extend(named)
    return dict(sorted(seen.items()))


def closure(*modules: str) -> dict[str, Path]:
    """Every package module reachable from ``modules`` by imports: ``{dotted name: file}``."""
    return {name: path for name, (path, _) in _walk(*modules).items()}


def fingerprint(*modules: str) -> str:
    """SHA-256 (hex, 24 chars) of the normalised source of the closure of ``modules``."""
    h = hashlib.sha256()
    for name, (_, digest) in _walk(*modules).items():
        h.update(name.encode() + b"\0" + digest.encode() + b"\n")
    return h.hexdigest()[:24]


def source_digest(path: Path | str) -> str:
    """The normalised digest of one Python file (any file: its bytes' digest when it is not Python)."""
    path = Path(path).resolve()
    if path.suffix == ".py":
        try:
            return _parsed(path)[0]
        except (SyntaxError, UnicodeDecodeError, ValueError):
            pass
    return hashlib.sha256(path.read_bytes()).hexdigest()


def code_fingerprint(*objects, modules: tuple[str, ...] = ()) -> str:
    """The fingerprint of ``modules`` and of the code of ``objects`` (classes or instances).

    An object contributes the modules of every class of its MRO: package
    modules with their import closure, any other module (a class defined in a
    test, say) by the digest of its own file.
    """
    import inspect

    names, files = set(modules), set()
    for obj in objects:
        cls = obj if isinstance(obj, type) else type(obj)
        for c in cls.__mro__:
            mod = c.__module__
            if mod == PACKAGE or mod.startswith(PACKAGE + "."):
                names.add(mod)
            elif mod not in ("builtins", "typing", "abc"):
                try:
                    f = inspect.getsourcefile(c)
                except (TypeError, OSError):
                    f = None
                if f and Path(f).is_file() and "site-packages" not in f:
                    files.add(f)
    parts = [fingerprint(*sorted(names))] + [f"{Path(f).name}:{source_digest(f)}" for f in sorted(files)]
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:24]
