"""The CANopen protocol facts, declared once: COB-IDs, NMT, SDO command specifiers, CiA 402 words,
the EMCY codes the stack emits and the bits of the error register (0x1001).

Every module that builds or reads a CANopen frame takes its numbers from here: the slave stack
(:mod:`hil.canopen`), the drive, the joint card, the host, the conformance suite and both SDO
clients. Nothing here depends on anything else in ``hil``.

COB-IDs (CiA 301 §7.3.5, the pre-defined connection set): an 11-bit identifier is a 4-bit function
code and a 7-bit node id. The broadcast objects (NMT, SYNC, TIME) carry node id 0; every other
object is ``base + node id`` with the node id in 1..127 (:func:`cob_id`). EMCY and SYNC share
function code 0b0001: SYNC is 0x080 itself, EMCY is 0x080 + node id, so EMCY is a base of its own
(:data:`EMCY_BASE`), not a member of :class:`FunctionCode` (an ``IntEnum`` would make it an alias of
``SYNC``).

CiA 402 (IEC 61800-7-201): the controlword bits (:class:`Controlword`), the device control
commands and the controlword that requests each (:class:`Command`, :data:`CONTROLWORDS`), the
statusword bits (:class:`Statusword`), the state each statusword shows (:class:`State`,
:func:`state_of`) and the power-up path a master walks (:data:`POWER_UP`).
"""

from __future__ import annotations

import binascii
from enum import Enum, IntEnum, IntFlag
from typing import Final

# --- COB-IDs ------------------------------------------------------------------------------------


class FunctionCode(IntEnum):
    """COB-ID bases of the CiA 301 pre-defined connection set (EMCY: :data:`EMCY_BASE`)."""

    NMT = 0x000
    SYNC = 0x080
    TIME = 0x100
    TPDO1 = 0x180
    RPDO1 = 0x200
    TPDO2 = 0x280
    RPDO2 = 0x300
    TPDO3 = 0x380
    RPDO3 = 0x400
    TPDO4 = 0x480
    RPDO4 = 0x500
    SDO_TX = 0x580  # server -> client
    SDO_RX = 0x600  # client -> server
    HEARTBEAT = 0x700  # also NMT error control: boot-up


EMCY_BASE: Final = 0x080  #: EMCY of node n is 0x080 + n (SYNC is 0x080 with no node id)
COB_ID_MASK: Final = 0x7FF  #: the 11-bit identifier of a COB-ID object (0x1005, 0x1014, 0x1400+n, ...)
NODE_ID_MIN: Final = 1
NODE_ID_MAX: Final = 127
NODE_IDS: Final = range(NODE_ID_MIN, NODE_ID_MAX + 1)
#: the COB-ID bases of PDO 1..4 in each direction (plain ints: they are added to on the frame path)
_F = FunctionCode
TPDO_BASES: Final = tuple(int(f) for f in (_F.TPDO1, _F.TPDO2, _F.TPDO3, _F.TPDO4))
RPDO_BASES: Final = tuple(int(f) for f in (_F.RPDO1, _F.RPDO2, _F.RPDO3, _F.RPDO4))
del _F


def cob_id(base: int, node_id: int) -> int:
    """The COB-ID of a node's object: ``base + node_id`` (ValueError outside 1..127)."""
    if not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise ValueError(f"node id must be {NODE_ID_MIN}..{NODE_ID_MAX}, got {node_id}")
    return base + node_id


def node_of(cob: int, base: int) -> int | None:
    """The node id of ``cob`` when it is ``base + n`` with n in 1..127, else None."""
    node = cob - base
    return node if NODE_ID_MIN <= node <= NODE_ID_MAX else None


# --- communication objects (CiA 301 §7.5.2) -------------------------------------------------------


class CommObject(IntEnum):
    """Indices of the communication objects a peer reads or writes to run a node."""

    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    COB_ID_SYNC = 0x1005
    CYCLE_PERIOD = 0x1006  # us: the SYNC period
    COB_ID_EMCY = 0x1014
    CONSUMER_HEARTBEAT = 0x1016  # sub n: node id << 16 | consumer time [ms], 0 = unused
    HEARTBEAT_TIME = 0x1017  # ms: the producer heartbeat time
    IDENTITY = 0x1018


# --- EMCY and the error register (CiA 301 §7.2.7, 0x1001) ------------------------------------


class EmcyCode(IntEnum):
    """CiA 301 communication error codes this stack emits itself."""

    NO_ERROR = 0x0000
    PDO_LENGTH = 0x8210  # PDO not processed due to length error
    PDO_LENGTH_EXCEEDED = 0x8220
    HEARTBEAT = 0x8130  # life guard error or heartbeat error (a consumed heartbeat timed out)


class ErrorRegister(IntEnum):
    """Bits of 0x1001."""

    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


