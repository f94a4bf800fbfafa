"""The global-memory address map, declared once, as data.

Everything the host, the cards, ``hil mem`` and ``docs/registers.md`` know about the memory comes
from this module: the region offsets (:class:`Region`, :class:`WindowOffset`), one ``construct``
``Struct`` per block with the unit, scale, range and description beside every field, the enums and
bit sets the fields hold, and which side writes each block. :mod:`hil.memory.addrmap` derives the
placed map and the fast accessors from it and validates it at import time.

Words are 16-bit little-endian. A *record* block (``consistent=True``) starts with a 32-bit
sequence number and ends with a CRC-32 of everything before it; see ``docs/memory.md``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from enum import Enum, IntEnum, IntFlag

import construct as c

#: the image error codes are firmware_models' (one list, shared with the cards); resolved lazily
#: because importing firmware_models loads numpy and scipy (~1.4 s)
IMAGE_ERROR_CODE = "firmware_models.errors:ImageErrorCode"

# --------------------------------------------------------------------------------------------
# Sizes

WORDS = 32768  #: 32K x 16-bit words (two 32K x 8 SRAMs, seed 000)
BYTES = 2 * WORDS
MAGIC = 0x4D4C4948  #: b"HILM" read as a little-endian 32-bit word
LAYOUT_VERSION = 1
MAX_CARDS = 8
WINDOW_WORDS = 0x100
STAGING_WORDS = 0x2000  #: 8192 words = 16 KiB: a whole algorithm image fits
LOG_WORDS_PER_CARD = 0x800
LOG_ENTRY_WORDS = 16
LOG_ENTRIES = LOG_WORDS_PER_CARD // LOG_ENTRY_WORDS  #: 128 entries per card = 128 ms at 1 ms
EXCHANGE_STRIDE = 0x10


class Region(IntEnum):
    """Word address where each top-level region starts."""

    HEADER = 0x0000
    CARD_WINDOWS = 0x0100  #: card n at CARD_WINDOWS + n * WINDOW_WORDS, n < MAX_CARDS
    EXCHANGE = 0x0900  #: entry n at EXCHANGE + n * EXCHANGE_STRIDE
    DOWNLOAD = 0x0A00
    STAGING = 0x1000
    LOG = 0x3000  #: card n's ring at LOG + n * LOG_WORDS_PER_CARD
    TOP_RESERVED = 0x7000


class WindowOffset(IntEnum):
    """Word offset of each block inside a card window."""

    COMMAND = 0x00
    STATUS = 0x10
    MAILBOX_H2C = 0x30
    MAILBOX_C2H = 0x40
    LOG_CARD = 0x50
    LOG_HOST = 0x58
    SENSORS = 0x80  #: seed 002 (UNIQ) layout only
    DPRAM = 0xA0  #: seed 002 (UNIQ) layout only


class DownloadOffset(IntEnum):
    """Word offset of the download handshake registers inside the download region."""

    REQUEST = 0x00
    STATUS = 0x10


# --------------------------------------------------------------------------------------------
# Enums and bit sets held by fields


class Side(Enum):
    """Who opened the memory; decides which blocks may be written."""

    HOST = "host"
    CARD = "card"
    TOOL = "tool"  #: permissive: any mapped field except the read-only constants (hil mem --force)


class Access(Enum):
    """Who writes a block."""

    RO = "ro"  #: written once at creation, read-only afterwards
    HOST = "host"
    CARD = "card"


class CardLayout(IntEnum):
    """Card-window layout of a system (header.card_layout)."""

    SCARA = 0  #: seed 000: TMS320C50 joint controllers
    UNIQ = 1  #: seed 002: NASA/UNIQ controller cards (sensor structure + dual-port torque command)


class SystemState(IntEnum):
    STOPPED = 0
    STARTING = 1
    RUNNING = 2
    STOPPING = 3
    FAULT = 4


class CardState(IntEnum):
    OFF = 0
    BOOT = 1
    IDLE = 2  #: no algorithm running
    DOWNLOADING = 3
    READY = 4  #: algorithm loaded, servo off
    RUNNING = 5
    FAULT = 6


class CardFault(IntFlag):
    OVERRUN = 0x0001  #: a sample took longer than the sample period
    DRIVE_ALARM = 0x0002
    FOLLOWING_ERROR = 0x0004
    ENCODER = 0x0008
    DOWNLOAD = 0x0010  #: last download refused (see download_error)
    HOST_HEARTBEAT = 0x0020  #: host heartbeat stopped
    DA_SATURATED = 0x0040
    AD_RANGE = 0x0080
    CAN = 0x0100
    WATCHDOG = 0x0200


class ServoRequest(IntEnum):
    OFF = 0
    ON = 1


class ControlMode(IntEnum):
    IDLE = 0
    POSITION = 1
    VELOCITY = 2
    CURRENT = 3  #: D/A code = current command (seed 000)
    TRAJECTORY = 4  #: follow trajectory_slot
    VOLTAGE = 5  #: seed 002 voltage control


class AlgorithmControl(IntEnum):
    NONE = 0
    START = 1
    STOP = 2
    ACTIVATE = 3  #: switch to the validated downloaded image at the next sample boundary
    RESET_STATE = 4  #: clear integrators / adaptive estimates


class DownloadRequest(IntEnum):
    NONE = 0
    BEGIN = 1
    CHUNK = 2
    COMMIT = 3
    ABORT = 4


class DownloadStatus(IntEnum):
    IDLE = 0
    BUSY = 1
    CHUNK_OK = 2
    ACCEPTED = 3
    REFUSED = 4


class HandshakeCode(IntEnum):
    """Why the download *transfer* failed (the image's own checks use ImageErrorCode)."""

    NONE = 0
    CHUNK_CRC = 1  #: the chunk in the staging buffer does not match chunk_crc
    SEQUENCE = 2  #: chunk_index out of order
    LENGTH = 3  #: chunk or total length does not fit
    BUSY = 4  #: a download is already in progress
    WRONG_CARD = 5
    TIMEOUT = 6
    ABORTED = 7
    NOT_BEGUN = 8  #: CHUNK or COMMIT without BEGIN


class UniqFault(IntFlag):
    """Seed 002 fault status variable."""

    TORQUE_LIMIT = 0x0001  #: torque requested exceeds the motor limit
    AMPLIFIER_OFF = 0x0002  #: a power amplifier appears to be off
    OVER_TEMPERATURE = 0x0004
    BUS_UNDERVOLTAGE = 0x0008
    BUS_OVERVOLTAGE = 0x0010
    RESOLVER = 0x0020
    OVERCURRENT = 0x0040
    REGEN_DROPOUT = 0x0080  #: PWM dropped to zero in regeneration (seed 002 sec. 7.3)


class DriveMode(IntEnum):
    CURRENT = 0
    VOLTAGE = 1


#: CiA 402 statusword bits, declared from bit 15 down (see :data:`STATUSWORD_BITS`)
STATUSWORD_BITS: tuple[str, ...] = (
    "manufacturer_15",
    "manufacturer_14",
    "op_mode_13",
    "op_mode_12",
    "internal_limit",
    "target_reached",
    "remote",
    "manufacturer_8",
    "warning",
    "switch_on_disabled",
    "quick_stop",
    "voltage_enabled",
    "fault",
    "operation_enabled",
    "switched_on",
    "ready_to_switch_on",
)


# --------------------------------------------------------------------------------------------
# Field declaration: a construct subcon wrapped with its metadata


@dataclass(frozen=True)
class FieldMeta:
    """What sits beside a field in the declaration: how to show and check it."""

    kind: str  #: "uint", "int", "enum", "flags", "bits", "str"
    unit: str = ""
    scale: float = 1.0  #: physical = raw * scale
    lo: int | None = None  #: raw range, inclusive (default: the type's range)
    hi: int | None = None
    enum_cls: type[IntEnum] | type[IntFlag] | None = None
    bits: tuple[str, ...] = ()
    enum_ref: str | None = None  #: "module:Name" of an enum owned elsewhere, imported on first use

    @property
    def enum(self) -> type[IntEnum] | type[IntFlag] | None:
        if self.enum_cls is None and self.enum_ref is not None:
            return _resolve(self.enum_ref)
        return self.enum_cls

    @property
    def enum_name(self) -> str | None:
        """The enum's name without importing it."""
        if self.enum_cls is not None:
            return self.enum_cls.__name__
        return self.enum_ref.rpartition(":")[2] if self.enum_ref else None


_RESOLVED: dict[str, type[IntEnum] | type[IntFlag]] = {}


def _resolve(ref: str) -> type[IntEnum] | type[IntFlag]:
    e = _RESOLVED.get(ref)
    if e is None:
        module, _, name = ref.partition(":")
        e = getattr(importlib.import_module(module), name)
        if not (isinstance(e, type) and issubclass(e, IntEnum | IntFlag)):
            raise TypeError(f"{ref} is not an IntEnum")
        _RESOLVED[ref] = e
    return e


class Meta(c.Subconstruct):
    """Pass-through subconstruct that carries a field's :class:`FieldMeta`."""

    def __init__(self, subcon: c.Construct, meta: FieldMeta) -> None:
        super().__init__(subcon)
        self.meta = meta


_INTS: dict[str, c.Construct] = {
    "u16": c.Int16ul,
    "i16": c.Int16sl,
    "u32": c.Int32ul,
    "i32": c.Int32sl,
}


def num(
    name: str,
    typ: str,
    doc: str,
    *,
    unit: str = "",
    scale: float = 1.0,
    lo: int | None = None,
    hi: int | None = None,
) -> c.Construct:
    """An integer field (``typ`` in u16, i16, u32, i32)."""
    kind = "int" if typ.startswith("i") else "uint"
    return name / Meta(_INTS[typ], FieldMeta(kind, unit, scale, lo, hi)) * doc


def enum(name: str, e: type[IntEnum], doc: str) -> c.Construct:
    return name / Meta(c.Enum(c.Int16ul, e), FieldMeta("enum", enum_cls=e)) * doc


def enum_ref(name: str, ref: str, doc: str) -> c.Construct:
    """A u16 holding an enum owned by another package (``module:Name``), imported only when a
    name or a physical view is asked for: the memory does not pull that package in on import."""
    return name / Meta(c.Int16ul, FieldMeta("enum", enum_ref=ref)) * doc


def flags(name: str, f: type[IntFlag], doc: str) -> c.Construct:
    return name / Meta(c.FlagsEnum(c.Int16ul, f), FieldMeta("flags", enum_cls=f)) * doc


def bits16(name: str, names: tuple[str, ...], doc: str) -> c.Construct:
    """A 16-bit little-endian register of single-bit flags, ``names`` from bit 15 down.

    construct's BitStruct reads the first byte first, most significant bit first; a little-endian
    register therefore needs ByteSwapped around it (STYLE.md traps).
    """
    if len(names) != 16:
        raise ValueError(f"{name}: a 16-bit register needs 16 bit names, got {len(names)}")
    inner = c.ByteSwapped(c.BitStruct(*[n / c.Flag for n in names]))
    return name / Meta(inner, FieldMeta("bits", bits=names)) * doc


def text(name: str, length: int, doc: str) -> c.Construct:
    return name / Meta(c.PaddedString(length, "ascii"), FieldMeta("str")) * doc


def seq() -> c.Construct:
    return num("seq", "u32", "Record sequence number, +1 on every write (consistency protocol)")


def crc() -> c.Construct:
    return num("crc", "u32", "CRC-32 (zlib) of the record's preceding bytes (consistency protocol)")


def reserved(words: int) -> c.Construct:
    return c.Padding(2 * words)


# --------------------------------------------------------------------------------------------
# Blocks


@dataclass(frozen=True)
class BlockDecl:
    """One block: its construct layout, who writes it, and whether it is a checksummed record."""

    name: str
    struct: c.Struct
    access: Access
    consistent: bool
    doc: str
    doorbell: bool = False  #: a write wakes processes waiting on this record


HEADER = BlockDecl(
    "header",
    c.Struct(
        num("magic", "u32", 'Magic number 0x4D4C4948 (b"HILM")'),
        num("layout_version", "u16", "Address-map layout version"),
        enum("card_layout", CardLayout, "Card-window layout of this system"),
        num("axes", "u16", "Number of joint cards (axes)", lo=1, hi=MAX_CARDS),
        num("max_cards", "u16", "Card windows the map reserves"),
        num("sample_period", "u32", "Control sample period", unit="s", scale=1e-6, lo=1),
        num("words", "u16", "Size of the memory in 16-bit words"),
        num("window_words", "u16", "Size of one card window in words"),
        num("staging_words", "u16", "Size of the download staging buffer in words"),
        num("log_entries", "u16", "Entries in each card's logging ring"),
        reserved(2),  # nothing run-specific in the image: lock-step runs give bit-identical memories
        num("host_heartbeat", "u16", "Incremented by the host every sample; cards watch it"),
        enum("system_state", SystemState, "System state set by the host"),
    ),
    Access.RO,
    False,
    "Identification and system constants, written once at creation; the host's heartbeat and "
    "system state are single words the host writes.",
)

#: header fields the host writes after creation (the rest are read-only constants)
HEADER_HOST_FIELDS = frozenset({"host_heartbeat", "system_state"})

COMMAND = BlockDecl(
    "command",
    c.Struct(
        seq(),
        enum("servo_request", ServoRequest, "Servo on/off request (CSA12 step 1)"),
        num("reset_request", "u16", "Servo reset request: the card acts on every change (CSA12 step 2)"),
        enum("control_mode", ControlMode, "Control mode"),
        num("trajectory_slot", "u16", "Trajectory slot to follow in TRAJECTORY mode"),
        num("setpoint_position", "i32", "Position setpoint", unit="count"),
        num("setpoint_velocity", "i32", "Velocity setpoint / feedforward", unit="count/s"),
        num("feedforward", "i16", "Current feedforward in D/A units", unit="V", scale=20 / 4096, lo=-2048, hi=2047),
        enum("algorithm_control", AlgorithmControl, "Algorithm control request"),
        crc(),
    ),
    Access.HOST,
    True,
    "Host -> card command block.",
)

STATUS = BlockDecl(
    "status",
    c.Struct(
        seq(),
        enum("card_state", CardState, "Card state"),
        flags("fault_bits", CardFault, "Fault bits"),
        bits16("drive_state", STATUSWORD_BITS, "Drive state: CiA 402 statusword of the card's drive"),
        enum_ref("download_error", IMAGE_ERROR_CODE, "Error code of the last download image (0 = accepted)"),
        num("position", "i32", "Actual position (32-bit encoder counts)", unit="count"),
        num("velocity", "i32", "Actual velocity", unit="count/s"),
        num("dac_code", "i16", "Last 12-bit D/A code, two's complement", unit="V", scale=20 / 4096, lo=-2048, hi=2047),
        num("adc_code", "i16", "Last 12-bit A/D code, two's complement", unit="V", scale=20 / 4096, lo=-2048, hi=2047),
        num("encoder_count", "u16", "Raw 16-bit encoder counter (wraps)", unit="count"),
        num("cycles_used", "u16", "DSP cycles used by the last sample (20 MIPS: 20000 = 1 ms)", unit="cycle"),
        num("sample_counter", "u32", "Samples run since boot"),
        num("overrun_count", "u32", "Samples that overran the sample period"),
        num("heartbeat", "u16", "Incremented by the card every sample"),
        num("algorithm_version", "u16", "Version of the running algorithm image"),
        num("algorithm_crc", "u32", "CRC-32 of the running algorithm image"),
        text("algorithm_name", 8, "Name of the running algorithm (ASCII, NUL padded)"),
        crc(),
    ),
    Access.CARD,
    True,
    "Card -> host status block.",
)


def _mailbox(name: str, access: Access, direction: str, ack_of: str) -> BlockDecl:
    return BlockDecl(
        name,
        c.Struct(
            seq(),
            num("count", "u32", f"Messages sent {direction}; the doorbell rings when it changes"),
            num("code", "u16", "Message code (meaning agreed by sender and receiver)"),
            num("arg", "u16", "Message argument"),
            num("value", "u32", "Message value"),
            num("ack", "u32", f"Count of {ack_of} messages taken (clears that doorbell)"),
            crc(),
        ),
        access,
        True,
        f"Mailbox {direction}: one message deep, overwritten by the next; its ack clears the other "
        "direction's flag.",
        doorbell=True,
    )


MAILBOX_H2C = _mailbox("mailbox_h2c", Access.HOST, "host -> card", "card -> host")
MAILBOX_C2H = _mailbox("mailbox_c2h", Access.CARD, "card -> host", "host -> card")

LOG_CARD = BlockDecl(
    "log_card",
    c.Struct(
        seq(),
        num("head", "u32", "Log entries written since creation (entry i at slot i mod log_entries)"),
        num("overruns", "u32", "Entries dropped because the ring was full"),
        crc(),
    ),
    Access.CARD,
    True,
    "Logging ring, card side.",
)

LOG_HOST = BlockDecl(
    "log_host",
    c.Struct(seq(), num("tail", "u32", "Log entries drained by the host"), crc()),
    Access.HOST,
    True,
    "Logging ring, host side.",
)

SENSORS = BlockDecl(
    "sensors",
    c.Struct(
        seq(),
        num("motor_resolver", "u16", "Motor shaft (input) resolver angle", unit="rad", scale=6.283185307179586 / 65536),
        num("coarse_resolver", "u16", "Coarse output resolver angle", unit="rad", scale=6.283185307179586 / 65536),
        num("fine_resolver", "u16", "Fine output resolver angle (within one coarse step)", unit="rad",
            scale=6.283185307179586 / 65536),
        num("motor_temperature", "i16", "Motor temperature", unit="degC", scale=0.1),
        num("strain_torque", "i16", "Strain-gauge output torque", unit="N*m", scale=0.02),
        num("bus_voltage", "u16", "Amplifier bus voltage", unit="V", scale=0.01),
        num("bus_current", "i16", "Amplifier bus current", unit="A", scale=0.001),
        flags("fault_status", UniqFault, "Fault status variable (seed 002 sec. 3.3)"),
        num("pwm", "u16", "PWM command, 0..255 = 0..100 % duty", unit="count", lo=0, hi=255),
        num("regenerating", "u16", "1 while the amplifier regenerates into the load resistors", lo=0, hi=1),
        num("sample_counter", "u32", "Current-loop samples (8 kHz) since boot"),
        crc(),
    ),
    Access.CARD,
    True,
    "Seed 002 card memory structure: digitised sensor readings and the fault status variable.",
)

DPRAM = BlockDecl(
    "dpram",
    c.Struct(
        seq(),
        num("torque_command", "i16", "Desired joint torque", unit="N*m", scale=0.02),
        enum("drive_mode", DriveMode, "Current or voltage control"),
        num("velocity_command", "i16", "Velocity command for voltage control", unit="rad/s", scale=0.01),
        reserved(1),
        crc(),
    ),
    Access.HOST,
    True,
    "Seed 002 dual-port RAM: torque command at its designated address.",
)

EXCHANGE = BlockDecl(
    "exchange",
    c.Struct(
        seq(),
        num("sample_counter", "u32", "Card sample counter when published"),
        num("position", "i32", "Actual position", unit="count"),
        num("velocity", "i32", "Actual velocity", unit="count/s"),
        enum("card_state", CardState, "Card state"),
        reserved(1),
        crc(),
    ),
    Access.CARD,
    True,
    "Inter-card exchange entry: each card publishes its state every sample; every card reads all.",
)

DOWNLOAD_REQUEST = BlockDecl(
    "request",
    c.Struct(
        seq(),
        enum("request", DownloadRequest, "Handshake request"),
        num("card", "u16", "Target card", lo=0, hi=MAX_CARDS - 1),
        num("length", "u32", "Total image length", unit="byte"),
        num("image_crc", "u32", "CRC-32 of the whole image"),
        num("chunk_index", "u16", "Index of the chunk in the staging buffer"),
        num("chunk_count", "u16", "Number of chunks of the image"),
        num("chunk_length", "u16", "Bytes of this chunk in the staging buffer", unit="byte",
            lo=0, hi=2 * STAGING_WORDS),
        num("tag", "u16", "Request tag, echoed by the card"),
        num("chunk_crc", "u32", "CRC-32 of this chunk"),
        crc(),
    ),
    Access.HOST,
    True,
    "Download handshake, host side. A write wakes waiters (RecordView.wait_change).",
    doorbell=True,
)

DOWNLOAD_STATUS = BlockDecl(
    "status",
    c.Struct(
        seq(),
        enum("status", DownloadStatus, "Handshake status"),
        enum_ref("error_code", IMAGE_ERROR_CODE, "Why the image was refused (firmware_models ImageErrorCode)"),
        num("tag", "u16", "Tag of the request answered"),
        num("card", "u16", "Card answering"),
        num("chunk_index", "u16", "Last chunk accepted"),
        enum("transfer_error", HandshakeCode, "Why the transfer failed"),
        num("received", "u32", "Image bytes received so far", unit="byte"),
        crc(),
    ),
    Access.CARD,
    True,
    "Download handshake, card side (written by the addressed card). A write wakes waiters.",
    doorbell=True,
)

LOG_ENTRY = BlockDecl(
    "entry",
    c.Struct(
        seq(),
        num("index", "u32", "Absolute entry number (head when written)"),
        num("sample_counter", "u32", "Card sample counter"),
        num("position", "i32", "Actual position", unit="count"),
        num("setpoint_position", "i32", "Position setpoint", unit="count"),
        num("velocity", "i32", "Actual velocity", unit="count/s"),
        num("dac_code", "i16", "D/A code", unit="V", scale=20 / 4096, lo=-2048, hi=2047),
        num("adc_code", "i16", "A/D code", unit="V", scale=20 / 4096, lo=-2048, hi=2047),
        crc(),
    ),
    Access.CARD,
    True,
    "Logging ring entry, filled by the card every sample.",
)

#: blocks of every card window, by layout: (offset, block)
WINDOW_BLOCKS: dict[CardLayout, tuple[tuple[WindowOffset, BlockDecl], ...]] = {
    CardLayout.SCARA: (
        (WindowOffset.COMMAND, COMMAND),
        (WindowOffset.STATUS, STATUS),
        (WindowOffset.MAILBOX_H2C, MAILBOX_H2C),
        (WindowOffset.MAILBOX_C2H, MAILBOX_C2H),
        (WindowOffset.LOG_CARD, LOG_CARD),
        (WindowOffset.LOG_HOST, LOG_HOST),
    ),
}
WINDOW_BLOCKS[CardLayout.UNIQ] = (
    *WINDOW_BLOCKS[CardLayout.SCARA],
    (WindowOffset.SENSORS, SENSORS),
    (WindowOffset.DPRAM, DPRAM),
)


@dataclass(frozen=True)
class RegionDecl:
    """A top-level region of the map (for docs, tiling checks and holes)."""

    name: str
    start: int
    words: int
    doc: str
    mapped: bool  #: False: reserved space, every access is a bus error


REGIONS: tuple[RegionDecl, ...] = (
    RegionDecl("header", Region.HEADER, 0x100, "Header (16 words used, the rest reserved)", True),
    RegionDecl("card_windows", Region.CARD_WINDOWS, MAX_CARDS * WINDOW_WORDS,
               f"{MAX_CARDS} card windows of {WINDOW_WORDS:#x} words; windows beyond the axis count are holes",
               True),
    RegionDecl("exchange", Region.EXCHANGE, 0x100,
               f"Inter-card exchange: {MAX_CARDS} entries of {EXCHANGE_STRIDE:#x} words", True),
    RegionDecl("download", Region.DOWNLOAD, 0x600, "Download handshake registers (the rest reserved)", True),
    RegionDecl("staging", Region.STAGING, STAGING_WORDS, "Download staging buffer, host-written raw words", True),
    RegionDecl("log", Region.LOG, MAX_CARDS * LOG_WORDS_PER_CARD,
               f"Logging rings: {LOG_ENTRIES} entries of {LOG_ENTRY_WORDS} words per card", True),
    RegionDecl("reserved_top", Region.TOP_RESERVED, WORDS - Region.TOP_RESERVED,
               "Reserved (free for trajectory tables); bus error", False),
)
