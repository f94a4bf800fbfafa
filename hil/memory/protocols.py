"""The protocols built on records: the doorbell mailboxes and the logging ring (docs/memory.md).

Both reach their records only through the views' named fields (``snapshot.count``,
``view.write(head=...)``), so reordering a declared block cannot silently break them.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

from hil.memory import layout as L
from hil.memory.errors import ArgumentError, ConsistencyError
from hil.memory.records import MASK32, READ_TIMEOUT, RecordView, RecordWriter
from hil.memory.values import count_arg, seconds_arg
from hil.memory.views import MemoryHost, Snapshot


class Message(NamedTuple):
    code: int
    arg: int
    value: int
    number: int  #: sender's message count when taken
    missed: int  #: messages overwritten before this one was taken


class Mailbox:
    """A dual-port-RAM style mailbox pair of one card, seen from one side.

    ``send`` writes the outgoing mailbox and rings its doorbell (wakes the other side); the other
    side's flag is raised while the sender's count differs from the receiver's ack; ``take`` reads
    the incoming message and clears the flag; ``wait`` sleeps until a message arrives.
    """

    def __init__(self, mem: MemoryHost, card: int, outgoing: RecordView, incoming: RecordView) -> None:
        self.card = card
        self.outgoing = outgoing
        self.incoming = incoming
        self._mem = mem

    @property
    def pending(self) -> bool:
        """The doorbell flag: a message from the other side not yet taken."""
        inc: Any = self.incoming.read()
        return bool(inc.count != self.outgoing.read().ack)

    def send(self, code: int, arg: int = 0, value: int = 0) -> int:
        """Write the outgoing mailbox and ring the doorbell; returns the message number."""
        out = self.outgoing
        mine: Any = out.read()
        count = (mine.count + 1) & MASK32
        out.write(count=count, code=code, arg=arg, value=value)  # checked like every write; a doorbell: wakes
        return count

    def take(self) -> Message | None:
        """The incoming message if its flag is raised (clearing it), else None."""
        inc: Any = self.incoming.read()  # Any: the field "count" shadows tuple.count for the type checker
        out = self.outgoing
        ack = out.read().ack
        if inc.count == ack:
            return None
        out.write_quiet(ack=inc.count)  # the ack wakes nobody: no one waits for it
        return Message(inc.code, inc.arg, inc.value, inc.count, (inc.count - ack - 1) & MASK32)

    def wait(self, timeout: float, spin: float = 0.0) -> Message | None:
        """The next message, or None after ``timeout`` seconds; sleeps in the kernel meanwhile.

        ``spin`` > 0 first polls the doorbell word for up to that many seconds before sleeping:
        lower wake-up latency for messages expected soon, at the cost of a busy core meanwhile.
        """
        timeout = seconds_arg("timeout", timeout)
        spin = seconds_arg("spin", spin)
        inc = self.incoming
        seq_word = inc.seq_word
        now = time.monotonic()
        deadline = now + timeout
        spin_until = now + min(spin, timeout)
        while True:
            seen = seq_word()  # before the check: no lost wake-up
            msg = self.take()
            if msg is not None:
                return msg
            if spin > 0:
                while seq_word() == seen and time.monotonic() < spin_until:
                    pass
                if seq_word() != seen:
                    continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            inc.sleep_while(seen, remaining)


class LogRing:
    """One card's logging ring: the card appends every sample, the host drains."""

    def __init__(self, mem: MemoryHost, card: int) -> None:
        self.card = card
        self.card_side: RecordView = mem.view(f"card{card}.log_card")
        self.host_side: RecordView = mem.view(f"card{card}.log_host")
        self._mem = mem
        self._entries: list[RecordView | None] = [None] * L.LOG_ENTRIES
        self.capacity = L.LOG_ENTRIES

    def entry(self, slot: int) -> RecordView:
        """The record of one slot of the ring, 0..capacity - 1."""
        e = self._entries[count_arg("slot", slot, self.capacity - 1)]
        if e is None:
            e = self._entries[slot] = self._mem.view(f"log{self.card}[{slot}]")
        assert isinstance(e, RecordView)
        return e

    @property
    def head(self) -> int:
        return int(self.card_side.read().head)

    @property
    def tail(self) -> int:
        return int(self.host_side.read().tail)

    @property
    def overruns(self) -> int:
        return int(self.card_side.read().overruns)

    def __len__(self) -> int:
        return (self.head - self.tail) & MASK32

    def append(self, **fields: Any) -> bool:
        """Card side: log one entry; False (and overruns + 1) when the host has not drained."""
        if "index" in fields:
            raise ArgumentError(f"log{self.card}: the entry's index is kept by the ring")
        card = self.card_side.read()
        head = card.head
        if (head - self.host_side.read().tail) & MASK32 >= self.capacity:
            self.card_side.write(overruns=(card.overruns + 1) & MASK32)
            return False
        e = self._entries[head % self.capacity] or self.entry(head % self.capacity)
        e.overwrite(index=head, **fields)
        self.card_side.write(head=(head + 1) & MASK32)
        return True

    def appender(self) -> LogAppender:
        """The card side's per-sample writer of this ring (its only writer from then on)."""
        return LogAppender(self)

    def drain(self, limit: int | None = None) -> list[Snapshot]:
        """Host side: the entries written since the last drain, oldest first."""
        if limit is not None:
            limit = count_arg("limit", limit, MASK32)
        head = self.card_side.read().head
        tail = self.host_side.read().tail
        n = (head - tail) & MASK32
        if limit is not None:
            n = min(n, limit)
        out: list[Snapshot] = []
        for k in range(n):
            index = (tail + k) & MASK32
            view = self.entry(index % self.capacity)
            deadline = time.monotonic() + READ_TIMEOUT
            snap = view.read()
            while snap.index != index:  # the head became visible before the entry: re-read
                if time.monotonic() > deadline:
                    raise ConsistencyError(f"log{self.card}: entry {index} never appeared (found {snap.index})")
                time.sleep(0)
                snap = view.read()
            out.append(snap)
        if n:
            self.host_side.write(tail=(tail + n) & MASK32)
        return out



