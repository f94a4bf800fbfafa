"""PDO communication and mapping objects (CiA 301 §7.4.7-8), declared from default mappings.

:func:`pdo_objects` declares 0x1400+n/0x1600+n (RPDO n+1) and 0x1800+n/0x1A00+n (TPDO n+1) for a
node type from its default mappings; :class:`PdoChannel` is one PDO compiled from the live values
(COB-ID, transmission type, mapped entries, a ``struct`` layout) so packing a TPDO or unpacking an
RPDO is one ``struct`` call per frame.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

from hil.canopen.od import Access, DataType, Entry, ObjectDef, ObjectDictionary, ObjectStore, Sub, record

RPDO_COMM = 0x1400
RPDO_MAP = 0x1600
TPDO_COMM = 0x1800
TPDO_MAP = 0x1A00
PDO_COUNT = 4  # RPDO1..4 and TPDO1..4, the CiA 301 pre-defined connection set
MAX_ENTRIES = 8
MAX_BITS = 64
COB_ID_INVALID = 1 << 31
COB_ID_NO_RTR = 1 << 30
COB_ID_EXTENDED = 1 << 29
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
SYNCHRONOUS_MAX = 240
EVENT_TYPES = (254, 255)
VALID_TRANS_TYPES = frozenset([*range(SYNCHRONOUS_MAX + 1), *EVENT_TYPES])


class Direction(Enum):
    RX = "RPDO"
    TX = "TPDO"

    @property
    def comm_base(self) -> int:
        return RPDO_COMM if self is Direction.RX else TPDO_COMM

    @property
    def map_base(self) -> int:
        return RPDO_MAP if self is Direction.RX else TPDO_MAP


@dataclass(frozen=True)
class PdoDefault:
    """The factory setting of one PDO: enabled or not, transmission type, mapped (index, subindex)."""

    entries: tuple[tuple[int, int], ...] = ()
    enabled: bool = False
    trans_type: int = 1
    event_timer: int = 0  # ms, TPDOs with transmission type 254/255 only


def pdo_number(index: int) -> tuple[Direction, bool, int] | None:
    """(direction, is_mapping, number 1..) of a PDO parameter index, None for other indices."""
    for direction in Direction:
        for is_map, base in ((False, direction.comm_base), (True, direction.map_base)):
            if base <= index < base + PDO_COUNT:
                return direction, is_map, index - base + 1
    return None


def pdo_objects(
    od_entries: dict[tuple[int, int], Entry],
    rpdos: Sequence[PdoDefault],
    tpdos: Sequence[PdoDefault],
) -> list[ObjectDef]:
    """The communication and mapping objects of RPDO1..4 and TPDO1..4 with these defaults.

    ``od_entries`` are the node's application entries, to compute each mapping word (and to
    reject a default that maps something missing or not mappable, at import time).
    """
    objects: list[ObjectDef] = []
    for direction, defaults, bases in ((Direction.RX, rpdos, RPDO_BASES), (Direction.TX, tpdos, TPDO_BASES)):
        padded = list(defaults) + [PdoDefault()] * (PDO_COUNT - len(defaults))
        for n, default in enumerate(padded[:PDO_COUNT]):
            cob = bases[n] | (0 if default.enabled else COB_ID_INVALID)
            subs = [
                Sub("COB-ID", DataType.UNSIGNED32, Access.RW, cob, node_relative=True,
                    description="bit 31 = PDO not valid; 11-bit CAN-ID in bits 10..0"),
                Sub("Transmission type", DataType.UNSIGNED8, Access.RW, default.trans_type,
                    description="1..240 = synchronous every n-th SYNC, 0 = acyclic synchronous, 254/255 = event"),
            ]
            if direction is Direction.TX:
                subs += [
                    Sub("Inhibit time", DataType.UNSIGNED16, Access.RW, 0, unit="100 us"),
                    Sub("Event timer", DataType.UNSIGNED16, Access.RW, default.event_timer, unit="ms",
                        subindex=5),
                ]
            objects.append(record(direction.comm_base + n, f"{direction.value}{n + 1} communication parameter", subs))
            words: list[int] = []
            for key in default.entries:
                entry = od_entries.get(key)
                if entry is None or not entry.pdo_mappable:
                    raise ValueError(f"{direction.value}{n + 1} default maps 0x{key[0]:04X}:{key[1]:02X}, not mappable")
                words.append(entry.mapping_word)
            words += [0] * (MAX_ENTRIES - len(words))
            maps = [
                Sub(f"Mapped object {i + 1}", DataType.UNSIGNED32, Access.RW, word,
                    description="index << 16 | subindex << 8 | length in bits")
                for i, word in enumerate(words)
            ]
            obj = record(direction.map_base + n, f"{direction.value}{n + 1} mapping parameter", maps,
                         count_access=Access.RW, count_high=MAX_ENTRIES)
            # sub 0 counts the default's mapped entries, not the highest subindex
            count = obj.entries[0]
            count = Entry(count.index, 0, count.name, count.dtype, count.access, len(default.entries),
                          low=0, high=MAX_ENTRIES)
            objects.append(ObjectDef(obj.index, obj.name, obj.kind, (count, *obj.entries[1:])))
    return objects


@dataclass
class PdoChannel:
    """One PDO compiled from the store: what the node needs per frame."""

    direction: Direction
    number: int
    cob_id: int = 0
    valid: bool = False
    trans_type: int = 1
    event_timer: int = 0
    entries: list[Entry] = field(default_factory=list)
    layout: struct.Struct = field(default_factory=lambda: struct.Struct("<"))
    sync_count: int = 0
    latched: tuple[object, ...] | None = None  # received synchronous RPDO data, applied on SYNC
    last_sent: bytes | None = None
    next_event: float = 0.0

    @property
    def name(self) -> str:
        return f"{self.direction.value}{self.number}"

    @property
    def size(self) -> int:
        return self.layout.size

    @property
    def synchronous(self) -> bool:
        return self.trans_type <= SYNCHRONOUS_MAX

    def compile(self, store: ObjectStore, od: ObjectDictionary) -> None:
        comm = self.direction.comm_base + self.number - 1
        mapping = self.direction.map_base + self.number - 1
        cob = store.get_int(comm, 1)
        self.valid = not cob & COB_ID_INVALID
        self.cob_id = cob & 0x7FF
        self.trans_type = store.get_int(comm, 2)
        self.event_timer = store.get_int(comm, 5) if (comm, 5) in store.values else 0
        self.entries = []
        fmt = "<"
        for sub in range(1, store.get_int(mapping, 0) + 1):
            word = store.get_int(mapping, sub)
            if word == 0:
                continue
            entry = od.entry(word >> 16, (word >> 8) & 0xFF)
            self.entries.append(entry)
            fmt += entry.dtype.fmt or ""
        self.layout = struct.Struct(fmt)
        self.sync_count = 0
        self.latched = None
        self.last_sent = None

    def pack(self, store: ObjectStore) -> bytes:
        values = store.values
        return self.layout.pack(*[values[e.key] for e in self.entries])

    def unpack(self, data: bytes) -> tuple[object, ...]:
        return self.layout.unpack(data)
