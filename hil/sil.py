"""python -m hil.sil: software-in-the-loop: the controller and the plant as two processes on a CAN bus.

Starts ``python -m firmware_py`` and ``python -m plant_sim``, logs every frame with python-can's
Logger (candump .log), waits for the end of the run, stops both, and writes to --out:
summary.json, world.json (for hil.replay), trace.csv (merged from the plant's ground truth and the controller's own record, in
the in-process loop's format), truth.csv, controller.csv, bus.log, and figures redrawn from the
bus log alone (bus_lyapunov.png, bus_trajectory.png).

--bus auto: SocketCAN vcan0 when it exists; otherwise python-can's udp_multicast inside a private
network namespace this launcher creates (unshare -n; loopback only, nothing leaves the machine).
Exit 0 when the run completed (any outcome), 2 on bad input, 3 when no bus can be had.
"""

from __future__ import annotations

import argparse
import logging
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can

from can_db import cliargs
from can_db.bases import build_database
from can_db.process import realtime_helps
from can_db.report import switch_table
from firmware_py.node import RECORD_COLUMNS, Record, bus_params
from firmware_py.params import ConfigError, params_to_toml
from hil.buslog import DEFAULT_RCVBUF, check_log, controller_frame_ids, describe, expected_frames
from hil.closed_loop import add_run_arguments, run_setup
from hil.loop import default_time_limit, make_summary, trace_csv, trace_row
from hil.worlds import load_source
from plant_sim import ScenarioError
from plant_sim.scenario import scenario_toml
from plant_sim.bases import EmulationError

UDP_GROUP = "239.74.163.2"
UDP_GROUP_B, UDP_PORT_B = "239.74.163.3", 43114   #: the plant's bus behind a fault forwarder
NETNS_ENV = "LCNAV_PRIVATE_NETNS"
VCAN_HELP = ("no usable CAN bus: SocketCAN vcan0 does not exist and a private network namespace for "
             "udp_multicast could not be created. Create vcan0 with:\n"
             "  sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0\n"
             "or pass --bus with a python-can interface:channel (e.g. --bus socketcan:can0).")


log = logging.getLogger("lcnav.sil")   #: what the tool says on stderr (-v/-q)


def second_bus(iface: str, channel: str) -> tuple[str, int | None]:
    """The plant's bus when a fault forwarder sits between: vcan0 -> vcan1 (the next SocketCAN
    channel), another multicast group and port for udp_multicast."""
    if iface == "udp_multicast":
        return UDP_GROUP_B, UDP_PORT_B
    head = channel.rstrip("0123456789")
    num = channel[len(head):]
    return (f"{head}{int(num) + 1}" if num else f"{channel}b"), None


def socketcan_available(channel: str) -> bool:
    if not hasattr(socket, "AF_CAN") or not Path(f"/sys/class/net/{channel}").exists():
        return False
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.close()
        return True
    except OSError:
        return False


def in_private_netns() -> bool:
    return os.environ.get(NETNS_ENV) == "1"


