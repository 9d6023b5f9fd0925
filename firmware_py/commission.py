"""python -m firmware_py.commission: bring-up of a new robot base, what a person runs first.

1. Listen: find the devices (ODrive heartbeats on every node ID, AgileX SYSTEM_STATE, lcnav
   BASE_STATUS), print their state and errors, and measure their feedback and status cycles.
2. With --spin, after a typed confirmation that the wheels are off the ground: bring the base up
   with the controller's own adapter (the same frames the controller sends), turn each wheel slowly
   for a moment (AgileX, which takes v and omega: straight, then on the spot), and compare what the
   feedback says with what was commanded: direction and scale. A wheel whose feedback runs against
   its command is reported (motor or encoder wired backwards: a hardware fix, not a sign in the
   config). The feedback cannot show a sign the config has wrong (the command and the feedback
   then both follow it): --ask asks the person watching whether each wheel turned forward.
3. Print a suggested [base] table.

Exit 0 when everything checked is fine, 1 when a problem was found, 2 on bad input, 3 when the
bus cannot be used.
"""

from __future__ import annotations

import argparse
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
from firmware_py.bases import SOURCE_NAMES, make_adapter
from firmware_py.params import ConfigError, Params, load_params, params_from_tables

CONFIRM = "wheels off the ground"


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
        st = seen.last.get(codec.frame_id("SYSTEM_STATE"))
        if st is None:
            problems.append("no SYSTEM_STATE (0x211): is the base on, at 500 kbit/s?")
        else:
            say(f"AgileX base: vehicle state {st.vehicle_state}, control mode {st.control_mode}, battery "
                f"{st.battery_v:.1f} V, error {agx.error_names(st.error_code)} (0x{st.error_code:04X})")
            if st.error_code & ~agx.WARNING_BITS or st.vehicle_state != agx.VEHICLE_NORMAL:
                problems.append(f"the base reports error {agx.error_names(st.error_code)}")
        for n in ("SYSTEM_STATE", "MOTION_STATE", "ODOMETRY"):
            say(f"  {n} every {_ms(seen.period(codec.frame_id(n)))}")
    else:
        st = seen.last.get(codec.frame_id("BASE_STATUS"))
        if st is None:
            problems.append("no BASE_STATUS from the base")
        else:
            say(f"lcnav base: state {st.state}, BASE_STATUS every {_ms(seen.period(codec.frame_id('BASE_STATUS')))}, "
                f"ENCODERS every {_ms(seen.period(codec.frame_id('ENCODERS')))}")
    return problems


def run_ticks(link: BusLink, adapter, codec: Codec, seconds: float, wheels: tuple[float, float], k0: int,
              period_s: float = 0.01, until: Callable[[int], bool] | None = None,
              clock: Callable[[], float] = time.monotonic) -> tuple[int, list]:
    """Drive the adapter at its period for ``seconds`` (or until ``until()``): frames in, frames out."""
    k, samples = k0, []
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
        samples += adapter.take_samples(k)
        adapter.health(k)
        for m in adapter.command(wheels[0], wheels[1], k, 0):
            link.send(m)
        k += 1
        if until is not None and until(k):
            break
        nxt += period_s
        time.sleep(max(0.0, nxt - clock()))
    return k, samples


