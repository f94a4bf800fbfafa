"""What ``hil status`` shows: every node's process, state, faults, sample counters, overruns and bus load.

:func:`collect` reads, from any process, without disturbing the system:

* the supervisor's state file (``run_dir()/NAME.system.json``): pids, restarts, exit codes, events;
  each pid is checked for life (a zombie counts as dead), so a killed process shows at once;
* the bus server (``info``): the bus clock, frames, clients, and the bus load: with a modelled
  bit rate the server's own figure; always an estimate from the frames of the probe (their exact
  lengths with stuffing, hil.bus.timing) as a fraction of a 1 Mbit/s wire, and frames per second
  of bus time;
* the global memory: per card its state, fault bits, drive statusword, running algorithm, sample
  counter, overruns and memory heartbeat. It reads the cards twice, ``probe`` wall seconds
  apart, and marks a card **stale** when its sample counter did not move while the bus clock
  advanced by more than 3 of its heartbeat periods (or while another card's counter advanced that
  much): a card that died or hangs shows within 3 heartbeat periods even when its process is
  still there;
* per timed node (SYNC producer, drives, cards, plant) its loop figures, which it publishes once a
  second in ``run_dir()/NAME.NODE.loop.json`` (hil.loopstats): period, samples, late and missed
  samples since it started, loop time p99 and max over the last 10 s, and its real-time
  scheduling; figures older than ``LOOP_STALE`` wall seconds are marked (a lock-step clock held
  still, or a hung node).
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass, field
from typing import Any

from hil import loopstats
from hil.canopen.protocol import state_of
from hil.errors import HilError
from hil.host.processes import alive, is_hil_process, loop_path
from hil.host.teardown import bus_name_of, read_state
from hil.rundir import run_dir

STALE_PERIODS = 3
STALL_LIMIT = 2.0  # wall s a lock-step clock may wait on one running client before hil status names it
LIVE_STATES = frozenset({"starting", "running", "fault"})  # a supervisor in these states must be alive
LOOP_STALE = 3.0  # wall s: loop figures older than this are marked stale (nodes publish once a second)
NOMINAL_BITRATE = 1e6  # bit/s: the bus load is estimated as if the wire ran at 1 Mbit/s
FAULT_EVENTS = 5  # the bus's last injected faults shown among the events


@dataclass
class CardRow:
    axis: int
    state: str
    faults: list[str]
    drive: str
    algorithm: str
    samples: int
    overruns: int
    heartbeat: int  # the card's memory heartbeat, a 16-bit counter (it wraps at 65,536)
    stale: bool = False
    position: float | None = None  # joint units (rad or m), when the system file gives the axis's scale
    unit: str = ""


@dataclass
class UniqRow:
    """A seed 002 axis: its UNIQ card's sensor structure (the card's memory record) and what it says of the
    amplifier, read twice ``probe`` apart: ``seq_moved`` is how far the record's sequence number advanced."""

    axis: int
    seq: int
    seq_moved: int
    samples: int
    faults: list[str]
    pwm: int
    regenerating: bool
    bus_voltage: float  # V
    bus_current: float  # A
    temperature: float  # degC
    torque: float  # N*m, strain gauge (joint)
    stale: bool = False
    amplifier: str = "?"  # on, off (the card's AMPLIFIER_OFF bit), or dead (its process is not running)

    @property
    def moved_text(self) -> str:
        return f"+{self.seq_moved}" + (" (stale)" if self.stale else "")


@dataclass
class LoopRow:
    """One timed node's loop figures (hil.loopstats), as it last published them."""

    node: str
    period: float
    samples: int
    late: int
    missed: int
    loop_p99: float | None  # s, over the window
    loop_max: float | None  # s, over the window
    realtime: str  # its scheduling in a few words, e.g. "FIFO 50, mlock, idle 0 us" (hil.realtime)
    age: float  # wall s since it published
    modules: dict[str, int] = field(default_factory=dict)  # seed 002's VME cage: each support module's seq
    cage: dict[str, Any] = field(default_factory=dict)  # and what its MMI shows: desired/actual, gains per axis
    move: dict[str, Any] = field(default_factory=dict)  # its trajectory generator's answer to the last move request

    @property
    def stale(self) -> bool:
        return self.age > LOOP_STALE

    @classmethod
    def of(cls, node: str, data: dict[str, Any], now: float) -> LoopRow:
        window = data.get("window") or {}
        rt = data.get("realtime") or {}
        return cls(node, float(data.get("period", 0.0)), int(data.get("samples", 0)), int(data.get("late", 0)),
                   int(data.get("missed", 0)), window.get("loop_p99"), window.get("loop_max"),
                   _scheduling(rt), max(0.0, now - float(data.get("updated", now))),
                   {str(k): int(v) for k, v in (data.get("modules") or {}).items()}, dict(data.get("cage") or {}),
                   dict(data.get("move") or {}))


