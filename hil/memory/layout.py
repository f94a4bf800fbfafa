"""The global-memory address map, declared once, as data.

Everything the host, the cards, ``hil mem`` and ``docs/registers.md`` know about the memory comes
from this module: the region offsets (:class:`Region`, :class:`WindowOffset`), one ``construct``
``Struct`` per block with the unit, scale, range and description beside every field, the enums and
bit sets the fields hold, and which side writes each block. :mod:`hil.memory.addrmap` derives the
placed map and the fast accessors from it and validates it when a map is built.

Words are 16-bit little-endian. A *record* block (``consistent=True``) starts with a 32-bit
sequence number and ends with a CRC-32 of everything before it; see ``docs/memory.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum, IntFlag

import construct as c

from firmware_models.errors import ImageErrorCode  # the codes a card writes when it refuses an image
from hil.canopen.protocol import Statusword
from hil.joint_card.converters import CODE_MAX, CODE_MIN, LSB
from hil.memory.fields import bit_names, bits16, crc, enum, flags, num, reserved, seq, text

# --------------------------------------------------------------------------------------------
# Sizes

WORDS = 32768  #: 32K x 16-bit words (two 32K x 8 SRAMs, seed 000)
BYTES = 2 * WORDS
MAGIC = 0x4D4C4948  #: b"HILM" read as a little-endian 32-bit word
LAYOUT_VERSION = 4  #: 2: the exchange entry holds two samples; 3: the VME cage's region; 4: its move request and answer
MAX_CARDS = 8
WINDOW_WORDS = 0x100
STAGING_WORDS = 0x2000  #: 8192 words = 16 KiB: a whole algorithm image fits
STAGING_BYTES = 2 * STAGING_WORDS  #: the staging buffer in bytes: the largest chunk of a download
LOG_WORDS_PER_CARD = 0x800
LOG_ENTRY_WORDS = 16
LOG_ENTRIES = LOG_WORDS_PER_CARD // LOG_ENTRY_WORDS  #: 128 entries per card = 128 ms at 1 ms
EXCHANGE_STRIDE = 0x20  #: 18 words used: the values of a card's last two samples


class Region(IntEnum):
    """Word address where each top-level region starts."""

    HEADER = 0x0000
    CARD_WINDOWS = 0x0100  #: card n at CARD_WINDOWS + n * WINDOW_WORDS, n < MAX_CARDS
    EXCHANGE = 0x0900  #: entry n at EXCHANGE + n * EXCHANGE_STRIDE
    DOWNLOAD = 0x0A00
    STAGING = 0x1000
    LOG = 0x3000  #: card n's ring at LOG + n * LOG_WORDS_PER_CARD
    VME = 0x7000  #: seed 002: support module k's record at VME + k * VME_MODULE_WORDS
    TOP_RESERVED = 0x7400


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
    HOST_HEARTBEAT = 0x0020  #: host heartbeat stopped (not implemented: see STATUS.fault_bits)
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
    TRAJECTORY = 4  #: runs the model as POSITION does; following trajectory_slot is not implemented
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


#: CiA 402 statusword bits (hil.canopen.protocol.Statusword), from bit 15 down
STATUSWORD_BITS: tuple[str, ...] = bit_names(Statusword)


# --------------------------------------------------------------------------------------------
# Blocks


def converter_code(name: str, doc: str) -> c.Construct:
    """A 12-bit converter code in an i16, in volts through the converters' own LSB and code range."""
    return num(name, "i16", doc, unit="V", scale=LSB, lo=CODE_MIN, hi=CODE_MAX)


@dataclass(frozen=True)
class BlockDecl:
    """One block: its construct layout, who writes it, and whether it is a checksummed record."""

    name: str
    struct: c.Struct
    access: Access
    consistent: bool
    doc: str
    doorbell: bool = False  #: a write wakes processes waiting on this record
    #: why the whole block is declared but nothing in hil reads or writes it yet ("" = implemented)
    not_implemented: str = ""
    #: fields another side than ``access`` writes (the header's host words)
    host_fields: frozenset[str] = frozenset()

    def access_of(self, field_name: str) -> Access:
        """Who writes one field of the block."""
        return Access.HOST if field_name in self.host_fields else self.access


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
        num("host_heartbeat", "u16", "Host heartbeat word",
            not_implemented="no host increments it and no card watches it, so no HOST_HEARTBEAT fault"),
        enum("system_state", SystemState, "System state (the launcher writes it as the system starts, runs, "
             "faults and stops)"),
    ),
    Access.RO,
    False,
    "Identification and system constants, written once at creation, and two single words the host "
    "may write (system_state, written by the launcher; host_heartbeat, not implemented yet).",
    host_fields=frozenset({"host_heartbeat", "system_state"}),  # the rest are read-only constants
)

