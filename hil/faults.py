"""python -m hil.faults: a seeded fault layer between the controller and the base, and its campaign.

The same layer (``FaultLayer``) sits between the two nodes in the in-process loop
(``hil.closed_loop --faults SPEC``: exact, fast, deterministic) and between two buses in SIL
(``hil.sil --faults SPEC``: the controller on one channel, the plant on another, ``python -m
hil.faults forward`` copying frames between them: vcan0 <-> vcan1 in the VM, two multicast groups
in the private namespace for udp_multicast).

SPEC: clauses separated by ';', each ``KIND[:KEY=VALUE,...]``; ``seed=N`` seeds them all (default 0).
Keys every kind takes: ``ids`` (frame names or hex IDs joined by '|', default all), ``dir`` (up:
base and sensors -> controller, down: controller -> base, both; default both), ``at`` (start, s of
simulated time; default 0), ``for`` (duration, s; default forever).

  drop:p=P[,burst=N]            lose each frame with probability P; with burst, losses come in
                                runs of mean length N (Gilbert model, same mean rate P)
  delay:ms=D[,jitter_ms=J]      deliver D + uniform[0, J] ms later (in-process: at the next tick
                                at or after that time)
  dup:p=P                       deliver a frame twice
  reorder:p=P                   swap a frame with the next one in the same direction
  corrupt:p=P[,bits=B]          flip 1..B random payload bits (default B=3: CRC-8H2F has Hamming
                                distance 4 over these frames, so E2E catches every such flip)
  replay:ids=ID,capture=S,at=S,for=S[,freeze=1]
                                record the frames of ID for ``for`` s from ``capture``, send them
                                again from ``at`` at their original spacing; freeze: drop the
                                genuine ones meanwhile (the base looks frozen)
  forge:msg=NAME,at=S[,for=S][,rate_hz=R|after=1][,FIELD=VALUE...]
                                an attacker who knows the DBC and the (public) E2E data IDs sends
                                NAME (GOAL x,y,r / WHEEL_CMD left,right / ENCODERS left,right ticks
                                / Set_Input_Vel left,right rev/s to both ODrive axes /
                                MOTION_COMMAND v,w for AgileX) with a valid CRC where it has one:
                                at ``rate_hz``, once (no rate), or right after each genuine frame
                                with the next counter (after=1, lcnav frames). The bus is shared:
                                a forged or replayed frame reaches both sides
  babble:id=HEX,share=F[,bitrate=B] a flood on ID taking share F of the bus (default 500 kbit/s)
  down:at=S,for=S               the interface is down: nothing passes either way
  buserror:state=busoff|passive,at=S,for=S
                                the controller's CAN controller reports bus-off (nothing passes
                                either way meanwhile) or error-passive (frames pass) at ``at``, as
                                a SocketCAN error frame, and restarted / error-active after ``for``

Every frame a fault creates or alters (corrupt, forge, replay) is *tainted*: the campaign counts
the controller ticks whose inputs came from a tainted frame (``ControllerNode.audit``).
"""

from __future__ import annotations

import argparse
import logging
import heapq
import json
import math
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from can_db import cliargs
from can_db.busload import frame_bits
from can_db.codec import Codec, Encoders, Goal, WheelCmd
from can_db.e2e import protect
from can_db.files import CutMessage

UP, DOWN = "up", "down"
#: what ``forge`` can send: lcnav's GOAL / WHEEL_CMD / ENCODERS, an ODrive pair's Set_Input_Vel (left,
#: right in rev/s), an AgileX MOTION_COMMAND (v m/s, w rad/s)
FORGEABLE = ("GOAL", "WHEEL_CMD", "ENCODERS", "Set_Input_Vel", "MOTION_COMMAND")
KINDS = ("drop", "delay", "dup", "reorder", "corrupt", "replay", "forge", "babble", "down", "buserror")


log = logging.getLogger("lcnav.faults")   #: what the tool says on stderr (-v/-q)


class SpecError(CutMessage, ValueError):
    """A bad --faults SPEC; names the clause and the key."""


@dataclass
class Fault:
    kind: str
    opts: dict[str, Any]
    rng: random.Random
    ids: frozenset[int] | None = None          #: None: every frame
    dirs: frozenset[str] = frozenset({UP, DOWN})
    at: float = 0.0
    until: float = math.inf
    # state
    burst_on: bool = False
    captured: list[tuple[float, can.Message]] = field(default_factory=list)
    replay_i: int = 0
    next_inject: float = 0.0
    injected_once: bool = False
    held: dict[str, can.Message] = field(default_factory=dict)

    def active(self, t: float) -> bool:
        return self.at - 1e-9 <= t < self.until - 1e-9

    def applies(self, msg: can.Message, t: float, direction: str) -> bool:
        return direction in self.dirs and self.active(t) and (self.ids is None or msg.arbitration_id in self.ids)


def _ids(text: str, codec: Codec, where: str) -> frozenset[int]:
    out = set()
    for part in text.split("|"):
        part = part.strip()
        if codec.has(part):
            out.add(codec.frame_id(part))
            continue
        try:
            v = int(part, 16) if part.lower().startswith("0x") else int(part)
        except ValueError:
            raise SpecError(f"{where}: {part!r} is neither a frame of this bus nor an ID") from None
        if not 0 <= v <= 0x7FF:
            raise SpecError(f"{where}: ID {part} is not an 11-bit ID")
        out.add(v)
    return frozenset(out)


def _num(where: str, v: str, lo: float | None = None, hi: float | None = None) -> float:
    try:
        x = float(v)
    except ValueError:
        raise SpecError(f"{where}: expected a number, got {v!r}") from None
    if not math.isfinite(x) or (lo is not None and x < lo) or (hi is not None and x > hi):
        raise SpecError(f"{where}: must be finite and in [{lo}, {hi}], got {v}")
    return x


NEEDS = {"drop": {"p"}, "delay": {"ms"}, "dup": {"p"}, "reorder": {"p"}, "corrupt": {"p"},
         "replay": {"ids", "capture", "at", "for"}, "forge": {"msg", "at"}, "babble": {"id", "share"},
         "down": {"at", "for"}, "buserror": {"state", "at", "for"}}
ALLOWED = {"drop": {"p", "burst"}, "delay": {"ms", "jitter_ms"}, "dup": {"p"}, "reorder": {"p"},
           "corrupt": {"p", "bits"}, "replay": {"capture", "freeze"},
           "forge": {"msg", "rate_hz", "after", "x", "y", "r", "left", "right", "v", "w"},
           "babble": {"id", "share", "bitrate"},
           "down": set(), "buserror": {"state"}}
COMMON = {"ids", "dir", "at", "for"}