def reexec_in_netns(argv: list[str], module: str = "hil.sil") -> int | None:
    """Run this command again inside a new network namespace with only a multicast-capable loopback.

    Returns the child's exit code, or None when no namespace can be made (not root and no user
    namespaces)."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return None
    setup = ("ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && "
             'exec "$@"')
    env = dict(os.environ, **{NETNS_ENV: "1"})
    cmd = [sys.executable, "-m", module, *argv]
    for flags in (["-n"], ["-r", "-n"]):
        probe = subprocess.run(["unshare", *flags, "true"], capture_output=True)
        if probe.returncode == 0:
            # unshare and sh exec into the command: its pid is the child's, and a SIGTERM or SIGINT
            # given to this process is passed on, so the run inside ends with its word, never orphaned
            child = subprocess.Popen(["unshare", *flags, "sh", "-c", setup, "sh", *cmd], env=env)

            def forward(signum, _frame) -> None:
                try:
                    child.send_signal(signum)
                except ProcessLookupError:
                    pass
            old = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
            try:
                return child.wait()
            finally:
                for sig, h in old.items():
                    signal.signal(sig, h)
    return None


def resolve_bus(choice: str) -> tuple[str, str] | None:
    """(interface, channel) for --bus, or None when it must be re-run in a private namespace."""
    if choice == "auto":
        if socketcan_available("vcan0"):
            return "socketcan", "vcan0"
        return ("udp_multicast", UDP_GROUP) if in_private_netns() else None
    if choice == "udp_multicast":
        return ("udp_multicast", UDP_GROUP) if in_private_netns() else None
    if ":" in choice:
        iface, ch = choice.split(":", 1)
        if iface == "udp_multicast" and not in_private_netns():
            return None   # multicast only on a private loopback, never the host's interfaces
        return iface, ch
    return "socketcan", choice


def _wait_ready(proc: subprocess.Popen, what: str, timeout_s: float = 60.0, stderr: Path | None = None) -> str:
    """Wait for the child's READY line (which may carry a JSON object after the word); returns it.
    A child that exits first: its own last error lines (from ``stderr``, its log file) are the message."""
    t0 = time.monotonic()
    assert proc.stdout is not None
    while time.monotonic() - t0 < timeout_s:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                said = ""
                if stderr is not None:
                    try:
                        tail = [ln for ln in stderr.read_text(errors="replace").splitlines() if ln.strip()][-3:]
                        said = (": " + " / ".join(tail)) if tail else ""
                    except OSError:
                        pass
                raise RuntimeError(f"{what} exited with code {proc.returncode} before it was ready{said}")
            continue
        if line.strip() == "READY" or line.startswith("READY "):
            return line.strip()
    raise RuntimeError(f"{what} did not become ready in {timeout_s:.0f} s")


def _stop(proc: subprocess.Popen, timeout_s: float) -> int:
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.terminate()
        try:
            return proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait()


def merge_trace(truth_csv: Path, record_csv: Path, contact: bool = False) -> tuple[list[tuple], list[Record]]:
    """trace.csv rows: truth of tick k beside the controller's record of tick k; after a collision the
    plant's last truth row is the contact pose, which goes beside the last record before it."""
    truth = [tuple(float(v) for v in line.split(",")) for line in truth_csv.read_text().splitlines()[1:] if line]
    recs = [Record.parse(line) for line in record_csv.read_text().splitlines()[1:] if line]
    last = truth.pop() if contact and len(truth) >= 2 else None
    n = min(len(truth), len(recs))
    rows = [trace_row(truth[i], recs[i]) for i in range(n)]   # type: ignore[arg-type]
    if last is not None and n == len(truth):
        rows.append(trace_row(last, recs[n - 1]))   # type: ignore[arg-type]
    return rows, recs[:n]


def switch_points_from_bus(bt) -> list[tuple[float, float]]:
    """Where the controller switched (CTRL_STATUS events, bits 0-2, as in Fig. 5): the last CTRL_POSE
    at or before each such tick."""
    import bisect
    out = []
    for tick, ev in zip(bt.tick, bt.events):
        if ev & 7:
            i = bisect.bisect_right(bt.pose_tick, tick) - 1
            if i >= 0:
                out.append((bt.x[i], bt.y[i]))
    return out


