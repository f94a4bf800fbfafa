"""The placed address map, derived from :mod:`hil.memory.layout` and validated when built.

:func:`address_map` places every block of the declaration at its word address for one card
layout and axis count, and derives what the hot path needs without ever calling construct's
``parse``: byte offsets and ``struct`` formats of every field, and per-word tables (mapped?, who
writes it, which field it belongs to). Building a map checks that blocks do not overlap, that
records and 32-bit fields are 32-bit aligned, that every block fits its slot and that the regions
tile the 32K words exactly. A map is built the first time a process asks for it (it costs a fifth
of a second of CPU, which every node process paid at import when both full maps were built then);
the full maps of both layouts are checked by tests/memory/test_memory_map.py and ``hil.memory.docs --check``.
"""

from __future__ import annotations

import struct
from array import array
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cache
from typing import Any, TypeGuard

import construct as c

from hil.memory import layout as L
from hil.memory.errors import BusError, MapError, UnknownFieldError
from hil.memory.fields import FieldMeta, Meta

NONE16 = 0xFFFF


def is_address(value: object) -> TypeGuard[int]:
    """An integer (an ``IntEnum`` member too) that can be a word address; bools are not."""
    return isinstance(value, int) and not isinstance(value, bool)

#: per-word access codes
HOLE, RO, HOST, CARD = 0, 1, 2, 3
_ACCESS_CODE = {L.Access.RO: RO, L.Access.HOST: HOST, L.Access.CARD: CARD}


@dataclass(frozen=True)
class FieldInfo:
    """One field of a block, derived from its construct declaration."""

    name: str
    offset: int  #: byte offset inside the block
    size: int  #: bytes
    fmt: str  #: struct format character(s), little-endian implied
    meta: FieldMeta
    doc: str
    #: why the field (or its whole block) is declared but not implemented; "" when it is
    not_implemented: str = ""

    @property
    def words(self) -> int:
        return self.size // 2

    @property
    def raw_range(self) -> tuple[int, int]:
        """Inclusive raw range (declared, else the type's)."""
        bits = 8 * self.size
        if self.meta.kind == "int":
            lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        else:
            lo, hi = 0, (1 << bits) - 1
        return (lo if self.meta.lo is None else self.meta.lo, hi if self.meta.hi is None else self.meta.hi)

    @property
    def type_name(self) -> str:
        if self.meta.kind == "str":
            return f"char[{self.size}]"
        if self.meta.kind in ("enum", "flags", "bits"):
            name = self.meta.enum_name
            return f"u16 {name}" if name else "u16 bits"
        return f"{'i' if self.meta.kind == 'int' else 'u'}{8 * self.size}"


@dataclass(frozen=True)
class BlockSpec:
    """A block with its derived fast codec."""

    decl: L.BlockDecl
    fields: tuple[FieldInfo, ...]
    size: int  #: bytes
    codec: struct.Struct = field(repr=False)  #: unpacks the whole block; a record's CRC is skipped
    body: struct.Struct = field(repr=False)  #: packs a record without its CRC
    index: dict[str, int] = field(repr=False)  #: field name -> position in codec tuples

    @property
    def name(self) -> str:
        return self.decl.name

    @property
    def words(self) -> int:
        return self.size // 2

    @property
    def consistent(self) -> bool:
        return self.decl.consistent

    @property
    def value_fields(self) -> tuple[FieldInfo, ...]:
        """Fields held in a snapshot (a record's CRC is not)."""
        return self.fields[:-1] if self.consistent else self.fields

    def field(self, name: str) -> FieldInfo:
        for f in self.fields:
            if f.name == name:
                return f
        raise UnknownFieldError(f"block {self.name!r} has no field {name!r}; fields: {self.names()}")

    def names(self) -> str:
        return ", ".join(f.name for f in self.value_fields)


def _fmt_of(meta: FieldMeta, size: int, name: str) -> str:
    if meta.kind == "str":
        return f"{size}s"
    table = {("uint", 2): "H", ("uint", 4): "I", ("int", 2): "h", ("int", 4): "i"}
    key = ("uint", size) if meta.kind in ("enum", "flags", "bits") else (meta.kind, size)
    if key not in table:
        raise MapError(f"field {name!r}: no word format for a {size}-byte {meta.kind}")
    return table[key]


