"""Helpers of the socketcan lane: which interface, how slow the machine is, and the peers on it.

The lane runs on a real kernel CAN stack: ``vcan0`` inside the QEMU guest of ``make test-socketcan``
(``tools/vcan-guest.sh``), or any SocketCAN interface named by ``HIL_TEST_CAN=socketcan:can0``.
"""

from __future__ import annotations

import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from hil.bus.spec import parse_bus_spec

SPEC = parse_bus_spec(os.environ.get("HIL_TEST_CAN", "socketcan:vcan0"))
CHANNEL = SPEC.channel
# How much slower than a normal host this machine runs Python (set by tools/vcan-guest.sh: about 25 under
# software emulation). Only timing tolerances and wait limits scale with it; functional checks do not.
TIME_SCALE = max(1.0, float(os.environ.get("HIL_TIME_SCALE", "1")))
REQUIRED = os.environ.get("HIL_SOCKETCAN_REQUIRED") == "1"
PROBE_ID = 0x7EF  # frames the lane sends only to learn that a listener is up; never used by a node
ROOT = Path(__file__).resolve().parents[2]
EDS = ROOT / "docs" / "generated" / "servo_drive.eds"


def limit(seconds: float) -> float:
    """A wait limit (not a tolerance): generous on a host, longer on a slow guest."""
    return seconds * TIME_SCALE


def unavailable() -> str | None:
    """Why the lane cannot run here, or None when ``CHANNEL`` is a usable SocketCAN interface."""
    if SPEC.interface != "socketcan":
        return f"HIL_TEST_CAN={SPEC} is not a socketcan interface"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError) as exc:
        return f"this kernel has no SocketCAN (socket(AF_CAN) failed: {exc}); run `make test-socketcan`"
    try:
        sock.bind((CHANNEL,))
    except OSError as exc:
        return f"no SocketCAN interface {CHANNEL} ({exc}); run `make test-socketcan`"
    finally:
        sock.close()
    return None


def require_socketcan() -> None:
    """Skip where there is no SocketCAN interface; inside the guest (REQUIRED) that is a failure."""
    reason = unavailable()
    if reason is None:
        return
    if REQUIRED:
        pytest.fail(f"the socketcan lane must run here, but {reason}")
    pytest.skip(reason)


def fd_capable() -> bool:
    """CAN FD needs an interface MTU of 72 (``ip link set vcan0 mtu 72``)."""
    try:
        return Path(f"/sys/class/net/{CHANNEL}/mtu").read_text().strip() == "72"
    except OSError:
        return False


class Lines:
    """The stdout lines of a process, read by a thread, waited for with a timeout."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        self.proc = proc
        self.lines: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._stream = proc.stdout
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for raw in self._stream:
            self._queue.put(raw.decode(errors="replace").rstrip("\n"))
        self._queue.put(None)

    def expect(self, predicate: Callable[[str], bool], timeout: float, what: str) -> str:
        """The next line that matches (lines before it are kept in ``lines``)."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{what}: not seen within {timeout:.0f} s; output so far: {self.lines[-20:]}")
            try:
                line = self._queue.get(timeout=left)
            except queue.Empty:
                continue
            if line is None:
                self._queue.put(None)
                raise AssertionError(f"{what}: the process exited ({self.proc.poll()}) first; output: {self.lines}")
            self.lines.append(line)
            if predicate(line):
                return line

    def drain(self, timeout: float) -> None:
        """Wait for the end of the output (the process has been stopped)."""
        try:
            self.expect(lambda _line: False, timeout, "end of output")
        except AssertionError:
            return


@dataclass(frozen=True)
class Dumped:
    """One ``candump -L`` line: ``(1700000000.000000) vcan0 123#DEADBEEF``."""

    time: float
    frame: str  # as cansend writes it: 123#DEADBEEF, 12345678#00, 123##1AA (FD)

    @property
    def can_id(self) -> int:
        return int(self.frame.split("#", 1)[0], 16)


_DUMP_LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) (\S+)$")


class Candump:
    """can-utils' ``candump`` as an independent peer on the interface."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        self.proc = proc
        self.out = Lines(proc)

    def frames(self) -> list[Dumped]:
        found = []
        for line in self.out.lines:
            m = _DUMP_LINE.match(line)
            if m and m.group(2) == CHANNEL and int(m.group(3).split("#")[0], 16) != PROBE_ID:
                found.append(Dumped(float(m.group(1)), m.group(3)))
        return found

    def expect(self, frame: str | Callable[[str], bool], timeout: float) -> Dumped:
        wanted: Callable[[str], bool] = (lambda f: f == frame) if isinstance(frame, str) else frame
        line = self.out.expect(lambda text: bool((m := _DUMP_LINE.match(text)) and wanted(m.group(3))),
                               timeout, f"candump {frame if isinstance(frame, str) else 'frame'}")
        m = _DUMP_LINE.match(line)
        assert m is not None
        return Dumped(float(m.group(1)), m.group(3))

    def stop(self) -> list[Dumped]:
        """Stop candump (SIGINT, as a user would), read the rest of its output; all frames seen."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=limit(5))
        self.out.drain(limit(5))
        return self.frames()


def start_candump(started: list[subprocess.Popen[bytes]]) -> Candump:
    """Start ``candump -L CHANNEL`` and return once it is receiving (a probe frame has reached it)."""
    exe = shutil.which("candump")
    assert exe, "candump (can-utils) is not installed: tools/vcan-guest.sh installs it"
    proc = subprocess.Popen([exe, "-L", CHANNEL], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    started.append(proc)
    dump = Candump(proc)
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        deadline = time.monotonic() + limit(10)
        while True:
            bus.send(can.Message(arbitration_id=PROBE_ID, data=b"probe", is_extended_id=False))
            try:
                dump.out.expect(lambda line: f" {PROBE_ID:03X}#" in line, 0.2, "candump probe")
                return dump
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise


def cansend(frame: str) -> None:
    """``cansend CHANNEL FRAME``: a frame from an independent program."""
    exe = shutil.which("cansend")
    assert exe, "cansend (can-utils) is not installed: tools/vcan-guest.sh installs it"
    out = subprocess.run([exe, CHANNEL, frame], capture_output=True, timeout=limit(5))
    assert out.returncode == 0, out.stderr.decode()


def recv_matching(bus: can.BusABC, predicate: Callable[[can.Message], bool], timeout: float,
                  what: str) -> can.Message:
    """The next frame on ``bus`` that matches; others are dropped."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None and predicate(msg):
            return msg
    raise TimeoutError(f"{what}: no such frame within {timeout:.0f} s")


def recv_all(bus: can.BusABC, quiet: float, most: int = 100) -> list[can.Message]:
    """Every frame until the bus has been quiet for ``quiet`` seconds, or ``most`` frames (an echo loop
    never goes quiet)."""
    got = []
    while len(got) < most and (msg := bus.recv(timeout=quiet)) is not None:
        got.append(msg)
    return got
