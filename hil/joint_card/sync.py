"""The SYNC producer of a card (``sync_producer=True``): SYNC on the period grid, then its own echo.

The producer takes SYNC at the instant the bus delivers it to everyone (its echo), so every card's
sample starts at the same bus time; a bus that never echoes (:data:`ECHO_MISSES` SYNCs not seen back)
has it taken at the send instant instead. Paced and late, it skips the missed instants: the grid does
not drift.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import can

from hil.bus.timebase import Timebase
from hil.canopen.protocol import FunctionCode
from hil.joint_card.status import CardStats

log = logging.getLogger("hil.card")

SYNC_ID = int(FunctionCode.SYNC)
ECHO_MISSES = 5  # consecutive SYNCs not received back before the producer takes them as sent


def is_sync(msg: can.Message) -> bool:
    return msg.arbitration_id == SYNC_ID and not msg.is_extended_id and len(msg.data) <= 1


def sync_stamped(t: float) -> can.Message:
    return can.Message(arbitration_id=SYNC_ID, is_extended_id=False, data=b"", timestamp=t)


class CardSync:
    """The grid and the echo state of one producing card (the SYNC node of its own is hil.sync_producer);
    ``bus`` is the card's, ``recv_until`` and ``handle`` its receive (with the stop check) and its handling
    of the other frames."""

    def __init__(self, axis: int, period: float, feedback_timeout: float, timebase: Timebase, stats: CardStats,
                 bus: can.BusABC, recv_until: Callable[[float], can.Message | None],
                 handle: Callable[[can.Message], object]) -> None:
        self.axis = axis
        self.period = period
        self.feedback_timeout = feedback_timeout
        self.timebase = timebase
        self.stats = stats
        self.bus = bus
        self._recv_until, self._handle = recv_until, handle
        self._sync = can.Message(arbitration_id=SYNC_ID, is_extended_id=False, data=b"")
        self.next_sync: float | None = None
        self.echo = True
        self.echo_misses = 0

    def start(self, now: float) -> None:
        """The first SYNC: the next instant of the grid after ``now``."""
        self.next_sync = (math.floor(now / self.period + 1e-9) + 1) * self.period

    def produce(self) -> can.Message:
        """Other frames until the next instant of the grid, SYNC out, then its echo."""
        assert self.next_sync is not None
        target = self.next_sync
        while (msg := self._recv_until(target)) is not None:
            if msg.arbitration_id == SYNC_ID and not msg.is_extended_id:
                continue  # another producer's SYNC (or a late echo): not ours
            self._handle(msg)
        now = self.timebase.now()
        late = math.floor((now - target) / self.period + 1e-9)
        if late > 0:  # paced and late: skip the missed instants, the grid does not drift
            self.stats.late_samples += late
            target += late * self.period
        self.next_sync = target + self.period
        self.bus.send(self._sync)
        if not self.echo:
            return sync_stamped(self.timebase.now())
        give_up = target + self.feedback_timeout
        while (msg := self._recv_until(give_up)) is not None:
            if is_sync(msg):
                self.echo_misses = 0
                return msg
            self._handle(msg)
        self.stats.sync_losses += 1
        self.echo_misses += 1
        if self.echo_misses >= ECHO_MISSES:  # this bus does not deliver our own frames
            self.echo = False
            log.warning("card %d: the bus does not echo our SYNC; taking it at the send instant", self.axis)
        return sync_stamped(target)
