"""Fixtures for bus tests: real ``hil bus serve`` processes, always stopped."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from bus_support import BusFactory, wait_for_bus

_names = itertools.count()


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
