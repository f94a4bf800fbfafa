"""The object dictionary, declared once as data.

An :class:`ObjectDictionary` is a validated list of :class:`ObjectDef` (VAR, ARRAY or RECORD), each
holding :class:`Entry` declarations: index, subindex, name, data type, access, PDO-mappable,
default, limits, unit and description. The SDO server, the PDO engine, the EDS generator and the
DBC generator all read the same declaration; :class:`ObjectStore` holds one node's live values.

Validation happens when the dictionary is built (at import time of the module that declares it):
duplicate indices or subindices, defaults outside their limits or of the wrong type, mappable
entries of variable size, and sub 0 of arrays/records that does not count the entries all raise
:class:`~hil.canopen.errors.OdDeclarationError`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from enum import Enum, IntEnum

from hil.canopen.errors import AbortCode, OdDeclarationError, SdoAbort

Value = int | float | str | bytes


class DataType(IntEnum):
    """CiA 301 static data types (the numbers are the EDS ``DataType`` codes)."""

    BOOLEAN = 0x01
    INTEGER8 = 0x02
    INTEGER16 = 0x03
    INTEGER32 = 0x04
    UNSIGNED8 = 0x05
    UNSIGNED16 = 0x06
    UNSIGNED32 = 0x07
    REAL32 = 0x08
    VISIBLE_STRING = 0x09
    OCTET_STRING = 0x0A
    DOMAIN = 0x0F
    REAL64 = 0x11
    INTEGER64 = 0x15
    UNSIGNED64 = 0x1B

    @property
    def fmt(self) -> str | None:
        """The struct format character, None for variable-length types."""
        return _FORMATS.get(self)

    @property
    def size(self) -> int | None:
        """Size in bytes, None for variable-length types."""
        fmt = self.fmt
        return None if fmt is None else struct.calcsize("<" + fmt)

    @property
    def bits(self) -> int:
        size = self.size
        if size is None:
            raise OdDeclarationError(f"{self.name} has no fixed size")
        return 8 * size

    @property
    def is_integer(self) -> bool:
        return self.fmt is not None and self not in (DataType.REAL32, DataType.REAL64)

    @property
    def is_float(self) -> bool:
        return self in (DataType.REAL32, DataType.REAL64)

    @property
    def is_signed(self) -> bool:
        return self in (DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32, DataType.INTEGER64)

    @property
    def range(self) -> tuple[int, int] | None:
        """The representable integer range, None for non-integers."""
        if not self.is_integer:
            return None
        if self is DataType.BOOLEAN:
            return 0, 1
        bits = self.bits
        if self.is_signed:
            return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        return 0, (1 << bits) - 1


_FORMATS: dict[DataType, str] = {
    DataType.BOOLEAN: "B",
    DataType.INTEGER8: "b",
    DataType.INTEGER16: "h",
    DataType.INTEGER32: "i",
    DataType.UNSIGNED8: "B",
    DataType.UNSIGNED16: "H",
    DataType.UNSIGNED32: "I",
    DataType.REAL32: "f",
    DataType.REAL64: "d",
    DataType.INTEGER64: "q",
    DataType.UNSIGNED64: "Q",
}


class Access(Enum):
    """CiA 301 access types, with their EDS spelling as value."""

    RO = "ro"
    WO = "wo"
    RW = "rw"
    CONST = "const"

    @property
    def readable(self) -> bool:
        return self is not Access.WO

    @property
    def writable(self) -> bool:
        return self in (Access.RW, Access.WO)


class ObjectKind(IntEnum):
    """EDS ``ObjectType`` codes."""

    VAR = 0x7
    ARRAY = 0x8
    RECORD = 0x9


@dataclass(frozen=True, slots=True)
class Entry:
    """One addressable value: ``index:subindex``."""

    index: int
    subindex: int
    name: str
    dtype: DataType
    access: Access
    default: Value
    pdo_mappable: bool = False
    low: int | float | None = None
    high: int | float | None = None
    unit: str = ""
    description: str = ""
    node_relative: bool = False  # default is "$NODEID + default" (COB-IDs)
    #: (index, subindex), the store's key: built once here, read on every PDO and SDO access
    key: tuple[int, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "key", (self.index, self.subindex))

    @property
    def mapping_word(self) -> int:
        """The 32-bit PDO mapping entry (index << 16 | subindex << 8 | bits)."""
        return self.index << 16 | self.subindex << 8 | self.dtype.bits

    def default_for(self, node_id: int) -> Value:
        if self.node_relative:
            assert isinstance(self.default, int)
            return self.default + node_id
        return self.default

    # --- raw <-> value ---------------------------------------------------------------------------
    def encode(self, value: Value) -> bytes:
        fmt = self.dtype.fmt
        if fmt is not None:
            return struct.pack("<" + fmt, value)
        if isinstance(value, str):
            return value.encode("latin-1")
        assert isinstance(value, bytes)
        return value

    def decode(self, data: bytes) -> Value:
        """The value of ``data``; raises SdoAbort on a wrong length or a value out of limits."""
        size = self.dtype.size
        if size is not None:
            if len(data) > size:
                raise SdoAbort(AbortCode.LENGTH_TOO_HIGH, f"{self.name}: {len(data)} bytes, expected {size}")
            if len(data) < size:
                raise SdoAbort(AbortCode.LENGTH_TOO_LOW, f"{self.name}: {len(data)} bytes, expected {size}")
            fmt = self.dtype.fmt
            assert fmt is not None
            value: int | float = struct.unpack("<" + fmt, data)[0]
            self.check(value)
            return value
        if self.dtype is DataType.VISIBLE_STRING:
            return data.decode("latin-1")
        return bytes(data)

    def check(self, value: Value) -> None:
        """Raise SdoAbort(VALUE_RANGE) when ``value`` is outside the declared limits."""
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if isinstance(value, float) and not math.isfinite(value):
                raise SdoAbort(AbortCode.VALUE_RANGE, f"{self.name}: {value} is not finite")
            if self.low is not None and value < self.low:
                raise SdoAbort(AbortCode.VALUE_RANGE, f"{self.name}: {value} < {self.low}")
            if self.high is not None and value > self.high:
                raise SdoAbort(AbortCode.VALUE_RANGE, f"{self.name}: {value} > {self.high}")


@dataclass(frozen=True, slots=True)
class ObjectDef:
    index: int
    name: str
    kind: ObjectKind
    entries: tuple[Entry, ...]
    description: str = ""

    def entry(self, subindex: int) -> Entry:
        for entry in self.entries:
            if entry.subindex == subindex:
                return entry
        raise SdoAbort(AbortCode.NO_SUBINDEX, f"0x{self.index:04X} has no subindex {subindex}")


def var(
    index: int,
    name: str,
    dtype: DataType,
    access: Access,
    default: Value,
    *,
    pdo: bool = False,
    low: int | float | None = None,
    high: int | float | None = None,
    unit: str = "",
    description: str = "",
    node_relative: bool = False,
) -> ObjectDef:
    """A VAR object (sub 0 only)."""
    entry = Entry(index, 0, name, dtype, access, default, pdo, low, high, unit, description, node_relative)
    return ObjectDef(index, name, ObjectKind.VAR, (entry,), description)


@dataclass(frozen=True, slots=True)
class Sub:
    """A subindex of a RECORD or ARRAY, before it is bound to its index."""

    name: str
    dtype: DataType
    access: Access
    default: Value
    pdo: bool = False
    low: int | float | None = None
    high: int | float | None = None
    unit: str = ""
    description: str = ""
    node_relative: bool = False
    subindex: int | None = None  # None: the next free one


def record(
    index: int,
    name: str,
    subs: Iterable[Sub],
    *,
    kind: ObjectKind = ObjectKind.RECORD,
    description: str = "",
    count_access: Access = Access.CONST,
    count_high: int | None = None,
) -> ObjectDef:
    """A RECORD (or ARRAY) with sub 0 = highest subindex supported (or number of entries)."""
    bound: list[Entry] = []
    next_sub = 1
    for sub in subs:
        subindex = next_sub if sub.subindex is None else sub.subindex
        bound.append(
            Entry(
                index, subindex, sub.name, sub.dtype, sub.access, sub.default, sub.pdo, sub.low, sub.high,
                sub.unit, sub.description, sub.node_relative,
            )
        )
        next_sub = subindex + 1
    highest = max((e.subindex for e in bound), default=0)
    count_name = "Number of entries" if count_access.writable else "Highest sub-index supported"
    count = Entry(index, 0, count_name, DataType.UNSIGNED8, count_access, highest, low=0, high=count_high)
    return ObjectDef(index, name, kind, (count, *bound), description)


def array(index: int, name: str, subs: Iterable[Sub], **kwargs: object) -> ObjectDef:
    return record(index, name, subs, kind=ObjectKind.ARRAY, **kwargs)  # type: ignore[arg-type]


@dataclass
class ObjectDictionary:
    """A validated object dictionary: the one declaration of a node type."""

    name: str
    objects: dict[int, ObjectDef] = field(default_factory=dict)

    @classmethod
    def build(cls, name: str, objects: Iterable[ObjectDef]) -> ObjectDictionary:
        od = cls(name)
        for obj in objects:
            od.add(obj)
        return od

    def add(self, obj: ObjectDef) -> None:
        where = f"{self.name} 0x{obj.index:04X} {obj.name!r}"
        if not 0x1000 <= obj.index <= 0xFFFF:
            raise OdDeclarationError(f"{where}: index outside 0x1000..0xFFFF")
        if obj.index in self.objects:
            raise OdDeclarationError(f"{where}: duplicate index (already {self.objects[obj.index].name!r})")
        seen: set[int] = set()
        for entry in obj.entries:
            self._check_entry(where, entry, seen)
        if obj.kind is not ObjectKind.VAR:
            count = obj.entry(0)
            if count.dtype is not DataType.UNSIGNED8:
                raise OdDeclarationError(f"{where}: sub 0 must be UNSIGNED8")
        self.objects[obj.index] = obj

    @staticmethod
    def _check_entry(where: str, entry: Entry, seen: set[int]) -> None:
        if entry.subindex in seen:
            raise OdDeclarationError(f"{where}: duplicate subindex {entry.subindex}")
        seen.add(entry.subindex)
        if not 0 <= entry.subindex <= 0xFF:
            raise OdDeclarationError(f"{where}: subindex {entry.subindex} outside 0..255")
        dtype = entry.dtype
        if entry.pdo_mappable and dtype.size is None:
            raise OdDeclarationError(f"{where} sub {entry.subindex}: variable-size types cannot be PDO-mapped")
        default = entry.default
        if dtype.is_integer and (not isinstance(default, int) or isinstance(default, bool)):
            raise OdDeclarationError(f"{where} sub {entry.subindex}: default {default!r} is not an integer")
        if dtype.is_float and not isinstance(default, (int, float)):
            raise OdDeclarationError(f"{where} sub {entry.subindex}: default {default!r} is not a number")
        if dtype is DataType.VISIBLE_STRING and not isinstance(default, str):
            raise OdDeclarationError(f"{where} sub {entry.subindex}: default {default!r} is not a string")
        span = dtype.range
        for label, limit in (("low", entry.low), ("high", entry.high)):
            if limit is not None and span is not None and not span[0] <= limit <= span[1]:
                raise OdDeclarationError(f"{where} sub {entry.subindex}: {label} limit {limit} not representable")
        if isinstance(default, (int, float)) and not entry.node_relative:
            if span is not None and not span[0] <= default <= span[1]:
                raise OdDeclarationError(f"{where} sub {entry.subindex}: default {default} not representable")
            if (entry.low is not None and default < entry.low) or (entry.high is not None and default > entry.high):
                raise OdDeclarationError(f"{where} sub {entry.subindex}: default {default} outside its limits")

    def __contains__(self, index: object) -> bool:
        return index in self.objects

    def __iter__(self) -> Iterator[ObjectDef]:
        return iter(sorted(self.objects.values(), key=lambda o: o.index))

    def obj(self, index: int) -> ObjectDef:
        try:
            return self.objects[index]
        except KeyError:
            raise SdoAbort(AbortCode.NO_OBJECT, f"no object 0x{index:04X}") from None

    def entry(self, index: int, subindex: int) -> Entry:
        return self.obj(index).entry(subindex)

    def entries(self) -> Iterator[Entry]:
        for obj in self:
            yield from obj.entries


class ObjectStore:
    """One node's live values, keyed by (index, subindex), initialised from the defaults."""

    def __init__(self, od: ObjectDictionary, node_id: int) -> None:
        self.od = od
        self.node_id = node_id
        self.values: dict[tuple[int, int], Value] = {}
        self.reset()

    def reset(self, indices: range | None = None) -> None:
        """Back to the declared defaults (all objects, or those with an index in ``indices``)."""
        for entry in self.od.entries():
            if indices is None or entry.index in indices:
                self.values[entry.key] = entry.default_for(self.node_id)

    def __getitem__(self, key: tuple[int, int]) -> Value:
        return self.values[key]

    def __setitem__(self, key: tuple[int, int], value: Value) -> None:
        self.values[key] = value

    def get_int(self, index: int, subindex: int = 0) -> int:
        value = self.values[(index, subindex)]
        assert isinstance(value, int)
        return value

    def get_float(self, index: int, subindex: int = 0) -> float:
        value = self.values[(index, subindex)]
        assert isinstance(value, (int, float))
        return float(value)
