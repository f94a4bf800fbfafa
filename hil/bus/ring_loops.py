"""A timed client's waits handed to a node loop compiled on hil._native's C API and back (hil/_native_api.h).

:class:`LoopHandover` is mixed into :class:`hil.bus.ring.RingPort`. A compiled loop (hil/uniq/_fast.c,
hil/servo_drive/_loop.c, hil/joint_card/_loop.c, hil/plant/_loop.c) takes over the client's waits with
:meth:`~LoopHandover.handover` (its routes' targets, their generation, the frames of the instant) and
gives it back with :meth:`~LoopHandover.take_back` (frames not written, records pulled and not taken);
:meth:`~LoopHandover.ticks` is the SYNC producer's grid in one C call. A route not built yet is built
here under the bus lock, as the first Python send of its frame would build it.
"""

from __future__ import annotations

import collections
import heapq
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from hil import futex
from hil.bus.shared_bus import SharedBus
from hil.bus.wire import EXTENDED

_native = futex.native
_get_native_id = futex.thread_id

#: RingPort.ticks: (frames sent, slept, the counter's last value, (instant ns, bus ns, woke, done) of each)
Ticks = tuple[int, bool, int, list[tuple[int, int, float, float]]]


class LoopHandover:
    """The hand-over of a :class:`~hil.bus.ring.RingPort` to a compiled node loop (see the module docstring)."""

    if TYPE_CHECKING:  # what RingPort has
        shared: SharedBus
        header: Any
        index: int
        ready: collections.deque[tuple[Any, ...]]
        _future: list[tuple[Any, ...]]
        closed_reason: str | None
        _outbox: list[tuple[Any, ...]]
        _outbox_generation: int
        held_ns: int | None
        lockstep: bool
        _alive: Callable[[], None]

        def flush(self) -> None: ...

        def now_ns(self) -> int: ...

        def _key(self, rec: tuple[Any, ...]) -> tuple[Any, ...]: ...

    def _native_targets(self, routes: Sequence[tuple[int, int, bool]]) -> list[Any] | None:
        """The native targets of each (segment, identifier, extended) route, the missing ones built under the
        lock; None where one cannot be built."""
        shared = self.shared
        if any(route not in shared.native_routes for route in routes):
            shared.acquire()
            try:
                shared.refresh()
                for gseg, arb, extended in routes:
                    shared.route(gseg, arb, extended, self.index)
            finally:
                shared.release()
        routes_now = shared.native_routes
        targets = [routes_now.get(route) for route in routes]
        return None if any(t is None for t in targets) else targets

    def ticks(self, gseg: int, arb: int, flags: int, data: bytes, first_ns: int, period_ns: int, count: int,
              until: float | None, counter: int, value: int) -> Ticks | None:
        """``count`` instants of a grid in one C call (the SYNC producer's loop): at each, sleep until its
        instant, then send the frame. Lock-step (hil._native ``ticks``): :meth:`sleep_until` the instant, the
        frame goes with the next wait; paced (``ticks_wall``): an absolute sleep on the wall clock, the frame
        written at once, an instant that passed entirely skipped. (frames sent, slept, value, rows):
        ``slept``: the next instant's sleep is done but frames came for the Python path to take before it
        sends; ``value``: the counter's last byte; rows (instant ns, bus ns at the wake-up, woke, done) per
        frame sent. None where only the Python path runs (frames ready or delayed)."""
        if _native is None or self.ready or self._future or self.closed_reason:
            return None
        shared = self.shared
        found = self._native_targets([(gseg, arb, bool(flags & EXTENDED))])
        if found is None:
            return None
        targets = found[0]
        generation = shared.native_generation
        if not self.lockstep:
            value, rows = _native.ticks_wall(shared.base, _get_native_id(), self.index, generation,
                                             (targets, gseg, arb, flags, len(data), data), first_ns, period_ns, count,
                                             until, counter, value)
            return len(rows), False, value, rows
        if self._outbox and self._outbox_generation != generation:
            self.flush()
        outbox, self._outbox = self._outbox, []
        held = self.held_ns
        now = self.now_ns()
        self.held_ns = None
        done, wrote, pending, slept, value, rows = _native.ticks(
            shared.base, _get_native_id(), self.index, generation, (targets, gseg, arb, flags, len(data), data),
            first_ns, period_ns, count, until, counter, value, outbox, self._alive, now)
        if not wrote:  # nothing was written: the Python path's frames wait for its own wait
            self._outbox = outbox
        self.held_ns = int(self.header.now_ns) if wrote else held
        if pending:
            last = bytes([value]) + data[1:] if counter > 0 else data
            self._outbox.append((targets, gseg, arb, flags, len(last), last))
            self._outbox_generation = generation
        return done, slept, value, rows

    def handover(self, routes: list[tuple[int, int, bool]]) -> tuple[list[Any], int, list[tuple[Any, ...]]] | None:
        """A compiled loop takes over this client's waits: the native targets of ``routes`` ((segment,
        identifier, extended) each), their routing generation, and the frames of this instant the client
        sent and has not written (it writes them with its first wait; the outbox is empty after). None
        when the Python path must go on: frames ready or delayed, the client closed. A route not built
        yet is built here, as the first Python send of its frame would build it."""
        if self.ready or self._future or self.closed_reason:
            return None
        shared = self.shared
        targets = self._native_targets(routes)
        if targets is None:
            return None
        generation = shared.native_generation
        if self._outbox and self._outbox_generation != generation:
            self.flush()
        outbox, self._outbox = self._outbox, []
        return targets, generation, outbox

    def take_due(self, capacity: int) -> list[tuple[Any, ...]]:
        """Paced: the records the Python path pulled and has not taken (all due, in the order they came), for a
        loop that takes them before its ring's, so that a client behind its sender can go back to its loop
        (:meth:`handover` refuses while any are held); the ready queue is empty after. Nothing (an empty
        list) in lock-step time (its order is the Python sort's), with records held for later, or more than
        ``capacity``."""
        if self.lockstep or self._future or len(self.ready) > capacity:
            return []
        due = list(self.ready)
        self.ready.clear()
        return due

    def hand_to_loop(self, routes: list[tuple[int, int, bool]]) -> tuple[list[Any], int] | None:
        """:meth:`handover` for a loop that starts with no frame of its own: the frames of this instant the
        Python path sent are written now, ahead of the loop's. (targets, generation) or None."""
        got = self.handover(routes)
        if got is None:
            return None
        targets, generation, outbox = got
        if outbox:
            self.take_back(outbox, generation)
            self.flush()
        return targets, generation

    def resume(self, held_ns: int) -> None:
        """A compiled loop gives the client back at bus ns ``held_ns``: a lock-step client's clock holds there
        until its next wait (a paced client reads the wall clock)."""
        if self.lockstep:
            self.held_ns = held_ns

    def take_back(self, outbox: list[tuple[Any, ...]], generation: int, due: Sequence[tuple[Any, ...]] = (),
                  later: Sequence[tuple[Any, ...]] = ()) -> None:
        """The compiled loop hands the client back: the frames of this instant it has not written (they go
        with the next wait; paced, now), and the records it pulled and did not take, due now or later (the ready
        queue in the lock-step order, the future heap)."""
        if outbox:
            self._outbox = outbox
            self._outbox_generation = generation
            if not self.lockstep:  # paced, a frame goes out when it is sent: no wait comes to take them
                self.flush()
        if due or later:
            self.shared.fresh_order()
            self.ready.extend(sorted(due, key=self._key))  # as _pull orders what it pulls
            for rec in later:
                heapq.heappush(self._future, (*self._key(rec), rec))
