"""Helpers every test directory shares (import as ``from support import ...``; tests/ is on the path once
tests/conftest.py is loaded): one ``wait_for``, one way to start a bus and know it serves, one way to
wait for a bus's clients, and the check that a bus still carries a legitimate client's frames.

Waits poll a condition until it holds or a generous limit passes (the machine may be loaded): a test
never sleeps for a guessed time and then asserts.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import can

T = TypeVar("T")


def wait_for(condition: Callable[[], T], timeout: float = 20.0, what: str = "the condition",
             interval: float = 0.01) -> T:
    """Until ``condition()`` returns something true; returns that. AssertionError naming ``what`` after
    ``timeout`` wall seconds (a limit, never a measurement)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} did not happen within {timeout:g} s")
        time.sleep(interval)


def bus_answers(name: str) -> bool:
    """Whether ``hil bus serve NAME`` accepts a control connection now."""
    try:
        can.Bus(interface="hil", channel=name, control_only=True).shutdown()
    except can.CanError:
        return False
    return True


def wait_for_bus(name: str, proc: subprocess.Popen[bytes] | None = None, timeout: float = 30.0) -> None:
    """Until ``hil bus serve NAME`` answers; fails at once when its process ``proc`` has exited."""

    def up() -> bool:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"bus {name} exited with {proc.returncode}")
        return bus_answers(name)

    wait_for(up, timeout, f"bus {name} coming up", interval=0.02)


def start_bus_process(name: str, *options: str, run_dir: Path, timeout: float = 30.0,
                      env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    """``hil -v bus serve NAME OPTIONS`` as a process, its output in RUN_DIR/NAME.log; returns once the bus
    answers. The caller stops it (terminate, wait) and a SIGKILLed one's socket is its to remove."""
    with open(run_dir / f"{name}.log", "ab") as log:
        proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "-v", "bus", "serve", name, *options],
                                stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        wait_for_bus(name, proc, timeout)
    except BaseException:
        stop_process(proc)
        raise
    return proc


def stop_process(proc: subprocess.Popen[Any], timeout: float = 5.0) -> None:
    """SIGTERM, then SIGKILL after ``timeout``; always reaped. Safe to call on a finished process."""
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout)


def bus_clients(name: str) -> list[dict[str, Any]]:
    """The bus's clients that joined a segment (its ``info`` reply), control connections left out."""
    with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
        clients: list[dict[str, Any]] = ctl.request("info")["clients"]  # type: ignore[attr-defined]
    return [c for c in clients if c["segments"]]


def wait_clients(name: str, count: int, timeout: float = 20.0) -> None:
    """Until at least ``count`` clients joined bus NAME."""
    wait_for(lambda: len(bus_clients(name)) >= count, timeout, f"{count} clients joining bus {name}", interval=0.05)


def bus_still_serves(name: str, timeout: float = 5.0) -> None:
    """A legitimate python-can client can join bus NAME, send, and another receives the frame."""
    with can.Bus(interface="hil", channel=name) as a, can.Bus(interface="hil", channel=name) as b:
        a.send(can.Message(arbitration_id=0x2, is_extended_id=False, data=b"ok"))
        msg = b.recv(timeout=timeout)
        assert msg is not None and bytes(msg.data) == b"ok", f"bus {name} no longer carries frames"


def pid_alive(pid: int) -> bool:
    """Whether process PID exists and is not a zombie (Linux /proc)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def unique_name(prefix: str) -> str:
    """A bus or system name no other test run uses (the pid and a counter)."""
    global _counter
    _counter += 1
    return f"{prefix}{os.getpid()}x{_counter}"


_counter = 0


@contextmanager
def uniq_tool_memories(prefix: str) -> Iterator[tuple[Any, Any]]:
    """Two UNIQ-layout memories opened as tool (every record layout there, every record writable), closed
    and removed however the block ends."""
    from hil.memory import GlobalMemory, remove

    names = [unique_name(prefix) for _ in range(2)]
    mems = [GlobalMemory.create(n, axes=2, card_layout="uniq", side="tool") for n in names]
    try:
        yield mems[0], mems[1]
    finally:
        for m, n in zip(mems, names, strict=True):
            m.close()
            remove(n)
