"""Helpers of the bus tests, imported by their own module name (``conftest`` is ambiguous across directories)."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable

import can

BusFactory = Callable[..., str]


def wait_for_bus(name: str, proc: subprocess.Popen[bytes], timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"bus {name} exited with {proc.returncode}")
        try:
            can.Bus(interface="hil", channel=name, control_only=True).shutdown()
            return
        except can.CanError:
            time.sleep(0.02)
    raise TimeoutError(f"bus {name} did not come up within {timeout} s")
