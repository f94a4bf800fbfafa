"""The global memory: a named, file-backed mmap of 32K x 16-bit words with typed views.

One file per memory, ``run_dir()/NAME.mem``, 65,536 bytes, owner-only. Any process opens it by
name and chooses a *side*: ``host`` and ``card`` may write only the blocks the map gives them
(``card`` opened with ``card=n`` only card n's own blocks, plus the shared download status),
``tool`` may write any mapped field except the read-only constants.

Two ways in, both checked against the same map:

* bus cycles -- :meth:`GlobalMemory.read_word`, :meth:`~GlobalMemory.write_word`,
  :meth:`~GlobalMemory.read_byte` / :meth:`~GlobalMemory.write_byte` (low or high lane): 16-bit
  words at word addresses; a hole or an address outside the map is a :class:`BusError`;
* typed views -- ``mem.header``, ``mem.card(2).status.position`` (raw), ``.phys.position``
  (physical), ``.read()`` (a consistent snapshot of the whole block), ``.write(**fields)``.

Every block except the header is a *record*: ``seq | fields | crc32``. Writers compose the whole
record privately and copy it in with one slice assignment; readers copy it out with one slice and
accept the copy only if its CRC checks (see ``docs/memory.md``).
"""

from __future__ import annotations

import ctypes
import os
import re
import struct
import sys
import time
import zlib
from collections import namedtuple
from collections.abc import Iterator
from enum import IntEnum
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

from hil.errors import ConfigError
from hil.memory import futex
from hil.memory import layout as L
from hil.memory.addrmap import HOLE, HOST, NONE16, RO, AddressMap, BlockSpec, FieldInfo, Placement, address_map
from hil.memory.errors import (
    AccessError,
    BusError,
    ConsistencyError,
    FieldValueError,
    LayoutError,
    MemoryExistsError,
    MemoryNotFoundError,
    UnknownFieldError,
)
from hil.memory.values import check_raw, default_raw, from_phys, to_phys
from hil.rundir import run_dir

_crc32 = zlib.crc32
_U32 = struct.Struct("<I")
#: CRC-32 of any record followed by its own little-endian CRC: one crc32() call checks a copy
RESIDUE = _crc32(b"\0\0\0\0" + _U32.pack(_crc32(b"\0\0\0\0")))
READ_TIMEOUT = 0.05  #: give up on a record that never checks after this long (s)
MAX_SLEEP = 0.01  #: longest single futex sleep; a doorbell from a writer without futexes is seen within it
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
SUFFIX = ".mem"


class Lane(IntEnum):
    """Byte lane of a 16-bit word (bus-high-enable selects HIGH)."""

    LOW = 0
    HIGH = 1


def memory_path(name: str) -> Path:
    if not isinstance(name, str) or not NAME_RE.fullmatch(name) or name.endswith(SUFFIX):
        raise ConfigError(f"bad memory name {name!r}: use 1-64 of A-Z a-z 0-9 _ . - (not starting with . or -)")
    return run_dir() / f"{name}{SUFFIX}"


def remove(name: str) -> bool:
    """Delete the memory file of ``name``; True if there was one. Idempotent."""
    try:
        memory_path(name).unlink()
    except FileNotFoundError:
        return False
    return True


def list_memories() -> list[str]:
    return sorted(p.name[: -len(SUFFIX)] for p in run_dir().glob(f"*{SUFFIX}") if not p.name.startswith("."))


def _side(side: L.Side | str) -> L.Side:
    try:
        return side if isinstance(side, L.Side) else L.Side(str(side).lower())
    except ValueError:
        raise ConfigError(f"side must be host, card or tool, not {side!r}") from None


def _layout(layout: L.CardLayout | str | int) -> L.CardLayout:
    if isinstance(layout, str):
        try:
            return L.CardLayout[layout.upper()]
        except KeyError:
            raise ConfigError(f"card layout must be one of {[m.name.lower() for m in L.CardLayout]}, "
                              f"not {layout!r}") from None
    try:
        return L.CardLayout(layout)
    except ValueError:
        raise ConfigError(f"unknown card layout {layout!r}") from None


# ------------------------------------------------------------------------------------------------
# Snapshots


class Snapshot(tuple[Any, ...]):
    """A consistent copy of a block: raw values by name; ``.phys`` gives the physical view."""

    __slots__ = ()
    _spec: BlockSpec

    def __getattr__(self, name: str) -> Any:  # for mypy: generated subclasses define the fields
        raise AttributeError(name)

    @property
    def phys(self) -> Any:
        """The same values in physical units (enums as members, bits as dicts, strings as str)."""
        return self._phys_cls._make(to_phys(f, v) for f, v in zip(self._spec.value_fields, self, strict=True))

    _phys_cls: Any


