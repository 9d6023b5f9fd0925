"""python -m hil.timing: scripted timing and latency test of the controller on a real bus.

Starts the controller in realtime mode, a stimulus node (``hil.probe``, or the plant) and an
independent observer (``hil.buslog record``, its own process) that records every frame with its
receive timestamp (the kernel's SO_TIMESTAMP on SocketCAN; python-can's timestamp elsewhere); the
frames it missed are counted against the controller's own transmit counters. From the observer's record,
not the controller's word alone, it measures:

- period: intervals between successive WHEEL_CMD frames -> jitter p50/p99/p99.9/max, overruns
  (intervals > 1.5 T) and skipped ticks, cross-checked with the controller's own counters;
- input-to-output latency: each WHEEL_CMD names the E2E counter of the ENCODERS frame it used
  (EncCounterUsed), so it is paired with exactly that frame (the latest with that counter);
- execution time per tick as the controller reports it (mean, std, max), its CPU share and RSS;
- bus load measured from the record vs the DBC's computed worst case;
- a baseline in the same run: cyclictest (rt-tests) at the same interval and policy, and every
  figure as a ratio to it.

Writes report.json, report.md, period_hist.png, latency_cdf.png, jitter.png, bus.log; prints the table.
Exit 0 when the run completed, 2 on bad options, 3 when no bus can be had.
"""

from __future__ import annotations

import argparse
import logging
import json
import os
import platform
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
from can.cli import add_bus_arguments

from can_db import cliargs
from can_db import load_database
from can_db.busload import frame_bits, report as busload_report
from firmware_py.params import Params, RuntimeParams, params_to_toml
from hil.sil import VCAN_HELP, _stop, _wait_ready, in_private_netns, reexec_in_netns, resolve_bus

CMD_ID, ENC_ID, STATUS_ID = 0x100, 0x200, 0x110


log = logging.getLogger("lcnav.timing")   #: what the tool says on stderr (-v/-q)


def read_frames(log: Path) -> list[tuple[float, int, bytes]]:
    """(timestamp, id, data) of every frame in the observer's log, in time order."""
    return sorted((m.timestamp, m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log)))


def quantiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"n": 0, "p50": None, "p99": None, "p999": None, "max": None, "mean": None}
    v = sorted(values)
    n = len(v)

    def q(p: float) -> float:
        return v[min(n - 1, int(p * n))]
    return {"n": n, "p50": q(0.5), "p99": q(0.99), "p999": q(0.999), "max": v[-1], "mean": sum(v) / n}


def parse_cyclictest(text: str, period_us: float | None = None) -> dict[str, Any]:
    """Histogram lines '<us> <count>' and the '# Max Latencies' summary -> p50/p99/max in µs; with
    ``period_us``, also ``over_period``: wake-ups late by a whole period or more (histogram overflows
    included), i.e. the overruns an empty loop on this machine would have had."""
    hist = [(int(a), int(b)) for a, b in re.findall(r"^(\d+)\s+(\d+)\s*$", text, re.M)]
    total = sum(c for _, c in hist)
    out: dict[str, Any] = {"samples": total}
    if period_us is not None:
        m = re.search(r"# Histogram Overflows:\s+(\d+)", text)
        out["over_period"] = sum(c for us, c in hist if us >= period_us) + (int(m.group(1)) if m else 0)
    m = re.search(r"# Max Latencies:\s+(\d+)", text)
    out["max_us"] = int(m.group(1)) if m else None
    m = re.search(r"# Avg Latencies:\s+(\d+)", text)
    out["avg_us"] = int(m.group(1)) if m else None
    for name, p in (("p50_us", 0.5), ("p99_us", 0.99), ("p999_us", 0.999)):
        acc, val = 0, None
        for us, c in hist:
            acc += c
            if acc >= p * total:
                val = us
                break
        out[name] = val
    return out


