"""Send a goal to a running controller: GOAL (x_T, y_T, R_T) on its bus, with the challenge when keyed.

With a key (``[security] key_file`` in ``--config``, GOAL authenticated: the default), the running
controller accepts a GOAL only under a challenge it drew (docs/safety.md, "Goals: a challenge per
goal"): this tool sends ``GOAL_CHALLENGE_REQ`` with a fresh nonce, checks the controller's
``GOAL_CHALLENGE`` answer with it, sends ``GOAL`` + ``GOAL_AUTH`` signed under the challenge,
and then watches ``CTRL_FAULT`` for ``--wait`` seconds: a rejection is exit 1 with its reason. It
keeps no state of its own (no freshness file): a recorded GOAL names a challenge that is not open.
Exit codes: 0 sent and not rejected, 1 no answer to the challenge or the goal rejected, 2 bad
input (value, config, key), 3 no bus.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

import can
from cantools.database.errors import EncodeError
from can.cli import add_bus_arguments, create_bus_from_namespace

from can_db import cliargs
from can_db.bases import build_database
from can_db.codec import Auth, Challenge, ChallengeRequest, Codec, CtrlFault, FrameError, Goal
from can_db.secoc import ChallengeSigner, SecurityError, load_key
from firmware_py.bases import SRC_GOAL_REJECTED
from firmware_py.params import ConfigError, Params, load_params

log = logging.getLogger("lcnav.goal")

#: CTRL_FAULT.Code of a rejected goal (firmware_py.node's GOAL_* codes), as a person reads it
REJECTED = {0: "failed its E2E check", 1: "not finite", 2: "R_T outside runtime.goal_radius_range_m",
            3: "outside runtime.goal_workspace_m", 4: "farther than runtime.goal_max_distance_m",
            5: "not authentic (bad MAC, or no open challenge)"}


def _nonce() -> int:
    """The challenge's nonce: unpredictable by design (os.urandom), the one random draw no seed sets."""
    return int.from_bytes(os.urandom(4), "big")


