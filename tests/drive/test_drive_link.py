"""The drive's mechanical link: torque frames out, shaft frames in, on a separate bus or the mech
segment; and a drive closing the loop through the real plant process (virtual buses)."""

from __future__ import annotations

import math
import struct
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import can
import pytest
from canopen.profiles.p402 import BaseNode402
from drive_support import EDS, LOADED, Wire, canopen_network, patient, running_drive
from support import wait_for

from hil.plant import registry
from hil.plant.integrator import Plant
from hil.plant.link import ShaftState, parse_brake, parse_torque, shaft_frame
from hil.plant.process import PlantProcess
from hil.servo_drive.alarms import Alarm, ErrorCode
from hil.servo_drive.amplifier import SHAFT_LOST_AFTER
from hil.servo_drive.cia402 import State
from hil.servo_drive.drive import ServoDrive
from hil.servo_drive.link import BusLink, InertiaLoad, SegmentLink
from hil.servo_drive.objects import Mode


def test_bus_link_reads_the_latest_shaft_state_and_sends_torque(channel: str) -> None:
    mech_drive = can.Bus(interface="virtual", channel=channel)
    plant_side = can.Bus(interface="virtual", channel=channel)
    try:
        link = BusLink(mech_drive, axis=2)
        wire = Wire(node_id=2, link=link, params={(0x200A, 0): 0})
        for angle in (0.5, 1.0, 2 * math.pi):  # only the newest counts
            plant_side.send(shaft_frame(ShaftState(2, angle, 100.0), channel=None))
        plant_side.send(shaft_frame(ShaftState(3, 9.0, 9.0), channel=None))  # another axis
        wire.write(0x6060, 0, struct.pack("<b", Mode.CYCLIC_SYNC_TORQUE))
        for cw in (0x06, 0x07, 0x0F):
            wire.controlword(cw)
        wire.write(0x6071, 0, struct.pack("<h", 500))
        wire.sync()  # the virtual bus queued the shaft frames at send: the link drains them now
        assert wire.node.store.get_int(0x6064) == 8192
        assert wire.node.store.get_int(0x606C) == round(100.0 * 60 / (2 * math.pi))
        assert link.foreign == 1
        msg = plant_side.recv(timeout=1.0)
        assert msg is not None
        parsed = parse_torque(msg)
        assert parsed is not None and parsed[0] == 2
        assert parsed[1] == pytest.approx(0.49 * wire.node.amplifier.current)
    finally:
        mech_drive.shutdown()
        plant_side.shutdown()


def test_segment_link_takes_only_mech_frames(channel: str) -> None:
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        link = SegmentLink(bus, axis=1)
        canopen_frame = can.Message(arbitration_id=0x181, data=bytes(7), is_extended_id=False, channel="hil-x")
        assert not link.offer(canopen_frame)
        mech = shaft_frame(ShaftState(1, 1.0, 2.0))  # channel "mech", ID 0x181 like TPDO1: told apart by segment
        assert link.offer(mech)
        assert link.latest() == ShaftState(1, 1.0, 2.0)
    finally:
        bus.shutdown()


@contextmanager
def closed_loop(channel: str, period: float = 0.01) -> Iterator[tuple[ServoDrive, BaseNode402, PlantProcess,
                                                                     threading.Event]]:
    """canopen master -> drive (CST, operation enabled) -> torque frames -> SCARA plant (a thread until the
    event is set) -> shaft frames -> position actual; SYNC and the RPDOs every ``period``."""
    mech = f"{channel}-mech"
    plant_bus = can.Bus(interface="virtual", channel=mech)
    drive_mech = can.Bus(interface="virtual", channel=mech)
    plant = PlantProcess(plant_bus, Plant(registry.create("scara")), period, channel=None)
    stop = threading.Event()
    thread = threading.Thread(target=plant.run, kwargs={"until": stop}, daemon=True)
    thread.start()
    try:
        params = {(0x1006, 0): round(period * 1e6), **LOADED}
        with running_drive(channel, 1, link=BusLink(drive_mech, 1), params=params) \
                as drive, canopen_network(channel) as network:
            node = BaseNode402(1, str(EDS))
            network.add_node(node)
            patient(node)
            node.nmt.state = "PRE-OPERATIONAL"
            node.sdo[0x6060].raw = Mode.CYCLIC_SYNC_TORQUE
            node.setup_402_state_machine()
            network.sync.start(period)
            node.nmt.state = "OPERATIONAL"
            node.rpdo[1].start(period)
            node.rpdo[2].start(period)
            node.rpdo[3].start(period)  # the cyclic synchronous targets
            node.state = "OPERATION ENABLED"
            yield drive, node, plant, stop
    finally:
        stop.set()
        thread.join(timeout=5)
        plant_bus.shutdown()
        drive_mech.shutdown()
    assert not thread.is_alive()