def proc_sample(pid: int) -> tuple[float, float] | None:
    """(cpu seconds, RSS MB) of a process from /proc."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        ticks = os.sysconf("SC_CLK_TCK")
        cpu = (int(stat[11]) + int(stat[12])) / ticks
        rss_kb = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                      if line.startswith("VmRSS:"))
        return cpu, rss_kb / 1024.0
    except (OSError, StopIteration, IndexError, ValueError):
        return None


def steal_seconds(stat_text: str) -> dict[str, float]:
    """Per-CPU steal time in seconds from /proc/stat text (the 8th value of each 'cpuN' line): time
    the hypervisor ran something else while this VM's vCPU had work. Empty when not reported."""
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    out = {}
    for line in stat_text.splitlines():
        parts = line.split()
        if parts and parts[0].startswith("cpu") and len(parts) > 8:
            out[parts[0]] = int(parts[8]) / hz
    return out


def _steal_delta(before: str, after: str) -> dict[str, float] | None:
    a, b = steal_seconds(before), steal_seconds(after)
    d = {k: round(b[k] - a[k], 3) for k in b if k in a}
    return d or None


def _read_stat() -> str:
    try:
        return Path("/proc/stat").read_text()
    except OSError:
        return ""


def analyse(frames: list[tuple[float, int, bytes]], period_s: float, t_from: float, t_to: float,
            bitrate: int) -> dict[str, Any]:
    win = [f for f in frames if t_from <= f[0] <= t_to]
    cmds = [f for f in win if f[1] == CMD_ID]
    intervals = [b[0] - a[0] for a, b in zip(cmds, cmds[1:])]
    jitter_us = [abs(i - period_s) * 1e6 for i in intervals]
    late = [i for i in intervals if i > 1.5 * period_s]
    skipped = sum(max(0, round(i / period_s) - 1) for i in late)
    # exact pairing: the latest ENCODERS frame whose E2E counter the command names
    last_enc: dict[int, float] = {}
    lat_us = []
    unpaired = 0
    for ts, fid, data in frames:
        if fid == ENC_ID and len(data) == 8:
            last_enc[data[1] & 0x0F] = ts
        elif fid == CMD_ID and len(data) == 8 and t_from <= ts <= t_to:
            t_in = last_enc.get(data[1] >> 4)
            if t_in is None or ts - t_in > 16 * period_s:
                unpaired += 1
            else:
                lat_us.append((ts - t_in) * 1e6)
    status = [f for f in win if f[1] == STATUS_ID and len(f[2]) == 8]
    # ticks whose CTRL_STATUS.FaultBits has bit 6 (overrun this tick; start bit 25 + 6 = 31)
    ctrl_overruns = sum(1 for f in status if f[2][3] & 0x80) if status else None
    span = (win[-1][0] - win[0][0]) if len(win) > 1 else 0.0
    bits = sum(frame_bits(len(d)) for _, _, d in win)
    return {
        "window_s": round(span, 3), "frames": len(win), "commands": len(cmds),
        "period": {"target_us": period_s * 1e6, "interval_mean_us": 1e6 * sum(intervals) / len(intervals)
                   if intervals else None, "jitter_us": quantiles(jitter_us), "overruns_observed": len(late),
                   "skipped_ticks_observed": skipped, "controller_overruns_in_window": ctrl_overruns},
        "latency_us": quantiles(lat_us), "latency_unpaired": unpaired,
        "bus_load_measured": bits / span / bitrate if span > 0 else None,
        "_series": {"intervals_us": [i * 1e6 for i in intervals], "latency_us": lat_us,
                    "cmd_t": [c[0] - t_from for c in cmds[1:]]},
    }


