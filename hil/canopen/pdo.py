"""PDO communication and mapping objects (CiA 301 §7.4.7-8), declared from default mappings.

:func:`pdo_objects` declares 0x1400+n/0x1600+n (RPDO n+1) and 0x1800+n/0x1A00+n (TPDO n+1) for a
node type from its default mappings; :class:`PdoChannel` is one PDO compiled from the live values
(COB-ID, transmission type, mapped entries, a ``struct`` layout, the store keys fetched by one
``itemgetter``, a TPDO's frame) so packing a TPDO or unpacking an RPDO is one ``struct`` call per
frame, and a TPDO goes out in the same :class:`can.Message` every time.

:class:`PdoSet` is the peer's side of the same declaration: the codec of a node type's default
PDOs (:class:`PdoLayout` per PDO: COB-ID base, transmission type, mapped entries, ``struct``),
derived from the defaults and the object dictionary, so a master (the joint card, the conformance
suite, the load figure) never restates a layout. A node type may declare alternative default
sets (e.g. a CAN FD set) selected by one of its objects: :func:`register_pdo_sets`.

Transmission types (0x1400/0x1800 sub 2), as this stack implements them:

* 1..240, synchronous: a TPDO on every n-th SYNC; an RPDO's data is applied at the next SYNC;
* 0, acyclic synchronous: a TPDO at SYNC when its data changed;
* 254, event-driven (manufacturer-specific event): a TPDO when its event timer (sub 5, ms)
  elapses, the first one at the first SYNC after entering OPERATIONAL (so it carries data the
  application computed at a SYNC); an RPDO is applied on receipt;
* 255, event-driven (device-profile event, CiA 402: a mapped object changed): a TPDO whenever its
  data differs from the last one sent (checked after every received frame, every SYNC and every
  timer poll), and when its event timer elapses; an RPDO is applied on receipt.

For 254/255 the inhibit time (sub 3, 100 us) is the least time between two transmissions of the
TPDO: an event within it is sent when it ends (with the data of that moment); the event timer
restarts with every transmission.

RPDO deadline monitoring (CiA 301 §7.5.2.35, 0x1400+n sub 5, ms): armed by each RPDO received in
OPERATIONAL (so never by a master that uses SDO only, nor in PRE-OPERATIONAL), disarmed when the node
leaves OPERATIONAL or the PDO is reconfigured; when no RPDO comes within the event time the node
calls its profile's reaction once (:meth:`hil.canopen.node.CanopenSlave._on_rpdo_timeout`) and waits
for the next RPDO to arm it again. The SYNC start value is not implemented (not declared).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from operator import itemgetter

import can

from hil.canopen.od import Access, DataType, Entry, ObjectDef, ObjectDictionary, ObjectStore, Sub, Value, record
from hil.canopen.protocol import COB_ID_MASK, RPDO_BASES, TPDO_BASES

RPDO_COMM = 0x1400
RPDO_MAP = 0x1600
TPDO_COMM = 0x1800
TPDO_MAP = 0x1A00
PDO_COUNT = 4  # RPDO1..4 and TPDO1..4, the CiA 301 pre-defined connection set
MAX_ENTRIES = 8
MAX_BITS = 64  # a classical CAN frame
MAX_FD_BITS = 512  # a CAN FD frame (64 bytes)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)  # CAN FD data lengths
COB_ID_INVALID = 1 << 31
COB_ID_NO_RTR = 1 << 30
COB_ID_EXTENDED = 1 << 29
SYNCHRONOUS_MAX = 240
ACYCLIC_SYNCHRONOUS = 0
EVENT_MANUFACTURER = 254  # event timer only
EVENT_PROFILE = 255  # on change of the mapped data, and the event timer
EVENT_TYPES = (EVENT_MANUFACTURER, EVENT_PROFILE)
INHIBIT_UNIT = 100e-6  # s: 0x1800 sub 3 counts 100 us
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
    event_timer: int = 0  # ms: a TPDO of type 254/255: its event timer; an RPDO: its deadline monitoring
    inhibit_time: int = 0  # 100 us, TPDOs with transmission type 254/255 only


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
        if len(defaults) > PDO_COUNT:
            raise ValueError(f"{len(defaults)} default {direction.value}s, at most {PDO_COUNT}")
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
                    Sub("Inhibit time", DataType.UNSIGNED16, Access.RW, default.inhibit_time, unit="100 us",
                        description="types 254/255: least time between two transmissions"),
                    Sub("Event timer", DataType.UNSIGNED16, Access.RW, default.event_timer, unit="ms",
                        subindex=5, description="types 254/255: a transmission when this elapses, 0 = off"),
                ]
            else:
                subs.append(Sub("Event timer", DataType.UNSIGNED16, Access.RW, default.event_timer, unit="ms",
                                subindex=5, description="deadline monitoring: the reaction when no RPDO comes within "
                                                        "this after the last one (armed by the first); 0 = off"))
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


class _Named:
    """What a live PDO channel and a declared PDO layout both say of themselves."""

    direction: Direction
    number: int
    layout: struct.Struct

    @property
    def name(self) -> str:
        return f"{self.direction.value}{self.number}"

    @property
    def size(self) -> int:
        return self.layout.size


Packer = Callable[[Mapping[tuple[int, int], Value]], bytes]
Getter = Callable[[Mapping[tuple[int, int], Value]], object]


def packer(layout: struct.Struct, keys: Sequence[tuple[int, int]]) -> Packer:
    """``values -> layout.pack(values[k] for k in keys)``, built once: one ``itemgetter`` and one
    ``struct`` call per frame."""
    pack = layout.pack
    if not keys:
        return lambda values: pack()
    get = itemgetter(*keys)
    if len(keys) == 1:  # itemgetter of one key returns the value itself, not a tuple
        return lambda values: pack(get(values))
    return lambda values: pack(*get(values))


def getter(keys: Sequence[tuple[int, int]]) -> Getter:
    """``values -> the mapped values`` (one ``itemgetter``: a tuple, the value itself for one key, () for
    none), to tell whether a TPDO's data changed without packing it."""
    if not keys:
        return lambda values: ()
    return itemgetter(*keys)


