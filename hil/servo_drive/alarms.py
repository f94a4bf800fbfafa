"""The drive's alarms: each with its EMCY / 0x603F error code (CiA 402 and CiA 301 lists).

The manufacturer byte 0 of the EMCY frame carries the alarm number (the drive panel's "AL-nn"),
bytes 1..4 a detail (for the command timeout: 1 = no command: RPDO1's deadline (0x1400:5) or the
0x200A rule, 2 = no SYNC, 3 = connection lost: a consumed heartbeat (0x1016) or NMT STOPPED with
0x6007 = 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum

from hil.canopen.protocol import EmcyCode, ErrorRegister


class ErrorCode(IntEnum):
    """0x603F / EMCY error codes the drive uses (CiA 402-2 Annex, CiA 301 Table 21)."""

    NO_ERROR = 0x0000
    CONTINUOUS_OVER_CURRENT = 0x2310  # CiA 402: continuous over current (device internal)
    VELOCITY_SPEED_CONTROLLER = 0x8400  # CiA 402: velocity speed controller (over-speed)
    FOLLOWING_ERROR = 0x8611  # CiA 402: following error (speed deviation in the speed modes)
    INCREMENTAL_SENSOR_1 = 0x7305  # CiA 402: incremental sensor 1 fault (encoder)
    RPDO_TIMEOUT = 0x8250  # CiA 301: RPDO timeout (no command / no SYNC)
    # the CANopen stack's own codes (hil.canopen.protocol.EmcyCode), listed for the drive's EMCY table (not latched)
    HEARTBEAT = int(EmcyCode.HEARTBEAT)  # CiA 301: heartbeat error, a consumed heartbeat lost
    PDO_LENGTH = int(EmcyCode.PDO_LENGTH)  # CiA 301: PDO not processed due to length error
    PDO_LENGTH_EXCEEDED = int(EmcyCode.PDO_LENGTH_EXCEEDED)  # CiA 301: PDO length exceeded


class TimeoutCause(IntEnum):
    NO_COMMAND = 1
    NO_SYNC = 2
    CONNECTION_LOST = 3


@dataclass(frozen=True)
class AlarmInfo:
    number: int  # the alarm number on the drive's panel and in the EMCY manufacturer byte 0
    code: ErrorCode
    register: int  # bits of 0x1001 besides "generic"
    text: str


class Alarm(Enum):
    OVER_CURRENT = AlarmInfo(1, ErrorCode.CONTINUOUS_OVER_CURRENT, ErrorRegister.CURRENT, "over-current")
    OVER_SPEED = AlarmInfo(2, ErrorCode.VELOCITY_SPEED_CONTROLLER, ErrorRegister.DEVICE_PROFILE, "over-speed")
    FOLLOWING_ERROR = AlarmInfo(3, ErrorCode.FOLLOWING_ERROR, ErrorRegister.DEVICE_PROFILE, "following error")
    ENCODER = AlarmInfo(4, ErrorCode.INCREMENTAL_SENSOR_1, ErrorRegister.DEVICE_PROFILE, "encoder fault")
    COMMAND_TIMEOUT = AlarmInfo(5, ErrorCode.RPDO_TIMEOUT, ErrorRegister.COMMUNICATION, "command timeout")

    @property
    def number(self) -> int:
        return self.value.number

    @property
    def code(self) -> ErrorCode:
        return self.value.code

    @property
    def cli_name(self) -> str:
        return self.name.lower().replace("_", "-")

    @classmethod
    def by_number(cls, number: int) -> Alarm:
        for alarm in cls:
            if alarm.number == number:
                return alarm
        raise ValueError(f"no alarm number {number}")

    @classmethod
    def parse(cls, text: str) -> Alarm:
        """By CLI name (``over-speed``), enum name or number."""
        key = text.strip().lower().replace("_", "-")
        for alarm in cls:
            if key in (alarm.cli_name, str(alarm.number)):
                return alarm
        raise ValueError(f"unknown alarm {text!r}; known: {', '.join(a.cli_name for a in cls)}")


#: the alarms in declaration order (the order they trip in when found at the same SYNC)
ALARMS = tuple(Alarm)
#: one bit per alarm: the per-SYNC path collects the alarms it finds in an int (no set, no enum hashing)
ALARM_BIT = {a: 1 << i for i, a in enumerate(ALARMS)}
BIT_OVER_CURRENT, BIT_OVER_SPEED = ALARM_BIT[Alarm.OVER_CURRENT], ALARM_BIT[Alarm.OVER_SPEED]
BIT_FOLLOWING_ERROR, BIT_ENCODER = ALARM_BIT[Alarm.FOLLOWING_ERROR], ALARM_BIT[Alarm.ENCODER]
BIT_COMMAND_TIMEOUT = ALARM_BIT[Alarm.COMMAND_TIMEOUT]
