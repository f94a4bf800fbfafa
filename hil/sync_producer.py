"""The SYNC producer: a node of its own that sends CANopen SYNC at exactly k T, from its own timer.

    producer = SyncProducer(open_bus("hil:lab"), period=0.001)
    producer.run(until=2.0)          # bus time; or count=..., or until stop()

Before, card 1 sent SYNC and then computed its own sample, so a late sample of card 1 made SYNC
late for everyone. Here SYNC has a process that does nothing else:

* **paced** (the wall clock): it sleeps until k T on CLOCK_MONOTONIC, aligned to the bus's epoch
  (:func:`hil.realtime.sleep_until`, ``clock_nanosleep`` with ``TIMER_ABSTIME``: no drift, no
  spinning), sends SYNC and sleeps again. A wake-up more than ``late_after`` (T/10) after k T is a
  *late* SYNC; instants that passed entirely while it was not running are *missed* and skipped (it
  sends one SYNC for the latest instant, never a burst; the grid does not drift);
* **lock-step** (the emulated clock): it waits with the timebase's ``recv_until(k T)``, which
  returns None exactly at k T, and sends SYNC then: the stamps are k T + q, in every run.

The grid is integer nanoseconds, k T with T = round(period * 1e9), so stamps never drift by
rounding. The first SYNC is at the first k T after the producer starts. The CiA 301 SYNC counter
(0x1019 "synchronous counter overflow value", 2..240) is off by default, as the DBC and the
conformance suite declare a SYNC without data; with ``counter=N`` each SYNC carries one byte
1, 2, ..., N, 1, ...

The producer's bus gets an acceptance filter for SYNC only: nothing else travels to it, and a
SYNC it receives is another producer's (counted in ``foreign``, warned about once).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass

import can

from hil.bus.timebase import Timebase, timebase_for
from hil.canopen.protocol import FunctionCode
from hil.errors import ConfigError
from hil.loopstats import LoopStats
from hil.realtime import AbsoluteSleeper, is_lockstep

log = logging.getLogger("hil.sync")

SYNC_COB = int(FunctionCode.SYNC)
COUNTER_MIN, COUNTER_MAX = 2, 240  # CiA 301 0x1019: 0 = no counter, else 2..240
LATE_FRACTION = 0.1  # of T: a SYNC sent later than this after its instant is late (the jitter budget)


GRID = 256  # lock-step instants per call of HilBus.send_on_grid: the stop flag and the figures after each


@dataclass
class SyncStats:
    sent: int = 0  # SYNC frames sent
    late: int = 0  # sent more than late_after after their instant (paced)
    missed: int = 0  # instants skipped: the producer was not running when they passed
    foreign: int = 0  # SYNC frames from another producer on the bus
    send_failures: int = 0

    def summary(self) -> str:
        return " ".join(f"{k}={v}" for k, v in asdict(self).items())


class SyncProducer:
    """Send SYNC every ``period`` on ``bus`` (see the module docstring)."""

    def __init__(
        self,
        bus: can.BusABC,
        period: float = 1e-3,
        *,
        counter: int = 0,
        timebase: Timebase | None = None,
        loop: LoopStats | None = None,
        lockstep: bool | None = None,
    ) -> None:
        if not (period > 0 and math.isfinite(period)):
            raise ConfigError(f"SYNC period must be positive, got {period}")
        if counter and not COUNTER_MIN <= counter <= COUNTER_MAX:
            raise ConfigError(f"SYNC counter overflow value must be 0 (off) or {COUNTER_MIN}..{COUNTER_MAX}, "
                              f"got {counter}")
        self.bus = bus
        self.period = period
        self.period_ns = round(period * 1e9)
        self.counter = counter
        self.timebase = timebase if timebase is not None else timebase_for(bus)
        self.lockstep = is_lockstep(bus) if lockstep is None else lockstep
        self.loop = loop
        self.late_after = LATE_FRACTION * period
        self.stats = SyncStats()
        self.waiting = False  # in a wait: a stop signal may interrupt it
        self._stopping = False  # set by stop() from a signal handler or another thread: read once per SYNC
        self._count = 0
        self._msg = can.Message(arbitration_id=SYNC_COB, is_extended_id=False, data=b"\x00" if counter else b"")
        self._sleeper = AbsoluteSleeper()
        self._warned_foreign = False
        bus.set_filters([{"can_id": SYNC_COB, "can_mask": 0x7FF, "extended": False}])

    def stop(self) -> None:
        self._stopping = True

    def _drain(self) -> None:
        """Frames queued for us: only SYNC passes the filter, so each is another producer's."""
        while (msg := self.bus.recv(timeout=0)) is not None:
            self._foreign(msg)

    def _foreign(self, msg: can.Message) -> None:
        if msg.arbitration_id == SYNC_COB and not msg.is_extended_id and not msg.is_error_frame:
            self.stats.foreign += 1
            if not self._warned_foreign:
                self._warned_foreign = True
                log.warning("another node sends SYNC on this bus (at t=%.6f): two producers", msg.timestamp)

    def _send(self) -> None:
        msg = self._msg
        if self.counter:
            self._count = self._count % self.counter + 1
            msg.data[0] = self._count
        try:
            self.bus.send(msg)
            self.stats.sent += 1
        except can.CanError as exc:
            self.stats.send_failures += 1
            log.warning("SYNC not sent: %s", exc)

    def _offset_ns(self) -> int:
        """CLOCK_MONOTONIC minus the bus clock, in ns (the bus epoch on the paced hil bus)."""
        before = time.monotonic_ns()
        now = self.timebase.now()
        after = time.monotonic_ns()
        return (before + after) // 2 - round(now * 1e9)

    def run(self, until: float | None = None, count: int | None = None) -> SyncStats:
        """Send SYNC until :meth:`stop`, until bus time ``until``, or ``count`` times."""
        tb = self.timebase
        period_ns = self.period_ns
        k = round(tb.now() * 1e9) // period_ns + 1
        offset = 0 if self.lockstep else self._offset_ns()
        late_ns = round(self.late_after * 1e9)
        loop = self.loop
        sleeper = self._sleeper
        sleep = getattr(tb, "sleep_until", None)  # a hil client: the wait in one call while no frame comes
        grid = getattr(tb, "send_on_grid", None)  # and the sends too, GRID at a time
        while not self._stopping:
            if count is not None and self.stats.sent + self.stats.send_failures >= count:
                break
            deadline = k * period_ns / 1e9
            if until is not None and deadline > until:
                break
            if grid is not None:
                left = GRID if count is None else min(GRID, count - self.stats.sent - self.stats.send_failures)
                self.waiting = True
                try:
                    got = grid(self._msg, k * period_ns, period_ns, left, until, self.counter, self._count)
                finally:
                    self.waiting = False
                if got is not None:
                    done, slept, self._count, rows = got
                    stats = self.stats
                    for instant_ns, now_ns, woke, end in rows:
                        stats.sent += 1
                        at = instant_ns // period_ns  # paced, instants that passed entirely were skipped
                        stats.missed += at - k
                        if now_ns - instant_ns > late_ns:
                            stats.late += 1
                        if loop is not None:
                            instant = instant_ns / 1e9
                            loop.record(instant, end - woke, end, now_ns / 1e9 - instant > loop.late_after)
                        k = at + 1
                    if slept:  # instant k's sleep is done, frames came with it: take them, then send
                        while (msg := tb.recv_until(k * period_ns / 1e9)) is not None:
                            self._foreign(msg)
                        wake = time.perf_counter()
                        self._send()
                        if loop is not None:
                            loop.sample(k * period_ns / 1e9, wake)
                        k += 1
                    if done or slept:
                        continue
            self.waiting = True
            try:
                if not self.lockstep:
                    sleeper.until(offset + k * period_ns)
                elif sleep is None or not sleep(deadline):
                    while (msg := tb.recv_until(deadline)) is not None:
                        self._foreign(msg)
            finally:
                self.waiting = False
            wake = time.perf_counter()
            if not self.lockstep:
                behind = time.monotonic_ns() - (offset + k * period_ns)
                if behind >= period_ns:  # whole instants passed while we were not running: skip them
                    skipped = behind // period_ns
                    self.stats.missed += skipped
                    k += skipped
                    behind -= skipped * period_ns
                if behind > late_ns:
                    self.stats.late += 1
            self._send()
            if loop is not None:
                loop.sample(k * period_ns / 1e9, wake)
            if not self.lockstep:
                self._drain()
            k += 1
        return self.stats
