"""SDO block transfer against the python ``canopen`` library as the client, on the emulated bus: real
``hil bus serve`` and drive processes, canopen's own ``SdoClient.open(..., block_transfer=True)``; lost
and garbled sub-block segments through the bus's fault injection (the ``inject`` request), and an
upload's lost segment with raw frames from a python-can client."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import canopen
import pytest
from support import start_bus_process, stop_process, unique_name, wait_for

from hil.canopen.protocol import (
    SDO_BLOCK_CRC,
    SDO_BLOCK_LAST,
    SDO_BLOCK_SEQNO,
    SDO_SCS_BLOCK_UPLOAD,
    BlockCommand,
    ClientCommand,
    FunctionCode,
    cob_id,
    sdo_block,
    sdo_crc,
)
from hil.servo_drive.generate import eds_text

pytestmark = pytest.mark.timeout(180)
HERE = Path(__file__).resolve().parent
NODE = 1
DOMAIN = 0x2FF0  # domain_drive.py's writable DOMAIN
DEVICE_NAME = 0x1008
NAME = b"hil CSA12-class AC servo drive"
#: 1001 bytes: 143 segments, so two sub-blocks of 127 (and a multiple of 7: canopen 2.4's
#: BlockDownloadStream._retransmit rewinds its position by 7 bytes a segment, so a repeated short last
#: segment would never be sent; a full one is)
DATA = bytes((i * 37 + 11) % 256 for i in range(1001))


@pytest.fixture
def bus_name(run_dir: Path) -> Iterator[str]:
    name = unique_name("sdob")
    proc = start_bus_process(name, run_dir=run_dir)
    try:
        yield name
    finally:
        stop_process(proc)


def start_node(processes: Any, run_dir: Path, bus_name: str, *command: str) -> subprocess.Popen[bytes]:
    """A node process on the bus; returns once its heartbeat is on the bus."""
    with open(run_dir / f"{bus_name}.node.log", "wb") as log:
        proc: subprocess.Popen[bytes] = processes.python(*command, stdout=log, stderr=subprocess.STDOUT)
    with can.Bus(interface="hil", channel=bus_name) as bus:
        def heartbeat() -> bool:
            assert proc.poll() is None, f"{command} exited with {proc.returncode}"
            msg = bus.recv(timeout=0.2)
            return msg is not None and msg.arbitration_id == cob_id(FunctionCode.HEARTBEAT, NODE)
        wait_for(heartbeat, 60.0, f"the heartbeat of {command}")
    return proc


@pytest.fixture
def hil_drive(processes: Any, run_dir: Path, bus_name: str) -> str:
    """``hil drive`` itself (the command), node 1."""
    start_node(processes, run_dir, bus_name, "-m", "hil.cli.main", "drive", "--axis", str(NODE), "--can",
               f"hil:{bus_name}")
    return bus_name


@pytest.fixture
def domain_drive(processes: Any, run_dir: Path, bus_name: str) -> str:
    start_node(processes, run_dir, bus_name, str(HERE / "domain_drive.py"), "--can", f"hil:{bus_name}",
               "--node", str(NODE))
    return bus_name


@pytest.fixture
def remote(bus_name: str, tmp_path: Path) -> Iterator[canopen.RemoteNode]:
    """canopen's RemoteNode 1 with hil's EDS and the domain, on its own bus connection."""
    eds = tmp_path / "drive.eds"
    eds.write_text(eds_text() + "\n" + (HERE / "domain.eds").read_text())
    network = canopen.Network()
    network.connect(interface="hil", channel=bus_name)
    node = network.add_node(NODE, str(eds))
    node.sdo.RESPONSE_TIMEOUT = 2.0  # a loaded machine
    try:
        yield node
    finally:
        network.disconnect()


def block_read(node: canopen.RemoteNode, index: int, crc: bool = True) -> bytes:
    with node.sdo.open(index, 0, "rb", block_transfer=True, request_crc_support=crc) as stream:
        data: bytes = stream.read()
    return data


def block_write(node: canopen.RemoteNode, index: int, data: bytes, crc: bool = True) -> None:
    with node.sdo.open(index, 0, "wb", size=len(data), block_transfer=True, request_crc_support=crc) as stream:
        stream.write(data)


def inject(bus_name: str, **rule: object) -> None:
    with can.Bus(interface="hil", channel=bus_name, control_only=True) as ctl:
        reply = ctl.request("inject", **rule)  # type: ignore[attr-defined]
    assert reply.get("ok"), reply


@pytest.mark.parametrize("crc", [True, False], ids=["crc", "no-crc"])
def test_canopen_block_upload_from_hil_drive(hil_drive: str, remote: canopen.RemoteNode, crc: bool) -> None:
    assert block_read(remote, DEVICE_NAME, crc) == NAME
    assert remote.sdo.upload(DEVICE_NAME, 0) == NAME  # the server is idle again: a segmented upload works
    # a 2-byte object by block upload, and by block download
    block_write(remote, 0x1017, (250).to_bytes(2, "little"), crc)
    assert block_read(remote, 0x1017, crc) == (250).to_bytes(2, "little")
    assert remote.sdo[0x1017].raw == 250


@pytest.mark.parametrize("crc", [True, False], ids=["crc", "no-crc"])
def test_canopen_block_download_and_upload_of_a_domain(domain_drive: str, remote: canopen.RemoteNode,
                                                       crc: bool) -> None:
    block_write(remote, DOMAIN, DATA, crc)
    assert remote.sdo.upload(DOMAIN, 0) == DATA  # segmented: the server stored what came by block
    assert block_read(remote, DOMAIN, crc) == DATA
    short = DATA[:19]  # a last segment of 5 bytes
    block_write(remote, DOMAIN, short, crc)
    assert block_read(remote, DOMAIN, crc) == short


@pytest.mark.parametrize("action", ["drop", "error"])
def test_lost_or_garbled_download_segment_is_repeated(domain_drive: str, remote: canopen.RemoteNode,
                                                      action: str) -> None:
    """Segment 41 of the first sub-block never reaches the server (dropped, or destroyed on the wire):
    the server acknowledges 40, canopen repeats the rest, the object holds every byte."""
    stream = remote.sdo.open(DOMAIN, 0, "wb", size=len(DATA), block_transfer=True, buffering=0)
    sent = 0
    for offset in range(0, len(DATA), 7):
        if offset == 40 * 7:
            inject(domain_drive, action=action, can_id=cob_id(FunctionCode.SDO_RX, NODE), count=1)
        sent += stream.write(DATA[offset:offset + 7])
    stream.close()
    assert sent == len(DATA)
    assert remote.sdo.upload(DOMAIN, 0) == DATA


def test_lost_upload_segment_is_repeated_raw_frames(domain_drive: str, remote: canopen.RemoteNode) -> None:
    """A python-can client uploads the domain by block: segment 1 of the first sub-block is dropped by
    the bus; the client acknowledges 0 and the server sends the sub-block again from its start."""
    block_write(remote, DOMAIN, DATA[:70])  # 10 segments
    rx, tx = cob_id(FunctionCode.SDO_RX, NODE), cob_id(FunctionCode.SDO_TX, NODE)
    with can.Bus(interface="hil", channel=domain_drive, can_filters=[{"can_id": tx, "can_mask": 0x7FF}]) as bus:
        def ask(data: bytes) -> None:
            bus.send(can.Message(arbitration_id=rx, data=data.ljust(8, b"\0"), is_extended_id=False))

        def answer() -> bytes:
            msg = bus.recv(timeout=5.0)
            assert msg is not None, "no answer from the server"
            return bytes(msg.data)

        ask(bytes([sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.INITIATE, SDO_BLOCK_CRC)])
            + DOMAIN.to_bytes(2, "little") + bytes([0, 127]))
        initiate = answer()
        assert initiate[0] >> 5 == SDO_SCS_BLOCK_UPLOAD and int.from_bytes(initiate[4:8], "little") == 70
        inject(domain_drive, action="drop", can_id=tx, count=1)
        ask(bytes([sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.START)]))
        first = [answer() for _ in range(9)]  # 2..10: segment 1 is lost
        assert [f[0] & SDO_BLOCK_SEQNO for f in first] == list(range(2, 11)) and first[-1][0] & SDO_BLOCK_LAST
        ask(bytes([sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.ACK), 0, 127]))
        again = [answer() for _ in range(10)]
        assert [f[0] & SDO_BLOCK_SEQNO for f in again] == list(range(1, 11))
        assert b"".join(f[1:] for f in again) == DATA[:70]
        ask(bytes([sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.ACK), 10, 127]))
        end = answer()
        assert end[0] == sdo_block(SDO_SCS_BLOCK_UPLOAD, BlockCommand.END) and end[1:3] == sdo_crc(
            DATA[:70]).to_bytes(2, "little")
        ask(bytes([sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.END)]))
    # canopen's SDO client heard this exchange too, on its notifier thread: once the END is in its queue,
    # its next request clears the queue (delivered later, on a loaded machine, the END is taken as the answer)
    wait_for(lambda: end in list(remote.sdo.responses.queue), 30.0, "the END delivered to canopen's client")
    assert remote.sdo.upload(DEVICE_NAME, 0) == NAME  # idle again


def test_bad_block_requests_get_one_abort_each_and_the_drive_serves_on(hil_drive: str,
                                                                       remote: canopen.RemoteNode) -> None:
    """Nothing a client sends in a block transfer stops the server: canopen sees the abort codes."""
    with pytest.raises(canopen.SdoAbortedError) as wrong:
        block_write(remote, 0x1017, bytes(4))  # 4 bytes announced for a 2-byte object
    assert wrong.value.code == 0x06070010
    with pytest.raises(canopen.SdoAbortedError) as read_only:
        block_write(remote, DEVICE_NAME, b"x" * 20)
    assert read_only.value.code == 0x06010002
    assert block_read(remote, DEVICE_NAME) == NAME


@pytest.mark.slow
def test_conformance_block_cases_against_a_domain(domain_drive: str, tmp_path: Path) -> None:
    """``hil conformance``'s block cases with an EDS that declares the writable domain: the downloads go
    there (40 bytes, 6 segments) instead of 0x1017, and every block case passes, none skips."""
    eds = tmp_path / "with_domain.eds"
    eds.write_text(eds_text() + "\n" + (HERE / "domain.eds").read_text())
    report = tmp_path / "report.xml"
    rx = cob_id(FunctionCode.SDO_RX, NODE)
    with can.Bus(interface="hil", channel=domain_drive, can_filters=[{"can_id": rx, "can_mask": 0x7FF}]) as bus:
        out = subprocess.run([sys.executable, "-m", "hil.cli.main", "conformance", "--can", f"hil:{domain_drive}",
                              "--node", str(NODE), "--eds", str(eds), "-k", "block", "--report", str(report)],
                             capture_output=True, timeout=150)
        requests = []
        while (msg := bus.recv(timeout=0.5)) is not None:
            requests.append(bytes(msg.data))
    summary = report.with_suffix(".txt").read_text()
    assert out.returncode == 0, out.stdout.decode()[-4000:]
    assert " 0 skipped, 0 failed" in summary and summary.count("PASS ") >= 14, summary
    initiates = [r for r in requests if r[0] >> 5 == ClientCommand.BLOCK_DOWNLOAD and r[0] & 1 == 0 and len(r) == 8
                 and r[1:4] == DOMAIN.to_bytes(2, "little") + b"\0"]
    assert len(initiates) >= 7, f"block download initiates into 0x2FF0: {len(initiates)}"  # every download case
