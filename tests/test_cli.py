"""The process front ends: --help works, bad input exits 2, an unusable bus exits 3 with a clear error."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / "hil" / "scenarios" / "paper.toml")


def run(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout)


@pytest.mark.parametrize("module", ["firmware_py", "plant_sim", "hil.sil", "hil.closed_loop", "hil.paper_figures",
                                    "hil.campaign", "can_db", "hil.timing", "hil.probe", "hil.profile", "hil.buslog",
                                    "hil.replay"])
def test_help(module):
    r = run(module, "--help")
    assert r.returncode == 0 and "usage" in r.stdout


def test_controller_bad_config_exits_2(tmp_path):
    cfg = tmp_path / "p.toml"
    cfg.write_text("[runtime]\nstale_encoder_periods = 0\n")
    r = run("firmware_py", "-i", "virtual", "-c", "x", "--config", str(cfg), "--max-ticks", "1")
    assert r.returncode == 2 and "runtime.stale_encoder_periods" in r.stderr


def test_controller_bad_spin_or_priority_exits_2():
    r = run("firmware_py", "-i", "virtual", "-c", "x", "--rate", "1000", "--spin-us", "1000", "--max-ticks", "1")
    assert r.returncode == 2 and "--spin-us" in r.stderr
    r = run("firmware_py", "-i", "virtual", "-c", "x", "--priority", "0", "--max-ticks", "1")
    assert r.returncode == 2 and "--priority" in r.stderr


def test_profile_bad_scenario_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 3\n")
    r = run("hil.profile", "step", str(bad))
    assert r.returncode == 2 and "bad.toml" in r.stderr


def test_profile_loop_over_generated_worlds():
    """The loop's breakdown over a campaign's worlds: every tick of each world counted, its parts named."""
    import json
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import world
    r = run("hil.profile", "loop", "--family", "easy", "--first", "100000", "--count", "2", "--rate", "20", "--json",
            timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    # the same worlds through hil.loop: the profile stops where a run stops (goal or collision) or at
    # the time limit, so it counts one tick per trace row
    ticks = 0
    for seed in (100000, 100001):
        sc = world("easy", seed)
        run_ = run_closed_loop(sc, controller_params(sc), 20.0)
        ticks += len(run_.rows) - (1 if run_.outcome == "collision" else 0)
    assert res["ticks"] == ticks and res["rate_hz"] == 20.0
    assert set(res["per_tick_us"]) == {"plant_frames", "controller_receive", "controller_tick", "plant_receive",
                                       "physics", "step_inside_tick"}


def test_controller_unusable_bus_exits_3():
    r = run("firmware_py", "-i", "socketcan", "-c", "nosuchcan0", "--max-ticks", "1")
    assert r.returncode == 3 and "cannot open the CAN bus" in r.stderr


def test_controller_on_a_silent_bus_stays_in_safe_stop_and_writes_its_record(tmp_path):
    rec = tmp_path / "rec.csv"
    r = run("firmware_py", "-i", "virtual", "-c", "silent", "--rate", "200", "--max-ticks", "20", "--goal", "1", "0",
            "0.1", "--record", str(rec))
    assert r.returncode == 0, r.stderr
    lines = rec.read_text().splitlines()
    assert len(lines) == 21 and all(",SAFE_STOP," in line for line in lines[1:])
    assert "ticks 20" in r.stderr
    assert "profile lcnav" not in r.stderr                     # debug only with -v
    r = run("firmware_py", "-i", "virtual", "-c", "silent", "--rate", "200", "--max-ticks", "5", "-v")
    assert r.returncode == 0 and "profile lcnav, 200 Hz" in r.stderr and "ticks 5" in r.stderr
    r = run("firmware_py", "-i", "virtual", "-c", "silent", "--rate", "200", "--max-ticks", "5", "-q")
    assert r.returncode == 0 and "ticks 5" not in r.stderr     # the closing figures are information


def test_plant_bad_scenario_exits_2(tmp_path):
    bad = tmp_path / "b.toml"
    bad.write_text('name = "b"\n[target]\nx = 1\n')
    r = run("plant_sim", str(bad), "-i", "virtual", "-c", "x")
    assert r.returncode == 2 and "target.y: missing" in r.stderr


def test_sil_bad_scenario_exits_2(tmp_path):
    r = run("hil.sil", str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and "missing.toml" in r.stderr


def test_sil_refuses_oracle_perception_over_can():
    r = run("hil.sil", PAPER, "--perception", "oracle")
    assert r.returncode == 2 and "perception" in r.stderr


def test_runtime_record_does_not_grow_without_a_file():
    from firmware_py import Params
    from firmware_py.node import ControllerNode
    from firmware_py.runtime import RecordWriter
    node = ControllerNode(Params(), 0.01)
    w = RecordWriter(None)
    for _ in range(50):
        node.tick()
        w.write(node)
    assert node.records == []


def test_software_filtered_buses_get_no_filters():
    """python-can's software filtering would end a non-blocking drain early: the controller must not use it."""
    import can

    from can_db.link import BusLink
    with can.Bus(interface="virtual", channel="f") as bus:
        link = BusLink(bus)
        assert link.use_kernel_filters({0x200}) is False
        assert not bus.filters and link.filters is None