class GoalSource:
    """The frames of a goal source, without I/O: ``request()`` (keyed: the challenge request), feed
    it what the bus says with ``offer(msg)`` until ``ready``, then ``goal(x, y, r)``. Unkeyed:
    ``ready`` at once and GOAL alone. The in-process campaigns and tests use it as the CLI does."""

    def __init__(self, codec: Codec, key: bytes | None, nonce=_nonce):
        self.codec = codec
        self.nonce = nonce
        self.signer = ChallengeSigner(key, codec.frame_id("GOAL_CHALLENGE")) if key is not None else None
        self._fv_id = codec.frame_id("GOAL_CHALLENGE")

    @property
    def ready(self) -> bool:
        return self.signer is None or self.signer.challenge is not None

    def request(self) -> list[can.Message]:
        """The challenge request (none without a key); a new one abandons the last."""
        if self.signer is None:
            return []
        return [self.codec.encode(ChallengeRequest("GOAL", self.signer.request(self.nonce())))]

    def offer(self, msg: can.Message) -> bool:
        """A frame from the bus: True when it is the answer to the open request (and it verified)."""
        if self.signer is None or msg.arbitration_id != self._fv_id or msg.is_extended_id:
            return False
        try:
            fr = self.codec.decode(msg)
        except FrameError:
            return False
        return isinstance(fr, Challenge) and self.signer.answer(fr.challenge, fr.mac)

    def goal(self, x_m: float, y_m: float, radius_m: float) -> list[can.Message]:
        """GOAL (+ GOAL_AUTH under the answered challenge, which it uses up)."""
        g = self.codec.encode(Goal(x_m, y_m, radius_m))
        if self.signer is None:
            return [g]
        fv, tag = self.signer.sign(g.arbitration_id, g.data)
        return [g, self.codec.encode(Auth("GOAL", fv, tag))]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m firmware_py.goal", description=__doc__.splitlines()[0],
                                epilog="Bus options not given on the command line come from python-can's "
                                       "configuration (~/.canrc, can.ini, CAN_INTERFACE / CAN_CHANNEL).")
    add_bus_arguments(p)
    p.add_argument("x", type=cliargs.finite, metavar="X", help="target x_T (m)")
    p.add_argument("y", type=cliargs.finite, metavar="Y", help="target y_T (m)")
    p.add_argument("r", type=cliargs.finite, metavar="R", help="target radius R_T (m)")
    p.add_argument("--config", type=Path, help="the controller's params TOML (its [security] and [base])")
    p.add_argument("--timeout", type=cliargs.positive, default=0.5, metavar="S",
                   help="wait this long for the controller's answer to each challenge request (default 0.5)")
    p.add_argument("--tries", type=cliargs.positive_int, default=3, help="challenge requests before giving up (default 3)")
    p.add_argument("--wait", type=cliargs.non_negative, default=0.5, metavar="S",
                   help="then watch CTRL_FAULT this long for a rejection (default 0.5; 0: do not watch)")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    a.goal = (a.x, a.y, a.r)
    try:
        params = load_params(a.config) if a.config else Params().check()
        sec = params.security
        key = load_key(sec.key_file) if sec.key_file and "GOAL" in sec.authenticate else None
    except (ConfigError, SecurityError) as e:
        log.error(f"error: {e}")
        return 2
    db = build_database(params.base)
    codec = Codec(db)
    src = GoalSource(codec, key)
    try:
        Codec(db).encode(Goal(*a.goal))      # range-checked before the bus (a codec of its own: no counter used)
    except (ValueError, FrameError, EncodeError) as e:
        log.error(f"error: goal {' '.join(f'{v:g}' for v in a.goal)}: {e}")
        return 2
    try:
        bus = create_bus_from_namespace(a, receive_own_messages=False)
    except (argparse.ArgumentError, can.CanError, OSError, ValueError) as e:
        log.error(f"error: cannot open the CAN bus: {e.__cause__ or e}")
        return 3
    fault_id = codec.frame_id("CTRL_FAULT")
    before: set[int] = set()   #: CTRL_FAULT counts of rejections reported before ours was sent (another goal's)

    def rejection(m: can.Message) -> CtrlFault | None:
        if m.arbitration_id != fault_id or m.is_extended_id:
            return None
        try:
            f = codec.decode(m)
        except FrameError:
            return None
        return f if isinstance(f, CtrlFault) and f.source == SRC_GOAL_REJECTED else None
    try:
        for _ in range(a.tries if key is not None else 0):
            for m in src.request():
                bus.send(m)
            end = time.monotonic() + a.timeout
            while not src.ready and (left := end - time.monotonic()) > 0:
                m = bus.recv(left)
                if m is not None and not src.offer(m) and (f := rejection(m)) is not None:
                    before.add(f.count)
            if src.ready:
                break
        if not src.ready:
            log.error(f"error: no answer to the goal challenge in {a.tries} x {a.timeout:g} s: is a keyed controller "
                      f"running on this bus with the same key?" +
                      (f" ({src.signer.answers_rejected} answers failed their MAC: another key?)"
                       if src.signer is not None and src.signer.answers_rejected else ""))
            return 1
        for m in src.goal(*a.goal):
            bus.send(m)
        end = time.monotonic() + a.wait
        while (left := end - time.monotonic()) > 0:
            m = bus.recv(left)
            f = rejection(m) if m is not None else None
            if f is not None and f.count not in before:
                log.error(f"error: the controller rejected the goal: {REJECTED.get(f.code, f'code {f.code}')}")
                return 1
    except can.CanError as e:
        log.error(f"error: the bus failed: {e}")
        return 3
    finally:
        bus.shutdown()
    print(f"goal ({a.goal[0]:g}, {a.goal[1]:g}, {a.goal[2]:g}) sent" + (" under the controller's challenge" if key else "")
          + (f"; no rejection within {a.wait:g} s" if a.wait else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