class LogAppender:
    """The card side of a :class:`LogRing`, per sample: what :meth:`LogRing.append` does, cheaper.

    The card is the only writer of its side of the ring, so the head and the overrun count are kept
    here (read once, when built); the host's tail only moves forward, so it is read again only when
    the ring looks full with the tail seen last. The entry's fields are set by name in
    :attr:`values` (:attr:`index`) and :meth:`append` stores them, with the next index, into the
    next slot: one :class:`RecordWriter` per slot, all sharing the one list of values.
    """

    def __init__(self, ring: LogRing) -> None:
        self._host_side = ring.host_side
        card = ring.card_side.read()
        self.head: int = card.head
        self.overruns: int = card.overruns
        self._tail: int = ring.host_side.read().tail
        self.capacity = ring.capacity
        self._slots = [RecordWriter(ring.entry(slot)) for slot in range(ring.capacity)]
        self.values = self._slots[0].values
        for slot in self._slots:
            slot.values = self.values
        self.index = self._slots[0].index
        self._entry_index = self.index["index"]
        self._card = RecordWriter(ring.card_side)
        self._head_at, self._overruns_at = self._card.index["head"], self._card.index["overruns"]
        self._card.values[self._head_at] = self.head
        self._card.values[self._overruns_at] = self.overruns

    def append(self) -> bool:
        """Log :attr:`values` as the next entry; False (and overruns + 1) when the host has not drained."""
        head = self.head
        if (head - self._tail) & MASK32 >= self.capacity:
            self._tail = self._host_side.read().tail
            if (head - self._tail) & MASK32 >= self.capacity:
                self.overruns = (self.overruns + 1) & MASK32
                self._store_card()
                return False
        self.values[self._entry_index] = head
        self._slots[head % self.capacity].store()
        self.head = head = (head + 1) & MASK32
        card = self._card
        card.values[self._head_at] = head
        card.store()
        return True

    def _store_card(self) -> None:
        card = self._card
        card.values[self._head_at] = self.head
        card.values[self._overruns_at] = self.overruns
        card.store()
