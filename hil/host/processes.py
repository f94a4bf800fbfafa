"""The processes of a system: which nodes it has, their command lines, where their files live.

    from hil.host.processes import build_nodes, log_path
    nodes = build_nodes(load_system("scara"), with_cards=True)
    [n.name for n in nodes]      # ['bus', 'plant', 'drive1', ..., 'card1', ..., 'sync']

Each node runs ``python -m hil.cli.main SUBCOMMAND ...`` (:data:`HIL`): the same arguments a user
types after ``hil``; the entry point imports only the named subcommand's module, so a drive or the
bus does not pay for importing the firmware models and scipy. SYNC comes from a node of its own
(``hil sync``), listed after the cards; no card produces it, so a late or restarted card never
moves SYNC. Every timed node (SYNC producer, drives, cards, plant) publishes its loop figures in
``run_dir()/NAME.NODE.loop.json`` (:func:`loop_path`, hil.loopstats), which ``hil status`` shows.
The supervisor keeps the system's state in ``run_dir()/NAME.system.json`` (:func:`state_path`).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from dataclasses import dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any

from hil.bus.spec import BusSpec
from hil.host.scales import counts_per_rev, gear_ratio, monitor_scale
from hil.host.system import System
from hil.plant import registry
from hil.rundir import run_dir

HIL = [sys.executable, "-m", "hil.cli.main"]  # `hil SUBCOMMAND ...`, importing only that subcommand
RECORDER_CLIENT = "hil-bus-record"  # the client name `hil bus record` uses


class Role(Enum):
    BUS = "bus"
    RECORDER = "recorder"
    PLANT = "plant"
    DRIVE = "drive"
    CARD = "card"
    AMP = "amp"  # seed 002: a UNIQ axis's PWM amplifier and motor (hil amp)
    UNIQ = "uniq"  # seed 002: a UNIQ joint controller card (hil uniq)
    VME = "vme"  # seed 002: the VME cage's support modules (hil vme)
    SYNC = "sync"


class NodeState(Enum):
    NEW = "new"  # not started yet
    RUNNING = "running"
    EXITED = "exited"  # exited while the system was up, not restarted
    FAILED = "failed"  # exited and not restarted: it already was max_restarts times
    STOPPING = "stopping"  # being stopped on purpose (not a crash: the supervision leaves it alone)
    STOPPED = "stopped"  # stopped with the system, or on purpose


# they hold no state a restart loses (an amplifier's restart is a power cycle: its winding cools to ambient)
RESTARTABLE = frozenset({Role.DRIVE, Role.CARD, Role.AMP, Role.UNIQ, Role.VME, Role.SYNC})
# they publish loop figures
TIMED = frozenset({Role.PLANT, Role.DRIVE, Role.CARD, Role.AMP, Role.UNIQ, Role.VME, Role.SYNC})


@dataclass
class Node:
    """One process of the system."""

    role: Role
    axis: int | None
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    exit_code: int | None = None
    state: NodeState = NodeState.NEW
    started_at: float = 0.0
    label: str | None = None  # a node of a role that is neither per axis nor single: vme-io, vme-observer, ...

    @property
    def name(self) -> str:
        if self.label is not None:
            return f"{self.role.value}-{self.label}"
        return self.role.value if self.axis is None else f"{self.role.value}{self.axis}"

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def restartable(self) -> bool:
        return self.role in RESTARTABLE

    @property
    def timed(self) -> bool:
        """A node with a sample loop, which publishes its loop figures (hil.loopstats)."""
        return self.role in TIMED

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "role": self.role.value, "axis": self.axis, "pid": self.pid,
                "state": self.state.value, "restarts": self.restarts, "exit_code": self.exit_code,
                "log": str(self.log_path), "started_at": self.started_at}


@dataclass
class Event:
    wall: float
    node: str
    what: str

    def as_dict(self) -> dict[str, Any]:
        return {"wall": self.wall, "node": self.node, "what": self.what}


# ---------------------------------------------------------------------------------------------- files


def state_path(name: str) -> Path:
    """The supervisor's state file of system ``name``."""
    return run_dir() / f"{name}.system.json"


def log_path(name: str, role: str) -> Path:
    return run_dir() / f"{name}.{role}.log"


def loop_path(name: str, node: str) -> Path:
    """Where node ``node`` of system ``name`` publishes its loop figures (hil.loopstats)."""
    return run_dir() / f"{name}.{node}.loop.json"


def bus_files(bus_name: str) -> list[Path]:
    """The files an emulated bus server keeps in the run directory."""
    return [run_dir() / f"{bus_name}.bus", run_dir() / f"{bus_name}.bus.json"]


# ---------------------------------------------------------------------------------------------- pids


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie is not running)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        try:
            os.kill(pid, 0)
        except (ProcessLookupError, PermissionError):
            return False
        return True


def is_hil_process(pid: int) -> bool:
    """Whether ``pid`` is a hil process (its command line names hil): never signal another program."""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return b"hil" in cmd


def tail(path: Path, lines: int = 15) -> str:
    """The last lines of a log file (empty when it cannot be read)."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


# ---------------------------------------------------------------------------------------------- nodes


def card_available() -> bool:
    """Whether the card process (hil card) is installed."""
    return importlib.util.find_spec("hil.cli.card") is not None


def _timed(spec: BusSpec) -> BusSpec:
    """``spec`` as a timed client's (it takes part in a lock-step clock), unless it says otherwise."""
    return spec if "timed" in spec.options else replace(spec, options={**spec.options, "timed": True})


