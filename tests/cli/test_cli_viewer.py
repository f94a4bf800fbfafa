"""python-can's own tools when the bus stops (issue 14): ``python -m can.viewer -i hil -c NAME --bus-kwargs
on_gone=exit`` ends with one line instead of a BusGoneError traceback; the option through the python-can API."""

from __future__ import annotations

import os
import pty
import subprocess
import sys
import threading
from pathlib import Path

import can
import pytest
from support import start_bus_process, stop_process, unique_name, wait_clients

from hil.bus.client import BusArgumentError

pytestmark = pytest.mark.timeout(120)


def test_on_gone_exit_turns_a_gone_bus_into_one_line(run_dir: Path) -> None:
    name = unique_name("gone")
    server = start_bus_process(name, run_dir=run_dir)
    try:
        bus = can.Bus(interface="hil", channel=name, on_gone="exit")
        stop_process(server)
        with pytest.raises(SystemExit) as exited:
            bus.recv(timeout=10)
        assert str(exited.value.code) == f"error: hil bus {name!r} went away (connection closed)"
        with pytest.raises(SystemExit):
            bus.send(can.Message(arbitration_id=1, is_extended_id=False))
        bus.shutdown()
    finally:
        stop_process(server)


def test_on_gone_takes_only_its_two_values() -> None:
    with pytest.raises(BusArgumentError, match="on_gone must be one of raise, exit, not 'later'"):
        can.Bus(interface="hil", channel="any", on_gone="later")


def _drain(fd: int) -> None:
    try:
        while os.read(fd, 4096):
            pass
    except OSError:  # closed at the end of the test
        pass


def test_can_viewer_ends_with_one_line_when_the_bus_stops(run_dir: Path) -> None:
    # before: the viewer died with a 20-line BusGoneError traceback (and python-can's "not properly shut down")
    name = unique_name("viewer")
    server = start_bus_process(name, run_dir=run_dir)
    controller, terminal = pty.openpty()  # curses needs a terminal; stderr stays a pipe to read the line
    viewer = subprocess.Popen([sys.executable, "-m", "can.viewer", "-i", "hil", "-c", name, "--bus-kwargs",
                               "on_gone=exit"], stdin=terminal, stdout=terminal, stderr=subprocess.PIPE,
                              env={**os.environ, "TERM": "xterm", "LINES": "24", "COLUMNS": "100"})
    threading.Thread(target=_drain, args=(controller,), daemon=True).start()  # a full terminal never blocks it
    try:
        wait_clients(name, 1, timeout=60)
        stop_process(server)
        _, err = viewer.communicate(timeout=60)
        assert viewer.returncode == 1, err
        assert err.decode() == f"error: hil bus {name!r} went away (connection closed)\n"
    finally:
        stop_process(viewer)
        stop_process(server)
        os.close(controller)
        os.close(terminal)
