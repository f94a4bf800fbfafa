"""canopen's BaseNode402 exactly as canopen's documentation drives a CiA 402 drive, against a ``hil drive``
process on the emulated bus: the state machine and ``op_mode`` read and written in every supported
mode, by PDO (setup_402_state_machine() in PRE-OPERATIONAL or in OPERATIONAL) and by SDO only
(no PDO configuration read, the node left in PRE-OPERATIONAL, no SYNC)."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402, OperationMode
from drive_support import EDS, patient
from support import wait_clients

from hil.servo_drive.objects import Mode

#: the modes BaseNode402 can name that the drive supports (the analog modes -1/-2 have no canopen name)
MODES = [OperationMode.CODE2NAME[m] for m in Mode if m >= 0]
STATES = ["READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "SWITCHED ON", "READY TO SWITCH ON",
          "OPERATION ENABLED", "SWITCH ON DISABLED"]


@pytest.fixture
def drive_node(processes, start_bus) -> Iterator[BaseNode402]:  # type: ignore[no-untyped-def]
    name = start_bus()
    processes.hil("drive", "--axis", "1", "--can", f"hil:{name}", "--mech", "inertia:3e-4:1e-4",
                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_clients(name, 1)
    network = canopen.Network()
    network.connect(interface="hil", channel=name)
    try:
        node = BaseNode402(1, str(EDS))
        network.add_node(node)
        patient(node)
        node.TIMEOUT_SWITCH_OP_MODE = 2.0
        node.nmt.wait_for_heartbeat(timeout=10.0)
        yield node
    finally:
        network.disconnect()


def walk(node: BaseNode402) -> None:
    for state in STATES:
        node.state = state
        assert node.state == state


def modes(node: BaseNode402) -> None:
    assert node.op_mode == "NO MODE"  # the power-on mode: a name canopen knows (it raised KeyError for -1)
    for mode in MODES:
        assert node.is_op_mode_supported(mode), mode
        node.op_mode = mode  # canopen logs a timeout instead of raising: the read-back is the check
        assert node.op_mode == mode
        assert node.sdo[0x6061].raw == OperationMode.NAME2CODE[mode]
    for name in ("VELOCITY", "INTERPOLATED POSITION"):
        assert not node.is_op_mode_supported(name), name


@pytest.mark.timeout(180)
def test_pdo_path_set_up_in_pre_operational(drive_node: BaseNode402) -> None:
    node = drive_node
    assert node.nmt.state == "PRE-OPERATIONAL"
    node.setup_402_state_machine()
    assert 0x6040 in node.rpdo_pointers and 0x6060 in node.rpdo_pointers and 0x6041 in node.tpdo_values
    node.nmt.state = "OPERATIONAL"
    modes(node)
    node.op_mode = "PROFILED VELOCITY"
    walk(node)


@pytest.mark.timeout(180)
def test_pdo_path_set_up_in_operational(drive_node: BaseNode402) -> None:
    node = drive_node
    node.nmt.state = "OPERATIONAL"
    node.setup_402_state_machine()
    walk(node)
    modes(node)
    node.op_mode = "CYCLIC SYNCHRONOUS POSITION"
    node.rpdo[4]["Target position"].raw = node.sdo["Position actual value"].raw
    node.rpdo[4].transmit()
    node.state = "OPERATION ENABLED"
    assert node.state == "OPERATION ENABLED"
    node.state = "SWITCH ON DISABLED"


@pytest.mark.timeout(180)
def test_sdo_only_in_pre_operational(drive_node: BaseNode402) -> None:
    node = drive_node  # no setup_402_state_machine(): BaseNode402 falls back to SDO for everything
    modes(node)
    node.op_mode = "PROFILED TORQUE"
    walk(node)
    assert node.nmt.state == "PRE-OPERATIONAL"
