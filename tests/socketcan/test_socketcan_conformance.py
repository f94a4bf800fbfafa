"""The conformance suite on a real kernel CAN stack: ``hil drive --axis 1 --can socketcan:vcan0`` checked by
``hil conformance --can socketcan:vcan0 --node 1`` (the same command a user runs against real hardware
with ``--can socketcan:can0``). Timing tolerances scale with HIL_TIME_SCALE; functional checks do not."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from socketcan_support import CHANNEL, limit

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(int(limit(360)))]
NODE = 1


def wait_boot(proc: subprocess.Popen[bytes], bus: can.BusABC, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"hil drive exited with {proc.returncode}"
        msg = bus.recv(timeout=0.5)
        if msg is not None and msg.arbitration_id == 0x700 + NODE:
            return
    raise TimeoutError(f"no boot-up or heartbeat of node {NODE} on {CHANNEL} within {timeout:.0f} s")


def failures(text: str) -> str:
    """The summary table and each failed check with its detail lines: what a CI log that shows only part
    of the output must keep (the tail of a long report holds mostly passes)."""
    lines = text.splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("hil conformance on")), 0)
    kept = lines[start:start + 14]
    for i, line in enumerate(lines):
        if line.startswith("    FAIL  "):
            kept.append(line)
            for detail in lines[i + 1:]:
                if not detail.startswith("          "):
                    break
                kept.append(detail)
    return "\n".join(kept)[:8000] if len(kept) > 14 else text[-8000:]


def test_conformance_suite_passes_on_vcan(processes, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        drive = processes.hil("drive", "--axis", str(NODE), "--can", f"socketcan:{CHANNEL}",
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_boot(drive, bus, limit(60))
    report = tmp_path / "conformance.xml"
    out = subprocess.run([sys.executable, "-m", "hil.cli.main", "conformance", "--can", f"socketcan:{CHANNEL}",
                          "--node", str(NODE), "--report", str(report)], capture_output=True, timeout=limit(240))
    text = out.stdout.decode(errors="replace")
    print(text)  # the checks run on vcan0, each with its clause (make test-socketcan shows it with -s)
    assert out.returncode == 0, f"{failures(text)}\n{out.stderr.decode(errors='replace')[-3000:]}"
    summary = report.with_suffix(".txt").read_text()
    assert f"hil conformance on socketcan:{CHANNEL}:" in summary
    assert f"node {NODE}: PASS" in summary
    assert " FAIL " not in summary
    assert "<testcase" in report.read_text()
