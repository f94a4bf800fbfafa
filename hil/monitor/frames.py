"""The monitor's ear on the bus: a thread that drains every frame of the primary segment, counts them per
identifier (frames/s, bits for the load) and keeps the last of each, decoded with the generated DBC.

The thread reads all the time, however seldom the screen refreshes, so the monitor is never the slow
reader a relay bus holds its senders back for. When the bus goes away the thread ends and says why in
one line (:attr:`FrameWatch.gone`); a new watch attaches to a restarted bus.
"""

from __future__ import annotations

import contextlib
import os
import threading
from dataclasses import dataclass, field
from typing import Any

import can

from hil.bus.timing import frame_length
from hil.canopen.protocol import FunctionCode, NmtState, node_of
from hil.errors import HilError

RECV_TIMEOUT = 0.1  # s: how often the thread looks whether it should stop
HEARTBEAT_LENGTH = 1


@dataclass
class IdCount:
    """What the watch saw of one identifier."""

    count: int = 0
    bits: int = 0
    last: can.Message | None = None


@dataclass
class Heard:
    """A node's last heartbeat: its NMT state and when (bus time, s)."""

    state: str
    time: float


@dataclass
class FrameWatch:
    """Reads ``bus_name``'s primary segment in a thread of its own (see the module docstring)."""

    bus_name: str
    ids: dict[int, IdCount] = field(default_factory=dict)
    heard: dict[int, Heard] = field(default_factory=dict)
    gone: str | None = None  # why the bus is not read any more
    last_time: float | None = None  # bus time of the last frame
    frames: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _db: Any = None

    def start(self) -> FrameWatch:
        bus = can.Bus(interface="hil", channel=self.bus_name, client_name=f"monitor-{os.getpid()}",
                      connect_timeout=1.0)
        self._thread = threading.Thread(target=self._run, args=(bus,), name="hil-monitor-frames", daemon=True)
        self._thread.start()
        threading.Thread(target=self._load_dbc, name="hil-monitor-dbc", daemon=True).start()
        return self

    def _load_dbc(self) -> None:
        """The DBC takes a second or two to parse: decoding starts once it is there."""
        import cantools

        from hil.servo_drive.generate import dbc_text

        self._db = cantools.database.load_string(dbc_text(), "dbc")

    def _run(self, bus: can.BusABC) -> None:
        try:
            while not self._stop.is_set():
                msg = bus.recv(timeout=RECV_TIMEOUT)
                if msg is not None:
                    self._count(msg)
        except (HilError, can.CanError, OSError) as exc:
            self.gone = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        finally:
            with contextlib.suppress(Exception):
                bus.shutdown()

    def _count(self, msg: can.Message) -> None:
        with self._lock:
            entry = self.ids.setdefault(msg.arbitration_id, IdCount())
            entry.count += 1
            entry.bits += frame_length(msg).total
            entry.last = msg
            self.frames += 1
            self.last_time = float(msg.timestamp)
            node = node_of(msg.arbitration_id, FunctionCode.HEARTBEAT)
            if node is not None and len(msg.data) == HEARTBEAT_LENGTH:
                try:
                    state = NmtState(msg.data[0]).name
                except ValueError:
                    state = f"0x{msg.data[0]:02X}"
                self.heard[node] = Heard(state, float(msg.timestamp))

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def counts(self) -> dict[int, tuple[int, int]]:
        """Identifier -> (frames, bits) so far."""
        with self._lock:
            return {cob: (c.count, c.bits) for cob, c in self.ids.items()}

    def decoded(self) -> list[tuple[int, str, str]]:
        """Per identifier seen, by identifier: (id, message name, its last frame's decoded signals)."""
        with self._lock:
            last = {cob: c.last for cob, c in self.ids.items() if c.last is not None}
        out = []
        for cob in sorted(last):
            msg = last[cob]
            name, text = f"0x{cob:03X}", bytes(msg.data).hex(" ")
            if self._db is not None:
                try:
                    message = self._db.get_message_by_frame_id(cob)
                    values = message.decode(bytes(msg.data), decode_choices=True)
                    name = message.name
                    text = ", ".join(f"{k}={_short(v)}" for k, v in values.items()) or "-"
                except Exception:  # a frame the DBC does not know, or cantools cannot decode: shown raw
                    pass
            out.append((cob, name, text))
        return out

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
