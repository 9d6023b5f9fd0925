"""The compiled core (Cython, from the same .py files) against its source run as plain Python: the
same bytes on a fixed set of worlds, and a build that is older than its source is never used."""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import firmware_py.core as core

ROOT = Path(__file__).resolve().parents[1]

#: (world, rate Hz, seconds): the paper run, rooms with walls and gaps at both rates (route plans
#: among them: hard 90 at 20 Hz goes round a dead end), an easy world, the ODrive and AgileX bases
RUNS = [("hil/scenarios/paper.toml", 100.0, 30.0, "lcnav"), ("hard:10001", 100.0, 12.0, "lcnav"),
        ("hard:10001", 20.0, 40.0, "lcnav"), ("hard:90", 20.0, 120.0, "lcnav"), ("easy:100003", 100.0, 15.0, "lcnav"),
        ("hil/scenarios/paper.toml", 100.0, 8.0, "odrive"), ("hil/scenarios/paper.toml", 100.0, 8.0, "agilex")]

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


def test_a_build_older_than_its_source_is_not_used(monkeypatch):
    finder = next(f for f in sys.meta_path if isinstance(f, core._CoreFinder))
    name = "firmware_py.core.gain"
    monkeypatch.setattr(core, "_BUILT", {name: hashlib.sha256(b"another source").hexdigest()})
    with pytest.warns(RuntimeWarning, match="source changed since it was compiled"):
        spec = finder.find_spec(name, None)
    assert spec is not None and spec.origin.endswith("gain.py")
    monkeypatch.setattr(core, "_BUILT", {})
    assert finder.find_spec(name, None).origin.endswith("gain.py")        # never built: the source
    assert finder.find_spec("firmware_py.core.avoidance", None) is None    # a package: the usual way
    assert finder.find_spec("firmware_py.node", None) is None              # not the core's


def test_build_says_how_the_core_runs():
    b = core.build()
    assert set(b) >= {"compiled", "source", "built", "summary"}
    assert "firmware_py.core.step" in b["compiled"] + b["source"]
