"""The CiA 402 power drive state machine, as data: the transition table over the protocol's states.

The states, the commands, the controlword and statusword bits are protocol facts
(:mod:`hil.canopen.protocol`, re-exported here); this module is the drive's side of them.

:func:`decode` turns a controlword (and the one before it) into a :class:`Command`;
:data:`TRANSITIONS` maps (state, command) to (next state, transition numbers). A command with no
entry is illegal in that state and leaves the state unchanged. The automatic transitions are 0
(power on -> NOT READY TO SWITCH ON), 1 (self-test done -> SWITCH ON DISABLED), 13 (alarm -> FAULT
REACTION ACTIVE, from any state) and 14 (fault reaction done -> FAULT); the drive performs them.
"""

from __future__ import annotations

from enum import IntEnum

from hil.canopen.protocol import Command, Controlword, State, Statusword, state_of

__all__ = [
    "TRANSITIONS", "Command", "Controlword", "State", "Statusword", "Transition", "decode", "state_of",
]  # State, Command, the words and state_of are declared in hil.canopen.protocol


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