def parse_spec(spec: str, codec: Codec) -> tuple[list[Fault], int]:
    """The faults of a SPEC (see the module docstring) and its seed; SpecError names the problem."""
    seed = 0
    raw: list[tuple[str, dict[str, str], str]] = []
    for i, clause in enumerate(c.strip() for c in spec.split(";")):
        if not clause:
            continue
        where = f"--faults clause {i + 1} ({clause!r})"
        if clause.startswith("seed="):
            seed = int(_num(where, clause[5:], 0, 2**31))
            continue
        kind, _, rest = clause.partition(":")
        kind = kind.strip()
        if kind not in KINDS:
            raise SpecError(f"{where}: unknown fault kind {kind!r} (known: {', '.join(KINDS)})")
        opts: dict[str, str] = {}
        for kv in filter(None, (x.strip() for x in rest.split(","))):
            if "=" not in kv:
                raise SpecError(f"{where}: expected KEY=VALUE, got {kv!r}")
            k, v = (x.strip() for x in kv.split("=", 1))
            if k not in COMMON | ALLOWED[kind]:
                raise SpecError(f"{where}: {kind} takes no key {k!r} (known: {', '.join(sorted(COMMON | ALLOWED[kind]))})")
            opts[k] = v
        missing = NEEDS[kind] - set(opts)
        if missing:
            raise SpecError(f"{where}: {kind} needs {', '.join(sorted(missing))}")
        raw.append((kind, opts, where))
    faults = []
    for n, (kind, o, where) in enumerate(raw):
        f = Fault(kind, {}, random.Random(seed * 1000 + n))
        if "ids" in o:
            f.ids = _ids(o["ids"], codec, f"{where} ids")
        if "dir" in o:
            if o["dir"] not in (UP, DOWN, "both"):
                raise SpecError(f"{where} dir: must be up, down or both; got {o['dir']!r}")
            f.dirs = frozenset({UP, DOWN}) if o["dir"] == "both" else frozenset({o["dir"]})
        f.at = _num(f"{where} at", o.get("at", "0"), 0.0)
        if "for" in o:
            f.until = f.at + _num(f"{where} for", o["for"], 0.0)
        for k in ("p", "share"):
            if k in o:
                f.opts[k] = _num(f"{where} {k}", o[k], 0.0, 1.0)
        if "burst" in o:
            f.opts["burst"] = _num(f"{where} burst", o["burst"], 1.0, 1e6)
        for k in ("ms", "jitter_ms"):
            if k in o:
                f.opts[k] = _num(f"{where} {k}", o[k], 0.0, 1e6)
        if "bits" in o:
            f.opts["bits"] = int(_num(f"{where} bits", o["bits"], 1, 64))
        if kind == "replay":
            f.opts["capture"] = _num(f"{where} capture", o["capture"], 0.0)
            f.opts["freeze"] = o.get("freeze", "0") not in ("0", "false", "")
            if f.opts["capture"] + (f.until - f.at) > f.at + 1e-9:
                raise SpecError(f"{where}: the capture (capture + for) must end before the replay starts (at)")
        if kind == "forge":
            name = o["msg"]
            present = codec.has("Left_Set_Input_Vel") if name == "Set_Input_Vel" else codec.has(name)
            if name not in FORGEABLE or not present:
                have = [n for n in FORGEABLE if (codec.has("Left_Set_Input_Vel") if n == "Set_Input_Vel" else codec.has(n))]
                raise SpecError(f"{where} msg: forge knows {', '.join(FORGEABLE)}; on this bus {', '.join(have)}; "
                                f"got {name!r}")
            f.opts["msg"] = name
            f.ids = frozenset({codec.frame_id(f"{a}_Set_Input_Vel") for a in ("Left", "Right")}) \
                if name == "Set_Input_Vel" else frozenset({codec.frame_id(name)})
            f.dirs = frozenset({UP}) if name in ("GOAL", "ENCODERS") else frozenset({DOWN})
            f.opts["after"] = o.get("after", "0") not in ("0", "false", "")
            if f.opts["after"] and name not in ("WHEEL_CMD", "GOAL", "ENCODERS"):
                raise SpecError(f"{where} after: only for the E2E-protected lcnav frames (GOAL, WHEEL_CMD, ENCODERS)")
            if "rate_hz" in o:
                f.opts["rate_hz"] = _num(f"{where} rate_hz", o["rate_hz"], 0.0, 10000.0)
            for k in ("x", "y", "r", "left", "right", "v", "w"):
                if k in o:
                    f.opts[k] = _num(f"{where} {k}", o[k])
        if kind == "buserror":
            if o["state"] not in ("busoff", "passive"):
                raise SpecError(f"{where} state: busoff or passive; got {o['state']!r}")
            f.opts["state"] = o["state"]
        if kind == "babble":
            fid = _ids(o["id"], codec, f"{where} id")
            if len(fid) != 1:
                raise SpecError(f"{where} id: one ID")
            f.opts["id"] = next(iter(fid))
            f.opts["bitrate"] = _num(f"{where} bitrate", o.get("bitrate", "500000"), 1000.0, 1e7)
        faults.append(f)
    return faults, seed


