"""The PDO parameter rules of CiA 301 §7.4.8 for an SDO write to 0x1400..0x1BFF, as protocol errors.

:func:`check_pdo_write` is what :meth:`hil.canopen.node.CanopenSlave._check_pdo_write` runs before a
PDO communication or mapping value is stored: parameters change in PRE-OPERATIONAL only; a COB-ID is
11-bit and changes only while the PDO is disabled (bit 31); a mapping changes only while its PDO is
disabled and its count is 0, maps only mappable objects of the right length and direction, and fits
the frame (:data:`~hil.canopen.pdo.MAX_BITS`, or :data:`~hil.canopen.pdo.MAX_FD_BITS` for a CAN FD
set). A refusal is an :class:`~hil.canopen.errors.SdoAbort` with the code a master expects.
"""

from __future__ import annotations

from hil.canopen.errors import AbortCode, SdoAbort
from hil.canopen.od import Entry, ObjectDictionary, ObjectStore, Value
from hil.canopen.pdo import COB_ID_EXTENDED, COB_ID_INVALID, MAX_ENTRIES, VALID_TRANS_TYPES, Direction, PdoChannel
from hil.canopen.protocol import COB_ID_MASK

__all__ = ["check_mapping_fits", "check_pdo_write", "mapped_entry"]


def check_pdo_write(od: ObjectDictionary, store: ObjectStore, channel: PdoChannel, max_bits: int,
                    operational: bool, entry: Entry, value: Value, is_map: bool) -> None:
    """Refuse (SdoAbort) writing ``value`` to ``entry``, a communication (or with ``is_map``, mapping)
    parameter of ``channel``, if the rules forbid it."""
    if operational:
        raise SdoAbort(AbortCode.DEVICE_STATE, "PDO parameters change in pre-operational only")
    assert isinstance(value, int)
    direction, number = channel.direction, channel.number
    if not is_map:
        if entry.subindex == 1:
            if value & COB_ID_EXTENDED or (value & 0x1FFFF800):
                raise SdoAbort(AbortCode.VALUE_RANGE, "only 11-bit COB-IDs")
            if channel.valid and not value & COB_ID_INVALID and (value & COB_ID_MASK) != channel.cob_id:
                raise SdoAbort(AbortCode.VALUE_RANGE, "disable the PDO (bit 31) before changing its COB-ID")
            if not value & COB_ID_INVALID:
                check_mapping_fits(od, store, direction, number, store.get_int(direction.map_base + number - 1),
                                   max_bits)
        elif entry.subindex == 2 and value not in VALID_TRANS_TYPES:
            raise SdoAbort(AbortCode.VALUE_RANGE, f"transmission type {value} not supported")
        return
    if channel.valid:
        raise SdoAbort(AbortCode.DEVICE_STATE, f"{channel.name} is valid: set COB-ID bit 31 first")
    mapping = direction.map_base + number - 1
    if entry.subindex == 0:
        if value > MAX_ENTRIES:
            raise SdoAbort(AbortCode.VALUE_RANGE, f"at most {MAX_ENTRIES} mapped objects")
        check_mapping_fits(od, store, direction, number, value, max_bits)
        return
    if store.get_int(mapping, 0) != 0:
        raise SdoAbort(AbortCode.DEVICE_STATE, "set the number of mapped objects to 0 first")
    if value != 0:
        mapped_entry(od, direction, value)


def mapped_entry(od: ObjectDictionary, direction: Direction, word: int) -> Entry:
    """The entry a mapping word names, if it may be mapped into a PDO of ``direction``."""
    target = od.entry(word >> 16, (word >> 8) & 0xFF)  # NO_OBJECT / NO_SUBINDEX
    if not target.pdo_mappable:
        raise SdoAbort(AbortCode.NOT_MAPPABLE, f"0x{target.index:04X}:{target.subindex:02X} is not mappable")
    if (word & 0xFF) != target.dtype.bits:
        raise SdoAbort(AbortCode.GENERAL_INCOMPATIBILITY, f"{target.name} has {target.dtype.bits} bits")
    usable = target.access.writable if direction is Direction.RX else target.access.readable
    if not usable:
        raise SdoAbort(AbortCode.NOT_MAPPABLE, f"{target.name} cannot be mapped into a {direction.value}")
    return target


def check_mapping_fits(od: ObjectDictionary, store: ObjectStore, direction: Direction, number: int, count: int,
                       max_bits: int) -> None:
    """Refuse a mapping of PDO ``number`` with ``count`` entries that does not fit ``max_bits``."""
    mapping = direction.map_base + number - 1
    bits = 0
    for sub in range(1, count + 1):
        word = store.get_int(mapping, sub)
        if word:
            bits += mapped_entry(od, direction, word).dtype.bits
    if bits > max_bits:
        raise SdoAbort(AbortCode.PDO_LENGTH, f"{bits} bits do not fit a PDO")
