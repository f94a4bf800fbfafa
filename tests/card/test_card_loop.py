"""The card loop in-process with real drives on a python-can virtual bus: the CiA 402 handshake, alarms
and their EMCY, the exchange between coupled axes, scaling, bad configuration."""

from __future__ import annotations

import math
from collections.abc import Callable

import can
import pytest
from card_helpers import Rig, wait_for

from firmware_models import get_model
from hil.canopen.protocol import FunctionCode
from hil.errors import ConfigError
from hil.host import axes
from hil.host.transfer import download
from hil.joint_card.card import MSG_DRIVE_EMCY, JointCard
from hil.joint_card.scaling import AxisScale
from hil.memory import CardFault, CardState, GlobalMemory
from hil.servo_drive import Alarm, State

PID = {"kp": 80.0, "kd": 12.0, "ki": 0.0, "u_max": 10.0}


def test_card_servo_on_off_alarm_and_reset(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(axes=1)
    drive = rig.add_drive(1)
    rig.add_card(1, sync_producer=True)
    mem = rig.host
    status = axes.wait_until(mem, 1, lambda s: s.drive_state is not None and s.sample_counter > 3, 10.0)
    assert status.card_state == CardState.IDLE and not status.servo_active
    download(mem, 1, "pid", PID)
    axes.set_mode(mem, 1, "POSITION")
    axes.servo_on(mem, 1)
    status = axes.wait_until(mem, 1, lambda s: s.servo_active, 10.0)
    assert drive.state is State.OPERATION_ENABLED
    axes.wait_until(mem, 1, lambda s: s.card_state == CardState.RUNNING, 10.0)
    # an alarm: the drive faults, the card shows it and posts the EMCY to the host's mailbox
    mem.card(0).mailbox.take()
    drive.call_soon(lambda d: d.inject(Alarm.ENCODER))
    status = axes.wait_until(mem, 1, lambda s: s.card_state == CardState.FAULT, 10.0)
    assert status.faults & CardFault.DRIVE_ALARM and status.drive_state is State.FAULT
    msg = mem.card(0).mailbox.wait(10.0)
    assert msg is not None and msg.code == MSG_DRIVE_EMCY
    assert msg.arg == Alarm.ENCODER.number and msg.value & 0xFFFF == int(Alarm.ENCODER.code)
    # servo reset: the card sends the fault-reset edge; the servo request is still on, so it comes back
    axes.servo_reset(mem, 1)
    status = axes.wait_until(mem, 1, lambda s: s.servo_active, 10.0)
    assert not status.faults & CardFault.DRIVE_ALARM
    reset_msg = mem.card(0).mailbox.wait(10.0)
    assert reset_msg is not None and reset_msg.value & 0xFFFF == 0  # the drive's "error reset" EMCY
    # servo off = disable operation
    axes.servo_off(mem, 1)
    axes.wait_until(mem, 1, lambda s: s.drive_state is State.SWITCHED_ON, 10.0)
    status = axes.wait_until(mem, 1, lambda s: s.card_state == CardState.READY, 10.0)
    assert status.dac_code == 0


def test_a_command_record_left_half_written_holds_the_last_command(make_rig: Callable[..., Rig]) -> None:
    """A host killed in the middle of writing a command (here: a raw store that bypasses the protocol)
    leaves a record that fails its check: the card holds the last command read and samples on; the
    host's next write repairs it."""
    rig = make_rig(axes=1)
    rig.add_drive(1)
    card = rig.add_card(1, sync_producer=True)
    mem = rig.host
    axes.wait_until(mem, 1, lambda s: s.sample_counter > 3, 10.0)
    scale = AxisScale.for_axis(1)
    command = mem.card(0).command

    def setpoint_seen() -> int | None:
        return None if card.last_inputs is None else scale.to_counts(card.last_inputs.setpoint_position)

    command.write(setpoint_position=1234)
    wait_for(lambda: setpoint_seen() == 1234, 10.0, "the card to take the command")
    mem._w[command.address + 6] ^= 1  # half a write: the record fails its check from now on
    before = mem.card(0).status.read().sample_counter
    wait_for(lambda: card.stats.stale_reads >= 3, 20.0, "samples holding the last command")
    status = axes.wait_until(mem, 1, lambda s: s.sample_counter > before + 3, 10.0)
    assert setpoint_seen() == 1234 and status.card_state != CardState.FAULT
    command.overwrite(setpoint_position=4321)  # the next whole write repairs it (write() would read it first)
    wait_for(lambda: setpoint_seen() == 4321, 10.0, "the card to take the repaired command")
    held = card.stats.stale_reads
    axes.wait_until(mem, 1, lambda s: s.sample_counter > status.sample_counter + 20, 10.0)
    assert card.stats.stale_reads == held


def test_card_closes_the_loop_on_an_inertia(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(axes=1)
    rig.add_drive(1, inertia=3e-4, damping=1e-4)
    rig.add_card(1, sync_producer=True)
    mem = rig.host
    download(mem, 1, "pid", {"kp": 40.0, "kd": 2.0})
    axes.set_mode(mem, 1, "POSITION")
    axes.servo_on(mem, 1)
    axes.wait_until(mem, 1, lambda s: s.servo_active, 10.0)
    axes.set_setpoint(mem, 1, 0.05)
    status = axes.wait_until(mem, 1, lambda s: abs(s.position - 0.05) < 2e-3 and abs(s.velocity) < 0.01, 15.0)
    scale = AxisScale.for_axis(1)
    assert status.position_counts == pytest.approx(scale.to_counts(0.05), abs=scale.to_counts(2e-3))
    entries = mem.card(0).log.drain()
    assert entries and all(e.setpoint_position == scale.to_counts(0.05) for e in entries[-5:])


def test_card_coupled_axes_see_each_other_through_the_exchange(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(axes=2)
    for axis in (1, 2):
        rig.add_drive(axis)
    card1 = rig.add_card(1, sync_producer=True)
    card2 = rig.add_card(2)
    mem = rig.host
    for axis in (1, 2):
        download(mem, axis, "pid", {"kp": 40.0, "kd": 2.0})
        axes.set_mode(mem, axis, "POSITION")
        axes.servo_on(mem, axis)
    for axis in (1, 2):
        axes.wait_until(mem, axis, lambda s: s.servo_active, 10.0)
    axes.set_setpoint(mem, 2, -0.04)
    axes.wait_until(mem, 2, lambda s: abs(s.position + 0.04) < 2e-3, 15.0)
    wait_for(lambda: card1.last_inputs is not None and len(card1.last_inputs.joint_positions) == 2, 1.0, "no inputs")
    inputs = card1.last_inputs
    assert inputs is not None
    # card 1 sees joint 2 as card 2 published it; its own joint fresh from its encoder
    assert inputs.joint_positions[1] == pytest.approx(-0.04, abs=3e-3)
    assert inputs.joint_positions[0] == inputs.position
    assert inputs.joint_setpoint_positions[1] == pytest.approx(-0.04, abs=1e-5)
    other = card2.last_inputs
    assert other is not None and other.joint_positions[0] == pytest.approx(inputs.position, abs=1e-3)
    exchange = mem.exchange_all()
    assert exchange[1].card_state == CardState.RUNNING
    assert AxisScale.for_axis(2).from_counts(exchange[1].position) == pytest.approx(-0.04, abs=3e-3)


def test_card_runs_the_adaptive_model_on_two_coupled_axes(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(axes=2)
    for axis in (1, 2):
        rig.add_drive(axis)
    cards = [rig.add_card(1, sync_producer=True), rig.add_card(2)]
    mem = rig.host
    params = get_model("adaptive_ct").example_params(1e-3)
    for axis in (1, 2):
        assert download(mem, axis, "adaptive_ct", params).active
        axes.set_mode(mem, axis, "POSITION")
        axes.servo_on(mem, axis)
    for axis in (1, 2):
        axes.wait_until(mem, axis, lambda s: s.card_state == CardState.RUNNING, 10.0)
    axes.set_setpoint(mem, 1, 0.01)
    axes.wait_samples(mem, 1, 50, 10.0)
    for card in cards:
        inputs = card.last_inputs
        assert inputs is not None and len(inputs.joint_positions) == 2 and len(inputs.joint_setpoint_positions) == 2
        active = card.slot.active
        assert active is not None and active.model.samples > 10
        assert all(math.isfinite(v) for v in active.model.state().values())


def test_card_refuses_bad_configuration(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(axes=1)
    with GlobalMemory.open(rig.name, side="card", card=0) as mem, \
            can.Bus(interface="virtual", channel=rig.name) as bus:
        with pytest.raises(ConfigError, match="axis 2"):
            JointCard(bus, mem, 2)
        with pytest.raises(ConfigError, match=r"1\.\.127"):
            JointCard(bus, mem, 1, drive_node_id=200)
        with pytest.raises(ConfigError, match="drive's"):
            JointCard(bus, mem, 1, node_id=1)
        with pytest.raises(ConfigError, match="period"):
            JointCard(bus, mem, 1, period=-1.0)


def test_axis_scale_round_trips() -> None:
    sc = AxisScale.for_axis(1)
    assert sc.counts_per_unit == pytest.approx(8192 * 100 / (2 * math.pi))
    assert sc.from_counts(sc.to_counts(1.0)) == pytest.approx(1.0, abs=1 / sc.counts_per_unit)
    # 10 V on the speed monitor is 5000 rpm of the motor: 5000 * 2 pi / 60 / 100 rad/s at the joint
    assert sc.velocity_from_volts(10.0) == pytest.approx(5000 * 2 * math.pi / 60 / 100)
    assert AxisScale.for_axis(3).ratio == 1 / 200 and AxisScale.for_axis(7).ratio == 1.0
    with pytest.raises(ConfigError):
        AxisScale(ratio=0.0)


def test_sync_producer_on_a_bus_without_own_frames_takes_sync_as_sent(make_rig: Callable[..., Rig]) -> None:
    rig = make_rig(axes=1)
    with GlobalMemory.open(rig.name, side="card", card=0) as mem, \
            can.Bus(interface="virtual", channel=rig.name, receive_own_messages=False) as bus, \
            can.Bus(interface="virtual", channel=rig.name) as sniffer:
        card = JointCard(bus, mem, 1, sync_producer=True)
        card.run(samples=40)
        assert card.stats.samples == 40
        assert card.stats.sync_losses == 5  # then it stops waiting for an echo that never comes
        frames = []
        while (msg := sniffer.recv(timeout=0)) is not None:
            frames.append(msg.arbitration_id)
        assert frames.count(FunctionCode.SYNC) == 40 and frames.count(0x201) >= 40
    assert axes.read_status(rig.host, 1).card_state == CardState.OFF