def plot_bus_figures(out: Path, log: Path, scenario, params, rate_hz: float, check: dict | None = None) -> dict:
    """Figs. 4-6 and 5 from the bus log alone; time is the controller's tick (CTRL_STATUS.Tick) / rate,
    i.e. simulated time, also in lockstep where the bus runs faster than real time. Where the log
    lacks ticks the curves break and the gap is shaded; an incomplete log says so in the title."""
    from hil.buslog import read_bus_log, with_breaks
    from hil.plots import plot_lyapunov, plot_trajectory
    bt = read_bus_log(log, build_database(params.base))
    note = ""
    gaps_s: list[tuple[float, float]] = []
    if check is not None and not check["complete"]:
        note = f"bus log INCOMPLETE: {check['log_frames_missing']} of {check['log_frames_expected']} frames missing"
        gaps_s = [(a / rate_hz, (b + 1) / rate_hz) for a, b in check["missing_controller_ticks"]]
    if bt.t:
        ticks, V, k1 = with_breaks(bt.tick, bt.V, bt.k1)
        modes_idx = with_breaks(bt.tick, list(range(len(bt.mode))))[1]
        modes = [bt.mode[int(i)] if i == i else "" for i in modes_idx]
        plot_lyapunov(out / "bus_lyapunov.png", [k / rate_hz for k in ticks], V, modes, k1,
                      "from the bus log: V, controller, k1", gaps=gaps_s, note=note)
    if bt.x:
        _, xs, ys = with_breaks(bt.pose_tick, bt.x, bt.y)
        plot_trajectory(out / "bus_trajectory.png", scenario, [("odometry (CTRL_POSE)", xs, ys)],
                        switch_points_from_bus(bt),
                        params.robot.robot_radius_m, params.controller.epsilon_m,
                        "from the bus log: CTRL_POSE" + (f"\n{note}" if note else ""),
                        bt.pose_tick[-1] / rate_hz if bt.pose_tick else None)
    span = (bt.last_ts - bt.first_ts) if bt.first_ts is not None and bt.last_ts is not None else 0.0
    info = {"frames": bt.frames, "undecodable": bt.undecodable, "span_s": round(span, 6),
            "frames_per_s": round(bt.frames / span, 1) if span > 0 else None,
            "by_id": {f"0x{k:03X}": v for k, v in sorted(bt.by_id.items())}}
    if check is not None:
        info.update({k: v for k, v in check.items() if k != "frames"})
    return info


