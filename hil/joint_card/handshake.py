"""The card's servo handshake (CiA 402): the controlword of each sample, and when it goes on the bus.

The host asks for servo on or off and for a fault reset (:class:`~hil.memory.ServoRequest`, a new
``reset_request`` count); the card answers with the device control command the drive's state calls
for (:data:`HANDSHAKE`, a table keyed by the drive's :class:`~hil.canopen.protocol.State`), as the
controlword :mod:`hil.canopen.protocol` declares for it. The controlword's RPDO is event-driven: it
is sent when the controlword changes and at least every :data:`CONTROLWORD_REFRESH`.
"""

from __future__ import annotations

from typing import Final

from hil.canopen.protocol import Command, State

CONTROLWORD_REFRESH: Final = 0.1  # s: the controlword RPDO is sent on change and at least this often

C, S = Command, State
#: the command for each drive state, with the servo (off, on); None: no statusword yet. From READY TO
#: SWITCH ON "enable operation" is transitions 3+4; servo off from OPERATION ENABLED is "disable
#: operation" (5, the bits of "switch on"); a faulted drive ignores both until a fault reset.
HANDSHAKE: Final[dict[State | None, tuple[Command, Command]]] = {
    None: (C.DISABLE_VOLTAGE, C.DISABLE_VOLTAGE),
    S.NOT_READY_TO_SWITCH_ON: (C.DISABLE_VOLTAGE, C.DISABLE_VOLTAGE),
    S.SWITCH_ON_DISABLED: (C.SHUTDOWN, C.SHUTDOWN),
    S.READY_TO_SWITCH_ON: (C.SWITCH_ON, C.ENABLE_OPERATION),
    S.SWITCHED_ON: (C.SWITCH_ON, C.ENABLE_OPERATION),
    S.OPERATION_ENABLED: (C.SWITCH_ON, C.ENABLE_OPERATION),
    S.QUICK_STOP_ACTIVE: (C.SWITCH_ON, C.ENABLE_OPERATION),
    S.FAULT_REACTION_ACTIVE: (C.SWITCH_ON, C.ENABLE_OPERATION),
    S.FAULT: (C.SWITCH_ON, C.ENABLE_OPERATION),
}
del C, S
# plain ints for the per-sample path
_WORDS: dict[State | None, tuple[int, int]] = {
    state: (off.controlword, on.controlword) for state, (off, on) in HANDSHAKE.items()
}
FAULT_RESET: Final = Command.FAULT_RESET.controlword  # a rising edge of bit 7 (no other word has it)
DISABLE_VOLTAGE: Final = Command.DISABLE_VOLTAGE.controlword
SHUTDOWN: Final = Command.SHUTDOWN.controlword


class Handshake:
    """The controlword state of one card: what it commands, what it sent and how long ago."""

    def __init__(self, period: float) -> None:
        self.controlword = DISABLE_VOLTAGE  # the last one commanded
        self.sent: int | None = None  # the last one sent
        self.age = 0  # samples since the controlword RPDO was last sent
        self.refresh_samples = max(1, round(CONTROLWORD_REFRESH / period))
        self._reset_seen: int | None = None
        self._reset_pending = False
        self._state: State | None = None  # the state _words are of (looked up when it changes)
        self._words = _WORDS[None]

    def start(self, reset_request: int) -> None:
        """The host's reset count at start: only a later change asks for a fault reset."""
        self._reset_seen = reset_request
        self._reset_pending = False

    def command(self, state: State | None, known: bool, servo_on: bool, reset_request: int) -> int | None:
        """This sample's controlword; None while the drive's state is unknown (``known``: a statusword came)."""
        if reset_request != self._reset_seen:
            self._reset_seen = reset_request
            self._reset_pending = True
        if not known:
            return None
        if self._reset_pending:
            self._reset_pending = False
            return FAULT_RESET
        if state is not self._state:
            self._state = state
            self._words = _WORDS[state]
        return self._words[servo_on]

    def due(self, controlword: int | None) -> bool:
        """One more sample: True when ``controlword`` must go on the bus (changed, or refresh due);
        never for None (the drive's state is not known yet: no command to its state machine)."""
        self.age += 1
        if controlword is None:
            return False
        self.controlword = controlword
        return controlword != self.sent or self.age >= self.refresh_samples

    def was_sent(self, controlword: int) -> None:
        self.sent = controlword
        self.age = 0
