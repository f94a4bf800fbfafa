"""What the monitor shows, read from a running system without disturbing it: one :class:`Snapshot` per
refresh, the same for the screen and for ``--json``.

* per axis, from the global memory (card status and command blocks, read as the ``tool`` side):
  setpoint, position, error (joint units, with the axis's scale from the system file), D/A volts,
  the drive's CiA 402 state from the statusword the card sees, card faults, samples and overruns;
* per node, from the supervisor's state file and the nodes' loop figures (hil.loopstats): process
  state, restarts, late and missed samples; from the bus: its NMT state and heartbeat age;
* the bus: its clock, frames/s of bus time per identifier, the load as a fraction of a 1 Mbit/s
  wire (the frames' exact lengths), and the ratio of emulated to wall time;
* the last frame of every identifier, decoded with the generated DBC.

When the system is not there (never started, stopped, restarting) the snapshot says so in one line
(:attr:`Snapshot.problem`) and the next :meth:`Monitor.sample` attaches again.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import can

from hil import loopstats
from hil.canopen.protocol import state_of
from hil.errors import ConfigError, HilError
from hil.host.processes import alive, loop_path
from hil.host.status import NOMINAL_BITRATE, joint_unit
from hil.host.teardown import bus_name_of, read_state
from hil.joint_card.converters import LSB
from hil.memory import CardFault, GlobalMemory, memory_path
from hil.monitor.frames import FrameWatch


@dataclass
class AxisRow:
    axis: int
    unit: str
    setpoint: float | None
    position: float | None
    error: float | None
    dac_volts: float
    drive_state: str  # CiA 402 state of the drive's statusword, as the card last saw it
    faults: list[str]
    samples: int
    overruns: int


@dataclass
class NodeRow:
    name: str
    process: str
    restarts: int
    late: int | None
    missed: int | None
    nmt: str | None = None  # from its heartbeat
    heartbeat_age: float | None = None  # s of bus time since its last heartbeat


@dataclass
class IdRow:
    cob_id: int
    name: str
    per_s: float  # frames per second of bus time, over the last refresh
    count: int
    decoded: str


@dataclass
class Snapshot:
    system: str
    wall: float
    problem: str | None = None  # one line when the system (or part of it) is not there
    state: str = "?"
    bus_time: float | None = None
    ratio: float | None = None  # emulated s per wall s over the last refresh
    frames_per_s: float | None = None
    load: float | None = None  # fraction of a 1 Mbit/s wire
    axes: list[AxisRow] = field(default_factory=list)
    nodes: list[NodeRow] = field(default_factory=list)
    ids: list[IdRow] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class Monitor:
    """Samples system ``name`` (see the module docstring); :meth:`close` releases the bus and memory."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.mem: GlobalMemory | None = None
        self.watch: FrameWatch | None = None
        self._scales: dict[int, tuple[Any, str]] = {}
        self._nodes_of: dict[str, int] = {}  # node name -> CANopen node id
        self._last: tuple[float, float | None, dict[int, tuple[int, int]]] | None = None  # wall, bus, counts

    # ------------------------------------------------------------------ attaching
    def _attach(self, state: dict[str, Any]) -> str | None:
        """Open what is not open yet; a one-line reason when something is not there."""
        if self.mem is None:
            memory = str(state.get("memory", self.name))
            if not memory_path(memory).exists():
                return f"system {self.name} is not running (no global memory {memory!r}): waiting for it"
            try:
                self.mem = GlobalMemory.open(memory, side="tool")
            except (HilError, OSError) as exc:
                return f"system {self.name}: memory {memory!r}: {exc}"
            self._load_scales(state)
        if self.watch is None or not self.watch.alive:
            if self.watch is not None:
                self.watch = None
                self._last = None
            try:
                self.watch = FrameWatch(bus_name_of(state, self.name)).start()
            except (HilError, OSError, can.CanError) as exc:
                return f"system {self.name}: bus {bus_name_of(state, self.name)!r} does not answer ({exc})"
        return None

    def _load_scales(self, state: dict[str, Any]) -> None:
        from hil.host.scales import axis_scale
        from hil.host.system import load_system, source_path

        self._scales, self._nodes_of = {}, {}
        if not state.get("source"):
            return
        with contextlib.suppress(ConfigError, OSError):
            system = load_system(source_path(str(state["source"])), self.name)
            self._scales = {ax.axis: (axis_scale(system, ax), joint_unit(system, ax.axis)) for ax in system.axes}
            for ax in system.axes:
                self._nodes_of[f"drive{ax.axis}"] = ax.drive_node
                if ax.card_node is not None:
                    self._nodes_of[f"card{ax.axis}"] = ax.card_node

    def _detach(self) -> None:
        if self.watch is not None:
            self.watch.stop()
            self.watch = None
        if self.mem is not None:
            self.mem.close()
            self.mem = None
        self._last = None

    def close(self) -> None:
        self._detach()

    # ------------------------------------------------------------------ sampling
    def sample(self) -> Snapshot:
        now = time.monotonic()
        snap = Snapshot(self.name, time.time())
        state = read_state(self.name)
        snap.state = str(state.get("state", "not up"))
        if not state:
            self._detach()
            snap.problem = f"system {self.name} is not running: waiting for it (hil up)"
            return snap
        if self.watch is not None and self.watch.gone is not None:
            gone = self.watch.gone
            self._detach()
            snap.problem = f"system {self.name}: the bus went away ({gone}): waiting for it"
            return snap
        problem = self._attach(state)
        if problem is not None:
            self._detach()
            snap.problem = problem
            return snap
        assert self.mem is not None and self.watch is not None
        try:
            snap.axes = self._axes(self.mem)
        except (HilError, OSError, ValueError) as exc:
            snap.problem = f"system {self.name}: memory: {exc}"
        self._bus(snap, now)
        snap.nodes = self._node_rows(state, snap.bus_time)
        return snap

    def _axes(self, mem: GlobalMemory) -> list[AxisRow]:
        rows = []
        for n in range(mem.axes):
            st = mem.card(n).status.read()
            cmd = mem.card(n).command.read()
            scale, unit = self._scales.get(n + 1, (None, "counts"))
            pos = float(scale.from_counts(st.position)) if scale is not None else float(st.position)
            sp = float(scale.from_counts(cmd.setpoint_position)) if scale is not None else float(cmd.setpoint_position)
            drive = state_of(st.drive_state) if st.drive_state else None
            rows.append(AxisRow(n + 1, unit, sp, pos, sp - pos, st.dac_code * LSB,
                                drive.name if drive is not None else (f"0x{st.drive_state:04X}" if st.drive_state
                                                                      else "-"),
                                [f.name or "" for f in CardFault if st.fault_bits & f],
                                int(st.sample_counter), int(st.overrun_count)))
        return rows

    def _bus(self, snap: Snapshot, now: float) -> None:
        assert self.watch is not None
        counts = self.watch.counts()
        bus_time = self.watch.last_time
        snap.bus_time = bus_time
        decoded = {cob: (name, text) for cob, name, text in self.watch.decoded()}
        rates: dict[int, float] = {}
        wall0, bus0, counts0 = self._last if self._last is not None else (now, None, {})
        if bus_time is not None and bus0 is not None:
            dt = bus_time - bus0
            if dt > 0:
                frames = {cob: c[0] - counts0.get(cob, (0, 0))[0] for cob, c in counts.items()}
                bits = sum(c[1] - counts0.get(cob, (0, 0))[1] for cob, c in counts.items())
                rates = {cob: f / dt for cob, f in frames.items()}
                snap.frames_per_s = sum(frames.values()) / dt
                snap.load = bits / NOMINAL_BITRATE / dt
                if now > wall0:
                    snap.ratio = dt / (now - wall0)
        self._last = (now, bus_time, counts)
        snap.ids = [IdRow(cob, decoded.get(cob, (f"0x{cob:03X}", ""))[0], rates.get(cob, 0.0), counts[cob][0],
                          decoded.get(cob, ("", ""))[1]) for cob in sorted(counts)]

    def _node_rows(self, state: dict[str, Any], bus_time: float | None) -> list[NodeRow]:
        rows = []
        heard = self.watch.heard if self.watch is not None else {}
        for n in state.get("nodes", []):
            pid = n.get("pid")
            running = bool(pid) and alive(int(pid))
            figures = loopstats.read(loop_path(self.name, n["name"])) if running else None
            row = NodeRow(str(n["name"]), str(n.get("state", "?")) if running else "dead", int(n.get("restarts", 0)),
                          None if figures is None else int(figures.get("late", 0)),
                          None if figures is None else int(figures.get("missed", 0)))
            node_id = self._nodes_of.get(row.name)
            if node_id is not None and node_id in heard:
                row.nmt = heard[node_id].state
                if bus_time is not None:
                    row.heartbeat_age = max(0.0, bus_time - heard[node_id].time)
            rows.append(row)
        return rows
