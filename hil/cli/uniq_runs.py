"""One seed 002 experiment as processes, for ``hil demo uniq`` and tests/vme: a held lock-step bus, a UNIQ
global memory, the plant, an amplifier and a UNIQ card per driven axis and the VME cage's support modules
(``hil vme --module KIND``, one process each), started one role after the other as ``hil up`` does, then
the clock released; every process runs its ``--duration`` of bus time and is stopped (and the bus and
memory removed) before it returns.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Sequence
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hil.errors import ConfigError

JOIN_TIMEOUT = 60.0  # wall s for a process to join the bus (a loaded 2-core machine)


@dataclass
class Experiment:
    """What to run: ``axes`` driven (1-based), the plant's start pose, each card's routine, the cage's
    arguments (``hil vme`` options after --axes/--log), the bus time to run."""

    name: str
    axes: tuple[int, ...]
    start: tuple[float, float, float]
    vme: list[str] | None  #: None: no cage; the dual-port words of ``dpram`` stay as written
    duration: float
    routine: str = "seed"
    card_params: list[str] = field(default_factory=list)  #: --param of both the amplifiers and the cards
    dpram: dict[int, dict[str, Any]] = field(default_factory=dict)  #: axis -> dual-port words before the start
    listen_amp: bool = False  #: keep every frame of the NAME/amp segment (the cards' readings and commands)
    split: bool = True  #: the support modules as processes of their own (hil vme --module), else one process
    #: the request record's words (hil.vme.request.MoveRequest.words), written before the clock is released: a
    #: move the host requests at bus time 0 (the trajectory module takes it at its first period; split only)
    request: dict[str, Any] | None = None


@dataclass
class Result:
    mat: Path | None
    lines: dict[str, str]
    amp_frames: list[can.Message]


def _clients(name: str) -> int:
    with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
        info: dict[str, Any] = ctl.request("info")  # type: ignore[attr-defined]
    return sum(1 for c in info["clients"] if c["segments"])


def _bus_answers(name: str) -> bool:
    try:
        _clients(name)
    except (can.CanError, OSError):
        return False
    return True


def _wait(cond: Any, timeout: float, what: str, procs: Sequence[subprocess.Popen[bytes]] = ()) -> None:
    end = time.monotonic() + timeout
    while not cond():
        for p in procs:
            if p.poll() is not None:
                raise ConfigError(f"{what}: a process exited with {p.returncode}")
        if time.monotonic() > end:
            raise ConfigError(f"{what}: not within {timeout:g} s")
        time.sleep(0.05)


def run(exp: Experiment, out_dir: Path) -> Result:
    """Run ``exp``: the data logger's MATLAB file, every node's last output line, the amp segment's frames."""
    from hil.memory import GlobalMemory

    out_dir.mkdir(parents=True, exist_ok=True)
    name = f"{exp.name}-{os.getpid()}"
    mat = out_dir / f"{exp.name}.mat"
    procs: list[subprocess.Popen[bytes]] = []
    logs: dict[str, Path] = {}
    dur = repr(exp.duration)

    def start(node: str, *argv: str, join: bool = True) -> None:
        before = _clients(name) if join else 0
        logs[node] = out_dir / f"{exp.name}.{node}.log"
        with open(logs[node], "wb") as f:
            proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", *argv], stdout=f, stderr=subprocess.STDOUT)
        procs.append(proc)
        if join:
            _wait(lambda: _clients(name) > before, JOIN_TIMEOUT, f"{node} joining bus {name}", [proc])

    mem = None
    listener: can.BusABC | None = None
    frames: list[can.Message] = []
    try:
        start("bus", "bus", "serve", name, "--mode", "lockstep", "--hold", "--quantum", "1e-5", join=False)
        _wait(lambda: _bus_answers(name), JOIN_TIMEOUT, f"bus {name}", procs)
        mem = GlobalMemory.create(name, axes=3, card_layout="uniq")
        axes = ",".join(str(a) for a in exp.axes)
        start("plant", "plant", "--model", "uniq", "--can", f"hil:{name}/mech,timed=true", "--axes", axes,
              "--initial", ",".join(repr(q) for q in exp.start), "--duration", dur)
        for a, words in exp.dpram.items():
            mem.card(a - 1).dpram.write(**words)
        extra = [x for p in exp.card_params for x in ("--param", p)]
        for a in exp.axes:
            start(f"amp{a}", "amp", "--axis", str(a), "--can", f"hil:{name}", "--duration", dur, *extra)
        for a in exp.axes:
            start(f"uniq{a}", "uniq", "--axis", str(a), "--can", f"hil:{name}", "--memory", name, "--routine",
                  exp.routine, "--duration", dur, *extra)
        if exp.vme is not None:
            from hil.vme.split import ModuleKind

            cage = ["--can", f"hil:{name}", "--memory", name, "--axes", axes, "--start",
                    ",".join(repr(q) for q in exp.start), "--log", str(mat), "--duration", dur, *exp.vme]
            for module in [k.value for k in ModuleKind] if exp.split else ["all"]:
                start("vme" if module == "all" else f"vme-{module}", "vme", "--module", module, *cage)
        if exp.request is not None:  # before the clock runs: the trajectory module takes it at its first instant
            from hil.memory import layout as L
            from hil.vme.request import record_view

            record_view(mem, L.VME_REQUEST_RECORD, L.VME_REQUEST).overwrite(**exp.request)
        if exp.listen_amp:
            listener = can.Bus(interface="hil", channel=f"{name}/amp")
        with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
            ctl.request("release")  # type: ignore[attr-defined]
        for p in procs[1:]:
            while p.poll() is None:
                if listener is not None and (msg := listener.recv(timeout=0.05)) is not None:
                    frames.append(msg)
                elif listener is None:
                    p.wait(timeout=max(600.0, 200 * exp.duration))
        if listener is not None:
            while (msg := listener.recv(timeout=0.5)) is not None:
                frames.append(msg)
        lines = {node: (path.read_text().strip().splitlines() or [""])[-1] for node, path in logs.items()}
        # a node that failed (a traceback) leaves a run whose figures mean nothing: say so, write nothing
        if failed := [f"{node} exited with {p.returncode} ({lines[node]})" for node, p in zip(logs, procs, strict=True)
                      if p.returncode not in (None, 0)]:
            raise ConfigError(f"{exp.name}: " + "; ".join(failed))
        if exp.vme is not None and not mat.exists():
            said = lines.get("vme", lines.get("vme-logger"))
            raise ConfigError(f"{exp.name}: the data logger wrote no file ({said})")
        return Result(mat if exp.vme is not None else None, lines, frames)
    finally:
        if listener is not None:
            listener.shutdown()
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        if mem is not None:
            mem.close()
            with suppress(OSError):
                mem.remove()
