"""Bus cycles: 16-bit word and byte-lane reads and writes at word addresses, checked against the map.

:class:`BusCycles` is the part of :class:`hil.memory.GlobalMemory` that behaves like the seed's
bus: an address outside 0..0x7FFF, in a hole or in an absent card's window is a :class:`BusError`
(the VME BERR), a write to the other side's word an :class:`AccessError`, and a write to a word
inside a record a read-modify-write of the whole record through its view (docs/memory.md).
"""

from __future__ import annotations

import zlib
from enum import IntEnum
from typing import Any

from hil.memory import layout as L
from hil.memory.addrmap import NONE16, AddressMap, FieldInfo, Placement, is_address
from hil.memory.errors import AccessError, ArgumentError, BusError, FieldValueError
from hil.memory.records import RESIDUE, RecordView
from hil.memory.values import note_unimplemented


class Lane(IntEnum):
    """Byte lane of a 16-bit word (bus-high-enable selects HIGH)."""

    LOW = 0
    HIGH = 1


def _lane(lane: Lane | int) -> int:
    if isinstance(lane, bool) or lane not in (0, 1):
        raise FieldValueError(f"byte lane must be LOW (0) or HIGH (1), got {lane!r}")
    return int(lane)


class LEWords:
    """Word access for big-endian hosts (the memory is little-endian on every host)."""

    def __init__(self, buf: memoryview) -> None:
        self._buf = buf

    def __getitem__(self, i: int) -> int:
        return int.from_bytes(self._buf[2 * i : 2 * i + 2], "little")

    def __setitem__(self, i: int, v: int) -> None:
        self._buf[2 * i : 2 * i + 2] = v.to_bytes(2, "little")

    def release(self) -> None:
        pass


