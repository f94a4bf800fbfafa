"""The memory file's life cycle: names, paths, the initial image, listing and removal.

One file per memory, ``run_dir()/NAME.mem``, exactly :data:`~hil.memory.layout.BYTES` bytes,
owner-only. :func:`initialise` writes the header and a valid empty copy of every record into a
private file before it is linked to its name (docs/memory.md, "The file").
"""

from __future__ import annotations

import mmap
import re
import struct
import zlib
from pathlib import Path

from hil.errors import ConfigError
from hil.memory import layout as L
from hil.memory.addrmap import address_map
from hil.memory.values import default_raw
from hil.rundir import run_dir

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
SUFFIX = ".mem"
_U32 = struct.Struct("<I")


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


def parse_side(side: L.Side | str) -> L.Side:
    try:
        return side if isinstance(side, L.Side) else L.Side(str(side).lower())
    except ValueError:
        raise ConfigError(f"side must be host, card or tool, not {side!r}") from None


def parse_layout(layout: L.CardLayout | str | int) -> L.CardLayout:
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


def initialise(fd: int, layout: L.CardLayout, axes: int, period_us: int) -> None:
    """Write the header and a valid (checksummed) empty copy of every record."""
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
            mm[2 * p.base : 2 * p.base + b.size] = body + _U32.pack(zlib.crc32(body))
        mm.flush()
    finally:
        mm.close()
