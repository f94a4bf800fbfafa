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


class Family(Enum):
    NMT = "NMT"
    SDO = "SDO"
    PDO = "PDO"
    CIA402 = "CiA 402"
    EMCY = "EMCY"
    LAYOUT = "DBC layout"
    CARD = "card"


@dataclass(frozen=True)
class ClauseInfo:
    family: Family
    reference: str  # the standard's section (or the seed's step)
    title: str  # what the clause requires, in a line

    @property
    def text(self) -> str:
        return f"{self.reference} ({self.title})"


F = Family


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
        F.NMT, "CiA 301 §7.2.8.3.2.2, 0x1017",
        "heartbeat producer: one frame per producer heartbeat time")
    HEARTBEAT_TIME_OBJECT = ClauseInfo(
        F.NMT, "CiA 301 §7.5.2 object 0x1017",
        "a new producer heartbeat time takes effect; 0 disables the heartbeat")
    SDO_IDENTITY = ClauseInfo(
        F.SDO, "CiA 301 §7.5.2 objects 0x1000, 0x1018",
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
        F.PDO, "CiA 301 §7.2.2.2.2, §7.2.5",
        "synchronous TPDO (type 1): one per SYNC, within the deadline")
    PDO_STATE = ClauseInfo(F.PDO, "CiA 301 §7.3.2.2", "PDOs only in OPERATIONAL: none after SYNC in PRE-OPERATIONAL")
    PDO_MAPPING = ClauseInfo(
        F.PDO, "CiA 301 §7.5.2 objects 0x1800, 0x1A00",
        "a TPDO mapping changed through SDO (CiA 301 procedure) takes effect")
    PDO_TRANSMISSION_TYPE = ClauseInfo(
        F.PDO, "CiA 301 §7.5.2 object 0x1800 sub 2",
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
