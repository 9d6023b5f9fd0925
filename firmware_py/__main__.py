"""python -m firmware_py: the navigation controller as a CAN node (realtime or lockstep)."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path

import can
from can.cli import add_bus_arguments, create_bus_from_namespace

from can_db import cliargs
from can_db.bases import BASES
from can_db.link import BusLink
from can_db.secoc import SecurityError, make_authenticator
from firmware_py.core.geometry import Pose
from firmware_py.node import ControllerNode
from firmware_py.params import ConfigError, Params, load_params, params_from_tables
from firmware_py.runtime import RecordWriter, Scheduler, request_realtime, run_lockstep, run_realtime
from firmware_py.core.step import Target


log = logging.getLogger("lcnav.controller")   #: what the tool says on stderr (-v/-q)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m firmware_py", description=__doc__.splitlines()[0],
                                epilog="Bus options not given on the command line come from python-can's "
                                       "configuration (~/.canrc, can.ini, CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE).")
    add_bus_arguments(p)
    p.add_argument("--rate", type=cliargs.rate_hz, default=100.0, metavar="HZ", help="control rate (default 100)")
    p.add_argument("--config", type=Path, help="params TOML ([robot], [controller], [runtime], [base], [security])")
    p.add_argument("--base", choices=BASES, help="base profile (overrides the config's [base] profile; default lcnav)")
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument("--trigger", choices=("period", "feedback"), default="period",
                   help="realtime: tick at fixed deadlines (period), or on the arrival of the base's feedback "
                        "with the period as a watchdog: no feedback within 1.5 periods and the tick runs anyway")
    p.add_argument("--rt", action="store_true", help="SCHED_FIFO, CPU affinity (--cpu) and gc.freeze(); warns if not permitted")
    p.add_argument("--cpu", type=cliargs.non_negative_int, help="CPU to pin to with --rt")
    p.add_argument("--priority", type=cliargs.priority, default=50, help="SCHED_FIFO priority with --rt (1-99, default 50)")
    p.add_argument("--spin-us", type=cliargs.non_negative, default=0.0, metavar="US",
                   help="realtime: wake up US before each deadline and poll the clock up to it (tick starts within "
                        "~1 µs of the deadline unless the wake-up itself is later than US; costs up to US of CPU "
                        "per period; for a controller on a CPU of its own). Default 0: sleep to the deadline")
    p.add_argument("--start", type=cliargs.finite, nargs=3, metavar=("X", "Y", "THETA"), default=(0.0, 0.0, 0.0),
                   help="initial odometry pose (m, m, rad)")
    p.add_argument("--goal", type=cliargs.finite, nargs=3, metavar=("X", "Y", "R"),
                   help="initial target (otherwise IDLE until a GOAL frame); checked against the goal limits")
    p.add_argument("--record", type=Path, help="write the controller's own per-tick record (CSV) here")
    p.add_argument("--max-ticks", type=cliargs.positive_int, help="stop after this many ticks")
    p.add_argument("--stats", type=Path, help="write loop statistics (exec time, lateness, overruns) as JSON at exit")
    p.add_argument("--idle-exit", type=cliargs.positive, default=10.0, metavar="S",
                   help="lockstep: exit (base lost) when no SYNC came for S seconds of wall time (default 10)")
    return p


def _interface_warnings(channel: str, profile: str) -> None:
    """A SocketCAN interface set up so that it cannot work or recover (restart-ms 0: bus-off for good;
    a short transmit queue; bus-off now) is said at start-up with the command that fixes it (the
    doctor's checks; ``python -m firmware_py.doctor`` says all of it)."""
    if not channel:
        return
    from firmware_py import doctor
    try:
        h = doctor.read_host(channel)
        for f in doctor.check_interface(h, profile=profile):
            if f.level == doctor.FAIL:
                log.warning(f"warning: {f.what}" + (f"; fix: {f.fix}" if f.fix else ""))
    except Exception as e:  # noqa: BLE001 - advice only: never a reason not to start
        log.debug(f"interface check skipped: {e}")


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    if not a.spin_us < 1e6 / a.rate:
        p.error(f"--spin-us: must be in [0, period) = [0, {1e6 / a.rate:g}) µs, got {a.spin_us:g}")
    if abs(a.start[2]) > 100.0:
        p.error(f"--start: THETA must be an angle in rad (|THETA| <= 100), got {a.start[2]}")
    cliargs.check_out_file(p, a.record, "--record")
    cliargs.check_out_file(p, a.stats, "--stats")
    try:
        params = load_params(a.config) if a.config else Params().check()
        if a.base:
            params = params_from_tables(base=params, base_table={"profile": a.base})
        if a.mode == "lockstep" and params.runtime.status_every != 1:
            raise ConfigError("runtime.status_every: lockstep needs 1 (the base steps on each tick's CTRL_STATUS)")
        auth = make_authenticator(params.security, "controller")
        node = ControllerNode(params, 1.0 / a.rate, start=Pose(*a.start),
                              target=Target(*a.goal) if a.goal else None, keep_record=a.record is not None, auth=auth)
    except (ConfigError, SecurityError) as e:
        log.error(f"error: {'--' if str(e).startswith('goal (') else ''}{e}")
        return 2

    def open_bus() -> can.BusABC:
        return create_bus_from_namespace(a, receive_own_messages=False)
    try:
        bus = open_bus()
    except (argparse.ArgumentError, can.CanError, OSError, ValueError) as e:
        cause = e.__cause__ or e
        log.error(f"error: cannot open the CAN bus: {cause}")
        return 3
    log.debug(f"bus {bus.channel_info}; profile {params.base.profile}, {a.rate:g} Hz, {a.mode}, trigger {a.trigger}, "
              f"authenticator {'on' if auth else 'off'}; listening to {len(node.listen_ids)} IDs")
    link = BusLink(bus, open_bus)
    link.use_kernel_filters(node.listen_ids)
    if bus.__class__.__name__ == "SocketcanBus":
        _interface_warnings(str(getattr(bus, "channel", "") or ""), params.base.profile)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if a.rt:
        request_realtime(a.cpu, a.priority)
    rec_file = a.record.open("w", encoding="utf-8") if a.record else None
    rec = RecordWriter(rec_file)
    print("READY", flush=True)
    stats = None
    output_error = False
    try:
        if a.mode == "realtime":
            stats = run_realtime(link, node, stop, rec, a.max_ticks,
                                 scheduler=Scheduler(1.0 / a.rate, spin_s=a.spin_us * 1e-6),
                                 trigger_ids=node.feedback_ids if a.trigger == "feedback" else None)
        else:
            stats = run_lockstep(link, node, stop, rec, a.idle_exit, a.max_ticks)
    finally:
        for m in node.zero_command():   # stop the base now, not after its timeout (ODrive: then IDLE)
            link.send(m, timeout=0.05)
        rec.close(node)
        if rec_file:
            try:
                rec_file.close()
            except OSError as e:
                rec.error = rec.error or e.strerror or str(e)
        link.shutdown()
        close_err = auth.close() if auth is not None else ""
        if close_err:
            log.error(f"error: {close_err}")
    if stats is not None and a.stats:
        import json
        d = stats.as_dict()
        d.update(node.summary())
        d.update(rate_hz=a.rate, mode=a.mode, trigger=a.trigger, link=link.stats.as_dict(),
                 record={"error": rec.error, "lost_rows": rec.lost_rows} if a.record else None)
        try:
            a.stats.write_text(json.dumps(d, indent=2) + "\n", encoding="utf-8")
        except OSError as e:
            log.error(f"error: cannot write --stats {a.stats}: {e.strerror or e}")
            output_error = True
    if stats is not None:
        mean_us = 1e6 * stats.exec_s_sum / max(1, stats.ticks)
        end = f", ended: {stats.end_reason}" if stats.end_reason else ""
        log.info(f"ticks {stats.ticks}, overruns {stats.overruns}, skipped {stats.skipped}, send errors "
                 f"{stats.send_errors}, malformed {node.malformed}, e2e errors {node.e2e_errors}, "
                 f"exec mean {mean_us:.0f} us max {1e6 * stats.exec_s_max:.0f} us{end}"
                 + (f"; last fault: {node.last_fault_text}" if node.last_fault_text else ""))
    if rec.error:
        log.error(f"error: --record {a.record}: stopped after a write failed ({rec.error}); {rec.lost_rows} ticks "
                  f"not recorded")
        output_error = True
    if close_err or node.freshness_ticks:
        log.error(f"error: the freshness state could not be kept ({node.freshness_error or close_err}); "
                  f"stopped {node.freshness_ticks} periods for it (FAULT_FRESHNESS): exit 4")
        return cliargs.EXIT_FRESHNESS
    return cliargs.EXIT_OUTPUT if output_error else 0


if __name__ == "__main__":
    sys.exit(main())
