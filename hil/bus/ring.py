"""The bus's data path without a relay: senders write straight into receivers' shared-memory rings.

:class:`SharedBus` is the bus file (:mod:`hil.bus.shm`) seen from one process: the lock, routing,
the lock-step clock and fault rules. :class:`RingPort` is one client's end of it (what
``can.Bus(interface="hil")`` uses): send, receive, wait and the emulated clock.

The rules (docs/architecture.md, "Time", has them in full):

* **Routing.** A frame goes only to the slots whose filters accept it, found in a table per
  (segment, identifier) that each sender builds on first use and drops when the bus's routing
  generation changes (a client joined, left or changed its filters). A slot's *wake filters* say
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
  stall time; then that receiver is overrun: it gets every frame it already has, then an error.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import heapq
import os
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import can

from hil import futex
from hil.bus import shm, wire
from hil.bus.faults import FaultAction
from hil.bus.shm import ACCEPT_ALL, ACTIVE, LOCKSTEP, NEVER, RECORD, RECORD_SIZE, RING_RECORDS, WAKES, Slot
from hil.bus.timing import priority
from hil.bus.wire import ERROR_FRAME, EXTENDED, OWN, REMOTE

ERROR_FRAME_ID = 0x20000000 | 0x004
ACTIONS = tuple(FaultAction)
_pack_record = RECORD.pack_into
_unpack_record = RECORD.unpack_from
_monotonic_ns = time.monotonic_ns
_get_native_id = futex.thread_id
_REALTIME_POLICIES = frozenset({os.SCHED_FIFO, os.SCHED_RR})
#: how long an untimed, non-real-time client watches its ring before it sleeps (HilBus ``poll=``)
DEFAULT_POLL = float(os.environ.get("HIL_BUS_POLL_US", "50")) * 1e-6
OUTBOX = 32  # frames a timed client holds until its wait (hil/_native.c block() takes at most this many)

_native = futex.native


def _native_layout() -> tuple[int, ...]:
    """Every offset hil/_native.c needs, from the one declaration (hil/bus/shm.py), in its enum's order."""
    h, sl, r = shm.BusHeader, shm.Slot, shm.RECORD_OFFSETS
    return (h.lock.offset, h.running.offset, h.generation.offset, h.now_ns.offset, h.quantum_ns.offset,
            h.epoch_ns.offset, h.frames.offset, h.nrules.offset, h.hold.offset, h.mode.offset,
            sl.state.offset, sl.timed.offset, sl.blocked.offset, sl.waiting.offset, sl.futex.offset,
            sl.overrun.offset, sl.busoff.offset, sl.wake_at.offset, sl.due_at.offset, sl.submitted.offset,
            sl.delivered.offset, sl.head.offset, sl.tail.offset,
            shm.SLOT_OFFSET, shm.SLOT_SIZE, shm.MAX_SLOTS, shm.RINGS_OFFSET, shm.RING_BYTES, RING_RECORDS,
            RECORD_SIZE, r["t"], r["seq"], r["arb"], r["flags"], r["dlc"], r["gseg"], r["sender"], r["length"],
            r["data"], shm.DATA_SIZE, WAKES, LOCKSTEP, h.clock_words.offset)


if _native is not None:
    _native.configure(_native_layout())

Filters = Sequence[tuple[int, int, bool | None]]
#: a routing target: (slot index, slot view, ring base offset, extra record flags)
Target = tuple[int, Slot, int, int]


class OverrunError(Exception):
    """This client's ring stayed full for longer than the bus's stall time."""


def _accepts(filters: Any, count: int, arb: int, extended: bool) -> bool:
    if count == ACCEPT_ALL:
        return True
    for i in range(count):
        f = filters[i]
        if f.extended >= 0 and bool(f.extended) != extended:
            continue
        if (arb ^ f.can_id) & f.can_mask == 0:
            return True
    return False


