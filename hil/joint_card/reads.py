"""What a card reads from the global memory at each sample: the host's commands of every axis (written
at T/2) and the other cards' exchange entries (their previous sample either way, docs/card.md), each a
checked record (hil.memory.records), read as one :class:`~hil.memory.records.RecordGroup`."""

from __future__ import annotations

import logging
from typing import Any

from hil.joint_card.status import CardStats
from hil.memory import ConsistencyError, GlobalMemory
from hil.memory.records import RecordGroup

log = logging.getLogger("hil.card")


class SampleReads:
    """One sample's commands and exchange entries as one flat tuple of raw values (:meth:`read`), or the
    last ones read when a record fails its check for 50 ms (its writer died in the middle of a write, or
    a raw store bypassed the protocol): the card holds them as the card of a host that stopped writing
    would; the next whole write repairs it.

    ``commands[n]`` is where axis ``n + 1``'s command block starts in the tuple (its field ``name`` at
    ``commands[n] + command_fields[name]``, the block's own declaration); ``exchanges`` holds ``(n, start)``
    of every other card's exchange entry (its fields at ``exchange_fields``).
    """

    def __init__(self, memory: GlobalMemory, index: int, axis: int, stats: CardStats) -> None:
        self.axis = axis
        self.stats = stats
        others = [n for n in range(memory.axes) if n != index]
        views = [memory.card(n).command for n in range(memory.axes)] + [memory.card(n).exchange for n in others]
        self._group = RecordGroup(views)
        self.command_fields: dict[str, int] = views[0].spec.index
        self.exchange_fields: dict[str, int] = memory.card(index).exchange.spec.index
        offsets = self._group.offsets
        self.commands: tuple[int, ...] = offsets[: memory.axes]
        self.exchanges: tuple[tuple[int, int], ...] = tuple(zip(others, offsets[memory.axes:], strict=True))
        self._last: tuple[Any, ...] | None = None

    def read(self) -> tuple[Any, ...]:
        try:
            values = self._group.read()
        except ConsistencyError as exc:
            if self._last is None:
                raise  # nothing read before: no command to hold
            self.stats.stale_reads += 1
            if self.stats.stale_reads == 1:
                log.warning("card %d: %s; holding the last commands read", self.axis, exc)
            return self._last
        self._last = values
        return values