COMMAND = BlockDecl(
    "command",
    c.Struct(
        seq(),
        enum("servo_request", ServoRequest, "Servo on/off request (CSA12 step 1)"),
        num("reset_request", "u16", "Servo reset request: the card acts on every change (CSA12 step 2)"),
        enum("control_mode", ControlMode, "Control mode", not_implemented_values={
            ControlMode.TRAJECTORY: "the card runs the model as in POSITION; no trajectory is followed"}),
        num("trajectory_slot", "u16", "Trajectory slot to follow in TRAJECTORY mode",
            not_implemented="no card reads it: there are no trajectory tables"),
        num("setpoint_position", "i32", "Position setpoint", unit="count"),
        num("setpoint_velocity", "i32", "Velocity setpoint / feedforward", unit="count/s"),
        converter_code("feedforward", "Current feedforward in D/A units"),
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
        flags("fault_bits", CardFault, "Fault bits", not_implemented_values={
            CardFault.FOLLOWING_ERROR: "the card does not set it; a drive's following error shows as DRIVE_ALARM",
            CardFault.ENCODER: "the card does not set it; a drive's encoder alarm shows as DRIVE_ALARM",
            CardFault.HOST_HEARTBEAT: "no host heartbeat is kept (see header.host_heartbeat)",
            CardFault.WATCHDOG: "the card has no watchdog",
        }),
        bits16("drive_state", STATUSWORD_BITS, "Drive state: CiA 402 statusword of the card's drive"),
        enum("download_error", ImageErrorCode, "Error code of the last download image (0 = accepted)"),
        num("position", "i32", "Actual position (32-bit encoder counts)", unit="count"),
        num("velocity", "i32", "Actual velocity", unit="count/s"),
        converter_code("dac_code", "Last 12-bit D/A code, two's complement"),
        converter_code("adc_code", "Last 12-bit A/D code, two's complement"),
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
        num("sync_index", "u32", "The sample's SYNC on the bus clock, as round(t_sync / T) mod 2^32"),
        num("position", "i32", "Actual position at that SYNC", unit="count"),
        num("velocity", "i32", "Actual velocity at that SYNC", unit="count/s"),
        num("previous_position", "i32", "Actual position of the card's sample before", unit="count"),
        num("previous_velocity", "i32", "Actual velocity of the card's sample before", unit="count/s"),
        enum("card_state", CardState, "Card state"),
        reserved(1),
        crc(),
    ),
    Access.CARD,
    True,
    "Inter-card exchange entry: each card publishes its state every sample; every card reads all. "
    "It also holds the sample before, so a card that reads it at the instant its owner writes it takes "
    "the values of the previous SYNC either way (docs/card.md).",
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
        enum("error_code", ImageErrorCode, "Why the image was refused (firmware_models ImageErrorCode)"),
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
        converter_code("dac_code", "D/A code"),
        converter_code("adc_code", "A/D code"),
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


VME_MODULES = 16  #: records of the VME cage's region (seed 002 §4: the support modules on their CPU cards)
VME_MODULE_WORDS = 0x40
VME_AXES = 3  #: the UNIQ arm's joints (waist, shoulder, elbow)
_VME_SIGNALS = (  # (name, doc, unit, scale): what a support module publishes per axis, in integer micro-units
    ("q", "Joint angle", "rad", 1e-6),
    ("w", "Joint velocity", "rad/s", 1e-6),
    ("qd", "Desired joint angle", "rad", 1e-6),
    ("wd", "Desired joint velocity", "rad/s", 1e-6),
    ("ad", "Desired joint acceleration", "rad/s^2", 1e-6),
    ("tau", "Joint torque", "N*m", 1e-3),
)

VME_MODULE = BlockDecl(
    "module",
    c.Struct(
        seq(),
        num("module", "u16", "Which support module writes the record (its id in hil.vme)"),
        reserved(1),
        num("runs", "u32", "The module's 1 ms runs since it started"),
        *(num(f"{name}{n}", "i32", f"{doc}, axis {n + 1}", unit=unit, scale=scale)
          for n in range(VME_AXES) for name, doc, unit, scale in _VME_SIGNALS),
        crc(),
    ),
    Access.HOST,
    True,
    "Seed 002 VME cage: one support module's outputs (I/O program, observer, trajectory generator, "
    "controller, ...), which the others read; each module writes only its own record.",
)


#: a move request's kind (hil host move, uniq): a joint line to ``target{n}`` for the ``axes``, the wrist's line to
#: ``target0..2`` = x, y, z, or ``amplitude{n}`` sin(2 pi f t) about the held pose, ramped over ``lead_in`` periods
MoveKind = IntEnum("MoveKind", "NONE JOINT CARTESIAN SINE", start=0)
#: the trajectory generator's answer: PLAYING (pre-tested, played), DONE (held at its end), REFUSED (``reason``)
MoveState = IntEnum("MoveState", "IDLE PLAYING DONE REFUSED", start=0)
#: why refused: BUSY (a move plays; no queue), MALFORMED (kind, axes, a limit <= 0, a 120 s path, ...), STOPS, the
#: three limits, CONTINUITY (a velocity step), REACH (a Cartesian goal); ``axis``, ``value``, ``at`` say where
MoveRefusal = IntEnum("MoveRefusal", "NONE BUSY MALFORMED STOPS VELOCITY ACCELERATION JERK CONTINUITY REACH", start=0)
VME_REQUEST_RECORD, VME_ANSWER_RECORD = 14, 15  #: ``vme14``: the host's move request; ``vme15``: the answer
_REQUEST_AXIS = (("target", "Target (JOINT, rad) or wrist x, y, z (CARTESIAN, m)", "i32", "rad|m"),
                 ("amplitude", "Sine amplitude", "i32", "rad"), ("velocity", "Velocity limit", "u32", "rad/s"),
                 ("acceleration", "Acceleration limit", "u32", "rad/s^2"), ("jerk", "Jerk limit", "u32", "rad/s^3"),
                 ("lower", "Lower soft stop (in the arm's)", "i32", "rad"), ("upper", "Upper stop", "i32", "rad"))
VME_REQUEST = BlockDecl("request", c.Struct(
    seq(),
    enum("kind", MoveKind, "What is asked"),
    num("axes", "u16", "Bit n-1 set: axis n takes part (JOINT, SINE); the others are held", lo=0, hi=7),
    num("request", "u32", "The request's number: the generator takes one that differs from the last it answered"),
    num("frequency", "u32", "Sine frequency", unit="Hz", scale=1e-6),
    num("duration", "u32", "Sine: time at full amplitude (whole periods); a line: its least", unit="s", scale=1e-6),
    num("lead_in", "u16", "Sine: whole periods of amplitude ramp in (and out)", unit="period"),
    reserved(1),
    *(num(f"{name}{n}", typ, f"{doc}, axis {n + 1}", unit=unit, scale=1e-6)
      for n in range(VME_AXES) for name, doc, typ, unit in _REQUEST_AXIS),
    crc(),
), Access.HOST, True, "Seed 002 VME cage: the host's (MMI's) move request, which the trajectory generator takes "
   "at its next 1 ms instant and pre-tests from the pose it commands.")
VME_ANSWER = BlockDecl("answer", c.Struct(
    seq(),
    enum("state", MoveState, "The answer"),
    enum("reason", MoveRefusal, "Why refused"),
    num("request", "u32", "The request number answered"),
    num("axis", "u16", "The joint a refusal is about (1-based; 0: none)"),
    reserved(1),
    num("start", "u32", "The period the move starts (its time 0)", unit="s", scale=1e-3),
    num("end", "u32", "The period it ends", unit="s", scale=1e-3),
    num("value", "i32", "The refused value (an angle, a velocity, ...)", unit="rad|rad/s|...", scale=1e-6),
    num("at", "u32", "Where on the path the pretest failed", unit="s", scale=1e-6),
    *(num(f"{name}{n}", "i32", f"{doc}, axis {n + 1}", unit="rad", scale=1e-6)
      for n in range(VME_AXES) for name, doc in (("from", "Pose it starts from"), ("to", "Pose it ends at"))),
    crc(),
), Access.HOST, True, "Seed 002 VME cage: the trajectory generator's answer to the host's move request.")
VME_RECORDS: dict[int, BlockDecl] = {VME_REQUEST_RECORD: VME_REQUEST, VME_ANSWER_RECORD: VME_ANSWER}  #: not modules'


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
    RegionDecl("vme", Region.VME, VME_MODULES * VME_MODULE_WORDS,
               f"Seed 002 VME cage: {VME_MODULES} support-module records of {VME_MODULE_WORDS:#x} words "
               "(a seed 000 system leaves it unused)", True),
    RegionDecl("reserved_top", Region.TOP_RESERVED, WORDS - Region.TOP_RESERVED,
               "Reserved (free for trajectory tables); bus error", False),
)