def _construct_fmt(con: c.Construct) -> str | None:
    """The FormatField format under Enum/FlagsEnum adapters, when there is one."""
    while True:
        if isinstance(con, c.FormatField):
            return str(con.fmtstr)
        if isinstance(con, c.Transformed | c.StringEncoded):
            return None
        if isinstance(con, c.Subconstruct):
            con = con.subcon
            continue
        return None


def derive(decl: L.BlockDecl) -> BlockSpec:
    """Offsets, sizes and struct formats of a block, computed from its construct declaration."""
    fields: list[FieldInfo] = []
    fmt = ""
    offset = 0
    for sub in decl.struct.subcons:
        size = int(sub.sizeof())
        if sub.name is None:  # anonymous Padding: reserved
            fmt += f"{size}x"
            offset += size
            continue
        inner: Any = getattr(sub, "subcon", None)
        while isinstance(inner, c.Renamed):  # name / con * doc nests Renamed
            inner = inner.subcon
        if not isinstance(inner, Meta):
            raise MapError(f"{decl.name}.{sub.name}: declare fields with hil.memory.fields num/enum/flags/bits16/text")
        f_fmt = _fmt_of(inner.meta, size, f"{decl.name}.{sub.name}")
        cfmt = _construct_fmt(inner.subcon)
        if cfmt is not None and cfmt.replace("L", "I").replace("l", "i") != "<" + f_fmt:
            raise MapError(f"{decl.name}.{sub.name}: construct format {cfmt} disagrees with {f_fmt}")
        if size % 2:
            raise MapError(f"{decl.name}.{sub.name}: {size} bytes is not a whole number of 16-bit words")
        if size == 4 and offset % 4:
            raise MapError(f"{decl.name}.{sub.name}: 32-bit field at byte offset {offset} is not 32-bit aligned")
        protocol = decl.consistent and sub.name in ("seq", "crc")  # the record protocol is implemented
        tag = inner.meta.not_implemented or ("" if protocol else decl.not_implemented)
        fields.append(FieldInfo(str(sub.name), offset, size, f_fmt, inner.meta, str(sub.docs or ""), tag))
        fmt += f_fmt
        offset += size
    if offset != decl.struct.sizeof():
        raise MapError(f"{decl.name}: derived size {offset} != construct size {decl.struct.sizeof()}")
    if offset % 2:
        raise MapError(f"{decl.name}: block of {offset} bytes is not whole words")
    names = [f.name for f in fields]
    if len(set(names)) != len(names):
        raise MapError(f"{decl.name}: duplicate field names")
    if decl.consistent:
        if names[0] != "seq" or fields[0].size != 4 or fields[0].offset != 0:
            raise MapError(f"{decl.name}: a record starts with the 32-bit seq")
        if names[-1] != "crc" or fields[-1].size != 4 or fields[-1].offset != offset - 4:
            raise MapError(f"{decl.name}: a record ends with the 32-bit crc")
        read_fmt = "<" + fmt[: -len(fields[-1].fmt)] + "4x"
        body_fmt = "<" + fmt[: -len(fields[-1].fmt)]
        vals = fields[:-1]
    else:
        read_fmt = body_fmt = "<" + fmt
        vals = fields
    return BlockSpec(
        decl,
        tuple(fields),
        offset,
        struct.Struct(read_fmt),
        struct.Struct(body_fmt),
        {f.name: i for i, f in enumerate(vals)},
    )


BLOCKS: dict[str, BlockSpec] = {}


def spec(decl: L.BlockDecl) -> BlockSpec:
    key = f"{decl.name}@{id(decl)}"
    if key not in BLOCKS:
        BLOCKS[key] = derive(decl)
    return BLOCKS[key]


@dataclass(frozen=True)
class Placement:
    """A block placed at a word address."""

    path: str  #: e.g. "card2.status"
    block: BlockSpec
    base: int  #: word address
    card: int | None  #: owning card (card-written blocks of one card), None when shared
    slot: int  #: words reserved for it (the block must fit)

    @property
    def end(self) -> int:
        return self.base + self.block.words

    def access_of(self, f: FieldInfo) -> L.Access:
        return self.block.decl.access_of(f.name)


@dataclass(frozen=True)
class RawArea:
    """Raw words with no fields (the staging buffer)."""

    path: str
    base: int
    words: int
    access: L.Access
    doc: str


