"""The pure core type-checks under mypy: what a compiled build (mypyc) of it needs, and what keeps
its dataclasses' constructors (``@frozen``, a ``dataclass_transform``) checked at every call."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = [f"core/{m}" for m in ("step.py", "perception.py", "control_law.py", "avoidance", "selection.py", "route.py",
                               "attraction.py", "gain.py", "geometry.py", "kinematics.py", "odometry.py",
                               "telemetry.py", "frozen.py", "work.py", "motion.py", "supervisor.py")] + ["params.py"]


def test_core_type_checks(tmp_path):
    pytest.importorskip("mypy", reason="mypy is in the [test] extra")
    r = subprocess.run([sys.executable, "-m", "mypy", "--follow-imports=silent", "--ignore-missing-imports",
                        "--no-incremental", "--cache-dir", str(tmp_path / "cache"), *[str(ROOT / "firmware_py" / f) for f in CORE]],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_mypy_sees_frozen_constructors(tmp_path):
    """A wrong constructor call of a @frozen class is an error (before dataclass_transform mypy saw
    no constructor arguments at all, and reported every correct call instead)."""
    pytest.importorskip("mypy", reason="mypy is in the [test] extra")
    bad = tmp_path / "bad.py"
    bad.write_text("from firmware_py.core.geometry import Pose\nPose(1.0, 2.0, 0.5)\nPose(1.0, 2.0)\nPose(1.0, 2.0, 0.5, 9)\n")
    r = subprocess.run([sys.executable, "-m", "mypy", "--follow-imports=silent", "--ignore-missing-imports",
                        "--no-incremental", "--cache-dir", str(tmp_path / "cache"), str(bad)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 1
    errors = [ln for ln in r.stdout.splitlines() if ": error:" in ln]
    assert len(errors) == 2 and all("bad.py:" in ln for ln in errors), r.stdout
    assert any(":3:" in ln for ln in errors) and any(":4:" in ln for ln in errors)   # not the correct call
