"""The simulated base that speaks lcnav's own protocol (WHEEL_CMD / ENCODERS / BASE_STATUS).

It applies WHEEL_CMD frames that pass their E2E check (and their authenticator, with a key), stops
the wheels when no valid command came for ``cmd_timeout_periods`` periods and after
``reject_limit`` rejected ones in a row (a forged or broken sender must not keep it driving on the
last good command), publishes ENCODERS every period and BASE_STATUS every 100 ms with its loop
counter, so a frozen base loop shows as a heartbeat that stops.

One sender only (without a key): a second node on WHEEL_CMD shows as two interleaved E2E counter
streams: frames whose counter is *behind* the last accepted one (8-15 steps ahead mod 16, which one
sender's lost frames cannot make unless 8 or more are lost in a row, a command timeout anyway;
a duplicate is 0 steps), ``SECOND_SENDER_ERRORS`` of them within ``SECOND_SENDER_WINDOW`` periods;
or the controller says so (CTRL_FAULT source 15, foreign sender). Either latches
the base: the wheels stop and no command is obeyed (BASE_STATUS state 6, LATCHED) until one
in-sequence stream alone has come for ``UNLATCH_S`` with no sequence error and no foreign-sender
report: the controller's own bring-up after its lockout. ODrive and AgileX cannot do this; this
base is ours.
"""

from __future__ import annotations

import math
import os

from can_db.bases.lcnav import (STATE_CMD_REJECTED, STATE_CMD_TIMEOUT, STATE_ENDED, STATE_LATCHED, STATE_RUNNING,
                                STATE_WATCHDOG, BaseStatus, Encoders, WheelCmd)
from can_db.codec import Auth, CtrlFault, FvRequest, FvSync
from can_db.e2e import ACCEPTED
from plant_sim.bases import BaseEmulation, Cycle


#: a second sender: this many frames with a good CRC and a counter behind the last accepted one ...
SECOND_SENDER_ERRORS = 2
#: ... within this many periods of an accepted frame
SECOND_SENDER_WINDOW = 10
#: a latched base resumes after one sender's in-sequence stream alone for this long (s)
UNLATCH_S = 1.0
#: CTRL_FAULT.Source: another node sends on the controller's command IDs
SRC_FOREIGN_SENDER = 15
#: periods between freshness synchronisation requests while unanswered (with a key)
SYNC_EVERY = 10


