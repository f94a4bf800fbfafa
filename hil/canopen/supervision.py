"""The heartbeat consumer (CiA 301 §7.2.8.3.2.2, object 0x1016), for :class:`~hil.canopen.node.CanopenSlave`.

0x1016 sub n holds ``node id << 16 | consumer time [ms]`` (0 = unused). Monitoring of a node starts
with the first heartbeat received from it (so a node that never sent one is never missed) and each
heartbeat restarts it; when none comes within the consumer time the slave's profile reacts once
(``_on_heartbeat_timeout``) and the next heartbeat arms it again. One node may be monitored by one
entry only: a second one is refused with 0x06040043 (CiA 301). All times are bus time (``now``), so
the consumer is deterministic in lock-step.
"""

from __future__ import annotations

import math

from hil.canopen.errors import AbortCode, SdoAbort
from hil.canopen.od import Entry, ObjectDictionary, ObjectStore
from hil.canopen.protocol import NODE_ID_MAX, NODE_ID_MIN, CommObject, FunctionCode

CONSUMER_HEARTBEAT = int(CommObject.CONSUMER_HEARTBEAT)
HEARTBEAT_COB = int(FunctionCode.HEARTBEAT)
NODE_SHIFT, TIME_MASK = 16, 0xFFFF


def consumer_word(node_id: int, time_ms: int) -> int:
    """The 0x1016 entry that monitors ``node_id`` with ``time_ms``."""
    return node_id << NODE_SHIFT | time_ms


class HeartbeatConsumer:
    """The consumed heartbeats: COB-ID -> [node id, consumer time s, deadline (inf: not armed)]."""

    def __init__(self) -> None:
        self.table: dict[int, list[float]] = {}
        self.lost: set[int] = set()  # nodes whose heartbeat timed out and has not come back

    @property
    def cobs(self) -> tuple[int, ...]:
        return tuple(self.table)

    def compile(self, od: ObjectDictionary, store: ObjectStore) -> bool:
        """Rebuild from 0x1016 (if declared); an unchanged entry keeps its timer. True if the set of
        monitored nodes changed (the acceptance filter must follow)."""
        table: dict[int, list[float]] = {}
        if CONSUMER_HEARTBEAT in od:
            for entry in od.obj(CONSUMER_HEARTBEAT).entries[1:]:
                word = store.get_int(*entry.key)
                node, period = (word >> NODE_SHIFT) & 0xFF, (word & TIME_MASK) / 1000.0
                if period and NODE_ID_MIN <= node <= NODE_ID_MAX:
                    old = self.table.get(HEARTBEAT_COB + node)
                    table[HEARTBEAT_COB + node] = [node, period, old[2] if old and old[1] == period else math.inf]
        changed = table.keys() != self.table.keys()
        self.table = table
        self.lost &= {int(c[0]) for c in table.values()}
        return changed

    @staticmethod
    def check_write(od: ObjectDictionary, store: ObjectStore, entry: Entry, value: int) -> None:
        """Refuse (0x06040043) a second entry for a node another entry already monitors."""
        node = (value >> NODE_SHIFT) & 0xFF
        if not value & TIME_MASK or not node:
            return
        for other in od.obj(CONSUMER_HEARTBEAT).entries[1:]:
            word = store.get_int(*other.key)
            if other.subindex != entry.subindex and word & TIME_MASK and (word >> NODE_SHIFT) & 0xFF == node:
                raise SdoAbort(AbortCode.GENERAL_INCOMPATIBILITY,
                               f"node {node} is already monitored by 0x{CONSUMER_HEARTBEAT:04X}:{other.subindex:02X}")

    def received(self, cob: int, now: float) -> bool:
        """A heartbeat (or boot-up) of a consumed node: (re)start its timer. True if it had been lost."""
        consumed = self.table[cob]
        consumed[2] = now + consumed[1]
        node = int(consumed[0])
        if node in self.lost:
            self.lost.discard(node)
            return True
        return False

    def deadline(self) -> float | None:
        due = min((c[2] for c in self.table.values()), default=math.inf)
        return None if due == math.inf else due

    def expired(self, now: float, eps: float) -> list[int]:
        """The nodes whose heartbeat is overdue at ``now``; each is disarmed until its next heartbeat."""
        lost = []
        for consumed in self.table.values():
            if now + eps >= consumed[2]:
                consumed[2] = math.inf
                lost.append(int(consumed[0]))
        self.lost.update(lost)
        return lost

    def disarm(self) -> None:
        for consumed in self.table.values():
            consumed[2] = math.inf
