"""The card's PDO codec: derived from the drive's declaration; the 16-bit encoder counter unwrapped on
the absolute base; the controlword sent on change only (with its refresh)."""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest

from hil.canopen.pdo import PdoLayout
from hil.canopen.protocol import Command
from hil.joint_card.card import CONTROLWORD_REFRESH, JointCard
from hil.memory import GlobalMemory
from hil.servo_drive import objects as od

PDOS = od.DRIVE_PDOS
FEEDBACK = PDOS.tpdo(od.ENCODER_COUNTER)
STATUS = PDOS.tpdo(od.STATUSWORD)
ABSOLUTE = PDOS.tpdo(od.POSITION_ACTUAL)


@pytest.fixture
def card(memory_name: str) -> Iterator[JointCard]:
    host = GlobalMemory.create(memory_name, axes=1, sample_period=1e-3)
    mem = GlobalMemory.open(memory_name, side="card", card=0)  # the card writes its records from its side
    bus = can.Bus(interface="virtual", channel=f"{memory_name}-pdo")
    try:
        yield JointCard(bus, mem, 1, download_thread=False)
    finally:
        bus.shutdown()
        mem.close()
        host.remove()
        host.close()


def frame(layout: PdoLayout, *values: int) -> can.Message:
    return layout.message(1, *values)


def test_the_card_reads_the_declared_layouts() -> None:
    assert (FEEDBACK.name, FEEDBACK.cob_id(1), FEEDBACK.size) == ("TPDO1", 0x181, 4)
    assert PDOS.rpdo(od.ANALOG_COMMAND).cob_id(1) == 0x201 and PDOS.rpdo(od.ANALOG_COMMAND).size == 2
    assert FEEDBACK.synchronous and not STATUS.synchronous and not ABSOLUTE.synchronous


def test_counter_unwraps_across_the_16_bit_rail(card: JointCard) -> None:
    card._handle(frame(FEEDBACK, 100, 0))
    assert not card.has_base  # a counter alone gives no absolute position
    card._handle(frame(ABSOLUTE, 65530 + 3 * 65536, 0))  # the absolute position: base
    assert card.has_base and card.position_counts == 65530 + 3 * 65536
    for counter, expected in ((65535, 4 * 65536 - 1), (4, 4 * 65536 + 4), (65000, 4 * 65536 - 536),
                              (65000 + 16383 - 65536, 4 * 65536 - 536 + 16383)):
        assert card._handle(frame(FEEDBACK, counter, 1234))  # the per-sample TPDO
        assert card.position_counts == expected, counter
        assert card.position_counts % 65536 == counter
    assert card.monitor_volts == pytest.approx(1.234)
    card._handle(frame(FEEDBACK, 40000, 0))  # a jump no motor makes in a sample: the base is lost
    assert not card.has_base
    card._handle(frame(ABSOLUTE, 40000 + 65536, 0))
    card._handle(frame(FEEDBACK, 40010, 0))
    assert card.has_base and card.position_counts == 40010 + 65536


def test_negative_positions_and_the_fd_layout(card: JointCard) -> None:
    card._handle(frame(ABSOLUTE, -5, 0))
    card._handle(frame(FEEDBACK, 65536 - 7, 0))
    assert card.position_counts == -7
    fd = od.DRIVE_FD_PDOS.tpdo(od.STATUSWORD)  # one 16-byte FD TPDO1 with everything
    msg = fd.message(1, 0x0237, -1, 0, -123456, -2500, 10, -1250)
    assert msg.is_fd and len(msg.data) == 16 and msg.arbitration_id == 0x181
    assert card._handle(msg)
    assert (card.position_counts, card.statusword, card.monitor_volts) == (-123456, 0x0237, -2.5)


def test_controlword_only_on_change_and_refresh(card: JointCard) -> None:
    sent: list[can.Message] = []
    card.bus.send = lambda msg, timeout=None: sent.append(  # type: ignore[method-assign]
        can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data)))
    card._send_commands(None, 5)  # the drive's state unknown: the D/A code only
    assert [m.arbitration_id for m in sent] == [0x201]
    sent.clear()
    refresh = round(CONTROLWORD_REFRESH / card.period)
    for _ in range(2 * refresh):
        card._send_commands(Command.SHUTDOWN.controlword, 0)
    controls = [m for m in sent if m.arbitration_id == 0x301]
    assert len([m for m in sent if m.arbitration_id == 0x201]) == 2 * refresh
    shutdown = Command.SHUTDOWN.controlword.to_bytes(2, "little")
    assert len(controls) == 2 and all(bytes(m.data) == shutdown for m in controls)