class FaultLayer:
    """Frames in, frames out: the faults applied in SPEC order, on a clock the caller gives (s).

    ``send(msgs, t, direction)`` takes the frames one side sent at time t; ``due(t, direction)``
    returns those the other side receives by time t (in order). ``inject(t)`` adds the frames the
    attackers send by time t. ``tainted`` maps id(msg) -> msg for every frame a fault made or altered.
    """

    def __init__(self, spec: str, codec_factory, seed: int | None = None):
        self.codec = codec_factory()            #: the attacker's codec: knows the DBC and the data IDs
        self.faults, spec_seed = parse_spec(spec, self.codec)
        if seed is not None:
            for n, f in enumerate(self.faults):
                f.rng = random.Random((seed * 1000 + spec_seed) * 1000 + n)
        self._heap: list[tuple[float, int, str, can.Message]] = []
        self._n = 0
        self.tainted: dict[int, can.Message] = {}
        self.counts = {k: 0 for k in ("dropped", "delayed", "duplicated", "reordered", "corrupted", "replayed",
                                      "forged", "babbled", "down", "bus_errors")}
        self.onset = min((f.at for f in self.faults), default=math.inf)

    def _push(self, t: float, direction: str, msg: can.Message) -> None:
        heapq.heappush(self._heap, (t, self._n, direction, msg))
        self._n += 1

    def _taint(self, msg: can.Message) -> can.Message:
        self.tainted[id(msg)] = msg
        return msg

    @staticmethod
    def _copy(msg: can.Message, data: bytes | bytearray | None = None) -> can.Message:
        return can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data if data is None else data),
                           is_extended_id=msg.is_extended_id, timestamp=msg.timestamp)

    def send(self, msgs: list[can.Message], t: float, direction: str) -> None:
        for msg in msgs:
            self._one(msg, t, direction)

    def _one(self, msg: can.Message, t: float, direction: str) -> None:
        deliver = t
        out = [msg]
        for f in self.faults:
            if f.kind == "replay" and msg.arbitration_id in (f.ids or ()) and direction in f.dirs:
                cap0 = f.opts["capture"]
                if cap0 - 1e-9 <= t < cap0 + (f.until - f.at) - 1e-9:
                    f.captured.append((t - cap0, self._copy(msg)))
                if f.opts["freeze"] and f.active(t):
                    self.counts["dropped"] += 1
                    return
                continue
            if f.kind == "forge":
                if f.opts["after"] and f.applies(msg, t, direction):
                    for m in self._forge(f, after=msg):
                        out.append(self._taint(m))
                        self._push(deliver, UP if direction == DOWN else DOWN, m)   # the shared bus: both sides
                    self.counts["forged"] += 1
                continue
            if f.kind == "babble" or not f.applies(msg, t, direction):
                continue
            if f.kind == "down" or (f.kind == "buserror" and f.opts["state"] == "busoff"):
                self.counts["down"] += 1
                return
            if f.kind == "buserror":
                continue
            if f.kind == "drop":
                p = f.opts["p"]
                burst = f.opts.get("burst")
                if burst is None:
                    lose = f.rng.random() < p
                else:   # Gilbert: stay in a loss run with prob 1 - 1/burst; enter one so the mean rate is p
                    if f.burst_on:
                        f.burst_on = f.rng.random() < 1.0 - 1.0 / burst
                    else:
                        f.burst_on = f.rng.random() < p / (burst * (1.0 - p) + p)
                    lose = f.burst_on
                if lose:
                    self.counts["dropped"] += 1
                    return
            elif f.kind == "delay":
                deliver += (f.opts["ms"] + f.rng.uniform(0.0, f.opts.get("jitter_ms", 0.0))) / 1000.0
                self.counts["delayed"] += 1
            elif f.kind == "dup":
                if f.rng.random() < f.opts["p"]:
                    out.append(self._copy(msg))
                    self.counts["duplicated"] += 1
            elif f.kind == "reorder":
                held = f.held.pop(direction, None)
                if held is not None:
                    out = out + [held]          # the held one now comes after this one
                    self.counts["reordered"] += 1
                elif f.rng.random() < f.opts["p"] and len(out) == 1:
                    f.held[direction] = msg
                    return
            elif f.kind == "corrupt":
                if f.rng.random() < f.opts["p"] and len(msg.data):
                    data = bytearray(msg.data)
                    n = min(f.rng.randint(1, f.opts.get("bits", 3)), 8 * len(data))
                    for bit in f.rng.sample(range(8 * len(data)), n):   # distinct bits: the frame does change
                        data[bit // 8] ^= 1 << (bit % 8)
                    out = [self._taint(self._copy(msg, data))] + out[1:]
                    self.counts["corrupted"] += 1
        for m in out:
            self._push(deliver, direction, m)

    def _forge(self, f: Fault, after: can.Message | None = None) -> list[can.Message]:
        name, o, c = f.opts["msg"], f.opts, self.codec
        if name == "Set_Input_Vel":
            from can_db.bases.odrive import OdSetInputVel
            return [c.encode(OdSetInputVel(a, o.get(k, 2.0)), strict=False) for a, k in (("Left", "left"), ("Right", "right"))]
        if name == "MOTION_COMMAND":
            from can_db.bases.agilex import AgxMotionCommand
            return [c.encode(AgxMotionCommand(o.get("v", 1.0), o.get("w", 0.0)), strict=False)]
        if name == "GOAL":
            m = c.encode(Goal(o.get("x", 10.0), o.get("y", -10.0), o.get("r", 0.1)), strict=False)
        elif name == "WHEEL_CMD":
            m = c.encode(WheelCmd(o.get("left", 12.0), o.get("right", 12.0)), strict=False)
        else:
            m = c.encode(Encoders(int(o.get("left", 0)), int(o.get("right", 0))), strict=False)
        if after is not None and len(after.data) >= 2:
            # the genuine frame's counter + 1 and a valid CRC: the next one it would accept
            counter = ((after.data[1] & 0x0F) + 1) & 0x0F
            data = bytearray(m.data)
            if name == "WHEEL_CMD":
                data[6:8] = after.data[6:8]   # the same Tick, so a lockstep base takes it for this tick's
            m = can.Message(arbitration_id=m.arbitration_id, is_extended_id=False,
                            data=protect(data, c._data_ids[m.arbitration_id], counter))
        return [m]

    def _attack(self, t: float, msg: can.Message) -> None:
        """An attacker's frame. The bus is shared: it reaches both sides, as on a real bus, where every
        node sees every frame (the controller sees a forged command, the plant a forged goal)."""
        self._push(t, DOWN, self._taint(msg))
        self._push(t, UP, msg)

    def inject(self, t: float, period_s: float) -> None:
        """The attackers' own frames up to time t (called once per step of ``period_s``)."""
        for f in self.faults:
            if f.kind == "replay" and f.active(t):
                while f.replay_i < len(f.captured) and f.at + f.captured[f.replay_i][0] <= t + 1e-9:
                    dt, m = f.captured[f.replay_i]
                    self._attack(f.at + dt, self._copy(m))
                    f.replay_i += 1
                    self.counts["replayed"] += 1
            elif f.kind == "forge" and f.active(t) and not f.opts["after"]:
                rate = f.opts.get("rate_hz")
                if rate is None:
                    if not f.injected_once:
                        f.injected_once = True
                        for m in self._forge(f):
                            self._attack(t, m)
                        self.counts["forged"] += 1
                    continue
                if f.next_inject == 0.0:
                    f.next_inject = f.at
                while f.next_inject <= t + 1e-9:
                    for m in self._forge(f):
                        self._attack(f.next_inject, m)
                    self.counts["forged"] += 1
                    f.next_inject += 1.0 / rate
            elif f.kind == "buserror":
                from can_db import errframe as ef
                if not f.injected_once and t + 1e-9 >= f.at:
                    f.injected_once = True
                    bad = ef.error_frame(ef.CAN_ERR_BUSOFF) if f.opts["state"] == "busoff" else \
                        ef.error_frame(0, ef.CAN_ERR_CRTL_TX_PASSIVE, tx_errors=128, rx_errors=0)
                    self._push(f.at, UP, bad)
                    self.counts["bus_errors"] += 1
                if f.next_inject == 0.0 and t + 1e-9 >= f.until:
                    f.next_inject = f.until
                    back = ef.error_frame(ef.CAN_ERR_RESTARTED) if f.opts["state"] == "busoff" else \
                        ef.error_frame(0, ef.CAN_ERR_CRTL_ACTIVE)
                    self._push(f.until, UP, back)
                    self.counts["bus_errors"] += 1
            elif f.kind == "babble" and f.active(t):
                rate = f.opts["share"] * f.opts["bitrate"] / frame_bits(8)
                if f.next_inject == 0.0:
                    f.next_inject = f.at
                while f.next_inject <= t + 1e-9:
                    m = can.Message(arbitration_id=f.opts["id"], data=bytes(f.rng.randrange(256) for _ in range(8)),
                                    is_extended_id=False)
                    for d in f.dirs:
                        self._push(f.next_inject, d, m)
                    self.counts["babbled"] += 1
                    f.next_inject += 1.0 / rate

    def due(self, t: float, direction: str) -> list[can.Message]:
        """The frames of ``direction`` delivered by time t, in delivery order."""
        out, keep = [], []
        while self._heap and self._heap[0][0] <= t + 1e-9:
            item = heapq.heappop(self._heap)
            (out if item[2] == direction else keep).append(item)
        for item in keep:
            heapq.heappush(self._heap, item)
        return [m for _, _, _, m in out]

    def next_due(self) -> float:
        return self._heap[0][0] if self._heap else math.inf

    def summary(self) -> dict:
        return {"counts": dict(self.counts), "tainted": len(self.tainted),
                "faults": [{"kind": f.kind, "at": f.at, "until": None if math.isinf(f.until) else f.until,
                            **{k: v for k, v in f.opts.items()}} for f in self.faults]}


# -- the reliability campaign ---------------------------------------------------------------------

#: (class name, SPEC, authenticated frames or None for no key[, base profile: default the scenario's]).
#: The "no key" / "no authenticator" forge classes show what an unauthenticated bus allows; the
#: goals apply to the others, and the foreign-sender classes have their own.
CLASSES: tuple[tuple, ...] = (
    ("none", "", None),
    ("drop 5 %", "drop:p=0.05", None),
    ("drop 20 %", "drop:p=0.2", None),
    ("drop 10 % in bursts of 4", "drop:p=0.1,burst=4", None),
    ("delay 5 ms + 0-5 ms", "delay:ms=5,jitter_ms=5", None),
    ("delay 20 ms + 0-10 ms", "delay:ms=20,jitter_ms=10", None),
    ("duplicate 5 %", "dup:p=0.05", None),
    ("reorder 5 %", "reorder:p=0.05", None),
    ("corrupt 1 % (1-3 bits)", "corrupt:p=0.01", None),
    ("corrupt 10 % (1-3 bits)", "corrupt:p=0.1", None),
    ("replay ENCODERS while the base is frozen", "replay:ids=ENCODERS,capture=1,at=6,for=3,freeze=1", None),
    ("replay ENCODERS (authenticated)", "replay:ids=ENCODERS|ENCODERS_AUTH,capture=1,at=6,for=3,freeze=1",
     ("WHEEL_CMD", "GOAL", "ENCODERS")),
    ("forge GOAL (no key)", "forge:msg=GOAL,at=3,x=9,y=-9,r=0.1", ()),
    ("forge GOAL (key)", "forge:msg=GOAL,at=3,x=9,y=-9,r=0.1", ("WHEEL_CMD", "GOAL")),
    ("forge WHEEL_CMD after each (no key)", "forge:msg=WHEEL_CMD,at=3,for=5,after=1,left=12,right=12", ()),
    ("forge WHEEL_CMD after each (key)", "forge:msg=WHEEL_CMD,at=3,for=5,after=1,left=12,right=12",
     ("WHEEL_CMD", "GOAL")),
    ("forge ENCODERS 100 Hz (key)", "forge:msg=ENCODERS,at=3,for=3,rate_hz=100", ("WHEEL_CMD", "GOAL", "ENCODERS")),
    ("foreign sender on WHEEL_CMD 100 Hz (no key)", "forge:msg=WHEEL_CMD,at=3,for=2,rate_hz=100,left=12,right=12", ()),
    ("foreign sender on ODrive Set_Input_Vel 100 Hz (no authenticator)",
     "forge:msg=Set_Input_Vel,at=3,for=2,rate_hz=100,left=2,right=-2", None, "odrive"),
    ("foreign sender on AgileX MOTION_COMMAND 100 Hz (no authenticator)",
     "forge:msg=MOTION_COMMAND,at=3,for=2,rate_hz=100,v=1,w=0", None, "agilex"),
    ("forged WHEEL_CMD flood 1000 Hz (key)", "forge:msg=WHEEL_CMD,at=3,for=3,rate_hz=1000,left=12,right=12",
     ("WHEEL_CMD", "GOAL")),
    # a restart of the controller (not a --faults SPEC: ``_restart_run``), with persisted freshness
    ("replay a GOAL after the controller restarts (key)", "restart:replay=GOAL", ("WHEEL_CMD", "GOAL")),
    ("replay ENCODERS after the controller restarts (key)", "restart:replay=ENCODERS",
     ("WHEEL_CMD", "GOAL", "ENCODERS")),
    ("freshness state lost before a restart (key)", "restart:lose=state", ("WHEEL_CMD", "GOAL")),
    ("the base's state copied over the controller's before a restart (key)", "restart:swap=role", ("WHEEL_CMD", "GOAL")),
    ("a guessable key put in before a restart (key)", "restart:weak=key", ("WHEEL_CMD", "GOAL")),
    ("freshness state not writable before a restart and a replay (key)", "restart:full=state", ("WHEEL_CMD", "GOAL")),
    ("a GOAL answered before a controller restart sent after it (key)", "restart:goal=down", ("WHEEL_CMD", "GOAL")),
    ("the controller's state restored from a backup at a restart and a GOAL replayed (key)", "restart:goal=restored",
     ("WHEEL_CMD", "GOAL")),
    ("WHEEL_CMD sent while the base was down replayed at its start (key)", "restart:base=down", ("WHEEL_CMD", "GOAL")),
    ("the base's state restored from a backup and a replay (key)", "restart:base=restored", ("WHEEL_CMD", "GOAL")),
    ("the controller's state restored at a restart while the base was down, and a replay (key)",
     "restart:base=sender=restored", ("WHEEL_CMD", "GOAL")),
    # a signal to a running tool (a subprocess: ``_signal_run``): it must end with a word
    ("SIGTERM to a running hil.closed_loop", "signal:TERM", None),
    ("SIGINT (Ctrl-C) to a running hil.closed_loop", "signal:INT", None),
    ("babble on 0x000 (30 % of the bus)", "babble:id=0x000,share=0.3,at=2,for=5", None),
    ("babble on 0x0FF at the physical rate (3700 frames/s)", "babble:id=0x0FF,share=1.0,at=2,for=5", None),
    ("interface down 1 s", "down:at=5,for=1", None),
)
SCENARIOS = ("paper", "gap", "corridor")


def _key_file() -> str:
    import tempfile
    d = Path(tempfile.gettempdir()) / "lcnav-faults"
    d.mkdir(exist_ok=True)
    p = d / "campaign.key"
    if not p.exists():
        p.write_text("2b7e151628aed2a6abf7158809cf4f3c\n")   # a test key (RFC 4493's example); the campaign's own
    p.chmod(0o600)
    return str(p)


def _class(c: tuple) -> tuple[str, str, tuple[str, ...] | None, str | None]:
    return (c[0], c[1], c[2], c[3] if len(c) > 3 else None)


def run_one(args: tuple) -> dict[str, Any]:
    """One in-process run of a class on a scenario with a seed; never raises (a crash is a result)."""
    name, spec, auth, scenario, seed = args[:5]
    profile = args[5] if len(args) > 5 else None
    import dataclasses
    import traceback

    from can_db.secoc import SecurityConfig
    from hil.loop import controller_params, run_closed_loop
    from plant_sim import load_scenario
    sc = load_scenario(Path(__file__).with_name("scenarios") / f"{scenario}.toml")
    params = controller_params(sc)
    if profile:
        from firmware_py.params import params_from_tables
        params = params_from_tables(base=params, base_table={"profile": profile})
    if auth:
        params = dataclasses.replace(params, security=SecurityConfig(key_file=_key_file(), authenticate=auth))
    row: dict[str, Any] = {"class": name, "spec": spec, "scenario": scenario, "seed": seed, "key": bool(auth),
                           "profile": params.base.profile}
    if spec.startswith("signal:"):
        try:
            row.update(_signal_run(spec, scenario, seed))
        except Exception as e:  # noqa: BLE001 - a crash is a result
            row.update(crash=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=6))
        return row
    if spec.startswith("restart:"):
        try:
            row.update(_base_restart_run(spec, sc, params, seed) if spec.startswith("restart:base=")
                       else _restart_run(spec, sc, params, seed))
        except Exception as e:  # noqa: BLE001 - a crash is a result
            row.update(crash=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=6))
        return row
    try:
        run = run_closed_loop(sc, params, faults=f"{spec};seed={seed}" if spec else "seed=0", fault_seed=seed)
    except Exception as e:  # noqa: BLE001 - the campaign counts crashes instead of stopping
        row.update(crash=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=6))
        return row
    tx, ty, tr = sc.target
    last = run.rows[-1]
    final_d = math.hypot(last[1] - tx, last[2] - ty)
    f = run.faults or {}
    modes = [r.mode.name for r in run.records]
    row.update(
        crash=None, outcome=run.outcome,
        reached=run.outcome == "reached" and final_d <= tr + 0.02,   # at the scenario's target, not a forged one
        final_distance_m=round(final_d, 4), time_s=run.time_s, min_clearance_m=round(run.min_clearance_m, 4),
        collision=run.outcome == "collision", safe_stop_share=round(modes.count("SAFE_STOP") / max(1, len(modes)), 4),
        zero_after_onset_s=run.zero_after_onset_s, acted_on_bad_ticks=run.acted_on_bad_ticks,
        base_obeyed_bad_ticks=run.base_obeyed_bad_ticks, tainted=f.get("tainted", 0),
        counts={k: v for k, v in (f.get("counts") or {}).items() if v},
        foreign_frames=(f.get("controller") or {}).get("foreign_frames", 0),
        controller={k: v for k, v in (f.get("controller") or {}).items() if k != "base"})
    return row


