"""The controller's pure core: the control step and everything it calls.

No clock, no randomness, no I/O, no CAN: ``step(params, state, inputs, T)`` is a function of its
arguments. The shell around it (``firmware_py.node``, ``bases``, ``runtime``) brings the bus, the
codec, the base's protocol and the scheduler.

Compiled or not. Where a C compiler was present at install time, each module here was also built
with Cython from the same ``.py`` file (``setup.py``); this package imports a module's compiled
build only while the source it was built from is unchanged (the hash of its ``.py`` and ``.pxd`` is
in ``_compiled.json``) and every core module its ``.pxd`` cimports is imported compiled too (the
compiled module reads those modules' values from their C structs: beside a module run from
source it could not even be imported), and never with ``LCNAV_PURE=1`` in the environment. The Python source is the reference: both give
the same bytes (``tests/test_compiled.py``). ``build()`` says which modules run compiled.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
import warnings
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_PURE_ENV = os.environ.get("LCNAV_PURE", "")
#: LCNAV_PURE=1: every module from source; LCNAV_PURE=route,control_law: those only (to find which
#: module's build differs from its source)
_PURE = _PURE_ENV in ("1", "all")
_PURE_MODULES = frozenset() if _PURE or _PURE_ENV in ("", "0") else \
    frozenset(f"{__name__}.{m.strip()}" for m in _PURE_ENV.split(",") if m.strip())
_LOADED: dict[str, str] = {}      #: module -> "compiled" / "source" (what this process imported)


def _manifest() -> dict[str, str]:
    try:
        m = json.loads((_HERE / "_compiled.json").read_text(encoding="utf-8"))
        return m if isinstance(m, dict) else {}
    except (OSError, ValueError):
        return {}


_BUILT = _manifest()


def _source_digest(src: Path) -> str:
    """What ``setup.py`` records a build with: the hash of the ``.py`` and its ``.pxd``."""
    pxd = src.with_suffix(".pxd")
    return hashlib.sha256(src.read_bytes() + (pxd.read_bytes() if pxd.is_file() else b"")).hexdigest()


def _entry(name: str) -> tuple[str | None, list[str]]:
    """(digest, cimported core modules) of a module's build; a plain digest is a manifest written
    before modules cimported each other (none did)."""
    e = _BUILT.get(name)
    if isinstance(e, str):
        return e, []
    if isinstance(e, dict) and isinstance(e.get("digest"), str):
        return e["digest"], [d for d in e.get("cimports") or () if isinstance(d, str)]
    return None, []


def _source_of(name: str) -> Path:
    return _HERE.joinpath(*name[len(__name__) + 1:].split(".")).with_suffix(".py")


def _extension_of(src: Path) -> Path | None:
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        ext = src.with_name(src.stem + suffix)
        if ext.is_file():
            return ext
    return None


def why_source(name: str, _seen: frozenset[str] = frozenset()) -> str | None:
    """None when core module ``name`` may be imported compiled, else why it runs from source:
    ``forced`` (LCNAV_PURE), ``not built``, ``stale`` (its ``.py`` or ``.pxd`` changed since it was
    compiled), or ``cimports M`` (a module it cimports runs from source)."""
    if _PURE or name in _PURE_MODULES:
        return "forced"
    src = _source_of(name)
    digest, cimports = _entry(name)
    if digest is None or not src.is_file() or _extension_of(src) is None:
        return "not built"
    if _source_digest(src) != digest:
        return "stale"
    for dep in cimports:
        if dep in _seen or why_source(dep, _seen | {name}) is not None:
            return f"cimports {dep}"
    return None


class _CoreFinder(importlib.abc.MetaPathFinder):
    """Each core module from its compiled build when ``why_source`` finds no reason against it,
    else from the source (see the package docstring)."""

    def find_spec(self, name, path, target=None):  # type: ignore[no-untyped-def]
        if not name.startswith(__name__ + "."):
            return None
        src = _source_of(name)
        if not src.is_file():
            return None                       # a subpackage: the usual machinery
        why = why_source(name)
        if why is None:
            ext = _extension_of(src)
            _LOADED[name] = "compiled"
            loader = importlib.machinery.ExtensionFileLoader(name, str(ext))
            return importlib.util.spec_from_file_location(name, ext, loader=loader)
        if why == "stale":
            warnings.warn(f"{name}: its source changed since it was compiled; running the source "
                          "(`pip install -e .` builds it again)", RuntimeWarning, stacklevel=2)
        elif why.startswith("cimports ") and why_source(why.split()[1]) != "forced":
            warnings.warn(f"{name}: running the source, since it cimports {why.split()[1]}, which runs from "
                          "source (`pip install -e .` builds both again)", RuntimeWarning, stacklevel=2)
        _LOADED[name] = "source"
        return importlib.util.spec_from_file_location(name, src)


if not any(isinstance(f, _CoreFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _CoreFinder())


def build() -> dict[str, object]:
    """How this process runs the core: the modules imported compiled and from source, and why."""
    compiled = sorted(n for n, how in _LOADED.items() if how == "compiled")
    source = sorted(n for n, how in _LOADED.items() if how == "source")
    return {"compiled": compiled, "source": source, "why_source": {n: why_source(n) for n in source},
            "built": sorted(_BUILT), "forced_source": _PURE,
            "summary": ("pure Python (LCNAV_PURE)" if _PURE else
                        f"compiled: {len(compiled)} of {len(_LOADED)} modules" if compiled else "pure Python")}