@pytest.mark.slow
def test_drive_turns_the_plant(channel: str) -> None:
    with closed_loop(channel) as (drive, node, plant, _stop):
        start = node.tpdo[3]["Position actual value"].raw
        node.rpdo[3]["Target torque"].raw = 300  # 30 % rated: 0.38 N*m at the motor
        wait_for(lambda: node.tpdo[3]["Position actual value"].raw - start >= 8192, 60.0, "a motor turn")
        assert node.tpdo[1]["Speed monitor voltage"].raw > 0, (drive.alarms, plant.stats, drive.state)
        node.rpdo[3]["Target torque"].raw = 0
        node.state = "SWITCH ON DISABLED"
        assert drive.link.frames > 10
    assert plant.stats.torque_frames >= 5  # a turn takes ~10 periods at 30 % rated torque
    assert plant.stats.brake_frames >= 1  # servo off: the amplifier's brake


def test_the_plant_gone_the_drive_faults_with_an_encoder_emcy_on_the_bus(channel: str) -> None:
    """The plant process dies: its last shaft state stays frozen; SHAFT_LOST_AFTER later the drive trips
    its encoder alarm, and the master sees the EMCY and FAULT."""
    with closed_loop(channel) as (drive, node, _plant, stop):
        wait_for(lambda: drive.link.frames > 5, 5.0, "shaft frames")
        assert node.state == "OPERATION ENABLED"
        assert drive.alarms == [], drive.alarms
        before = len(node.emcy.log)
        stop.set()  # the plant is gone
        wait_for(lambda: any(e.code == ErrorCode.INCREMENTAL_SENSOR_1 for e in node.emcy.log[before:]), 10.0,
                 "the encoder alarm's EMCY")
        wait_for(lambda: node.state == "FAULT", 5.0, "FAULT")
        assert Alarm.ENCODER in drive.alarms
        assert drive.link.quiet >= round(SHAFT_LOST_AFTER / 0.01)  # SYNCs without a new shaft state


def test_the_drive_sends_the_brake_with_servo_off_and_torque_with_servo_on(channel: str) -> None:
    mech_drive = can.Bus(interface="virtual", channel=channel)
    plant_side = can.Bus(interface="virtual", channel=channel)
    try:
        wire = Wire(node_id=3, link=BusLink(mech_drive, axis=3), params={(0x200A, 0): 0})
        wire.nmt(0x01)
        wire.sync()
        assert [parse_brake(m) for m in drain(plant_side)] == [3]  # SWITCH ON DISABLED: phases shorted
        for cw in (0x06, 0x07, 0x0F):
            wire.controlword(cw)
        wire.sync()
        sent = drain(plant_side)
        assert len(sent) == 1 and parse_torque(sent[0]) == (3, 0.0)  # OPERATION ENABLED: the torque
        wire.node.inject(Alarm.OVER_CURRENT)  # FAULT REACTION ACTIVE (powered), FAULT once at standstill
        wire.sync(2)
        sent = drain(plant_side)
        assert parse_torque(sent[0]) == (3, 0.0) and [parse_brake(m) for m in sent[1:]] == [3]
        assert wire.node.state is State.FAULT
    finally:
        mech_drive.shutdown()
        plant_side.shutdown()


def test_the_inertia_load_stops_on_the_brake() -> None:
    load = InertiaLoad(1, 1e-3)
    load.send_torque(0.1, 0.01)
    assert load.velocity > 0.0
    angle = load.angle
    load.send_brake(0.01)
    assert load.velocity == 0.0 and load.angle == angle and load.latest() == ShaftState(1, angle, 0.0)


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=0)) is not None:
        out.append(msg)
    return out
