"""The typed-frame data model shared by every protocol: a frozen dataclass per DBC message.

A frame class names its message (``MESSAGE``) and maps its fields to the message's signals
(``SIGNALS``). When one class serves several messages of the same layout (the four RANGES parts,
an ODrive frame instantiated once per axis), ``MESSAGE`` is a template such as ``"RANGES_{index}"``
or ``"{axis}_Heartbeat"`` and the fields in braces (``KEYS``, first in the dataclass) come from the
message's name, not from its payload. ``can_db.codec.Codec`` does the encoding; this module has no
codec and no DBC, so the protocol modules (``can_db.bases.*``) can define their frames beside their DBCs.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import ClassVar


class FrameError(ValueError):
    """A received frame that cannot be used; ``kind`` is one of unknown_id, dlc, decode, range."""

    def __init__(self, kind: str, msg: str):
        super().__init__(msg)
        self.kind = kind


@dataclass(frozen=True)
class Frame:
    MESSAGE: ClassVar[str] = ""
    SIGNALS: ClassVar[dict[str, str]] = {}   # field -> signal
    KEYS: ClassVar[tuple[str, ...]] = ()     # fields taken from the message name (see the module docstring)

    @classmethod
    def match(cls, message_name: str) -> dict[str, str] | None:
        """The key values if ``message_name`` is one of this class's messages, else None."""
        if not cls.KEYS:
            return {} if message_name == cls.MESSAGE else None
        pattern = re.escape(cls.MESSAGE)
        for k in cls.KEYS:
            pattern = pattern.replace(re.escape("{" + k + "}"), f"(?P<{k}>[A-Za-z0-9_]+?)")
        m = re.fullmatch(pattern, message_name)
        return m.groupdict() if m else None

    def message_name(self) -> str:
        return self.MESSAGE.format(**{k: getattr(self, k) for k in self.KEYS}) if self.KEYS else self.MESSAGE


def flag_names(code: int, names: dict[int, str]) -> str:
    """'A|B|0x40' for the bits of ``code`` ('NONE' for 0): a device's error word as a person reads it."""
    if not code:
        return "NONE"
    found = [n for bit, n in sorted(names.items()) if code & bit]
    rest = code & ~sum(names)
    return "|".join(found + ([f"0x{rest:X}"] if rest else []))
