"""python -m firmware_py.doctor: is this host and its CAN interface set up to run the controller?

Reads the interface's state (``ip -details -statistics -json link show DEV``, iproute2) and the
host's (real-time priority allowed, the CPU frequency governor, memory locking) and says, for each
finding, what to fix, with the command. Exit 1 on anything that would make the controller miss its
deadlines or stay bus-off (a FAIL), 0 otherwise (WARN lines are advice), 2 on a bad command line.

Every check is a pure function of what was read (``Host``), so canned ``ip -json`` outputs of a real
can0 test the same code a robot's computer runs. A vcan has no bitrate, no bus-off and no
restart-ms: said as such, not failed.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from can_db import cliargs

OK, WARN, FAIL, INFO = "OK", "WARN", "FAIL", "INFO"
#: a transmit queue shorter than this fills within one period of a busy 100 Hz profile (ODrive: 4-8 frames
#: a tick, and the reports), and the kernel then refuses frames (ENOBUFS)
MIN_TXQUEUELEN = 100
#: the controller's SCHED_FIFO priority (``--priority``, default 50): RLIMIT_RTPRIO must allow it
RT_PRIORITY = 50
#: bitrates the base profiles run at (AgileX: fixed 500 kbit/s; ODrive: 250k-1M as configured)
PROFILE_BITRATES = {"agilex": (500000,), "odrive": (250000, 500000, 1000000), "lcnav": None}


@dataclass(frozen=True)
class Finding:
    level: str
    what: str
    fix: str = ""

    def line(self) -> str:
        return f"{self.level:<4}  {self.what}" + (f"\n      fix: {self.fix}" if self.fix else "")


@dataclass
class Host:
    """What was read from the machine (or given by a test)."""

    channel: str
    link: dict | None                    #: one entry of ``ip -json -details -statistics link show DEV``; None: no such device
    euid: int = 0
    rtprio_limit: int = 0                #: RLIMIT_RTPRIO soft limit
    memlock_limit: int = 0               #: RLIMIT_MEMLOCK soft limit (bytes; -1 unlimited)
    governors: dict[int, str] = field(default_factory=dict)   #: cpu -> scaling_governor (empty: no cpufreq)
    ip_error: str | None = None


def read_host(channel: str, sysfs: Path = Path("/sys")) -> Host:
    """The live machine: ``ip`` for the link, ``resource`` for the limits, sysfs for the governors."""
    link, err = None, None
    try:
        r = subprocess.run(["ip", "-json", "-details", "-statistics", "link", "show", "dev", channel],
                           capture_output=True, text=True, timeout=10)
        if r.returncode == 0:
            entries = json.loads(r.stdout or "[]")
            link = entries[0] if entries else None
        elif "does not exist" not in (r.stderr or ""):
            err = (r.stderr or "").strip() or f"ip exited {r.returncode}"
    except (OSError, subprocess.SubprocessError, ValueError) as e:
        err = f"could not run ip: {e}"
    governors = {}
    for p in sorted((sysfs / "devices/system/cpu").glob("cpu[0-9]*/cpufreq/scaling_governor")):
        try:
            governors[int(p.parent.parent.name[3:])] = p.read_text().strip()
        except (OSError, ValueError):
            pass
    rt = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    ml = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
    return Host(channel, link, os.geteuid(), -1 if rt == resource.RLIM_INFINITY else rt,
                -1 if ml == resource.RLIM_INFINITY else ml, governors, err)


def check_interface(h: Host, bitrate: int | None = None, profile: str | None = None) -> list[Finding]:
    """The CAN interface: there, up, a real CAN controller set to recover from bus-off by itself, at
    the bitrate the base runs, with a queue that holds a busy period, and not bus-off or passive now."""
    ch = h.channel
    if h.ip_error:
        return [Finding(FAIL, f"{ch}: could not read the interface ({h.ip_error})", "install iproute2 (ip)")]
    if h.link is None:
        return [Finding(FAIL, f"{ch}: no such interface",
                        f"check the adapter and its driver (dmesg | grep -i can); list them: ip -br link show type can")]
    L = h.link
    out: list[Finding] = []
    info = L.get("linkinfo") or {}
    kind = info.get("info_kind", L.get("link_type", "?"))
    data = info.get("info_data") or {}
    flags = L.get("flags") or []
    up = "UP" in flags
    if not up:
        out.append(Finding(FAIL, f"{ch}: the interface is down",
                           f"sudo ip link set {ch} up" + ("" if kind == "vcan" else
                                                          f" type can bitrate {bitrate or 500000} restart-ms 100")))
    else:
        out.append(Finding(OK, f"{ch}: up ({kind})"))
    if kind == "vcan":
        out.append(Finding(INFO, f"{ch}: a virtual CAN (vcan): no bitrate, no bus-off, no restart-ms to check; "
                                 "for simulation, not a robot"))
    elif kind == "can":
        restart = data.get("restart_ms")
        if restart == 0:
            out.append(Finding(FAIL, f"{ch}: restart-ms 0: after a bus-off the controller stays off the bus until "
                                     "someone restarts the link",
                               f"sudo ip link set {ch} down && sudo ip link set {ch} type can restart-ms 100 "
                               f"&& sudo ip link set {ch} up"))
        elif restart is not None:
            out.append(Finding(OK, f"{ch}: restart-ms {restart} (recovers from bus-off by itself)"))
        br = (data.get("bittiming") or {}).get("bitrate")
        want = (bitrate,) if bitrate else PROFILE_BITRATES.get(profile or "lcnav")
        if br is None:
            out.append(Finding(FAIL, f"{ch}: no bitrate set",
                               f"sudo ip link set {ch} type can bitrate {(want or (500000,))[0]} restart-ms 100"))
        elif want and br not in want:
            out.append(Finding(FAIL, f"{ch}: bitrate {br} bit/s; the base expects "
                                     + " or ".join(str(w) for w in want),
                               f"sudo ip link set {ch} down && sudo ip link set {ch} type can bitrate {want[0]} "
                               f"restart-ms 100 && sudo ip link set {ch} up"))
        else:
            out.append(Finding(OK, f"{ch}: bitrate {br} bit/s"))
        state = data.get("state")
        bc = data.get("berr_counter") or {}
        counters = f" (TEC {bc.get('tx')}, REC {bc.get('rx')})" if bc else ""
        if state in ("BUS-OFF", "ERROR-PASSIVE", "STOPPED"):
            out.append(Finding(FAIL, f"{ch}: the controller is {state}{counters}",
                               "check the wiring, the 120 ohm termination at both ends and that every node "
                               f"runs the same bitrate; then sudo ip link set {ch} down && sudo ip link set {ch} up"))
        elif state == "ERROR-WARNING":
            out.append(Finding(WARN, f"{ch}: the controller is ERROR-WARNING{counters}: errors on the bus",
                               "check the wiring and termination"))
        elif state:
            out.append(Finding(OK, f"{ch}: {state}{counters}"))
        if "berr-reporting" not in " ".join(str(c).lower() for c in (data.get("ctrlmode") or [])):
            out.append(Finding(INFO, f"{ch}: bus-error reporting is off (the controller still gets state changes: "
                                     "warning, passive, bus-off, restarted)",
                               f"to see every bus error too: sudo ip link set {ch} type can berr-reporting on"))
    else:
        out.append(Finding(WARN, f"{ch}: link type {kind!r}, not a SocketCAN CAN interface"))
    q = L.get("txqlen")
    if q is not None and kind != "vcan":
        if q < MIN_TXQUEUELEN:
            out.append(Finding(FAIL, f"{ch}: txqueuelen {q}: a busy period fills it and the kernel refuses frames "
                                     "(ENOBUFS)", f"sudo ip link set {ch} txqueuelen {MIN_TXQUEUELEN}"))
        else:
            out.append(Finding(OK, f"{ch}: txqueuelen {q}"))
    stats = (L.get("stats64") or L.get("stats") or {})
    tx = stats.get("tx") or {}
    if tx.get("dropped") or tx.get("errors"):
        out.append(Finding(WARN, f"{ch}: {tx.get('dropped', 0)} frames dropped and {tx.get('errors', 0)} errors on "
                                 "transmit since it came up"))
    return out


def check_host(h: Host) -> list[Finding]:
    """Real-time priority allowed, the governor, memory locking."""
    out: list[Finding] = []
    if h.euid == 0 or h.rtprio_limit == -1 or h.rtprio_limit >= RT_PRIORITY:
        out.append(Finding(OK, f"real-time priority allowed ({'root' if h.euid == 0 else f'RLIMIT_RTPRIO {h.rtprio_limit}'})"))
    else:
        out.append(Finding(FAIL, f"no real-time priority (RLIMIT_RTPRIO {h.rtprio_limit}, not root): --rt cannot get "
                                 "SCHED_FIFO, and any busy process delays the 10 ms loop",
                           f"LimitRTPRIO={RT_PRIORITY} in the controller's systemd unit (docs/deploy.md), or "
                           f"'@robot - rtprio {RT_PRIORITY}' in /etc/security/limits.d/"))
    if not h.governors:
        out.append(Finding(INFO, "no CPU frequency scaling here (no cpufreq in sysfs)"))
    else:
        slow = sorted(c for c, g in h.governors.items() if g == "powersave")
        if slow:
            out.append(Finding(FAIL, f"CPU governor powersave on CPU {', '.join(map(str, slow))}: the clock stays low "
                                     "and a tick takes several times longer",
                               "echo performance | sudo tee /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor"))
        elif any(g not in ("performance",) for g in h.governors.values()):
            out.append(Finding(WARN, "CPU governor " + ", ".join(sorted(set(h.governors.values())))
                               + ": the first ticks after idle run at a low clock",
                               "echo performance | sudo tee /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor"))
        else:
            out.append(Finding(OK, "CPU governor performance"))
    if h.euid == 0 or h.memlock_limit == -1 or h.memlock_limit >= 64 << 20:
        out.append(Finding(OK, "memory locking allowed"))
    else:
        out.append(Finding(WARN, f"memory locking limited to {h.memlock_limit >> 10} KiB: a page fault can "
                                 "stall a tick", "LimitMEMLOCK=infinity in the systemd unit"))
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m firmware_py.doctor", description=__doc__.splitlines()[0],
                                epilog="Exit 0: nothing to fix (WARN lines are advice); 1: something to fix (FAIL); "
                                       "2: a bad command line.")
    p.add_argument("-c", "--channel", default="can0", help="the CAN interface (default can0)")
    p.add_argument("--bitrate", type=cliargs.positive_int, help="the bitrate the bus must run (default: the base "
                                                                  "profile's usual ones)")
    p.add_argument("--base", choices=tuple(PROFILE_BITRATES), help="the base profile (its bitrates)")
    p.add_argument("--ip-json", type=Path, help="read the interface from this file (the output of "
                                                "'ip -json -details -statistics link show dev CHANNEL') instead")
    p.add_argument("--no-host", action="store_true", help="check the interface only")
    return p


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    h = read_host(a.channel)
    if a.ip_json is not None:
        try:
            entries = json.loads(a.ip_json.read_text())
        except (OSError, ValueError) as e:
            print(f"error: --ip-json {a.ip_json}: {e}", file=sys.stderr)
            return 2
        if isinstance(entries, dict):
            entries = [entries]
        if not isinstance(entries, list) or (entries and not isinstance(entries[0], dict)):
            print(f"error: --ip-json {a.ip_json}: expected the JSON list 'ip -json link show' prints", file=sys.stderr)
            return 2
        h.link, h.ip_error = (entries[0] if entries else None), None
        if h.link is not None:
            h.channel = h.link.get("ifname", a.channel)
    findings = check_interface(h, a.bitrate, a.base) + ([] if a.no_host else check_host(h))
    for f in findings:
        print(f.line())
    bad = sum(f.level == FAIL for f in findings)
    print(f"{bad} to fix" if bad else "nothing to fix")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
