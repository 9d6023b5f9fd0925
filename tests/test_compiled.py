"""The compiled core (Cython, from the same .py files) against its source run as plain Python: the
same bytes on a fixed set of worlds, and a build that is older than its source is never used."""

import ast
import hashlib
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import firmware_py.core as core

ROOT = Path(__file__).resolve().parents[1]

#: (world, rate Hz, seconds): the paper run, rooms with walls and gaps at both rates (route plans
#: among them: hard 90 at 20 Hz goes round a dead end), an easy world, the ODrive and AgileX bases
RUNS = [("hil/scenarios/paper.toml", 100.0, 30.0, "lcnav"), ("hard:10001", 100.0, 12.0, "lcnav"),
        ("hard:10001", 20.0, 40.0, "lcnav"), ("hard:90", 20.0, 120.0, "lcnav"), ("easy:100003", 100.0, 15.0, "lcnav"),
        ("hil/scenarios/paper.toml", 100.0, 8.0, "odrive"), ("hil/scenarios/paper.toml", 100.0, 8.0, "agilex"),
        # a stall turn (compiled, its candidate filter once passed every heading: cython/cython#5732)
        ("hard:10011", 20.0, 40.0, "lcnav"), ("hard:10005", 100.0, 8.0, "lcnav")]

SCRIPT = r"""
import hashlib, json, sys
import firmware_py.core as core
from firmware_py.params import params_from_tables
from hil.loop import controller_params, run_closed_loop, trace_csv
from hil.worlds import load_source
out = {}
for src, rate, limit, base in json.loads(sys.argv[1]):
    sc = load_source(src)
    p = controller_params(sc)
    if base != "lcnav":
        p = params_from_tables(base=p, base_table={"profile": base})
    run = run_closed_loop(sc, p, rate, limit)
    blob = trace_csv(run.rows) + "".join(r.csv() + "\n" for r in run.records) + json.dumps(run.summary(), sort_keys=True)
    out[f"{src}@{rate}/{base}"] = [run.outcome, len(run.rows), hashlib.sha256(blob.encode()).hexdigest()]
print(json.dumps({"build": core.build()["summary"], "runs": out}))
"""


def _run(pure: bool) -> dict:
    env = dict(os.environ)
    env.pop("LCNAV_PURE", None)
    if pure:
        env["LCNAV_PURE"] = "1"
    r = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(RUNS)], capture_output=True, text=True, cwd=ROOT,
                       env=env, timeout=900)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.splitlines()[-1])


def _compiled_modules() -> list[str]:
    return sorted(core._BUILT)


def test_the_compiled_core_gives_the_same_bytes_as_its_source():
    if not _compiled_modules():
        if os.environ.get("CI"):
            pytest.fail("CI builds the compiled core (a C compiler is there): none was built")
        pytest.skip("no compiled core here (no C compiler at install time, or LCNAV_BUILD=pure)")
    compiled, source = _run(pure=False), _run(pure=True)
    assert compiled["build"].startswith("compiled:") and source["build"] == "pure Python (LCNAV_PURE)"
    assert compiled["runs"] == source["runs"]
    assert {o for o, _, _ in source["runs"].values()} >= {"reached"}


def _finder():
    return next(f for f in sys.meta_path if isinstance(f, core._CoreFinder))


def test_a_build_older_than_its_source_is_not_used(monkeypatch):
    monkeypatch.setattr(core, "_PURE", False)                   # also under LCNAV_PURE=1
    monkeypatch.setattr(core, "_PURE_MODULES", frozenset())
    finder = _finder()
    name = "firmware_py.core.gain"
    monkeypatch.setattr(core, "_BUILT", {name: {"digest": hashlib.sha256(b"another source").hexdigest(),
                                                "cimports": []}})
    with pytest.warns(RuntimeWarning, match="source changed since it was compiled"):
        spec = finder.find_spec(name, None)
    assert spec is not None and spec.origin.endswith("gain.py")
    # a manifest of before the cimports (a plain digest per module) is still read
    monkeypatch.setattr(core, "_BUILT", {name: hashlib.sha256(b"another source").hexdigest()})
    assert core.why_source(name) == "stale"
    monkeypatch.setattr(core, "_BUILT", {})
    assert finder.find_spec(name, None).origin.endswith("gain.py")        # never built: the source
    assert finder.find_spec("firmware_py.core.avoidance", None) is None    # a package: the usual way
    assert finder.find_spec("firmware_py.node", None) is None              # not the core's


def test_a_pxd_is_part_of_what_a_build_is_of():
    """A module's .pxd declares its values' C layout to the modules that cimport it: a changed .pxd
    makes the build stale as a changed .py does."""
    src = ROOT / "firmware_py" / "core" / "geometry.py"
    pxd = src.with_suffix(".pxd")
    assert pxd.is_file()
    assert core._source_digest(src) == hashlib.sha256(src.read_bytes() + pxd.read_bytes()).hexdigest()
    assert core._source_digest(src) != hashlib.sha256(src.read_bytes()).hexdigest()


