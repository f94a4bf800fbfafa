"""The clauses the conformance suite checks, declared once: the report, the JUnit properties and
docs/conformance.md name them from here.

Section numbers are those of CiA 301 v4.2.0 and CiA 402-2 (IEC 61800-7-201); the service or
object name follows each number, so a check is identified even where a reader's edition numbers
its sections differently. "seed 000 §4.2 step N" is a step of the CSA12 drive of the SCARA seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import pytest


class Group(Enum):
    """The groups of the report: those of CiA's CANopen conformance test tool (CCT), then CiA 402 and
    the suite's own (the frame layouts of the DBC, the joint card), in report order."""

    EDS = "EDS"
    OD = "OD"
    SDO = "SDO"
    PDO = "PDO"
    SYNC = "SYNC"
    EMCY = "EMCY"
    ERROR_CONTROL = "error control"  # CCT: guarding and heartbeat
    NMT = "NMT"  # CCT: state and transition
    CIA402 = "CiA 402"
    LAYOUT = "DBC layout"
    CARD = "card"


Family = Group  # the name before the CCT groups


@dataclass(frozen=True)
class ClauseInfo:
    group: Group
    reference: str  # the standard's section (or the seed's step)
    title: str  # what the clause requires, in a line

    @property
    def family(self) -> Group:
        return self.group

    @property
    def text(self) -> str:
        return f"{self.reference} ({self.title})"


F = Group


