"""The python canopen library, unmodified, as the master of the emulated drive (virtual bus)."""

from __future__ import annotations

import itertools
import time

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from drive_support import EDS, LOADED, patient

from hil.servo_drive.alarms import Alarm, ErrorCode, TimeoutCause
from hil.servo_drive.objects import Mode

PERIOD = 0.01  # s: SYNC and RPDO period of the test master (0x1006 is set to match)
PARAMS = {(0x1006, 0): int(PERIOD * 1e6), **LOADED}


def master(network: canopen.Network, node_id: int = 1) -> BaseNode402:
    node = BaseNode402(node_id, str(EDS))
    network.add_node(node)
    patient(node)
    node.nmt.state = "PRE-OPERATIONAL"
    node.setup_402_state_machine()
    network.sync.start(PERIOD)
    node.nmt.state = "OPERATIONAL"
    node.rpdo[1].start(PERIOD)
    node.rpdo[2].start(PERIOD)
    node.tpdo[1].wait_for_reception(timeout=1.0)
    return node


def emcy_seen(node: BaseNode402, code: int, timeout: float = 2.0) -> canopen.emcy.EmcyError | None:
    """The first EMCY with ``code`` in the node's log (waiting up to ``timeout``)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for error in list(node.emcy.log):
            if error.code == code:
                return error
        time.sleep(0.005)
    return None


def wait_until(predicate, timeout: float = 2.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.005)
    return bool(predicate())


def test_base_node_402_enables_and_disables(drive_and_network) -> None:  # type: ignore[no-untyped-def]
    _drive, network = drive_and_network(params=PARAMS)
    node = master(network)
    assert node.state == "SWITCH ON DISABLED"
    node.state = "OPERATION ENABLED"
    assert node.state == "OPERATION ENABLED"
    assert node.statusword & 0x0200, "remote bit"
    assert node.statusword & 0x0010, "voltage enabled bit"
    node.state = "SWITCHED ON"
    assert node.state == "SWITCHED ON"
    node.state = "SWITCH ON DISABLED"
    assert node.state == "SWITCH ON DISABLED"


def test_identity_by_sdo(drive_and_network) -> None:  # type: ignore[no-untyped-def]
    _drive, network = drive_and_network(node_id=3, params=PARAMS)
    node = network.add_node(3, str(EDS))
    patient(node)
    assert node.sdo[0x1018][1].raw == 0
    assert node.sdo[0x1018][2].raw == 0xC512
    assert node.sdo[0x1018][4].raw == 3  # serial = axis
    assert node.sdo[0x1000].raw == 0x00020192
    assert node.sdo[0x1008].raw == "hil CSA12-class AC servo drive"  # segmented upload


def test_tpdos_carry_position_and_speed_monitor(drive_and_network) -> None:  # type: ignore[no-untyped-def]
    _drive, network = drive_and_network(params=PARAMS)
    node = master(network)
    node.state = "OPERATION ENABLED"
    node.rpdo[1]["Analog command code"].raw = 400  # 1.953 V -> 1.52 A in analog current mode
    # TPDO1 every SYNC: the 16-bit encoder counter and the speed monitor
    assert wait_until(lambda: node.tpdo[1]["Speed monitor voltage"].raw > 1000)
    node.tpdo[3].wait_for_reception(timeout=1.0)  # TPDO3 at 10 Hz: absolute position, velocity
    position = node.tpdo[3]["Position actual value"].raw
    assert position > 0
    assert node.tpdo[3]["Velocity actual value"].raw > 400
    node.tpdo[1].wait_for_reception(timeout=1.0)
    assert 0 <= node.tpdo[1]["Encoder counter"].raw < 1 << 16
    assert node.tpdo[2]["Modes of operation display"].raw == Mode.NO_MODE  # TPDO2 on change; power-on mode
    node.tpdo[4].wait_for_reception(timeout=1.0)
    assert node.tpdo[4]["Torque actual value"].raw == pytest.approx(400 * 10 / 2048 * 0.78 / 2.6 * 1000, abs=2)
    node.rpdo[1]["Analog command code"].raw = 0
    node.state = "SWITCH ON DISABLED"


def test_reset_from_fault_clears_injected_alarm(drive_and_network) -> None:  # type: ignore[no-untyped-def]
    _drive, network = drive_and_network(params=PARAMS)
    node = master(network)
    node.state = "OPERATION ENABLED"
    node.sdo[0x2110][1].raw = Alarm.ENCODER.number  # inject through the manufacturer object
    emcy = emcy_seen(node, ErrorCode.INCREMENTAL_SENSOR_1)
    assert emcy is not None and emcy.register & 0x01
    assert wait_until(lambda: node.state == "FAULT")
    assert node.sdo[0x603F].raw == ErrorCode.INCREMENTAL_SENSOR_1
    node.reset_from_fault()
    assert node.state == "OPERATION ENABLED"
    assert node.sdo[0x603F].raw == 0
    assert emcy_seen(node, 0x0000) is not None  # the "error reset / no error" EMCY
    assert node.emcy.active == []


def test_held_alarm_survives_reset_until_released(drive_and_network) -> None:  # type: ignore[no-untyped-def]
    _drive, network = drive_and_network(params=PARAMS)
    node = master(network)
    node.sdo[0x2110][2].raw = Alarm.OVER_SPEED.number
    assert wait_until(lambda: node.state == "FAULT")
    node.controlword = 0x00
    time.sleep(3 * PERIOD)
    node.controlword = 0x80
    time.sleep(5 * PERIOD)
    assert node.state == "FAULT", "the cause is still held"
    node.sdo[0x2110][3].raw = Alarm.OVER_SPEED.number
    node.controlword = 0x00
    time.sleep(3 * PERIOD)
    node.controlword = 0x80
    assert wait_until(lambda: node.state == "SWITCH ON DISABLED")


def test_command_timeout_faults_with_emcy(drive_and_network) -> None:  # type: ignore[no-untyped-def]
    _drive, network = drive_and_network(params={**PARAMS, (0x200A, 0): 10})
    node = master(network)
    node.state = "OPERATION ENABLED"
    node.rpdo[1].stop()  # the card stops commanding; SYNC goes on
    node.rpdo[2].stop()
    emcy = emcy_seen(node, ErrorCode.RPDO_TIMEOUT)
    assert emcy is not None
    assert emcy.data[0] == Alarm.COMMAND_TIMEOUT.number
    assert emcy.data[1] == TimeoutCause.NO_COMMAND
    assert emcy.register & 0x10  # communication error
    assert wait_until(lambda: node.sdo[0x6041].raw & 0x4F == 0x08)  # FAULT
    assert node.sdo[0x603F].raw == ErrorCode.RPDO_TIMEOUT


def test_sync_loss_faults(drive_and_network) -> None:  # type: ignore[no-untyped-def]
    _drive, network = drive_and_network(params={**PARAMS, (0x200A, 0): 10})
    node = master(network)
    node.state = "OPERATION ENABLED"
    network.sync.stop()
    emcy = emcy_seen(node, ErrorCode.RPDO_TIMEOUT)
    assert emcy is not None and emcy.data[1] == TimeoutCause.NO_SYNC
    assert wait_until(lambda: node.sdo[0x6041].raw & 0x4F == 0x08)


def test_commands_before_servo_on_are_ignored_and_counted(drive_and_network) -> None:  # type: ignore[no-untyped-def]
    _drive, network = drive_and_network(params=PARAMS)
    node = master(network)
    assert node.state == "SWITCH ON DISABLED"
    node.rpdo[1]["Analog command code"].raw = 1000
    assert wait_until(lambda: node.sdo[0x2120][1].raw >= 5)  # commands ignored
    assert node.sdo[0x2100].raw == 0  # not taken
    assert node.tpdo[4]["Torque actual value"].raw == 0
    with pytest.raises(canopen.SdoAbortedError) as info:
        node.sdo[0x60FF].raw = 100
    assert info.value.code == 0x08000022
    node.rpdo[1]["Analog command code"].raw = 0


def test_canopen_remaps_a_tpdo_with_the_cia301_procedure(drive_and_network) -> None:  # type: ignore[no-untyped-def]
    _drive, network = drive_and_network(params=PARAMS)
    node = network.add_node(1, str(EDS))
    patient(node)
    node.nmt.state = "PRE-OPERATIONAL"
    node.tpdo.read()
    tpdo = node.tpdo[4]
    tpdo.clear()
    tpdo.add_variable(0x6041)
    tpdo.add_variable(0x2102)  # current actual, mA
    tpdo.add_variable(0x603F)
    tpdo.cob_id = 0x481
    tpdo.trans_type = 2  # every second SYNC
    tpdo.enabled = True
    tpdo.save()
    assert node.sdo[0x1A03][0].raw == 3
    assert node.sdo[0x1A03][2].raw == 0x21020010
    node.tpdo.read()
    assert [v.index for v in node.tpdo[4].map] == [0x6041, 0x2102, 0x603F]
    # every second SYNC, counted in the bus's order (a loaded machine stretches the wall-clock interval)
    with can.Bus(interface="virtual", channel=network.bus.channel_id) as listener:
        network.sync.start(PERIOD)
        node.nmt.state = "OPERATIONAL"
        syncs, at_tpdo = 0, list[int]()
        deadline = time.monotonic() + 30.0
        while len(at_tpdo) < 4 and time.monotonic() < deadline:
            msg = listener.recv(timeout=1.0)
            if msg is not None and msg.arbitration_id == 0x80:
                syncs += 1
            elif msg is not None and msg.arbitration_id == 0x481:
                at_tpdo.append(syncs)
    assert len(at_tpdo) == 4, at_tpdo
    assert [b - a for a, b in itertools.pairwise(at_tpdo)] == [2, 2, 2], at_tpdo
    assert node.tpdo[4]["Statusword"].raw & 0x4F == 0x40
    with pytest.raises(canopen.SdoAbortedError) as info:
        node.sdo[0x1A03][0].raw = 0  # not in operational
    assert info.value.code == 0x08000022