def _scheduling(rt: dict[str, Any]) -> str:
    """A node's real-time status in a few words: ``FIFO 50, mlock, idle 0 us``, ``other (EPERM)``,
    ``off (lock-step)``."""
    if not rt:
        return "-"
    if rt.get("disabled"):
        return f"off ({rt['disabled']})"
    text = f"FIFO {rt.get('priority')}" if rt.get("policy") == "SCHED_FIFO" else "other"
    if rt.get("memory_locked"):
        text += ", mlock"
    if rt.get("idle_latency_us") is not None:
        text += f", idle {rt['idle_latency_us']} us"
    if rt.get("failed"):
        text += " (not permitted: see its log)"
    return text


@dataclass
class NodeRow:
    name: str
    pid: int | None
    alive: bool
    state: str
    restarts: int
    exit_code: int | None
    log: str


@dataclass
class SystemStatus:
    name: str
    state: str
    time_mode: str
    bus: dict[str, Any] | None
    nodes: list[NodeRow] = field(default_factory=list)
    cards: list[CardRow] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    frames_per_s: float | None = None
    load_estimate: float | None = None  # fraction of a 1 Mbit/s wire the frames of the probe need
    computed_load: Any = None  # hil.host.traffic.WireLoad of the system file (its PDO set), None if unreadable
    problems: list[str] = field(default_factory=list)
    loops: list[LoopRow] = field(default_factory=list)  # per timed node that has published its figures
    uniq: list[UniqRow] = field(default_factory=list)  # seed 002 systems: per axis its card's sensor structure

    def node(self, name: str) -> NodeRow:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(name)

    def card(self, axis: int) -> CardRow:
        for c in self.cards:
            if c.axis == axis:
                return c
        raise KeyError(axis)


def drive_state_text(statusword: int) -> str:
    if statusword == 0:
        return "-"
    state = state_of(statusword)
    return state.name if state is not None else f"0x{statusword:04X}"


def supervisor_problem(state: dict[str, Any]) -> str | None:
    """A problem line when the state file says the system is up but its supervisor is gone."""
    pid = state.get("supervisor_pid")
    if state.get("state") not in LIVE_STATES or not pid:
        return None
    if alive(int(pid)) and is_hil_process(int(pid)):
        return None
    return (f"the supervisor (pid {pid}) is not running: nothing watches or restarts the nodes; "
            f"stop the system with: hil down {state.get('name', '')}".rstrip())


def stalled_clients(info: dict[str, Any] | None, limit: float = STALL_LIMIT) -> list[str]:
    """A problem line per bus client the lock-step clock has waited on for more than ``limit`` wall s."""
    if not info:
        return []
    return [f"the bus clock has waited {float(c.get('stalled_s', 0)):.1f} s on client {c.get('name')} "
            f"(id {c.get('id')}): it is alive but does not go on"
            for c in info.get("clients", []) if float(c.get("stalled_s", 0) or 0) > limit]


def _read_cards(mem: Any) -> list[Any]:
    from hil.memory import CardLayout

    if mem.layout is CardLayout.UNIQ:
        return [mem.card(n).sensors.read() for n in range(mem.axes)]
    return [mem.card(n).status.read() for n in range(mem.axes)]


def uniq_rows(before: list[Any], after: list[Any]) -> list[UniqRow]:
    """The seed 002 rows from two reads of every card's sensor structure; a card whose record did not
    advance between them is stale (its process died or hangs, or the clock stands still)."""
    from hil.memory import UniqFault

    rows = []
    for n, (s0, s1) in enumerate(zip(before, after, strict=True)):
        p = s1.phys
        moved = (s1.seq - s0.seq) & 0xFFFFFFFF
        rows.append(UniqRow(n + 1, int(s1.seq), moved, int(s1.sample_counter),
                            [f.name or "" for f in UniqFault if s1.fault_status & f], int(s1.pwm),
                            bool(s1.regenerating), float(p.bus_voltage), float(p.bus_current),
                            float(p.motor_temperature), float(p.strain_torque), moved == 0))
    return rows


