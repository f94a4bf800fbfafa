"""Fixtures of the drive tests: a drive node in-process (byte tables) or in a thread on a virtual bus
with the python ``canopen`` library as the peer."""

from __future__ import annotations

import copy
import itertools
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import canopen
import pytest

from hil.canopen.od import Value
from hil.servo_drive.drive import ServoDrive
from hil.servo_drive.link import ShaftLink
from hil.servo_drive.node import DriveNode

ROOT = Path(__file__).resolve().parents[2]
EDS = ROOT / "docs" / "generated" / "servo_drive.eds"
_names = itertools.count()
#: RPDO1's deadline (0x1400:5, 50 ms by default) for tests of other things on a shared, loaded machine:
#: a python master thread may stall longer than 50 ms there (the supervision tests use the default)
LOADED: dict[tuple[int, int], Value] = {(0x1400, 5): 1000}


class Wire:
    """A DriveNode with its frames collected: the unit under test of the byte tables."""

    def __init__(self, node_id: int = 1, params: dict[tuple[int, int], Value] | None = None,
                 link: ShaftLink | None = None) -> None:
        self.sent: list[can.Message] = []
        # copied with its data: the node sends each TPDO in the same frame object (and bytearray) every
        # time, as a bus may expect; copy.copy of a can.Message would share the bytearray
        self.node = DriveNode(node_id, lambda msg: self.sent.append(copy.deepcopy(msg)), link=link, params=params)
        self.now = 0.0
        self.node.start(self.now)

    def frame(self, cob_id: int, data: bytes | list[int], **kwargs: object) -> list[can.Message]:
        """Deliver one frame; the frames the node sent in answer."""
        start = len(self.sent)
        msg = can.Message(arbitration_id=cob_id, data=bytes(data), is_extended_id=False, **kwargs)  # type: ignore[arg-type]
        self.node.handle(msg, self.now)
        return self.sent[start:]

    def sdo(self, request: bytes | list[int]) -> bytes:
        node_id = self.node.node_id
        replies = [m for m in self.frame(0x600 + node_id, request) if m.arbitration_id == 0x580 + node_id]
        assert len(replies) == 1, replies
        return bytes(replies[0].data)

    def write(self, index: int, sub: int, data: bytes) -> bytes:
        command = 0x23 | (4 - len(data)) << 2
        return self.sdo(bytes([command, index & 0xFF, index >> 8, sub]) + data.ljust(4, b"\0"))

    def read(self, index: int, sub: int = 0) -> bytes:
        return self.sdo(bytes([0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0]))

    def statusword(self) -> int:
        reply = self.read(0x6041)
        assert reply[0] == 0x4B, reply.hex()
        return int.from_bytes(reply[4:6], "little")

    def controlword(self, value: int) -> None:
        assert self.write(0x6040, 0, value.to_bytes(2, "little"))[0] == 0x60

    def nmt(self, command: int) -> list[can.Message]:
        return self.frame(0x000, [command, self.node.node_id])

    def sync(self, n: int = 1) -> list[can.Message]:
        out: list[can.Message] = []
        for _ in range(n):
            self.now += self.node._dt
            out += self.frame(0x080, b"")
            self.node.poll(self.now)
        return out


def patient(node: canopen.RemoteNode) -> canopen.RemoteNode:
    """Longer waits for a canopen node on a loaded machine: its SDO timeout, and BaseNode402's
    per-state and TPDO timeouts (class attributes, set on the instance; the library is unmodified)."""
    node.sdo.RESPONSE_TIMEOUT = 2.0
    if hasattr(node, "TIMEOUT_SWITCH_STATE_FINAL"):
        node.TIMEOUT_SWITCH_STATE_FINAL = 5.0
        node.TIMEOUT_SWITCH_STATE_SINGLE = 2.0
        node.TIMEOUT_CHECK_TPDO = 1.0
    return node


@pytest.fixture
def wire() -> Wire:
    return Wire()


@pytest.fixture
def channel() -> str:
    return f"drive-test-{next(_names)}"


@contextmanager
def running_drive(channel: str, node_id: int = 1, **kwargs: object) -> Iterator[ServoDrive]:
    bus = can.Bus(interface="virtual", channel=channel)
    drive = ServoDrive(bus, node_id, **kwargs)  # type: ignore[arg-type]
    thread = threading.Thread(target=drive.run, name=f"drive-{node_id}", daemon=True)
    thread.start()
    try:
        yield drive
    finally:
        drive.stop()
        thread.join(timeout=5)
        bus.shutdown()
        assert not thread.is_alive(), "drive thread did not stop"


@contextmanager
def canopen_network(channel: str) -> Iterator[canopen.Network]:
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    try:
        yield network
    finally:
        network.sync.stop()
        network.disconnect()


@pytest.fixture
def drive_and_network(channel: str) -> Callable[..., object]:
    """Factory: ``start(node_id=1, params=...)`` -> (drive, network); everything stopped at teardown."""
    stack: list[object] = []

    def start(**kwargs: object) -> tuple[ServoDrive, canopen.Network]:
        drive_cm = running_drive(channel, **kwargs)  # type: ignore[arg-type]
        net_cm = canopen_network(channel)
        drive = drive_cm.__enter__()
        stack.append(drive_cm)
        network = net_cm.__enter__()
        stack.append(net_cm)
        return drive, network

    yield start  # type: ignore[misc]
    for cm in reversed(stack):
        cm.__exit__(None, None, None)  # type: ignore[attr-defined]