# --- NMT ----------------------------------------------------------------------------------------


class NmtState(IntEnum):
    """NMT states, valued as in the heartbeat byte (INITIALISING: the boot-up frame's 0x00)."""

    INITIALISING = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class NmtCommand(IntEnum):
    """Byte 0 of the NMT frame (byte 1: the node id, 0 = all nodes)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


NMT_ALL_NODES: Final = 0

# --- SDO ----------------------------------------------------------------------------------------


class ClientCommand(IntEnum):
    """Client command specifier (bits 7..5 of byte 0 of a request)."""

    DOWNLOAD_SEGMENT = 0
    INITIATE_DOWNLOAD = 1
    INITIATE_UPLOAD = 2
    UPLOAD_SEGMENT = 3
    ABORT = 4
    BLOCK_UPLOAD = 5
    BLOCK_DOWNLOAD = 6


class ServerCommand(IntEnum):
    """Server command specifier (bits 7..5 of byte 0 of a response)."""

    UPLOAD_SEGMENT = 0
    DOWNLOAD_SEGMENT = 1
    INITIATE_UPLOAD = 2
    INITIATE_DOWNLOAD = 3
    ABORT = 4


SDO_CS_SHIFT: Final = 5  #: the command specifier sits in bits 7..5 of byte 0
SDO_EXPEDITED: Final = 0x02  #: initiate: e, the data is in bytes 4..7
SDO_SIZE_INDICATED: Final = 0x01  #: initiate: s, the size is given (expedited: n; else bytes 4..7)
SDO_TOGGLE: Final = 0x10  #: segment: t, alternates from 0 with every segment
SDO_LAST_SEGMENT: Final = 0x01  #: segment: c, no more segments
SDO_EXPEDITED_MAX: Final = 4  #: bytes an expedited transfer carries
SDO_SEGMENT_DATA: Final = 7  #: bytes a segment carries


def sdo_specifier(command: int) -> int:
    """The command specifier of byte 0 of an SDO frame."""
    return command >> SDO_CS_SHIFT


def sdo_initiate(specifier: int, size: int | None = None) -> int:
    """Byte 0 of an initiate frame: expedited with ``size`` (1..4) bytes, or (None) no data."""
    if size is None:
        return specifier << SDO_CS_SHIFT
    if not 1 <= size <= SDO_EXPEDITED_MAX:
        raise ValueError(f"an expedited transfer carries 1..{SDO_EXPEDITED_MAX} bytes, not {size}")
    return specifier << SDO_CS_SHIFT | (SDO_EXPEDITED_MAX - size) << 2 | SDO_EXPEDITED | SDO_SIZE_INDICATED


def sdo_expedited_size(command: int) -> int:
    """The data bytes of an expedited initiate frame's byte 0 (4 when the size is not indicated)."""
    return SDO_EXPEDITED_MAX - ((command >> 2) & 0x3) if command & SDO_SIZE_INDICATED else SDO_EXPEDITED_MAX


def sdo_segment(specifier: int, toggle: int, unused: int = 0, last: bool = False) -> int:
    """Byte 0 of a segment frame: ``toggle`` 0/1, ``unused`` bytes of 7 (downloads and upload answers)."""
    return specifier << SDO_CS_SHIFT | toggle << 4 | unused << 1 | int(last)


# --- SDO block transfer (CiA 301 §7.2.4.3.9-§7.2.4.3.16) ---------------------------------------------
# The server's block specifiers are not members of ServerCommand: the generated DBC's value table is
# made from that enum (docs/generated/hil.dbc), and it is regenerated by its owner.
SDO_SCS_BLOCK_DOWNLOAD: Final = 5  #: scs of every server answer in a block download
SDO_SCS_BLOCK_UPLOAD: Final = 6  #: scs of every server frame in a block upload (but the sub-block segments)


class BlockCommand(IntEnum):
    """Bits 1..0 of byte 0 of a block frame (cs of the client, ss of the server)."""

    INITIATE = 0
    END = 1
    ACK = 2  # download: the server's block answer; upload: the client's block answer
    START = 3  # upload: the client starts the first sub-block


SDO_BLOCK_CRC: Final = 0x04  #: initiate: cc (client) / sc (server), CRC supported
SDO_BLOCK_SIZE: Final = 0x02  #: initiate: s, the size is in bytes 4..7
SDO_BLOCK_LAST: Final = 0x80  #: sub-block segment: c, the last segment of the transfer
SDO_BLOCK_SEQNO: Final = 0x7F  #: sub-block segment: seqno, 1..blksize
SDO_BLOCK_MAX: Final = 127  #: segments a sub-block may have (blksize 1..127)
SDO_BLOCK_UNUSED_SHIFT: Final = 2  #: end frame: n, bytes of the last segment without data, in bits 4..2
#: where cs / ss sits: bits 1..0 in the client's upload frames and the server's download answers,
#: bit 0 alone in the client's download frames and the server's upload frames (bit 1 is s there)
SDO_BLOCK_COMMAND_WIDE: Final = 0x03
SDO_BLOCK_COMMAND_NARROW: Final = 0x01


