"""The global memory: 32K x 16-bit words shared by the host and the joint cards.

    from hil.memory import GlobalMemory
    with GlobalMemory.create("scara", axes=4, card_layout="scara") as mem:   # host side
        mem.card(2).command.write(servo_request="ON", setpoint_position=1000)
    with GlobalMemory.open("scara", side="card", card=2) as mem:             # card 2
        mem.card(2).status.write(position=998, velocity=-3)
        mem.card(2).status.position          # raw 998
        mem.card(2).status.phys.dac_code     # volts

The map is declared once in :mod:`hil.memory.layout`; ``docs/registers.md`` is generated from it
(``python -m hil.memory.docs --write``). See ``docs/memory.md`` for the consistency protocol.
"""

from firmware_models.errors import ImageErrorCode  # the codes of status.download_error
from hil.memory.addrmap import AddressMap, BlockSpec, FieldInfo, Placement, address_map
from hil.memory.cycles import Lane
from hil.memory.errors import (
    AccessError,
    ArgumentError,
    BusError,
    ConsistencyError,
    FieldValueError,
    LayoutError,
    MapError,
    MemoryExistsError,
    MemoryFault,
    MemoryNotFoundError,
    UnknownFieldError,
)
from hil.memory.files import list_memories, memory_path, remove
from hil.memory.global_memory import GlobalMemory
from hil.memory.layout import (
    AlgorithmControl,
    CardFault,
    CardLayout,
    CardState,
    ControlMode,
    DownloadRequest,
    DownloadStatus,
    DriveMode,
    HandshakeCode,
    Region,
    ServoRequest,
    Side,
    SystemState,
    UniqFault,
    WindowOffset,
)
from hil.memory.protocols import LogRing, Mailbox, Message
from hil.memory.records import RecordView
from hil.memory.views import BlockView, PlainView, Snapshot
from hil.memory.windows import CardWindow

__all__ = [
    "AccessError",
    "AddressMap",
    "AlgorithmControl",
    "ArgumentError",
    "BlockSpec",
    "BlockView",
    "BusError",
    "CardFault",
    "CardLayout",
    "CardState",
    "CardWindow",
    "ConsistencyError",
    "ControlMode",
    "DownloadRequest",
    "DownloadStatus",
    "DriveMode",
    "FieldInfo",
    "FieldValueError",
    "GlobalMemory",
    "HandshakeCode",
    "ImageErrorCode",
    "Lane",
    "LayoutError",
    "LogRing",
    "Mailbox",
    "MapError",
    "MemoryExistsError",
    "MemoryFault",
    "MemoryNotFoundError",
    "Message",
    "Placement",
    "PlainView",
    "RecordView",
    "Region",
    "ServoRequest",
    "Side",
    "Snapshot",
    "SystemState",
    "UniqFault",
    "UnknownFieldError",
    "WindowOffset",
    "address_map",
    "list_memories",
    "memory_path",
    "remove",
]