def test_a_module_runs_from_source_when_a_module_it_cimports_does(monkeypatch):
    """The compiled step reads the parts of the state from their C structs (step.pxd cimports
    them): beside a perception run from source it could not even be imported, so it runs from
    source too, and says why."""
    if "firmware_py.core.step" not in _compiled_modules():
        pytest.skip("no compiled core here")
    monkeypatch.setattr(core, "_PURE", False)                   # also under LCNAV_PURE=1
    monkeypatch.setattr(core, "_PURE_MODULES", frozenset())
    step_cimports = core._entry("firmware_py.core.step")[1]
    assert "firmware_py.core.perception" in step_cimports and "firmware_py.core.geometry" in step_cimports
    assert core.why_source("firmware_py.core.step") is None
    stale = dict(core._BUILT)
    stale["firmware_py.core.perception"] = {"digest": hashlib.sha256(b"edited").hexdigest(), "cimports": []}
    monkeypatch.setattr(core, "_BUILT", stale)
    assert core.why_source("firmware_py.core.perception") == "stale"
    assert core.why_source("firmware_py.core.step") == "cimports firmware_py.core.perception"
    with pytest.warns(RuntimeWarning, match="cimports firmware_py.core.perception, which runs from source"):
        spec = _finder().find_spec("firmware_py.core.step", None)
    assert spec.origin.endswith("step.py")
    assert core.why_source("firmware_py.core.attraction") in (None, "forced")   # cimports nothing of it
    # asked for (LCNAV_PURE=perception): the step follows, without a warning
    monkeypatch.setattr(core, "_BUILT", dict(core._manifest()))
    monkeypatch.setattr(core, "_PURE_MODULES", frozenset({"firmware_py.core.perception"}))
    assert core.why_source("firmware_py.core.step") == "cimports firmware_py.core.perception"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _finder().find_spec("firmware_py.core.step", None).origin.endswith("step.py")


def test_every_cimport_of_a_pxd_is_recorded_by_the_build():
    """setup.py reads the cimports from the .pxd files: the manifest names them all."""
    import re
    for name in _compiled_modules():
        pxd = core._source_of(name).with_suffix(".pxd")
        if pxd.is_file():
            want = set(re.findall(r"^\s*from\s+(firmware_py\.core\.[\w.]+)\s+cimport\b", pxd.read_text(), re.M))
            assert set(core._entry(name)[1]) == want, name


def test_build_says_how_the_core_runs():
    b = core.build()
    assert set(b) >= {"compiled", "source", "built", "summary"}
    assert "firmware_py.core.step" in b["compiled"] + b["source"]


def _closure_reads_of_typed_names(tree: ast.AST) -> list[str]:
    """Names a ``@cython.locals`` function types that a lambda, generator expression or nested def of
    it reads: Cython gives such a closure its own, unset copy of the name (cython/cython#5732), so the
    compiled core computes with 0.0 where the source has the value."""
    found = []
    for fn in ast.walk(tree):
        if not isinstance(fn, ast.FunctionDef):
            continue
        typed: set[str] = set()
        for d in fn.decorator_list:
            if isinstance(d, ast.Call) and ast.unparse(d.func) == "cython.locals":
                typed |= {k.arg for k in d.keywords if k.arg}
        if not typed:
            continue
        for inner in ast.walk(fn):
            if inner is fn or not isinstance(inner, (ast.Lambda, ast.GeneratorExp, ast.FunctionDef)):
                continue
            for n in ast.walk(inner):
                if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load) and n.id in typed:
                    found.append(f"{fn.name}:{inner.lineno} reads {n.id}")
    return found


def test_the_guard_sees_a_closure_over_a_typed_name():
    src = "@cython.locals(x=cython.double)\ndef f(xs, x):\n    return all(v > x for v in xs)\n"
    assert _closure_reads_of_typed_names(ast.parse(src)) == ["f:3 reads x"]
    ok = "@cython.locals(x=cython.double)\ndef f(xs, x):\n    return all([v > x for v in xs])\n"
    assert _closure_reads_of_typed_names(ast.parse(ok)) == []


def test_no_closure_in_the_core_reads_a_name_its_function_types():
    bad = []
    for path in sorted((ROOT / "firmware_py" / "core").rglob("*.py")):
        bad += [f"{path.relative_to(ROOT)}:{b}" for b in _closure_reads_of_typed_names(ast.parse(path.read_text()))]
    assert bad == []


def _typed_names_not_in_their_function(tree: ast.AST) -> list[str]:
    """Names a ``@cython.locals`` types that its function neither takes nor uses: a decorator left
    above the wrong function. Cython accepts it silently and the function it was written for runs on
    Python objects (cv_fit's Gauss-Newton loop did, for as long as centroid_velocity stood between it
    and its decorator: same bytes, about twice the instructions)."""
    found = []
    for fn in ast.walk(tree):
        if not isinstance(fn, ast.FunctionDef):
            continue
        typed: set[str] = set()
        for d in fn.decorator_list:
            if isinstance(d, ast.Call) and ast.unparse(d.func) == "cython.locals":
                typed |= {k.arg for k in d.keywords if k.arg}
        if not typed:
            continue
        used = {n.id for n in ast.walk(fn) if isinstance(n, ast.Name)} | {a.arg for a in ast.walk(fn.args)
                                                                       if isinstance(a, ast.arg)}
        found += [f"{fn.name}:{fn.lineno} types {name}" for name in sorted(typed - used)]
    return found


def test_the_guard_sees_a_decorator_above_the_wrong_function():
    src = "@cython.locals(a00=cython.double)\ndef first(xs):\n    return xs\n\ndef second(a00):\n    return a00\n"
    assert _typed_names_not_in_their_function(ast.parse(src)) == ["first:2 types a00"]


def test_every_name_a_cython_locals_types_is_its_functions():
    bad = []
    for path in sorted((ROOT / "firmware_py" / "core").rglob("*.py")):
        bad += [f"{path.relative_to(ROOT)}:{b}" for b in _typed_names_not_in_their_function(ast.parse(path.read_text()))]
    assert bad == []
