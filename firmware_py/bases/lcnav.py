"""The lcnav base protocol, controller side: ENCODERS in, WHEEL_CMD out, BASE_STATUS watched."""

from __future__ import annotations

import math
import os

import can

from can_db.bases.lcnav import (STATE_CMD_REJECTED, STATE_CMD_TIMEOUT, STATE_COLLISION, STATE_ENDED, STATE_LATCHED,
                                STATE_RUNNING, STATE_WATCHDOG, BaseStatus, Encoders, WheelCmd)
from can_db.codec import Auth, FvRequest, FvSync
from can_db.e2e import ACCEPTED, E2EStatus
from firmware_py.bases import (AXIS_BASE, SRC_BASE_ERROR, SRC_BASE_LOST, SRC_BASE_STOPPED,
                               SRC_WAITING, BaseAdapter, BaseFault, Feedback)
from firmware_py.fault_bits import FAULT_ENC_REJECTED, FAULT_LOST

#: periods between freshness synchronisation requests while unanswered
SYNC_EVERY = 10


def _nonce() -> int:
    """A request's nonce: unpredictable by design (os.urandom), the one random draw no seed sets."""
    return int.from_bytes(os.urandom(4), "big")


class LcnavAdapter(BaseAdapter):
    """ENCODERS (E2E-checked; authenticated when configured) are the feedback; BASE_STATUS, sent
    by the base's own loop, is its health: none for ``heartbeat_timeout_s`` means the base is gone."""

    profile = "lcnav"
    counter_bits = 24

    def __init__(self, cfg, robot, codec, period_s, auth=None):
        super().__init__(cfg, robot, codec, period_s)
        self.auth = auth          #: the node's Authenticator (signer + verifier), or None
        self.enc_id = codec.frame_id("ENCODERS")
        self.status_id = codec.frame_id("BASE_STATUS")
        self.enc_auth_id = codec.frame_id("ENCODERS_AUTH")
        self.auth_enc = auth is not None and "ENCODERS" in auth.frames
        self.sign_cmd = auth is not None and "WHEEL_CMD" in auth.frames
        self.cmd_fv_id = codec.frame_id("WHEEL_CMD_FV")
        self.enc_fv_id = codec.frame_id("ENCODERS_FV")
        ids = {self.enc_id, self.status_id} | ({self.enc_auth_id, self.enc_fv_id} if self.auth_enc else set()) \
            | ({codec.frame_id("WHEEL_CMD_FV_REQ")} if self.sign_cmd else set())
        self.listen_ids = frozenset(ids)
        if self.auth_enc:
            auth.verifier.sync.add(self.enc_id)   # no ENCODERS accepted before the base's answer
        self.nonce = _nonce                      #: where request nonces come from (tests set their own)
        self._reply_nonce: int | None = None     #: the base's open request for our WHEEL_CMD freshness
        self._sync_next_k = 0
        self.sync_requests = 0
        self.sync_replies = 0
        self.feedback_ids = frozenset({self.enc_auth_id if self.auth_enc else self.enc_id})
        self._pending_enc: dict[bytes, tuple[Encoders, can.Message]] = {}
        self._pending_k: dict[bytes, int] = {}
        self.unauthenticated = 0   #: ENCODERS whose authenticator never came
        self.status: BaseStatus | None = None
        self.status_k = -1
        self.timeout_ticks = max(1, math.ceil(cfg.heartbeat_timeout_s / period_s))
        self.stale_heartbeats = 0

    def receive(self, frame, msg, k):
        if isinstance(frame, FvRequest):
            if self.sign_cmd and frame.target == "WHEEL_CMD":
                self._reply_nonce = frame.nonce      # answered before the next command (one per tick)
            return 0
        if isinstance(frame, FvSync):
            if self.auth_enc and frame.target == "ENCODERS":
                self.auth.verifier.sync_answer(self.enc_id, self.enc_fv_id, frame.freshness, frame.mac)
            return 0
        if isinstance(frame, Encoders):
            if self.auth_enc:
                # CRC now; the counter once it is authentic (a forged frame must not take its value)
                if not self.codec.check_crc(msg):
                    self.rejected += 1
                    return FAULT_ENC_REJECTED
                self.auth.verifier.hold(self.enc_id, msg.data)
                self._pending_enc[bytes(msg.data)] = (frame, msg)
                self._pending_k[bytes(msg.data)] = k
                return 0
            st = self.codec.check(msg)
            if st not in ACCEPTED:
                self.rejected += 1
                return FAULT_ENC_REJECTED
            self._samples.append(Feedback(frame.ticks_left, frame.ticks_right, k, frame.counter, (msg,)))
            return FAULT_LOST if st is E2EStatus.OK_SOME_LOST else 0
        if isinstance(frame, Auth):
            payload = self.auth.verifier.verify(self.enc_id, frame.freshness, frame.mac)
            held = self._pending_enc.pop(payload, None) if payload is not None else None
            if payload is not None:
                self._pending_k.pop(payload, None)
            if len(self._pending_enc) > 8:
                self._pending_enc.clear()
            st = self.codec.check_counter(self.enc_id, payload) if held is not None else None
            if held is None or st not in ACCEPTED:
                self.rejected += 1
                return FAULT_ENC_REJECTED
            enc, enc_msg = held
            self._samples.append(Feedback(enc.ticks_left, enc.ticks_right, k, enc.counter, (enc_msg, msg)))
            return FAULT_LOST if st is E2EStatus.OK_SOME_LOST else 0
        if isinstance(frame, BaseStatus):
            if self.codec.check(msg) not in ACCEPTED:
                self.rejected += 1
                return FAULT_ENC_REJECTED   # a heartbeat that fails E2E is no heartbeat: the timeout judges
            if self.status is not None and ((frame.tick - self.status.tick) % (1 << 16)) >= (1 << 15):
                self.stale_heartbeats += 1   # its loop counter went backwards: an old frame, replayed
                return 0
            self.status, self.status_k = frame, k
        return 0

    def take_samples(self, k):
        for payload, k0 in list(self._pending_k.items()):   # no authenticator followed by the next tick
            if k0 < k:
                del self._pending_k[payload]
                if self._pending_enc.pop(payload, None) is not None:
                    self.unauthenticated += 1
                    self.rejected += 1
        return super().take_samples(k)

    def health(self, k):
        st = self.status
        if st is None:
            return BaseFault(SRC_WAITING, AXIS_BASE, text="no BASE_STATUS from the base yet")
        if k - self.status_k > self.timeout_ticks:
            return BaseFault(SRC_BASE_LOST, AXIS_BASE, state=st.state,
                             text=f"no BASE_STATUS for {(k - self.status_k) * self.period_s:.2f} s")
        if st.state == STATE_RUNNING:
            return None
        if st.state in (STATE_COLLISION, STATE_ENDED):
            return BaseFault(SRC_BASE_ERROR, AXIS_BASE, st.state, st.state,
                             "the base reports a collision" if st.state == STATE_COLLISION else "the base's run ended")
        why = {STATE_CMD_TIMEOUT: "no valid command", STATE_CMD_REJECTED: "rejected commands",
               STATE_WATCHDOG: "its watchdog fired",
               STATE_LATCHED: "latched: a second sender on WHEEL_CMD"}.get(st.state, f"state {st.state}")
        # the base stopped itself; it resumes on the next valid command, which this controller sends
        return BaseFault(SRC_BASE_STOPPED, AXIS_BASE, st.state, st.state, f"the base stopped: {why}", blocking=False)

    def command(self, left_rad_s, right_rad_s, k, seq):
        msg = self.codec.encode(WheelCmd(left_rad_s, right_rad_s, k & 0xFFFF, seq & 0x0F))
        out = []
        if self.sign_cmd and self._reply_nonce is not None:
            # before the command: the base then accepts this tick's command already
            fv, tag = self.auth.signer.sync_reply(self.cmd_fv_id, self._reply_nonce, msg.arbitration_id)
            out.append(self.codec.encode(FvSync("WHEEL_CMD", fv, tag)))
            self._reply_nonce = None
            self.sync_replies += 1
        if self.auth_enc and (self.auth.verifier.needs_sync(self.enc_id) or self.auth.verifier.stalled(self.enc_id)) \
                and k >= self._sync_next_k:
            nonce = self.nonce()
            self.auth.verifier.sync_request(self.enc_id, nonce)
            out.append(self.codec.encode(FvRequest("ENCODERS", nonce)))
            self._sync_next_k = k + SYNC_EVERY
            self.sync_requests += 1
        out.append(msg)
        if self.sign_cmd:
            fv, tag = self.auth.signer.sign(msg.arbitration_id, msg.data)
            out.append(self.codec.encode(Auth("WHEEL_CMD", fv, tag)))
        return out

    def stop_frames(self, k):
        return self.command(0.0, 0.0, k, 0)

    def summary(self):
        d = super().summary()
        d.update(heartbeat_state=None if self.status is None else self.status.state,
                 stale_heartbeats=self.stale_heartbeats)
        if self.auth is not None:
            v = self.auth.verifier
            d.update(fv_sync={"replies": self.sync_replies, "requests": self.sync_requests,
                              "synced": self.enc_id in v.synced if self.auth_enc else None,
                              "refused_before_sync": v.unsynced, "answers_rejected": v.sync_rejected})
        return d