@dataclass
class AddressMap:
    """Every placed block of one (layout, axes) system and the per-word tables."""

    layout: L.CardLayout
    axes: int
    placements: list[Placement]
    raw_areas: list[RawArea]
    by_path: dict[str, Placement] = field(default_factory=dict, repr=False)
    mapped: bytes = field(default=b"", repr=False)  #: 1 per mapped word
    access: bytes = field(default=b"", repr=False)  #: HOLE/RO/HOST/CARD per word
    owner: bytes = field(default=b"", repr=False)  #: owning card per word, 255 = shared
    record: array[int] = field(default_factory=lambda: array("H"), repr=False)  #: placement index of records
    field_at: array[int] = field(default_factory=lambda: array("H"), repr=False)  #: index into fields
    fields: list[tuple[Placement, FieldInfo]] = field(default_factory=list, repr=False)
    #: (word address, words) of every field declared but not implemented
    unimplemented: tuple[tuple[int, int], ...] = field(default=(), repr=False)

    def placement(self, path: str) -> Placement:
        if not isinstance(path, str):
            raise UnknownFieldError(f"a block path is a string such as 'card0.status', not {path!r}")
        try:
            return self.by_path[path]
        except KeyError:
            raise UnknownFieldError(f"no block {path!r} in the {self.layout.name.lower()} map") from None

    def resolve(self, path: str) -> tuple[Placement, FieldInfo]:
        """``card2.status.position`` -> (placement, field)."""
        if not isinstance(path, str):
            raise UnknownFieldError(f"a field path is a string such as 'card0.status.position', not {path!r}")
        block_path, _, name = path.rpartition(".")
        if not block_path:
            raise UnknownFieldError(f"{path!r} is not BLOCK.FIELD (for example card0.status.position)")
        p = self.placement(block_path)
        f = p.block.field(name)
        if p.block.consistent and f.name == "crc":
            raise UnknownFieldError(f"{path}: the CRC is kept by the consistency protocol, not a field")
        return p, f

    def locate(self, address: int) -> tuple[Placement, FieldInfo, int] | None:
        """The field holding a word address, and the word's index inside the field (None: no field
        there, or an address outside the map)."""
        if not is_address(address):
            raise BusError(f"bus error: address {address!r} is not an integer word address")
        if not 0 <= address < L.WORDS:
            return None
        i = self.field_at[address]
        if i == NONE16:
            return None
        p, f = self.fields[i]
        return p, f, address - p.base - f.offset // 2

    def iter_fields(self) -> Iterator[tuple[str, int, Placement, FieldInfo]]:
        for p, f in self.fields:
            yield f"{p.path}.{f.name}", p.base + f.offset // 2, p, f


def _placements(layout: L.CardLayout, axes: int) -> tuple[list[Placement], list[RawArea]]:
    ps: list[Placement] = [Placement("header", spec(L.HEADER), L.Region.HEADER, None, 0x100)]
    blocks = L.WINDOW_BLOCKS[layout]
    for n in range(axes):
        base = L.Region.CARD_WINDOWS + n * L.WINDOW_WORDS
        for i, (off, decl) in enumerate(blocks):
            nxt = blocks[i + 1][0] if i + 1 < len(blocks) else L.WINDOW_WORDS
            owner = n if decl.access is L.Access.CARD else None
            ps.append(Placement(f"card{n}.{decl.name}", spec(decl), base + off, owner, nxt - off))
        ps.append(Placement(f"exchange{n}", spec(L.EXCHANGE), L.Region.EXCHANGE + n * L.EXCHANGE_STRIDE, n,
                            L.EXCHANGE_STRIDE))
        log_base = L.Region.LOG + n * L.LOG_WORDS_PER_CARD
        for k in range(L.LOG_ENTRIES):
            ps.append(Placement(f"log{n}[{k}]", spec(L.LOG_ENTRY), log_base + k * L.LOG_ENTRY_WORDS, n,
                                L.LOG_ENTRY_WORDS))
    ps.append(Placement("download.request", spec(L.DOWNLOAD_REQUEST), L.Region.DOWNLOAD + L.DownloadOffset.REQUEST,
                        None, L.DownloadOffset.STATUS - L.DownloadOffset.REQUEST))
    ps.append(Placement("download.status", spec(L.DOWNLOAD_STATUS), L.Region.DOWNLOAD + L.DownloadOffset.STATUS,
                        None, 0x10))
    if layout is L.CardLayout.UNIQ:
        for k in range(L.VME_MODULES):
            ps.append(Placement(f"vme{k}", spec(L.VME_RECORDS.get(k, L.VME_MODULE)),
                                L.Region.VME + k * L.VME_MODULE_WORDS, None, L.VME_MODULE_WORDS))
    raw = [RawArea("staging", L.Region.STAGING, L.STAGING_WORDS, L.Access.HOST,
                   "Download staging buffer: image chunks, little-endian words")]
    return ps, raw