class Clause(Enum):
    """Every clause a check names (its marker: ``@clause(Clause.X)``)."""

    BOOT_UP = ClauseInfo(
        F.NMT, "CiA 301 §7.2.8.3.2.3",
        "boot-up: 0x700+id, 1 byte 0x00, after reset node / reset communication")
    NMT_STATES = ClauseInfo(
        F.NMT, "CiA 301 §7.2.8.3.1, §7.3.2",
        "NMT node control: start, stop, pre-operational, seen in the heartbeat state byte")
    NMT_ADDRESSING = ClauseInfo(
        F.NMT, "CiA 301 §7.2.8.3.1",
        "NMT command for node 0 = all nodes; for another node id: ignored")
    NMT_STOPPED = ClauseInfo(F.NMT, "CiA 301 §7.3.2.2", "STOPPED: no SDO and no PDO, only NMT and error control")
    HEARTBEAT_PERIOD = ClauseInfo(
        F.ERROR_CONTROL, "CiA 301 §7.2.8.3.2.2, 0x1017",
        "heartbeat producer: one frame per producer heartbeat time")
    HEARTBEAT_TIME_OBJECT = ClauseInfo(
        F.ERROR_CONTROL, "CiA 301 §7.5.2 object 0x1017",
        "a new producer heartbeat time takes effect; 0 disables the heartbeat")
    SDO_IDENTITY = ClauseInfo(
        F.OD, "CiA 301 §7.5.2 objects 0x1000, 0x1018",
        "device type and identity object readable, as declared in the EDS")
    SDO_EXPEDITED = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.2, §7.2.4.3.5",
        "expedited download and upload (initiate with data)")
    SDO_SEGMENTED = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.3, §7.2.4.3.6",
        "segmented upload and download, toggle bit, size indicated")
    SDO_TOGGLE = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.17, Table 22",
        "a segment with the wrong toggle bit is aborted with 0x05030000")
    SDO_ABORT_CODES = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.17, Table 22",
        "abort codes: missing object / subindex, read-only, wrong length")
    PDO_SYNC = ClauseInfo(
        F.SYNC, "CiA 301 §7.2.2.2.2, §7.2.5",
        "synchronous TPDO (type 1): one per SYNC, within the deadline")
    PDO_STATE = ClauseInfo(F.PDO, "CiA 301 §7.3.2.2", "PDOs only in OPERATIONAL: none after SYNC in PRE-OPERATIONAL")
    PDO_MAPPING = ClauseInfo(
        F.PDO, "CiA 301 §7.5.2 objects 0x1800, 0x1A00",
        "a TPDO mapping changed through SDO (CiA 301 procedure) takes effect")
    PDO_TRANSMISSION_TYPE = ClauseInfo(
        F.SYNC, "CiA 301 §7.5.2 object 0x1800 sub 2",
        "transmission type n: the TPDO on every n-th SYNC")
    DS402_BOOT = ClauseInfo(
        F.CIA402, "CiA 402-2 PDS FSA transitions 0, 1",
        "after reset node the drive reaches SWITCH ON DISABLED by itself")
    DS402_TRANSITION = ClauseInfo(
        F.CIA402, "CiA 402-2 PDS FSA, 0x6040 / 0x6041",
        "controlword command in, statusword state out: transition N")
    DS402_FAULT_RESET_EDGE = ClauseInfo(
        F.CIA402, "CiA 402-2 0x6040 bit 7; seed 000 §4.2 step 2",
        "fault reset (transition 15) on the rising edge of bit 7 only; a held level does not reset")
    DS402_BIT7_HELD = ClauseInfo(
        F.CIA402, "CiA 402-2 0x6040 bit 7",
        "while bit 7 stays set no other command is decoded; one reset per edge")
    SEED_SERVO_ON = ClauseInfo(
        F.CIA402, "seed 000 §4.2 step 1",
        "servo on (switch on + enable operation) and servo off (disable operation)")
    SEED_COMMAND_IGNORED = ClauseInfo(
        F.CIA402, "seed 000 §4.2 step 3",
        "a current command before servo-on is ignored (no torque), after it is applied")
    SEED_FEEDBACK = ClauseInfo(
        F.CIA402, "seed 000 §4.2 steps 4-5",
        "position and speed back in the TPDOs of every SYNC")
    DS402_CANOPEN_MASTER = ClauseInfo(
        F.CIA402, "CiA 402-2 PDS FSA, 0x6040 / 0x6041",
        "an independent master (canopen's BaseNode402, unmodified) takes the drive to OPERATION ENABLED and back")
    COMMAND_TIMEOUT = ClauseInfo(
        F.CIA402, "CiA 402-2 transitions 13, 14; seed 000 §4.2 step 5",
        "no command while enabled: FAULT REACTION ACTIVE -> FAULT, then servo reset clears it")
    EMCY_CODE = ClauseInfo(
        F.EMCY, "CiA 301 §7.2.7.3.1, Table 21",
        "EMCY on an error: 0x80+id, error code (0x8250 RPDO timeout), error register 0x1001")
    EMCY_ONCE = ClauseInfo(F.EMCY, "CiA 301 §7.2.7.1", "one EMCY per error event: a latched error does not repeat")
    EMCY_RESET = ClauseInfo(
        F.EMCY, "CiA 301 §7.2.7.1, Table 21",
        "error reset: one EMCY 0x0000 with error register 0; 0x1001 and 0x603F cleared")
    LAYOUT_TPDO = ClauseInfo(
        F.LAYOUT, "hil.dbc (generated)",
        "TPDO, heartbeat and EMCY frames have the DBC's length and decode to the SDO values")
    LAYOUT_RPDO = ClauseInfo(
        F.LAYOUT, "hil.dbc (generated)",
        "an RPDO encoded with the DBC is taken as its signals say")
    CARD_SYNC = ClauseInfo(
        F.CARD, "CiA 301 §7.2.5; seed 000 §4.2 step 5",
        "the card produces SYNC (0x080, no data) once per sample period")
    CARD_HEARTBEAT = ClauseInfo(F.CARD, "CiA 301 §7.2.8.3.2.2", "the card's heartbeat: OPERATIONAL, at its period")
    CARD_COMMANDS_DRIVE = ClauseInfo(
        F.CARD, "seed 000 §4.2 steps 1, 3, 5",
        "after each SYNC one D/A-code RPDO to its drive; CSA12 handshake controlwords in their RPDO")
    CARD_NMT_MASTER = ClauseInfo(
        F.CARD, "CiA 301 §7.2.8.3.1.1; seed 000 §4.2 step 1",
        "the card starts its drive: NMT start after the drive's boot-up")

    # --- EDS consistency (CCT group EDS) ---------------------------------------------------------
    EDS_OBJECT = ClauseInfo(
        F.EDS, "CiA 306 §4.6; CiA 301 §7.4",
        "every EDS object answers over SDO as declared: exists, data type size, access, default")
    # --- object dictionary (CCT group OD) --------------------------------------------------------
    OD_MANDATORY = ClauseInfo(
        F.OD, "CiA 301 §7.4.4, Table 44", "the mandatory objects 0x1000, 0x1001, 0x1018 (sub 1) are readable")
    OD_ERROR_CONTROL = ClauseInfo(
        F.OD, "CiA 301 §7.2.8.3.2", "a device offers heartbeat (0x1017) or node guarding (0x100C/0x100D)")
    OD_ERROR_HISTORY = ClauseInfo(
        F.OD, "CiA 301 §7.5.2 object 0x1003",
        "pre-defined error field: sub 0 the count; writing 0 clears it, any other value is refused")
    OD_STORE_RESTORE = ClauseInfo(
        F.OD, "CiA 301 §7.5.2 objects 0x1010, 0x1011",
        "store / restore parameters: only the signature 'save' / 'load' is taken (else 0x08000020)")
    # --- SDO (CCT group SDO) ---------------------------------------------------------------------
    SDO_COMMAND_SPECIFIER = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.17, Table 22",
        "an unknown or out-of-sequence command specifier is aborted with 0x05040001")
    SDO_ACCESS = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.17, Table 22",
        "access aborts: read of write-only 0x06010001, write of read-only 0x06010002, no object / subindex")
    SDO_VALUE_RANGE = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.17, Table 22",
        "a value outside the EDS limits is aborted with 0x06090030 / 0x06090031 / 0x06090032")
    SDO_SIZE = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.3, Table 22",
        "size indication: data more or less than announced is aborted 0x06070012 / 0x06070013")
    SDO_PROTOCOL = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.1, §7.2.4.3.16",
        "a new initiate ends an open transfer; a client abort gets no answer; the server times out")
    SDO_BLOCK = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.9-§7.2.4.3.15",
        "block upload and download with and without CRC, sub-blocks of blksize segments, if offered "
        "(else the initiate is aborted 0x05040001)")
    SDO_BLOCK_CRC = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.16, Table 22",
        "block transfer CRC (CRC-16-CCITT, init 0): a download with a wrong CRC is aborted 0x05040004")
    SDO_BLOCK_SEQUENCE = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.12, Table 22",
        "a download segment out of sequence: acknowledged up to the last in order (then repeated), or "
        "aborted 0x05040003")
    SDO_BLOCK_SIZE = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.13, Table 22", "a block size outside 1..127 is aborted with 0x05040002")
    SDO_BLOCK_TIMEOUT = ClauseInfo(
        F.SDO, "CiA 301 §7.2.4.3.17, Table 22", "an open block transfer the client leaves is aborted 0x05040000")
    # --- PDO (CCT group PDO) ---------------------------------------------------------------------
    PDO_COB_ID_VALID = ClauseInfo(
        F.PDO, "CiA 301 §7.5.2 objects 0x1400/0x1800 sub 1",
        "COB-ID bit 31 (valid): an invalid PDO is not sent; the COB-ID changes only while invalid")
    PDO_MAPPING_RULES = ClauseInfo(
        F.PDO, "CiA 301 §7.4.8, objects 0x1600/0x1A00",
        "mapping changes only while invalid and with sub 0 = 0; no object 0x06020000, not mappable "
        "0x06040041, over 64 bits 0x06040042")
    PDO_TRANSMISSION_TYPES = ClauseInfo(
        F.PDO, "CiA 301 §7.5.2 object 0x1800 sub 2, Table 71",
        "transmission types 0, 1-240, 254, 255 taken; reserved 241-251 refused")
    PDO_EVENT_TIMER = ClauseInfo(
        F.PDO, "CiA 301 §7.5.2 object 0x1800 sub 5",
        "an event-driven TPDO with an event timer goes out once per event time")
    PDO_RPDO_LENGTH = ClauseInfo(
        F.PDO, "CiA 301 §7.2.2.2, Table 21",
        "an RPDO shorter than mapped is not processed (EMCY 0x8210); longer: EMCY 0x8220")
    # --- SYNC (CCT group SYNC) -------------------------------------------------------------------
    SYNC_COB_ID = ClauseInfo(
        F.SYNC, "CiA 301 §7.5.2 object 0x1005",
        "the SYNC consumer follows the COB-ID of 0x1005")
    SYNC_OPTIONAL = ClauseInfo(
        F.SYNC, "CiA 301 §7.5.2 objects 0x1007, 0x1019",
        "synchronous window length and SYNC counter overflow, if offered")
    # --- EMCY ------------------------------------------------------------------------------------
    EMCY_COB_ID = ClauseInfo(
        F.EMCY, "CiA 301 §7.5.2 object 0x1014",
        "EMCY on the COB-ID of 0x1014; bit 31 set: no EMCY")
    EMCY_INHIBIT = ClauseInfo(
        F.EMCY, "CiA 301 §7.5.2 object 0x1015", "EMCY inhibit time, if offered")
    # --- error control (CCT groups guarding, heartbeat) ------------------------------------------
    HEARTBEAT_CONSUMER = ClauseInfo(
        F.ERROR_CONTROL, "CiA 301 §7.2.8.3.2.2, object 0x1016",
        "heartbeat consumer: a producer that stops is reported by EMCY 0x8130, if offered")
    NODE_GUARDING = ClauseInfo(
        F.ERROR_CONTROL, "CiA 301 §7.2.8.3.2.1, objects 0x100C, 0x100D",
        "node guarding: an RTR on 0x700+id answered with the state and the toggle bit, if offered")
    # --- NMT (CCT groups state and transition) ---------------------------------------------------
    NMT_TRANSITION = ClauseInfo(
        F.NMT, "CiA 301 §7.3.2.1, Figure 48",
        "every NMT transition from every state: the state after it, a boot-up after each reset")
    NMT_RESET_SCOPE = ClauseInfo(
        F.NMT, "CiA 301 §7.3.2.2.1",
        "reset communication restores 0x1000-0x1FFF only; reset node restores every object")
    NMT_UNKNOWN_COMMAND = ClauseInfo(
        F.NMT, "CiA 301 §7.2.8.3.1", "an NMT command with an unknown command specifier is ignored")
    # --- CiA 402 ---------------------------------------------------------------------------------
    DS402_QUICK_STOP_OPTION = ClauseInfo(
        F.CIA402, "CiA 402-2 object 0x605A",
        "quick stop option code: 1-3 end in SWITCH ON DISABLED, 5-7 stay in QUICK STOP ACTIVE")
    DS402_FAULT_REACTION_OPTION = ClauseInfo(
        F.CIA402, "CiA 402-2 object 0x605E", "fault reaction option code, if offered")
    DS402_MODES = ClauseInfo(
        F.CIA402, "CiA 402-2 objects 0x6060, 0x6061, 0x6502",
        "every mode 0x6502 lists is taken (0x6061 shows it); a mode it does not list is not")
    DS402_MODE_SWITCH = ClauseInfo(
        F.CIA402, "CiA 402-2 objects 0x6060, 0x6061",
        "in OPERATION ENABLED 0x6061 follows every 0x6060 of a mode 0x6502 lists")
    DS402_PROFILE_POSITION = ClauseInfo(
        F.CIA402, "CiA 402-2 profile position mode, 0x607A, 0x6041 bits 10 and 12",
        "pp: a new set-point (bit 4) is acknowledged (bit 12), then the target reached (bit 10, 0x6064 within "
        "0x6067)")
    DS402_PROFILE_VELOCITY = ClauseInfo(
        F.CIA402, "CiA 402-2 profile velocity mode, 0x60FF, 0x6041 bit 10",
        "pv: the target velocity is reached (bit 10, 0x606C within 0x606D)")
    DS402_HOMING = ClauseInfo(
        F.CIA402, "CiA 402-2 homing mode, 0x6098, 0x607C, 0x6041 bits 10, 12, 13",
        "homing: bit 4 starts the method; attained (bit 12) and reached (bit 10), no error (bit 13); "
        "0x6064 = 0x607C after a method that takes the current position as home")
    DS402_HALT_STOPS = ClauseInfo(
        F.CIA402, "CiA 402-2 0x6040 bit 8, profile velocity mode",
        "halt in pv: the motor stops (0x606C to 0) and stays enabled; cleared, the target velocity again")
    DS402_HALT = ClauseInfo(
        F.CIA402, "CiA 402-2 0x6040 bit 8",
        "halt: bit 8 in OPERATION ENABLED keeps the state; cleared, the drive goes on")

    @property
    def info(self) -> ClauseInfo:
        return self.value

    @property
    def text(self) -> str:
        return self.value.text


MARKER = "hil_clause"


def clause(which: Clause) -> pytest.MarkDecorator:
    """The marker a check carries: the report and the JUnit XML name ``which``."""
    return getattr(pytest.mark, MARKER)(which.name)