class BusCycles:
    """Word and byte bus cycles over a memory's mapping (a base of :class:`hil.memory.GlobalMemory`)."""

    amap: AddressMap
    side: L.Side
    _mm: Any
    _bytes: memoryview
    _w: Any
    _mapped: bytes  #: 1 per mapped word, padded with 65536 zeros (a negative index lands there)
    _plain_fast: bytes  #: 1 per word a single store may write directly, padded the same way
    _may_w: bytes  #: 1 per word this side may write

    @property
    def axes(self) -> int:
        return self.amap.axes

    def view(self, block_path: str) -> Any:
        raise NotImplementedError

    def why_not_writable(self, place: Placement, f: FieldInfo | None = None) -> str | None:
        raise NotImplementedError

    def read_word(self, address: int) -> int:
        """One 16-bit read cycle at a word address."""
        try:
            if self._mapped[address]:
                return int(self._w[address])
        except Exception:
            pass
        raise self._bus_error(address)

    def write_word(self, address: int, value: int) -> None:
        """One 16-bit write cycle (values -32768..65535; a word inside a record updates the record)."""
        try:
            if self._plain_fast[address] and 0 <= value <= 0xFFFF:
                self._w[address] = value
                return
        except Exception:
            pass
        self._write_slow(address, value, None)

    def read_byte(self, address: int, lane: Lane | int = Lane.LOW) -> int:
        """One byte read cycle: the low lane, or the high lane (bus-high-enable)."""
        self.read_word(address)  # the same decoding and bus errors
        return int(self._bytes[2 * address + _lane(lane)])

    def write_byte(self, address: int, lane: Lane | int, value: int) -> None:
        """One byte write cycle on one lane; the other byte of the word is left alone."""
        ln = _lane(lane)
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFF:
            raise FieldValueError(f"a byte is 0..255, got {value!r}")
        self._write_slow(address, value, ln)

    def read_words(self, address: int, count: int) -> list[int]:
        """Consecutive word reads (each checked like a single cycle)."""
        if not is_address(address):
            raise self._bus_error(address)
        if not is_address(count) or not 0 <= count <= L.WORDS:
            raise ArgumentError(f"read_words: count must be an integer 0..{L.WORDS}, got {count!r}")
        return [self.read_word(a) for a in range(address, address + count)]

    def _bus_error(self, address: object) -> BusError:
        if not is_address(address):
            return BusError(f"bus error: address {address!r} is not an integer word address")
        if not 0 <= address < L.WORDS:
            return BusError(f"bus error: word address {address:#x} is outside the map (0x0000..{L.WORDS - 1:#06x})",
                            address)
        return BusError(f"bus error: {address:#06x} is {self.describe_address(address)}", address)

    def describe_address(self, address: int) -> str:
        """What the map has at a word address (for messages and ``hil mem peek``)."""
        loc = self.amap.locate(address)  # BusError for what is not an integer address
        if loc is not None:
            p, f, i = loc
            return f"{p.path}.{f.name}" + (f" (word {i} of {f.words})" if f.words > 1 else "")
        for p in self.amap.placements:
            if p.base <= address < p.end:
                return f"reserved space inside {p.path} (unmapped)"
        for r in self.amap.raw_areas:
            if r.base <= address < r.base + r.words:
                return f"{r.path}[{address - r.base}]"
        for reg in L.REGIONS:
            if reg.start <= address < reg.start + reg.words:
                per_card = {"card_windows": ("window", L.WINDOW_WORDS),
                            "exchange": ("exchange entry", L.EXCHANGE_STRIDE),
                            "log": ("log ring", L.LOG_WORDS_PER_CARD)}
                if reg.name in per_card:
                    what, stride = per_card[reg.name]
                    n = (address - reg.start) // stride
                    if n >= self.axes:
                        return f"the {what} of card {n}, absent with {self.axes} axes (unmapped)"
                    return f"reserved space in card {n}'s {what} (unmapped)"
                return f"reserved space in {reg.name} (unmapped)"
        return "outside the map"

    def _write_slow(self, address: int, value: int, lane: int | None) -> None:
        if isinstance(value, bool) or not isinstance(value, int):
            raise FieldValueError(f"a word value must be an integer, got {value!r}")
        if lane is None and not -0x8000 <= value <= 0xFFFF:
            raise FieldValueError(f"a 16-bit word is -32768..65535, got {value}")
        if not (is_address(address) and 0 <= address < L.WORDS and self.amap.mapped[address]):
            raise self._bus_error(address)
        loc = self.amap.locate(address)
        if not self._may_w[address]:
            if loc is not None:
                place, f, _ = loc
                why = self.why_not_writable(place, f)
            else:
                why = (f"{self.describe_address(address)} is written by the host; "
                       f"this memory is open as {self.side.value}")
            raise AccessError(why or f"{address:#06x} is not writable")
        word = value & 0xFFFF
        ri = self.amap.record[address]
        if ri == NONE16:
            if lane is None:
                self._w[address] = word
            else:
                self._bytes[2 * address + lane] = value
            if loc is not None:
                place, f, _ = loc
                view = self.view(place.path)
                note_unimplemented(f"{place.path}.{f.name}", f, view.get(f.name))
            return
        place = self.amap.placements[ri]
        assert loc is not None
        f = loc[1]
        if f.name in ("seq", "crc"):
            raise AccessError(f"{place.path}.{f.name} is kept by the consistency protocol")
        view = self.view(place.path)
        assert isinstance(view, RecordView)
        a = 2 * place.base
        spec = place.block
        buf = bytearray(self._mm[a : a + spec.size])
        current = view.read()
        if zlib.crc32(buf) != RESIDUE:  # a torn copy: patch the consistent one instead
            buf = bytearray(spec.body.pack(*current) + b"\0\0\0\0")
        off = 2 * address - a
        if lane is None:
            buf[off : off + 2] = word.to_bytes(2, "little")
        else:
            buf[off + lane] = value
        snapshot = current._make(spec.codec.unpack(bytes(buf)))
        note_unimplemented(f"{place.path}.{f.name}", f, getattr(snapshot, f.name))
        view.store(snapshot)
