"""The node-side view of the bus clock, the same in lock-step and paced mode.

Every timed process (drive, card, plant, host) waits for its next period with :class:`Periodic`
and reads frames with :meth:`Timebase.recv_until`. On the emulated bus in lock-step mode the
bus client itself is the timebase (its clock is the emulated clock and ``recv`` timeouts are
emulated time); on any other bus the wall clock is used, so the same node code runs unchanged on
``virtual``, ``socketcan`` or the paced emulated bus.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import can


@runtime_checkable
class Timebase(Protocol):
    """What a timed node needs of its clock."""

    def now(self) -> float:
        """Seconds on the bus clock (the clock frame timestamps are on)."""
        ...

    def recv_until(self, deadline: float) -> can.Message | None:
        """The next frame received before the clock reaches ``deadline``; None once it has."""
        ...


class WallTimebase:
    """The wall clock, for buses that have no emulated clock (python-can stamps with time.time())."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def now(self) -> float:
        return time.time()

    def recv_until(self, deadline: float) -> can.Message | None:
        return self.bus.recv(timeout=max(0.0, deadline - self.now()))


def timebase_for(bus: can.BusABC) -> Timebase:
    """The bus's own clock when it has one (the hil bus), else the wall clock."""
    own = getattr(bus, "timebase", None)
    if isinstance(own, Timebase):
        return own
    return WallTimebase(bus)


class Periodic:
    """A period grid on the bus clock: ``wait()`` returns at the next boundary.

    Frames that arrive while waiting go to ``on_frame`` in arrival order. A boundary already in
    the past when ``wait()`` is called counts as missed (an overrun) and is skipped, so a slow
    iteration never makes the grid drift.
    """

    def __init__(
        self,
        timebase: Timebase,
        period: float,
        on_frame: Callable[[can.Message], None] | None = None,
        start: float | None = None,
    ) -> None:
        if period <= 0:
            raise ValueError(f"period must be positive, got {period}")
        self.timebase = timebase
        self.period = period
        self.on_frame = on_frame
        self.origin = timebase.now() if start is None else start
        # the grid in whole nanoseconds, the bus clock's unit: origin + index * period in floating point
        # lands a nanosecond off the boundary for some indices (then a frame sent at the boundary is
        # stamped after a SYNC of the same instant, and its reader takes it a period late)
        self.origin_ns = round(self.origin * 1e9)
        self.period_ns = round(period * 1e9)
        self.index = 0
        self.missed = 0
        #: a grid that takes no frames on a hil bus sleeps in one call (HilBus.sleep_until)
        self._sleep: Callable[[float], bool] | None = None if on_frame is not None else getattr(
            timebase, "sleep_until", None)

    def deadline(self, index: int) -> float:
        return (self.origin_ns + index * self.period_ns) / 1e9

    def wait(self) -> int:
        """Block until the next boundary, dispatching frames; returns the boundary's index."""
        target = self.index + 1
        late = math.floor((self.timebase.now() - self.origin) / self.period + 1e-9)
        if late > target:
            self.missed += late - target
            target = late
        deadline = self.deadline(target)
        if self._sleep is not None and self._sleep(deadline):  # (a hil client: the wait in one call)
            self.index = target
            return target
        while (msg := self.timebase.recv_until(deadline)) is not None:
            if self.on_frame is not None:
                self.on_frame(msg)
        self.index = target
        return target
