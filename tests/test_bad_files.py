"""Every tool's file arguments given what is not a file of theirs: a FIFO (would block a reader for
ever), /dev/zero (never ends), a directory, a TOML array nested 5000 deep (the parser's recursion),
a key file that is a FIFO, a value too long to echo, a scenario name that climbs out of out/. Each
is a clear exit 2 naming the file, within a time limit, never a hang or a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "hil" / "scenarios" / "paper.toml"
LIMIT_S = 30.0   # generous: a loaded machine starts Python slowly; a hang is what this catches

#: each tool with the place of its file argument (FILE)
TOOLS = {
    "closed_loop scenario": ["hil.closed_loop", "FILE"],
    "closed_loop config": ["hil.closed_loop", str(PAPER), "--config", "FILE"],
    "plant scenario": ["plant_sim", "FILE", "-i", "virtual", "-c", "badfiles"],
    "controller config": ["firmware_py", "--config", "FILE", "-i", "virtual", "-c", "badfiles"],
    "commission config": ["firmware_py.commission", "--base", "lcnav", "--config", "FILE", "-i", "virtual", "-c", "bf"],
    "sil scenario": ["hil.sil", "FILE"],
    "replay source": ["hil.replay", "FILE", "--out", "OUT/r.html"],
    "bench worlds": ["hil.bench", "step", "--worlds", "FILE", "--out", "OUT/b"],
    "plant config": ["plant_sim", str(PAPER), "--config", "FILE", "-i", "virtual", "-c", "badfiles"],
    "sil config": ["hil.sil", str(PAPER), "--config", "FILE", "--out", "OUT/s"],
    "busload config": ["can_db", "busload", "--config", "FILE"],
    "freshness state": ["can_db", "freshness", "FILE"],
}


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    os.mkfifo(d / "fifo.toml")
    (d / "dir.toml").mkdir()
    (d / "deep.toml").write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    return {"fifo": d / "fifo.toml", "zero": Path("/dev/zero"), "dir": d / "dir.toml", "deep": d / "deep.toml",
            "out": d}


def run(args: list[str], out: Path) -> subprocess.CompletedProcess:
    args = [a.replace("OUT", str(out)) for a in args]
    return subprocess.run([sys.executable, "-m", *args], cwd=out, capture_output=True, text=True, timeout=LIMIT_S,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.parametrize("kind", ["fifo", "zero", "dir", "deep"])
@pytest.mark.parametrize("tool", list(TOOLS))
def test_a_bad_file_is_exit_2_naming_it(bad, tool, kind):
    path = bad[kind]
    r = run([str(path) if a == "FILE" else a for a in TOOLS[tool]], bad["out"])
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    assert "Traceback" not in r.stderr and str(path) in r.stderr, r.stderr[-800:]


def test_a_key_file_that_is_a_fifo_or_a_device_is_refused(bad, tmp_path):
    for key in (bad["fifo"], Path("/dev/zero")):
        cfg = tmp_path / "params.toml"
        cfg.write_text(f'[security]\nkey_file = "{key}"\n')
        r = run(["hil.closed_loop", str(PAPER), "--config", str(cfg)], bad["out"])
        assert r.returncode == 2 and str(key) in r.stderr and "Traceback" not in r.stderr, r.stderr[-800:]


def test_a_huge_value_is_cut_in_the_error(bad, tmp_path):
    cfg = tmp_path / "params.toml"
    cfg.write_text('[robot]\nwheel_radius_m = "' + "x" * 1_000_000 + '"\n')
    r = run(["hil.closed_loop", str(PAPER), "--config", str(cfg)], bad["out"])
    assert r.returncode == 2 and "wheel_radius_m" in r.stderr and "characters cut" in r.stderr
    assert len(r.stderr) < 5000


def test_a_file_over_the_size_limit_is_refused(bad, tmp_path):
    big = tmp_path / "big.toml"
    with big.open("wb") as f:
        f.truncate(5 << 20)
    r = run(["hil.closed_loop", str(big)], bad["out"])
    assert r.returncode == 2 and "bytes" in r.stderr and str(big) in r.stderr


def test_a_scenario_name_cannot_write_outside_out(bad, tmp_path):
    text = PAPER.read_text()
    sc = tmp_path / "esc.toml"
    sc.write_text('name = "../../../../escaped"\n' + "\n".join(l for l in text.splitlines()
                                                                 if not l.startswith("name")) + "\n")
    work = tmp_path / "w"
    work.mkdir()
    r = subprocess.run([sys.executable, "-m", "hil.closed_loop", str(sc), "--gain", "constant"], cwd=work,
                       capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr[-800:]
    written = [p for p in tmp_path.rglob("*") if p.is_file() and p.suffix in (".csv", ".json", ".png")]
    assert written and all(work / "out" in p.parents for p in written), written