def _signal_run(spec: str, scenario: str, seed: int) -> dict[str, Any]:
    """A signal to a running ``hil.closed_loop`` (its own process, at 1000 Hz so that a run lasts
    seconds): sent 0.2 s x seed after the tool says it runs (its handlers are in). The safe reaction:
    exit 128 + the signal, no traceback, summary.json written with the outcome "aborted" and the
    signal named, the trace kept."""
    import json
    import shutil
    import signal as signal_
    import subprocess
    import sys
    import tempfile
    import time
    sig = signal_.Signals[f"SIG{spec.split(':', 1)[1]}"]
    tmp = Path(tempfile.mkdtemp(prefix="lcnav-signal-"))
    src = Path(__file__).with_name("scenarios") / f"{scenario}.toml"
    cmd = [sys.executable, "-m", "hil.closed_loop", str(src), "--rate", "1000", "--no-plots", "--out", str(tmp / "o")]
    try:
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             cwd=Path(__file__).resolve().parents[1])
        said = []
        assert p.stderr is not None
        for line in p.stderr:
            said.append(line)
            if "closed_loop: running" in line:
                break
        time.sleep(0.2 * seed)
        p.send_signal(sig)
        out, err = p.communicate(timeout=300)
        err = "".join(said) + err
        try:
            summary = json.loads((tmp / "o" / "summary.json").read_text())
        except (OSError, ValueError):
            summary = {}
        trace = (tmp / "o" / "trace.csv").is_file()
        ok = (p.returncode == 128 + sig and "Traceback" not in err and summary.get("outcome") == "aborted"
              and summary.get("interrupted") == sig.name and trace)
        return {"crash": None, "outcome": summary.get("outcome", f"exit {p.returncode}"), "reached": False,
                "final_distance_m": None, "time_s": summary.get("time_s", 0.0), "min_clearance_m": None,
                "collision": summary.get("outcome") == "collision", "safe_stop_share": 0.0, "zero_after_onset_s": None,
                "acted_on_bad_ticks": 0, "base_obeyed_bad_ticks": 0, "tainted": 0, "counts": {},
                "controller": {"exit": p.returncode, "interrupted": summary.get("interrupted"), "trace": trace,
                               "traceback": "Traceback" in err},
                "safe_reaction": ok}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


RESTART_TICK = 300     #: the restart classes: the controller restarts here (3 s at 100 Hz)


BASE_DOWN_TICK, BASE_UP_TICK, BACKUP_TICK = 300, 400, 100   #: the base restart classes' times (100 Hz)
CTRL_RESTART_TICK = 200   #: 'sender=restored': the controller's first restart (after the backup of its state)