def build_nodes(system: System, with_cards: bool, record: Path | None = None) -> list[Node]:
    """The nodes of ``system`` in start order: bus, recorder (``record``: its log file), plant, drives,
    cards, SYNC producer; in a seed 002 system (``layout = "uniq"``) amplifiers and UNIQ cards take the
    drives' and the cards' places (:func:`uniq_nodes`)."""
    s = system
    period = repr(s.sample_period)
    nodes: list[Node] = []

    def add(role: Role, axis: int | None, argv: list[str], label: str | None = None) -> None:
        node = Node(role, axis, [*HIL, *argv], Path(), label=label)
        node.log_path = log_path(s.name, node.name)
        if node.timed:
            node.argv += ["--loop-stats", str(loop_path(s.name, node.name))]
        nodes.append(node)

    if s.bus.emulated:
        argv = ["bus", "serve", s.bus.name, "--mode", s.time_mode.value, "--quantum", repr(s.bus.quantum)]
        if s.bus.bitrate:
            argv += ["--bitrate", repr(s.bus.bitrate)]
        if s.bus.transport:
            argv += ["--transport", s.bus.transport]
        if s.lockstep:
            argv.append("--hold")
        add(Role.BUS, None, argv)
        if record is not None:  # before every node: it sees their first frames in every run
            nodes.append(recorder_node(s, record))
        if s.plant is not None:
            mech = _timed(s.bus.mech) if s.lockstep else s.bus.mech
            argv = ["plant", "--model", s.plant.model, "--can", str(mech), "--period", period]
            if s.plant.payload is not None:
                argv += ["--payload", repr(s.plant.payload)]
            if s.plant.initial is not None:
                argv += ["--initial", ",".join(repr(q) for q in s.plant.initial)]
            if not s.plant.friction:
                argv.append("--no-friction")
            joints = registry.create(s.plant.model, payload=s.plant.payload).n
            if len(s.axes) < joints:  # the joints without a drive are braked where they start
                argv += ["--axes", ",".join(str(a.axis) for a in s.axes)]
            if s.plant.rotor_inertia is not None:
                argv += ["--rotor-inertia", ",".join(repr(j) for j in s.plant.rotor_inertia)]
            add(Role.PLANT, None, argv)
    can = str(_timed(s.bus.spec) if s.lockstep else s.bus.spec)
    if s.is_uniq:
        for role, axis, argv, label in uniq_nodes(s, with_cards):
            add(role, axis, argv, label)
    elif s.bus.emulated:
        for ax in s.axes:
            argv = ["drive", "--axis", str(ax.axis), "--node-id", str(ax.drive_node), "--can", can,
                    "--param", f"cycle_period={round(s.sample_period * 1e6)}"]
            for p in ax.drive_params():
                argv += ["--param", p]
            add(Role.DRIVE, ax.axis, argv)
    if with_cards and not s.is_uniq:
        for ax in s.axes:
            argv = ["card", "--axis", str(ax.axis), "--can", can, "--memory", s.memory,
                    "--drive-node", str(ax.drive_node), "--period", period,
                    "--gear-ratio", repr(gear_ratio(s, ax)), "--counts-per-rev", str(counts_per_rev(ax)),
                    "--monitor-scale", repr(monitor_scale(ax))]
            if ax.card_node:
                argv += ["--node-id", str(ax.card_node), "--heartbeat", repr(s.heartbeat)]
            add(Role.CARD, ax.axis, argv)
    # SYNC from its own timer (after the cards: the drives then get commands from the first SYNC on)
    add(Role.SYNC, None, ["sync", "--can", can, "--period", period])
    return nodes


def uniq_nodes(system: System, with_cards: bool) -> list[tuple[Role, int | None, list[str], str | None]]:
    """A seed 002 system's axis nodes, amplifiers first (each waits for the plant's first shaft state),
    then the UNIQ cards (each wakes on its amplifier's frames), then the VME cage's support modules if the
    system has a cage (``[vme]``), each its own process (``vme-io``, ...; hil.vme.split):
    ``(role, axis, argv, label)``."""
    s = system
    can = f"hil:{s.bus.name}"  # both take their segments of it: NAME/amp, and NAME/mech for the amplifier
    out: list[tuple[Role, int | None, list[str], str | None]] = []
    for ax in s.axes:
        assert ax.uniq is not None
        argv = ["amp", "--axis", str(ax.axis), "--can", can, "--mech-period", repr(s.sample_period)]
        for p in ax.uniq.amp_params():
            argv += ["--param", p]
        out.append((Role.AMP, ax.axis, argv, None))
    if with_cards:
        for ax in s.axes:
            assert ax.uniq is not None
            argv = ["uniq", "--axis", str(ax.axis), "--can", can, "--memory", s.memory, "--routine", ax.uniq.routine]
            for p in ax.uniq.card_params():
                argv += ["--param", p]
            out.append((Role.UNIQ, ax.axis, argv, None))
        if s.vme is not None:  # after the cards: it reads their sensor structures
            argv = ["vme", "--can", can, "--memory", s.memory, "--axes", ",".join(str(a.axis) for a in s.axes),
                    *s.vme.argv()]
            if s.plant is not None and s.plant.initial:
                argv += ["--start", ",".join(repr(float(q)) for q in s.plant.initial)]
            if s.plant is not None and s.plant.payload is not None:
                argv += ["--payload", repr(float(s.plant.payload))]
            from hil.vme.split import ModuleKind

            for kind in ModuleKind:  # in the order they run in a period (none waits for another to start)
                out.append((Role.VME, None, [*argv, "--module", kind.value], kind.value))
    return out


def recorder_node(system: System, path: Path) -> Node:
    """``hil bus record`` of the system's bus into ``path`` (a node of its own, not supervised)."""
    argv = [*HIL, "bus", "record", system.bus.name, str(path.resolve())]
    return Node(Role.RECORDER, None, argv, log_path(system.name, "recorder"))
