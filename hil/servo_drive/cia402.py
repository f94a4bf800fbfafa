"""The CiA 402 power drive state machine, as data: states, commands and the transition table.

:func:`decode` turns a controlword (and the one before it) into a :class:`Command`;
:data:`TRANSITIONS` maps (state, command) to (next state, transition numbers). A command with no
entry is illegal in that state and leaves the state unchanged. The automatic transitions are 0
(power on -> NOT READY TO SWITCH ON), 1 (self-test done -> SWITCH ON DISABLED), 13 (alarm -> FAULT
REACTION ACTIVE, from any state) and 14 (fault reaction done -> FAULT); the drive performs them.
"""

from __future__ import annotations

from enum import Enum, IntEnum, IntFlag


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


class Controlword(IntFlag):
    """0x6040 bits."""

    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2  # 0 = quick stop
    ENABLE_OPERATION = 1 << 3
    FAULT_RESET = 1 << 7
    HALT = 1 << 8


STATE_BITS_MASK = 0x006F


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


class Command(Enum):
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"  # also "disable operation" from OPERATION ENABLED (same bits: 0111)
    ENABLE_OPERATION = "enable operation"  # "switch on + enable operation" from READY TO SWITCH ON
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"


class Transition(IntEnum):
    POWER_ON = 0
    SELF_TEST_DONE = 1
    SHUTDOWN = 2
    SWITCH_ON = 3
    ENABLE_OPERATION = 4
    DISABLE_OPERATION = 5
    SHUTDOWN_FROM_SWITCHED_ON = 6
    DISABLE_FROM_READY = 7
    SHUTDOWN_FROM_ENABLED = 8
    DISABLE_VOLTAGE_FROM_ENABLED = 9
    DISABLE_FROM_SWITCHED_ON = 10
    QUICK_STOP = 11
    QUICK_STOP_DISABLE = 12
    FAULT_DETECTED = 13
    FAULT_REACTION_DONE = 14
    FAULT_RESET = 15
    QUICK_STOP_RELEASE = 16


S, C, T = State, Command, Transition

TRANSITIONS: dict[tuple[State, Command], tuple[State, tuple[Transition, ...]]] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, (T.SHUTDOWN,)),
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): (S.SWITCHED_ON, (T.SWITCH_ON,)),
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, (T.SWITCH_ON, T.ENABLE_OPERATION)),
    (S.SWITCHED_ON, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, (T.ENABLE_OPERATION,)),
    (S.OPERATION_ENABLED, C.SWITCH_ON): (S.SWITCHED_ON, (T.DISABLE_OPERATION,)),
    (S.SWITCHED_ON, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, (T.SHUTDOWN_FROM_SWITCHED_ON,)),
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, (T.DISABLE_FROM_READY,)),
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, (T.DISABLE_FROM_READY,)),
    (S.OPERATION_ENABLED, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, (T.SHUTDOWN_FROM_ENABLED,)),
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, (T.DISABLE_VOLTAGE_FROM_ENABLED,)),
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, (T.DISABLE_FROM_SWITCHED_ON,)),
    (S.SWITCHED_ON, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, (T.DISABLE_FROM_SWITCHED_ON,)),
    (S.OPERATION_ENABLED, C.QUICK_STOP): (S.QUICK_STOP_ACTIVE, (T.QUICK_STOP,)),
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, (T.QUICK_STOP_DISABLE,)),
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, (T.QUICK_STOP_RELEASE,)),
    (S.FAULT, C.FAULT_RESET): (S.SWITCH_ON_DISABLED, (T.FAULT_RESET,)),
}
del S, C, T


# plain ints for the per-frame path (IntFlag arithmetic costs microseconds)
_FAULT_RESET = int(Controlword.FAULT_RESET)
_ENABLE_VOLTAGE = int(Controlword.ENABLE_VOLTAGE)
_QUICK_STOP = int(Controlword.QUICK_STOP)
_SWITCH_ON = int(Controlword.SWITCH_ON)
_ENABLE_OPERATION = int(Controlword.ENABLE_OPERATION)


def decode(controlword: int, previous: int) -> Command | None:
    """The command of ``controlword`` (CiA 402 Table 'device control commands').

    Fault reset is the rising edge of bit 7 against ``previous`` (whatever was written before);
    while bit 7 stays set no other command is decoded.
    """
    if controlword & _FAULT_RESET:
        return None if previous & _FAULT_RESET else Command.FAULT_RESET
    if not controlword & _ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not controlword & _QUICK_STOP:
        return Command.QUICK_STOP
    if not controlword & _SWITCH_ON:
        return Command.SHUTDOWN
    if controlword & _ENABLE_OPERATION:
        return Command.ENABLE_OPERATION
    return Command.SWITCH_ON


def state_of(statusword: int) -> State | None:
    """The state a statusword shows (the masks BaseNode402 and CiA 402 use)."""
    for state in State:
        mask = 0x4F if state in _SHORT_MASK else 0x6F
        if statusword & mask == state.value & mask:
            return state
    return None


_SHORT_MASK = frozenset(
    {State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED, State.FAULT_REACTION_ACTIVE, State.FAULT}
)