def _check_regions() -> None:
    at = 0
    for r in sorted(L.REGIONS, key=lambda r: r.start):
        if r.start != at:
            raise MapError(f"region {r.name} starts at {r.start:#06x}, expected {at:#06x}: regions must tile the map")
        at = r.start + r.words
    if at != L.WORDS:
        raise MapError(f"regions end at {at:#06x}, not at {L.WORDS:#06x}")


def _region_of(address: int) -> L.RegionDecl:
    for r in L.REGIONS:
        if r.start <= address < r.start + r.words:
            return r
    raise MapError(f"address {address:#06x} is outside the {L.WORDS}-word map")


@cache
def address_map(layout: L.CardLayout = L.CardLayout.SCARA, axes: int = L.MAX_CARDS) -> AddressMap:
    """The validated map of one system; raises :class:`MapError` when the declaration is wrong."""
    layout = L.CardLayout(layout)
    if not 1 <= axes <= L.MAX_CARDS:
        raise MapError(f"axes must be 1..{L.MAX_CARDS}, got {axes}")
    _check_regions()
    placements, raw = _placements(layout, axes)
    n = L.WORDS
    mapped = bytearray(n)
    access = bytearray(n)
    owner = bytearray(b"\xff" * n)
    record = array("H", [NONE16]) * n
    field_at = array("H", [NONE16]) * n
    users: list[str | None] = [None] * n
    amap = AddressMap(layout, axes, placements, raw)
    for pi, p in enumerate(placements):
        b = p.block
        if p.base < 0 or p.end > n:
            raise MapError(f"{p.path}: {p.base:#06x}..{p.end - 1:#06x} is outside the {n}-word map")
        if b.words > p.slot:
            raise MapError(f"{p.path}: {b.words} words do not fit its {p.slot}-word slot")
        if b.consistent and p.base % 2:
            raise MapError(f"{p.path}: a record must start at an even word address (32-bit aligned)")
        if not _region_of(p.base).mapped or _region_of(p.end - 1) is not _region_of(p.base):
            raise MapError(f"{p.path}: not inside one mapped region")
        if p.path in amap.by_path:
            raise MapError(f"duplicate block path {p.path}")
        amap.by_path[p.path] = p
        for f in b.fields:
            fi = len(amap.fields)
            amap.fields.append((p, f))
            code = _ACCESS_CODE[p.access_of(f)]
            for w in range(p.base + f.offset // 2, p.base + (f.offset + f.size) // 2):
                if users[w] is not None:
                    raise MapError(f"{p.path}.{f.name} overlaps {users[w]} at {w:#06x}")
                users[w] = f"{p.path}.{f.name}"
                mapped[w] = 1
                access[w] = code
                field_at[w] = fi
                if p.card is not None:
                    owner[w] = p.card
                if b.consistent:
                    record[w] = pi
        # padding inside a record: not a field, but part of the record (unmapped for bus cycles)
        for w in range(p.base, p.end):
            if users[w] is None:
                users[w] = f"{p.path} (reserved)"
    for r in raw:
        if not _region_of(r.base).mapped:
            raise MapError(f"{r.path}: not inside a mapped region")
        for w in range(r.base, r.base + r.words):
            if users[w] is not None:
                raise MapError(f"{r.path} overlaps {users[w]} at {w:#06x}")
            users[w] = r.path
            mapped[w] = 1
            access[w] = _ACCESS_CODE[r.access]
    amap.unimplemented = tuple((address, f.words) for _, address, _, f in amap.iter_fields() if f.not_implemented)
    amap.mapped = bytes(mapped)
    amap.access = bytes(access)
    amap.owner = bytes(owner)
    amap.record = record
    amap.field_at = field_at
    return amap

