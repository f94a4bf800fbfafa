"""A cantools database of the whole bus a node type sits on, from its object dictionary's default PDOs
and the CiA 301 pre-defined connection set.

Once: NMT, SYNC, TIME. Per node id of the device: every PDO that is valid by default (its mapped
entries as signals, in mapping order, little-endian), the heartbeat / boot-up frame, the EMCY
frame and the SDO request and response. Per other node id (1..127; e.g. the cards' own nodes
0x21..): the same heartbeat, EMCY and SDO frames under the name ``NodeN``, so that ``cantools
decode`` names every frame of the pre-defined connection set. An entry in converter codes (unit
``LSB``: the card's 12-bit D/A and A/D code) decodes in volts, with the LSB of
:mod:`hil.joint_card.converters`. Written with cantools' own database classes, so its DBC writer
does the formatting.
"""

from __future__ import annotations

import re
from collections import OrderedDict
from collections.abc import Iterable, Mapping

from cantools.database.can import Database, Message, Node, Signal
from cantools.database.conversion import BaseConversion
from cantools.database.namedsignalvalue import NamedSignalValue

from hil.canopen.od import Entry, ObjectDictionary
from hil.canopen.pdo import COB_ID_INVALID, PDO_COUNT, Direction
from hil.canopen.protocol import (
    COB_ID_MASK,
    EMCY_BASE,
    NODE_IDS,
    SDO_CS_SHIFT,
    ClientCommand,
    FunctionCode,
    NmtCommand,
    NmtState,
    ServerCommand,
)
from hil.joint_card.converters import LSB

MASTER = "Master"
CODE_UNIT = "LSB"  # an entry in this unit is a converter code: the DBC scales it to volts
VOLTS = "V"
SDO_LENGTH = 8
NMT_LENGTH = 2
TIME_LENGTH = 6


def identifier(text: str) -> str:
    """A DBC identifier (C identifier) for a CANopen object name."""
    words = re.findall(r"[A-Za-z0-9]+", text)
    name = "_".join(w[:1].upper() + w[1:] for w in words)
    return name if name[:1].isalpha() else f"X_{name}"


def _choices(table: Mapping[int, str] | None) -> OrderedDict[int, str | NamedSignalValue] | None:
    return OrderedDict(sorted(table.items())) if table else None


def _signal(entry: Entry, start: int, prefix: str, choices: Mapping[int, str] | None, receivers: list[str]) -> Signal:
    dtype = entry.dtype
    scale, unit = (LSB, VOLTS) if entry.unit == CODE_UNIT else (1, entry.unit or None)
    conversion = BaseConversion.factory(scale=scale, offset=0, choices=_choices(choices),
                                        is_float=dtype.is_float)
    comment = f"0x{entry.index:04X}:{entry.subindex:02X} {entry.name}"
    if entry.description:
        comment += f": {entry.description}"
    if entry.unit == CODE_UNIT:
        comment += f" (decoded in volts: {LSB * 1e3:g} mV per code)"
    return Signal(
        name=f"{prefix}{identifier(entry.name)}",
        start=start,
        length=dtype.bits,
        byte_order="little_endian",
        is_signed=dtype.is_signed,
        conversion=conversion,
        minimum=None if entry.low is None else entry.low * scale,
        maximum=None if entry.high is None else entry.high * scale,
        unit=unit,
        comment=comment,
        receivers=receivers,
    )


def _pdo_messages(
    od: ObjectDictionary, node_id: int, device: str, choices: Mapping[tuple[int, int], Mapping[int, str]],
    cycle_ms: int,
) -> list[Message]:
    messages = []
    for direction in Direction:
        for n in range(PDO_COUNT):
            comm = od.obj(direction.comm_base + n)
            cob = comm.entry(1)
            assert isinstance(cob.default, int)
            if cob.default & COB_ID_INVALID:
                continue
            mapping = od.obj(direction.map_base + n)
            count = mapping.entry(0).default
            assert isinstance(count, int)
            signals = []
            start = 0
            sender, receiver = (MASTER, device) if direction is Direction.RX else (device, MASTER)
            for sub in range(1, count + 1):
                word = mapping.entry(sub).default
                assert isinstance(word, int)
                entry = od.entry(word >> 16, (word >> 8) & 0xFF)
                signals.append(_signal(entry, start, "", choices.get(entry.key), [receiver]))
                start += entry.dtype.bits
            trans = comm.entry(2).default
            messages.append(Message(
                frame_id=(cob.default & COB_ID_MASK) + node_id,
                name=f"{device}_{direction.value}{n + 1}",
                length=start // 8,
                signals=signals,
                senders=[sender],
                send_type="Cyclic" if isinstance(trans, int) and trans <= 240 else "Event",
                cycle_time=cycle_ms,
                comment=f"{direction.value}{n + 1} of node {node_id} (default mapping, transmission type {trans!r})",
            ))
    return messages


def _conv(table: Mapping[int, str]) -> BaseConversion:
    return BaseConversion.factory(choices=_choices(table))


