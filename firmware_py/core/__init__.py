"""The controller's pure core: the control step and everything it calls.

No clock, no randomness, no I/O, no CAN: ``step(params, state, inputs, T)`` is a function of its
arguments. The shell around it (``firmware_py.node``, ``bases``, ``runtime``) brings the bus, the
codec, the base's protocol and the scheduler.

Compiled or not. Where a C compiler was present at install time, each module here was also built
with Cython from the same ``.py`` file (``setup.py``); this package imports a module's compiled
build only while the source it was built from is unchanged (its hash is in ``_compiled.json``),
and never with ``LCNAV_PURE=1`` in the environment. The Python source is the reference: both give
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


class _CoreFinder(importlib.abc.MetaPathFinder):
    """Each core module from its compiled build when that build is of the present source, else from
    the source (see the package docstring)."""

    def find_spec(self, name, path, target=None):  # type: ignore[no-untyped-def]
        if not name.startswith(__name__ + "."):
            return None
        parts = name[len(__name__) + 1:].split(".")
        src = _HERE.joinpath(*parts).with_suffix(".py")
        if not src.is_file():
            return None                       # a subpackage: the usual machinery
        digest = _BUILT.get(name)
        if digest is not None and not _PURE and name not in _PURE_MODULES:
            if hashlib.sha256(src.read_bytes()).hexdigest() == digest:
                for suffix in importlib.machinery.EXTENSION_SUFFIXES:
                    ext = src.with_name(parts[-1] + suffix)
                    if ext.is_file():
                        _LOADED[name] = "compiled"
                        loader = importlib.machinery.ExtensionFileLoader(name, str(ext))
                        return importlib.util.spec_from_file_location(name, ext, loader=loader)
            else:
                warnings.warn(f"{name}: its source changed since it was compiled; running the source "
                              "(`pip install -e .` builds it again)", RuntimeWarning, stacklevel=2)
        _LOADED[name] = "source"
        return importlib.util.spec_from_file_location(name, src)


if not any(isinstance(f, _CoreFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _CoreFinder())


def build() -> dict[str, object]:
    """How this process runs the core: the modules imported compiled and from source, and why."""
    compiled = sorted(n for n, how in _LOADED.items() if how == "compiled")
    return {"compiled": compiled, "source": sorted(n for n, how in _LOADED.items() if how == "source"),
            "built": sorted(_BUILT), "forced_source": _PURE,
            "summary": ("pure Python (LCNAV_PURE)" if _PURE else
                        f"compiled: {len(compiled)} of {len(_LOADED)} modules" if compiled else "pure Python")}