def plots(out: Path, rep: dict[str, Any]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    s = rep["observed"]["_series"]
    T = rep["observed"]["period"]["target_us"]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.hist(s["intervals_us"], bins=100, color="tab:blue")
    ax.axvline(T, color="k", ls="--", lw=1)
    ax.set_yscale("log")
    ax.set_xlabel("WHEEL_CMD interval [µs]")
    ax.set_ylabel("count")
    ax.set_title(f"period histogram ({rep['rate_hz']:g} Hz, {rep['bus']})")
    fig.tight_layout()
    fig.savefig(out / "period_hist.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    lat = sorted(s["latency_us"])
    if lat:
        ax.plot(lat, [(i + 1) / len(lat) for i in range(len(lat))])
    ax.set_xscale("log")
    ax.set_xlabel("ENCODERS -> WHEEL_CMD latency [µs]")
    ax.set_ylabel("CDF")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "latency_cdf.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(s["cmd_t"], [i - T for i in s["intervals_us"]], lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("interval - T [µs]")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "jitter.png", dpi=110)
    plt.close(fig)


def _ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 2) if a is not None and b else None


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else round(1000.0 * seconds, 1)


def markdown(rep: dict[str, Any]) -> str:
    o, c, cy = rep["observed"], rep["controller"], rep.get("cyclictest") or {}
    j, lat = o["period"]["jitter_us"], o["latency_us"]
    ex = (c.get("stats") or {}).get("exec") or {}
    ln = (c.get("stats") or {}).get("lateness") or {}
    ph = (c.get("stats") or {}).get("phases") or {}
    gcs = (c.get("stats") or {}).get("gc") or {}
    st = rep.get("steal_s") or {}
    cpu_ctl = (rep.get("placement") or {}).get("controller_cpu")
    ob = rep.get("observer") or {}

    def f(v: Any, nd: int = 1) -> str:
        return "—" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))
    rows = [
        ("period jitter abs(interval - T) p50 / p99 / p99.9 / max [µs]",
         f"{f(j['p50'])} / {f(j['p99'])} / {f(j['p999'])} / {f(j['max'])}", f"x{f(rep['ratios'].get('jitter_p99_vs_cyclictest_p99'), 2)}"),
        ("overruns observed / skipped ticks observed / controller's own count",
         f"{o['period']['overruns_observed']} / {o['period']['skipped_ticks_observed']} / "
         f"{f(o['period']['controller_overruns_in_window'])} (whole run: {f((c.get('stats') or {}).get('overruns'))})", ""),
        ("input->output latency p50 / p99 / p99.9 / max [µs]",
         f"{f(lat['p50'])} / {f(lat['p99'])} / {f(lat['p999'])} / {f(lat['max'])}", f"unpaired {o['latency_unpaired']}"),
        ("execution time per tick mean / std / max [µs] (controller)", f"{f(ex.get('mean_us'))} / {f(ex.get('std_us'))} / "
         f"{f(ex.get('max_us'))}", f"p99 {f(ex.get('p99_us'))}"),
        ("cycle split p50 / p99 [µs]: drain + decode / tick (step, encode) / send",
         " / ".join(f"{f(ph.get(k, {}).get('p50_us'))}, {f(ph.get(k, {}).get('p99_us'))}" for k in ("drain", "tick", "send")),
         "controller's histograms"),
        ("garbage collections gen 0 / 1 / 2; pause p99 / max [µs] (controller)",
         f"{' / '.join(str(x) for x in (gcs.get('collections_by_generation') or ['—'] * 3))}; "
         f"{f((gcs.get('pause') or {}).get('p99_us'))} / {f((gcs.get('pause') or {}).get('max_us'))}", ""),
        ("controller wake-up lateness p50 / p99 / max [µs]", f"{f(ln.get('p50_us'))} / {f(ln.get('p99_us'))} / "
         f"{f(ln.get('max_us'))}", f"x{f(rep['ratios'].get('lateness_p99_vs_cyclictest_p99'), 2)}"),
        ("cyclictest latency p50 / p99 / max [µs]", f"{f(cy.get('p50_us'))} / {f(cy.get('p99_us'))} / {f(cy.get('max_us'))}",
         cy.get("policy", "not run")),
        ("cyclictest wake-ups late by >= 1 period (an empty loop's overruns)", f"{f(cy.get('over_period'))}",
         f"vs controller overruns {f((c.get('stats') or {}).get('overruns'))}"),
        ("hypervisor steal during the run, controller's CPU / all [ms]",
         f"{f(_ms(st.get(f'cpu{cpu_ctl}')) if cpu_ctl is not None else None)} / {f(_ms(st.get('cpu')))}",
         "a VM's vCPU not running while it had work: /proc/stat"),
        ("controller CPU share / RSS start / end / max [MB]", f"{f(c.get('cpu_share'), 3)} / {f(c.get('rss_mb_start'))} / "
         f"{f(c.get('rss_mb_end'))} / {f(c.get('rss_mb_max'))}", ""),
        ("observer: controller frames logged / sent by it (missing)",
         f"{f(ob.get('controller_frames_logged'))} / {f(ob.get('controller_frames_sent'))} "
         f"({f(ob.get('controller_frames_missing'))})",
         "the figures above are from the log; a frame it lacks is a gap in them" +
         ("" if not ob.get("controller_frames_missing") else ": LOG INCOMPLETE")),
        ("bus load measured / DBC worst case", f"{f(100 * o['bus_load_measured'] if o['bus_load_measured'] else None, 2)} % / "
         f"{f(100 * rep['bus_load_dbc'], 2)} %", f"{rep['bitrate']} bit/s"),
    ]
    head = (f"timing: {rep['rate_hz']:g} Hz for {rep['duration_s']:g} s on {rep['bus']} "
            f"(timestamps: {rep['timestamp_source']}), stimulus {rep['stimulus']}, trigger {rep.get('trigger', 'period')}, "
            f"rt={rep['rt']}"
            + (f", controller on CPU {pl['controller_cpu']}, rig on {pl['others_cpus']}" if (pl := rep.get('placement') or {}).get('others_cpus') else "")
            + (f", spin {pl['spin_us']:g} µs" if pl.get('spin_us') else "")
            + f"; machine {rep['machine']}\n\n")
    return head + "| measure | value | note |\n|---|---|---|\n" + "\n".join(f"| {a} | {b} | {n} |" for a, b, n in rows) + "\n"