def spin_test(link: BusLink, params: Params, codec: Codec, speed: float, seconds: float, say, ask) -> list[str]:
    """Bring the base up with the controller's adapter, turn the wheels, compare the feedback."""
    cfg, robot = params.base, params.robot
    adapter = make_adapter(cfg, robot, codec, 0.01)
    problems: list[str] = []
    k, _ = run_ticks(link, adapter, codec, 5.0, (0.0, 0.0), 0, until=lambda k: adapter.health(k) is None)
    h = adapter.health(k)
    if h is not None:
        return [f"the base did not come up: {SOURCE_NAMES[h.source]}: {h.text}"]
    say("base ready (closed loop / command mode confirmed)")
    bits = adapter.counter_bits
    tpr = robot.ticks_per_rev / (2.0 * math.pi)
    plan = [("left", (speed, 0.0)), ("right", (0.0, speed))] if cfg.profile != "agilex" else \
        [("straight", (speed, speed)), ("on the spot", (-speed, speed))]
    for name, wheels in plan:
        k, s0 = run_ticks(link, adapter, codec, 0.3, (0.0, 0.0), k)
        k, s1 = run_ticks(link, adapter, codec, seconds, wheels, k)
        k, s2 = run_ticks(link, adapter, codec, 0.4, (0.0, 0.0), k)
        if not s0 or not s2:
            problems.append(f"{name}: no feedback while testing")
            continue
        a, b = s0[-1], s2[-1]
        for side, cmd, now, then in (("left", wheels[0], b.ticks_left, a.ticks_left),
                                     ("right", wheels[1], b.ticks_right, a.ticks_right)):
            if cmd == 0.0:
                continue
            m = 1 << bits
            d = (now - then) % m
            d -= m if d >= m >> 1 else 0
            travel, want = d / tpr, cmd * seconds
            scale = travel / want
            verdict = "direction OK" if scale > 0.3 else ("NO MOTION in the feedback" if abs(scale) <= 0.3
                                                          else "feedback runs AGAINST the command")
            say(f"{name}: {side} wheel commanded {want:+.2f} rad, feedback {travel:+.2f} rad (scale {scale:+.2f}): "
                f"{verdict}")
            if scale < -0.3:
                problems.append(f"the {side} wheel's feedback runs against its command: the motor or its encoder is "
                                "wired backwards (a hardware fix: swapping the sign in [base] flips both)")
            elif abs(scale) <= 0.3:
                problems.append(f"the {side} wheel did not move as commanded (stuck, or not in closed loop)")
            elif not 0.8 <= scale <= 1.25:
                problems.append(f"the {side} wheel moved {scale:.2f}x what was commanded: check the wheel radius, "
                                "ticks per revolution and gear ratio")
            if ask is not None and cfg.profile != "agilex" and scale > 0.3:
                if not ask(f"Did the {side.upper()} wheel turn FORWARD (the way the robot drives ahead)? [y/n] "):
                    problems.append(f"flip:{side}")
        if cfg.profile == "agilex" and ask is not None and name == "straight":
            if not ask("Did both wheels turn FORWARD (the way the robot drives ahead)? [y/n] "):
                problems.append("the base's own sense of forward is reversed (AgileX: check its mounting / settings)")
    for m in adapter.stop_frames(k):
        link.send(m)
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
        hb = [seen.period(od.frame_id(n, 0x01)) for n in (left, right)]
        hb = [x for x in hb if x]
        if hb:
            lines.append(f"heartbeat_timeout_s = {max(0.35, round(3.5 * max(hb), 2))}   # 3.5 heartbeat periods")
        lines.append(f'rearm = "{cfg.rearm}"')
    elif cfg.profile == "agilex":
        p = seen.period(0x211)
        if p:
            lines.append(f"heartbeat_timeout_s = {max(0.1, round(5 * p, 2))}   # 5 SYSTEM_STATE periods")
    return "\n".join(lines)


def main(argv: list[str] | None = None, stdin: TextIO | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m firmware_py.commission", description=__doc__.splitlines()[0],
                                epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    p.add_argument("--base", choices=BASES, required=True, help="the base's protocol")
    p.add_argument("--config", type=Path, help="params TOML ([robot] geometry, [base] node IDs, gear ratio, signs)")
    p.add_argument("--listen", type=cliargs.positive, default=2.0, metavar="S", help="listen this long (default 2 s)")
    p.add_argument("--spin", action="store_true", help="turn each wheel slowly to check direction and scale "
                   f"(asks you to type '{CONFIRM}' first)")
    p.add_argument("--speed", type=cliargs.number(0.1, 5.0), default=1.0, metavar="RAD_S",
                   help="wheel speed of the spin test (default 1 rad/s)")
    p.add_argument("--spin-s", type=cliargs.number(0.2, 10.0), default=1.5, metavar="S", help="how long each wheel turns")
    p.add_argument("--ask", action="store_true", help="with --spin: ask after each wheel whether it turned forward")
    a = p.parse_args(argv)
    stdin = stdin or sys.stdin
    try:
        params = load_params(a.config) if a.config else Params().check()
        params = params_from_tables(base=params, base_table={"profile": a.base})
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cfg = params.base
    codec = Codec(build_database(cfg))
    try:
        bus = create_bus_from_namespace(a, receive_own_messages=False)
    except (argparse.ArgumentError, can.CanError, OSError, ValueError) as e:
        print(f"error: cannot open the CAN bus: {e.__cause__ or e}", file=sys.stderr)
        return 3
    link = BusLink(bus)
    say = print
    try:
        say(f"listening {a.listen:g} s for a {cfg.profile} base ...")
        seen = listen(link, codec, a.listen)
        problems = report_devices(cfg, codec, seen, say)
        if a.spin and not [x for x in problems if "not on the bus" in x or "no " in x[:3]]:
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
