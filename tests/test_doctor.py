"""python -m firmware_py.doctor on canned 'ip -json -details -statistics link show' outputs and host facts.

The can0 files (tests/data/ip_can0_*.json) are written in iproute2's JSON format (the keys of its
iplink_can.c: state, berr_counter, restart_ms, bittiming, txqlen) for a gs_usb adapter as it comes
up by default (restart-ms 0, txqueuelen 10) and as docs/deploy.md sets it; the vcan0 output was
captured in the vcan VM."""

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_py.doctor import FAIL, OK, WARN, Host, check_host, check_interface, main

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
FRESH = json.loads((DATA / "ip_can0_fresh.json").read_text())[0]
SET_UP = json.loads((DATA / "ip_can0_set_up.json").read_text())[0]
VCAN = {"ifindex": 2, "ifname": "vcan0", "flags": ["NOARP", "UP", "LOWER_UP"], "mtu": 72, "qdisc": "noqueue",
        "operstate": "UNKNOWN", "txqlen": 1000, "link_type": "can", "linkinfo": {"info_kind": "vcan"},
        "stats64": {"rx": {"bytes": 0, "packets": 0, "errors": 0, "dropped": 0},
                    "tx": {"bytes": 0, "packets": 0, "errors": 0, "dropped": 0}}}
WELL = dict(euid=1000, rtprio_limit=99, memlock_limit=-1, governors={0: "performance", 1: "performance"})


def fails(findings):
    return [f.what for f in findings if f.level == FAIL]


def test_a_well_set_host_and_can0_have_nothing_to_fix():
    h = Host("can0", SET_UP, **WELL)
    assert fails(check_interface(h, profile="odrive") + check_host(h)) == []


@pytest.mark.parametrize("change,words", [
    (lambda L: L["linkinfo"]["info_data"].update(restart_ms=0), "restart-ms 0"),
    (lambda L: L.update(txqlen=10), "txqueuelen 10"),
    (lambda L: L.update(flags=["NOARP", "ECHO"]), "interface is down"),
    (lambda L: L["linkinfo"]["info_data"].update(state="BUS-OFF", berr_counter={"tx": 255, "rx": 0}), "BUS-OFF"),
    (lambda L: L["linkinfo"]["info_data"].update(state="ERROR-PASSIVE"), "ERROR-PASSIVE"),
    (lambda L: L["linkinfo"]["info_data"]["bittiming"].update(bitrate=250000), "bitrate 250000"),
])
def test_each_interface_problem_is_found_with_its_fix(change, words):
    L = copy.deepcopy(SET_UP)
    change(L)
    found = [f for f in check_interface(Host("can0", L, **WELL), profile="agilex") if f.level == FAIL]
    assert len(found) == 1 and words in found[0].what and found[0].fix, found


def test_the_default_can0_has_two_things_to_fix():
    assert len(fails(check_interface(Host("can0", FRESH, **WELL)))) == 2     # restart-ms 0, txqueuelen 10


@pytest.mark.parametrize("host,words", [
    (dict(WELL, rtprio_limit=0), "no real-time priority"),
    (dict(WELL, governors={0: "powersave", 1: "performance"}), "powersave on CPU 0"),
])
def test_each_host_problem_is_found(host, words):
    f = fails(check_host(Host("can0", SET_UP, **host)))
    assert len(f) == 1 and words in f[0]


def test_advice_is_not_a_failure():
    h = Host("can0", SET_UP, **dict(WELL, governors={0: "schedutil"}, memlock_limit=8 << 20))
    levels = [f.level for f in check_host(h)]
    assert levels.count(WARN) == 2 and FAIL not in levels


def test_a_vcan_is_said_to_be_one_and_not_failed_for_what_it_lacks():
    f = check_interface(Host("vcan0", VCAN, **WELL))
    assert fails(f) == [] and any("virtual CAN" in x.what for x in f) and f[0].level == OK


def test_no_such_interface_is_a_failure():
    assert fails(check_interface(Host("can7", None, **WELL))) == ["can7: no such interface"]


def test_the_cli_reads_a_file_and_exits_1_on_a_problem_0_when_set_up(tmp_path, capsys):
    assert main(["--ip-json", str(DATA / "ip_can0_fresh.json"), "--no-host"]) == 1
    out = capsys.readouterr().out
    assert "restart-ms 0" in out and "fix: sudo ip link set can0" in out and "2 to fix" in out
    assert main(["--ip-json", str(DATA / "ip_can0_set_up.json"), "--no-host"]) == 0
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["--ip-json", str(bad)]) == 2
    r = subprocess.run([sys.executable, "-m", "firmware_py.doctor", "--bitrate", "-5"], capture_output=True, text=True)
    assert r.returncode == 2 and "bitrate" in r.stderr