def cpu_plan(rt: bool, cpu: int | None, available: set[int] | None = None) -> tuple[int | None, set[int] | None]:
    """(controller CPU, CPUs for everything else) for a run.

    With ``--rt`` on more than one CPU the controller gets a CPU of its own (the last one unless
    ``cpu`` says otherwise): the stimulus, the observer and its logger run on the others, so the
    figures are the controller's and the machine's, not the test rig's contention on a shared core
    (on a real rig they are separate hardware). cyclictest runs on the controller's CPU, one
    priority above it, so its baseline is that CPU's wake-up latency.
    """
    avail = set(os.sched_getaffinity(0)) if available is None else set(available)
    if not rt or len(avail) < 2:
        return (cpu if rt else None), None
    mine = max(avail) if cpu is None else cpu
    if mine not in avail:
        raise ValueError(f"--cpu {mine} is not one of the CPUs available: {sorted(avail)}")
    return mine, avail - {mine}


def run_timing(iface: str, channel: str, bitrate: int | None, rate_hz: float, duration_s: float, rt: bool,
               stimulus: str, out: Path, telemetry_every: int, cyclictest: bool = True, warmup_s: float = 1.0,
               cpu: int | None = None, priority: int = 50, spin_us: float = 0.0, trigger: str = "period") -> dict:
    out.mkdir(parents=True, exist_ok=True)
    ctrl_cpu, others = cpu_plan(rt, cpu)
    old_affinity = os.sched_getaffinity(0)
    if others:
        os.sched_setaffinity(0, others)   # the recorder, stimulus and cyclictest started below inherit it
    period = 1.0 / rate_hz
    # CTRL_STATUS at the DBC's 100 Hz like the telemetry (its cycle time is 10 ms); every command
    # still goes out each tick and names its inputs, which is what the pairing needs
    # the rig's goal is 1000 m ahead, so the robot drives for the whole run: its own goal limits allow it
    params = Params(runtime=RuntimeParams(telemetry_every=telemetry_every, status_every=telemetry_every,
                                          goal_workspace_m=(-2000.0, -2000.0, 2000.0, 2000.0),
                                          goal_max_distance_m=2000.0))
    (out / "params.toml").write_text(params_to_toml(params))
    bus_args = ["-i", iface, "-c", channel] + (["-b", str(bitrate)] if bitrate else [])
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # The observer: hil.buslog's recorder process (large kernel buffer, drained at the end), on the
    # rig's CPUs; what it still loses is counted against the controller's own transmit counters.
    (out / "bus.log").unlink(missing_ok=True)
    recorder = subprocess.Popen([sys.executable, "-m", "hil.buslog", "record", "-i", iface, "-c", channel, "--out",
                                 str(out / "bus.log")], stdout=subprocess.PIPE,
                                stderr=open(out / "recorder.stderr", "w"), text=True, env=env)
    ctrl_cmd = [sys.executable, "-m", "firmware_py", *bus_args, "--mode", "realtime", "--rate", repr(rate_hz),
                "--config", str(out / "params.toml"), "--goal", "1000", "0", "0.1", "--stats", str(out / "controller_stats.json")]
    if rt:
        ctrl_cmd += ["--rt", "--priority", str(priority)] + (["--cpu", str(ctrl_cpu)] if ctrl_cpu is not None else [])
    if spin_us:
        ctrl_cmd += ["--spin-us", repr(spin_us)]
    ctrl_cmd += ["--trigger", trigger]
    ctrl = stim = cyc = None
    samples: list[tuple[float, float, float]] = []
    stat0 = stat1 = ""
    try:
        _wait_ready(recorder, "the bus recorder")
        ctrl = subprocess.Popen(ctrl_cmd, stdout=subprocess.PIPE, stderr=open(out / "controller.stderr", "w"),
                                text=True, env=env)
        _wait_ready(ctrl, "the controller")
        if cyclictest and shutil.which("cyclictest"):
            pol = ["--policy=fifo", "-p", str(priority + 1)] if rt else ["--policy=other"]
            if ctrl_cpu is not None:
                pol += ["-a", str(ctrl_cpu)]
            cyc = subprocess.Popen(["cyclictest", "-q", "-m", "-D", f"{int(round(duration_s))}", "-i",
                                    str(int(round(period * 1e6))), "-h", "20000", *pol],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if stimulus == "probe":
            stim_cmd = [sys.executable, "-m", "hil.probe", *bus_args, "--rate", repr(rate_hz), "--duration",
                        repr(duration_s + warmup_s)] + (["--rt", "--priority", str(priority)] if rt else [])
        else:
            sc = Path(__file__).with_name("scenarios") / "paper.toml"
            stim_cmd = [sys.executable, "-m", "plant_sim", str(sc), *bus_args, "--mode", "realtime", "--rate",
                        repr(rate_hz), "--time-limit", repr(duration_s + warmup_s), "--out", str(out / "plant")]
        stim = subprocess.Popen(stim_cmd, stdout=subprocess.PIPE, stderr=open(out / "stimulus.stderr", "w"), text=True, env=env)
        _wait_ready(stim, "the stimulus")
        t0 = time.time()
        stat0 = _read_stat()
        while stim.poll() is None:
            s = proc_sample(ctrl.pid)
            if s:
                samples.append((time.time() - t0, *s))
            time.sleep(0.5)
        stat1 = _read_stat()
        ctrl.send_signal(signal.SIGTERM)
        ctrl_rc = _stop(ctrl, 20.0)
        cyc_out = cyc.communicate(timeout=duration_s + 30)[0] if cyc else ""
    finally:
        for p in (stim, ctrl, cyc):
            if p is not None and p.poll() is None:
                p.terminate()
                _stop(p, 5.0)
        if recorder.poll() is None:
            recorder.send_signal(signal.SIGTERM)   # drain what the kernel holds, then close the log
        try:
            rec_out = recorder.communicate(timeout=60)[0]
        except subprocess.TimeoutExpired:
            recorder.kill()
            rec_out = recorder.communicate()[0]
        os.sched_setaffinity(0, old_affinity)
    frames = read_frames(out / "bus.log")
    rec_info = next((json.loads(x) for x in reversed((rec_out or "").splitlines()) if x.startswith("{")), {})
    inputs = [f[0] for f in frames if f[1] == ENC_ID]
    t_from = inputs[0] + warmup_s if inputs else 0.0
    t_to = inputs[-1] if inputs else 0.0
    br = bitrate or 500000
    observed = analyse(frames, period, t_from, t_to, br)
    stats_path = out / "controller_stats.json"
    cstats = json.loads(stats_path.read_text()) if stats_path.exists() else None
    cy = parse_cyclictest(cyc_out, period * 1e6) if cyc_out else None
    if cy is not None:
        cy["policy"] = (f"SCHED_FIFO {priority + 1}" + (f", CPU {ctrl_cpu}" if ctrl_cpu is not None else "")
                        if rt else "SCHED_OTHER")
    cpu_share = None
    if len(samples) >= 2 and samples[-1][1] > samples[0][1]:
        # None when the kernel did not account the process's CPU time at all (seen in the UML VM)
        cpu_share = (samples[-1][1] - samples[0][1]) / (samples[-1][0] - samples[0][0])
    _, dbc_total = busload_report(load_database(), br, rate_hz, telemetry_every, telemetry_every)
    sent = {int(k, 16): v for k, v in (((cstats or {}).get("link") or {}).get("tx_by_id") or {}).items()}
    seen: dict[int, int] = {}
    for _, fid, _ in frames:
        seen[fid] = seen.get(fid, 0) + 1
    observer = {"controller_frames_sent": sum(sent.values()) if sent else None,
                "controller_frames_logged": sum(seen.get(k, 0) for k in sent) if sent else None,
                "controller_frames_missing": sum(max(0, n - seen.get(k, 0)) for k, n in sent.items()) if sent else None,
                "recorder": rec_info}
    lateness = (cstats or {}).get("lateness") or {}
    rep: dict[str, Any] = {
        "bus": f"{iface}:{channel}", "timestamp_source": "kernel SO_TIMESTAMP" if iface == "socketcan" else
        f"python-can ({iface})", "rate_hz": rate_hz, "duration_s": duration_s, "rt": rt, "stimulus": stimulus,
        "trigger": trigger,
        "bitrate": br, "telemetry_every": telemetry_every,
        "placement": {"controller_cpu": ctrl_cpu, "others_cpus": sorted(others) if others else None,
                      "priority": priority if rt else None, "spin_us": spin_us},
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}, Python {platform.python_version()}"
                   + (f", in VM {os.environ['VCAN_VM']}" if os.environ.get("VCAN_VM") else ""),
        "observed": observed,
        "controller": {"rc": ctrl_rc, "stats": cstats, "cpu_share": cpu_share,
                       "rss_mb_start": samples[0][2] if samples else None, "rss_mb_end": samples[-1][2] if samples else None,
                       "rss_mb_max": max(s[2] for s in samples) if samples else None,
                       "rss_series": [(round(t, 2), round(r, 2)) for t, _, r in samples]},
        "cyclictest": cy, "bus_load_dbc": dbc_total,
        "steal_s": _steal_delta(stat0, stat1),
        "observer": observer,
    }
    rep["ratios"] = {
        "jitter_p99_vs_cyclictest_p99": _ratio(observed["period"]["jitter_us"]["p99"], (cy or {}).get("p99_us")),
        "lateness_p99_vs_cyclictest_p99": _ratio(lateness.get("p99_us"), (cy or {}).get("p99_us")),
        "latency_p99_vs_cyclictest_p99": _ratio(observed["latency_us"]["p99"], (cy or {}).get("p99_us")),
    }
    plots(out, rep)
    series = observed.pop("_series")
    (out / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    observed["_series"] = series
    md = markdown(rep)
    (out / "report.md").write_text(md)
    observed.pop("_series")
    return rep


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m hil.timing", description=__doc__.splitlines()[0],
                                epilog="Without -i/-c: vcan0 if it exists, else udp_multicast in a private netns.")
    add_bus_arguments(p)
    p.add_argument("--rate", type=cliargs.rate_hz, default=100.0, metavar="HZ")
    p.add_argument("--duration", type=cliargs.positive, default=10.0, metavar="S")
    p.add_argument("--rt", action="store_true", help="controller, stimulus and cyclictest at SCHED_FIFO; with 2+ "
                   "CPUs the controller gets one to itself (see --cpu)")
    p.add_argument("--cpu", type=cliargs.non_negative_int, help="the controller's CPU with --rt (default: the last one); the stimulus "
                   "and the observer run on the others, cyclictest on this one")
    p.add_argument("--priority", type=cliargs.priority, default=50, help="SCHED_FIFO priority of controller and stimulus with "
                   "--rt (cyclictest: one above)")
    p.add_argument("--spin-us", type=cliargs.non_negative, default=0.0, metavar="US", help="the controller's --spin-us (wake up "
                   "US early and poll to the deadline); default 0")
    p.add_argument("--stimulus", choices=("probe", "plant"), default="probe")
    p.add_argument("--trigger", choices=("period", "feedback", "both"), default="period",
                   help="the controller's tick: fixed deadlines, on the base's feedback, or both one after the "
                        "other in this run (reports in OUT/period and OUT/feedback, side by side in OUT/report.md)")
    p.add_argument("--telemetry-every", type=cliargs.positive_int, help="CTRL_STATUS/TELEM/POSE decimation (default: 1 up to "
                                                       "100 Hz, rate/100 above)")
    p.add_argument("--no-cyclictest", action="store_true")
    p.add_argument("--out", type=Path, default=Path("out") / "timing")
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    cliargs.check_out_dir(p, a.out)
    if not (0 < a.rate <= 10000) or a.duration <= 0:
        p.error("--rate must be in (0, 10000], --duration > 0")
    tel = a.telemetry_every or max(1, int(round(a.rate / 100.0)))
    iface = getattr(a, "interface", None)
    channel = getattr(a, "channel", None)
    if iface is None:
        bus = resolve_bus("auto")
        if bus is None:
            if in_private_netns():
                log.error(f"error: {VCAN_HELP}")
                return 3
            rc = reexec_in_netns(argv, "hil.timing")
            if rc is None:
                log.error(f"error: {VCAN_HELP}")
                return 3
            return rc
        iface, channel = bus
    elif channel is None:
        p.error("-c/--channel is needed with -i/--interface")
    elif iface == "udp_multicast" and not in_private_netns():
        # multicast traffic stays on a private loopback: run again inside a new network namespace
        rc = reexec_in_netns(argv, "hil.timing")
        if rc is None:
            log.error(f"error: {VCAN_HELP}")
            return 3
        return rc
    triggers = ("period", "feedback") if a.trigger == "both" else (a.trigger,)
    reps = {}
    try:
        for trig in triggers:
            out = a.out / trig if a.trigger == "both" else a.out
            reps[trig] = run_timing(iface, channel, getattr(a, "bitrate", None), a.rate, a.duration, a.rt, a.stimulus,
                                    out, tel, not a.no_cyclictest, cpu=a.cpu, priority=a.priority, spin_us=a.spin_us,
                                    trigger=trig)
    except (RuntimeError, OSError, ValueError, can.CanError) as e:
        log.error(f"error: {e}")
        return 3
    if a.trigger == "both":
        (a.out / "report.md").write_text(compare_triggers(reps))
    print((a.out / "report.md").read_text())
    log.info(f"-> {a.out / 'report.md'}")
    return 0