def fault_events(info: dict[str, Any], now: float) -> list[dict[str, Any]]:
    """The bus's armed fault rules and its last injected faults, as events (``info``: the bus's info)."""
    armed = [{"wall": now, "node": "bus", "what": f"fault armed: {rule}"} for rule in info.get("faults", [])]
    return armed + [{"wall": now, "node": "bus", "what": f"fault: {line}"}
                    for line in info.get("injected", [])[-FAULT_EVENTS:]]


def collect(name: str, probe: float = 0.05, heartbeat: float | None = None) -> SystemStatus:
    """The status of system ``name`` (see the module docstring)."""
    from hil.memory import CardFault, CardState, GlobalMemory, memory_path

    state = read_state(name)
    if not state and not memory_path(name).exists():
        raise HilError(f"system {name!r} is not up (nothing in {run_dir()}); start it with: hil up")
    st = SystemStatus(name, state.get("state", "unknown"), state.get("time_mode", "?"), None,
                      events=state.get("events", [])[-10:])
    if (problem := supervisor_problem(state)) is not None:
        st.problems.append(problem)
    for n in state.get("nodes", []):
        pid = n.get("pid")
        running = bool(pid) and alive(int(pid))
        st.nodes.append(NodeRow(n["name"], pid, running, n.get("state", "?") if running else
                                ("dead" if n.get("state") == "running" else n.get("state", "?")),
                                int(n.get("restarts", 0)), n.get("exit_code"), n.get("log", "")))
        if n.get("state") == "running" and not running:
            st.problems.append(f"{n['name']} (pid {pid}) is not running")
        if running and (figures := loopstats.read(loop_path(name, n["name"]))) is not None:
            st.loops.append(LoopRow.of(n["name"], figures, time.time()))
    bus_name = bus_name_of(state, name)
    period = float(state.get("sample_period", 0.001))
    hb = heartbeat if heartbeat is not None else float(state.get("heartbeat", 0.1))

    def bus_info() -> dict[str, Any] | None:
        from hil.bus.client import control

        try:
            with control(bus_name, timeout=1.0) as bus:
                return bus.request("info")
        except (HilError, OSError):
            return None

    def listen(seconds: float) -> float | None:
        """Bus load estimated at NOMINAL_BITRATE from the frames of ``seconds`` (their bus timestamps)."""
        from hil.bus.client import HilBus
        from hil.bus.timing import frame_length

        bits, first, last = 0, None, None
        try:
            with HilBus(channel=bus_name, client_name=f"status-{os.getpid()}", connect_timeout=1.0) as bus:
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    msg = bus.recv(timeout=max(0.0, end - time.monotonic()))
                    if msg is None:
                        continue
                    bits += frame_length(msg).total
                    first = msg.timestamp if first is None else first
                    last = msg.timestamp
        except (HilError, OSError):
            return None
        if first is None or last is None or last <= first:
            return None
        return bits / NOMINAL_BITRATE / (last - first)

    mem = None
    if memory_path(state.get("memory", name)).exists():
        with contextlib.suppress(HilError, OSError):
            mem = GlobalMemory.open(state.get("memory", name), side="tool")
    try:
        info0 = bus_info()
        cards0 = _read_cards(mem) if mem is not None else []
        st.load_estimate = listen(probe) if probe > 0 and info0 is not None else None
        if state.get("source"):
            from hil.host.traffic import WARN_LOAD, load_of_source

            st.computed_load = load_of_source(str(state["source"]), name)
            if st.computed_load is not None and st.computed_load.load > WARN_LOAD:
                st.problems.append(f"CAN traffic needs {st.computed_load.summary()}: more than "
                                   f"{100 * WARN_LOAD:.0f} % of the wire")
        info1 = bus_info()
        cards1 = _read_cards(mem) if mem is not None else []
    finally:
        if mem is not None:
            mem.close()
    st.bus = info1
    if info1 is not None:
        st.events += fault_events(info1, time.time())
    bus_dt = None
    if info0 is not None and info1 is not None:
        bus_dt = (info1["now_ns"] - info0["now_ns"]) / 1e9
        if bus_dt > 0:
            st.frames_per_s = (info1["frames"] - info0["frames"]) / bus_dt
    elif info1 is None and state:
        st.problems.append(f"the bus {bus_name!r} does not answer")
    st.problems += stalled_clients(info1)
    if mem is not None and cards1 and hasattr(cards1[0], "fault_status"):  # a seed 002 system
        # no drive or C50 card on its CAN wire: hil.host.traffic counts its SYNC alone
        st.uniq = uniq_rows(cards0, cards1)
        moving = bus_dt is None or bus_dt > 0
        dead = {n.name for n in st.nodes if not n.alive}
        for urow in st.uniq:
            urow.amplifier = ("dead" if f"amp{urow.axis}" in dead else
                              "off" if "AMPLIFIER_OFF" in urow.faults else "on")
            urow.stale = urow.stale and moving
            if urow.stale:
                st.problems.append(f"UNIQ card {urow.axis}: stale (its sensor structure stuck at seq {urow.seq})")
        return st
    scales = _scales(state, name)
    moved = [c1.sample_counter - c0.sample_counter for c0, c1 in zip(cards0, cards1, strict=True)]
    limit = STALE_PERIODS * max(1, round(hb / period))
    for n, c1 in enumerate(cards1):
        faults = [f.name or "" for f in CardFault if c1.fault_bits & f]
        others = max((m for i, m in enumerate(moved) if i != n), default=0)
        stale = moved[n] == 0 and (
            (bus_dt is not None and bus_dt > STALE_PERIODS * hb) or others >= limit
            or (c1.card_state == CardState.OFF and c1.sample_counter > 0))
        row = CardRow(n + 1, CardState(c1.card_state).name, faults, drive_state_text(c1.drive_state),
                      bytes(c1.algorithm_name).rstrip(b"\0").decode("ascii", "replace") if isinstance(
                          c1.algorithm_name, bytes | bytearray) else str(c1.algorithm_name),
                      int(c1.sample_counter), int(c1.overrun_count), int(c1.heartbeat), stale)
        if (scale := scales.get(n + 1)) is not None:
            row.position, row.unit = float(scale[0].from_counts(c1.position)), scale[1]
        if stale:
            st.problems.append(f"card {n + 1}: stale (sample counter stuck at {c1.sample_counter})")
        st.cards.append(row)
    return st


