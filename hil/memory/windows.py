"""The generated view classes and the composite views: a card's window, the download area.

:func:`view_class` builds, once per block layout, a subclass of :class:`PlainView` or
:class:`RecordView` with a property per field (raw value; assigning writes it) and, for records,
the generated ``write``/``overwrite`` of :func:`hil.memory.records.record_methods`.
"""

from __future__ import annotations

from typing import Any

from hil.memory import layout as L
from hil.memory.addrmap import BlockSpec
from hil.memory.errors import AccessError, ArgumentError, BusError
from hil.memory.protocols import LogRing, Mailbox
from hil.memory.records import RecordView, record_methods
from hil.memory.values import count_arg
from hil.memory.views import BlockView, MemoryHost, PlainView

_VIEW_CLASSES: dict[tuple[int, bool], type[BlockView]] = {}


def _prop(name: str, index: int) -> property:
    def fget(self: BlockView) -> Any:
        return self.values()[index]

    def fset(self: BlockView, value: Any) -> None:
        self.write(**{name: value})

    return property(fget, fset, doc=f"raw value of {name}")


def view_class(spec: BlockSpec) -> type[BlockView]:
    key = (id(spec), spec.consistent)
    cls = _VIEW_CLASSES.get(key)
    if cls is None:
        base: type[BlockView] = RecordView if spec.consistent else PlainView
        ns: dict[str, Any] = {"__slots__": ()}
        for f in spec.value_fields:
            if f.name != "seq":
                ns[f.name] = _prop(f.name, spec.index[f.name])
        if spec.consistent:
            ns.update(record_methods(spec))
        cls = type(f"{spec.name.title().replace('_', '')}View", (base,), ns)
        _VIEW_CLASSES[key] = cls
    return cls


class CardWindow:
    """The blocks of one card's window, plus its exchange entry, log ring and mailbox."""

    def __init__(self, mem: Any, n: int) -> None:
        self.index = n
        self._mem = mem
        self.base = L.Region.CARD_WINDOWS + n * L.WINDOW_WORDS
        self.command = mem.view(f"card{n}.command")
        self.status = mem.view(f"card{n}.status")
        self.mailbox_h2c = mem.view(f"card{n}.mailbox_h2c")
        self.mailbox_c2h = mem.view(f"card{n}.mailbox_c2h")
        self.exchange = mem.view(f"exchange{n}")
        self.log = LogRing(mem, n)
        self._mailbox: Mailbox | None = None

    def __repr__(self) -> str:
        return f"<CardWindow {self.index} at {self.base:#06x}>"

    @property
    def sensors(self) -> Any:
        """Seed 002 sensor structure (uniq layout only)."""
        return self._mem.view(f"card{self.index}.sensors")

    @property
    def dpram(self) -> Any:
        """Seed 002 dual-port RAM torque command (uniq layout only)."""
        return self._mem.view(f"card{self.index}.dpram")

    @property
    def mailbox(self) -> Mailbox:
        """The mailbox as seen from this memory's side (tool acts as the host)."""
        if self._mailbox is None:
            assert isinstance(self.mailbox_h2c, RecordView) and isinstance(self.mailbox_c2h, RecordView)
            if self._mem.side is L.Side.CARD:
                self._mailbox = Mailbox(self._mem, self.index, self.mailbox_c2h, self.mailbox_h2c)
            else:
                self._mailbox = Mailbox(self._mem, self.index, self.mailbox_h2c, self.mailbox_c2h)
        return self._mailbox


class Staging:
    """The download staging buffer as bytes (little-endian words)."""

    SIZE = L.STAGING_BYTES

    def __init__(self, mem: Any) -> None:
        self._mem = mem
        self._a = 2 * L.Region.STAGING

    def write(self, data: bytes, offset: int = 0) -> None:
        if self._mem.side is L.Side.CARD:
            raise AccessError("staging is written by the host; this memory is open as card")
        if not isinstance(data, bytes | bytearray | memoryview):
            raise ArgumentError(f"staging write: data must be bytes, got {type(data).__name__}")
        offset = count_arg("staging offset", offset, self.SIZE)
        if offset % 2 or offset + len(data) > self.SIZE:
            raise BusError(f"staging write of {len(data)} bytes at {offset} does not fit {self.SIZE} bytes "
                           "(offset must be even)")
        self._mem.mapping[self._a + offset : self._a + offset + len(data)] = bytes(data)

    def read(self, length: int, offset: int = 0) -> bytes:
        length = count_arg("staging read length", length, self.SIZE)
        offset = count_arg("staging offset", offset, self.SIZE)
        if offset + length > self.SIZE:
            raise BusError(f"staging read of {length} bytes at {offset} is outside {self.SIZE} bytes")
        return bytes(self._mem.mapping[self._a + offset : self._a + offset + length])


class DownloadArea:
    def __init__(self, mem: MemoryHost) -> None:
        self.request = mem.view("download.request")
        self.status = mem.view("download.status")
        self.staging = Staging(mem)
