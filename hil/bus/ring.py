"""The bus's data path without a relay: senders write straight into receivers' shared-memory rings.

:class:`RingPort` is one client's end of the bus file (what ``can.Bus(interface="hil")`` uses):
send, receive, wait and the emulated clock; :class:`~hil.bus.shared_bus.SharedBus` is the part
every process shares (the lock, routing, the lock-step clock's advance and fault rules).

The rules (docs/architecture.md, "Time", has them in full):

* **Routing.** A frame goes only to the slots whose filters accept it, found in a table per
  (segment, identifier) that each sender builds on first use; once the bus's routing generation
  has moved (a client joined, left or changed its filters) hil._native computes a frame's targets
  again under the lock, the same ones. A slot's *wake filters* say
  which accepted frames end its wait; the others wait in its ring for its next step (an RPDO for
  a drive, a torque frame for the plant, SYNC for a card).
* **One global order.** A sender writes a frame into every target ring under the bus lock, so
  every receiver gets the frames in the same order. Paced: stamped with the bus clock under the
  lock (``seq`` is the global frame number). Lock-step: delivered at ``now + quantum``; frames due
  at the same instant are handed out in arbitration order (identifier, then sender name, then the
  sender's own order), so the order never depends on which process ran first.
* **The lock-step clock** is kept by whoever makes the last timed client wait: under the lock it
  moves ``now`` to the earliest pending event (a wake-up time or a waking frame's delivery) and
  wakes exactly the slots due then; no process is woken twice per wait, and none by a frame it
  consumes only later.
* **No loss.** A sender finding a target's ring full waits for it (back-pressure) up to the bus's
  stall time; then that receiver is overrun: it gets every frame it already has, then an error. A
  real-time sender (SCHED_FIFO/RR) on a paced bus does not wait: it overruns the receiver at once.
"""

from __future__ import annotations

import collections
import functools
import heapq
import os
import time
from collections.abc import Callable
from typing import Any

import can

from hil import futex
from hil.bus import shm, wire
from hil.bus.faults import FaultAction
from hil.bus.ring_loops import LoopHandover
from hil.bus.shared_bus import Filters, SharedBus, store_filters
from hil.bus.shm import ACCEPT_ALL, LOCKSTEP, NEVER, RECORD, RECORD_SIZE, RING_RECORDS, WAKES
from hil.bus.wire import ERROR_FRAME, ERROR_FRAME_ID, EXTENDED

_pack_record = RECORD.pack_into
_unpack_record = RECORD.unpack_from
_monotonic_ns = time.monotonic_ns
_get_native_id = futex.thread_id
_REALTIME_POLICIES = frozenset({os.SCHED_FIFO, os.SCHED_RR})
#: how long an untimed, non-real-time client watches its ring before it sleeps (HilBus ``poll=``)
DEFAULT_POLL = float(os.environ.get("HIL_BUS_POLL_US", "50")) * 1e-6
OUTBOX = 32  # frames a timed client holds until its wait (hil/_native.c block() takes at most this many)

_native = futex.native
_REAL_TIME_POLICIES = frozenset(getattr(os, name) for name in ("SCHED_FIFO", "SCHED_RR") if hasattr(os, name))


def _real_time() -> bool:
    """This process runs a real-time policy (hil.realtime made it so): asked only when a ring is full."""
    try:
        return os.sched_getscheduler(0) in _REAL_TIME_POLICIES
    except (AttributeError, OSError):
        return False
_make_message = getattr(_native, "message", None)  # wire.decode_frame, compiled (absent from an older build)
_record_message = getattr(_native, "record_message", None)  # RingPort.message, compiled (likewise)
_order_key = getattr(_native, "order_key", None)  # RingPort._key in lock-step, compiled (likewise)
if _make_message is not None:
    _native.configure_messages(can.Message, wire.MESSAGE_FLAGS, wire.MESSAGE_SLOTS)  # type: ignore[union-attr]


class OverrunError(Exception):
    """This client's ring stayed full for longer than the bus's stall time."""


class SendTimeoutError(Exception):
    """A receiver's ring stayed full for the whole of a send's timeout (nothing was sent)."""


