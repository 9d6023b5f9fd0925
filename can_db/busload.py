"""Worst-case bus load from the DBC's cycle times, bit stuffing included.

A classic CAN data frame with an 11-bit ID and n data bytes has 47 + 8n bits, of which 34 + 8n
are subject to stuffing; the worst case adds floor((34 + 8n - 1) / 4) stuff bits (one per four
bits after the first; Davis et al., "CAN schedulability analysis: refuted, revisited and revised").
29-bit IDs: 67 + 8n bits, 54 + 8n stuffable.
"""

from __future__ import annotations

from dataclasses import dataclass

import cantools

#: frames sent once per control tick (their DBC cycle is the 100 Hz design rate): they follow --rate
TICK_FRAMES = ("SYNC", "WHEEL_CMD", "WHEEL_CMD_AUTH", "CTRL_STATUS", "CTRL_TELEM", "CTRL_POSE", "CTRL_MOVERS",
               "ENCODERS",
               "ENCODERS_AUTH", "Left_Set_Input_Vel", "Right_Set_Input_Vel", "MOTION_COMMAND")
TELEMETRY_FRAMES = ("CTRL_TELEM", "CTRL_POSE", "CTRL_MOVERS")
AUTH_SUFFIX = "_AUTH"


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case bits on the wire for one classic data frame (stuffing included)."""
    fixed, stuffable = (67, 54) if extended else (47, 34)
    return fixed + 8 * dlc + (stuffable + 8 * dlc - 1) // 4


@dataclass(frozen=True)
class FrameLoad:
    name: str
    frame_id: int
    dlc: int
    cycle_ms: float
    bits: int
    bits_per_s: float
    load: float


def bus_load(db: cantools.database.can.Database, bitrate: int, rate_hz: float | None = None,
             telemetry_every: int = 1, status_every: int = 1, auth: frozenset[str] | set[str] = frozenset(),
             lockstep: bool = False) -> list[FrameLoad]:
    """Per-frame worst-case load. With ``rate_hz`` the per-tick frames (those at 10 ms in the DBC, the
    100 Hz design rate) follow the control rate; with or without it telemetry is decimated by
    ``telemetry_every`` and CTRL_STATUS by ``status_every``. An authenticator frame (``X_AUTH``) counts only when ``X`` is
    in ``auth`` (it is sent only with a key configured)."""
    out = []
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        cycle = float(m.cycle_time or 0)
        if not cycle:
            continue
        if m.name.endswith(AUTH_SUFFIX) and m.name[:-len(AUTH_SUFFIX)] not in auth:
            continue
        if m.name == "SYNC" and not lockstep:
            continue   # the lockstep simulation's frame: a real bus never carries it
        if m.name in TICK_FRAMES:
            # per-tick frames follow the control rate (the DBC's cycle without one); the decimations
            # apply either way
            tick_ms = 1000.0 / rate_hz if rate_hz is not None else cycle
            cycle = tick_ms * (telemetry_every if m.name in TELEMETRY_FRAMES else
                               status_every if m.name == "CTRL_STATUS" else 1)
        bits = frame_bits(m.length, m.is_extended_frame)
        bps = bits * 1000.0 / cycle
        out.append(FrameLoad(m.name, m.frame_id, m.length, cycle, bits, bps, bps / bitrate))
    return out


def report(db: cantools.database.can.Database, bitrate: int, rate_hz: float | None = None,
           telemetry_every: int = 1, status_every: int = 1, auth: frozenset[str] | set[str] = frozenset(),
           lockstep: bool = False) -> tuple[str, float]:
    rows = bus_load(db, bitrate, rate_hz, telemetry_every, status_every, auth, lockstep)
    total = sum(r.load for r in rows)
    lines = [f"{'frame':<12} {'id':>6} {'dlc':>3} {'cycle ms':>9} {'bits':>5} {'bit/s':>9} {'load %':>7}"]
    for r in rows:
        lines.append(f"{r.name:<12} 0x{r.frame_id:03X} {r.dlc:>4} {r.cycle_ms:>9.2f} {r.bits:>5} {r.bits_per_s:>9.0f} "
                     f"{100 * r.load:>7.2f}")
    events = [m.name for m in db.messages if not m.cycle_time and not (m.name.endswith(AUTH_SUFFIX)
                                                                     and m.name[:-len(AUTH_SUFFIX)] not in auth)]
    lines.append(f"{'total':<12} {'':>6} {'':>3} {'':>9} {'':>5} {sum(r.bits_per_s for r in rows):>9.0f} "
                 f"{100 * total:>7.2f}")
    lines.append(f"bitrate {bitrate} bit/s, worst-case stuffing; event frames not counted: {', '.join(events) or 'none'};"
                 f" SYNC (lockstep simulation only) {'counted' if lockstep else 'not counted'}; authenticators "
                 + (f"of {', '.join(sorted(auth))} counted" if auth else "not counted (no key configured)") + ".")
    return "\n".join(lines), total
