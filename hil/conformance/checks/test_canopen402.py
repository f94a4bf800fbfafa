"""An independent CiA 402 master: the python ``canopen`` library's ``BaseNode402``, unmodified, on its
own bus connection, configures itself from the drive's PDOs (read by SDO) and switches the drive."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from hil.conformance.clauses import Clause, clause
from hil.conformance.options import Config
from hil.conformance.probe import CYCLE_PERIOD, DriveProbe
from hil.conformance.tester import limit

pytestmark = pytest.mark.hil_profile("drive")


def current_data(pdo: Any) -> Callable[[], bytes]:
    return lambda: bytes(pdo.data)


@pytest.fixture
def network(hil_config: Config, drive: DriveProbe) -> Iterator[canopen.Network]:
    spec = drive.tester.spec
    net = canopen.Network()
    net.connect(interface=spec.interface, channel=spec.channel, **spec.options)
    try:
        yield net
    finally:
        net.sync.stop()
        net.disconnect()


@clause(Clause.DS402_CANOPEN_MASTER)
def test_basenode402_switches_the_drive(drive: DriveProbe, network: canopen.Network,
                                       eds: canopen.ObjectDictionary) -> None:
    """canopen BaseNode402: OPERATION ENABLED, then SWITCH ON DISABLED"""
    drive.reset()
    # the suite's own SDO read of 0x1017 before canopen's node listens on the SDO response COB-ID: on a
    # slow machine its response could reach canopen's client after that client's first request and be
    # taken for the answer to it ("Unexpected response 0x4B", a socketcan lane failure)
    heartbeat = drive.heartbeat_time()
    node = BaseNode402(drive.node, eds)
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = limit(1.0)
    node.TIMEOUT_SWITCH_STATE_FINAL = limit(5.0)
    node.TIMEOUT_SWITCH_STATE_SINGLE = limit(2.0)
    node.TIMEOUT_CHECK_TPDO = limit(1.0)
    node.nmt.wait_for_heartbeat(timeout=limit(3 * heartbeat + 0.5))
    node.sdo[CYCLE_PERIOD].raw = drive.cycle_period_us
    node.setup_402_state_machine()
    # The cyclic part from the suite's own master: canopen's network.sync.start() and rpdo.start() use
    # python-can's send_periodic, which on SocketCAN needs the kernel's can-bcm (a vcan guest may lack
    # it). Every period the master sends the RPDOs as BaseNode402 has set them, then SYNC.
    for rpdo in node.rpdo.values():
        if rpdo.enabled:
            drive.master.set_rpdo(rpdo.cob_id, current_data(rpdo))
    drive.master.start()
    node.nmt.state = "OPERATIONAL"
    try:
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED"
        node.state = "SWITCHED ON"
        assert node.state == "SWITCHED ON"
        node.state = "SWITCH ON DISABLED"
        assert node.state == "SWITCH ON DISABLED"
    finally:
        drive.master.stop()
        node.nmt.state = "PRE-OPERATIONAL"