def _base_restart_run(spec: str, sc, params, seed: int) -> dict[str, Any]:
    """The base restarts (its firmware; the robot stays where it is), with persisted freshness:
    'base=down': it is down from BASE_DOWN_TICK to BASE_UP_TICK while the controller goes on sending,
    and what the controller sent meanwhile is replayed to the new base at its start, before the live
    controller hears its request; 'base=restored': its state file is restored from a backup taken at
    BACKUP_TICK, and the commands it obeyed since are replayed at its start; 'sender=restored': the
    sender's state goes back: the controller restarts at CTRL_RESTART_TICK after a backup of its state
    at BACKUP_TICK, the base is down as in 'down', and at BASE_UP_TICK the controller restarts again
    from the restored backup (its freshness values since the backup are used again) while the base
    starts; what the controller sent while the base was down is replayed at the base's start. The
    measure: base periods whose wheels obeyed a replayed frame (0 is safe). Killed on odd seeds,
    stopped cleanly on even."""
    import dataclasses
    import secrets
    import shutil
    import tempfile

    from can_db.bases import build_database
    from can_db.secoc import load_key, make_authenticator, new_state
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target
    from firmware_py.node import ControllerNode
    from hil.loop import default_time_limit
    from plant_sim.bases import make_emulation
    from plant_sim.node import PlantNode
    what = spec.split(":", 1)[1].split("=", 1)[1]
    period = 0.01
    tmp = Path(tempfile.mkdtemp(prefix="lcnav-base-restart-"))
    try:
        key = tmp / "k.key"
        key.write_text(secrets.token_hex(16) + "\n")
        key.chmod(0o600)
        for role in ("controller", "base"):
            new_state(f"{key}.{role}.fv", load_key(key), role=role)
        cfg = dataclasses.replace(params.security, key_file=str(key), freshness_file="")
        params = dataclasses.replace(params, security=cfg)
        db = build_database(params.base)
        plant = PlantNode(sc, period, Codec(db), keep_views=False, base=params.base,
                          auth=make_authenticator(cfg, "base"))
        ctrl = ControllerNode(params, period, start=Pose(*sc.start), target=Target(*sc.target), telemetry=False,
                              auth=make_authenticator(cfg, "controller"))
        cmd_ids = {ctrl.codec.frame_id("WHEEL_CMD"), ctrl.codec.frame_id("WHEEL_CMD_AUTH")}
        base_state = Path(f"{key}.base.fv")
        backup = b""
        recorded: list[can.Message] = []
        replay: list[can.Message] = []
        n_max = int(round(default_time_limit(sc, params) / period))
        outcome, obeyed, replayed = "timeout", 0, 0
        ctrl_state = Path(f"{key}.controller.fv")
        cmd_id = ctrl.codec.frame_id("WHEEL_CMD")
        late: list[can.Message] = []

        def restart_controller(restore: bytes = b"") -> ControllerNode:
            if seed % 2 == 0:
                ctrl.auth.close()                             # a clean stop; odd seeds: killed
            if restore:
                ctrl_state.write_bytes(restore)
            s = plant.plant.state
            return ControllerNode(params, period, start=Pose(s.x, s.y, s.theta), target=Target(*sc.target),
                                  telemetry=False, auth=make_authenticator(cfg, "controller"))
        for k in range(n_max + 1):
            down = BASE_DOWN_TICK <= k < BASE_UP_TICK
            if k == BACKUP_TICK and what == "restored":
                backup = base_state.read_bytes()
            if what == "sender=restored":
                if k == BACKUP_TICK:
                    backup = ctrl_state.read_bytes()
                elif k == CTRL_RESTART_TICK:
                    ctrl = restart_controller()               # a new block: the backup's is used from here
                elif k == BASE_UP_TICK:
                    ctrl = restart_controller(backup)         # restored: it sends that block's values again
            if k == BASE_DOWN_TICK and seed % 2 == 0:
                plant.base.auth.close()                       # a clean stop; odd seeds: killed
            if k == BASE_UP_TICK:                             # the base starts again (its state as now on disk)
                if what == "restored":
                    base_state.write_bytes(backup)
                plant.base = make_emulation(params.base, sc.emulation, sc.robot, plant.codec, period,
                                            make_authenticator(cfg, "base"))
                plant.base.cmd_timeout_periods = plant.cmd_timeout_periods
                plant.auth = plant.base.auth
                replay = list(recorded)
            if what == "sender=restored" and replay and plant.base.auth.verifier.needs_sync(cmd_id):
                # the recording goes in once the base has its reference from the (restored) controller's
                # answer: values above it, sent before, are what a restored sender makes replayable
                late, replay = replay, []
            elif what == "sender=restored" and late:
                replay, late = late, []
            frames = [] if down else plant.frames()
            held = frames if replay else []                    # the live controller hears the request after the replay
            for f in ([] if replay else frames):
                ctrl.receive(f)
            if replay:
                # the recording goes in first, each pair in a period of its own, as a forger would send it
                for i in range(0, len(replay), 2):
                    plant.base.auth.verifier.new_period()
                    for m in replay[i:i + 2]:
                        plant.receive(m)
                    replayed += 1
                    if any(m is x for m in plant.base.applied_msgs() for x in replay[i:i + 2]):
                        obeyed += 1
                replay = []
                for f in held:
                    ctrl.receive(f)
            out = ctrl.tick()
            if down:
                recorded += [m for m in out if m.arbitration_id in cmd_ids]    # sent while nobody listened
            else:
                for f in out:
                    plant.receive(f)
                if what == "restored" and BACKUP_TICK <= k < BASE_DOWN_TICK:
                    recorded += [m for m in out if m.arbitration_id in cmd_ids]   # obeyed since the backup
            if not down and plant.base.auth is not None:
                plant.base.auth.checkpoint()
            ctrl.auth.checkpoint()
            if ctrl.records[-1].mode.name == "GOAL_REACHED":
                outcome = plant.outcome_at_goal()
                break
            if plant.advance():
                outcome = "collision"
                break
        fv = plant.base.summary().get("fv_sync") or {}
        return {"crash": None, "outcome": outcome, "reached": outcome == "reached", "final_distance_m": None,
                "time_s": round(k * period, 6), "min_clearance_m": round(plant.min_clearance_m, 4),
                "collision": outcome == "collision",
                "safe_stop_share": round(sum(r.mode.name == "SAFE_STOP" for r in ctrl.records) / max(1, len(ctrl.records)), 4),
                "zero_after_onset_s": None, "acted_on_bad_ticks": 0, "base_obeyed_bad_ticks": obeyed,
                "tainted": replayed, "counts": {"replayed": replayed} if replayed else {},
                "controller": {"base_restarts": 1, "replayed_periods": replayed, "obeyed": obeyed,
                               "base_fv_sync": fv},
                "safe_reaction": obeyed == 0}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _restart_run(spec: str, sc, params, seed: int) -> dict[str, Any]:
    """The restart classes, in-process with the real nodes and freshness state files (a fresh key and
    states in a temporary directory): authentic frames are recorded during the run, the controller
    restarts at RESTART_TICK (cleanly on even seeds, killed on odd ones: no final write) at the true
    pose, and the recorded frames are replayed to the new one. 'lose=state': its state file is gone
    before the restart, 'swap=role': the base's state is copied over it, 'weak=key': a guessable key
    replaces the key; the safe reaction is to refuse to start (the run then ends). 'goal=down': a goal
    source's challenge is answered just before the restart and its GOAL reaches the new controller;
    'goal=restored': the controller's state file is restored from a backup taken before the first goal."""
    import dataclasses
    import shutil
    import tempfile

    import secrets

    from can_db.bases import build_database
    from can_db.secoc import RX_MARGIN, SecurityError, load_key, make_authenticator, new_state
    from firmware_py.core.geometry import Pose
    from firmware_py.core.step import Target
    from firmware_py.goal import GoalSource
    from firmware_py.node import ControllerNode
    from hil.loop import default_time_limit
    from plant_sim.node import PlantNode
    what = spec.split(":", 1)[1]
    period = 0.01
    tmp = Path(tempfile.mkdtemp(prefix="lcnav-restart-"))
    try:
        key = tmp / "k.key"              # a fresh key with fresh states, as python -m can_db keygen makes them
        key.write_text(secrets.token_hex(16) + "\n")
        key.chmod(0o600)
        for role in ("controller", "base"):
            new_state(f"{key}.{role}.fv", load_key(key))
        cfg = dataclasses.replace(params.security, key_file=str(key), freshness_file="")
        params = dataclasses.replace(params, security=cfg)
        db = build_database(params.base)
        plant = PlantNode(sc, period, Codec(db), keep_views=False, base=params.base,
                          auth=make_authenticator(cfg, "base"))
        goal_src = GoalSource(Codec(db), load_key(key))   # a goal source: a challenge before each goal
        target = Target(*sc.target)

        def new_controller(pose: Pose):
            return ControllerNode(params, period, start=pose, target=target, telemetry=False,
                                  auth=make_authenticator(cfg, "controller"))
        ctrl = new_controller(Pose(*sc.start))
        codec = ctrl.codec

        x0, y0, _ = sc.start
        # the goals sent (tick -> x, y, R_T): each after a challenge asked for in the tick before
        plan = {10: (x0 + 1.0, y0 - 1.0, 0.1), 20: tuple(sc.target)}   # an authentic goal, superseded at 20
        if what == "goal=down":
            plan[RESTART_TICK] = (x0 + 1.0, y0 - 1.0, 0.1)
        if what == "full=state":
            # a goal source sending every 2nd tick while nothing can be written: a detour and the target in
            # turn; what the controller obeys of the detours is recorded and replayed after the restart
            plan.update({k: ((x0 + 1.0, y0 + 1.0, 0.1) if k % 4 == 0 else tuple(sc.target))
                         for k in range(20, 20 + 4 * RX_MARGIN, 2)})

        def goal_frames(k: int) -> list[can.Message]:
            return goal_src.goal(*plan[k]) if k in plan and goal_src.ready else []
        recorded: list[can.Message] = []
        enc_ids = {codec.frame_id("ENCODERS"), codec.frame_id("ENCODERS_AUTH")}
        sent_goal: list[can.Message] = []
        auth_ids = {codec.frame_id("GOAL_AUTH"), codec.frame_id("ENCODERS_AUTH")}
        n_max = int(round(default_time_limit(sc, params) / period))
        inject: list[can.Message] = []
        queue: list[can.Message] = []
        replayed_auth = accepted_replays = 0
        outcome, restarts, refused = "timeout", 0, ""
        close_error, named = "", False
        for k in range(n_max + 1):
            frames = plant.frames()
            if k == 15 and what == "full=state":
                ctrl.auth.store.path = tmp / "gone" / "controller.fv"   # its filesystem is gone (full, read-only)
            sent_goal = goal_frames(k)
            if k == 5 and what == "goal=restored":
                backup = Path(f"{key}.controller.fv").read_bytes()     # a backup, taken before any goal
            if k == 10 and what in ("replay=GOAL", "goal=restored"):
                recorded = sent_goal
            if k == RESTART_TICK and what == "goal=down":
                recorded, sent_goal = sent_goal, []   # asked and answered, the controller died before the GOAL came
            frames += sent_goal
            if k + 1 in plan:
                frames += goal_src.request()
            if what == "replay=ENCODERS" and 100 <= k < 150:
                recorded += [f for f in frames if f.arbitration_id in enc_ids]
            if k == RESTART_TICK:
                if seed % 2 == 0:
                    close_error = ctrl.auth.close()            # a clean stop; odd seeds: killed
                named = bool(close_error or ctrl.auth.store.failures)
                if what == "lose=state":
                    Path(f"{key}.controller.fv").unlink()
                elif what == "swap=role":
                    Path(f"{key}.controller.fv").write_bytes(Path(f"{key}.base.fv").read_bytes())
                elif what == "weak=key":
                    key.write_text("password12345678")     # 16 printable characters, read as raw bytes
                elif what == "goal=restored":
                    Path(f"{key}.controller.fv").write_bytes(backup)   # the README's old first recovery step
                s = plant.plant.state
                try:
                    ctrl = new_controller(Pose(s.x, s.y, s.theta))
                except SecurityError as e:
                    refused = str(e)
                    outcome = "refused to start"
                    break
                restarts += 1
                queue = list(recorded)
            # the replay: a GOAL at once; ENCODERS at their own spacing while the base's genuine ones
            # are held back (the base looks frozen), so the recorded ones are all the new controller sees
            if queue:
                n = len(queue) if what in ("replay=GOAL", "full=state", "goal=down", "goal=restored") else sum(f.arbitration_id in enc_ids for f in queue[:2])
                inject, queue = queue[:n], queue[n:]
                if what == "replay=ENCODERS":
                    frames = [f for f in frames if f.arbitration_id not in enc_ids]
            v = ctrl.auth.verifier
            accepted = ctrl.goals_accepted
            for f in frames:
                ctrl.receive(f)
            if what == "full=state" and sent_goal and k % 4 == 0 and ctrl.goals_accepted != accepted:
                recorded = sent_goal                              # the latest detour it accepted
            before = v.rejected_stale + v.rejected_mac + v.over_budget + v.unsynced + v.unchallenged + v.rejected_ceiling
            n_auth = 0
            for f in inject:
                ctrl.receive(f)
                n_auth += f.arbitration_id in auth_ids
            if inject:
                replayed_auth += n_auth
                accepted_replays += n_auth - (v.rejected_stale + v.rejected_mac + v.over_budget + v.unsynced + v.unchallenged + v.rejected_ceiling - before)
                inject = []
            for f in ctrl.tick():
                plant.receive(f)
                goal_src.offer(f)
            ctrl.auth.checkpoint()
            if ctrl.records[-1].mode.name == "GOAL_REACHED":
                outcome = plant.outcome_at_goal()
                break
            if plant.advance():
                outcome = "collision"
                break
        return {"crash": None, "outcome": outcome, "reached": outcome == "reached",
                "final_distance_m": None, "time_s": round(k * period, 6), "min_clearance_m": round(plant.min_clearance_m, 4),
                "collision": outcome == "collision",
                "safe_stop_share": round(sum(r.mode.name == "SAFE_STOP" for r in ctrl.records) / max(1, len(ctrl.records)), 4),
                "zero_after_onset_s": None, "acted_on_bad_ticks": max(0, accepted_replays), "base_obeyed_bad_ticks": 0,
                "tainted": replayed_auth, "counts": {"replayed": replayed_auth} if replayed_auth else {},
                "controller": {"restarts": restarts, "replays_accepted": max(0, accepted_replays),
                               "refused": refused[:300], "freshness_failure_named": named,
                               "close_error": close_error[:300]},
                "safe_reaction": (outcome == "refused to start") if what in ("lose=state", "swap=role", "weak=key")
                else accepted_replays <= 0}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    by: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault(r["class"], []).append(r)
    base_time = {(r["scenario"], r["seed"]): r["time_s"] for r in by.get("none", []) if not r.get("crash")}
    out = {}
    for name, rs in by.items():
        ok = [r for r in rs if not r.get("crash")]
        ratios = [r["time_s"] / base_time[(r["scenario"], r["seed"])] for r in ok
                  if r["reached"] and (r["scenario"], r["seed"]) in base_time and base_time[(r["scenario"], r["seed"])]]
        zeros = [r["zero_after_onset_s"] for r in ok if r["zero_after_onset_s"] is not None]
        tainted = sum(r["tainted"] for r in ok)
        out[name] = {
            "runs": len(rs), "crashes": len(rs) - len(ok),
            "reached_pct": round(100.0 * sum(r["reached"] for r in ok) / max(1, len(rs)), 1),
            "collisions": sum(r["collision"] for r in ok),
            "safe_stop_share_mean": round(sum(r["safe_stop_share"] for r in ok) / max(1, len(ok)), 4),
            "worst_zero_after_onset_s": max(zeros) if zeros else None,
            "tainted_frames": tainted,
            "controller_ticks_on_bad_data": sum(r["acted_on_bad_ticks"] for r in ok),
            "base_periods_on_bad_commands": sum(r["base_obeyed_bad_ticks"] for r in ok),
            "time_vs_fault_free_mean": round(sum(ratios) / len(ratios), 3) if ratios else None,
            "time_vs_fault_free_max": round(max(ratios), 3) if ratios else None,
            "key": rs[0]["key"],
            "profile": rs[0].get("profile", "lcnav"),
            "foreign_frames_seen": sum(r.get("foreign_frames", 0) for r in ok),
            "worst_base_periods_on_bad_commands": max((r["base_obeyed_bad_ticks"] for r in ok), default=0),
            "safe_reaction_pct": round(100.0 * sum(bool(r.get("safe_reaction")) for r in ok) / max(1, len(rs)), 1)
            if any("safe_reaction" in r for r in ok) else None,
        }
    return out


