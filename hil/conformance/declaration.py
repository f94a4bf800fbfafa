"""The device's declaration as the cases read it: its EDS (``--eds FILE``, default hil's drive), through
the canopen library, so the suite reads an EDS the way an independent master does.

A case that needs an optional object asks :func:`variable` for it and skips, naming the object, when
the EDS does not declare it (:func:`require`). The CiA 301 numbers that ``hil/canopen`` does not
declare (it declares what its stack sends) are in :class:`Code` and :class:`Object`, once.
"""

from __future__ import annotations

import functools
import io
import struct
from enum import IntEnum
from pathlib import Path

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

from hil.servo_drive.generate import eds_text

EDS_NAME = "servo_drive.eds"  # canopen picks the format by the name


@functools.cache
def load_eds(path: Path | None, node_id: int | None = None) -> canopen.ObjectDictionary:
    """The EDS at ``path`` (None: hil's drive, generated from its object dictionary), $NODEID
    resolved for ``node_id`` (None: unresolved)."""
    if path is not None:
        return canopen.import_od(str(path), node_id)
    text = io.StringIO(eds_text())
    text.name = EDS_NAME
    return canopen.import_od(text, node_id)


def variables(od: canopen.ObjectDictionary, index: int) -> list[ODVariable]:
    """The variables of object ``index``: itself (a VAR), or its subindices in order."""
    obj = od[index]
    if isinstance(obj, ODVariable):
        return [obj]
    assert isinstance(obj, (ODRecord, ODArray))
    return [obj[sub] for sub in sorted(obj.subindices)]


def variable(od: canopen.ObjectDictionary, index: int, subindex: int = 0) -> ODVariable | None:
    """The declared variable, or None when the EDS has no such object or subindex."""
    if index not in od:
        return None
    obj = od[index]
    if isinstance(obj, ODVariable):
        return obj if subindex == 0 else None
    return obj[subindex] if subindex in obj.subindices else None


def require(od: canopen.ObjectDictionary, index: int, subindex: int = 0, what: str = "") -> ODVariable:
    """The declared variable; the case skips, saying so, when the EDS does not declare it."""
    var = variable(od, index, subindex)
    if var is None:
        name = f"0x{index:04X}" + (f":{subindex:02X}" if subindex else "")
        pytest.skip(f"the EDS declares no {name}{f' ({what})' if what else ''}: not offered")
    return var


def size_of(var: ODVariable) -> int | None:
    """Bytes of the data type, None for the variable-length ones (strings, domains)."""
    fmt = ODVariable.STRUCT_TYPES.get(var.data_type) if var.data_type is not None else None
    return fmt.size if isinstance(fmt, struct.Struct) else None


def readable(var: ODVariable) -> bool:
    return "r" in var.access_type or var.access_type == "const"


def writable(var: ODVariable) -> bool:
    return "w" in var.access_type


class Code(IntEnum):
    """CiA 301 numbers the stack in hil/canopen does not declare (it sends none of them)."""

    VALUE_TOO_HIGH = 0x06090031  # SDO abort: value of parameter written too high
    VALUE_TOO_LOW = 0x06090032  # SDO abort: value of parameter written too low
    CANNOT_STORE = 0x08000020  # SDO abort: data cannot be transferred or stored
    HEARTBEAT_CONSUMER = 0x8130  # EMCY: life guard error or heartbeat error (Table 21)
    SYNC_PRODUCER = 1 << 30  # bit 30 of 0x1005: the node produces SYNC
    STORE_SIGNATURE = 0x65766173  # "save", little endian (0x1010)
    RESTORE_SIGNATURE = 0x64616F6C  # "load" (0x1011)
    GUARD_TOGGLE = 0x80  # node guarding answer: bit 7 toggles


PDO_PARAMETERS_END = 0x1C00  # 0x1400-0x1BFF: the PDO communication and mapping parameters (CiA 301 Table 43)


class Object(IntEnum):
    """CiA 301 / 402 objects the cases look for that hil.canopen.protocol.CommObject does not list."""

    ERROR_HISTORY = 0x1003
    GUARD_TIME = 0x100C
    LIFE_TIME_FACTOR = 0x100D
    STORE = 0x1010
    RESTORE = 0x1011
    EMCY_INHIBIT = 0x1015
    CONSUMER_HEARTBEAT = 0x1016
    SYNC_WINDOW = 0x1007
    SYNC_COUNTER_OVERFLOW = 0x1019
    RPDO_COMM = 0x1400
    RPDO_MAP = 0x1600
    TPDO_COMM = 0x1800
    TPDO_MAP = 0x1A00
    ERROR_CODE = 0x603F
    CONTROLWORD = 0x6040
    STATUSWORD = 0x6041
    QUICK_STOP_OPTION = 0x605A
    FAULT_REACTION_OPTION = 0x605E
    MODES_OF_OPERATION = 0x6060
    MODES_DISPLAY = 0x6061
    SUPPORTED_MODES = 0x6502
    POSITION_ACTUAL = 0x6064
    POSITION_WINDOW = 0x6067
    VELOCITY_ACTUAL = 0x606C
    VELOCITY_WINDOW = 0x606D
    TARGET_POSITION = 0x607A
    HOME_OFFSET = 0x607C
    HOMING_METHOD = 0x6098
    TARGET_VELOCITY = 0x60FF