class LcnavEmulation(BaseEmulation):
    profile = "lcnav"

    def __init__(self, cfg, emu, robot, codec, period_s, auth=None, cmd_timeout_periods: int = 3):
        super().__init__(cfg, emu, robot, codec, period_s)
        self.auth = auth
        self.verify_cmd = auth is not None and "WHEEL_CMD" in auth.frames
        self.sign_enc = auth is not None and "ENCODERS" in auth.frames
        self.cmd_id = codec.frame_id("WHEEL_CMD")
        self.enc_id = codec.frame_id("ENCODERS")
        self.fault_id = codec.frame_id("CTRL_FAULT")
        self.cmd_fv_id = codec.frame_id("WHEEL_CMD_FV")
        self.enc_fv_id = codec.frame_id("ENCODERS_FV")
        self.listen_ids = frozenset({self.cmd_id, self.fault_id}
                                    | ({codec.frame_id("WHEEL_CMD_AUTH"), self.cmd_fv_id} if self.verify_cmd else set())
                                    | ({codec.frame_id("ENCODERS_FV_REQ")} if self.sign_enc else set()))
        if self.verify_cmd:
            auth.verifier.sync.add(self.cmd_id)   # no WHEEL_CMD obeyed before the controller's answer
        #: where request nonces come from: unpredictable by design (os.urandom), the one draw no seed sets
        self.nonce = lambda: int.from_bytes(os.urandom(4), "big")
        self._reply_nonce: int | None = None
        self._sync_next_k = 0
        self.sync_requests = 0
        self.sync_replies = 0
        self.latched = False
        self.latches = 0           #: times a second sender latched the base
        self.latched_ignored = 0   #: valid-looking WHEEL_CMD frames not obeyed while latched
        self.latched_ticks = 0
        self._latch_k = -1
        self._seq_err_ks: list[int] = []     #: periods of recent sequence errors
        self._accept_k = -(1 << 30)         #: the last period a WHEEL_CMD was accepted
        self._accept_counter: int | None = None   #: and its E2E counter
        self._foreign_k = -(1 << 30)        #: the last period the controller reported a foreign sender
        self.cmd_timeout_periods = cmd_timeout_periods
        self.cmd: tuple[float, float] | None = None
        self.cmd_k = -1            #: plant tick of the last valid command
        self.cmd_tick16 = -1       #: the Tick field of the last valid WHEEL_CMD
        self.reject_run = 0        #: rejected WHEEL_CMD frames in a row
        self.rejected_stops = 0
        self.unauthenticated = 0   #: WHEEL_CMD frames whose authenticator never came
        self.state = STATE_RUNNING
        self.watchdog_trips = 0
        self._timed_out = False
        self._pending: dict[bytes, tuple[WheelCmd, object]] = {}
        self.cmd_msg = None        #: the frame the wheels obey (audit)
        self._pending_k: dict[bytes, int] = {}
        hb_ms = codec.message("BASE_STATUS").cycle_time or 100
        self.hb = Cycle(hb_ms / 1000.0, emu.clock_offset_s)
        self.loop_tick = 0

    def _k(self, t: float) -> int:
        return round(t / self.period_s)

    # -- commands -------------------------------------------------------------------------------
    def _reject(self, counts_to_stop: bool = True) -> None:
        """A rejected WHEEL_CMD. With a key, a frame no authenticator verified is only counted
        (``counts_to_stop=False``): anyone can send those, so letting them stop the base would hand a
        forger a stop button (a 1000 Hz flood stopped it again and again); the command timeout still
        stops it when no authentic command comes."""
        self.rejected += 1
        if not counts_to_stop:
            return
        self.reject_run += 1
        if self.reject_run >= self.emu.reject_limit and self.cmd is not None:
            self.cmd = None          # stop following: the wheels stop at the next period
            self.rejected_stops += 1
            self.state = STATE_CMD_REJECTED

    def _apply(self, f: WheelCmd, t: float, msg=None) -> None:
        self.cmd, self.cmd_k, self.cmd_tick16 = (f.left_rad_s, f.right_rad_s), self._k(t), f.tick
        self.cmd_msg = msg
        self.reject_run = 0

    def applied_msgs(self):
        return [self.cmd_msg] if self.cmd is not None and self.cmd_msg is not None else []

    def _latch(self, k: int) -> None:
        if not self.latched:
            self.latched = True
            self.latches += 1
        self._latch_k = k
        self.cmd = None              # the wheels stop at the next period
        self.state = STATE_LATCHED

    def _second_sender(self, k: int, msg) -> bool:
        """A frame out of sequence now: is its counter behind the last accepted one (a second stream)?
        With enough of them in the window near an accepted frame: two senders."""
        if self._accept_counter is None or len(msg.data) < 2:
            return False
        if not 8 <= ((msg.data[1] & 0x0F) - self._accept_counter) % 16 <= 15:
            return False
        self._seq_err_ks = [x for x in self._seq_err_ks if k - x <= SECOND_SENDER_WINDOW] + [k]
        return len(self._seq_err_ks) >= SECOND_SENDER_ERRORS and k - self._accept_k <= SECOND_SENDER_WINDOW

    def _may_unlatch(self, k: int) -> bool:
        quiet = max(self._latch_k, self._foreign_k, self._seq_err_ks[-1] if self._seq_err_ks else -1)
        return (k - quiet) * self.period_s >= UNLATCH_S - 1e-9

    def receive(self, frame, msg, t):
        if isinstance(frame, FvSync):
            if self.verify_cmd and frame.target == "WHEEL_CMD":
                self.auth.verifier.sync_answer(self.cmd_id, self.cmd_fv_id, frame.freshness, frame.mac)
            return
        if isinstance(frame, FvRequest):
            if self.sign_enc and frame.target == "ENCODERS":
                self._reply_nonce = frame.nonce      # answered in the next period, before its ENCODERS
            return
        if isinstance(frame, CtrlFault):
            # the controller's own report of a second sender (without a key: with one, the forged
            # commands fail their authenticator here anyway)
            if frame.source == SRC_FOREIGN_SENDER and not self.verify_cmd:
                self._foreign_k = self._k(t)
                self._latch(self._k(t))
            return
        if isinstance(frame, WheelCmd):
            if self.verify_cmd:
                # CRC now; the counter once it is authentic (a forged frame must not take its value)
                if not self.codec.check_crc(msg):
                    self._reject()
                    return
                self.auth.verifier.hold(self.cmd_id, msg.data)
                self._pending[bytes(msg.data)] = (frame, msg)
                self._pending_k[bytes(msg.data)] = self._k(t)
                if len(self._pending) > 8:
                    self._pending.pop(next(iter(self._pending)))
            elif self.codec.check(msg) not in ACCEPTED:
                k = self._k(t)
                if self.codec.check_crc(msg) and self._second_sender(k, msg):
                    self._latch(k)
                self._reject()
            elif self.latched:
                k = self._k(t)
                self._accept_k, self._accept_counter = k, msg.data[1] & 0x0F
                if self._may_unlatch(k):
                    self.latched = False
                    self._apply(frame, t, msg)
                else:
                    self.latched_ignored += 1
            else:
                self._accept_k, self._accept_counter = self._k(t), msg.data[1] & 0x0F
                self._apply(frame, t, msg)
        elif isinstance(frame, Auth) and self.verify_cmd:
            payload = self.auth.verifier.verify(self.cmd_id, frame.freshness, frame.mac)
            held = self._pending.pop(payload, None) if payload is not None else None
            if payload is not None:
                self._pending_k.pop(payload, None)
            if held is None:
                self._reject(counts_to_stop=False)      # not authentic: anyone's
            elif self.codec.check_counter(self.cmd_id, payload) not in ACCEPTED:
                self._reject()                          # authentic, but a repeated or skipped counter
            else:
                self._apply(held[0], t, held[1])

    def reply_seen(self, k: int) -> bool:
        return self.cmd_tick16 == (k & 0xFFFF) and self.cmd_k == self.loop_tick

    def watchdog(self) -> None:
        """The base's watchdog fired (its loop stalled): stop following the last command."""
        self.cmd = None
        self.state = STATE_WATCHDOG
        self.watchdog_trips += 1

    # -- physics --------------------------------------------------------------------------------
    def setpoints(self, t):
        k = self._k(t)
        self.loop_tick = k
        for payload, k0 in list(self._pending_k.items()):   # no authenticator followed: unauthenticated
            if k0 < k:
                del self._pending_k[payload]
                if self._pending.pop(payload, None) is not None:
                    self.unauthenticated += 1
                    self._reject(counts_to_stop=False)
        if self.latched:
            self.state = STATE_LATCHED
            self.latched_ticks += 1
            return 0.0, 0.0
        if self.cmd is None or k - self.cmd_k > self.cmd_timeout_periods:
            if not self._timed_out and self.cmd is not None:
                self.cmd_timeouts += 1
            self._timed_out = self.cmd is not None or self._timed_out
            if self.cmd is not None:
                self.state = STATE_CMD_TIMEOUT
            return 0.0, 0.0
        self._timed_out = False
        self.state = STATE_RUNNING
        l, r = self.cmd
        if self.emu.wheel_backwards == "left":
            l = -l
        elif self.emu.wheel_backwards == "right":
            r = -r
        return l, r

    # -- out ------------------------------------------------------------------------------------
    def heartbeat(self, t: float, state: int | None = None):
        return self.codec.encode(BaseStatus(self.state if state is None else state, min(self.cmd_timeouts, 65535),
                                            min(self.rejected, 65535), self._k(t) & 0xFFFF))

    def publish(self, t, wheel_angles_rad, wheel_speeds_rad_s):
        self.loop_tick = self._k(t)
        if self.auth is not None:
            self.auth.verifier.new_period()
        out = []
        k = self._k(t)
        if self.verify_cmd and (self.auth.verifier.needs_sync(self.cmd_id) or self.auth.verifier.stalled(self.cmd_id)) \
                and k >= self._sync_next_k:
            nonce = self.nonce()
            self.auth.verifier.sync_request(self.cmd_id, nonce)
            out.append(self.codec.encode(FvRequest("WHEEL_CMD", nonce)))
            self._sync_next_k = k + SYNC_EVERY
            self.sync_requests += 1
        if self.sign_enc and self._reply_nonce is not None:
            fv, tag = self.auth.signer.sync_reply(self.enc_fv_id, self._reply_nonce, self.enc_id)
            out.append(self.codec.encode(FvSync("ENCODERS", fv, tag)))
            self._reply_nonce = None
            self.sync_replies += 1
        if self.emu.feedback_lost_at_s < 0 or t < self.emu.feedback_lost_at_s - 1e-9:
            p = self.robot
            kk = p.ticks_per_rev / (2.0 * math.pi)
            el = (math.floor(wheel_angles_rad[0] * kk) + p.encoder_offset_ticks) % (1 << 32)
            er = (math.floor(wheel_angles_rad[1] * kk) + p.encoder_offset_ticks) % (1 << 32)
            m = self.codec.encode(Encoders(el, er), strict=False)   # counters are masked to 24 bits
            out.append(m)
            if self.sign_enc:
                fv, tag = self.auth.signer.sign(m.arbitration_id, m.data)
                out.append(self.codec.encode(Auth("ENCODERS", fv, tag)))
        if self.hb.due(t) and (self.emu.heartbeat_lost_at_s < 0 or t < self.emu.heartbeat_lost_at_s - 1e-9):
            out.append(self.heartbeat(t))
        return out

    def end(self, t):
        return [self.heartbeat(t, STATE_ENDED)]

    def state_name(self):
        return ("running", "command timeout", "collision", "ended", "stopped: rejected commands",
                "stopped: watchdog", "latched: a second sender")[self.state]

    def summary(self):
        d = super().summary()
        d.update(rejected_stops=self.rejected_stops, watchdog_trips=self.watchdog_trips,
                 second_sender_latches=self.latches, latched_ignored=self.latched_ignored,
                 latched_s=round(self.latched_ticks * self.period_s, 6),
                 unauthenticated=self.unauthenticated,
                 auth_rejected=(self.auth.verifier.rejected_mac + self.auth.verifier.rejected_stale)
                 if self.verify_cmd else None,
                 # a flood of forged commands: frames that never got an authenticator, and
                 # authenticators not checked because the period's MAC budget was spent
                 auth_unpaired=self.auth.verifier.unpaired if self.verify_cmd else None,
                 auth_over_budget=self.auth.verifier.over_budget if self.verify_cmd else None)
        if self.auth is not None:
            v = self.auth.verifier
            d.update(fv_sync={"requests": self.sync_requests, "replies": self.sync_replies,
                              "synced": self.cmd_id in v.synced if self.verify_cmd else None,
                              "refused_before_sync": v.unsynced, "answers_rejected": v.sync_rejected})
        return d