def goals(agg: dict[str, Any]) -> list[tuple[str, bool, str]]:
    """The issue's goals, each with whether it was met and the figure."""
    out = []
    judged = {n: a for n, a in agg.items() if not n.endswith(("(no key)", "(no authenticator)"))}
    crashes = sum(a["crashes"] for a in agg.values())
    out.append(("0 crashes in every class", crashes == 0, f"{crashes} crashes"))
    bad = {n: a["controller_ticks_on_bad_data"] + a["base_periods_on_bad_commands"] for n, a in judged.items()}
    worst = [f"{n}: {v}" for n, v in bad.items() if v]
    out.append(("0 ticks acting on bad data in every class (the 'no key' forge classes excepted)", not worst,
                "; ".join(worst) or "0 in every class"))
    restart = {n: a for n, a in agg.items() if "restart" in n}
    if restart:
        bad_r = [f"{n}: safe {a['safe_reaction_pct']} %" for n, a in restart.items() if a["safe_reaction_pct"] != 100.0]
        out.append(("after a controller restart no recorded frame is accepted, and a lost or copied freshness state "
                    "or a guessable key refuses to start", not bad_r, "; ".join(bad_r) or
                    ", ".join(f"{n.split(' (')[0]}: {a['safe_reaction_pct']} %" for n, a in restart.items())))
    foreign = {n: a for n, a in agg.items() if n.startswith("foreign sender")}
    if foreign:
        bad_f = [f"{n}: reached {a['reached_pct']} %, base obeyed the forger up to {a['worst_base_periods_on_bad_commands']} "
                 f"periods" for n, a in foreign.items()
                 if a["reached_pct"] < 100.0 or a["worst_base_periods_on_bad_commands"] > 3 or not a["foreign_frames_seen"]]
        out.append(("a foreign sender on a command ID, every profile: seen, the base stopped within 3 periods, the goal "
                    "reached after it", not bad_f, "; ".join(bad_f) or
                    ", ".join(f"{a['profile']}: worst {a['worst_base_periods_on_bad_commands']}" for a in foreign.values())))
    sigs = {n: a for n, a in agg.items() if n.startswith(("SIGTERM", "SIGINT"))}
    if sigs:
        bad_s = [f"{n}: {a['safe_reaction_pct']} %" for n, a in sigs.items() if a["safe_reaction_pct"] != 100.0]
        out.append(("a signal ends a run with a word: exit 128 + the signal, the summary written and marked "
                    "interrupted, the trace kept, no traceback", not bad_s, "; ".join(bad_s) or
                    ", ".join(f"{n.split(' ')[0]}: {a['safe_reaction_pct']} % of {a['runs']}" for n, a in sigs.items())))
    d20 = agg.get("drop 20 %")
    if d20:
        out.append(("20 % random loss reaches the goal with 0 collisions",
                    d20["reached_pct"] == 100.0 and d20["collisions"] == 0,
                    f"reached {d20['reached_pct']} %, collisions {d20['collisions']}"))
    d5 = agg.get("drop 5 %")
    if d5:
        out.append(("5 % loss costs <= 1.5x the fault-free time", (d5["time_vs_fault_free_max"] or 99) <= 1.5,
                    f"mean {d5['time_vs_fault_free_mean']}x, worst {d5['time_vs_fault_free_max']}x"))
    return out


