"""What a card reads from the global memory at each sample: the host's commands of every axis (written
at T/2) and the other cards' exchange entries (their previous sample either way, docs/card.md), each a
checked record (hil.memory.records)."""

from __future__ import annotations

import logging

from hil.joint_card.status import CardStats
from hil.memory import ConsistencyError, GlobalMemory, Snapshot

log = logging.getLogger("hil.card")

Reads = tuple[list[Snapshot], list[tuple[int, Snapshot]]]


class SampleReads:
    """One sample's commands and exchange entries, or the last ones read when a record fails its check
    for 50 ms (its writer died in the middle of a write, or a raw store bypassed the protocol): the
    card holds them as the card of a host that stopped writing would; the next whole write repairs it."""

    def __init__(self, memory: GlobalMemory, index: int, axis: int, stats: CardStats) -> None:
        self.axis = axis
        self.stats = stats
        self._commands = tuple(memory.card(n).command.read for n in range(memory.axes))
        self._others = tuple((n, memory.card(n).exchange.read) for n in range(memory.axes) if n != index)
        self._last: Reads | None = None

    def read(self) -> Reads:
        try:
            reads = ([read() for read in self._commands], [(n, read()) for n, read in self._others])
        except ConsistencyError as exc:
            if self._last is None:
                raise  # nothing read before: no command to hold
            self.stats.stale_reads += 1
            if self.stats.stale_reads == 1:
                log.warning("card %d: %s; holding the last commands read", self.axis, exc)
            return self._last
        self._last = reads
        return reads
