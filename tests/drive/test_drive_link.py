"""The drive's mechanical link: torque frames out, shaft frames in, on a separate bus or the mech
segment; and a drive closing the loop through the real plant process (virtual buses)."""

from __future__ import annotations

import math
import struct
import threading
import time

import can
import pytest
from canopen.profiles.p402 import BaseNode402
from drive_support import EDS, Wire, canopen_network, patient, running_drive

from hil.plant import registry
from hil.plant.integrator import Plant
from hil.plant.link import ShaftState, parse_torque, shaft_frame
from hil.plant.process import PlantProcess
from hil.servo_drive.link import BusLink, SegmentLink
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
        time.sleep(0.05)
        wire.sync()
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


def test_drive_turns_the_plant(channel: str) -> None:
    """canopen master -> drive (CST) -> torque frames -> SCARA plant -> shaft frames -> position actual."""
    period = 0.01
    mech = f"{channel}-mech"
    plant_bus = can.Bus(interface="virtual", channel=mech)
    drive_mech = can.Bus(interface="virtual", channel=mech)
    plant = PlantProcess(plant_bus, Plant(registry.create("scara")), period, channel=None)
    stop = threading.Event()
    thread = threading.Thread(target=plant.run, kwargs={"until": stop}, daemon=True)
    thread.start()
    try:
        with running_drive(channel, 1, link=BusLink(drive_mech, 1), params={(0x1006, 0): 10000}) as drive, \
                canopen_network(channel) as network:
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
            start = node.tpdo[3]["Position actual value"].raw
            node.rpdo[3]["Target torque"].raw = 300  # 30 % rated: 0.38 N*m at the motor
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and node.tpdo[3]["Position actual value"].raw - start < 8192:
                time.sleep(0.02)
            assert node.tpdo[3]["Position actual value"].raw - start >= 8192  # a motor turn
            assert node.tpdo[1]["Speed monitor voltage"].raw > 0
            node.rpdo[3]["Target torque"].raw = 0
            node.state = "SWITCH ON DISABLED"
            assert drive.link.frames > 10
    finally:
        stop.set()
        thread.join(timeout=5)
        plant_bus.shutdown()
        drive_mech.shutdown()
    assert not thread.is_alive()
    assert plant.stats.torque_frames > 10