def sdo_block(specifier: int, command: BlockCommand, flags: int = 0, unused: int = 0) -> int:
    """Byte 0 of a block frame: ccs/scs, cs/ss, flags (:data:`SDO_BLOCK_CRC`, ...) and an end's n."""
    return specifier << SDO_CS_SHIFT | unused << SDO_BLOCK_UNUSED_SHIFT | flags | command


def sdo_crc(data: bytes, crc: int = 0) -> int:
    """The block transfer CRC: CRC-16-CCITT, polynomial 0x1021, initial value 0 (CiA 301 §7.2.4.3.16)."""
    return binascii.crc_hqx(data, crc)


# --- CiA 402 ------------------------------------------------------------------------------------


class Controlword(IntFlag):
    """0x6040 bits."""

    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2  # 0 = quick stop
    ENABLE_OPERATION = 1 << 3
    FAULT_RESET = 1 << 7
    HALT = 1 << 8


class Command(Enum):
    """The device control commands (CiA 402 Table 'device control commands')."""

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"  # also "disable operation" from OPERATION ENABLED (same bits: 0111)
    ENABLE_OPERATION = "enable operation"  # "switch on + enable operation" from READY TO SWITCH ON
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"

    @property
    def controlword(self) -> int:
        """The controlword a master writes for this command (bits 0-3, 7; the rest 0)."""
        return CONTROLWORDS[self]


_CW = Controlword
#: the controlword of each command, as a master sends it (fault reset: a rising edge of bit 7)
CONTROLWORDS: Final[dict[Command, int]] = {
    Command.DISABLE_VOLTAGE: 0x0000,
    Command.QUICK_STOP: int(_CW.ENABLE_VOLTAGE),
    Command.SHUTDOWN: int(_CW.ENABLE_VOLTAGE | _CW.QUICK_STOP),
    Command.SWITCH_ON: int(_CW.ENABLE_VOLTAGE | _CW.QUICK_STOP | _CW.SWITCH_ON),
    Command.ENABLE_OPERATION: int(_CW.ENABLE_VOLTAGE | _CW.QUICK_STOP | _CW.SWITCH_ON | _CW.ENABLE_OPERATION),
    Command.FAULT_RESET: int(_CW.FAULT_RESET),
}
del _CW


class Statusword(IntFlag):
    """0x6041 bits."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5  # 1 = quick stop NOT active
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT = 1 << 11
    FOLLOWS_COMMAND = 1 << 12  # cyclic synchronous modes: the drive follows the command value


#: the statusword bits that show the state (0-3, 5, 6), and those without quick stop (bit 5)
STATE_MASK: Final = 0x006F
STATE_MASK_SHORT: Final = 0x004F


class State(Enum):
    """The eight states, each with its statusword pattern (bits 0-3, 5, 6)."""

    NOT_READY_TO_SWITCH_ON = 0x0000
    SWITCH_ON_DISABLED = 0x0040
    READY_TO_SWITCH_ON = 0x0021
    SWITCHED_ON = 0x0023
    OPERATION_ENABLED = 0x0027
    QUICK_STOP_ACTIVE = 0x0007
    FAULT_REACTION_ACTIVE = 0x000F
    FAULT = 0x0008

    @property
    def label(self) -> str:
        return self.name.replace("_", " ")

    @property
    def power_enabled(self) -> bool:
        """The power stage drives the motor (torque can be produced)."""
        return self in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE)

    @property
    def mask(self) -> int:
        """The statusword bits that tell this state (bit 5 is "don't care" in four of them)."""
        return STATE_MASK_SHORT if self in _SHORT_MASK else STATE_MASK


#: the power-up path from SWITCH ON DISABLED: each command and the state it gives (transitions 2, 3, 4)
POWER_UP: Final[tuple[tuple[Command, State], ...]] = (
    (Command.SHUTDOWN, State.READY_TO_SWITCH_ON),
    (Command.SWITCH_ON, State.SWITCHED_ON),
    (Command.ENABLE_OPERATION, State.OPERATION_ENABLED),
)

_SHORT_MASK = frozenset(
    {State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED, State.FAULT_REACTION_ACTIVE, State.FAULT}
)
_STATE_PATTERNS = tuple((state, state.mask, state.value & state.mask) for state in State)


def state_of(statusword: int) -> State | None:
    """The state a statusword shows (the masks BaseNode402 and CiA 402 use)."""
    for state, mask, pattern in _STATE_PATTERNS:
        if statusword & mask == pattern:
            return state
    return None