def compare_triggers(reps: dict[str, dict]) -> str:
    """The period- and feedback-triggered runs of one invocation, side by side."""
    def row(name, get):
        vals = []
        for t in ("period", "feedback"):
            try:
                v = get(reps[t])
            except (KeyError, TypeError):
                v = None
            vals.append("—" if v is None else (f"{v:.1f}" if isinstance(v, float) else str(v)))
        return f"| {name} | {vals[0]} | {vals[1]} |"
    r0 = reps["period"]
    lines = [f"timing, one run of both triggers: {r0['rate_hz']:g} Hz, {r0['duration_s']:g} s each, on {r0['bus']}, "
             f"stimulus {r0['stimulus']}, rt={r0['rt']}; machine {r0['machine']}\n",
             "| measure | --trigger period | --trigger feedback |", "|---|---|---|",
             row("input->output latency p50 [µs]", lambda r: r["observed"]["latency_us"]["p50"]),
             row("input->output latency p99 [µs]", lambda r: r["observed"]["latency_us"]["p99"]),
             row("input->output latency max [µs]", lambda r: r["observed"]["latency_us"]["max"]),
             row("unpaired commands", lambda r: r["observed"]["latency_unpaired"]),
             row("period jitter p99 [µs]", lambda r: r["observed"]["period"]["jitter_us"]["p99"]),
             row("overruns observed", lambda r: r["observed"]["period"]["overruns_observed"]),
             row("ticks without feedback within 1.5 T (watchdog ticks)",
                 lambda r: (r["controller"]["stats"] or {}).get("watchdog_ticks")),
             row("execution per tick p99 [µs]", lambda r: ((r["controller"]["stats"] or {}).get("exec") or {}).get("p99_us")),
             row("controller CPU share", lambda r: r["controller"]["cpu_share"]),
             "", "Each run's own report: period/report.md, feedback/report.md."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