def store_filters(array: Any, filters: Filters | None) -> int:
    """Write python-can filters into a slot's filter array; the count (ACCEPT_ALL for none)."""
    if filters is None or len(filters) > shm.MAX_FILTERS:
        return ACCEPT_ALL
    for i, (can_id, can_mask, ext) in enumerate(filters):
        array[i].can_id = can_id & 0x1FFFFFFF
        array[i].can_mask = can_mask & 0x1FFFFFFF
        array[i].extended = -1 if ext is None else int(bool(ext))
    return len(filters)


class SharedBus:
    """The bus file as one process sees it: lock, routing, clock, faults."""

    def __init__(self, mapping: shm.Mapping, on_owner_died: Callable[[], None] | None = None) -> None:
        self.map = mapping
        self.on_owner_died = on_owner_died
        self.header = mapping.header
        self.slots = mapping.slots
        self.mm = mapping.mm
        self.lock_address = mapping.lock_address
        self.futex_addresses = mapping.futex_addresses
        self.base = ctypes.addressof(mapping.header)
        self._generation = -1
        self._routes: dict[tuple[int, int, bool], tuple[Target, ...]] = {}
        #: the same routes as (slot index, extra flags) for hil._native.send, valid for native_generation
        self.native_routes: dict[tuple[int, int, bool], tuple[tuple[int, int], ...]] = {}
        self.native_generation = 0xFFFFFFFF  # matches no generation until the first refresh
        self._active: list[tuple[int, Slot]] = []
        self._names: dict[int, str] = {}
        self._tlock = threading.Lock()  # PI futexes are per thread; this keeps our own threads apart too

    # -- the lock ----------------------------------------------------------------------------
    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        with self._tlock:
            futex.lock(self.lock_address, on_owner_died=self.on_owner_died)
            try:
                yield
            finally:
                futex.unlock(self.lock_address)

    def acquire(self) -> None:
        self._tlock.acquire()
        try:
            futex.lock(self.lock_address, on_owner_died=self.on_owner_died)
        except BaseException:
            self._tlock.release()
            raise

    def release(self) -> None:
        try:
            futex.unlock(self.lock_address)
        finally:
            self._tlock.release()

    # -- routing (lock held) -----------------------------------------------------------------
    def refresh(self) -> None:
        """Drop cached routes and the active-slot list if the routing generation moved."""
        gen = self.header.generation
        if gen != self._generation:
            self._generation = gen
            self._routes.clear()
            self.native_routes.clear()
            self.native_generation = gen
            self._names.clear()
            self._active = [(i, s) for i, s in enumerate(self.slots) if s.state == ACTIVE]

    def active(self) -> list[tuple[int, Slot]]:
        self.refresh()
        return self._active

    def route(self, gseg: int, arb: int, extended: bool, sender: int) -> tuple[Target, ...]:
        key = (gseg, arb, extended)
        targets = self._routes.get(key)
        if targets is not None:
            return targets
        bit = 1 << gseg
        found: list[Target] = []
        for index, slot in self._active:
            if not slot.segments & bit or slot.overrun:
                continue
            extra = 0
            if index == sender:
                if not slot.receive_own:
                    continue
                extra = OWN
            if not _accepts(slot.filters, slot.nfilters, arb, extended):
                continue
            nwake = slot.nwake
            if nwake == ACCEPT_ALL or _accepts(slot.wake, nwake, arb, extended):
                extra |= WAKES
            found.append((index, slot, shm.ring_offset(index), extra))
        targets = self._routes[key] = tuple(found)
        self.native_routes[key] = tuple((index, extra) for index, _, _, extra in found)
        return targets

    def name_of(self, index: int) -> str:
        name = self._names.get(index)
        if name is None:
            name = self._names[index] = self.slots[index].name.decode(errors="replace")
        return name

    # -- the lock-step clock (lock held) -----------------------------------------------------
    def advance(self) -> None:
        """Move the clock to the next event and wake the slots due then, while no timed client runs."""
        header = self.header
        futexes = self.futex_addresses
        masks = [0, 0]  # timed clients due now, woken together on the clock words
        try:
            self._advance(header, futexes, masks)
        finally:
            for group, bits in enumerate(masks):
                if bits:
                    header.clock_words[group] += 1
                    futex.wake_bits(self.map.clock_word_addresses[group], bits)

    def _advance(self, header: Any, futexes: list[int], masks: list[int]) -> None:
        while not header.hold and header.running == 0:
            nxt = None
            for _, slot in self.active():
                due = slot.due_at
                if due >= 0 and (nxt is None or due < nxt):
                    nxt = due
                if slot.timed and slot.blocked:
                    w = slot.wake_at
                    if w >= 0 and (nxt is None or w < nxt):
                        nxt = w
            if nxt is None:
                return
            now = header.now_ns
            if nxt > now:
                header.now_ns = now = nxt
            for index, slot in self._active:
                due = slot.due_at
                is_due = 0 <= due <= now
                if slot.timed and slot.blocked:
                    if is_due or 0 <= slot.wake_at <= now:
                        slot.blocked = 0
                        slot.wake_at = NEVER
                        slot.due_at = NEVER
                        header.running += 1
                        slot.futex += 1
                        masks[index // 32] |= 1 << (index % 32)
                elif is_due:
                    slot.due_at = NEVER
                    if slot.waiting:
                        slot.waiting = 0
                        slot.futex += 1
                        futex.wake(futexes[index])

    def deliver_error(self, index: int) -> None:
        """An error frame to one slot only (what a node forced bus-off sees)."""
        with self.locked():
            slot = self.slots[index]
            if slot.head - slot.tail >= RING_RECORDS:
                return
            header = self.header
            t = header.now_ns if header.mode == LOCKSTEP else _monotonic_ns() - header.epoch_ns
            _pack_record(self.mm, shm.ring_offset(index) + (slot.head % RING_RECORDS) * RECORD_SIZE, t,
                         header.frames, ERROR_FRAME_ID, ERROR_FRAME | EXTENDED | WAKES, 8, 0, index, 8, bytes(8))
            slot.head += 1
            if slot.waiting:
                slot.waiting = 0
                slot.futex += 1
                futex.wake(self.futex_addresses[index])

    # -- faults (lock held) ------------------------------------------------------------------
    def note_fault(self, text: str) -> None:
        header = self.header
        i = header.fault_log_next % shm.FAULT_LOG
        header.fault_log[i].value = text.encode()[:119]
        header.fault_log_next += 1

    def fault_log(self) -> list[str]:
        header = self.header
        n = header.fault_log_next
        first = max(0, n - shm.FAULT_LOG)
        return [header.fault_log[i % shm.FAULT_LOG].value.decode(errors="replace") for i in range(first, n)]

    def match_fault(self, arb: int, extended: bool, sender: str) -> tuple[FaultAction, int] | None:
        header = self.header
        for rule in header.rules:
            if not rule.active:
                continue
            if rule.extended >= 0 and bool(rule.extended) != extended:
                continue
            if rule.sender and rule.sender.decode(errors="replace") != sender:
                continue
            if (arb ^ rule.can_id) & rule.can_mask:
                continue
            action = ACTIONS[rule.action]
            rule.count -= 1
            if rule.count <= 0:
                rule.active = 0
                header.nrules = sum(1 for r in header.rules if r.active)
            self.note_fault(f"{action.value} frame 0x{arb:X} from {sender}")
            return action, rule.delay_ns
        return None


class RingPort:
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

    # -- clock -------------------------------------------------------------------------------
    def now_ns(self) -> int:
        if self.lockstep:
            return int(self.header.now_ns)
        return _monotonic_ns() - self.epoch_ns

    # -- sending -----------------------------------------------------------------------------
    def send(self, gseg: int, arb: int, flags: int, dlc: int, data: bytes) -> None:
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
        self._send_python(gseg, arb, flags, dlc, data)

    def flush(self) -> None:
        """Write the frames a timed client sent at this instant (they wait for its next wait otherwise)."""
        outbox, self._outbox = self._outbox, []
        generation = self._outbox_generation  # the targets' generation: the C side refuses them once it moved
        for targets, gseg, arb, flags, dlc, data in outbox:
            status = _native.send(self.shared.base, _get_native_id(), self.index,  # type: ignore[union-attr]
                                  generation, targets, gseg, arb, flags, dlc, data)
            if not 0 <= status < 0x100:
                self._send_python(gseg, arb, flags, dlc, data)

    def _send_python(self, gseg: int, arb: int, flags: int, dlc: int, data: bytes) -> None:
        shared = self.shared
        header = self.header
        stall_until: float | None = None
        retry = False
        while True:
            if retry:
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
                    action = shared.match_fault(arb, extended, self.name)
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
                    now = time.monotonic()
                    if stall_until is None:
                        stall_until = now + header.stall_ns / 1e9
                    if now < stall_until:
                        slot.submitted -= 1
                        retry = True  # after the lock is released: the reader gets a chance to drain
                        continue
                    for index, target, _, _ in full:
                        target.overrun = 1
                        header.generation += 1
                        shared.note_fault(f"receive overrun: {shared.name_of(index)} stopped reading")
                    shared.refresh()
                    targets = shared.route(gseg, arb, extended, self.index)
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
            now = self.now_ns()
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
        if not lockstep:
            now = self.now_ns()
        ready = [rec for rec in fresh if rec[0] <= now]
        if len(ready) != len(fresh):
            for rec in fresh:
                if rec[0] > now:
                    heapq.heappush(future, (*self._key(rec), rec))
        merged = False
        while future and future[0][0] <= now:
            ready.append(heapq.heappop(future)[-1])
            merged = True
        if not ready:
            return
        if len(ready) > 1 and (self.lockstep or merged):
            ready.sort(key=self._key)
        self.ready.extend(ready)

    def _key(self, rec: tuple[Any, ...]) -> tuple[Any, ...]:
        t, seq, arb, flags, _dlc, _gseg, sender = rec[:7]
        if not self.lockstep:
            return (t, seq)
        return (t, priority(arb, bool(flags & EXTENDED), bool(flags & REMOTE)), self.shared.name_of(sender), seq)

    def _pending_wake(self) -> int:
        waking = [item[0] for item in self._future if item[-1][3] & WAKES]
        return min(waking) if waking else NEVER

    def _check_overrun(self) -> None:
        slot = self.slot
        if slot.overrun and slot.head == slot.tail and not self.ready:
            self.closed_reason = (f"receive overrun: {self.name} stopped reading for longer than the bus's "
                                  f"stall time; it was disconnected")
            raise OverrunError(self.closed_reason)

    def take(self) -> tuple[Any, ...] | None:
        """The next ready frame record, without waiting."""
        if self.ready:
            return self.ready.popleft()
        self._pull()
        if self.ready:
            return self.ready.popleft()
        self._check_overrun()
        return None

    def message(self, rec: tuple[Any, ...]) -> can.Message:
        t, _seq, arb, flags, dlc, gseg, _sender, length, data = rec
        return wire.decode_frame(flags, dlc, arb, t, data[:length], self.segment_names.get(gseg))

    def wait_lockstep(self, wake_at: int) -> None:
        """A timed client waits: until ``wake_at`` (ns, or NEVER) or a waking frame, in emulated time."""
        shared = self.shared
        header = self.header
        slot = self.slot
        if _native is not None:
            self._pull()
            if self.ready:
                return
            outbox, self._outbox = self._outbox, []
            result = _native.block(shared.base, _get_native_id(), self.index, wake_at, self._pending_wake(),
                                   self._outbox_generation, outbox)
            if isinstance(result, int) and result in (-2, -3):  # not on the fast path: one by one, then wait
                self._outbox = outbox
                self.flush()
                result = _native.block(shared.base, _get_native_id(), self.index, wake_at, self._pending_wake(),
                                       shared.native_generation, [])
            if isinstance(result, int):
                raise OSError(result, "bus lock failed")
            blocked, expected, word = result
            if blocked:
                self._sleep_on_clock(expected, word)
            return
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