def run_sil(scenario_path: Path, params, iface: str, channel: str, mode: str, rate_hz: float, out: Path,
            time_limit_s: float | None = None, bitrate: int | None = None, kill_after_s: float | None = None,
            kill_signal: str = "KILL", log_rcvbuf: int = DEFAULT_RCVBUF, stall_logger_s: float | None = None,
            kill_plant_after_s: float | None = None,
            echo=lambda line: None, emulation: list[str] | None = None, trigger: str = "period",
            faults: str | None = None, rt: bool = False, progress=None, progress_every_s: float = 10.0,
            interrupted: threading.Event | None = None) -> dict:
    """With ``faults``: the controller on ``channel``, the plant on a second bus (vcan0 -> vcan1; a
    second multicast group and port), ``python -m hil.faults forward`` between them; the recorder
    logs the controller's side. ``progress(wall_s, frames)`` is called every ``progress_every_s`` of
    wall time while the run goes on (frames: what the recorder has written so far), so a long run is
    never silent. ``interrupted`` set (the launcher got SIGTERM or SIGINT): the plant is told to stop,
    then the controller and the recorder, and the summary is written as for any run (outcome
    "aborted")."""
    sc = load_source(str(scenario_path))
    out.mkdir(parents=True, exist_ok=True)
    # the plant process reads the world from a file: this run's copy (a generated world has no other)
    scenario_file = out / "scenario.toml"
    scenario_file.write_text(scenario_toml(sc), encoding="utf-8")
    for stale in ("summary.json", "trace.csv", "bus.log", "controller_stats.json"):
        (out / stale).unlink(missing_ok=True)   # never mistake a previous run's files for this one's
    (out / "params.toml").write_text(params_to_toml(params), encoding="utf-8")
    from hil.replay import world_doc
    (out / "world.json").write_text(json.dumps(world_doc(sc, params), indent=1) + "\n", encoding="utf-8")
    limit = default_time_limit(sc, params) if time_limit_s is None else time_limit_s
    bus_args = ["-i", iface, "-c", channel] + (["-b", str(bitrate)] if bitrate else [])
    plant_bus_args = bus_args
    if faults:
        b_channel, b_port = second_bus(iface, channel)
        plant_bus_args = ["-i", iface, "-c", b_channel] + (["-b", str(bitrate)] if bitrate else []) + \
            (["--bus-kwargs", f"port={b_port}"] if b_port else [])
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    ctrl_cmd = [sys.executable, "-m", "firmware_py", *bus_args, "--mode", mode, "--rate", repr(rate_hz),
                "--config", str(out / "params.toml"), "--start", *map(repr, sc.start),
                "--goal", *map(repr, sc.target), "--record", str(out / "controller.csv"), "--idle-exit", "10",
                "--stats", str(out / "controller_stats.json"), "--trigger", trigger] + (["--rt"] if rt else [])
    plant_cmd = [sys.executable, "-m", "plant_sim", str(scenario_file), *plant_bus_args, "--mode", mode, "--rate",
                 repr(rate_hz), "--time-limit", repr(limit), "--v-min", repr(params.controller.V_min),
                 "--config", str(out / "params.toml"), "--out", str(out / "plant")] + (["--rt"] if rt else [])
    for e in emulation or []:
        plant_cmd += ["--emulation", e]
    # The observer: its own process with a large kernel buffer, started first, drained last.
    rec_cmd = [sys.executable, "-m", "hil.buslog", "record", "-i", iface, "-c", channel, "--out",
               str(out / "bus.log"), "--rcvbuf", str(log_rcvbuf)]
    log.debug("sil: starting " + " ".join(rec_cmd))
    recorder = subprocess.Popen(rec_cmd, stdout=subprocess.PIPE, stderr=open(out / "recorder.stderr", "w"),
                                text=True, env=env)
    ctrl = plant = forwarder = None
    rec_info: dict = {}
    stalled = False
    try:
        ready = _wait_ready(recorder, "the bus recorder", stderr=out / "recorder.stderr")
        rec_info = json.loads(ready[len("READY"):] or "{}")
        if faults:
            b_channel, b_port = second_bus(iface, channel)
            fwd_cmd = [sys.executable, "-m", "hil.faults", "forward", "--controller-side", f"{iface}:{channel}", "--base-side",
                       f"{iface}:{b_channel}" + (f":{b_port}" if b_port else ""), "--faults", faults,
                       "--config", str(out / "params.toml"), "--stats", str(out / "forwarder.json")] + \
                (["--rt"] if rt else [])
            log.debug("sil: starting " + " ".join(fwd_cmd))
            forwarder = subprocess.Popen(fwd_cmd, stdout=subprocess.PIPE, stderr=open(out / "forwarder.stderr", "w"),
                                         text=True, env=env)
            _wait_ready(forwarder, "the fault forwarder", stderr=out / "forwarder.stderr")
        t0 = time.monotonic()   # the real-time factor includes the processes' start-up
        log.debug("sil: starting " + " ".join(ctrl_cmd))
        ctrl = subprocess.Popen(ctrl_cmd, stdout=subprocess.PIPE, stderr=open(out / "controller.stderr", "w"),
                                text=True, env=env)
        _wait_ready(ctrl, "the controller", stderr=out / "controller.stderr")
        log.debug("sil: starting " + " ".join(plant_cmd))
        plant = subprocess.Popen(plant_cmd, stdout=subprocess.PIPE, stderr=open(out / "plant.stderr", "w"),
                                 text=True, env=env)
        _wait_ready(plant, "the plant", stderr=out / "plant.stderr")
        t_plant = time.monotonic()
        log.info(f"sil: running {sc.name} over {iface}:{channel} ({mode}); SIGTERM or Ctrl-C stop it with its summary")
        if stall_logger_s is not None:   # fault injection: the recorder is not scheduled for a while
            recorder.send_signal(signal.SIGSTOP)
            stalled = True
        deadline_kill = t_plant + kill_after_s if kill_after_s is not None else math.inf
        deadline_plant = t_plant + kill_plant_after_s if kill_plant_after_s is not None else math.inf
        deadline_cont = t_plant + stall_logger_s if stall_logger_s is not None else math.inf
        next_progress, log_pos, log_frames = t_plant + progress_every_s, 0, 0
        told_to_stop = False
        while plant.poll() is None:
            now = time.monotonic()
            if interrupted is not None and interrupted.is_set() and not told_to_stop:
                plant.send_signal(signal.SIGTERM)    # it ends its run and writes its summary
                told_to_stop = True
            if progress is not None and now >= next_progress:
                next_progress = now + progress_every_s
                try:
                    with open(out / "bus.log", "rb") as f:
                        f.seek(log_pos)
                        chunk = f.read()
                    log_pos += len(chunk)
                    log_frames += chunk.count(b"\n")
                except OSError:
                    pass
                progress(now - t_plant, log_frames)
            if now >= deadline_kill:
                ctrl.send_signal(getattr(signal, f"SIG{kill_signal}"))   # fault injection: the controller dies
                deadline_kill = math.inf
            if now >= deadline_plant:
                plant.kill()                                            # fault injection: the plant dies
                deadline_plant = math.inf
            if stalled and now >= deadline_cont:
                recorder.send_signal(signal.SIGCONT)
                stalled = False
            time.sleep(max(0.0, min(0.05, deadline_kill - now, deadline_cont - now, deadline_plant - now)))
        plant_rc = plant.returncode
        wall = time.monotonic() - t0
        if (mode == "realtime" or told_to_stop) and ctrl.poll() is None:
            ctrl.send_signal(signal.SIGTERM)   # a realtime controller runs until told to stop
        ctrl_rc = _stop(ctrl, 30.0)
    finally:
        for p in (plant, ctrl, forwarder):
            if p is not None and p.poll() is None:
                p.terminate()
                _stop(p, 5.0)
        if stalled:
            recorder.send_signal(signal.SIGCONT)
        if recorder.poll() is None:
            recorder.send_signal(signal.SIGTERM)   # drain what the kernel holds, then close the log
        try:
            rec_out, _ = recorder.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            recorder.kill()
            rec_out, _ = recorder.communicate()
    for line in reversed((rec_out or "").splitlines()):
        if line.startswith("{"):
            rec_info.update(json.loads(line))
            break
    rec_info["rc"] = recorder.returncode
    try:
        plant_summary = json.loads((out / "plant" / "summary.json").read_text())
        shutil.copy(out / "plant" / "truth.csv", out / "truth.csv")
    except (OSError, ValueError):
        # the plant died without its summary: say so, and keep what the controller recorded
        plant_summary = {"outcome": "plant_lost", "time_s": 0.0, "min_clearance_m": float("nan"),
                         "path_length_m": 0.0, "cmd_timeouts": None, "cmd_e2e_errors": None, "link": {}}
        (out / "truth.csv").write_text("t_s,x_m,y_m,theta_rad\n", encoding="utf-8")
    if not (out / "controller.csv").exists():
        (out / "controller.csv").write_text(",".join(RECORD_COLUMNS) + "\n", encoding="utf-8")
    rows, recs = merge_trace(out / "truth.csv", out / "controller.csv", plant_summary["outcome"] == "collision")
    (out / "trace.csv").write_text(trace_csv(rows), encoding="utf-8")
    summary = make_summary(sc, params, rate_hz, plant_summary["outcome"], plant_summary["time_s"],
                           plant_summary["min_clearance_m"], plant_summary["path_length_m"], rows,
                           switch_table(recs, params.controller.V_min, 1.0 / rate_hz), recs,
                           plant_summary.get("collision"), plant_summary.get("mover_gaps"))
    stats_path = out / "controller_stats.json"
    cstats = json.loads(stats_path.read_text()) if stats_path.exists() else None
    n_ctrl_ticks = cstats["ticks"] if cstats else sum(1 for _ in (out / "controller.csv").open()) - 1
    db = build_database(params.base)
    fwd = json.loads((out / "forwarder.json").read_text()) if (out / "forwarder.json").exists() else None
    if faults:   # the log is of the controller's side: the controller and the forwarder send there
        expected, source = expected_frames(cstats, {"link": (fwd or {}).get("links", {}).get("A", {})},
                                           controller_frame_ids(db))
        source["plant"] = "the fault forwarder's transmit counters (the plant is on the other bus)"
    else:
        expected, source = expected_frames(cstats, plant_summary, controller_frame_ids(db))
    check = check_log(out / "bus.log", expected, source, n_ctrl_ticks - 1 if n_ctrl_ticks > 0 else None, rec_info,
                      db=db)
    bus_info = plot_bus_figures(out, out / "bus.log", sc, params, rate_hz, check)
    echo(describe(check))
    if cstats and cstats.get("goals_accepted"):
        # the controller's own account: what it took as its target (the plant may not see the frame:
        # behind a fault forwarder it is on the other bus)
        g = cstats.get("last_goal") or [0.0, 0.0, 0.0, 0.0]
        echo(f"the goal was changed on the bus: the controller took {cstats['goals_accepted']} GOAL frame(s), the "
             f"last at {g[0]:.2f} s to ({g[1]:.3f}, {g[2]:.3f}, R_T {g[3]:.3f}); the outcome is judged at the "
             f"scenario's target {tuple(sc.target)}")
    elif plant_summary.get("goal_frames_seen"):
        g = plant_summary.get("last_goal_seen") or [0.0, 0.0, 0.0, 0.0]
        echo(f"GOAL frames on the bus: {plant_summary['goal_frames_seen']}, the last at {g[0]:.2f} s to "
             f"({g[1]:.3f}, {g[2]:.3f}, R_T {g[3]:.3f}); the controller took none of them")
    if cstats and cstats.get("foreign_frames"):
        echo(f"a second sender on the controller's IDs: {cstats['foreign_frames']} frames "
             f"({', '.join(f'{k}: {v}' for k, v in cstats['foreign_by_id'].items())}), "
             f"{cstats.get('foreign_ticks', 0)} ticks stopped for it")
    summary["sil"] = {"bus": f"{iface}:{channel}", "mode": mode, "rt": rt, "wall_s": round(wall, 3),
                      "real_time_factor": round(plant_summary["time_s"] / wall, 2) if wall > 0 and
                      plant_summary["time_s"] else None,
                      "plant_rc": plant_rc, "controller_rc": ctrl_rc, "cmd_timeouts": plant_summary["cmd_timeouts"],
                      "plant_late_periods": plant_summary.get("late_periods"),
                      "plant_stalled_periods": plant_summary.get("stalled_periods"),
                      "cmd_e2e_errors": plant_summary["cmd_e2e_errors"], "controller_stats": cstats,
                      "last_controller_tick": n_ctrl_ticks - 1, "faults": fwd, "controller_stderr":
                      (out / "controller.stderr").read_text().strip().splitlines()[-1:], "bus_log": bus_info}
    if interrupted is not None and interrupted.is_set():
        summary["interrupted"] = getattr(interrupted, "signal_name", "a signal")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def _progress_line(time_limit_s: float):
    def say(wall_s: float, frames: int) -> None:
        lim = f" (the plant's time limit: {time_limit_s:.0f} s simulated)" if time_limit_s > 0 else ""
        log.info(f"sil: running, {wall_s:.0f} s wall, {frames} frames logged so far{lim}")
    return say


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m hil.sil", description=__doc__.splitlines()[0])
    add_run_arguments(p)
    p.add_argument("--bus", default="auto",
                   help="auto (vcan0, else udp_multicast in a private netns), udp_multicast, a SocketCAN "
                        "channel (vcan0, can0) or INTERFACE:CHANNEL")
    p.add_argument("-b", "--bitrate", type=cliargs.positive_int, help="bitrate for real interfaces")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: out/sil/NAME)")
    p.add_argument("--kill-controller-after", type=cliargs.non_negative, metavar="S",
                   help="fault injection: signal the controller S seconds (wall) after the plant started")
    p.add_argument("--kill-signal", choices=("KILL", "TERM", "INT"), default="KILL")
    p.add_argument("--kill-plant-after", type=cliargs.non_negative, metavar="S",
                   help="fault injection: SIGKILL the plant S seconds (wall) after it started")
    p.add_argument("--log-rcvbuf", type=cliargs.non_negative_int, default=DEFAULT_RCVBUF, metavar="BYTES",
                   help=f"the bus recorder's kernel receive buffer (default {DEFAULT_RCVBUF >> 20} MiB; 0: the "
                        "kernel's minimum)")
    p.add_argument("--stall-logger", type=cliargs.non_negative, metavar="S",
                   help="fault injection: stop the bus recorder (SIGSTOP) for S seconds (wall) from the plant's "
                        "start; what it loses is reported, the run does not depend on it")
    p.add_argument("--trigger", choices=("period", "feedback"), default="period",
                   help="the controller's --trigger (realtime): fixed deadlines, or on the base's feedback")
    p.add_argument("--rt", choices=("auto", "on", "off"), default="auto",
                   help="realtime: run the controller, the plant and the fault forwarder at SCHED_FIFO (their "
                        "--rt), so other work on the machine cannot delay their periods; auto (default): when "
                        "permitted and there are at least two CPUs (on one they starve the run's other processes)")
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    cliargs.check_out_dir(p, a.out)
    try:
        sc, params = run_setup(a)
        bus_params(params)
        if a.faults:
            from can_db.codec import Codec
            from hil.faults import parse_spec
            parse_spec(a.faults, Codec(build_database(params.base)))
    except (ScenarioError, ConfigError, EmulationError, ValueError) as e:
        log.error(f"error: {e}")
        return 2
    bus = resolve_bus(a.bus)
    if bus is None:
        if in_private_netns():
            log.error(f"error: {VCAN_HELP}")
            return 3
        rc = reexec_in_netns(argv)
        if rc is None:
            log.error(f"error: {VCAN_HELP}")
            return 3
        return rc
    out = a.out or Path("out") / "sil" / sc.name
    interrupted = cliargs.Interrupted()
    interrupted.install()
    try:
        s = run_sil(Path(a.scenario), params, bus[0], bus[1], a.mode, a.rate, out, a.time_limit, a.bitrate,
                    a.kill_controller_after, a.kill_signal, a.log_rcvbuf, a.stall_logger, a.kill_plant_after, echo=print,
                    emulation=a.emulation, trigger=a.trigger, faults=a.faults,
                    progress=None if a.quiet else _progress_line(a.time_limit or sc.time_limit_s),
                    rt=a.mode == "realtime" and (a.rt == "on" or (a.rt == "auto" and realtime_helps())),
                    interrupted=interrupted)
    except (RuntimeError, OSError, can.CanError) as e:
        if interrupted.is_set():
            log.error(f"error: interrupted by {interrupted.signal_name} before the run began: {e}")
            return 128 + interrupted.signum
        if isinstance(e, OSError) and not isinstance(e, can.CanError):
            # the launcher itself only reads and writes files (the nodes own the bus): a full disk, an I/O error
            log.error(f"error: cannot write the outputs to {out}: {e.strerror or e}")
            return cliargs.EXIT_OUTPUT
        log.error(f"error: {e}")
        return cliargs.EXIT_NO_BUS
    si = s["sil"]
    print(f"{sc.name}: {s['outcome']} in {s['time_s']:.2f} s over {si['bus']} ({si['mode']}), min clearance "
          f"{s['min_clearance_m']:.3f} m, {len(s['switches'])} switches, {si['bus_log']['frames']} frames logged"
          f"{'' if si['bus_log']['complete'] else ' (INCOMPLETE, see above)'}, real-time factor "
          f"{si['real_time_factor']} -> {out}")
    if interrupted.is_set():
        print(f"{sc.name}: interrupted by {interrupted.signal_name}: the run was stopped early; its summary and "
              f"trace hold what ran -> {out}")
        return 128 + interrupted.signum
    return 0


if __name__ == "__main__":
    sys.exit(main())
