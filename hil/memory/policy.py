"""The write policy: which side (and which card) may write which block, field and word.

Decided once when a memory is opened: a view asks :func:`why_not_writable` when it is built, the
bus cycles look the address up in the per-word tables of :func:`word_tables`.
"""

from __future__ import annotations

from hil.memory import layout as L
from hil.memory.addrmap import HOLE, HOST, NONE16, RO, AddressMap, FieldInfo, Placement


def why_not_writable(side: L.Side, card: int | None, place: Placement, f: FieldInfo | None = None) -> str | None:
    """None when ``side`` (opened for ``card``) may write the block (or one field of it), else why not."""
    if f is not None:
        access = place.access_of(f)
        what = f"{place.path}.{f.name}"
    else:
        access = place.block.decl.access
        what = place.path
    if access is L.Access.RO:
        return f"{what} is read-only (set when the memory was created)"
    if side is L.Side.TOOL:
        return None
    owner = access.value
    if owner != side.value:
        return f"{what} is written by the {owner}; this memory is open as {side.value}"
    if side is L.Side.CARD and card is not None and place.card is not None and place.card != card:
        return f"{what} belongs to card {place.card}; this memory is open as card {card}"
    return None


def word_tables(amap: AddressMap, side: L.Side, card: int | None) -> tuple[bytes, bytes]:
    """(plain, may): 1 per word that a single-word store may write directly (a writable word outside
    every record), and 1 per word that this side may write at all."""
    may = bytearray(L.WORDS)
    for w in range(L.WORDS):
        code = amap.access[w]
        if code in (HOLE, RO):
            continue
        if side is L.Side.TOOL:
            may[w] = 1
        elif (code == HOST) == (side is L.Side.HOST):
            if side is L.Side.CARD and card is not None and amap.owner[w] not in (255, card):
                continue
            may[w] = 1
    plain = bytes(1 if may[w] and amap.record[w] == NONE16 else 0 for w in range(L.WORDS))
    return plain, bytes(may)
