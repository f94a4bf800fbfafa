"""Fixtures of the conformance suite's own tests: real ``hil bus serve``, ``hil drive``, ``hil card`` and
broken-drive processes on a fresh emulated bus, and ``hil conformance`` run as a command."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest

from hil.canopen.protocol import FunctionCode, cob_id

HERE = Path(__file__).resolve().parent
_names = itertools.count()


def wait_for(predicate: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        time.sleep(0.05)


@dataclass
class Lab:
    """One emulated bus with its processes (all reaped by the ``processes`` fixture)."""

    name: str
    processes: Any
    run_dir: Path
    tmp: Path

    @property
    def can(self) -> str:
        return f"hil:{self.name}"

    def _log(self, tag: str) -> Any:
        return open(self.run_dir / f"{self.name}.{tag}.log", "wb")  # closed by the caller (a with block)

    def wait_heartbeat(self, node: int, proc: subprocess.Popen[bytes], timeout: float = 60.0) -> None:
        """Until a heartbeat (or boot-up) of ``node`` is on the bus."""
        with can.Bus(interface="hil", channel=self.name) as bus:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                assert proc.poll() is None, f"node {node} exited with {proc.returncode}"
                msg = bus.recv(timeout=0.2)
                if msg is not None and msg.arbitration_id == cob_id(FunctionCode.HEARTBEAT, node):
                    return
        raise TimeoutError(f"no heartbeat of node {node} within {timeout} s")

    def drive(self, node: int, *options: str) -> subprocess.Popen[bytes]:
        with self._log(f"drive{node}") as log:
            proc = self.processes.hil("drive", "--axis", str(node), "--can", self.can, "--mech", "inertia",
                                      *options, stdout=log, stderr=subprocess.STDOUT)
        self.wait_heartbeat(node, proc)
        return proc

    def broken_drive(self, node: int, bug: str) -> subprocess.Popen[bytes]:
        with self._log(f"broken{node}") as log:
            proc = self.processes.python(str(HERE / "broken_drive.py"), "--can", self.can, "--node", str(node),
                                         "--bug", bug, stdout=log, stderr=subprocess.STDOUT)
        self.wait_heartbeat(node, proc)
        return proc

    def conformance(self, *args: str, timeout: float = 150.0) -> Result:
        """``hil conformance --can hil:NAME ARGS --report tmp/report.xml`` as a command."""
        report = self.tmp / f"report{next(_names)}.xml"
        out = subprocess.run([sys.executable, "-m", "hil.cli.main", "conformance", "--can", self.can, *args,
                              "--report", str(report)], capture_output=True, timeout=timeout)
        return Result(out.returncode, out.stdout.decode(errors="replace"), out.stderr.decode(errors="replace"),
                      report)


@dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str
    report: Path

    @property
    def summary(self) -> str:
        return self.report.with_suffix(".txt").read_text()

    def cases(self) -> list[dict[str, str]]:
        """The JUnit test cases: name, outcome (passed/failed/skipped) and the properties."""
        root = ET.parse(self.report).getroot()
        found = []
        for case in root.iter("testcase"):
            props = {p.get("name", ""): p.get("value", "") for p in case.iter("property")}
            outcome = ("failed" if case.find("failure") is not None or case.find("error") is not None
                       else "skipped" if case.find("skipped") is not None else "passed")
            found.append({"name": case.get("name", ""), "outcome": outcome, **props})
        return found

    def explain(self) -> str:
        return f"exit {self.returncode}\nstdout:\n{self.stdout[-6000:]}\nstderr:\n{self.stderr[-3000:]}"


@pytest.fixture
def lab(processes: Any, run_dir: Path, tmp_path: Path) -> Lab:
    """A fresh ``hil bus serve`` (paced) for one test."""
    name = f"cf{os.getpid()}x{next(_names)}"
    with open(run_dir / f"{name}.log", "wb") as log:
        server = processes.hil("bus", "serve", name, stdout=log, stderr=subprocess.STDOUT)

    def up() -> bool:
        assert server.poll() is None, f"hil bus serve {name} exited with {server.returncode}"
        try:
            can.Bus(interface="hil", channel=name, control_only=True).shutdown()
            return True
        except can.CanError:
            return False

    wait_for(up, 30.0, f"bus {name} did not come up")
    return Lab(name, processes, run_dir, tmp_path)