@dataclass
class PdoChannel(_Named):
    """One PDO compiled from the store: what the node needs per frame.

    A TPDO's :attr:`frame` is built once per compilation and sent with new data each time (every
    bus serialises or copies a frame before ``send`` returns; a collector that keeps frames copies)."""

    direction: Direction
    number: int
    cob_id: int = 0
    valid: bool = False
    trans_type: int = 1
    event_timer: int = 0
    inhibit_time: int = 0
    entries: list[Entry] = field(default_factory=list)
    layout: struct.Struct = field(default_factory=lambda: struct.Struct("<"))
    sync_count: int = 0
    latched: tuple[int | float, ...] | None = None  # received synchronous RPDO data, applied on SYNC
    last_sent: bytes | None = None
    # (mapped values, the data they packed to): a type-255 TPDO whose values equal these and whose
    # last_sent is that very data has not changed, so the check after every frame need not pack it
    seen: tuple[object, bytes] | None = field(default=None, repr=False, compare=False)
    next_event: float = 0.0  # event timer: the next transmission (types 254/255)
    inhibit_until: float = 0.0  # no transmission before this (types 254/255)
    pending: bool = False  # an event came during the inhibit time: send when it ends
    deadline: float = math.inf  # an RPDO's deadline monitoring: the next RPDO is due before this
    event_s: float = 0.0  # event_timer in seconds
    keys: tuple[tuple[int, int], ...] = ()  # the mapped entries' store keys, in mapping order
    pack_values: Packer = field(default=lambda values: b"", repr=False, compare=False)  # store values -> data
    mapped_values: Getter = field(default=lambda values: (), repr=False, compare=False)  # store values -> mapped
    # compiled copies of what the per-frame path reads (plain attributes: a property is a call)
    nbytes: int = 0  # layout.size
    on_sync: bool = True  # synchronous: an RPDO's data waits for SYNC
    exact: bool = True  # no REAL mapped: equal values pack to equal data (0.0 == -0.0 packs two ways)
    frame: can.Message | None = field(default=None, repr=False, compare=False)  # a valid TPDO's frame

    @property
    def synchronous(self) -> bool:
        return self.trans_type <= SYNCHRONOUS_MAX

    @property
    def event_driven(self) -> bool:
        return self.trans_type in EVENT_TYPES

    def compile(self, store: ObjectStore, od: ObjectDictionary) -> None:
        comm = self.direction.comm_base + self.number - 1
        mapping = self.direction.map_base + self.number - 1
        cob = store.get_int(comm, 1)
        self.valid = not cob & COB_ID_INVALID
        self.cob_id = cob & COB_ID_MASK
        self.trans_type = store.get_int(comm, 2)
        self.event_timer = store.get_int(comm, 5) if (comm, 5) in store.values else 0
        self.inhibit_time = store.get_int(comm, 3) if (comm, 3) in store.values else 0
        self.event_s = self.event_timer / 1000.0
        self.deadline = math.inf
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
        self.keys = tuple(e.key for e in self.entries)
        self.pack_values = packer(self.layout, self.keys)
        self.mapped_values = getter(self.keys)
        self.nbytes = self.layout.size
        self.on_sync = self.synchronous
        self.exact = all(e.dtype.is_integer for e in self.entries)
        self.seen = None
        self.frame = None
        if self.valid and self.direction is Direction.TX:
            fd = self.size > MAX_BITS // 8
            self.frame = can.Message(arbitration_id=self.cob_id, data=bytes(fd_length(self.size) if fd else self.size),
                                     is_extended_id=False, is_fd=fd, bitrate_switch=fd)
        self.sync_count = 0
        self.latched = None
        self.last_sent = None
        self.inhibit_until = 0.0
        self.pending = False

    def pack(self, store: ObjectStore) -> bytes:
        return self.pack_values(store.values)

    def unpack(self, data: bytes) -> tuple[object, ...]:
        return self.layout.unpack(data)