def _broadcast_messages(cycle_ms: int) -> list[Message]:
    """NMT, SYNC and TIME: the objects with node id 0."""
    node_choices = {0: "ALL_NODES"}
    return [
        Message(frame_id=FunctionCode.NMT, name="NMT", length=NMT_LENGTH, senders=[MASTER], send_type="Event",
                signals=[Signal("NMT_Command", 0, 8, conversion=_conv({c.value: c.name for c in NmtCommand})),
                         Signal("NMT_Node_ID", 8, 8, conversion=_conv(node_choices),
                                comment="the addressed node; 0 = all nodes")],
                comment="NMT node control"),
        Message(frame_id=FunctionCode.SYNC, name="SYNC", length=0, signals=[], senders=[MASTER],
                send_type="Cyclic", cycle_time=cycle_ms, comment="SYNC, once per sample period"),
        Message(frame_id=FunctionCode.TIME, name="TIME", length=TIME_LENGTH, senders=[MASTER], send_type="Event",
                signals=[Signal("Milliseconds", 0, 28, unit="ms", comment="since midnight"),
                         Signal("Days", 32, 16, unit="d", comment="since 1984-01-01")],
                comment="TIME stamp object"),
    ]


def _node_messages(name: str, node_id: int, emcy_codes: Mapping[int, str] | None,
                   detailed: bool = True) -> list[Message]:
    """Heartbeat, EMCY, SDO request and response of one node id (signal comments only when ``detailed``:
    the generic nodes share them, and 123 copies would triple the file)."""
    nmt_choices = {s.value: s.name for s in NmtState}
    cs = SDO_CS_SHIFT

    def note(text: str) -> str | None:
        return text if detailed else None

    def sdo(signals_of: str, table: Mapping[int, str], receiver: str) -> list[Signal]:
        return [
            Signal("Command_Specifier", cs, 8 - cs, conversion=_conv(table), receivers=[receiver],
                   comment=note(f"bits 7..5 of byte 0 ({signals_of})")),
            Signal("Command_Flags", 0, cs, receivers=[receiver],
                   comment=note("bits 4..0 of byte 0: initiate n, e, s; segment t, n, c")),
            Signal("Index", 8, 16, receivers=[receiver], comment=note("initiate and abort; segment data otherwise")),
            Signal("Subindex", 24, 8, receivers=[receiver]),
            Signal("Data", 32, 32, receivers=[receiver], comment=note("expedited data, size or abort code")),
        ]

    return [
        Message(frame_id=FunctionCode.HEARTBEAT + node_id, name=f"{name}_Heartbeat", length=1,
                signals=[Signal("NMT_State", 0, 8, conversion=_conv(nmt_choices), receivers=[MASTER],
                                comment=note("NMT state; 0 = boot-up"))],
                senders=[name], send_type="Cyclic", comment="heartbeat (0x1017 ms) and boot-up"),
        Message(frame_id=EMCY_BASE + node_id, name=f"{name}_EMCY", length=8,
                signals=[
                    Signal("Error_Code", 0, 16, conversion=_conv(emcy_codes or {}), receivers=[MASTER],
                           comment=note("CiA 301/402 error code; 0 = error reset / no error")),
                    Signal("Error_Register", 16, 8, receivers=[MASTER], comment=note("0x1001")),
                    Signal("Manufacturer_Alarm", 24, 8, receivers=[MASTER], comment=note("manufacturer byte 0")),
                    Signal("Manufacturer_Detail", 32, 32, receivers=[MASTER], comment=note("manufacturer bytes 1..4")),
                ],
                senders=[name], send_type="Event", comment="EMCY: one per event, and one 0x0000 on clear"),
        Message(frame_id=FunctionCode.SDO_RX + node_id, name=f"{name}_SDO_Request", length=SDO_LENGTH,
                signals=sdo("client command", {c.value: c.name for c in ClientCommand}, name),
                senders=[MASTER], send_type="Event", comment=f"SDO client -> server (node {node_id})"),
        Message(frame_id=FunctionCode.SDO_TX + node_id, name=f"{name}_SDO_Response", length=SDO_LENGTH,
                signals=sdo("server command", {c.value: c.name for c in ServerCommand}, MASTER),
                senders=[name], send_type="Event", comment=f"SDO server -> client (node {node_id})"),
    ]


def cyclic_database(
    od: ObjectDictionary,
    node_ids: Iterable[int],
    device: str = "Node",
    choices: Mapping[tuple[int, int], Mapping[int, str]] | None = None,
    emcy_codes: Mapping[int, str] | None = None,
    cycle_ms: int = 1,
    other_nodes: Iterable[int] = NODE_IDS,
) -> Database:
    """The bus as a cantools database (see the module docstring): NMT, SYNC, TIME; per device node its
    default PDOs, heartbeat, EMCY and SDO; per id of ``other_nodes`` that is not one, heartbeat, EMCY
    and SDO as ``NodeN``."""
    choices = choices or {}
    ids = list(node_ids)
    nodes = [Node(MASTER, comment="the CANopen master (NMT, SYNC producer, card or host)")]
    messages = _broadcast_messages(cycle_ms)
    for node_id in ids:
        name = f"{device}{node_id}"
        nodes.append(Node(name, comment=f"{od.name}, node id {node_id}"))
        messages += _pdo_messages(od, node_id, name, choices, cycle_ms)
        messages += _node_messages(name, node_id, emcy_codes)
    for node_id in other_nodes:
        if node_id in ids:
            continue
        name = f"Node{node_id}"
        nodes.append(Node(name, comment=f"any CANopen node with id {node_id} (0x{node_id:02X})"))
        messages += _node_messages(name, node_id, None, detailed=False)
    return Database(messages=messages, nodes=nodes, version="")
