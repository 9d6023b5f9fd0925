"""The build: the pure core (``firmware_py/core``) compiled with Cython where a C compiler is present.

The Python source is the only source: Cython compiles the same ``.py`` files (its pure-Python
mode: type hints for hot loops through the ``cython`` shadow module, which plain Python ignores).
Without a compiler, or with ``LCNAV_BUILD=pure``, nothing is compiled and the same files run as
plain Python. Each compiled module is recorded with the hash of the source it was built from
(``firmware_py/core/_compiled.json``: the hash of its ``.py`` and ``.pxd``, and the core modules
its ``.pxd`` cimports); ``firmware_py.core`` imports a compiled module only while its source is
unchanged and every module it cimports runs compiled too (a compiled module reads the values of the
modules it cimports from their C struct), so an edited ``.py`` in an editable install is never
shadowed by a stale build. Everything else (metadata, dependencies) is in ``pyproject.toml``.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
CORE = ROOT / "firmware_py" / "core"
MANIFEST = CORE / "_compiled.json"
#: Cython's behaviour: Python semantics everywhere (division, overflow, bounds), so a compiled
#: module gives the same bytes as the source run as Python; annotations are for mypy, the C types
#: are only where ``cython.locals`` / ``cython.declare`` ask for them
DIRECTIVES = {"language_level": 3, "annotation_typing": False, "binding": True, "embedsignature": False,
              "nonecheck": True}


def _modules() -> list[Path]:
    return sorted(p for p in CORE.rglob("*.py") if p.name != "__init__.py" and not p.name.startswith("_"))


def _name(p: Path) -> str:
    return ".".join(p.relative_to(ROOT).with_suffix("").parts)


def _digest(p: Path) -> str:
    """The hash a build is recorded with: the module's ``.py`` and its ``.pxd`` (what it declares to
    the modules that cimport it); ``firmware_py.core``'s finder computes the same."""
    pxd = p.with_suffix(".pxd")
    return hashlib.sha256(p.read_bytes() + (pxd.read_bytes() if pxd.is_file() else b"")).hexdigest()


def _cimports(p: Path) -> list[str]:
    """The core modules a module's ``.pxd`` cimports (``from firmware_py.core.x cimport ...``)."""
    pxd = p.with_suffix(".pxd")
    if not pxd.is_file():
        return []
    found = re.findall(r"^\s*from\s+(firmware_py\.core\.[\w.]+)\s+cimport\b", pxd.read_text(encoding="utf-8"), re.M)
    return sorted(set(found))


class OptionalBuildExt(build_ext):
    """Build what can be built; a module that does not compile stays Python (and says so)."""

    def finalize_options(self) -> None:
        super().finalize_options()
        if not self.parallel:
            self.parallel = os.cpu_count() or 1

    def run(self) -> None:
        built: dict[str, dict[str, object]] = {}
        self._built = built
        try:
            super().run()
        except Exception as e:  # noqa: BLE001 - no compiler at all: the pure-Python core
            print(f"lcnav: the compiled core was not built ({e}); the core runs as plain Python", file=sys.stderr)
        # beside the modules: the source tree (in place, editable installs) or the wheel's tree
        where = MANIFEST if self.inplace or getattr(self, "editable_mode", False) else \
            Path(self.build_lib) / MANIFEST.relative_to(ROOT)
        where.parent.mkdir(parents=True, exist_ok=True)
        where.write_text(json.dumps(built, indent=1, sort_keys=True) + "\n", encoding="utf-8")

    def build_extension(self, ext) -> None:
        try:
            super().build_extension(ext)
        except Exception as e:  # noqa: BLE001
            print(f"lcnav: {ext.name} not compiled ({e}); it runs as plain Python", file=sys.stderr)
            return
        src = ROOT / Path(*ext.name.split(".")).with_suffix(".py")
        self._built[ext.name] = {"digest": _digest(src), "cimports": _cimports(src)}


def _extensions() -> list:
    if os.environ.get("LCNAV_BUILD", "").lower() == "pure":
        return []
    try:
        from Cython.Build import cythonize
    except ImportError:
        print("lcnav: Cython is not installed; the core runs as plain Python", file=sys.stderr)
        return []
    from setuptools import Extension
    exts = [Extension(_name(p), [str(p.relative_to(ROOT))]) for p in _modules()]
    return cythonize(exts, compiler_directives=DIRECTIVES, quiet=True, nthreads=os.cpu_count() or 1)

setup(ext_modules=_extensions(), cmdclass={"build_ext": OptionalBuildExt})
