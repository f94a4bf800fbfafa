"""Shared test fixtures: a private run directory, and no leaked processes or files."""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from support import start_bus_process, stop_process

from hil.memory import remove
from hil.rundir import scratch_run_dir

# Every test run gets its own run directory, so buses and memories never meet a user's.
_RUN_DIR = scratch_run_dir("hil-test-")  # in memory where the machine allows (hil.rundir)
os.environ["HIL_RUN_DIR"] = str(_RUN_DIR)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    shutil.rmtree(_RUN_DIR, ignore_errors=True)


_mem_names = itertools.count()


@pytest.fixture
def mem_name() -> Iterator[str]:
    """A global memory name of this test's own, its file removed after the test however it ends."""
    name = f"t{os.getpid()}-{next(_mem_names)}"
    try:
        yield name
    finally:
        remove(name)


@pytest.fixture
def run_dir() -> Path:
    return _RUN_DIR


class Processes:
    """Start real OS processes for a test and always reap them, even when the test fails."""

    def __init__(self) -> None:
        self.started: list[subprocess.Popen[bytes]] = []

    def python(self, *args: str, **kwargs: object) -> subprocess.Popen[bytes]:
        """Run ``python ARGS`` (for example ``-m hil.cli.main bus serve x``)."""
        proc = subprocess.Popen([sys.executable, *args], **kwargs)  # type: ignore[call-overload]
        self.started.append(proc)
        return proc

    def hil(self, *args: str, **kwargs: object) -> subprocess.Popen[bytes]:
        return self.python("-m", "hil.cli.main", *args, **kwargs)

    def stop_all(self) -> None:
        for proc in self.started:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.started:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)


@pytest.fixture
def processes() -> Iterator[Processes]:
    procs = Processes()
    try:
        yield procs
    finally:
        procs.stop_all()


def _in_flight(path: Path) -> bool:
    """An atomic write's temporary file (``.NAME.PID.tmp``) of a process still running: a module's
    system writes its loop figures every second, and a snapshot may fall inside one write."""
    parts = path.name.rsplit(".", 2)
    if not (path.name.startswith(".") and len(parts) == 3 and parts[2] == "tmp" and parts[1].isdigit()):
        return False
    try:
        os.kill(int(parts[1]), 0)
    except (ProcessLookupError, PermissionError, OverflowError):
        return False
    return True


@pytest.fixture(autouse=True)
def _no_leftovers(run_dir: Path) -> Iterator[None]:
    """A test that leaves a file in the run directory fails (sockets, memories, pid files)."""
    before = set(run_dir.iterdir()) if run_dir.exists() else set()
    yield
    after = {p for p in run_dir.iterdir() if not _in_flight(p)} if run_dir.exists() else set()
    leaked = sorted(str(p.name) for p in after - before if not p.name.endswith(".log"))
    logs = {p.name: p.read_text(errors="replace")[-2000:] for p in after - before if p.name.endswith(".log")}
    for path in after - before:
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    assert not leaked, f"test left files in the run directory: {leaked} {logs}"


BusFactory = Callable[..., str]
_bus_names = itertools.count()


@pytest.fixture
def start_bus(run_dir: Path) -> Iterator[BusFactory]:
    """``start_bus(*options, name=None)``: a ``hil bus serve`` process (its log in the run
    directory); returns the bus name. Always stopped, and its socket removed, after the test."""
    started: list[subprocess.Popen[bytes]] = []

    def start(*options: str, name: str | None = None) -> str:
        name = name or f"t{os.getpid()}-{next(_bus_names)}"
        started.append(start_bus_process(name, *options, run_dir=run_dir))
        return name

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.terminate()
    for proc in started:
        stop_process(proc)


@pytest.fixture
def bus_name(start_bus: BusFactory) -> str:
    """A fresh paced bus."""
    return start_bus()