def test_every_console_script_resolves_and_answers_help():
    """Issue 26 #7: console scripts for every tool (pyproject [project.scripts]); each entry point is a
    main(argv) whose --help exits 0, and each package ships py.typed."""
    import importlib
    try:
        import tomllib
    except ModuleNotFoundError:   # Python 3.10
        import tomli as tomllib
    from pathlib import Path

    import pytest
    root = Path(__file__).resolve().parents[1]
    scripts = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]
    assert {"lcnav-controller", "lcnav-commission", "lcnav-campaign", "lcnav-faults", "lcnav-buslog",
            "lcnav-replay", "lcnav-timing", "lcnav-bench", "lcnav-candb"} <= set(scripts)
    for name, target in scripts.items():
        mod, fn = target.split(":")
        main = getattr(importlib.import_module(mod), fn)
        with pytest.raises(SystemExit) as e:
            main(["--help"])
        assert e.value.code == 0, name
    for pkg in ("firmware_py", "plant_sim", "can_db", "hil"):
        assert (root / pkg / "py.typed").exists()


def test_the_controller_plant_and_codec_do_not_need_numpy():
    """Issue 26 #8: numpy is the world generator's (the `hil` extra), not a core dependency: the
    processes a base runs import no numpy."""
    code = ("import sys, firmware_py.__main__, firmware_py.runtime, firmware_py.commission, plant_sim.__main__, "
            "plant_sim.runtime, can_db.__main__, can_db.codec, can_db.secoc; "
            "print('numpy' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_fault_forwarder_has_no_short_b():
    """Issue 26 #7: every tool's -b is the bitrate; the forwarder's sides are long options only."""
    r = run("hil.faults", "forward", "--help")
    assert r.returncode == 0 and "--base-side" in r.stdout and "--controller-side" in r.stdout
    r = run("hil.faults", "forward", "-a", "udp_multicast:x", "-b", "udp_multicast:y", "--faults", "drop:p=0.1")
    assert r.returncode == 2


def test_every_tool_takes_v_and_q_and_an_error_survives_q(tmp_path):
    """Issue 26 #4: what a tool says on stderr goes through logging, -v more, -q less; an error is
    said even with -qq (and exits 2 as before); -q hides progress."""
    for module, args in (("hil.replay", ["nofamily:3", "--out", str(tmp_path / "r.html")]),
                         ("hil.closed_loop", [str(tmp_path / "missing.toml")]),
                         ("firmware_py", ["--config", str(tmp_path / "missing.toml")])):
        for q in ([], ["-q"], ["-qq"]):
            r = run(module, *args, *q)
            assert r.returncode == 2 and "error:" in r.stderr, (module, q, r.stderr)
    for module in ("hil.sil", "plant_sim", "hil.timing", "hil.bench", "firmware_py.commission", "hil.campaign"):
        r = run(module, "--help")
        assert "-v, --verbose" in r.stdout and "-q, --quiet" in r.stdout, module
    r = run("hil.faults", "campaign", "--help")
    assert "-q, --quiet" in r.stdout
    common = ["campaign", "--out", str(tmp_path / "rel"), "--seeds", "1", "--scenarios", "paper", "--classes", "none",
              "--jobs", "1", "--progress", "lines"]
    r = run("hil.faults", *common, timeout=300)
    assert r.returncode == 0 and "progress: 1/1" in r.stderr
    r = run("hil.faults", *common[:2], str(tmp_path / "rel2"), *common[3:], "-q", timeout=300)
    assert r.returncode == 0 and "progress:" not in r.stderr


def test_the_licence_is_apache_2_in_the_file_the_metadata_and_the_readme():
    """Issue 34 #5: LICENSE, the licence field and classifier in pyproject.toml, a line in the README."""
    try:
        import tomllib
    except ModuleNotFoundError:   # Python 3.10
        import tomli as tomllib
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    assert "Apache License" in (root / "LICENSE").read_text() and "Version 2.0" in (root / "LICENSE").read_text()
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    assert project["license"] == {"text": "Apache-2.0"}
    assert "License :: OSI Approved :: Apache Software License" in project["classifiers"]
    assert "Apache License, Version 2.0" in (root / "README.md").read_text()
