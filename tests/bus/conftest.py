"""Fixtures for bus tests: real ``hil bus serve`` processes, always stopped."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

_names = itertools.count()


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


BusFactory = Callable[..., str]


@pytest.fixture
def start_bus(run_dir: Path) -> Iterator[BusFactory]:
    """Start ``hil bus serve`` with the given options; returns the bus name."""
    started: list[subprocess.Popen[bytes]] = []

    def start(*options: str, name: str | None = None) -> str:
        name = name or f"t{os.getpid()}-{next(_names)}"
        log = open(run_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "-v", "bus", "serve", name, *options],
                                stdout=log, stderr=subprocess.STDOUT)
        log.close()
        started.append(proc)
        wait_for_bus(name, proc)
        return name

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.terminate()
    for proc in started:
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


@pytest.fixture
def bus_name(start_bus: BusFactory) -> str:
    return start_bus()
