"""python -m firmware_py.commission: bring-up of a new robot base, what a person runs first.

1. Listen: find the devices (ODrive heartbeats on every node ID, AgileX SYSTEM_STATE, lcnav
   BASE_STATUS), print their state and errors, and measure their feedback and status cycles.
2. With --spin, after a typed confirmation that the wheels are off the ground: bring the base up
   with the controller's own adapter (the same frames the controller sends), turn each wheel slowly
   for a moment (AgileX, which takes v and omega: straight, then on the spot), and compare what the
   feedback says with what was commanded: direction, and scale as the steady speed over the
   feedback frames' own receive timestamps (not an assumed frame rate). A fault the base reports,
   or its silence, stops the commands at once (the base's stop frames) and is named with its
   axis; a base that reports a problem before the spin is not spun. A wheel whose feedback runs against
   its command is reported (motor or encoder wired backwards: a hardware fix, not a sign in the
   config). The feedback cannot show a sign the config has wrong (the command and the feedback
   then both follow it): --ask asks the person watching whether each wheel turned forward.
3. Print a suggested [base] table: heartbeat timeouts from the measured cycles (never under 3 cycles,
   at least the longest gap seen + 2 cycles), the AgileX model.

Exit 0 when everything checked is fine, 1 when a problem was found, 2 on bad input, 3 when the
bus cannot be used.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

import can
from can.cli import add_bus_arguments, create_bus_from_namespace

from can_db import cliargs
from can_db.bases import BASES, BaseConfig, build_database
from can_db.bases import agilex as agx
from can_db.bases import odrive as od
from can_db.codec import Codec, FrameError
from can_db.link import BusLink
from firmware_py.bases import (AXIS_BASE, AXIS_LEFT, AXIS_RIGHT, SOURCE_NAMES, SRC_FEEDBACK_LOST, BaseFault,
                               make_adapter)
from firmware_py.params import ConfigError, Params, load_params, params_from_tables

CONFIRM = "wheels off the ground"


log = logging.getLogger("lcnav.commission")   #: what the tool says on stderr (-v/-q)


@dataclass
class Listened:
    """What the bus showed while listening: per arbitration ID the receive times, and the last frame decoded."""

    times: dict[int, list[float]] = field(default_factory=dict)
    last: dict[int, object] = field(default_factory=dict)
    odrive_nodes: dict[int, od.OdHeartbeat] = field(default_factory=dict)

    def period(self, fid: int) -> float | None:
        t = self.times.get(fid, [])
        if len(t) < 3:
            return None
        d = sorted(b - a for a, b in zip(t, t[1:]))
        return d[len(d) // 2]

    def longest_gap(self, fid: int) -> float | None:
        """The longest interval between two frames of ``fid`` (the cycle's jitter shows here)."""
        t = self.times.get(fid, [])
        return max(b - a for a, b in zip(t, t[1:])) if len(t) >= 3 else None


def suggested_timeout(period: float, longest: float | None) -> float:
    """A heartbeat timeout from a measured cycle: never under 3 cycles, and at least the longest gap
    seen plus two cycles (the jitter measured, with a margin), rounded up to 10 ms."""
    t = max(3.0 * period, (longest or period) + 2.0 * period)
    return math.ceil(t * 100.0 - 1e-9) / 100.0


def listen(link: BusLink, codec: Codec, seconds: float, clock: Callable[[], float] = time.monotonic) -> Listened:
    out = Listened()
    end = clock() + seconds
    while clock() < end:
        m = link.recv(min(0.05, max(0.0, end - clock())))
        if m is None or m.is_extended_id:
            continue
        now = clock()
        out.times.setdefault(m.arbitration_id, []).append(now)
        if (m.arbitration_id & 0x1F) == 0x01 and len(m.data) == 8:   # an ODrive heartbeat, any node
            node = m.arbitration_id >> 5
            out.odrive_nodes[node] = od.OdHeartbeat(f"node {node}", int.from_bytes(m.data[0:4], "little"),
                                                    m.data[4], m.data[5], m.data[6] & 1)
        try:
            out.last[m.arbitration_id] = codec.decode(m)
        except FrameError:
            pass
    return out


def _ms(v: float | None) -> str:
    return "—" if v is None else f"{1000 * v:.1f} ms"


def report_devices(cfg: BaseConfig, codec: Codec, seen: Listened, say: Callable[[str], None]) -> list[str]:
    """Print what was found; the problems (empty: fine)."""
    problems = []
    if cfg.profile == "odrive":
        if not seen.odrive_nodes:
            problems.append("no ODrive heartbeat on any node ID")
        for node, hb in sorted(seen.odrive_nodes.items()):
            role = {cfg.left_node_id: "left", cfg.right_node_id: "right"}.get(node, "not configured")
            say(f"ODrive node {node} ({role}): {od.STATE_NAMES.get(hb.axis_state, hb.axis_state)}, error "
                f"{od.error_names(hb.axis_error)} (0x{hb.axis_error:X}); heartbeat every "
                f"{_ms(seen.period(od.frame_id(node, 0x01)))}, encoder estimates every "
                f"{_ms(seen.period(od.frame_id(node, 0x09)))}")
            if hb.axis_error:
                problems.append(f"node {node}: error {od.error_names(hb.axis_error)}")
        for name, node in (("left", cfg.left_node_id), ("right", cfg.right_node_id)):
            if node not in seen.odrive_nodes:
                problems.append(f"the {name} axis (node {node}) is not on the bus")
    elif cfg.profile == "agilex":
        model = agx.MODELS[cfg.model]
        st = seen.last.get(codec.frame_id("SYSTEM_STATE"))
        if st is None:
            problems.append("no SYSTEM_STATE (0x211): is the base on, at 500 kbit/s?")
        else:
            say(f"AgileX base ([base] model = {model.name}: {model.title}): vehicle state {st.vehicle_state}, "
                f"control mode {st.control_mode}, battery {st.battery_v:.1f} V, error "
                f"{model.error_names(st.error_code)} (0x{st.error_code:04X})")
            if model.fault_bits(st.error_code) or st.vehicle_state != agx.VEHICLE_NORMAL:
                problems.append(f"the base reports error {model.error_names(st.error_code)}")
        for n in ("SYSTEM_STATE", "MOTION_STATE", "ODOMETRY"):
            say(f"  {n} every {_ms(seen.period(codec.frame_id(n)))} (longest gap "
                f"{_ms(seen.longest_gap(codec.frame_id(n)))})")
        p = seen.period(codec.frame_id("SYSTEM_STATE"))
        if p is not None:
            fits = [n for n, m in agx.MODELS.items() if abs(m.system_state_period_s - p) <= 0.3 * m.system_state_period_s]
            if model.name not in fits:
                say(f"  note: SYSTEM_STATE every {_ms(p)} is not the {model.title}'s "
                    f"{_ms(model.system_state_period_s)}" + (f"; it fits: {', '.join(fits)}" if fits else ""))
            need = suggested_timeout(p, seen.longest_gap(codec.frame_id("SYSTEM_STATE")))
            if cfg.heartbeat_timeout_s < need:
                problems.append(f"[base] heartbeat_timeout_s = {cfg.heartbeat_timeout_s} s is shorter than this "
                                f"base's measured SYSTEM_STATE cycle allows ({need} s): the controller would stop "
                                "on a healthy base")
    else:
        st = seen.last.get(codec.frame_id("BASE_STATUS"))
        if st is None:
            problems.append("no BASE_STATUS from the base")
        else:
            say(f"lcnav base: state {st.state}, BASE_STATUS every {_ms(seen.period(codec.frame_id('BASE_STATUS')))}, "
                f"ENCODERS every {_ms(seen.period(codec.frame_id('ENCODERS')))}")
    return problems


class BaseFaulted(Exception):
    """The base reported a fault or went silent while the tool was driving it: it stopped at once."""

    def __init__(self, fault, k: int):
        super().__init__(fault.text)
        self.fault, self.k = fault, k


def feedback_timeout_ticks(adapter, params: Params, period_s: float = 0.01) -> int:
    """The controller's own staleness rule for wheel feedback (``runtime.stale_encoder_periods``, or 3
    of the base's feedback cycles if longer), in ticks of ``period_s``."""
    n = params.runtime.stale_encoder_periods
    fb = adapter.feedback_period_s
    return n if fb is None else max(n, math.ceil(3.0 * fb / period_s - 1e-9))


def run_ticks(link: BusLink, adapter, codec: Codec, seconds: float, wheels: tuple[float, float], k0: int,
              period_s: float = 0.01, until: Callable[[int], bool] | None = None,
              clock: Callable[[], float] = time.monotonic, watch: bool = False,
              feedback_timeout: int | None = None, feedback_since: int | None = None) -> tuple[int, list]:
    """Drive the adapter at its period for ``seconds`` (or until ``until()``): frames in, frames out.
    With ``watch``, a fault the base reports or its silence (the adapter's health, the controller's
    own rules) stops the commands at once: the base's stop frames go out and ``BaseFaulted`` says why.
    With ``feedback_timeout`` (ticks) too, so does wheel feedback that stopped while the heartbeat goes
    on (no sample since tick ``feedback_since``, default ``k0``, for that long): never drive blind."""
    k, samples = k0, []
    last_fb = k0 if feedback_since is None else feedback_since
    nxt = clock()
    end = nxt + seconds
    while clock() < end:
        while True:
            m = link.recv(0.0)
            if m is None:
                break
            if m.arbitration_id in adapter.listen_ids and not m.is_extended_id:
                try:
                    adapter.receive(codec.decode(m), m, k)
                except FrameError:
                    pass
        got = adapter.take_samples(k)
        if got:
            samples += got
            last_fb = k
        h = adapter.health(k)
        if watch and (h is None or not h.blocking) and feedback_timeout is not None and k - last_fb > feedback_timeout:
            h = BaseFault(SRC_FEEDBACK_LOST, adapter.feedback_axis(k),
                          text=f"no wheel feedback for {(k - last_fb) * period_s:.2f} s (timeout "
                               f"{feedback_timeout * period_s:.2f} s) while the base is otherwise up")
        if watch and h is not None and h.blocking:
            for m in adapter.stop_frames(k):
                link.send(m, timeout=0.05)   # a stop may wait for a busy queue
            raise BaseFaulted(h, k)
        for m in adapter.command(wheels[0], wheels[1], k, 0):
            link.send(m, timeout=0.01)
        k += 1
        if until is not None and until(k):
            break
        nxt += period_s
        time.sleep(max(0.0, nxt - clock()))
    return k, samples


_AXES = {AXIS_LEFT: "left axis", AXIS_RIGHT: "right axis", AXIS_BASE: "base"}


def _steady_speed(samples: list, side: int, tpr: float, bits: int) -> float | None:
    """A wheel's speed (rad/s) over the steady part of a spin (its last 60 %), from the feedback's own
    receive timestamps, not from an assumed frame rate: a base that publishes fewer frames than its
    nominal cycle still shows its true speed."""
    timed = [(max(m.timestamp for m in f.sources), f) for f in samples if f.sources and f.sources[-1].timestamp]
    if len(timed) < 4:
        return None
    t_first, t_last = timed[0][0], timed[-1][0]
    steady = [x for x in timed if x[0] >= t_first + 0.4 * (t_last - t_first)]
    (ta, a), (tb, b) = steady[0], steady[-1]
    if tb - ta <= 0.0:
        return None
    m = 1 << bits
    d = ((b.ticks_left - a.ticks_left) if side == 0 else (b.ticks_right - a.ticks_right)) % m
    d -= m if d >= m >> 1 else 0
    return d / tpr / (tb - ta)


def spin_test(link: BusLink, params: Params, codec: Codec, speed: float, seconds: float, say, ask) -> list[str]:
    """Bring the base up with the controller's adapter, turn the wheels, compare the feedback. A fault
    the base reports, or its silence, during the test stops it at once and is named (axis, source)."""
    cfg, robot = params.base, params.robot
    adapter = make_adapter(cfg, robot, codec, 0.01)
    k, _ = run_ticks(link, adapter, codec, 5.0, (0.0, 0.0), 0, until=lambda k: adapter.health(k) is None)
    h = adapter.health(k)
    if h is not None:
        return [f"the base did not come up: {SOURCE_NAMES[h.source]}: {h.text}"]
    say("base ready (closed loop / command mode confirmed)")
    try:
        return _spin(link, adapter, cfg, robot, codec, speed, seconds, say, ask, k, params)
    except BaseFaulted as e:
        f = e.fault
        say(f"STOPPED: the base reported {SOURCE_NAMES[f.source]} ({_AXES.get(f.axis, f.axis)}): {f.text}; "
            "the wheels were commanded to stop")
        return [f"during the spin test, {_AXES.get(f.axis, f.axis)}: {SOURCE_NAMES[f.source]}: {f.text}"]


def _spin(link, adapter, cfg, robot, codec, speed, seconds, say, ask, k, params) -> list[str]:
    problems: list[str] = []
    bits = adapter.counter_bits
    tpr = robot.ticks_per_rev / (2.0 * math.pi)
    plan = [("left", (speed, 0.0)), ("right", (0.0, speed))] if cfg.profile != "agilex" else \
        [("straight", (speed, speed)), ("on the spot", (-speed, speed))]
    fb_timeout = feedback_timeout_ticks(adapter, params)
    fb_k = k
    for name, wheels in plan:
        k, s0 = run_ticks(link, adapter, codec, 0.3, (0.0, 0.0), k, watch=True, feedback_timeout=fb_timeout,
                          feedback_since=fb_k)
        fb_k = s0[-1].k if s0 else fb_k
        k, s1 = run_ticks(link, adapter, codec, seconds, wheels, k, watch=True, feedback_timeout=fb_timeout,
                          feedback_since=fb_k)
        fb_k = s1[-1].k if s1 else fb_k
        k, s2 = run_ticks(link, adapter, codec, 0.4, (0.0, 0.0), k, watch=True, feedback_timeout=fb_timeout,
                          feedback_since=fb_k)
        fb_k = s2[-1].k if s2 else fb_k
        if not s0 or not s2:
            problems.append(f"{name}: no feedback while testing")
            continue
        a, b = s0[-1], s2[-1]
        for side, cmd, now, then in ((0, wheels[0], b.ticks_left, a.ticks_left),
                                     (1, wheels[1], b.ticks_right, a.ticks_right)):
            if cmd == 0.0:
                continue
            label = ("left", "right")[side]
            m = 1 << bits
            d = (now - then) % m
            d -= m if d >= m >> 1 else 0
            travel = d / tpr
            direction = travel / (cmd * seconds)       # the sign and a rough size: moved at all?
            v = _steady_speed(s1, side, tpr, bits)
            scale = v / cmd if v is not None else direction
            verdict = "direction OK" if direction > 0.3 else ("NO MOTION in the feedback" if abs(direction) <= 0.3
                                                              else "feedback runs AGAINST the command")
            say(f"{name}: {label} wheel commanded {cmd:+.2f} rad/s for {seconds:g} s, feedback {travel:+.2f} rad, "
                f"steady speed {'—' if v is None else f'{v:+.2f} rad/s'} (scale {scale:+.2f}, from the frames' "
                f"timestamps): {verdict}")
            if direction < -0.3:
                problems.append(f"the {label} wheel's feedback runs against its command: the motor or its encoder is "
                                "wired backwards (a hardware fix: swapping the sign in [base] flips both)")
            elif abs(direction) <= 0.3:
                problems.append(f"the {label} wheel did not move as commanded (stuck, or not in closed loop)")
            elif not 0.8 <= scale <= 1.25:
                problems.append(f"the {label} wheel turned {scale:.2f}x the commanded speed: check the wheel radius, "
                                "ticks per revolution and gear ratio")
            if ask is not None and cfg.profile != "agilex" and direction > 0.3:
                if not ask(f"Did the {label.upper()} wheel turn FORWARD (the way the robot drives ahead)? [y/n] "):
                    problems.append(f"flip:{label}")
        if cfg.profile == "agilex" and ask is not None and name == "straight":
            if not ask("Did both wheels turn FORWARD (the way the robot drives ahead)? [y/n] "):
                problems.append("the base's own sense of forward is reversed (AgileX: check its mounting / settings)")
    for m in adapter.stop_frames(k):
        link.send(m, timeout=0.05)
    return problems


def suggested_table(cfg: BaseConfig, seen: Listened, problems: list[str]) -> str:
    lines = ["[base]", f'profile = "{cfg.profile}"']
    if cfg.profile == "odrive":
        nodes = sorted(seen.odrive_nodes)
        left, right = cfg.left_node_id, cfg.right_node_id
        if (left not in nodes or right not in nodes) and len(nodes) == 2:
            left, right = nodes
            lines.append("# the configured node IDs were not found; these two were")
        ls = -cfg.left_sign if "flip:left" in problems else cfg.left_sign
        rs = -cfg.right_sign if "flip:right" in problems else cfg.right_sign
        lines += [f"left_node_id = {left}", f"right_node_id = {right}", f"gear_ratio = {cfg.gear_ratio}",
                  f"left_sign = {ls}", f"right_sign = {rs}"]
        hb = [(seen.period(od.frame_id(n, 0x01)), seen.longest_gap(od.frame_id(n, 0x01))) for n in (left, right)]
        hb = [suggested_timeout(p, g) for p, g in hb if p]
        if hb:
            lines.append(f"heartbeat_timeout_s = {max(hb)}   # >= 3 measured heartbeat cycles and the longest "
                         "gap + 2 cycles")
        lines.append(f'rearm = "{cfg.rearm}"')
    elif cfg.profile == "agilex":
        lines.append(f'model = "{cfg.model}"')
        p = seen.period(0x211)
        if p:
            lines.append(f"heartbeat_timeout_s = {suggested_timeout(p, seen.longest_gap(0x211))}   # >= 3 measured "
                         "SYSTEM_STATE cycles and the longest gap + 2 cycles")
    return "\n".join(lines)


def main(argv: list[str] | None = None, stdin: TextIO | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m firmware_py.commission", description=__doc__.splitlines()[0],
                                epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    p.add_argument("--base", choices=BASES, required=True, help="the base's protocol")
    p.add_argument("--config", type=Path, help="params TOML ([robot] geometry, [base] node IDs, gear ratio, signs)")
    p.add_argument("--model", help=f"agilex: the base model ({', '.join(agx.MODELS)}; default: --config's, else "
                   f"{agx.DEFAULT_MODEL})")
    p.add_argument("--listen", type=cliargs.positive, default=2.0, metavar="S", help="listen this long (default 2 s)")
    p.add_argument("--spin", action="store_true", help="turn each wheel slowly to check direction and scale "
                   f"(asks you to type '{CONFIRM}' first)")
    p.add_argument("--speed", type=cliargs.number(0.1, 5.0), default=1.0, metavar="RAD_S",
                   help="wheel speed of the spin test (default 1 rad/s)")
    p.add_argument("--spin-s", type=cliargs.number(0.2, 10.0), default=1.5, metavar="S", help="how long each wheel turns")
    p.add_argument("--ask", action="store_true", help="with --spin: ask after each wheel whether it turned forward")
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    stdin = stdin or sys.stdin
    try:
        params = load_params(a.config) if a.config else Params().check()
        table = {"profile": a.base} if a.model is None else {"profile": a.base, "model": a.model}
        params = params_from_tables(base=params, base_table=table)
    except ConfigError as e:
        log.error(f"error: {e}")
        return 2
    cfg = params.base
    codec = Codec(build_database(cfg))
    try:
        bus = create_bus_from_namespace(a, receive_own_messages=False)
    except (argparse.ArgumentError, can.CanError, OSError, ValueError) as e:
        log.error(f"error: cannot open the CAN bus: {e.__cause__ or e}")
        return 3
    link = BusLink(bus)
    say = print
    try:
        say(f"listening {a.listen:g} s for a {cfg.profile} base ...")
        seen = listen(link, codec, a.listen)
        problems = report_devices(cfg, codec, seen, say)
        if a.spin and problems:
            say("the spin test did not run: the problems below come first (nothing turned)")
        elif a.spin:
            say(f"The wheels are about to turn. Lift the robot so no wheel touches the ground, then type "
                f"'{CONFIRM}':")
            answer = stdin.readline().strip()
            if answer != CONFIRM:
                say("not confirmed: nothing turned")
                return 1
            ask = (lambda q: (say(q) or stdin.readline().strip().lower().startswith("y"))) if a.ask else None
            problems += spin_test(link, params, codec, a.speed, a.spin_s, say, ask)
        say("\nsuggested:\n" + suggested_table(cfg, seen, problems))
        real = [x for x in problems if not x.startswith("flip:")]
        real += [f"the {x[5:]} wheel turned backwards: its sign is flipped in the suggested table"
                 for x in problems if x.startswith("flip:")]
        say("\n" + ("no problem found" if not real else "PROBLEMS:\n  " + "\n  ".join(real)))
        return 1 if real else 0
    finally:
        link.shutdown()


if __name__ == "__main__":
    sys.exit(main())
