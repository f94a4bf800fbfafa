"""A cantools database of a node type's cyclic frames, from its object dictionary's default PDOs.

Per node id: every PDO that is valid by default (its mapped entries as signals, in mapping order,
little-endian), the heartbeat / boot-up frame and the EMCY frame; once: SYNC. Written with
cantools' own database classes, so its DBC writer does the formatting.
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
from hil.canopen.protocol import COB_ID_MASK, EMCY_BASE, FunctionCode, NmtState

MASTER = "Master"


def identifier(text: str) -> str:
    """A DBC identifier (C identifier) for a CANopen object name."""
    words = re.findall(r"[A-Za-z0-9]+", text)
    name = "_".join(w[:1].upper() + w[1:] for w in words)
    return name if name[:1].isalpha() else f"X_{name}"


def _choices(table: Mapping[int, str] | None) -> OrderedDict[int, str | NamedSignalValue] | None:
    return OrderedDict(sorted(table.items())) if table else None


def _signal(entry: Entry, start: int, prefix: str, choices: Mapping[int, str] | None, receivers: list[str]) -> Signal:
    dtype = entry.dtype
    conversion = BaseConversion.factory(scale=1, offset=0, choices=_choices(choices),
                                        is_float=dtype.is_float)
    comment = f"0x{entry.index:04X}:{entry.subindex:02X} {entry.name}"
    if entry.description:
        comment += f": {entry.description}"
    return Signal(
        name=f"{prefix}{identifier(entry.name)}",
        start=start,
        length=dtype.bits,
        byte_order="little_endian",
        is_signed=dtype.is_signed,
        conversion=conversion,
        minimum=entry.low,
        maximum=entry.high,
        unit=entry.unit or None,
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


def cyclic_database(
    od: ObjectDictionary,
    node_ids: Iterable[int],
    device: str = "Node",
    choices: Mapping[tuple[int, int], Mapping[int, str]] | None = None,
    emcy_codes: Mapping[int, str] | None = None,
    cycle_ms: int = 1,
) -> Database:
    """SYNC, and per node: its default PDOs, heartbeat and EMCY, as a cantools database."""
    choices = choices or {}
    nodes = [Node(MASTER, comment="the CANopen master (NMT, SYNC producer, card or host)")]
    messages = [Message(frame_id=FunctionCode.SYNC, name="SYNC", length=0, signals=[], senders=[MASTER],
                        send_type="Cyclic", cycle_time=cycle_ms, comment="SYNC, once per sample period")]
    nmt_choices = {s.value: s.name for s in NmtState}
    for node_id in node_ids:
        name = f"{device}{node_id}"
        nodes.append(Node(name, comment=f"{od.name}, node id {node_id}"))
        messages += _pdo_messages(od, node_id, name, choices, cycle_ms)
        messages.append(Message(
            frame_id=FunctionCode.HEARTBEAT + node_id, name=f"{name}_Heartbeat", length=1,
            signals=[Signal("NMT_State", 0, 8, conversion=BaseConversion.factory(choices=_choices(nmt_choices)),
                            receivers=[MASTER], comment="NMT state; 0 = boot-up")],
            senders=[name], send_type="Cyclic", comment="heartbeat (0x1017 ms) and boot-up",
        ))
        code_conv = BaseConversion.factory(choices=_choices(emcy_codes))
        messages.append(Message(
            frame_id=EMCY_BASE + node_id, name=f"{name}_EMCY", length=8,
            signals=[
                Signal("Error_Code", 0, 16, conversion=code_conv, receivers=[MASTER],
                       comment="CiA 301/402 error code; 0 = error reset / no error"),
                Signal("Error_Register", 16, 8, receivers=[MASTER], comment="0x1001"),
                Signal("Manufacturer_Alarm", 24, 8, receivers=[MASTER], comment="manufacturer byte 0"),
                Signal("Manufacturer_Detail", 32, 32, receivers=[MASTER], comment="manufacturer bytes 1..4"),
            ],
            senders=[name], send_type="Event", comment="EMCY: one per event, and one 0x0000 on clear",
        ))
    return Database(messages=messages, nodes=nodes, version="")