_SNAPSHOT_CLASSES: dict[int, type[Snapshot]] = {}
_tuple_new = tuple.__new__


def snapshot_class(spec: BlockSpec) -> type[Snapshot]:
    key = id(spec)
    cls = _SNAPSHOT_CLASSES.get(key)
    if cls is None:
        names = [f.name for f in spec.value_fields]
        base = namedtuple(f"{spec.name}_raw", names)  # type: ignore[misc]
        phys = namedtuple(f"{spec.name}_phys", names)  # type: ignore[misc]
        cls = type(f"{spec.name.title().replace('_', '')}Snapshot", (base, Snapshot),
                   {"__slots__": (), "_spec": spec, "_phys_cls": phys})
        _SNAPSHOT_CLASSES[key] = cls
    return cls


# ------------------------------------------------------------------------------------------------
# Block views


class BlockView:
    """Typed access to one placed block. Field names are attributes (raw values)."""

    __slots__ = ("_a", "_b", "_fields", "_index", "_last", "_last_buf", "_mem", "_mm", "_place", "_snap", "_spec",
                 "_unpack", "_why_not", "retries")

    def __init__(self, mem: GlobalMemory, place: Placement) -> None:
        object.__setattr__(self, "_mem", mem)
        object.__setattr__(self, "_place", place)
        object.__setattr__(self, "_spec", place.block)
        object.__setattr__(self, "_mm", mem._mm)
        object.__setattr__(self, "_a", 2 * place.base)
        object.__setattr__(self, "_b", 2 * place.base + place.block.size)
        object.__setattr__(self, "_index", place.block.index)
        object.__setattr__(self, "_fields", {f.name: f for f in place.block.value_fields})
        object.__setattr__(self, "_why_not", mem._why_not_writable(place))
        object.__setattr__(self, "retries", 0)
        object.__setattr__(self, "_snap", snapshot_class(place.block))
        object.__setattr__(self, "_unpack", place.block.codec.unpack)
        object.__setattr__(self, "_last_buf", b"")  # the last copy that passed its check ...
        object.__setattr__(self, "_last", None)  # ... and its snapshot

    # typing aids: generated subclasses define a property per field
    def __getattr__(self, name: str) -> Any:
        raise UnknownFieldError(f"{self._place.path} has no field {name!r}; fields: {self._spec.names()}")

    def __setattr__(self, name: str, value: Any) -> None:
        if name in self._fields or name == "retries":
            object.__setattr__(self, name, value)
        else:
            raise UnknownFieldError(f"{self._place.path} has no field {name!r}; fields: {self._spec.names()}")

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self._place.path} at {self._place.base:#06x}>"

    @property
    def path(self) -> str:
        return self._place.path

    @property
    def address(self) -> int:
        """Word address of the block."""
        return self._place.base

    @property
    def spec(self) -> BlockSpec:
        return self._spec

    @property
    def writable(self) -> bool:
        return self._why_not is None

    @property
    def phys(self) -> PhysView:
        """Physical view: ``view.phys.dac_code`` in volts; assigning converts and checks."""
        return PhysView(self)

    def info(self, name: str) -> FieldInfo:
        try:
            return self._fields[name]
        except KeyError:
            raise UnknownFieldError(f"{self._place.path} has no field {name!r}; fields: {self._spec.names()}") from None

    def values(self) -> tuple[Any, ...]:
        """Raw values of a consistent copy, as a plain tuple (fastest)."""
        raise NotImplementedError

    def read(self) -> Snapshot:
        """A consistent snapshot of the whole block."""
        return snapshot_class(self._spec)._make(self.values())  # type: ignore[attr-defined]

    def get(self, name: str) -> Any:
        return self.values()[self._index_of(name)]

    def get_phys(self, name: str) -> Any:
        return to_phys(self.info(name), self.get(name))

    def write(self, **fields: Any) -> None:
        """Write raw values of several fields at once (one consistent update)."""
        raise NotImplementedError

    def write_phys(self, **fields: Any) -> None:
        """Write physical values (converted, rounded and range-checked first)."""
        raw = {k: from_phys(f"{self._place.path}.{k}", self.info(k), v) for k, v in fields.items()}
        self.write(**raw)

    def _index_of(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise UnknownFieldError(f"{self._place.path} has no field {name!r}; fields: {self._spec.names()}") from None

    def _checked(self, fields: dict[str, Any]) -> dict[int, Any]:
        if self._why_not is not None:
            raise AccessError(self._why_not)
        out: dict[int, Any] = {}
        for k, v in fields.items():
            i = self._index_of(k)
            if k == "seq":
                raise AccessError(f"{self._place.path}.seq is kept by the consistency protocol")
            out[i] = check_raw(f"{self._place.path}.{k}", self._fields[k], v)
        return out


class PhysView:
    """``view.phys.NAME`` reads a physical value, ``view.phys.NAME = x`` writes one."""

    __slots__ = ("_view",)

    def __init__(self, view: BlockView) -> None:
        object.__setattr__(self, "_view", view)

    def __getattr__(self, name: str) -> Any:
        return self._view.get_phys(name)

    def __setattr__(self, name: str, value: Any) -> None:
        self._view.write_phys(**{name: value})

    def read(self) -> Any:
        return self._view.read().phys


class RecordView(BlockView):
    """A checksummed record: consistent reads and writes (seq | fields | crc32)."""

    __slots__ = ()

    def read(self) -> Snapshot:
        """A consistent snapshot: a fresh copy, accepted when its CRC checks (or when it is byte
        for byte the copy accepted last time, which needs no second check)."""
        buf = self._mm[self._a : self._b]
        if buf == self._last_buf:
            return self._last
        return self._read_checked(buf)

    values = read  # the snapshot is a tuple of the raw values

    def _read_checked(self, buf: bytes) -> Snapshot:
        if _crc32(buf) == RESIDUE:
            snap = _tuple_new(self._snap, self._unpack(buf))
            object.__setattr__(self, "_last_buf", buf)
            object.__setattr__(self, "_last", snap)
            return snap
        return _tuple_new(self._snap, self._values_slow())

    def _values_slow(self) -> tuple[Any, ...]:
        mm, a, b, codec = self._mm, self._a, self._b, self._spec.codec
        deadline = time.monotonic() + READ_TIMEOUT
        tries = 0
        while True:
            tries += 1
            object.__setattr__(self, "retries", self.retries + 1)
            buf = mm[a:b]
            if _crc32(buf) == RESIDUE:
                return codec.unpack(buf)
            if tries % 32 == 0:
                if time.monotonic() > deadline:
                    raise ConsistencyError(
                        f"{self._place.path}: no copy passed its checksum in {READ_TIMEOUT * 1000:.0f} ms "
                        "(the writer died mid-write, or a raw write bypassed the protocol)"
                    )
                time.sleep(0)

    @property
    def seq(self) -> int:
        return int(self.values()[0])

    def read_unchecked(self) -> tuple[Any, ...]:
        """Raw values read field by field with word bus cycles and NO consistency check.

        This is what a reader that bypasses the protocol would see; tests use it to show tearing.
        """
        w = self._mem._w
        base = self._place.base
        out = []
        for f in self._spec.value_fields:
            words = [w[base + f.offset // 2 + i] for i in range(f.words)]
            raw = b"".join(x.to_bytes(2, "little") for x in words)
            out.append(struct.unpack("<" + f.fmt, raw)[0])
        return tuple(out)

    def write(self, **fields: Any) -> None:
        changes = self._checked(fields)
        vals = list(self.values())
        for i, v in changes.items():
            vals[i] = v
        self._store(vals)

    def overwrite(self, **fields: Any) -> None:
        """Write the given fields and zero/empty all others, without reading the record first."""
        changes = self._checked(fields)
        vals = [default_raw(f) for f in self._spec.value_fields]
        vals[0] = _U32.unpack_from(self._mm, self._a)[0]
        for i, v in changes.items():
            vals[i] = v
        self._store(vals)

    def _store(self, vals: list[Any], wake: bool = True) -> None:
        vals[0] = (vals[0] + 1) & 0xFFFFFFFF
        body = self._spec.body.pack(*vals)
        self._mm[self._a : self._b] = body + _U32.pack(_crc32(body))
        if wake and self._spec.decl.doorbell:
            self._mem._wake(self._a)

    def encode(self, **fields: Any) -> bytes:
        """The bytes a write of ``fields`` would store (for bus-cycle-level tests)."""
        changes = self._checked(fields)
        vals = list(self.values())
        for i, v in changes.items():
            vals[i] = v
        vals[0] = (vals[0] + 1) & 0xFFFFFFFF
        body = self._spec.body.pack(*vals)
        return body + _U32.pack(_crc32(body))

    def wait_change(self, seq: int, timeout: float) -> bool:
        """Sleep until the record's seq differs from ``seq`` (doorbell records wake waiters)."""
        deadline = time.monotonic() + timeout
        while True:
            now_seq = _U32.unpack_from(self._mm, self._a)[0]
            if now_seq != seq:
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._mem._futex_wait(self._a, now_seq, remaining)


class PlainView(BlockView):
    """A block of independent words (the header): constants and single-word registers."""

    __slots__ = ()

    def values(self) -> tuple[Any, ...]:
        return self._spec.codec.unpack_from(self._mm, self._a)

    def write(self, **fields: Any) -> None:
        place = self._place
        checked: list[tuple[FieldInfo, Any]] = []
        for k, v in fields.items():
            f = self.info(k)
            why = self._mem._why_not_writable(place, f)
            if why is not None:
                raise AccessError(why)
            checked.append((f, check_raw(f"{place.path}.{k}", f, v)))
        for f, v in checked:
            struct.pack_into("<" + f.fmt, self._mm, self._a + f.offset, v)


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
        cls = type(f"{spec.name.title().replace('_', '')}View", (base,), ns)
        _VIEW_CLASSES[key] = cls
    return cls


# ------------------------------------------------------------------------------------------------
# Composite views: mailbox, logging ring, card window, download area


class Message(NamedTuple):
    code: int
    arg: int
    value: int
    number: int  #: sender's message count when taken
    missed: int  #: messages overwritten before this one was taken


class Mailbox:
    """A dual-port-RAM style mailbox pair of one card, seen from one side.

    ``send`` writes the outgoing mailbox and rings its doorbell (wakes the other side); the other
    side's flag is raised while the sender's count differs from the receiver's ack; ``take`` reads
    the incoming message and clears the flag; ``wait`` sleeps until a message arrives.
    """

    def __init__(self, mem: GlobalMemory, card: int, outgoing: RecordView, incoming: RecordView) -> None:
        self.card = card
        self.outgoing = outgoing
        self.incoming = incoming

    @property
    def pending(self) -> bool:
        """The doorbell flag: a message from the other side not yet taken."""
        return bool(self.incoming.values()[1] != self.outgoing.values()[5])

    def send(self, code: int, arg: int = 0, value: int = 0) -> int:
        """Write the outgoing mailbox and ring the doorbell; returns the message number."""
        out = self.outgoing
        if out._why_not is not None:
            raise AccessError(out._why_not)
        for what, v, hi in (("code", code, 0xFFFF), ("arg", arg, 0xFFFF), ("value", value, 0xFFFFFFFF)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= hi:
                raise FieldValueError(f"{out.path}.{what}: {v!r} is not an integer 0..{hi}")
        vals = list(out.values())
        vals[1] = count = (vals[1] + 1) & 0xFFFFFFFF
        vals[2], vals[3], vals[4] = code, arg, value
        out._store(vals)  # a doorbell record: the store wakes the waiters
        return count

    def take(self) -> Message | None:
        """The incoming message if its flag is raised (clearing it), else None."""
        inc = self.incoming.values()
        out = self.outgoing
        vals = list(out.values())
        ack = vals[5]
        if inc[1] == ack:
            return None
        if out._why_not is not None:
            raise AccessError(out._why_not)
        vals[5] = inc[1]
        out._store(vals, wake=False)
        return Message(inc[2], inc[3], inc[4], inc[1], (inc[1] - ack - 1) & 0xFFFFFFFF)

    def wait(self, timeout: float, spin: float = 0.0) -> Message | None:
        """The next message, or None after ``timeout`` seconds; sleeps in the kernel meanwhile.

        ``spin`` > 0 first polls the doorbell word for up to that many seconds before sleeping:
        lower wake-up latency for messages expected soon, at the cost of a busy core meanwhile.
        """
        inc = self.incoming
        mm, a = inc._mm, inc._a
        unpack = _U32.unpack_from
        now = time.monotonic()
        deadline = now + timeout
        spin_until = now + min(spin, timeout)
        while True:
            seen = unpack(mm, a)[0]  # before the check: no lost wake-up
            msg = self.take()
            if msg is not None:
                return msg
            if spin > 0:
                while unpack(mm, a)[0] == seen and time.monotonic() < spin_until:
                    pass
                if unpack(mm, a)[0] != seen:
                    continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            inc._mem._futex_wait(a, seen, remaining)


class LogRing:
    """One card's logging ring: the card appends every sample, the host drains."""

    def __init__(self, mem: GlobalMemory, card: int) -> None:
        self.card = card
        self.card_side = mem.view(f"card{card}.log_card")
        self.host_side = mem.view(f"card{card}.log_host")
        self._mem = mem
        self._entries: list[RecordView | None] = [None] * L.LOG_ENTRIES
        self.capacity = L.LOG_ENTRIES

    def entry(self, slot: int) -> RecordView:
        e = self._entries[slot]
        if e is None:
            e = self._entries[slot] = self._mem.view(f"log{self.card}[{slot}]")
        assert isinstance(e, RecordView)
        return e

    @property
    def head(self) -> int:
        return int(self.card_side.values()[1])

    @property
    def tail(self) -> int:
        return int(self.host_side.values()[1])

    @property
    def overruns(self) -> int:
        return int(self.card_side.values()[2])

    def __len__(self) -> int:
        return (self.head - self.tail) & 0xFFFFFFFF

    def append(self, **fields: Any) -> bool:
        """Card side: log one entry; False (and overruns + 1) when the host has not drained."""
        _, head, overruns = self.card_side.values()
        tail = self.host_side.values()[1]
        if (head - tail) & 0xFFFFFFFF >= self.capacity:
            self.card_side.write(overruns=(overruns + 1) & 0xFFFFFFFF)
            return False
        self.entry(head % self.capacity).overwrite(index=head, **fields)
        self.card_side.write(head=(head + 1) & 0xFFFFFFFF)
        return True

    def drain(self, limit: int | None = None) -> list[Snapshot]:
        """Host side: the entries written since the last drain, oldest first."""
        head = self.card_side.values()[1]
        tail = self.host_side.values()[1]
        n = (head - tail) & 0xFFFFFFFF
        if limit is not None:
            n = min(n, limit)
        out: list[Snapshot] = []
        for k in range(n):
            index = (tail + k) & 0xFFFFFFFF
            view = self.entry(index % self.capacity)
            deadline = time.monotonic() + READ_TIMEOUT
            snap = view.read()
            while snap.index != index:  # the head became visible before the entry: re-read
                if time.monotonic() > deadline:
                    raise ConsistencyError(f"log{self.card}: entry {index} never appeared (found {snap.index})")
                time.sleep(0)
                snap = view.read()
            out.append(snap)
        if n:
            self.host_side.write(tail=(tail + n) & 0xFFFFFFFF)
        return out


class CardWindow:
    """The blocks of one card's window, plus its exchange entry, log ring and mailbox."""

    def __init__(self, mem: GlobalMemory, n: int) -> None:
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

    SIZE = 2 * L.STAGING_WORDS

    def __init__(self, mem: GlobalMemory) -> None:
        self._mem = mem
        self._a = 2 * L.Region.STAGING

    def write(self, data: bytes, offset: int = 0) -> None:
        if self._mem.side is L.Side.CARD:
            raise AccessError("staging is written by the host; this memory is open as card")
        if offset < 0 or offset % 2 or offset + len(data) > self.SIZE:
            raise BusError(f"staging write of {len(data)} bytes at {offset} does not fit {self.SIZE} bytes "
                           "(offset must be even)")
        self._mem._mm[self._a + offset : self._a + offset + len(data)] = bytes(data)

    def read(self, length: int, offset: int = 0) -> bytes:
        if offset < 0 or length < 0 or offset + length > self.SIZE:
            raise BusError(f"staging read of {length} bytes at {offset} is outside {self.SIZE} bytes")
        return bytes(self._mem._mm[self._a + offset : self._a + offset + length])


class DownloadArea:
    def __init__(self, mem: GlobalMemory) -> None:
        self.request = mem.view("download.request")
        self.status = mem.view("download.status")
        self.staging = Staging(mem)


# ------------------------------------------------------------------------------------------------
# The memory


class _LEWords:
    """Word access for big-endian hosts (the memory is little-endian on every host)."""

    def __init__(self, buf: memoryview) -> None:
        self._buf = buf

    def __getitem__(self, i: int) -> int:
        return int.from_bytes(self._buf[2 * i : 2 * i + 2], "little")

    def __setitem__(self, i: int, v: int) -> None:
        self._buf[2 * i : 2 * i + 2] = v.to_bytes(2, "little")

    def release(self) -> None:
        pass


class GlobalMemory:
    """A named global memory opened by one process on one side. Use as a context manager."""

    def __init__(self, path: Path, fd: int, side: L.Side, card: int | None) -> None:
        import mmap

        self.path = path
        self.name = path.name[: -len(SUFFIX)]
        self.side = side
        self.card_index = card
        self._fd = fd
        self._closed = False
        self._mm = mmap.mmap(fd, L.BYTES)
        self._bytes = memoryview(self._mm)
        self._w: Any = self._bytes.cast("H") if sys.byteorder == "little" else _LEWords(self._bytes)
        self._anchor: Any = ctypes.c_char.from_buffer(self._mm) if futex.AVAILABLE else None
        self._base_address = ctypes.addressof(self._anchor) if self._anchor is not None else 0
        self._views: dict[str, BlockView] = {}
        self._cards: dict[int, CardWindow] = {}
        self._download: DownloadArea | None = None
        self.amap: AddressMap = address_map(L.CardLayout.SCARA, 1)  # replaced by _check_header
        try:
            self._check_header()
        except BaseException:
            self.close()
            raise
        self._plain_w, self._may_w = self._tables()
        # fast-path tables padded to 65536 zeros: a negative index (Python counts from the end)
        # lands in the zero half, so the hot path needs no separate "address >= 0" test
        pad = bytes(L.WORDS)
        self._mapped = self.amap.mapped + pad
        self._plain_fast = self._plain_w + pad

    # ---- life cycle ----------------------------------------------------------------------------

    @classmethod
    def create(
        cls,
        name: str,
        axes: int = 4,
        sample_period: float = 0.001,
        card_layout: L.CardLayout | str | int = "scara",
        side: L.Side | str = L.Side.HOST,
        exist_ok: bool = False,
    ) -> GlobalMemory:
        """Create ``run_dir()/NAME.mem`` (0600), write the header and valid empty records."""
        path = memory_path(name)
        lay = _layout(card_layout)
        if isinstance(axes, bool) or not isinstance(axes, int) or not 1 <= axes <= L.MAX_CARDS:
            raise ConfigError(f"axes must be an integer 1..{L.MAX_CARDS}, got {axes!r}")
        if not isinstance(sample_period, int | float) or not 1e-6 <= sample_period <= 4294.0:
            raise ConfigError(f"sample period must be 1 us..4294 s, got {sample_period!r}")
        sd = _side(side)
        if path.exists():
            if exist_ok:
                return cls.open(name, side=sd)
            raise MemoryExistsError(f"global memory {name!r} already exists ({path}); remove it first")
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.fchmod(fd, 0o600)
            os.ftruncate(fd, L.BYTES)
            _initialise(fd, lay, axes, round(sample_period * 1e6))
            try:
                os.link(tmp, path)  # atomic, never clobbers: openers only ever see a whole memory
            except FileExistsError:
                if exist_ok:
                    return cls.open(name, side=sd)
                raise MemoryExistsError(f"global memory {name!r} already exists ({path})") from None
            except OSError:  # a file system without hard links: rename (clobber check is racy there)
                if path.exists():
                    raise MemoryExistsError(f"global memory {name!r} already exists ({path})") from None
                os.rename(tmp, path)
        finally:
            os.close(fd)
            tmp.unlink(missing_ok=True)
        return cls.open(name, side=sd)

    @classmethod
    def open(cls, name: str, side: L.Side | str = L.Side.HOST, card: int | None = None) -> GlobalMemory:
        path = memory_path(name)
        sd = _side(side)
        if card is not None and (sd is not L.Side.CARD or not 0 <= card < L.MAX_CARDS):
            raise ConfigError("card=N is for side='card', with N in 0..7")
        try:
            fd = os.open(path, os.O_RDWR)
        except FileNotFoundError:
            raise MemoryNotFoundError(
                f"no global memory {name!r} in {path.parent} (create it: hil mem create {name})"
            ) from None
        try:
            size = os.fstat(fd).st_size
            if size != L.BYTES:
                raise LayoutError(f"{path} is {size} bytes, a global memory is {L.BYTES}")
        except BaseException:
            os.close(fd)
            raise
        mem = cls(path, fd, sd, card)
        if card is not None and card >= mem.axes:
            mem.close()
            raise ConfigError(f"card {card} does not exist: memory {name!r} has {mem.axes} axes")
        return mem

    def _check_header(self) -> None:
        magic, version, lay, axes = struct.unpack_from("<IHHH", self._mm, 0)
        if magic != L.MAGIC:
            raise LayoutError(f"{self.path} is not a global memory (magic {magic:#010x}, expected {L.MAGIC:#010x})")
        if version != L.LAYOUT_VERSION:
            raise LayoutError(f"{self.path} has layout version {version}, this hil reads {L.LAYOUT_VERSION}")
        try:
            layout = L.CardLayout(lay)
        except ValueError:
            raise LayoutError(f"{self.path}: unknown card layout {lay}") from None
        if not 1 <= axes <= L.MAX_CARDS:
            raise LayoutError(f"{self.path}: bad axis count {axes}")
        self.amap = address_map(layout, axes)

    def close(self) -> None:
        """Unmap and close; idempotent. Views of a closed memory must not be used."""
        if self._closed:
            return
        self._closed = True
        self._views.clear()
        self._cards.clear()
        self._anchor = None
        if hasattr(self._w, "release"):
            self._w.release()
        self._bytes.release()
        self._mm.close()
        os.close(self._fd)

    def remove(self) -> bool:
        """Delete the memory file (this mapping stays usable until closed). Idempotent."""
        try:
            self.path.unlink()
        except FileNotFoundError:
            return False
        return True

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> GlobalMemory:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"<GlobalMemory {self.name!r} {self.layout.name.lower()} axes={self.axes} side={self.side.value}"
                f"{'' if self.card_index is None else f' card={self.card_index}'}{' closed' if self._closed else ''}>")

    # ---- who may write what --------------------------------------------------------------------

    def _why_not_writable(self, place: Placement, f: FieldInfo | None = None) -> str | None:
        if f is not None:
            access = place.access_of(f)
            what = f"{place.path}.{f.name}"
        else:
            access = place.block.decl.access
            what = place.path
        if access is L.Access.RO:
            return f"{what} is read-only (set when the memory was created)"
        if self.side is L.Side.TOOL:
            return None
        owner = access.value
        if owner != self.side.value:
            return f"{what} is written by the {owner}; this memory is open as {self.side.value}"
        if self.side is L.Side.CARD and self.card_index is not None and place.card is not None \
                and place.card != self.card_index:
            return f"{what} belongs to card {place.card}; this memory is open as card {self.card_index}"
        return None

    def _tables(self) -> tuple[bytes, bytes]:
        m = self.amap
        may = bytearray(L.WORDS)
        for w in range(L.WORDS):
            code = m.access[w]
            if code in (HOLE, RO):
                continue
            if self.side is L.Side.TOOL:
                may[w] = 1
            elif (code == HOST) == (self.side is L.Side.HOST):
                mine = (255, self.card_index)
                if self.side is L.Side.CARD and self.card_index is not None and m.owner[w] not in mine:
                    continue
                may[w] = 1
        plain = bytes(1 if may[w] and m.record[w] == NONE16 else 0 for w in range(L.WORDS))
        return plain, bytes(may)

    # ---- bus cycles ----------------------------------------------------------------------------

    def read_word(self, address: int) -> int:
        """One 16-bit read cycle at a word address."""
        try:
            if self._mapped[address]:
                return self._w[address]
        except (IndexError, TypeError):
            pass
        raise self._bus_error(address)

    def write_word(self, address: int, value: int) -> None:
        """One 16-bit write cycle (values -32768..65535; a word inside a record updates the record)."""
        try:
            if self._plain_fast[address] and 0 <= value <= 0xFFFF:
                self._w[address] = value
                return
        except (IndexError, TypeError):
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
        return [self.read_word(a) for a in range(address, address + count)]

    def _bus_error(self, address: object) -> BusError:
        if not isinstance(address, int) or isinstance(address, bool):
            return BusError(f"bus error: address {address!r} is not an integer word address")
        if not 0 <= address < L.WORDS:
            return BusError(f"bus error: word address {address:#x} is outside the map (0x0000..{L.WORDS - 1:#06x})",
                            address)
        return BusError(f"bus error: {address:#06x} is {self.describe_address(address)}", address)

    def describe_address(self, address: int) -> str:
        """What the map has at a word address (for messages and ``hil mem peek``)."""
        loc = self.amap.locate(address) if 0 <= address < L.WORDS else None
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
        try:
            if not (address >= 0 and self.amap.mapped[address]):
                raise self._bus_error(address)
        except (IndexError, TypeError):
            raise self._bus_error(address) from None
        if not self._may_w[address]:
            loc = self.amap.locate(address)
            if loc is not None:
                why = self._why_not_writable(loc[0], loc[1])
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
            return
        place = self.amap.placements[ri]
        loc = self.amap.locate(address)
        assert loc is not None
        if loc[1].name in ("seq", "crc"):
            raise AccessError(f"{place.path}.{loc[1].name} is kept by the consistency protocol")
        view = self.view(place.path)
        assert isinstance(view, RecordView)
        buf = bytearray(self._mm[view._a : view._b])
        if _crc32(buf) != RESIDUE:
            buf = bytearray(view._spec.body.pack(*view.values()) + b"\0\0\0\0")
        off = 2 * address - view._a
        if lane is None:
            buf[off : off + 2] = word.to_bytes(2, "little")
        else:
            buf[off + lane] = value
        vals = list(view._spec.codec.unpack(bytes(buf)))
        view._store(vals)

    # ---- typed access --------------------------------------------------------------------------

    @property
    def layout(self) -> L.CardLayout:
        return self.amap.layout

    @property
    def axes(self) -> int:
        return self.amap.axes

    @property
    def sample_period(self) -> float:
        return float(self.header.get_phys("sample_period"))

    @property
    def header(self) -> Any:
        return self.view("header")

    def view(self, block_path: str) -> Any:
        """The typed view of a block by its map path (``card2.status``, ``download.request``...)."""
        v = self._views.get(block_path)
        if v is None:
            if self._closed:
                raise BusError(f"memory {self.name!r} is closed")
            place = self.amap.placement(block_path)
            v = self._views[block_path] = view_class(place.block)(self, place)
        return v

    def card(self, n: int) -> CardWindow:
        w = self._cards.get(n)
        if w is None:
            if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n < self.axes:
                raise BusError(f"no card {n!r}: memory {self.name!r} has cards 0..{self.axes - 1}")
            w = self._cards[n] = CardWindow(self, n)
        return w

    def cards(self) -> Iterator[CardWindow]:
        return (self.card(n) for n in range(self.axes))

    def exchange(self, n: int) -> Any:
        return self.card(n).exchange

    def exchange_all(self) -> list[Snapshot]:
        """Every card's published exchange entry (each one consistent)."""
        return [self.card(n).exchange.read() for n in range(self.axes)]

    @property
    def download(self) -> DownloadArea:
        if self._download is None:
            self._download = DownloadArea(self)
        return self._download

    def field(self, path: str) -> tuple[BlockView, FieldInfo]:
        """``card2.status.position`` -> (view of card2.status, field info)."""
        place, f = self.amap.resolve(path)
        return self.view(place.path), f

    def get(self, path: str) -> Any:
        v, f = self.field(path)
        return v.get(f.name)

    def get_phys(self, path: str) -> Any:
        v, f = self.field(path)
        return v.get_phys(f.name)

    def set(self, path: str, raw: Any) -> None:
        v, f = self.field(path)
        v.write(**{f.name: raw})

    def set_phys(self, path: str, value: Any) -> None:
        v, f = self.field(path)
        v.write_phys(**{f.name: value})

    # ---- doorbell plumbing ---------------------------------------------------------------------

    def _wake(self, byte_offset: int) -> None:
        if self._base_address:
            futex.wake(self._base_address + byte_offset)

    def _futex_wait(self, byte_offset: int, expected: int, timeout: float) -> None:
        if self._base_address:
            # capped: a writer without futexes (HIL_NO_FUTEX, another OS) cannot wake us; we still see it
            futex.wait(self._base_address + byte_offset, expected, min(timeout, MAX_SLEEP))
        else:
            time.sleep(min(timeout, futex.POLL_STEP))


def _lane(lane: Lane | int) -> int:
    if isinstance(lane, bool) or lane not in (0, 1):
        raise FieldValueError(f"byte lane must be LOW (0) or HIGH (1), got {lane!r}")
    return int(lane)


def _initialise(fd: int, layout: L.CardLayout, axes: int, period_us: int) -> None:
    """Write the header and a valid (checksummed) empty copy of every record."""
    import mmap

    amap = address_map(layout, axes)
    mm = mmap.mmap(fd, L.BYTES)
    try:
        header = amap.placement("header").block
        values = {f.name: 0 for f in header.fields}
        values.update(
            magic=L.MAGIC, layout_version=L.LAYOUT_VERSION, card_layout=int(layout), axes=axes,
            max_cards=L.MAX_CARDS, sample_period=period_us, words=L.WORDS, window_words=L.WINDOW_WORDS,
            staging_words=L.STAGING_WORDS, log_entries=L.LOG_ENTRIES,
        )
        mm[0 : header.size] = header.body.pack(*(values[f.name] for f in header.fields))
        for p in amap.placements:
            b = p.block
            if not b.consistent:
                continue
            body = b.body.pack(*(default_raw(f) for f in b.value_fields))
            mm[2 * p.base : 2 * p.base + b.size] = body + _U32.pack(_crc32(body))
        mm.flush()
    finally:
        mm.close()
