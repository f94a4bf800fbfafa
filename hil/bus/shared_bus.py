"""The bus file (:mod:`hil.bus.shm`) seen from one process: the lock, routing, the lock-step clock's
advance and fault rules, shared by every client's :class:`~hil.bus.ring.RingPort` and the bus server.

The rules it keeps are in :mod:`hil.bus.ring` and docs/architecture.md ("Time").
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from hil import futex
from hil.bus import shm
from hil.bus.faults import FaultAction
from hil.bus.shm import ACCEPT_ALL, ACTIVE, LOCKSTEP, NEVER, RECORD_SIZE, RING_RECORDS, WAKES, Slot
from hil.bus.timing import priority
from hil.bus.wire import ERROR_FRAME, ERROR_FRAME_ID, EXTENDED, OWN, REMOTE

ACTIONS = tuple(FaultAction)
_pack_record = shm.RECORD.pack_into
_monotonic_ns = time.monotonic_ns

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
            r["data"], shm.DATA_SIZE, WAKES, LOCKSTEP, h.clock_words.offset,
            sl.receive_own.offset, sl.nfilters.offset, sl.nwake.offset, sl.segments.offset, sl.filters.offset,
            sl.wake.offset, ctypes.sizeof(shm.Filter), shm.Filter.can_id.offset, shm.Filter.can_mask.offset,
            shm.Filter.extended.offset, ACCEPT_ALL, ACTIVE, OWN, EXTENDED)


if _native is not None:
    _native.configure(_native_layout())

Filters = Sequence[tuple[int, int, bool | None]]
#: a routing target: (slot index, slot view, ring base offset, extra record flags)
Target = tuple[int, Slot, int, int]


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


class _OrderParts(dict[tuple[int, int, int], tuple[Any, str]]):
    """(sender slot, identifier, record flags) -> (arbitration priority, sender name): the middle of the
    lock-step order's key (hil.bus.ring), made once per routing generation instead of once per frame."""

    def __init__(self, shared: SharedBus) -> None:
        super().__init__()
        self.shared = shared

    def __missing__(self, key: tuple[int, int, int]) -> tuple[Any, str]:
        sender, arb, flags = key
        part = self[key] = (priority(arb, bool(flags & EXTENDED), bool(flags & REMOTE)), self.shared.name_of(sender))
        return part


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
        self.order_parts = _OrderParts(self)  # built from _names: cleared with it
        self._order_generation = -1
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
            self.order_parts.clear()
            self._order_generation = gen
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

    def fresh_order(self) -> None:
        """The lock-step order's parts for the routing generation now: a sender's slot may be another
        client's since they were made (no lock needed: they are caches of names written before the
        generation moved). The fast path sends without :meth:`refresh`, so a receiver asks here."""
        gen = self.header.generation
        if gen != self._order_generation:
            self._order_generation = gen
            self._names.clear()
            self.order_parts.clear()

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

    def match_fault(self, arb: int, extended: bool, sender: str, segment: int) -> tuple[FaultAction, int] | None:
        header = self.header
        for rule in header.rules:
            if not rule.active:
                continue
            if rule.segment >= 0 and rule.segment != segment:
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


