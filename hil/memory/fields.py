"""How a field of the address map is declared: a construct subcon wrapped with its metadata.

:mod:`hil.memory.layout` declares every block with these helpers (``num``, ``enum``, ``flags``,
``bits16``, ``text``, ``seq``, ``crc``, ``reserved``); :mod:`hil.memory.addrmap` reads the metadata
back (:class:`Meta`) to derive the fast codecs and the checks.

A field, or some values of it, may be declared but *not implemented*: nothing in hil acts on it
yet. Such a field carries ``not_implemented="why"`` (or ``not_implemented_values={value: why}`` for
single enum values and flag bits), the generated ``docs/registers.md`` says so, and a write of one
through the memory API logs a warning once (:func:`hil.memory.values.note_unimplemented`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from types import MappingProxyType
from typing import Any

import construct as c

_NO_VALUES: Mapping[int, str] = MappingProxyType({})


@dataclass(frozen=True)
class FieldMeta:
    """What sits beside a field in the declaration: how to show and check it."""

    kind: str  #: "uint", "int", "enum", "flags", "bits", "str"
    unit: str = ""
    scale: float = 1.0  #: physical = raw * scale
    lo: int | None = None  #: raw range, inclusive (default: the type's range)
    hi: int | None = None
    enum: type[IntEnum] | type[IntFlag] | None = None
    bits: tuple[str, ...] = ()
    #: why the field is declared but nothing acts on it yet ("" = implemented)
    not_implemented: str = ""
    #: enum values (or flag bits) declared but not acted on yet, with why
    not_implemented_values: Mapping[int, str] = field(default_factory=lambda: _NO_VALUES, compare=False)

    @property
    def enum_name(self) -> str | None:
        return self.enum.__name__ if self.enum is not None else None

    @property
    def flag_mask(self) -> int:
        """For a flags field: every bit its IntFlag declares."""
        mask = 0
        for m in self.enum or ():
            mask |= int(m)
        return mask

    @property
    def unimplemented_mask(self) -> int:
        """For a flags field: the bits declared but not implemented."""
        mask = 0
        for bit in self.not_implemented_values:
            mask |= bit
        return mask


class Meta(c.Subconstruct):
    """Pass-through subconstruct that carries a field's :class:`FieldMeta`."""

    def __init__(self, subcon: c.Construct, meta: FieldMeta) -> None:
        super().__init__(subcon)
        self.meta = meta


_INTS: dict[str, c.Construct] = {
    "u16": c.Int16ul,
    "i16": c.Int16sl,
    "u32": c.Int32ul,
    "i32": c.Int32sl,
}


def num(
    name: str,
    typ: str,
    doc: str,
    *,
    unit: str = "",
    scale: float = 1.0,
    lo: int | None = None,
    hi: int | None = None,
    not_implemented: str = "",
) -> c.Construct:
    """An integer field (``typ`` in u16, i16, u32, i32)."""
    kind = "int" if typ.startswith("i") else "uint"
    meta = FieldMeta(kind, unit, scale, lo, hi, not_implemented=not_implemented)
    return name / Meta(_INTS[typ], meta) * doc


def _values(e: type[IntEnum] | type[IntFlag], todo: Mapping[Any, str] | None) -> Mapping[int, str]:
    if not todo:
        return _NO_VALUES
    for member in todo:
        if not isinstance(member, e):
            raise TypeError(f"not_implemented_values: {member!r} is not a member of {e.__name__}")
    return MappingProxyType({int(m): why for m, why in todo.items()})


def enum(
    name: str, e: type[IntEnum], doc: str, *, not_implemented: str = "",
    not_implemented_values: Mapping[IntEnum, str] | None = None,
) -> c.Construct:
    meta = FieldMeta("enum", enum=e, not_implemented=not_implemented,
                     not_implemented_values=_values(e, not_implemented_values))
    return name / Meta(c.Enum(c.Int16ul, e), meta) * doc


def flags(
    name: str, f: type[IntFlag], doc: str, *, not_implemented_values: Mapping[IntFlag, str] | None = None,
) -> c.Construct:
    meta = FieldMeta("flags", enum=f, not_implemented_values=_values(f, not_implemented_values))
    return name / Meta(c.FlagsEnum(c.Int16ul, f), meta) * doc


def bits16(name: str, names: tuple[str, ...], doc: str) -> c.Construct:
    """A 16-bit little-endian register of single-bit flags, ``names`` from bit 15 down.

    construct's BitStruct reads the first byte first, most significant bit first; a little-endian
    register therefore needs ByteSwapped around it (STYLE.md traps).
    """
    if len(names) != 16:
        raise ValueError(f"{name}: a 16-bit register needs 16 bit names, got {len(names)}")
    inner = c.ByteSwapped(c.BitStruct(*[n / c.Flag for n in names]))
    return name / Meta(inner, FieldMeta("bits", bits=names)) * doc


def bit_names(flag: type[IntFlag], width: int = 16) -> tuple[str, ...]:
    """The names of a register's bits from the top bit down, read from an ``IntFlag`` that declares
    them (lower case; a bit the flag does not name is ``bit<n>``)."""
    by_bit = {int(m).bit_length() - 1: str(m.name).lower() for m in flag if int(m) and not int(m) & (int(m) - 1)}
    return tuple(by_bit.get(n, f"bit{n}") for n in range(width - 1, -1, -1))


def text(name: str, length: int, doc: str) -> c.Construct:
    return name / Meta(c.PaddedString(length, "ascii"), FieldMeta("str")) * doc


def seq() -> c.Construct:
    return num("seq", "u32", "Record sequence number, +1 on every write (consistency protocol)")


def crc() -> c.Construct:
    return num("crc", "u32", "CRC-32 (zlib) of the record's preceding bytes (consistency protocol)")


def reserved(words: int) -> c.Construct:
    return c.Padding(2 * words)
