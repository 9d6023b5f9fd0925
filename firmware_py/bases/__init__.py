"""The controller's side of each base protocol: bring-up, wheel feedback in, wheel speeds out.

An adapter is the only part of the controller that knows the base's protocol. It turns the base's
feedback frames into cumulative wheel-encoder ticks (the core's odometry input, in the controller's
``robot.ticks_per_rev``), reports the base's health (ready, or a fault with the device's axis,
error and state), and turns each tick's wheel speeds into the base's command frames, bring-up
frames included. No clock and no bus here: ``receive`` takes decoded frames with the tick they
arrived at, ``command`` runs once per tick. The node (``firmware_py.node``) applies the checks that
are the same for every base: staleness, plausibility, SAFE_STOP.

- ``lcnav``: WHEEL_CMD / ENCODERS / BASE_STATUS (what the simulated base speaks);
- ``odrive``: two ODrive axes over CANSimple (``odrive.py``);
- ``agilex``: AgileX UGV protocol v2 (``agilex.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import can

from can_db.bases import BaseConfig
from can_db.codec import Codec, Frame

# CTRL_FAULT.Source
(SRC_NONE, SRC_BASE_LOST, SRC_AXIS_ERROR, SRC_AXIS_STATE, SRC_BASE_ERROR, SRC_MODE_REFUSED, SRC_BASE_STOPPED,
 SRC_FEEDBACK_IMPLAUSIBLE, SRC_AUTH_FAILED, SRC_GOAL_REJECTED, SRC_BUS_ERROR, SRC_WAITING, SRC_FEEDBACK_LOST,
 SRC_RANGES_LOST, SRC_OVERLOAD, SRC_FOREIGN_SENDER, SRC_BUS_OFF, SRC_BUS_PASSIVE, SRC_FRESHNESS) = range(19)
AXIS_LEFT, AXIS_RIGHT, AXIS_BASE, AXIS_NONE = 0, 1, 254, 255
SOURCE_NAMES = ("none", "base lost", "axis error", "axis not in closed loop", "base error", "command mode refused",
                "base stopped", "feedback implausible", "authentication failed", "goal rejected", "bus error",
                "waiting for the base", "feedback lost", "range scans lost", "overload", "foreign sender", "bus off",
                "bus error-passive", "freshness state not written")


@dataclass(frozen=True)
class Feedback:
    """One wheel-feedback sample: cumulative ticks of each wheel (modulo 2**counter_bits)."""

    ticks_left: int
    ticks_right: int
    k: int        #: controller tick at which it arrived
    seq: int = 0  #: the sample's own counter mod 16 (lcnav: the ENCODERS E2E counter), named in commands
    #: the frames it was made from (the node's audit mode); not part of its value
    sources: tuple = field(default=(), compare=False, repr=False)


@dataclass(frozen=True)
class BaseFault:
    """What is wrong with the base, in CTRL_FAULT's terms. ``blocking``: the robot must not drive."""

    source: int
    axis: int = AXIS_NONE
    code: int = 0
    state: int = 255
    text: str = ""
    blocking: bool = True


class BaseAdapter:
    """The interface every protocol implements (see the module docstring)."""

    profile = ""
    counter_bits = 32               #: width of the tick counters this adapter produces
    feedback_period_s: float | None = None   #: the base's feedback cycle; None: one per control tick

    def __init__(self, cfg: BaseConfig, robot, codec: Codec, period_s: float):
        self.cfg, self.robot, self.codec, self.period_s = cfg, robot, codec, period_s
        self.listen_ids: frozenset[int] = frozenset()
        self.feedback_ids: frozenset[int] = frozenset()   #: frames whose arrival completes a feedback sample
        self.malformed = 0
        self.rejected = 0                                   #: feedback frames rejected (E2E, authenticator)
        self._samples: list[Feedback] = []

    def receive(self, frame: Frame, msg: can.Message, k: int) -> int:
        """A decoded frame of one of ``listen_ids`` arrived at tick k; returns fault bits to raise."""
        raise NotImplementedError

    def take_samples(self, k: int) -> list[Feedback]:
        """The feedback samples completed since the last call (tick k), oldest first."""
        s, self._samples = self._samples, []
        return s

    def feedback_axis(self, k: int) -> int:
        """The axis whose feedback is the oldest (CTRL_FAULT's axis when the feedback goes stale)."""
        return AXIS_BASE

    def has_samples(self) -> bool:
        """A feedback sample completed since the last ``take_samples`` (the feedback trigger's test)."""
        return bool(self._samples)

    def health(self, k: int) -> BaseFault | None:
        """None when the base is ready to drive; else the fault (the most important one)."""
        raise NotImplementedError

    def command(self, left_rad_s: float, right_rad_s: float, k: int, seq: int) -> list[can.Message]:
        """This tick's frames for the base: the wheel speeds (zero in SAFE_STOP) and any bring-up frames."""
        raise NotImplementedError

    def stop_frames(self, k: int) -> list[can.Message]:
        """What to send on exit: zero speed, then whatever leaves the base safe (ODrive: IDLE)."""
        raise NotImplementedError

    def lockout_frames(self, k: int) -> list[can.Message]:
        """While another node sends on the controller's command IDs: the base's own stop, the strongest
        its protocol has (one a forger's speed frames alone cannot undo where the protocol allows it:
        ODrive IDLE, AgileX standby); the bring-up after it is the adapter's usual one."""
        return self.stop_frames(k)

    def summary(self) -> dict:
        return {"profile": self.profile, "malformed": self.malformed, "rejected": self.rejected}


def make_adapter(cfg: BaseConfig, robot, codec: Codec, period_s: float, auth=None) -> BaseAdapter:
    """The adapter for ``cfg.profile`` (``auth``: the node's authenticator, lcnav only)."""
    if cfg.profile == "odrive":
        from firmware_py.bases.odrive import ODriveAdapter
        return ODriveAdapter(cfg, robot, codec, period_s)
    if cfg.profile == "agilex":
        from firmware_py.bases.agilex import AgilexAdapter
        return AgilexAdapter(cfg, robot, codec, period_s)
    from firmware_py.bases.lcnav import LcnavAdapter
    return LcnavAdapter(cfg, robot, codec, period_s, auth)


__all__ = ["BaseAdapter", "BaseFault", "Feedback", "make_adapter", "SOURCE_NAMES"]
