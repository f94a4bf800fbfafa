"""Fixtures of the socketcan lane (``make test-socketcan``): a real SocketCAN interface or a clear skip."""

from __future__ import annotations

import itertools
import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from socketcan_support import Candump, limit, require_socketcan, start_candump
from support import start_bus_process, stop_process

_names = itertools.count()


@pytest.fixture(autouse=True)
def _socketcan_interface() -> None:
    """Skip where there is no SocketCAN interface; inside the guest that is a failure.
    (Fixtures of a wider scope run before this one: they call require_socketcan() themselves.)"""
    require_socketcan()


@pytest.fixture
def candump(processes) -> Callable[[], Candump]:  # type: ignore[no-untyped-def]
    """Start candump on the interface (reaped by ``processes``); returns once it receives."""
    return lambda: start_candump(processes.started)


@pytest.fixture
def hil_bus(run_dir: Path) -> Iterator[Callable[[], str]]:
    """Start ``hil bus serve NAME`` (an emulated bus, a process); returns NAME once clients can join."""
    started: list[subprocess.Popen[bytes]] = []

    def start() -> str:
        name = f"sc{os.getpid()}-{next(_names)}"
        started.append(start_bus_process(name, run_dir=run_dir, timeout=limit(10)))
        return name

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.terminate()
    for proc in started:
        stop_process(proc, limit(5))