def _scales(state: dict[str, Any], name: str) -> dict[int, tuple[Any, str]]:
    """Per axis its AxisScale and joint unit, from the system file the state file names ({} when unreadable)."""
    from hil.errors import ConfigError
    from hil.host.scales import axis_scale
    from hil.host.system import load_system, source_path

    if not state.get("source"):
        return {}
    try:
        system = load_system(source_path(str(state["source"])), name)
        return {ax.axis: (axis_scale(system, ax), joint_unit(system, ax.axis)) for ax in system.axes}
    except (ConfigError, OSError):
        return {}


def joint_unit(system: Any, axis: int) -> str:
    """rad, or m for a prismatic joint (the SCARA's d3)."""
    from hil.plant import registry

    if system.plant is not None:
        model = registry.create(system.plant.model, payload=system.plant.payload)
        if axis <= model.n:
            return str(model.axes[axis - 1].unit)
    return "rad"


def render(st: SystemStatus) -> Any:
    """A rich renderable of the status."""
    from rich.console import Group
    from rich.table import Table

    head = f"system {st.name}: {st.state} ({st.time_mode})"
    if st.bus is not None:
        load = st.bus.get("load")
        head += f"; bus clock {st.bus['now_ns'] / 1e9:.3f} s, {st.bus['frames']} frames"
        if st.frames_per_s is not None:
            head += f", {st.frames_per_s:.0f} frames/s of bus time"
        if load is not None:
            head += f", load {100 * load:.1f} % (modelled wire)"
        elif st.load_estimate is not None:
            head += f", load {100 * st.load_estimate:.0f} % of 1 Mbit/s (estimated from the frames)"
    if st.computed_load is not None:
        head += f"; computed CAN load {st.computed_load.summary()}"
    nodes = Table(title=head, title_justify="left")
    for col in ("node", "pid", "process", "restarts", "exit", "log"):
        nodes.add_column(col, overflow="fold")
    for n in st.nodes:
        nodes.add_row(n.name, str(n.pid or "-"), n.state if n.alive else f"[red]{n.state}[/red]", str(n.restarts),
                      "" if n.exit_code is None else str(n.exit_code), n.log.rsplit("/", 1)[-1])
    cards = Table(title="cards", title_justify="left")
    for col in ("axis", "state", "faults", "drive", "algorithm", "position", "samples", "overruns"):
        cards.add_column(col, overflow="fold")  # a long state name wraps; it is never cut
    for c in st.cards:
        state = f"[red]{c.state} (stale)[/red]" if c.stale else c.state
        position = "-" if c.position is None else f"{c.position:.4f} {c.unit}"
        cards.add_row(str(c.axis), state, ", ".join(c.faults) or "-", c.drive, c.algorithm or "-", position,
                      str(c.samples), str(c.overruns))
    parts: list[Any] = [nodes, render_uniq(st.uniq) if st.uniq else cards]
    if st.loops:
        parts.append(render_loops(st.loops))
        if any(r.modules for r in st.loops):
            parts.append(render_modules(st.loops))
    if st.events:
        ev = Table(title="recent events", title_justify="left")
        ev.add_column("time")
        ev.add_column("node")
        ev.add_column("event")
        for e in st.events:
            ev.add_row(time.strftime("%H:%M:%S", time.localtime(e["wall"])), e["node"], e["what"])
        parts.append(ev)
    return Group(*parts)


