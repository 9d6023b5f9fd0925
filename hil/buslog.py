"""Bus logs: a recorder process that keeps up, a completeness check, and telemetry read back from a log.

``python -m hil.buslog record -i IFACE -c CHANNEL --out bus.log`` is the SIL's independent observer
(like ``candump -l``): its own process with a large kernel receive buffer (SO_RCVBUFFORCE where
permitted), so a recorder that is not scheduled for a while finds the frames queued in the kernel
instead of losing them; on SIGTERM it drains what is queued before it closes the file. It never
sends, and nobody waits for it: the controller and the plant do not depend on it keeping up.

A logger that cannot keep up anyway is a fault like any other, so ``check_log`` compares what was
logged with what the senders say they sent (``BusLink``'s per-ID transmit counters, written by
both processes) and locates the gaps in the ticks the frames carry. ``hil.sil`` writes the result
into ``summary.json`` (``bus_log``), says so on stdout, and marks the gaps in the figures drawn
from the log.

``python -m hil.buslog check RUN_DIR`` re-checks a SIL run directory (for example after copying or
editing its ``bus.log``).
"""

from __future__ import annotations

import argparse
import logging
import json
import math
import os
import signal
import socket
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import can

from can_db import cliargs
from can_db.bases import build_database
from can_db.codec import Codec, CtrlPose, CtrlStatus, CtrlTelem, FrameError, Sync
from can_db.config import BusConfigError, load_bus_config
from can_db.report import MODE_NAMES

DEFAULT_RCVBUF = 64 << 20     #: bytes asked for the recorder's socket: a whole SIL run's frames fit
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)


# -- the recorder ---------------------------------------------------------------------------------

log = logging.getLogger("lcnav.buslog")   #: what the tool says on stderr (-v/-q)


def bus_socket(bus: can.BusABC) -> socket.socket | None:
    """The OS socket under a python-can bus, where the interface has one we know how to reach."""
    s = getattr(bus, "socket", None)                      # socketcan
    if isinstance(s, socket.socket):
        return s
    mc = getattr(bus, "_multicast", None)                 # udp_multicast (private attribute)
    s = getattr(mc, "_socket", None)
    return s if isinstance(s, socket.socket) else None


def enlarge_rcvbuf(sock: socket.socket | None, size: int) -> int | None:
    """Ask for ``size`` bytes of receive buffer (beyond rmem_max where permitted); the size granted."""
    if sock is None:
        return None
    for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
            break
        except OSError:
            continue
    try:
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except OSError:
        return None


def udp_drops(sock: socket.socket | None) -> int | None:
    """Datagrams the kernel dropped for this UDP socket (full receive buffer), from /proc/net/udp."""
    if sock is None or sock.type != socket.SOCK_DGRAM:
        return None
    try:
        inode = os.fstat(sock.fileno()).st_ino
        for name in ("/proc/net/udp", "/proc/net/udp6"):
            for line in Path(name).read_text().splitlines()[1:]:
                parts = line.split()
                if len(parts) >= 13 and parts[9] == str(inode):
                    return int(parts[-1])
    except (OSError, ValueError):
        return None
    return None


def record(iface: str, channel: str, out: Path, rcvbuf: int, stop: threading.Event,
           ready=lambda info: None, port: int | None = None) -> dict[str, Any]:
    """Log every frame to ``out`` (candump format) until ``stop``; then drain the kernel queue and close."""
    kw: dict[str, Any] = {"port": port} if port is not None else {}
    bus = can.Bus(interface=iface, channel=channel, receive_own_messages=False, **kw)
    sock = bus_socket(bus)
    granted = enlarge_rcvbuf(sock, rcvbuf) if rcvbuf > 0 else (
        enlarge_rcvbuf(sock, 1) if sock is not None else None)   # 0: the kernel's minimum (tests)
    writer = can.Logger(str(out), channel=channel if iface == "socketcan" else "udp0")
    n = 0
    errors = 0
    info: dict[str, Any] = {"rcvbuf_bytes": granted}
    ready(info)
    try:
        while not stop.is_set():
            try:
                m = bus.recv(0.2)
            except (can.CanError, OSError):
                errors += 1
                stop.wait(0.05)
                continue
            if m is not None:
                writer.on_message_received(m)
                n += 1
        while True:   # the senders are done: whatever the kernel still holds is ours
            try:
                m = bus.recv(0.2)
            except (can.CanError, OSError):
                errors += 1
                break
            if m is None:
                break
            writer.on_message_received(m)
            n += 1
        info.update(frames=n, recv_errors=errors, kernel_drops=udp_drops(sock))
    finally:
        writer.stop()
        bus.shutdown()
    return info


