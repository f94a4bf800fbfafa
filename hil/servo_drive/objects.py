"""The CSA12-style drive's object dictionary: declared once, read by the drive, the EDS and the DBC.

Units on the wire (declared per entry, repeated here for the card's author):

* 0x2100 analog command code: INTEGER16, the card's 12-bit D/A code, two's complement, read as
  :mod:`hil.joint_card.converters` declares it (volts = code x ``LSB``). In "analog current" mode
  10 V = 0x200E A, in "analog speed" mode 10 V = 10 x 0x200F rpm.
* 0x2101 speed-monitor voltage: INTEGER16 in mV (-10000..+10000), = velocity actual [rpm] x 0x2003
  [V/rpm], clamped at +-10 V like the drive's monitor amplifier. The card's A/D samples this value.
* 0x6064 position actual: encoder counts, 0x2004 lines x 4 (quadrature) per motor revolution.
* 0x2103 encoder counter: UNSIGNED16, position actual mod 2^16: what the card's 16-bit up/down
  counter of the drive's quadrature pulses holds (seed 000's TMS320C50 card); the card unwraps it.
* 0x606C velocity actual, 0x60FF target velocity, 0x6081 profile velocity, 0x6099 homing speeds:
  rpm of the motor shaft; 0x6083/0x6084 profile acceleration/deceleration, 0x609A homing
  acceleration: rpm/s.
* 0x607A target position, 0x607C home offset, 0x6067 position window: encoder counts, like 0x6064.
* 0x6071 target torque, 0x6077 torque actual: per mille of the rated torque 0x6076; 0x6087 torque
  slope: per mille per second.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from hil.canopen.od import Access, DataType, ObjectDef, ObjectDictionary, Sub, Value, array, record, var
from hil.canopen.pdo import (
    EVENT_MANUFACTURER,
    EVENT_PROFILE,
    PdoDefault,
    PdoSet,
    PdoSets,
    pdo_objects,
    register_pdo_sets,
)
from hil.canopen.protocol import COB_ID_MASK, EMCY_BASE, FunctionCode
from hil.joint_card.converters import CODE_MAX, CODE_MIN, V_MAX
from hil.servo_drive.alarms import Alarm

RO, RW, WO, CONST = Access.RO, Access.RW, Access.WO, Access.CONST
D = DataType

ERROR_REGISTER = 0x1001
SERIAL_NUMBER = (0x1018, 4)  # the identity object's serial number: the drive's axis
# CiA 402 objects
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
VELOCITY_WINDOW = 0x606D
TARGET_TORQUE = 0x6071
RATED_TORQUE = 0x6076
TORQUE_ACTUAL = 0x6077
CURRENT_ACTUAL = 0x6078
TARGET_VELOCITY = 0x60FF
SUPPORTED_MODES = 0x6502
CYCLE_PERIOD = 0x1006
CONSUMER_HEARTBEAT = 0x1016
ABORT_CONNECTION_OPTION = 0x6007
TARGET_POSITION = 0x607A
HOME_OFFSET = 0x607C
POSITION_WINDOW = 0x6067
POSITION_WINDOW_TIME = 0x6068
PROFILE_VELOCITY = 0x6081
PROFILE_ACCELERATION = 0x6083
PROFILE_DECELERATION = 0x6084
TORQUE_SLOPE = 0x6087
HOMING_METHOD = 0x6098
HOMING_SPEEDS = 0x6099
HOMING_ACCELERATION = 0x609A
CONSUMER_ENTRIES = 4  # 0x1016 sub 1..4: the card, and room for a host and two more masters
# manufacturer objects
ANALOG_COMMAND = 0x2100
SPEED_MONITOR = 0x2101
CURRENT_MONITOR = 0x2102
ENCODER_COUNTER = 0x2103
PDO_SET_SELECT = 0x2130
ALARM_CONTROL = 0x2110
COUNTERS = 0x2120
# (index, sub-index) store keys of the sub-index 0 objects the drive reads and writes once per SYNC
K_ANALOG_COMMAND, K_TARGET_TORQUE, K_TARGET_VELOCITY = (ANALOG_COMMAND, 0), (TARGET_TORQUE, 0), (TARGET_VELOCITY, 0)
K_POSITION_ACTUAL, K_VELOCITY_ACTUAL = (POSITION_ACTUAL, 0), (VELOCITY_ACTUAL, 0)
K_ENCODER_COUNTER, K_SPEED_MONITOR = (ENCODER_COUNTER, 0), (SPEED_MONITOR, 0)
K_TORQUE_ACTUAL, K_CURRENT_ACTUAL, K_CURRENT_MONITOR = (TORQUE_ACTUAL, 0), (CURRENT_ACTUAL, 0), (CURRENT_MONITOR, 0)
K_CONTROLWORD, K_STATUSWORD = (CONTROLWORD, 0), (STATUSWORD, 0)
K_MODES_OF_OPERATION, K_MODES_DISPLAY = (MODES_OF_OPERATION, 0), (MODES_DISPLAY, 0)
K_QUICK_STOP_OPTION, K_VELOCITY_WINDOW = (QUICK_STOP_OPTION, 0), (VELOCITY_WINDOW, 0)
K_ERROR_REGISTER, K_ERROR_CODE = (ERROR_REGISTER, 0), (ERROR_CODE, 0)
K_ABORT_CONNECTION_OPTION = (ABORT_CONNECTION_OPTION, 0)
# 0x2110's sub-indices (ALARM_SUBS below)
ALARM_INJECT_SUB, ALARM_HOLD_SUB, ALARM_RELEASE_SUB, ALARM_CAUSES_SUB, ALARM_LATCHED_SUB = 1, 2, 3, 4, 5
ALARM_WRITE_SUBS = (ALARM_INJECT_SUB, ALARM_HOLD_SUB, ALARM_RELEASE_SUB)

MONITOR_LIMIT_MV = 10000  # the drive's monitor amplifier clamps at +-10 V
QUADRATURE = 4
COUNTER_MODULUS = 1 << 16  # the 16-bit encoder counter (0x2103)


def monitor_volts(millivolts: int) -> float:
    """The speed-monitor voltage of a TPDO2 / 0x2101 value."""
    return millivolts / 1000.0


class Mode(IntEnum):
    """0x6060 values: the CiA 402 modes the drive supports, "no mode" and two manufacturer modes.

    NO_MODE (0) is the power-on value: no CiA 402 mode is assigned, the drive obeys its analog
    command as the CSA12 does on its own (the D/A code is the current command, the seed's wiring,
    exactly as ANALOG_CURRENT). A master that wants a CiA 402 mode selects one."""

    ANALOG_SPEED = -2  # the card's D/A code is the speed command (CSA12 speed mode)
    ANALOG_CURRENT = -1  # the card's D/A code is the current command (the seed's wiring)
    NO_MODE = 0  # power on: the analog current command, as ANALOG_CURRENT
    PROFILE_POSITION = 1
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    HOMING = 6
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10

    @property
    def supported_bit(self) -> int:
        """The bit of 0x6502 (CiA 402-2: mode n > 0 is bit n - 1; manufacturer modes from bit 16)."""
        if self > 0:
            return 1 << (self - 1)
        return {Mode.ANALOG_CURRENT: 1 << 16, Mode.ANALOG_SPEED: 1 << 17}.get(self, 0)

    @property
    def speed_controlled(self) -> bool:
        """The speed loop runs (the position modes close their position loop around it)."""
        return self not in (Mode.ANALOG_CURRENT, Mode.NO_MODE, Mode.PROFILE_TORQUE, Mode.CYCLIC_SYNC_TORQUE)


@dataclass(frozen=True)
class Param:
    """A drive parameter: its ``--param`` key, its object and its CSA12-class default."""

    key: str
    index: int
    name: str
    dtype: DataType
    default: Value
    unit: str
    low: float | int | None
    high: float | int | None
    description: str
    subindex: int = 0
    access: Access = Access.RW

    def object(self) -> ObjectDef:
        return var(self.index, self.name, self.dtype, self.access, self.default, low=self.low, high=self.high,
                   unit=self.unit, description=self.description)


PARAMS: tuple[Param, ...] = (
    Param("rated_current", 0x2000, "Rated current", D.REAL32, 2.6, "A", 0.1, 100.0,
          "continuous motor current (rms); 400 W class motor at 200 V"),
    Param("peak_current", 0x2001, "Peak current", D.REAL32, 7.8, "A", 0.1, 300.0,
          "current limit, 3 x rated; the current command saturates here"),
    Param("torque_constant", 0x2002, "Torque constant", D.REAL32, 0.49, "N*m/A", 0.001, 100.0,
          "Kt: rated torque 1.27 N*m / rated current 2.6 A"),
    Param("speed_monitor_scale", 0x2003, "Speed monitor scale", D.REAL32, 0.002, "V/rpm", 1e-5, 1.0,
          "speed-monitor output volts per rpm: 10 V at the 5000 rpm maximum"),
    Param("encoder_lines", 0x2004, "Encoder lines", D.UNSIGNED32, 2048, "lines/rev", 1, 1 << 20,
          "incremental encoder lines per motor revolution; x4 quadrature gives the counts"),
    Param("quadrature", 0x2005, "Encoder quadrature multiplier", D.UNSIGNED8, QUADRATURE, "", None, None,
          "counts per line (A/B quadrature, both edges)", access=Access.CONST),
    Param("overcurrent_threshold", 0x2006, "Over-current threshold", D.REAL32, 8.58, "A", 0.0, 1000.0,
          "|current| above this trips over-current: 110 % of peak"),
    Param("overspeed_threshold", 0x2007, "Over-speed threshold", D.REAL32, 5500.0, "rpm", 0.0, 100000.0,
          "|speed| above this trips over-speed: 110 % of the maximum speed"),
    Param("following_error_threshold", 0x2008, "Following error threshold", D.REAL32, 1000.0, "rpm", 0.0,
          100000.0, "speed modes: |command - actual| above this for the following-error time trips"),
    Param("following_error_time", 0x2009, "Following error time", D.UNSIGNED16, 100, "periods", 1, 65535,
          "periods the speed deviation must persist before the following error trips"),
    Param("command_timeout", 0x200A, "Command timeout", D.UNSIGNED16, 0, "periods", 0, 65535,
          "the CSA12's own rule, off by default (CiA supervision: 0x1400:5, 0x1016, 0x6007): operation "
          "enabled, no command (RPDO/SDO) or no SYNC for this many periods trips; 0 = off"),
    Param("current_bandwidth", 0x200B, "Current loop bandwidth", D.REAL32, 1000.0, "Hz", 1.0, 20000.0,
          "first-order current loop: i' = 2*pi*f*(i_cmd - i)"),
    Param("speed_kp", 0x200C, "Speed loop proportional gain", D.REAL32, 0.15, "A/(rad/s)", 0.0, 100.0,
          "speed PI: 40 Hz crossover for 3e-4 kg*m^2 (rotor + reflected load) and Kt 0.49"),
    Param("speed_ki", 0x200D, "Speed loop integral gain", D.REAL32, 10.0, "A/rad", 0.0, 100000.0,
          "speed PI integral gain: Kp x crossover / 4"),
    Param("analog_current_scale", 0x200E, "Analog current command scale", D.REAL32, 0.78, "A/V", 0.0, 100.0,
          "analog current mode: amperes per volt of the D/A (10 V = peak current)"),
    Param("analog_speed_scale", 0x200F, "Analog speed command scale", D.REAL32, 500.0, "rpm/V", 0.0, 10000.0,
          "analog speed mode: rpm per volt of the D/A (10 V = 5000 rpm)"),
    Param("max_speed", 0x2010, "Maximum speed", D.REAL32, 5000.0, "rpm", 1.0, 100000.0,
          "speed commands are limited to +- this"),
    Param("rotor_inertia", 0x2011, "Rotor inertia", D.REAL32, 6e-5, "kg*m^2", 1e-7, 10.0,
          "motor rotor inertia, used by the built-in inertia load"),
    Param("fault_reaction_time", 0x2012, "Fault reaction time", D.UNSIGNED16, 200, "periods", 0, 65535,
          "longest quick-stop ramp of the fault reaction before FAULT; it ends earlier at standstill"),
    Param("main_power", 0x2013, "Main power", D.UNSIGNED8, 1, "", 0, 1,
          "main circuit power present (the CSA12 has separate control and main power): statusword bit 4; "
          "switch on is refused without it"),
    Param("position_kp", 0x2014, "Position loop gain", D.REAL32, 30.0, "1/s", 0.0, 1000.0,
          "position modes: speed command = set-point velocity + Kp x position error; 30/s is an eighth of "
          "the speed loop's 40 Hz crossover (2 pi 40 / 30 = 8.4), so the position loop sees it as ideal"),
    Param("pdo_set", PDO_SET_SELECT, "Default PDO set", D.UNSIGNED8, 0, "", 0, 1,
          "the PDO mapping installed at every reset: 0 = classical CAN (1 Mbit/s), 1 = CAN FD (full feedback in "
          "one FD TPDO1); configured PDO parameters still win"),
)
PARAM_BY_KEY = {p.key: p for p in PARAMS}
COMM_PARAMS = {"cycle_period": (CYCLE_PERIOD, 0), "heartbeat": (0x1017, 0)}

# The default PDO set: what the joint card exchanges with the drive every sample fits a 1 Mbit/s
# classical bus for 4 axes at 1 kHz (docs/drive.md "Default PDOs" has the wire-load figures).
STATUS_INHIBIT = 100  # x 100 us: at most one statusword TPDO per 10 ms
STATUS_REFRESH = 100  # ms: the statusword TPDO's event timer
ABSOLUTE_REFRESH = 100  # ms: position actual (absolute, 32 bit), velocity actual
COMMAND_DEADLINE = 50  # ms: RPDO1's deadline monitoring: a dead card faults its drive (50 samples at 1 ms)
RPDO_DEFAULTS = (
    # RPDO1: the per-sample command, the D/A code; applied at the next SYNC; its deadline is monitored
    PdoDefault(((ANALOG_COMMAND, 0),), enabled=True, trans_type=1, event_timer=COMMAND_DEADLINE),
    # RPDO2: the CiA 402 handshake, sent by the master when it changes; applied on receipt
    PdoDefault(((CONTROLWORD, 0),), enabled=True, trans_type=EVENT_PROFILE),
    # RPDO3: the cyclic synchronous modes' targets (third-party masters; no traffic unless one sends)
    PdoDefault(((TARGET_TORQUE, 0), (TARGET_VELOCITY, 0)), enabled=True, trans_type=1),
    # RPDO4: target position (pp, csp) and the mode, applied on receipt (third-party masters:
    # canopen's BaseNode402 sends it when op_mode is set; no traffic unless one sends it)
    PdoDefault(((TARGET_POSITION, 0), (MODES_OF_OPERATION, 0)), enabled=True, trans_type=EVENT_PROFILE),
)
TPDO_DEFAULTS = (
    # TPDO1: the per-sample feedback the card's counter and A/D see, every SYNC
    PdoDefault(((ENCODER_COUNTER, 0), (SPEED_MONITOR, 0)), enabled=True, trans_type=1),
    # TPDO2: the statusword on change (inhibit time 10 ms), refreshed every 100 ms
    PdoDefault(((STATUSWORD, 0), (MODES_DISPLAY, 0)), enabled=True, trans_type=EVENT_PROFILE,
               event_timer=STATUS_REFRESH, inhibit_time=STATUS_INHIBIT),
    # TPDO3: absolute position and velocity at 10 Hz from the first SYNC in OPERATIONAL (the card's base)
    PdoDefault(((POSITION_ACTUAL, 0), (VELOCITY_ACTUAL, 0)), enabled=True, trans_type=EVENT_MANUFACTURER,
               event_timer=ABSOLUTE_REFRESH),
    # TPDO4: torque actual and error code at 10 Hz (third-party masters; the card does not read it)
    PdoDefault(((TORQUE_ACTUAL, 0), (ERROR_CODE, 0)), enabled=True, trans_type=EVENT_MANUFACTURER,
               event_timer=ABSOLUTE_REFRESH),
)
# The CAN FD set (0x2130 = 1): the full feedback in one 16-byte FD TPDO1 every SYNC, the same RPDOs.
FD_TPDO_DEFAULTS = (
    PdoDefault(((STATUSWORD, 0), (MODES_DISPLAY, 0), (ERROR_REGISTER, 0), (POSITION_ACTUAL, 0),
                (SPEED_MONITOR, 0), (TORQUE_ACTUAL, 0), (VELOCITY_ACTUAL, 0)), enabled=True, trans_type=1),
    PdoDefault(((ENCODER_COUNTER, 0), (SPEED_MONITOR, 0))),  # disabled: TPDO1 has everything
    PdoDefault(((POSITION_ACTUAL, 0), (VELOCITY_ACTUAL, 0))),
    PdoDefault(((TORQUE_ACTUAL, 0), (ERROR_CODE, 0))),
)
COMMAND_OBJECTS = frozenset({(ANALOG_COMMAND, 0), (TARGET_TORQUE, 0), (TARGET_VELOCITY, 0)})

ALARM_SUBS = (
    Sub("Inject alarm", D.UNSIGNED8, WO, 0, low=0, high=len(Alarm),
        description="write an alarm number: the alarm trips now; its cause is gone at once (a transient)"),
    Sub("Hold alarm cause", D.UNSIGNED8, WO, 0, low=0, high=len(Alarm),
        description="write an alarm number: the alarm trips and its cause stays until released"),
    Sub("Release alarm cause", D.UNSIGNED8, WO, 0, low=0, high=len(Alarm),
        description="write an alarm number: its held cause is gone (a servo reset can then clear it)"),
    Sub("Active causes", D.UNSIGNED32, RO, 0, description="bit n-1 set: the cause of alarm n is present"),
    Sub("Latched alarm", D.UNSIGNED8, RO, 0, description="alarm number the drive is faulted on, 0 = none"),
)
COUNTER_SUBS = (
    Sub("Commands ignored", D.UNSIGNED32, RO, 0, description="non-zero commands received while not enabled"),
    Sub("Bad frames", D.UNSIGNED32, RO, 0, description="malformed NMT/SYNC/SDO frames, PDOs of the wrong length"),
    Sub("PDO length errors", D.UNSIGNED32, RO, 0),
    Sub("SDO aborts sent", D.UNSIGNED32, RO, 0),
    Sub("D/A codes clamped", D.UNSIGNED32, RO, 0, description=f"RPDO D/A codes outside {CODE_MIN}..{CODE_MAX}"),
    Sub("SYNCs", D.UNSIGNED32, RO, 0),
    Sub("Internal errors", D.UNSIGNED32, RO, 0, description="exceptions caught in the node (a bug if not 0)"),
    Sub("Controlword commands refused", D.UNSIGNED32, RO, 0, description="illegal commands for the state"),
)


def _application_objects() -> list[ObjectDef]:
    supported = 0
    for mode in Mode:
        supported |= mode.supported_bit
    mode_desc = ", ".join(f"{m.value} = {m.name.lower()}" for m in Mode)
    return [
        var(0x1000, "Device type", D.UNSIGNED32, CONST, 0x00020192,
            description="CiA 402 (0x192), servo drive (additional information 0x0002)"),
        var(0x1001, "Error register", D.UNSIGNED8, RO, 0, pdo=True),
        var(0x1005, "COB-ID SYNC", D.UNSIGNED32, RW, int(FunctionCode.SYNC), low=0, high=COB_ID_MASK),
        var(CYCLE_PERIOD, "Communication cycle period", D.UNSIGNED32, RW, 1000, low=100, high=1_000_000,
            unit="us", description="the SYNC period: the drive's time step and the SYNC-loss timer's unit"),
        var(0x1008, "Manufacturer device name", D.VISIBLE_STRING, CONST, "hil CSA12-class AC servo drive"),
        var(0x1009, "Manufacturer hardware version", D.VISIBLE_STRING, CONST, "emulated"),
        var(0x100A, "Manufacturer software version", D.VISIBLE_STRING, CONST, "hil 0.1"),
        var(0x1014, "COB-ID EMCY", D.UNSIGNED32, RW, EMCY_BASE, node_relative=True),
        array(CONSUMER_HEARTBEAT, "Consumer heartbeat time", [
            Sub(f"Consumer heartbeat time {n}", D.UNSIGNED32, RW, 0, unit="node << 16 | ms",
                description="node id in bits 23..16, consumer time in ms in bits 15..0; 0 = unused: monitored "
                            "from that node's first heartbeat, a timeout runs the 0x6007 reaction")
            for n in range(1, CONSUMER_ENTRIES + 1)]),
        var(0x1017, "Producer heartbeat time", D.UNSIGNED16, RW, 100, unit="ms"),
        record(0x1018, "Identity object", [
            Sub("Vendor-ID", D.UNSIGNED32, RO, 0, description="no CiA vendor id: an emulator"),
            Sub("Product code", D.UNSIGNED32, RO, 0x0000C512, description="'CSA12'"),
            Sub("Revision number", D.UNSIGNED32, RO, 0x00010000),
            Sub("Serial number", D.UNSIGNED32, RO, 0, description="the axis number"),
        ]),
        record(0x1200, "SDO server parameter", [
            Sub("COB-ID client to server", D.UNSIGNED32, RO, int(FunctionCode.SDO_RX), node_relative=True),
            Sub("COB-ID server to client", D.UNSIGNED32, RO, int(FunctionCode.SDO_TX), node_relative=True),
        ]),
        var(ANALOG_COMMAND, "Analog command code", D.INTEGER16, RW, 0, pdo=True, low=CODE_MIN, high=CODE_MAX,
            unit="LSB", description=f"the card's 12-bit D/A code, two's complement; V = code x {V_MAX:g}/{-CODE_MIN}"),
        var(SPEED_MONITOR, "Speed monitor voltage", D.INTEGER16, RO, 0, pdo=True, unit="mV",
            description="speed-monitor output for the card's A/D: rpm x 0x2003, clamped at +-10 V"),
        var(CURRENT_MONITOR, "Current actual", D.INTEGER16, RO, 0, pdo=True, unit="mA"),
        var(ENCODER_COUNTER, "Encoder counter", D.UNSIGNED16, RO, 0, pdo=True, unit="counts",
            description="position actual mod 2^16: the card's 16-bit up/down counter of the quadrature pulses"),
        record(ALARM_CONTROL, "Alarm injection", ALARM_SUBS),
        record(COUNTERS, "Diagnostic counters", COUNTER_SUBS),
        var(ERROR_CODE, "Error code", D.UNSIGNED16, RO, 0, pdo=True, description="the latched alarm's code"),
        var(ABORT_CONNECTION_OPTION, "Abort connection option code", D.INTEGER16, RW, 1, low=0, high=3,
            description="on a heartbeat consumer timeout or NMT STOPPED while the power stage is on: 0 = nothing, "
                        "1 = fault, 2 = disable voltage, 3 = quick stop"),
        var(CONTROLWORD, "Controlword", D.UNSIGNED16, RW, 0, pdo=True),
        var(STATUSWORD, "Statusword", D.UNSIGNED16, RO, 0, pdo=True),
        var(QUICK_STOP_OPTION, "Quick stop option code", D.INTEGER16, RW, 6, low=2, high=6,
            description="2 = stop, then SWITCH ON DISABLED; 6 = stop and stay in QUICK STOP ACTIVE"),
        var(MODES_OF_OPERATION, "Modes of operation", D.INTEGER8, RW, int(Mode.NO_MODE), pdo=True,
            description=mode_desc),
        var(MODES_DISPLAY, "Modes of operation display", D.INTEGER8, RO, int(Mode.NO_MODE), pdo=True),
        var(POSITION_ACTUAL, "Position actual value", D.INTEGER32, RO, 0, pdo=True, unit="counts"),
        var(VELOCITY_ACTUAL, "Velocity actual value", D.INTEGER32, RO, 0, pdo=True, unit="rpm"),
        var(POSITION_WINDOW, "Position window", D.UNSIGNED32, RW, 16, unit="counts",
            description="pp, csp: target reached when |target - actual| is within this for 0x6068"),
        var(POSITION_WINDOW_TIME, "Position window time", D.UNSIGNED16, RW, 10, unit="ms"),
        var(VELOCITY_WINDOW, "Velocity window", D.UNSIGNED16, RW, 20, unit="rpm",
            description="target reached when |target - actual| is within this"),
        var(TARGET_POSITION, "Target position", D.INTEGER32, RW, 0, pdo=True, unit="counts",
            description="pp: taken at the rising edge of controlword bit 4; csp: every cycle"),
        var(HOME_OFFSET, "Home offset", D.INTEGER32, RW, 0, unit="counts",
            description="0x6064 at the home position after homing"),
        var(PROFILE_VELOCITY, "Profile velocity", D.UNSIGNED32, RW, 1000, pdo=True, unit="rpm", high=100000),
        var(PROFILE_ACCELERATION, "Profile acceleration", D.UNSIGNED32, RW, 10000, unit="rpm/s", low=1),
        var(PROFILE_DECELERATION, "Profile deceleration", D.UNSIGNED32, RW, 10000, unit="rpm/s", low=1),
        var(TORQUE_SLOPE, "Torque slope", D.UNSIGNED32, RW, 10000, unit="per mille/s",
            description="profile torque: the target torque's rate of change"),
        var(HOMING_METHOD, "Homing method", D.INTEGER8, RW, 37,
            description="33/34: index pulse negative/positive; 35, 37: the current position is home"),
        array(HOMING_SPEEDS, "Homing speeds", [
            Sub("Speed during search for switch", D.UNSIGNED32, RW, 200, unit="rpm",
                description="not used: no method with a switch"),
            Sub("Speed during search for zero", D.UNSIGNED32, RW, 60, unit="rpm",
                description="methods 33/34: the speed to the index pulse"),
        ]),
        var(HOMING_ACCELERATION, "Homing acceleration", D.UNSIGNED32, RW, 10000, unit="rpm/s", low=1),
        var(TARGET_TORQUE, "Target torque", D.INTEGER16, RW, 0, pdo=True, low=-3000, high=3000,
            unit="per mille of rated torque"),
        var(RATED_TORQUE, "Motor rated torque", D.UNSIGNED32, RO, 1274, unit="mN*m",
            description="Kt x rated current"),
        var(TORQUE_ACTUAL, "Torque actual value", D.INTEGER16, RO, 0, pdo=True, unit="per mille of rated torque"),
        var(CURRENT_ACTUAL, "Current actual value", D.INTEGER16, RO, 0, pdo=True,
            unit="per mille of rated current"),
        var(TARGET_VELOCITY, "Target velocity", D.INTEGER32, RW, 0, pdo=True, low=-100000, high=100000,
            unit="rpm"),
        var(SUPPORTED_MODES, "Supported drive modes", D.UNSIGNED32, CONST, supported,
            description="bit 0 pp, 2 pv, 3 tq, 5 homing, 7 csp, 8 csv, 9 cst, 16 analog current, 17 analog speed"),
        *(p.object() for p in PARAMS),
    ]


class PdoSetChoice(IntEnum):
    """0x2130 values: the default PDO set installed at reset."""

    CLASSICAL = 0
    FD = 1


def _build() -> tuple[ObjectDictionary, PdoSets]:
    objects = _application_objects()
    entries = {e.key: e for obj in objects for e in obj.entries}
    od = ObjectDictionary.build("CSA12-class servo drive", [*objects, *pdo_objects(entries, RPDO_DEFAULTS,
                                                                                   TPDO_DEFAULTS)])
    classical = PdoSet.build("classical", entries, RPDO_DEFAULTS, TPDO_DEFAULTS,
                             "classical CAN: D/A code and counter + speed monitor every SYNC, the rest on change "
                             "or at 10 Hz")
    fd = PdoSet.build("fd", entries, RPDO_DEFAULTS, FD_TPDO_DEFAULTS,
                      "CAN FD: the full feedback in one 16-byte FD TPDO1 every SYNC")
    if classical.tpdos[0].frame_size == fd.tpdos[0].frame_size:
        raise ValueError("the two sets' TPDO1 must differ in length: the card tells them apart by it")
    sets = PdoSets((PDO_SET_SELECT, 0), {PdoSetChoice.CLASSICAL: classical, PdoSetChoice.FD: fd})
    register_pdo_sets(od, sets)
    return od, sets


DRIVE_OD, DRIVE_PDO_SETS = _build()
DRIVE_PDOS = DRIVE_PDO_SETS.sets[PdoSetChoice.CLASSICAL]  # the default set: the card's and the DBC's codec
DRIVE_FD_PDOS = DRIVE_PDO_SETS.sets[PdoSetChoice.FD]

__all__ = ["DRIVE_FD_PDOS", "DRIVE_OD", "DRIVE_PDOS", "DRIVE_PDO_SETS", "PARAMS", "Mode", "Param", "PdoSetChoice"]
