"""The servo drive (``hil drive --axis N --can socketcan:vcan0``) as a node on a real kernel CAN stack,
seen and driven by independent peers: can-utils' candump and cansend, and the python ``canopen`` library."""

from __future__ import annotations

import signal
import statistics
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass

import canopen
import pytest
from socketcan_support import CHANNEL, EDS, TIME_SCALE, Candump, Lines, cansend, limit, require_socketcan, start_candump

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(600)]
AXIS = NODE = 5
HEARTBEAT_MS = 100  # the drive's default producer heartbeat time (0x1017)
PRE_OPERATIONAL, OPERATIONAL, STOPPED = 0x7F, 0x05, 0x04


@dataclass
class Drive:
    proc: subprocess.Popen[bytes]
    dump: Candump
    resets: int = 0  # NMT resets done by the tests: each is one more boot-up


@pytest.fixture(scope="module")
def drive() -> Iterator[Drive]:
    """One drive process for the module (each ``hil`` process costs tens of seconds to start in the
    guest): candump first, so it sees the boot-up, then ``hil drive``. The last test stops it."""
    require_socketcan()
    started: list[subprocess.Popen[bytes]] = []
    try:
        dump = start_candump(started)
        proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "drive", "--axis", str(AXIS),
                                 "--can", f"socketcan:{CHANNEL}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        started.append(proc)
        yield Drive(proc, dump)
    finally:
        for proc in started:
            if proc.poll() is None:
                proc.terminate()
            try:
                proc.wait(timeout=limit(5))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)


def heartbeat(state: int) -> str:
    return f"{0x700 + NODE:03X}#{state:02X}"


def test_boot_up_then_heartbeats_seen_by_candump(drive: Drive) -> None:
    dump = drive.dump
    boot = dump.expect(f"{0x700 + NODE:03X}#00", limit(20))
    beats = [dump.expect(heartbeat(PRE_OPERATIONAL), limit(2)) for _ in range(21)]
    assert [d.frame for d in dump.frames()[:22]] == [f"{0x700 + NODE:03X}#00"] + [heartbeat(PRE_OPERATIONAL)] * 21
    # Timing, from the kernel's receive timestamps (candump): the median interval, which one beat made late by
    # a busy machine does not move. Its tolerance scales in slow guests, capped at 10 % of the period.
    period = HEARTBEAT_MS / 1000
    intervals = [b.time - a.time for a, b in zip([boot, *beats], beats, strict=False)]
    median = statistics.median(intervals)
    assert abs(median - period) <= min(0.1 * period, 0.001 * TIME_SCALE), intervals
    print(f"heartbeat intervals (s): {[round(i, 4) for i in intervals]}; median {median:.4f}")


def test_sdo_read_from_cansend_is_answered(drive: Drive) -> None:
    dump = drive.dump
    dump.expect(heartbeat(PRE_OPERATIONAL), limit(20))
    cansend(f"{0x600 + NODE:03X}#4000100000000000")  # upload 0x1000:00, device type
    # expedited 4-byte answer: 0x43, index, subindex, 0x00020192 (CiA 402 servo drive) little-endian
    dump.expect(f"{0x580 + NODE:03X}#4300100092010200", limit(5))
    cansend(f"{0x600 + NODE:03X}#4034120000000000")  # 0x1234 does not exist: abort 0x06020000
    dump.expect(f"{0x580 + NODE:03X}#8034120000000206", limit(5))


def test_canopen_library_reads_the_identity(drive: Drive) -> None:
    dump = drive.dump
    dump.expect(heartbeat(PRE_OPERATIONAL), limit(20))
    network = canopen.Network()
    network.connect(interface="socketcan", channel=CHANNEL)
    try:
        node = network.add_node(NODE, str(EDS))
        node.sdo.RESPONSE_TIMEOUT = limit(0.5)
        node.nmt.wait_for_heartbeat(timeout=limit(1))
        assert node.nmt.state == "PRE-OPERATIONAL"
        assert node.sdo[0x1000].raw == 0x00020192
        identity = node.sdo[0x1018]
        assert [identity[i].raw for i in (1, 2, 3, 4)] == [0, 0xC512, 0x00010000, AXIS]
        assert node.sdo[0x1008].raw == "hil CSA12-class AC servo drive"  # a segmented upload (30 bytes)
    finally:
        network.disconnect()
    assert any(d.can_id == 0x580 + NODE for d in dump.frames())  # candump saw the answers too


def test_nmt_commands_from_cansend_change_the_heartbeat(drive: Drive) -> None:
    dump = drive.dump
    dump.expect(heartbeat(PRE_OPERATIONAL), limit(20))
    for command, state in ((0x01, OPERATIONAL), (0x02, STOPPED), (0x80, PRE_OPERATIONAL)):
        cansend(f"000#{command:02X}{NODE:02X}")
        dump.expect(heartbeat(state), limit(5))
    cansend(f"000#01{NODE + 1:02X}")  # start another node: this one stays pre-operational
    own = f"{0x700 + NODE:03X}#"
    assert [dump.expect(lambda f: f.startswith(own), limit(2)).frame for _ in range(3)] == \
        [heartbeat(PRE_OPERATIONAL)] * 3
    cansend(f"000#81{NODE:02X}")  # reset node (addressed: never reset a real bus's other nodes): a new boot-up
    dump.expect(f"{0x700 + NODE:03X}#00", limit(5))
    drive.resets += 1
    dump.expect(heartbeat(PRE_OPERATIONAL), limit(5))


def test_drive_stops_cleanly_on_sigterm(drive: Drive) -> None:
    """Last: SIGTERM stops the drive with exit status 0, no internal errors and no bad frames."""
    drive.proc.send_signal(signal.SIGTERM)
    assert drive.proc.wait(timeout=limit(5)) == 0
    out = Lines(drive.proc)
    out.drain(limit(5))
    assert out.lines, "the drive printed no summary"
    summary = out.lines[-1]
    assert summary.startswith(f"drive axis {AXIS} node {NODE}:"), out.lines
    assert "internal_errors=0" in summary and "bad_frames=0" in summary, summary
    frames = drive.dump.stop()
    assert sum(d.frame == f"{0x700 + NODE:03X}#00" for d in frames) == 1 + drive.resets  # power-on, NMT resets