# -- completeness ---------------------------------------------------------------------------------

def _id_key(fid: int) -> str:
    return f"0x{fid:03X}"


def _parse_ids(d: Mapping[str, int] | None) -> dict[int, int]:
    return {int(k, 16): int(v) for k, v in (d or {}).items()}


def expected_frames(controller_stats: Mapping[str, Any] | None, plant_summary: Mapping[str, Any] | None,
                    controller_ids: set[int]) -> tuple[dict[int, int], dict[str, str]]:
    """What the senders say they sent, per ID, and where each side's figure came from.

    The controller writes its counters when it exits; one that was killed (SIGKILL) writes none,
    and then the frames the plant received from it are the best account there is (a lower bound,
    said so in ``source``).
    """
    exp: dict[int, int] = {}
    source = {}
    plant_link = (plant_summary or {}).get("link") or {}
    for fid, n in _parse_ids(plant_link.get("tx_by_id")).items():
        exp[fid] = exp.get(fid, 0) + n
    source["plant"] = "plant's transmit counters" if plant_link else "missing"
    ctrl_link = (controller_stats or {}).get("link") or {}
    if ctrl_link:
        for fid, n in _parse_ids(ctrl_link.get("tx_by_id")).items():
            exp[fid] = exp.get(fid, 0) + n
        source["controller"] = "controller's transmit counters"
    else:
        for fid, n in _parse_ids(plant_link.get("rx_by_id")).items():
            if fid in controller_ids:
                exp[fid] = exp.get(fid, 0) + n
        source["controller"] = "no counters (the controller did not exit normally): frames the plant received from it"
    return exp, source


def _gaps(ticks: list[int]) -> list[list[int]]:
    """Missing tick ranges [first, last] in an increasing tick sequence."""
    out = []
    for a, b in zip(ticks, ticks[1:]):
        if b > a + 1:
            out.append([a + 1, b - 1])
    return out


def _unwrap(values: list[int], bits: int) -> list[int]:
    out, wraps, last = [], 0, None
    span = 1 << bits
    for v in values:
        if last is not None and v < last - span // 2:
            wraps += 1
        last = v
        out.append(wraps * span + v)
    return out


def check_log(log: Path, expected: Mapping[int, int], expected_source: Mapping[str, str] | None = None,
              last_tick: int | None = None, recorder: Mapping[str, Any] | None = None, db=None) -> dict[str, Any]:
    """The bus log against the senders' counts: per ID expected / logged / missing (and frames no
    sender claimed), plus the controller ticks (CTRL_STATUS.Tick) missing from the log. ``db``: the
    run's bus database (default: the lcnav profile's)."""
    codec = Codec(db, strict=False)
    logged: dict[int, int] = {}
    status_ticks16: list[int] = []
    sync_ticks: list[int] = []
    status_id, sync_id = codec.frame_id("CTRL_STATUS"), codec.frame_id("SYNC")
    unreadable = None
    n_read = 0
    try:
        for msg in can.LogReader(str(log)):
            fid = msg.arbitration_id
            logged[fid] = logged.get(fid, 0) + 1
            n_read += 1
            if n_read % 1_000_000 == 0:   # a long log is read as a stream, and never in silence
                logging.getLogger("lcnav.buslog").info(f"buslog: {n_read:,} frames of {log} read so far")
            if fid == status_id or fid == sync_id:
                try:
                    f = codec.decode(msg)
                except FrameError:
                    continue
                if isinstance(f, CtrlStatus):
                    status_ticks16.append(f.tick)
                elif isinstance(f, Sync):
                    sync_ticks.append(f.tick)
    except (OSError, ValueError) as e:
        unreadable = str(e)
    ids = sorted(set(expected) | set(logged))
    missing = {fid: max(0, expected.get(fid, 0) - logged.get(fid, 0)) for fid in ids}
    extra = {fid: logged.get(fid, 0) - expected.get(fid, 0) for fid in ids if logged.get(fid, 0) > expected.get(fid, 0)}
    ticks = sorted(set(_unwrap(status_ticks16, 16)))
    gaps = _gaps(ticks)
    if ticks and ticks[0] > 0:
        gaps.insert(0, [0, ticks[0] - 1])
    if ticks and last_tick is not None and ticks[-1] < last_tick:
        gaps.append([ticks[-1] + 1, last_tick])
    if not ticks and last_tick is not None and last_tick >= 0:
        gaps.append([0, last_tick])
    n_exp, n_log = sum(expected.values()), sum(logged.values())
    n_missing = sum(missing.values())
    return {
        "complete": n_missing == 0 and unreadable is None,
        "frames": n_log,
        "log_frames_expected": n_exp,
        "log_frames_missing": n_missing,
        "expected_by_id": {_id_key(k): expected.get(k, 0) for k in ids},
        "logged_by_id": {_id_key(k): logged.get(k, 0) for k in ids},
        "missing_by_id": {_id_key(k): v for k, v in missing.items() if v},
        "unclaimed_by_id": {_id_key(k): v for k, v in extra.items()},
        "expected_source": dict(expected_source or {}),
        #: a sender's own count is lost (killed): what is expected is what its peer received, a lower bound
        "expected_is_lower_bound": any(v.startswith("no counters") for v in (expected_source or {}).values()),
        "missing_controller_ticks": gaps,
        "sync_ticks_logged": len(sync_ticks),
        "recorder": dict(recorder or {}),
        "unreadable": unreadable,
    }


