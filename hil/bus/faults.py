"""Fault injection on the emulated bus: drop, delay or corrupt the next N matching frames.

A rule acts on one segment: the bus's CAN wire (``NAME``, segment ``""``) unless the request names
another (``"mech"`` for ``NAME/mech``, whose shaft frames reuse 0x181-0x184) or ``"*"`` for every
segment.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

from hil.bus import wire
from hil.errors import ConfigError

log = logging.getLogger("hil.bus")


MAX_DELAY = 3600.0  # s: a longer delay is a mistake, not a fault model
MAX_COUNT = 1 << 30  # frames a rule may touch (the ring's rule table holds a signed 32-bit count)
EVERY_SEGMENT = "*"  # a request's segment that matches frames on every segment
WIRE = ""  # the segment of the bus's own name: the CAN wire
SEGMENT_NAME_MAX = 31  # bytes of a segment name (the ring's segment-name table)


class FaultAction(enum.Enum):
    DROP = "drop"  # the frame never reaches the wire
    DELAY = "delay"  # the frame reaches the wire `delay` seconds later
    ERROR = "error"  # the frame is destroyed on the wire: every node sees an error frame instead


@dataclass
class FaultRule:
    action: FaultAction
    can_id: int = 0
    can_mask: int = 0  # 0 matches every frame
    extended: bool | None = None
    count: int = 1
    delay: float = 0.0
    sender: str | None = None
    segment: str | None = WIRE  # None: every segment
    segment_id: int = -1  # the bus's id of ``segment``, set when the rule is armed; -1: every segment

    @classmethod
    def from_request(cls, request: dict[str, Any]) -> FaultRule:
        try:
            action = FaultAction(request.get("action"))
        except ValueError:
            raise ConfigError(f"fault action must be one of {[a.value for a in FaultAction]}") from None
        try:
            rule = cls(
                action,
                can_id=int(request.get("can_id", 0)),
                can_mask=int(request.get("can_mask", 0x1FFFFFFF if "can_id" in request else 0)),
                extended=None if request.get("extended") is None else bool(request["extended"]),
                count=int(request.get("count", 1)),
                delay=float(request.get("delay", 0.0)),
                sender=None if request.get("sender") is None else str(request["sender"]),
                segment=_segment(request.get("segment", WIRE)),
            )
        except (TypeError, ValueError, OverflowError) as exc:
            raise ConfigError(f"bad fault request: {exc}") from exc
        if rule.sender is not None and not wire.is_text(rule.sender):
            raise ConfigError("a fault's sender must be UTF-8 text (a client name)")
        if not math.isfinite(rule.delay) or not 0 <= rule.delay <= MAX_DELAY:
            raise ConfigError(f"a fault's delay must be 0..{MAX_DELAY:g} s")
        if rule.count > MAX_COUNT:
            raise ConfigError(f"a fault's count must be 1..{MAX_COUNT}")
        if rule.count < 1 or rule.delay < 0 or (rule.action == FaultAction.DELAY and rule.delay == 0):
            raise ConfigError("a fault needs count >= 1 and, to delay, a positive delay")
        return rule

    def matches(self, arbitration_id: int, extended: bool, sender: str, segment_id: int) -> bool:
        if self.segment_id >= 0 and segment_id != self.segment_id:
            return False
        if self.extended is not None and self.extended != extended:
            return False
        if self.sender is not None and self.sender != sender:
            return False
        return (arbitration_id ^ self.can_id) & self.can_mask == 0

    def describe(self) -> str:
        what = "every frame" if self.can_mask == 0 else f"id 0x{self.can_id:X} mask 0x{self.can_mask:X}"
        extra = f" by {self.delay * 1e3:g} ms" if self.action == FaultAction.DELAY else ""
        source = f" from {self.sender}" if self.sender else ""
        where = (" on every segment" if self.segment is None else
                 " on the CAN wire" if self.segment == WIRE else f" on segment {self.segment}")
        return f"{self.action.value}{extra} the next {self.count} frame(s) matching {what}{source}{where}"


@dataclass
class FaultRules:
    rules: list[FaultRule] = field(default_factory=list)
    log: list[str] = field(default_factory=list)

    def add(self, rule: FaultRule) -> None:
        self.rules.append(rule)
        self.note(f"armed: {rule.describe()}")

    def note(self, event: str) -> None:
        """Everything injected is logged, here and in the bus's log file."""
        stamped = f"{time.strftime('%H:%M:%S')} {event}"
        self.log.append(stamped)
        del self.log[:-1000]
        log.warning("fault: %s", event)

    def match(self, arbitration_id: int, extended: bool, sender: str,
              segment_id: int) -> tuple[FaultAction, int] | None:
        for rule in self.rules:
            if rule.matches(arbitration_id, extended, sender, segment_id):
                rule.count -= 1
                if rule.count == 0:
                    self.rules.remove(rule)
                self.note(f"{rule.action.value} frame 0x{arbitration_id:X} from {sender}")
                return rule.action, round(rule.delay * 1e9)
        return None

    def describe_all(self) -> list[str]:
        return [rule.describe() for rule in self.rules]


def _segment(value: Any) -> str | None:
    """A request's segment: a segment name, or ``"*"`` for every segment (None)."""
    if value == EVERY_SEGMENT:
        return None
    if not isinstance(value, str) or not wire.is_text(value) or "/" in value or len(value.encode()) > SEGMENT_NAME_MAX:
        raise ConfigError(f"a fault's segment is a segment name (mech, ...), '' for the CAN wire or "
                          f"{EVERY_SEGMENT!r} for every segment; not {value!r}")
    return value