def fd_length(size: int) -> int:
    """The CAN FD data length that carries ``size`` bytes (the frame is padded with zeros)."""
    for length in FD_LENGTHS:
        if length >= size:
            return length
    raise ValueError(f"{size} bytes do not fit a CAN FD frame")


@dataclass(frozen=True)
class PdoLayout(_Named):
    """One default PDO of a node type, as a peer encodes or decodes it."""

    direction: Direction
    number: int
    base: int  # COB-ID without the node id
    trans_type: int
    event_timer: int  # ms
    inhibit_time: int  # 100 us
    entries: tuple[Entry, ...]
    layout: struct.Struct


    @property
    def fd(self) -> bool:
        """More than 8 bytes: a CAN FD frame (padded to the next FD length)."""
        return self.size > MAX_BITS // 8

    @property
    def frame_size(self) -> int:
        return fd_length(self.size) if self.fd else self.size

    @property
    def keys(self) -> tuple[tuple[int, int], ...]:
        return tuple(e.key for e in self.entries)

    @property
    def synchronous(self) -> bool:
        return self.trans_type <= SYNCHRONOUS_MAX

    def cob_id(self, node_id: int) -> int:
        return self.base + node_id

    def position(self, index: int, subindex: int = 0) -> int:
        """Where ``index:subindex`` is in the tuple :meth:`unpack` returns (KeyError if not mapped)."""
        try:
            return self.keys.index((index, subindex))
        except ValueError:
            raise KeyError(f"{self.name} does not map 0x{index:04X}:{subindex:02X}") from None

    def pack(self, *values: int | float) -> bytes:
        data = self.layout.pack(*values)
        return data.ljust(self.frame_size, b"\x00") if self.fd else data

    def unpack(self, data: bytes | bytearray) -> tuple[int | float, ...]:
        """The mapped values in mapping order (``data`` may be longer: FD padding)."""
        return self.layout.unpack_from(data, 0)

    def decode(self, data: bytes | bytearray) -> dict[tuple[int, int], int | float]:
        return dict(zip(self.keys, self.unpack(data), strict=True))

    def encode(self, values: Mapping[tuple[int, int], int | float]) -> bytes:
        """From values by (index, subindex); unmapped ones are ignored, missing ones are 0."""
        return self.pack(*[values.get(k, 0) for k in self.keys])

    def message(self, node_id: int, *values: int | float) -> can.Message:
        """A frame of this PDO (reuse it: set ``msg.data`` per send instead of building a new one)."""
        data = self.pack(*values) if values else bytes(self.frame_size)
        return can.Message(arbitration_id=self.cob_id(node_id), data=data, is_extended_id=False,
                           is_fd=self.fd, bitrate_switch=self.fd)