def describe(check: Mapping[str, Any]) -> str:
    """One line for stdout."""
    if check["complete"] and check.get("expected_is_lower_bound"):
        return (f"bus log: {check['frames']} frames logged, none missing of the {check['log_frames_expected']} "
                "counted (the controller did not exit normally: its own count is lost, so the frames it sent that "
                "the base does not read are not checked)")
    if check["complete"]:
        extra = sum(check.get("unclaimed_by_id", {}).values())
        return (f"bus log complete: {check['frames']} of {check['log_frames_expected']} frames"
                + (f" (and {extra} more that no process of the run claims sending: "
                   + ", ".join(f"{k} {v}" for k, v in check["unclaimed_by_id"].items()) + ")" if extra else ""))
    ids = ", ".join(f"{k} {v}" for k, v in check["missing_by_id"].items())
    gaps = check["missing_controller_ticks"]
    where = "; controller ticks missing " + ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in gaps[:6]) + \
        (" ..." if len(gaps) > 6 else "") if gaps else ""
    return (f"bus log INCOMPLETE: {check['log_frames_missing']} of {check['log_frames_expected']} frames missing "
            f"({ids}){where}" + (f"; unreadable: {check['unreadable']}" if check.get("unreadable") else ""))


# -- telemetry from a log -------------------------------------------------------------------------

@dataclass
class BusTrace:
    t: list[float] = field(default_factory=list)        #: CTRL_STATUS receive time, s from the first frame
    tick: list[int] = field(default_factory=list)       #: controller tick k (CTRL_STATUS.Tick, unwrapped)
    mode: list[str] = field(default_factory=list)
    V: list[float] = field(default_factory=list)
    k1: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    theta: list[float] = field(default_factory=list)
    events: list[int] = field(default_factory=list)     #: CTRL_STATUS.Events of each status
    pose_tick: list[int] = field(default_factory=list)  #: the controller tick of each CTRL_POSE
    frames: int = 0
    undecodable: int = 0
    by_id: dict[int, int] = field(default_factory=dict)
    first_ts: float | None = None
    last_ts: float | None = None

    def gaps(self) -> list[tuple[int, int]]:
        """Missing controller ticks [first, last] between the ticks the log has."""
        return [(a, b) for a, b in _gaps(self.tick)]