def render_uniq(rows: list[UniqRow]) -> Any:
    """The seed 002 table: per axis its UNIQ card's sensor structure and its amplifier as the card sees it."""
    from rich.table import Table

    table = Table(title="UNIQ cards (sensor structure) and amplifiers", title_justify="left")
    for col in ("axis", "seq", "moved", "samples", "faults", "amplifier", "pwm", "bus [V]", "bus [A]",
                "motor [degC]", "torque [N*m]"):
        table.add_column(col, overflow="fold")
    for r in rows:
        moved = f"[red]{r.moved_text}[/red]" if r.stale else r.moved_text
        amp = r.amplifier if r.amplifier == "on" else f"[red]{r.amplifier}[/red]"
        table.add_row(str(r.axis), str(r.seq), moved, str(r.samples), ", ".join(r.faults) or "-", amp,
                      f"{r.pwm}{' regen' if r.regenerating else ''}", f"{r.bus_voltage:.2f}", f"{r.bus_current:.3f}",
                      f"{r.temperature:.1f}", f"{r.torque:.2f}")
    return table


def render_modules(rows: list[LoopRow]) -> Any:
    """Seed 002's VME cage: each support module's sequence number (it advances every servo period it runs)."""
    from rich.table import Table

    table = Table(title="VME cage support modules (seq: runs, from each module's loop figures)", title_justify="left")
    for col in ("node", "module", "seq"):
        table.add_column(col)
    for r in rows:
        for module, seq in r.modules.items():
            table.add_row(r.node, module, str(seq) + (f"; {describe_move(r.move)}" if r.move else ""))
    cages = [r.cage for r in rows if r.cage]
    if not cages:
        return table
    from rich.console import Group

    mmi = Table(title=f"VME cage ({cages[0].get('mode', '?')} control): desired positions and gains",
                title_justify="left")
    for col in ("axis", "desired [rad]", "actual [rad]", "gain set", "Kp [N*m/rad]", "Kd [N*m s/rad]"):
        mmi.add_column(col)
    for cage in cages:
        for i, axis in enumerate(cage.get("axes", [])):
            mmi.add_row(str(axis), f"{cage['desired'][i]:.4f}", f"{cage['actual'][i]:.4f}", str(cage["gain_set"][i]),
                        f"{cage['kp'][i]:g}", f"{cage['kd'][i]:g}")
    return Group(table, mmi)


def describe_move(answer: dict[str, Any]) -> str:
    """The trajectory generator's answer to the host's last move request, in a few words."""
    from hil.memory.layout import MoveRefusal, MoveState

    try:
        state, reason = MoveState(int(answer.get("state", 0))), MoveRefusal(int(answer.get("reason", 0)))
    except ValueError:
        return "move request: unreadable answer"
    why = f" ({reason.name.lower()})" if reason else ""
    return f"move request {int(answer.get('request', 0))}: {state.name.lower()}{why}"


def _us(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds * 1e6:.0f}"


def render_loops(rows: list[LoopRow]) -> Any:
    """The loop figures table: per node its period, late/missed samples, loop time p99/max (10 s)."""
    from rich.table import Table

    table = Table(title="loops (late/missed since start; loop time over the last 10 s)", title_justify="left")
    for col in ("node", "period [ms]", "samples", "late", "missed", "loop p99 [us]", "loop max [us]", "scheduling"):
        table.add_column(col, overflow="fold")
    for r in rows:
        late = f"[red]{r.late}[/red]" if r.late else "0"
        missed = f"[red]{r.missed}[/red]" if r.missed else "0"
        name = f"{r.node} [yellow](figures {r.age:.0f} s old)[/yellow]" if r.stale else r.node
        table.add_row(name, f"{r.period * 1e3:g}", str(r.samples), late, missed, _us(r.loop_p99), _us(r.loop_max),
                      r.realtime)
    return table
