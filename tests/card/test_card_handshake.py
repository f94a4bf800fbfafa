"""The card's CiA 402 handshake as a table: the controlword for each drive state, servo off and on,
and the fault reset edge on a new reset request."""

from __future__ import annotations

import pytest

from hil.canopen.protocol import CONTROLWORDS, POWER_UP, Command, State, state_of
from hil.joint_card.handshake import CONTROLWORD_REFRESH, HANDSHAKE, Handshake

S = State
# (drive state, servo on) -> controlword, as bytes on the wire would show them
TABLE: list[tuple[State | None, bool, int]] = [
    (None, False, 0x0000), (None, True, 0x0000),
    (S.NOT_READY_TO_SWITCH_ON, False, 0x0000), (S.NOT_READY_TO_SWITCH_ON, True, 0x0000),
    (S.SWITCH_ON_DISABLED, False, 0x0006), (S.SWITCH_ON_DISABLED, True, 0x0006),
    (S.READY_TO_SWITCH_ON, False, 0x0007), (S.READY_TO_SWITCH_ON, True, 0x000F),
    (S.SWITCHED_ON, False, 0x0007), (S.SWITCHED_ON, True, 0x000F),
    (S.OPERATION_ENABLED, False, 0x0007), (S.OPERATION_ENABLED, True, 0x000F),
    (S.QUICK_STOP_ACTIVE, False, 0x0007), (S.QUICK_STOP_ACTIVE, True, 0x000F),
    (S.FAULT_REACTION_ACTIVE, False, 0x0007), (S.FAULT_REACTION_ACTIVE, True, 0x000F),
    (S.FAULT, False, 0x0007), (S.FAULT, True, 0x000F),
]


@pytest.mark.parametrize(("state", "servo_on", "controlword"), TABLE)
def test_the_controlword_of_each_state(state: State | None, servo_on: bool, controlword: int) -> None:
    handshake = Handshake(1e-3)
    handshake.start(0)
    assert handshake.command(state, True, servo_on, 0) == controlword


def test_every_state_has_an_entry_and_the_words_are_the_protocols() -> None:
    assert set(HANDSHAKE) == {None, *State}
    assert CONTROLWORDS == {Command.DISABLE_VOLTAGE: 0x00, Command.QUICK_STOP: 0x02, Command.SHUTDOWN: 0x06,
                            Command.SWITCH_ON: 0x07, Command.ENABLE_OPERATION: 0x0F, Command.FAULT_RESET: 0x80}
    assert [state_of(s.value) for _, s in POWER_UP] == [S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED]


def test_fault_reset_is_one_edge_and_waits_for_a_statusword() -> None:
    handshake = Handshake(1e-3)
    handshake.start(3)
    assert handshake.command(S.FAULT, True, False, 3) == 0x0007  # the count the card started with: no reset
    assert handshake.command(None, False, False, 4) is None  # a new request, the drive's state unknown yet
    assert handshake.command(S.FAULT, True, False, 4) == 0x0080  # kept until it can be sent
    assert handshake.command(S.FAULT, True, False, 4) == 0x0007  # once


def test_sent_on_change_and_refreshed() -> None:
    handshake = Handshake(1e-3)
    refresh = round(CONTROLWORD_REFRESH / 1e-3)
    assert not handshake.due(None)
    sends = 0
    for k in range(4 * refresh):
        word = 0x06 if k < 2 * refresh else 0x07
        if handshake.due(word):
            handshake.was_sent(word)
            sends += 1
    assert sends == 4  # 0x06 at once and refreshed once, 0x07 at once and refreshed once
    assert handshake.controlword == 0x07
