"""The global memory: a named, file-backed mmap of 32K x 16-bit words, opened by one process on one side.

:class:`GlobalMemory` ties the jobs together: the file's life cycle (:mod:`hil.memory.files`),
the write policy (:mod:`hil.memory.policy`), bus cycles (:mod:`hil.memory.cycles`), the typed
views (:mod:`hil.memory.views`, :mod:`hil.memory.windows`), the record protocol
(:mod:`hil.memory.records`) and the mailboxes and logging rings (:mod:`hil.memory.protocols`).

Any process opens a memory by name and chooses a *side*: ``host`` and ``card`` may write only the
blocks the map gives them (``card`` opened with ``card=n`` only card n's own blocks, plus the
shared download status), ``tool`` may write any mapped field except the read-only constants.
"""

from __future__ import annotations

import contextlib
import ctypes
import mmap
import os
import struct
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

from hil import futex
from hil.errors import ConfigError
from hil.memory import layout as L
from hil.memory.addrmap import AddressMap, FieldInfo, Placement, address_map, is_address
from hil.memory.cycles import BusCycles, LEWords
from hil.memory.errors import BusError, LayoutError, MemoryExistsError, MemoryNotFoundError, UnknownFieldError
from hil.memory.files import SUFFIX, initialise, memory_path, parse_layout, parse_side
from hil.memory.policy import why_not_writable, word_tables
from hil.memory.views import BlockView, Snapshot
from hil.memory.windows import CardWindow, DownloadArea, view_class

MAX_SLEEP = 0.01  #: longest single futex sleep; a doorbell from a writer without futexes is seen within it


class GlobalMemory(BusCycles):
    """A named global memory opened by one process on one side. Use as a context manager."""

    def __init__(self, path: Path, fd: int, side: L.Side, card: int | None) -> None:
        self.path = path
        self.name = path.name[: -len(SUFFIX)]
        self.side = side
        self.card_index = card
        self._fd = fd
        self._closed = False
        self._mm = mmap.mmap(fd, L.BYTES)
        self._bytes = memoryview(self._mm)
        self._w: Any = self._bytes.cast("H") if sys.byteorder == "little" else LEWords(self._bytes)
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
        self._plain_w, self._may_w = word_tables(self.amap, self.side, self.card_index)
        # fast-path tables padded to 65536 zeros: a negative index (Python counts from the end)
        # lands in the zero half, so the hot path needs no separate "address >= 0" test
        pad = bytes(L.WORDS)
        self._mapped = self.amap.mapped + pad
        plain_fast = bytearray(self._plain_w)
        for address, words in self.amap.unimplemented:  # the slow path logs a write of one of them
            plain_fast[address : address + words] = bytes(words)
        self._plain_fast = bytes(plain_fast) + pad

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
        lay = parse_layout(card_layout)
        if isinstance(axes, bool) or not isinstance(axes, int) or not 1 <= axes <= L.MAX_CARDS:
            raise ConfigError(f"axes must be an integer 1..{L.MAX_CARDS}, got {axes!r}")
        if isinstance(sample_period, bool) or not isinstance(sample_period, int | float) \
                or not 1e-6 <= sample_period <= 4294.0:
            raise ConfigError(f"sample period must be 1 us..4294 s, got {sample_period!r}")
        sd = parse_side(side)
        if path.exists():
            if exist_ok:
                return cls.open(name, side=sd)
            raise MemoryExistsError(f"global memory {name!r} already exists ({path}); remove it first")
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.fchmod(fd, 0o600)
            os.ftruncate(fd, L.BYTES)
            initialise(fd, lay, axes, round(sample_period * 1e6))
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
        sd = parse_side(side)
        if card is not None and (sd is not L.Side.CARD or not is_address(card) or not 0 <= card < L.MAX_CARDS):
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
            raise ConfigError(f"axis {card + 1} does not exist: memory {name!r} has axes 1..{mem.axes}")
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
        # a compiled loop may still hold the mapping (an exception on its way out of it): the mapping then goes
        # with its last holder, and this close must not hide that exception
        with contextlib.suppress(BufferError):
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

    def why_not_writable(self, place: Placement, f: FieldInfo | None = None) -> str | None:
        """None when this memory's side may write the block (or one field of it), else why not."""
        return why_not_writable(self.side, self.card_index, place, f)

    @property
    def mapping(self) -> mmap.mmap:
        """The mmap of the whole memory (what the views read and write)."""
        return self._mm

    def image(self) -> bytes:
        """A copy of the whole memory, byte for byte (for comparisons and dumps)."""
        if self._closed:
            raise BusError(f"memory {self.name!r} is closed")
        return bytes(self._mm[:])

    # ---- typed access --------------------------------------------------------------------------

    @property
    def layout(self) -> L.CardLayout:
        return self.amap.layout

    @property
    def sample_period(self) -> float:
        return float(self.header.get_phys("sample_period"))

    @property
    def header(self) -> Any:
        return self.view("header")

    def view(self, block_path: str) -> Any:
        """The typed view of a block by its map path (``card2.status``, ``download.request``...)."""
        if not isinstance(block_path, str):
            raise UnknownFieldError(f"a block path is a string such as 'card0.status', not {block_path!r}")
        v = self._views.get(block_path)
        if v is None:
            if self._closed:
                raise BusError(f"memory {self.name!r} is closed")
            place = self.amap.placement(block_path)
            v = self._views[block_path] = view_class(place.block)(self, place)
        return v

    def card(self, n: int) -> CardWindow:
        if not is_address(n):
            raise BusError(f"no card {n!r}: memory {self.name!r} has cards 0..{self.axes - 1}")
        w = self._cards.get(n)
        if w is None:
            if not 0 <= n < self.axes:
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

    def doorbell_wake(self, byte_offset: int) -> None:
        """Wake the processes sleeping on the record at ``byte_offset`` (a doorbell record's write)."""
        if self._base_address:
            futex.wake(self._base_address + byte_offset)

    def doorbell_wait(self, byte_offset: int, expected: int, timeout: float) -> None:
        """Sleep at most ``timeout`` s while the 32-bit word at ``byte_offset`` reads ``expected``."""
        if self._base_address:
            # capped: a writer without futexes (HIL_NO_FUTEX, another OS) cannot wake us; we still see it
            futex.wait(self._base_address + byte_offset, expected, min(timeout, MAX_SLEEP))
        else:
            time.sleep(min(timeout, futex.POLL_STEP))
