"""``hil monitor``'s screen: a textual app over :class:`hil.monitor.model.Monitor` snapshots.

One line on top (the system, its bus clock, emulated/wall ratio, frames/s, load; or, when the system
is not there, why, in one line), then the axes (setpoint, position, error, D/A, CiA 402 state,
faults, samples, overruns), a small live plot of one axis's error (keys 1-8 choose it), the nodes
(process, restarts, late and missed samples, NMT state, heartbeat age) and every identifier on the
bus (frames/s, its last frame decoded with the generated DBC). ``q`` quits.
"""

from __future__ import annotations

import collections
from typing import Any, ClassVar

from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.widgets import DataTable, Footer, Sparkline, Static

from hil.monitor.model import Monitor, Snapshot

PLOT_POINTS = 120  # refreshes of the plotted signal kept


def headline(snap: Snapshot) -> str:
    """The top line: the system's figures, or the one line that says why there are none."""
    if snap.problem is not None:
        return snap.problem
    parts = [f"system {snap.system}: {snap.state}"]
    if snap.bus_time is not None:
        parts.append(f"bus clock {snap.bus_time:.3f} s")
    if snap.ratio is not None:
        parts.append(f"{snap.ratio:.2f} x real time")
    if snap.frames_per_s is not None:
        parts.append(f"{snap.frames_per_s:.0f} frames/s")
    if snap.load is not None:
        parts.append(f"load {100 * snap.load:.1f} % of 1 Mbit/s")
    return "; ".join(parts)


def _num(value: float | None, unit: str = "") -> str:
    return "-" if value is None else f"{value:+.4f}{' ' + unit if unit else ''}"


class MonitorApp(App[None]):
    """The live monitor of one system."""

    TITLE = "hil monitor"
    CSS = """
    #head { height: auto; padding: 0 1; }
    DataTable { height: auto; max-height: 14; }
    #plot { height: 4; margin: 0 1; }
    """
    BINDINGS: ClassVar[list[Any]] = [Binding("q", "quit", "quit"),
                                     *(Binding(str(n), f"plot({n})", show=False) for n in range(1, 9))]

    def __init__(self, monitor: Monitor, interval: float = 0.5) -> None:
        super().__init__()
        self.monitor = monitor
        self.interval = interval
        self.snapshot: Snapshot | None = None
        self.plotted = 1
        self.trace: collections.deque[float] = collections.deque(maxlen=PLOT_POINTS)

    def compose(self) -> ComposeResult:
        yield Static("starting ...", id="head")
        yield DataTable(id="axes", cursor_type="none")
        yield Static("", id="plot-title")
        yield Sparkline([], id="plot")
        yield DataTable(id="nodes", cursor_type="none")
        yield DataTable(id="ids", cursor_type="none")
        yield Footer()

    def on_mount(self) -> None:
        self.query_one("#axes", DataTable).add_columns("axis", "setpoint", "position", "error", "D/A", "drive (402)",
                                                        "faults", "samples", "overruns")
        self.query_one("#nodes", DataTable).add_columns("node", "process", "restarts", "late", "missed", "NMT",
                                                         "heartbeat age")
        self.query_one("#ids", DataTable).add_columns("id", "message", "frames/s", "frames", "last frame")
        self.refresh_snapshot()
        self.set_interval(self.interval, self.refresh_snapshot)

    def action_plot(self, axis: int) -> None:
        self.plotted = axis
        self.trace.clear()

    def refresh_snapshot(self) -> None:
        snap = self.monitor.sample()
        self.snapshot = snap
        self.query_one("#head", Static).update(headline(snap))
        axes = self.query_one("#axes", DataTable)
        axes.clear()
        for a in snap.axes:
            axes.add_row(str(a.axis), _num(a.setpoint, a.unit), _num(a.position, a.unit), _num(a.error, a.unit),
                         f"{a.dac_volts:+.3f} V", a.drive_state, ", ".join(a.faults) or "-", str(a.samples),
                         str(a.overruns))
            if a.axis == self.plotted and a.error is not None:
                self.trace.append(a.error)
        self.query_one("#plot-title", Static).update(f" error of axis {self.plotted} (keys 1-8 choose the axis)")
        self.query_one("#plot", Sparkline).data = list(self.trace)
        nodes = self.query_one("#nodes", DataTable)
        nodes.clear()
        for n in snap.nodes:
            nodes.add_row(n.name, n.process, str(n.restarts), "-" if n.late is None else str(n.late),
                          "-" if n.missed is None else str(n.missed), n.nmt or "-",
                          "-" if n.heartbeat_age is None else f"{n.heartbeat_age:.3f} s")
        ids = self.query_one("#ids", DataTable)
        ids.clear()
        for i in snap.ids:
            ids.add_row(f"0x{i.cob_id:03X}", i.name, f"{i.per_s:.0f}", str(i.count), i.decoded)

    def on_unmount(self) -> None:
        self.monitor.close()
