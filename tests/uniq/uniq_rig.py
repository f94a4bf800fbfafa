"""The process rig of tests/uniq: a held lock-step bus, a UNIQ memory, the plant, amplifiers and UNIQ cards as
real processes started one role after the other (as ``hil up`` does), then the clock released."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path

import can
from support import bus_clients, start_bus_process, stop_process, unique_name, wait_for

from hil.memory import GlobalMemory

HANGING = "0,-1.5707963,0"  # rad: the arm hangs straight down (no gravity torque)


@dataclass
class Rig:
    name: str
    run_dir: Path
    mem: GlobalMemory
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def log(self, node: str) -> Path:
        return self.run_dir / f"{self.name}.{node}.log"

    def start(self, node: str, *argv: str, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        """``hil ARGV`` as node ``node`` (``env``: added to its environment); returns once it joined the bus
        (one more client)."""
        before = len(bus_clients(self.name))
        with open(self.log(node), "ab") as out:
            proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", *argv], stdout=out,
                                    stderr=subprocess.STDOUT, env={**os.environ, **(env or {})})
        self.procs.append(proc)

        def joined() -> bool:
            if proc.poll() is not None:
                raise AssertionError(f"{node} exited with {proc.returncode}: {self.log(node).read_text()[-2000:]}")
            return len(bus_clients(self.name)) > before

        wait_for(joined, 60.0, f"{node} joining bus {self.name}", interval=0.05)
        return proc

    def plant(self, axes: str, initial: str = HANGING, duration: float = 0.1) -> subprocess.Popen[bytes]:
        return self.start("plant", "plant", "--model", "uniq", "--can", f"hil:{self.name}/mech,timed=true",
                          "--axes", axes, "--initial", initial, "--duration", repr(duration))

    def amp(self, axis: int, duration: float, *extra: str,
            env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        return self.start(f"amp{axis}", "amp", "--axis", str(axis), "--can", f"hil:{self.name}",
                          "--duration", repr(duration), *extra, env=env)

    def card(self, axis: int, duration: float, *extra: str,
             env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        return self.start(f"uniq{axis}", "uniq", "--axis", str(axis), "--can", f"hil:{self.name}", "--memory",
                          self.name, "--duration", repr(duration), *extra, env=env)

    def release(self) -> None:
        with can.Bus(interface="hil", channel=self.name, control_only=True) as ctl:
            ctl.request("release")  # type: ignore[attr-defined]

    def finish(self, timeout: float = 300.0) -> dict[str, str]:
        """Wait for every node to end its --duration; their last output lines by node."""
        for proc in self.procs:
            proc.wait(timeout=timeout)
        return {p.name.split(".")[1]: p.read_text().strip().splitlines()[-1]
                for p in self.run_dir.glob(f"{self.name}.*.log")}


@contextmanager
def rig(run_dir: Path, prefix: str) -> Iterator[Rig]:
    name = unique_name(prefix)
    bus = start_bus_process(name, "--mode", "lockstep", "--hold", run_dir=run_dir)
    mem = GlobalMemory.create(name, axes=3, card_layout="uniq")
    r = Rig(name, run_dir, mem)
    try:
        yield r
    finally:
        for proc in r.procs:
            stop_process(proc)
        stop_process(bus)
        mem.close()
        mem.remove()


def counters(line: str) -> dict[str, float]:
    """``key=value`` pairs of a node's last output line."""
    out: dict[str, float] = {}
    for word in line.split():
        key, eq, value = word.partition("=")
        if eq:
            with suppress(ValueError):
                out[key] = float(value)
    return out