@dataclass(frozen=True)
class PdoSet:
    """A node type's default PDOs as its peers see them: the codec derived from the declaration."""

    name: str
    rpdos: tuple[PdoLayout, ...]
    tpdos: tuple[PdoLayout, ...]
    description: str = ""
    defaults: tuple[tuple[PdoDefault, ...], tuple[PdoDefault, ...]] = ((), ())

    @classmethod
    def build(cls, name: str, od_entries: Mapping[tuple[int, int], Entry], rpdos: Sequence[PdoDefault],
              tpdos: Sequence[PdoDefault], description: str = "") -> PdoSet:
        """The enabled PDOs of these defaults; an unmappable or oversized default raises ValueError."""
        built: dict[Direction, list[PdoLayout]] = {Direction.RX: [], Direction.TX: []}
        for direction, defaults, bases in ((Direction.RX, rpdos, RPDO_BASES), (Direction.TX, tpdos, TPDO_BASES)):
            if len(defaults) > PDO_COUNT:
                raise ValueError(f"{name}: {len(defaults)} default {direction.value}s, at most {PDO_COUNT}")
            for n, default in enumerate(defaults):
                if not default.enabled:
                    continue
                entries = []
                for key in default.entries:
                    entry = od_entries.get(key)
                    if entry is None or not entry.pdo_mappable:
                        raise ValueError(f"{name} {direction.value}{n + 1} maps 0x{key[0]:04X}:{key[1]:02X}, "
                                         "not mappable")
                    entries.append(entry)
                layout = struct.Struct("<" + "".join(e.dtype.fmt or "" for e in entries))
                if 8 * layout.size > MAX_FD_BITS:
                    raise ValueError(f"{name} {direction.value}{n + 1}: {layout.size} bytes do not fit a PDO")
                if default.trans_type not in VALID_TRANS_TYPES:
                    raise ValueError(f"{name} {direction.value}{n + 1}: transmission type {default.trans_type}")
                built[direction].append(PdoLayout(direction, n + 1, bases[n], default.trans_type, default.event_timer,
                                                  default.inhibit_time, tuple(entries), layout))
        return cls(name, tuple(built[Direction.RX]), tuple(built[Direction.TX]), description,
                   (tuple(rpdos), tuple(tpdos)))

    @property
    def pdos(self) -> tuple[PdoLayout, ...]:
        return self.rpdos + self.tpdos

    @property
    def fd(self) -> bool:
        return any(p.fd for p in self.pdos)

    def mapping(self, direction: Direction, index: int, subindex: int = 0) -> PdoLayout:
        """The PDO of ``direction`` that maps ``index:subindex`` (KeyError if none does)."""
        for pdo in self.rpdos if direction is Direction.RX else self.tpdos:
            if (index, subindex) in pdo.keys:
                return pdo
        raise KeyError(f"{self.name}: no {direction.value} maps 0x{index:04X}:{subindex:02X}")

    def rpdo(self, index: int, subindex: int = 0) -> PdoLayout:
        return self.mapping(Direction.RX, index, subindex)

    def tpdo(self, index: int, subindex: int = 0) -> PdoLayout:
        return self.mapping(Direction.TX, index, subindex)

    def by_name(self, name: str) -> PdoLayout:
        for pdo in self.pdos:
            if pdo.name == name:
                return pdo
        raise KeyError(f"{self.name}: no {name}")

    def store_values(self, od: ObjectDictionary, node_id: int) -> dict[tuple[int, int], int]:
        """The communication and mapping values (0x1400.. 0x1A03) that install this set in a node."""
        entries = {e.key: e for e in od.entries()}
        values: dict[tuple[int, int], int] = {}
        for obj in pdo_objects(entries, *self.defaults):
            for entry in obj.entries:
                default = entry.default_for(node_id)
                assert isinstance(default, int)
                values[entry.key] = default
        return values


@dataclass(frozen=True)
class PdoSets:
    """A node type's alternative default PDO sets, chosen by the value of one of its objects."""

    selector: tuple[int, int]  # the object whose value picks the set (applied at every reset)
    sets: Mapping[int, PdoSet]
    default: int = 0

    def for_value(self, value: int) -> PdoSet:
        return self.sets.get(value, self.sets[self.default])


_REGISTRY: dict[str, PdoSets] = {}


def register_pdo_sets(od: ObjectDictionary, sets: PdoSets) -> None:
    """Declare the alternative PDO sets of a node type (once, where its dictionary is declared)."""
    if od.name in _REGISTRY:
        raise ValueError(f"PDO sets of {od.name!r} already registered")
    if sets.default not in sets.sets:
        raise ValueError(f"{od.name}: default PDO set {sets.default} not declared")
    od.entry(*sets.selector)  # the selector must exist
    _REGISTRY[od.name] = sets


def pdo_sets_for(od: ObjectDictionary) -> PdoSets | None:
    return _REGISTRY.get(od.name)