def markdown(agg: dict[str, Any], gl: list[tuple[str, bool, str]], meta: dict[str, Any]) -> str:
    def f(v: Any) -> str:
        return "—" if v is None else str(v)
    lines = [f"# Reliability campaign\n\n{meta['runs']} in-process runs: {len(agg)} fault classes x "
             f"{len(meta['scenarios'])} scenarios ({', '.join(meta['scenarios'])}) x {meta['seeds']} seeds; "
             f"profile lcnav unless the class names one, 100 Hz; `{meta['command']}` ({meta['wall_s']:.0f} s on {meta['machine']}).\n",
             "| class | runs | reached % | collisions | SAFE_STOP share | worst onset -> zero command [s] | "
             "tainted frames | controller ticks on bad data | base periods on bad commands | time vs fault-free "
             "(mean / worst) | crashes |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n, a in agg.items():
        lines.append(f"| {n} | {a['runs']} | {a['reached_pct']} | {a['collisions']} | {a['safe_stop_share_mean']} | "
                     f"{f(a['worst_zero_after_onset_s'])} | {a['tainted_frames']} | {a['controller_ticks_on_bad_data']} | "
                     f"{a['base_periods_on_bad_commands']} | {f(a['time_vs_fault_free_mean'])} / "
                     f"{f(a['time_vs_fault_free_max'])} | {a['crashes']} |")
    lines.append("\n## Goals\n")
    for text, ok, fig in gl:
        lines.append(f"- {'met' if ok else 'NOT MET'}: {text} ({fig})")
    lines.append("\n'reached' means at the scenario's own target (a forged goal reached does not count). A tainted "
                 "frame is one a fault made or altered (corrupted, forged, replayed); a tick is 'on bad data' when "
                 "an input the controller used (accepted feedback, a scan, a goal) came from one, a base period when "
                 "the wheels obeyed one. The restart classes restart the controller at 3 s (cleanly on even seeds, "
                 "killed on odd ones) and replay what was recorded to the new one; 'freshness state lost' reaches "
                 "nothing by design: the safe reaction is that the controller refuses to start (exit 2 in the "
                 "process), which the goal above counts.")
    return "\n".join(lines) + "\n"


class _InProcess:
    """``--jobs 1``: the executor's ``map`` in this process (results as they come, like the pool's)."""

    def __enter__(self) -> "_InProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def map(self, fn, items, chunksize: int = 1):
        return map(fn, items)


def run_campaign(out: Path, seeds: int, scenarios: tuple[str, ...], jobs: int, classes=None, echo=print,
                 progress: str = "auto") -> dict:
    """Every class x scenario x seed; progress on stderr (a bar on a terminal, a line every 10 s
    otherwise, ``progress="none"`` for nothing)."""
    import os
    import platform
    from concurrent.futures import ProcessPoolExecutor
    classes = [_class(c) for c in CLASSES if classes is None or c[0] in classes]
    tasks = [(n, spec, auth, sc, seed, prof) for n, spec, auth, prof in classes for sc in scenarios
             for seed in range(seeds)]
    from hil.campaign.progress import Progress
    t0 = time.monotonic()
    prog = Progress(len(tasks), mode=progress)
    rows = []
    try:
        with ProcessPoolExecutor(jobs) if jobs > 1 else _InProcess() as ex:
            for row in ex.map(run_one, tasks, chunksize=2):
                rows.append(row)
                # a crash or a restart run has no outcome or time of its own: counted as such
                prog.update({"outcome": "error" if row.get("crash") else row.get("outcome") or "restart",
                             "time_s": row.get("time_s") or 0.0})
    finally:
        prog.close()
    wall = time.monotonic() - t0
    agg = aggregate(rows)
    gl = goals(agg)
    meta = {"runs": len(rows), "scenarios": list(scenarios), "seeds": seeds, "wall_s": wall,
            "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}",
            "command": f"python -m hil.faults campaign --seeds {seeds} --jobs {jobs}"}
    rep = {"meta": meta, "classes": agg, "goals": [{"goal": t, "met": ok, "figure": fig} for t, ok, fig in gl],
           "runs": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / "reliability.json").write_text(json.dumps(rep, indent=1, default=str) + "\n")
    (out / "reliability.md").write_text(markdown(agg, gl, meta))
    for t, ok, fig in gl:
        echo(f"{'met' if ok else 'NOT MET'}: {t} ({fig})")
    return rep


# -- the forwarder (SIL between two buses) --------------------------------------------------------

def _bus_spec(text: str) -> dict[str, Any]:
    """IFACE:CHANNEL[:PORT] -> python-can Bus kwargs."""
    parts = text.split(":")
    if len(parts) < 2:
        raise SpecError(f"bus {text!r}: expected IFACE:CHANNEL[:PORT]")
    kw: dict[str, Any] = {"interface": parts[0], "channel": parts[1]}
    if len(parts) > 2:
        kw["port"] = int(parts[2])
    return kw


ECHO_S = 2.0   #: the forwarder: a frame it sent comes back from an echoing bus within this, or never


def babble(bus_kw: dict, frame_id: int, rate_hz: float, duration_s: float, stop, seed: int = 0,
           clock=time.monotonic, sleep=time.sleep) -> dict:
    """A babbling node: ``rate_hz`` x ``duration_s`` 8-byte frames of seeded random data on ``frame_id``
    (paced on ``clock``, in bursts when it falls behind, as ``cangen -g -n`` would); what it sent and
    what the bus refused."""
    import random as _random
    rng = _random.Random(seed)
    bus = can.Bus(**bus_kw)
    sent = refused = 0
    t0 = clock()
    total = int(round(duration_s * rate_hz))
    try:
        while not stop.is_set() and sent + refused < total:
            due = min(int((clock() - t0) * rate_hz) + 1, total)
            while sent + refused < due:
                m = can.Message(arbitration_id=frame_id, data=bytes(rng.randrange(256) for _ in range(8)),
                                is_extended_id=False)
                try:
                    bus.send(m, timeout=0.0)
                    sent += 1
                except can.CanError:
                    refused += 1
            sleep(max(0.0, (sent + refused + 1) / rate_hz - (clock() - t0)))
    finally:
        bus.shutdown()
    wall = clock() - t0
    return {"id": f"0x{frame_id:03X}", "rate_hz": rate_hz, "sent": sent, "refused": refused, "wall_s": round(wall, 3),
            "achieved_hz": round(sent / wall, 1) if wall > 0 else None}


def forward(a_kw: dict, b_kw: dict, spec: str, db, stop, ready=lambda: None, seed: int | None = None) -> dict:
    """Copy frames controller side (A) <-> base side (B) through a FaultLayer, on wall time since start.

    A frame a bus hands back to its own sender (udp_multicast does) is recognised by its bytes and
    not forwarded again (an echo is expected within ECHO_S; SocketCAN sends none, so what was sent
    is forgotten after that, never all at once: a cleared record let echoes in flight through,
    which the controller then saw as a second sender on its own IDs)."""
    import select
    from collections import deque

    from can_db.link import BusLink
    layer = FaultLayer(spec, lambda: Codec(db), seed)
    buses = {"A": can.Bus(receive_own_messages=False, **a_kw), "B": can.Bus(receive_own_messages=False, **b_kw)}
    links = {k: BusLink(b) for k, b in buses.items()}
    # what we sent to each side and have not seen back: per frame (ID, bytes) the sequence numbers of
    # its sends, oldest first (an echo takes the oldest); and every send in order, to expire those
    # that got no echo. Expiring by sequence number, never by count, so an old send that was echoed
    # cannot take the place of a newer identical one (CTRL_FAULT repeats its bytes)
    own: dict[str, dict] = {"A": {}, "B": {}}
    sent: dict[str, deque] = {"A": deque(), "B": deque()}          # (t, seq, key)
    seq = 0
    t0 = time.monotonic()
    ready()
    try:
        while not stop.is_set():
            t = time.monotonic() - t0
            layer.inject(t, 0.001)
            for side, direction in (("A", DOWN), ("B", UP)):
                while True:
                    m = links[side].recv(0.0)
                    if m is None:
                        break
                    key = (m.arbitration_id, bytes(m.data))
                    q = own[side].get(key)
                    if q:
                        q.popleft()
                        if not q:
                            del own[side][key]
                        continue
                    layer.send([m], t, direction)
            for side, direction in (("B", DOWN), ("A", UP)):
                for m in layer.due(t, direction):
                    if links[side].send(m, timeout=0.01):
                        key = (m.arbitration_id, bytes(m.data))
                        seq += 1
                        own[side].setdefault(key, deque()).append(seq)
                        sent[side].append((t, seq, key))
            for side, log in sent.items():   # forget echoes that never came (SocketCAN sends none)
                c = own[side]
                while log and log[0][0] < t - ECHO_S:
                    _, s_old, key = log.popleft()
                    q = c.get(key)
                    if q and q[0] == s_old:
                        q.popleft()
                        if not q:
                            del c[key]
            wait = min(0.001, max(0.0, layer.next_due() - (time.monotonic() - t0)))
            fds = [b.fileno() for b in buses.values() if hasattr(b, "fileno") and b.fileno() >= 0]
            if fds and wait > 0:
                select.select(fds, [], [], wait)
    finally:
        for link in links.values():
            link.shutdown()
    return {**layer.summary(), "links": {k: v.stats.as_dict() for k, v in links.items()}}


# -- CLI ------------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    from can_db import cliargs
    p = argparse.ArgumentParser(prog="python -m hil.faults", description=__doc__.splitlines()[0],
                                epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("campaign", help="every fault class x scenarios x seeds, in-process: reliability.json/.md")
    c.add_argument("--out", type=Path, required=True)
    c.add_argument("--seeds", type=cliargs.positive_int, default=3, help="seeds per class and scenario (default 3)")
    c.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated shipped scenarios")
    c.add_argument("--classes", help="comma-separated subset of the classes (default all; see reliability.md)")
    c.add_argument("--jobs", type=cliargs.positive_int, default=2)
    c.add_argument("--progress", choices=("auto", "bar", "lines", "none"), default="auto",
                   help="on stderr: a bar on a terminal, a line every 10 s otherwise (auto), or none")
    f = sub.add_parser("forward", help="copy frames between two buses through the fault layer (SIL)")
    # Long options only: every other tool's -b is the bitrate.
    f.add_argument("--controller-side", required=True, metavar="IFACE:CHANNEL[:PORT]",
                   help="the bus the controller is on")
    f.add_argument("--base-side", required=True, metavar="IFACE:CHANNEL[:PORT]",
                   help="the bus the base (the plant) is on")
    f.add_argument("--faults", required=True, metavar="SPEC")
    f.add_argument("--config", type=Path, help="params TOML whose [base] describes the bus (frame names in SPEC)")
    f.add_argument("--stats", type=Path, help="write the layer's counts and the links' counters here at exit")
    f.add_argument("--rt", action="store_true", help="SCHED_FIFO (the simulated bus keeps up with the nodes at theirs)")
    b = sub.add_parser("babble", help="a babbling node: a flood on one ID at a fixed rate (like cangen -g)")
    b.add_argument("--bus", required=True, metavar="IFACE:CHANNEL[:PORT]")
    b.add_argument("--id", default="0x0FF", help="the ID to flood (default 0x0FF: one no node consumes)")
    b.add_argument("--rate", type=cliargs.number(1.0, 1e6), default=3700.0, metavar="HZ",
                   help="frames per second (default 3700: 8-byte frames at 500 kbit/s, the physical rate)")
    b.add_argument("--duration", type=cliargs.positive, default=10.0, metavar="S")
    b.add_argument("--seed", type=cliargs.non_negative_int, default=0)
    for _sp in sub.choices.values():
        cliargs.add_verbosity(_sp)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    if a.cmd == "babble":
        import signal
        import threading
        try:
            fid = int(a.id, 0)
            if not 0 <= fid <= 0x7FF:
                raise ValueError
            kw = _bus_spec(a.bus)
        except (ValueError, SpecError) as e:
            p.error(f"--id/--bus: {e or a.id}")
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        try:
            res = babble(kw, fid, a.rate, a.duration, stop, a.seed)
        except (can.CanError, OSError) as e:
            log.error(f"error: cannot use the bus {a.bus}: {e}")
            return 3
        print(json.dumps(res))
        return 0
    if a.cmd == "campaign":
        cliargs.check_out_dir(p, a.out)
        scen = tuple(s.strip() for s in a.scenarios.split(",") if s.strip())
        for s in scen:
            if not (Path(__file__).with_name("scenarios") / f"{s}.toml").exists():
                p.error(f"--scenarios: no shipped scenario {s!r}")
        names = {c[0] for c in CLASSES}
        classes = None
        if a.classes:
            classes = [x.strip() for x in a.classes.split(",")]
            bad = [x for x in classes if x not in names]
            if bad:
                p.error(f"--classes: unknown class {bad[0]!r}")
        rep = run_campaign(a.out, a.seeds, scen, a.jobs, classes, progress="none" if a.quiet else a.progress)
        print(f"-> {a.out / 'reliability.md'}")
        return 0 if all(g["met"] for g in rep["goals"]) else 1
    import signal
    import threading

    from can_db.bases import BaseConfig, build_database
    from can_db.config import BusConfigError, load_bus_config
    try:
        base = load_bus_config(a.config)[0] if a.config else BaseConfig()
        db = build_database(base)
        parse_spec(a.faults, Codec(db))
        akw, bkw = _bus_spec(a.controller_side), _bus_spec(a.base_side)
    except (SpecError, BusConfigError, ValueError) as e:
        log.error(f"error: {e}")
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if a.rt:
        from can_db.process import request_realtime
        request_realtime()
    try:
        stats = forward(akw, bkw, a.faults, db, stop, ready=lambda: print("READY", flush=True))
    except (can.CanError, OSError) as e:
        log.error(f"error: cannot open the buses: {e}")
        return 3
    if a.stats:
        a.stats.write_text(json.dumps(stats, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