def read_bus_log(path: Path, db=None) -> BusTrace:
    codec = Codec(db, strict=False)
    bt = BusTrace()
    pending: CtrlStatus | None = None
    pending_tick = -1
    t_status = 0.0
    wraps, last16 = 0, -1
    for msg in can.LogReader(str(path)):
        bt.frames += 1
        bt.by_id[msg.arbitration_id] = bt.by_id.get(msg.arbitration_id, 0) + 1
        if bt.first_ts is None:
            bt.first_ts = msg.timestamp
        bt.last_ts = msg.timestamp
        try:
            f = codec.decode(msg)
        except FrameError:
            bt.undecodable += 1
            continue
        if isinstance(f, CtrlStatus):
            if f.tick < last16 - 32768:
                wraps += 1
            last16 = f.tick
            pending, pending_tick, t_status = f, wraps * 65536 + f.tick, msg.timestamp - bt.first_ts
        elif isinstance(f, CtrlTelem) and pending is not None:
            bt.t.append(t_status)
            bt.tick.append(pending_tick)
            bt.mode.append(MODE_NAMES[pending.mode] if pending.mode < len(MODE_NAMES) else "?")
            bt.V.append(0.5 * f.theta_tilde ** 2)
            bt.k1.append(f.k1)
            bt.events.append(int(pending.events))
        elif isinstance(f, CtrlPose):
            bt.x.append(f.x_m)
            bt.y.append(f.y_m)
            bt.theta.append(f.theta_rad)
            bt.pose_tick.append(pending_tick)
    return bt


def with_breaks(ticks: list[int], *series: list[float]) -> tuple[list[float], ...]:
    """The series with a NaN wherever ticks are missing, so a plot does not draw across a gap."""
    outs: tuple[list[float], ...] = tuple([] for _ in range(len(series) + 1))
    last = None
    for i, k in enumerate(ticks):
        if last is not None and k > last + 1:
            for o in outs:
                o.append(math.nan)
        outs[0].append(float(k))
        for o, s in zip(outs[1:], series):
            o.append(s[i])
        last = k
    return outs


# -- CLI ------------------------------------------------------------------------------------------

def _cmd_record(a: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())

    def ready(info: dict) -> None:
        print("READY " + json.dumps(info), flush=True)
    try:
        info = record(a.interface, a.channel, a.out, a.rcvbuf, stop, ready, a.port)
    except (can.CanError, OSError, ValueError) as e:
        log.error(f"error: cannot record: {e}")
        return 3
    print(json.dumps(info), flush=True)
    return 0


def _cmd_check(a: argparse.Namespace) -> int:
    run = a.run_dir
    try:
        summary = json.loads((run / "summary.json").read_text())
        plant = json.loads((run / "plant" / "summary.json").read_text())
    except (OSError, ValueError) as e:
        log.error(f"error: {run}: not a SIL run directory ({e})")
        return 2
    stats_p = run / "controller_stats.json"
    stats = json.loads(stats_p.read_text()) if stats_p.exists() else None
    try:
        db = build_database(load_bus_config(run / "params.toml")[0])
    except (BusConfigError, OSError):
        db = None
    exp, src = expected_frames(stats, plant, controller_frame_ids(db))
    chk = check_log(run / "bus.log", exp, src, (summary.get("sil") or {}).get("last_controller_tick"), db=db)
    print(json.dumps(chk, indent=2) if a.json else describe(chk))
    return 0 if chk["complete"] else 1


def controller_frame_ids(db=None) -> set[int]:
    codec = Codec(db)
    return {m.frame_id for m in codec.db.messages if "Controller" in m.senders}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.buslog", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="log every frame (candump format) until SIGTERM/SIGINT, then drain and exit")
    r.add_argument("-i", "--interface", required=True, help="python-can interface (socketcan, udp_multicast, ...)")
    r.add_argument("-c", "--channel", required=True)
    r.add_argument("--port", type=int, help="udp_multicast port (default python-can's)")
    r.add_argument("--out", type=Path, required=True, help="candump .log file to write")
    r.add_argument("--rcvbuf", type=int, default=DEFAULT_RCVBUF, metavar="BYTES",
                   help=f"kernel receive buffer to ask for (default {DEFAULT_RCVBUF >> 20} MiB; 0: the kernel's minimum)")
    c = sub.add_parser("check", help="compare a SIL run's bus.log with what the processes sent; exit 1 if incomplete")
    c.add_argument("run_dir", type=Path)
    c.add_argument("--json", action="store_true", help="the whole check as JSON")
    for _sp in sub.choices.values():
        cliargs.add_verbosity(_sp)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    if a.cmd == "record":
        if a.rcvbuf < 0:
            p.error(f"--rcvbuf: must be >= 0, got {a.rcvbuf}")
        return _cmd_record(a)
    return _cmd_check(a)


if __name__ == "__main__":
    sys.exit(main())