class RingPort(LoopHandover):
    """One client's end of the shared bus: its slot, its ring, its place in the clock."""

    def __init__(self, shared: SharedBus, slot: int, segment_names: dict[int, str], timed: bool,
                 alive: Callable[[], None], poll: float = 0.0) -> None:
        self.shared = shared
        self.header = shared.header
        self.index = slot
        self.slot = shared.slots[slot]
        self.name = self.slot.name.decode(errors="replace")
        self.lockstep = self.header.mode == LOCKSTEP
        self.timed = timed and self.lockstep
        self.quantum_ns = int(self.header.quantum_ns)
        self.epoch_ns = int(self.header.epoch_ns)
        self.segment_names = segment_names  # global segment id -> the name this client knows it by
        self.ring_base = shm.ring_offset(slot)
        self.futex_address = shared.futex_addresses[slot]
        self._alive = alive  # raises when the bus server went away
        self.poll = poll
        self._outbox: list[tuple[Any, ...]] = []  # a timed client's frames of this instant (hil._native only)
        self._outbox_generation = 0xFFFFFFFF
        self.ready: collections.deque[tuple[Any, ...]] = collections.deque()  # pulled and due: handed out in order
        self._future: list[tuple[Any, ...]] = []  # heap: frames delivered later than now (delays)
        self.closed_reason: str | None = None
        #: a timed lock-step client's clock since its last wait ended, None until then and during a wait:
        #: the clock moves only while every timed client waits, so it cannot move while this one runs
        self.held_ns: int | None = None
        self._order = shared.order_parts  # the lock-step order's key parts per (sender, arb, flags)
        if _record_message is not None and _make_message is not None:
            # message() compiled, for this client's channel names: no Python frame per frame received
            self.message = functools.partial(_record_message, segment_names)  # type: ignore[method-assign]
        if _order_key is not None and self.lockstep:  # likewise _key, called for every frame an instant sorts
            self._key = functools.partial(_order_key, self._order)  # type: ignore[method-assign]

    # -- clock -------------------------------------------------------------------------------
    def now_ns(self) -> int:
        held = self.held_ns
        if held is not None:
            return held
        if self.lockstep:
            return int(self.header.now_ns)
        return _monotonic_ns() - self.epoch_ns

    # -- sending -----------------------------------------------------------------------------
    def send(self, gseg: int, arb: int, flags: int, dlc: int, data: bytes, timeout: float | None = None) -> None:
        if _native is not None:
            shared = self.shared
            targets = shared.native_routes.get((gseg, arb, bool(flags & EXTENDED)))
            if targets is not None:
                if self.timed:
                    # nobody can see a frame of this instant before the clock moves, and the clock cannot move
                    # before this client waits: the frames go out with that wait, under one lock. The outbox
                    # holds frames routed under one generation, which goes with them.
                    if self._outbox and self._outbox_generation != shared.native_generation:
                        self.flush()
                    self._outbox_generation = shared.native_generation
                    self._outbox.append((targets, gseg, arb, flags, dlc, data))
                    if len(self._outbox) >= OUTBOX:
                        self.flush()
                    return
                status = _native.send(shared.base, _get_native_id(), self.index, shared.native_generation, targets,
                                      gseg, arb, flags, dlc, data)
                if 0 <= status < 0x100:
                    return
                # -2 (routes out of date, fault rules armed, bus-off), -3 (a ring is full), or a lock error:
                # the pure-Python path below handles them all
            self.flush()
        self._send_python(gseg, arb, flags, dlc, data, timeout)

    def flush(self) -> None:
        """Write the frames a timed client sent at this instant (they wait for its next wait otherwise)."""
        outbox, self._outbox = self._outbox, []
        generation = self._outbox_generation  # the targets' generation: the C side refuses them once it moved
        for targets, gseg, arb, flags, dlc, data in outbox:
            status = _native.send(self.shared.base, _get_native_id(), self.index,  # type: ignore[union-attr]
                                  generation, targets, gseg, arb, flags, dlc, data)
            if not 0 <= status < 0x100:
                self._send_python(gseg, arb, flags, dlc, data)

    def _send_python(self, gseg: int, arb: int, flags: int, dlc: int, data: bytes,
                     timeout: float | None = None) -> None:
        """Send under the lock; a full target ring is waited for (up to ``timeout`` seconds, then
        :class:`SendTimeoutError`; the bus's stall time in any case, then that reader is overrun)."""
        shared = self.shared
        header = self.header
        retry = False
        give_up = None if timeout is None else time.monotonic() + timeout
        while True:
            if retry:
                if give_up is not None and time.monotonic() >= give_up:
                    raise SendTimeoutError(f"frame 0x{arb:X} not sent within {timeout:g} s: a receiver's queue is full")
                time.sleep(0.0002)
                retry = False
            shared.acquire()
            try:
                shared.refresh()
                slot = self.slot
                slot.submitted += 1
                if slot.busoff:
                    shared.note_fault(f"{self.name} is bus-off: frame 0x{arb:X} not sent")
                    return
                t = header.now_ns + self.quantum_ns if self.lockstep else _monotonic_ns() - self.epoch_ns
                extended = bool(flags & EXTENDED)
                if header.nrules:
                    action = shared.match_fault(arb, extended, self.name, gseg)
                    if action is not None:
                        kind, delay_ns = action
                        if kind is FaultAction.DROP:
                            return
                        if kind is FaultAction.ERROR:
                            slot.tx_errors += 8
                            if slot.tx_errors > 255:
                                slot.busoff = 1
                                shared.note_fault(f"{self.name} went bus-off (transmit error counter "
                                                  f"{slot.tx_errors})")
                            flags, dlc, arb, data = ERROR_FRAME | EXTENDED, 8, ERROR_FRAME_ID, bytes(8)
                            extended = True
                        t += delay_ns
                targets = shared.route(gseg, arb, extended, self.index)
                full = [target for target in targets if target[1].head - target[1].tail >= RING_RECORDS]
                if full:
                    # A reader is behind from the moment a sender first finds its ring full until it
                    # drains it below DRAINED; behind for longer than the stall time, it is overrun,
                    # even if it keeps taking frames, so it cannot pace every sender down to its rate.
                    # A real-time sender on a paced bus never waits for a reader: it overruns it at once.
                    now = _monotonic_ns()
                    at_once = not self.lockstep and _real_time()
                    overdue = []
                    for entry in full:
                        behind = entry[1]
                        if at_once:
                            overdue.append(entry)
                        elif not behind.full_since:
                            behind.full_since = now
                        elif now - behind.full_since > header.stall_ns:
                            overdue.append(entry)
                    if not overdue:
                        slot.submitted -= 1
                        retry = True  # after the lock is released: the reader gets a chance to drain
                        continue
                    for index, target, _, _ in overdue:
                        target.overrun = 1
                        header.generation += 1
                        shared.note_fault(f"receive overrun: {shared.name_of(index)} fell behind "
                                          + (f"a real-time sender ({self.name})" if at_once
                                             else "for longer than the stall time"))
                    shared.refresh()
                    targets = shared.route(gseg, arb, extended, self.index)
                    if any(entry[1].head - entry[1].tail >= RING_RECORDS for entry in targets):
                        slot.submitted -= 1
                        retry = True  # another reader is full but not yet overdue
                        continue
                seq = header.frames
                header.frames = seq + 1
                if self.lockstep:
                    seq = slot.submitted  # the sender's own count: the same tie-break as hil._native.send
                length = len(data)
                for index, target, base, extra in targets:
                    head = target.head
                    _pack_record(shared.mm, base + (head % RING_RECORDS) * RECORD_SIZE, t, seq, arb,
                                 flags | extra, dlc, gseg, self.index, length, data)
                    target.head = head + 1
                    target.delivered += 1
                    if extra & WAKES:
                        if self.lockstep:
                            due = target.due_at
                            if due < 0 or t < due:
                                target.due_at = t
                        elif target.waiting:
                            target.waiting = 0  # one wake-up per wait: later frames find it awake
                            target.futex += 1
                            futex.wake(shared.futex_addresses[index])
                if self.lockstep and header.running == 0:
                    shared.advance()  # an untimed sender while every timed client waits: its frame is an event
                return
            finally:
                shared.release()

    # -- receiving ---------------------------------------------------------------------------
    def _pull(self) -> None:
        """Move the frames in the ring to the ready queue (those due by now) or the future heap
        (frames delayed by a fault rule)."""
        future = self._future
        # Which frames are due: lock-step, every frame due by an instant is in the ring before the clock
        # reaches it, so the clock is read before the ring; paced, a frame is stamped before it is in
        # the ring, so the clock is read after it.
        lockstep = self.lockstep
        if lockstep:
            now = self.held_ns
            if now is None:
                now = int(self.header.now_ns)
        if _native is not None:
            fresh = _native.pull(self.shared.base, self.index)
            if not fresh and not future:
                return
        else:
            slot = self.slot
            head = slot.head
            tail = slot.tail
            if head == tail and not future:
                return
            mm = self.shared.mm
            base = self.ring_base
            fresh = [_unpack_record(mm, base + (i % RING_RECORDS) * RECORD_SIZE) for i in range(tail, head)]
            slot.tail = head
        if self.slot.full_since:
            self.slot.full_since = 0  # drained (see _send_python; read only once the ring is full again)
        if not lockstep:
            now = self.now_ns()
        ready = fresh  # nearly always all of them: split only when one is not due yet
        if lockstep and (len(fresh) > 1 or future):
            self.shared.fresh_order()  # (sorting follows, by names of this generation)
        for rec in fresh:
            if rec[0] > now:  # the later ones wait in the heap for their instant
                ready = [rec for rec in fresh if rec[0] <= now]
                for later in fresh:
                    if later[0] > now:
                        heapq.heappush(future, (*self._key(later), later))
                break
        merged = False
        while future and future[0][0] <= now:
            ready.append(heapq.heappop(future)[-1])
            merged = True
        if ready:
            if (lockstep or merged) and len(ready) > 1:
                ready.sort(key=self._key)
            self.ready.extend(ready)

    def _key(self, rec: tuple[Any, ...]) -> tuple[Any, ...]:
        if not self.lockstep:
            return (rec[0], rec[1])
        t, seq, arb, flags, _dlc, _gseg, sender = rec[:7]
        return (t, *self._order[sender, arb, flags], seq)

    def _pending_wake(self) -> int:
        waking = [item[0] for item in self._future if item[-1][3] & WAKES]
        return min(waking) if waking else NEVER

    def _check_overrun(self) -> None:
        slot = self.slot
        if slot.overrun and slot.head == slot.tail and not self.ready:
            self.closed_reason = (f"receive overrun: {self.name} fell {RING_RECORDS} frames behind (for longer "
                                  f"than the bus's stall time, or when a real-time sender needed room); "
                                  f"it was disconnected")
            raise OverrunError(self.closed_reason)

    def idle(self) -> bool:
        """Nothing to take and nothing to report: the ring is empty, no delayed frame is due, no overrun
        (what :meth:`take` would find, without its work: a drain ends here on every sample)."""
        slot = self.slot
        future = self._future
        return slot.head == slot.tail and not slot.overrun and (not future or future[0][0] > self.now_ns())

    def take(self) -> tuple[Any, ...] | None:
        """The next ready frame record, without waiting."""
        ready = self.ready
        if not ready:
            slot = self.slot
            future = self._future
            if slot.head != slot.tail or (future and future[0][0] <= self.now_ns()):  # else a pull finds nothing
                self._pull()
            if not ready:
                if slot.overrun:
                    self._check_overrun()
                return None
        return ready.popleft()

    def message(self, rec: tuple[Any, ...]) -> can.Message:
        t, _seq, arb, flags, dlc, gseg, _sender, length, data = rec
        if _make_message is not None:
            return _make_message(t, arb, flags, dlc, data[:length], self.segment_names.get(gseg))
        return wire.decode_frame(flags, dlc, arb, t, data[:length], self.segment_names.get(gseg))

    def wait_lockstep(self, wake_at: int) -> None:
        """A timed client waits: until ``wake_at`` (ns, or NEVER) or a waking frame, in emulated time.

        The clock may move from its start (``held_ns`` is None meanwhile); when it returns this client
        runs again, and the clock stands until its next wait. Only one thread waits: HilBus's receive lock."""
        self.held_ns = None
        if _native is None:
            self._wait_python(wake_at)
            self.held_ns = int(self.header.now_ns) if self.timed else None
            return
        shared = self.shared
        slot = self.slot
        future = self._future
        if slot.head != slot.tail or (future and future[0][0] <= self.now_ns()):  # else a pull finds nothing
            self._pull()
        if not self.ready:
            outbox, self._outbox = self._outbox, []
            pending = self._pending_wake() if self._future else NEVER
            result = _native.block(shared.base, _get_native_id(), self.index, wake_at, pending,
                                   self._outbox_generation, outbox)
            if isinstance(result, int):
                if result in (-2, -3):  # not on the fast path: one by one, then wait
                    self._outbox = outbox
                    self.flush()
                    result = _native.block(shared.base, _get_native_id(), self.index, wake_at, self._pending_wake(),
                                           shared.native_generation, [])
                if isinstance(result, int):
                    raise OSError(result, "bus lock failed")
            blocked, expected, word = result
            if blocked:
                self._sleep_on_clock(expected, word)
        self.held_ns = int(self.header.now_ns) if self.timed else None  # (only a timed client waits here)

    def sleep_until(self, wake_at: int) -> bool:
        """:meth:`wait_lockstep` in one C call for a timed client with nothing to take (its ring empty,
        nothing ready or delayed): True once the clock made it due (:attr:`held_ns` is the new time);
        False when the general path must do it (then nothing was written or waited for)."""
        if _native is None or self.ready or self._future:
            return False
        slot = self.slot
        if slot.head != slot.tail or slot.overrun:
            return False
        held = self.held_ns
        outbox, self._outbox = self._outbox, []
        self.held_ns = None
        now = _native.sleep_until(self.shared.base, _get_native_id(), self.index, wake_at, self._outbox_generation,
                                  outbox, self._alive)
        if now < 0:  # the frames could not take the fast path: the general one sends them
            self._outbox = outbox
            self.held_ns = held
            return False
        self.held_ns = now
        return True

    def _wait_python(self, wake_at: int) -> None:
        """:meth:`wait_lockstep` without hil._native: the same steps under the lock, in Python."""
        shared = self.shared
        header = self.header
        slot = self.slot
        shared.acquire()
        try:
            self._pull()
            if self.ready:
                return
            slot.blocked = 1
            slot.wake_at = wake_at
            slot.due_at = self._pending_wake()
            header.running -= 1
            if header.running == 0:
                shared.advance()
            if not slot.blocked:
                return  # our own advance made us due
            expected = slot.futex
            word = header.clock_words[self.index // 32]
        finally:
            shared.release()
        self._sleep_on_clock(expected, word)

    def _sleep_on_clock(self, expected: int, word: int) -> None:
        """Sleep until the clock makes this client due (its slot's futex word moves past ``expected``).

        The wait is on the shared clock word for this slot's bit, so the advancer wakes every client
        due at an instant with one call; ``word`` is that word's value read with ``expected``."""
        slot = self.slot
        group = self.index // 32
        bit = 1 << (self.index % 32)
        address = self.shared.map.clock_word_addresses[group]
        words = self.header.clock_words
        while slot.futex == expected:
            if _native is not None:  # futex.wait_bits's own call, one Python frame less per wait
                _native.wait(address, word, 0.5, bit)
            else:
                futex.wait_bits(address, word, bit, 0.5)
            if slot.futex != expected:
                return
            now_word = words[group]
            if now_word == word:
                self._alive()  # half a second without a move of the clock: is the bus still there?
            word = now_word

    def wait_wall(self, deadline: float | None) -> None:
        """An untimed client (or any client when paced) sleeps until a waking frame or ``deadline``
        (``time.monotonic()``), at most half a second at a time.

        A process that is not real-time first watches its ring for ``poll`` seconds, yielding the core
        to any other runnable process between looks: a frame that comes that soon is taken without
        the sleep and wake-up (tens of µs on an idle VM core). A real-time process (SCHED_FIFO/RR)
        never spins: it would take the core from the others."""
        shared = self.shared
        slot = self.slot
        if self.poll > 0 and os.sched_getscheduler(0) not in _REALTIME_POLICIES:
            end = time.perf_counter() + self.poll
            if deadline is not None:
                end = min(end, time.perf_counter() + deadline - time.monotonic())
            while time.perf_counter() < end:
                if slot.head != slot.tail:
                    return
                os.sched_yield()  # a sender waiting for this core runs first
        if _native is not None:
            self._pull()
            if self.ready:
                return
            self._check_overrun()
            expected = _native.prepare_sleep(shared.base, _get_native_id(), self.index, self._pending_wake(),
                                             int(self.lockstep))
            if expected < 0:
                return
        else:
            shared.acquire()
            try:
                self._pull()
                if self.ready:
                    return
                self._check_overrun()
                if self.lockstep:
                    slot.due_at = self._pending_wake()
                slot.waiting = 1
                expected = slot.futex
            finally:
                shared.release()
        timeout = 0.5 if deadline is None else min(0.5, deadline - time.monotonic())
        if self._future and not self.lockstep:
            timeout = min(timeout, (self._future[0][0] - self.now_ns()) / 1e9)
        if timeout > 0:
            futex.wait(self.futex_address, expected, timeout)
        slot.waiting = 0
        if slot.futex == expected:
            self._alive()

    # -- filters -----------------------------------------------------------------------------
    def set_filters(self, filters: Filters | None) -> bool:
        """Acceptance filters (None: all); False when there are too many to hold here (the caller
        then filters locally: the slot accepts everything)."""
        with self.shared.locked():
            slot = self.slot
            slot.nfilters = store_filters(slot.filters, filters)
            self.header.generation += 1
        return filters is None or len(filters) <= shm.MAX_FILTERS

    def set_wake_filters(self, wake: Filters | None) -> None:
        """Which accepted frames end a wait (None: all of them); the rest wait for the next step."""
        with self.shared.locked():
            slot = self.slot
            slot.nwake = ACCEPT_ALL if wake is None else store_filters(slot.wake, wake)
            if wake is not None and len(wake) > shm.MAX_FILTERS:
                slot.nwake = ACCEPT_ALL
            self.header.generation += 1
