"""The python-can interface ``hil``: ``can.Bus(interface="hil", channel="NAME")``.

It connects to ``hil bus serve NAME`` over its Unix-domain socket in the run directory (or over
TCP on 127.0.0.1 with ``address="127.0.0.1:PORT"``). A channel ``NAME/SEGMENT`` joins another
segment of the same bus server (same clock, separate wire); ``extra_segments`` joins several, and
then ``Message.channel`` names the segment a frame came from or goes to.

With ``timed=True`` on a lock-step bus, the client takes part in the emulated clock: ``recv``
timeouts are emulated time, ``now()`` is the emulated clock, and the bus advances only when this
client waits. The client is its own :class:`hil.bus.Timebase` (``bus.timebase``). A timed client
that keeps the clock between its own runs on purpose (the host session) says so with
``holds_clock=True``; any other timed client that runs while the clock stands still is reported by
the bus's ``info`` (``stalled_s``, shown by ``hil status``).

On the ring transport (hil/bus/ring.py) an untimed client that is not real-time watches its ring
for ``poll`` seconds (default 50 µs, ``HIL_BUS_POLL_US``) before it sleeps in ``recv``; ``poll=0``
turns that off. ``set_wake_filters`` (hil only) says which accepted frames end a wait.

The default channel is the default system's bus (:data:`hil.bus.spec.DEFAULT_SYSTEM`). With
``on_gone="exit"`` a bus that goes away ends the program with one line (``SystemExit``) instead
of a :class:`BusGoneError` traceback, for tools that do not catch it:
``python -m can.viewer -i hil -c NAME --bus-kwargs on_gone=exit``.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import logging
import os
import select
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, ParamSpec, TypeVar

import can

from hil import futex
from hil.bus import shm, wire
from hil.bus.modes import TimeMode
from hil.bus.ring import DEFAULT_POLL, OverrunError, RingPort, SendTimeoutError
from hil.bus.ring_loops import Ticks
from hil.bus.shared_bus import SharedBus
from hil.bus.spec import DEFAULT_SYSTEM
from hil.bus.wire import HEADER, Kind
from hil.errors import BusUnavailableError
from hil.rundir import run_dir

log = logging.getLogger("hil.bus.client")
P = ParamSpec("P")
R = TypeVar("R")

READ_CHUNK = 1 << 18
ON_GONE = ("raise", "exit")  # what a client does when its bus goes away: raise BusGoneError, or exit with one line


class BusNotRunningError(BusUnavailableError, can.CanInitializationError):
    """No ``hil bus serve NAME`` answers."""


class BusGoneError(BusUnavailableError, can.CanOperationError):
    """The bus process went away or disconnected this client."""


class BusArgumentError(can.CanInitializationError, ValueError):
    """A constructor argument the hil bus cannot use (python-can's initialisation error, and a ValueError)."""


def _filter_payload(
    filters: can.typechecking.CanFilters | None, most: int | None = None
) -> list[dict[str, Any]] | None:
    """The filters as a control packet carries them; None (accept all) for none or more than ``most``."""
    tuples = wire.filter_tuples(filters)
    if tuples is None or (most is not None and len(tuples) > most):
        return None
    return [{"can_id": can_id, "can_mask": can_mask, "extended": ext} for can_id, can_mask, ext in tuples]


def _check_arguments(can_filters: Any, extra_segments: Any, client_name: Any, on_gone: Any) -> None:
    """What the constructor is given, refused with BusArgumentError before anything is opened."""
    if on_gone not in ON_GONE:
        raise BusArgumentError(f"on_gone must be one of {', '.join(ON_GONE)}, not {on_gone!r}")
    try:
        wire.filter_tuples(can_filters)
    except ValueError as exc:
        raise BusArgumentError(f"can_filters: {exc}") from None
    if not isinstance(extra_segments, list | tuple) or not all(isinstance(s, str) for s in extra_segments):
        raise BusArgumentError(f"extra_segments must be segment names joined by '+', not {extra_segments!r}")
    if client_name is not None and not isinstance(client_name, str):
        raise BusArgumentError(f"client_name must be a string, not {client_name!r}")


def _split_channel(channel: str) -> tuple[str, str]:
    name, _, segment = str(channel).partition("/")
    return name, segment


def connect_socket(name: str, address: str | None = None, timeout: float = 5.0) -> socket.socket:
    """A connected socket to bus ``name`` (Unix socket in the run dir, or ``HOST:PORT`` on loopback)."""
    if address and ":" in address and not address.startswith("/"):
        host, _, port = address.rpartition(":")
        if host not in ("127.0.0.1", "localhost", "::1", "[::1]"):
            raise BusNotRunningError(f"hil bus addresses are loopback only, not {host!r}")
        family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        target: Any = (host.strip("[]").replace("localhost", "127.0.0.1"), int(port))
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    else:
        path = address or str(run_dir() / f"{name}.bus")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        target = path
    sock.settimeout(timeout)
    try:
        sock.connect(target)
    except OSError as exc:
        sock.close()
        raise BusNotRunningError(
            f"no hil bus named {name!r} is running ({target}: {exc.strerror or exc}); "
            f"start one with: hil bus serve {name}"
        ) from None
    return sock


class HilBus(can.BusABC):
    """A client of the emulated multi-process CAN bus."""

    def __init__(
        self,
        channel: Any = DEFAULT_SYSTEM,
        can_filters: can.typechecking.CanFilters | None = None,
        receive_own_messages: bool = False,
        timed: bool = False,
        extra_segments: str | list[str] | tuple[str, ...] = (),
        address: str | None = None,
        client_name: str | None = None,
        connect_timeout: float = 5.0,
        fd: bool = True,
        control_only: bool = False,
        poll: float | None = None,
        holds_clock: bool = False,
        on_gone: str = "raise",
        **kwargs: Any,
    ) -> None:
        self.bus_name, primary = _split_channel(channel)
        if isinstance(extra_segments, str):
            extra_segments = [s for s in extra_segments.split("+") if s]
        _check_arguments(can_filters, extra_segments, client_name, on_gone)
        self.segments = [] if control_only else [primary, *extra_segments]
        self.channel = str(channel)
        self.channel_info = f"hil bus {self.channel}"
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self._wlock = threading.Lock()
        self._rlock = threading.RLock()
        self._buffer = bytearray()
        self._handshake = False
        self._frames: collections.deque[tuple[int, int, int, int, int, bytes]] = collections.deque()
        self._replies: collections.deque[Any] = collections.deque()
        self._closed_reason: str | None = None
        self._tick_ns: int | None = None
        self._sock = connect_socket(self.bus_name, address, connect_timeout)
        self._segment_names = [s or self.bus_name for s in self.segments]
        self._segment_index = {name: i for i, name in enumerate(self._segment_names)}
        for i, seg in enumerate(self.segments):
            self._segment_index.setdefault(f"{self.bus_name}/{seg}", i)
        hello = {
            "name": client_name or _default_name("control" if control_only else None),
            "segments": self.segments,
            "timed": bool(timed),
            "receive_own": bool(receive_own_messages),
            # the filters come with the join, so no frame outside them reaches the ring before they are set
            # (more than a slot holds: none here, and this client filters itself once they are applied)
            "filters": _filter_payload(can_filters, most=shm.MAX_FILTERS),
            "ring": not control_only,
            "holds_clock": bool(holds_clock),
        }
        self._write(wire.encode_control(Kind.HELLO, hello))
        self._fds: list[int] = []  # a ring bus's file comes with the WELCOME
        self._handshake = True
        try:
            welcome = self._wait_for(Kind.WELCOME, connect_timeout)
        finally:
            self._handshake = False
        self.mode = TimeMode(welcome["mode"])
        self.timed: bool = bool(welcome["timed"])
        self.quantum_ns: int = int(welcome["quantum_ns"])
        self._epoch_ns: int = int(welcome["epoch_ns"])
        self._now_ns: int = int(welcome["now_ns"])
        self._sock.settimeout(None)
        self._port: RingPort | None = None
        self._filter_locally = False
        self._poll = poll
        if welcome.get("slot") is not None:
            self._open_ring(welcome)
        for unused in self._fds:
            os.close(unused)
        self._fds.clear()
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        if on_gone == "exit":  # instance attributes: the class's recv and send stay as they are for everyone else
            self.recv = _exit_when_gone(self, self.recv)  # type: ignore[method-assign]
            self.send = _exit_when_gone(self, self.send)  # type: ignore[method-assign]

    def _open_ring(self, welcome: dict[str, Any]) -> None:
        try:
            if not self._fds:
                raise OSError("the server sent no bus file")
            mapping = shm.Mapping(fd=self._fds.pop(0))
        except OSError as exc:
            self._sock.close()
            raise BusNotRunningError(f"hil bus {self.bus_name!r}: cannot map its rings: {exc}") from None
        self._mapping = mapping
        names = {int(g): self._segment_names[i] for i, g in enumerate(welcome["segment_ids"])}
        self._segment_ids = [int(g) for g in welcome["segment_ids"]]
        poll = DEFAULT_POLL if self._poll is None else float(self._poll)
        self._port = RingPort(SharedBus(mapping), int(welcome["slot"]), names, self.timed, self._check_alive, poll)

    def _check_alive(self) -> None:
        """Raise BusGoneError if the server closed our connection (or told us why it will)."""
        if self._closed_reason:
            raise BusGoneError(self._closed_reason)
        try:
            peek = self._sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError, TimeoutError):
            return
        except OSError as exc:
            self._closed_reason = f"hil bus {self.bus_name!r} went away: {exc}"
            raise BusGoneError(self._closed_reason) from None
        if peek:
            self._fill(0.0)  # a packet: an ERROR (we are being disconnected) or a late REPLY
            if self._closed_reason:
                raise BusGoneError(self._closed_reason)
            return
        self._closed_reason = f"hil bus {self.bus_name!r} went away (connection closed)"
        raise BusGoneError(self._closed_reason)

    # ------------------------------------------------------------------ the wire
    def _write(self, packet: bytes, timeout: float | None = None) -> None:
        """Send one packet whole; with ``timeout``, wait at most that long for the socket to take it
        (the server holds senders back while a reader is behind), then raise CanOperationError."""
        if self._closed_reason:
            raise BusGoneError(self._closed_reason)
        try:
            with self._wlock:
                if timeout is not None:
                    _, writable, _ = select.select([], [self._sock], [], max(0.0, timeout))
                    if not writable:
                        raise can.CanOperationError(f"not sent within {timeout:g} s: the bus holds senders back")
                self._sock.sendall(packet)
        except OSError as exc:
            self._closed_reason = f"hil bus {self.bus_name!r} went away: {exc}"
            raise BusGoneError(self._closed_reason) from None

    def _fill(self, timeout: float | None) -> bool:
        """Read what the socket has (waiting up to ``timeout``); False on timeout."""
        if self._closed_reason:
            raise BusGoneError(self._closed_reason)
        try:
            # the socket stays blocking (a send under back-pressure waits instead of failing with EAGAIN):
            # the timeout is the wait for data, not a socket option
            readable, _, _ = select.select([self._sock], [], [], None if timeout is None else max(0.0, timeout))
            if not readable:
                return False
            if self._handshake:  # the WELCOME may carry the bus file's descriptor
                chunk, fds, _, _ = socket.recv_fds(self._sock, READ_CHUNK, 2)
                self._fds.extend(fds)
            else:
                chunk = self._sock.recv(READ_CHUNK)
        except (TimeoutError, BlockingIOError):
            return False
        except OSError as exc:
            chunk = b""
            self._closed_reason = f"hil bus {self.bus_name!r} went away: {exc}"
        if not chunk:
            self._closed_reason = self._closed_reason or f"hil bus {self.bus_name!r} went away (connection closed)"
            raise BusGoneError(self._closed_reason)
        self._parse(chunk)
        return True

    def _parse(self, chunk: bytes) -> None:
        buf = self._buffer
        buf += chunk
        offset, end, size = 0, len(buf), HEADER.size
        frames = self._frames
        while end - offset >= size:
            kind, flags, dlc, seg, arb, t, _seq, length = HEADER.unpack_from(buf, offset)
            if end - offset - size < length:
                break
            body = bytes(buf[offset + size: offset + size + length])
            offset += size + length
            if kind == wire.FRAME:
                frames.append((flags, dlc, seg, arb, t, body))
            elif kind == Kind.TICK:
                self._tick_ns = t
            elif kind == Kind.ERROR:
                reason = (wire.decode_json(body) or {}).get("reason", "disconnected")
                self._closed_reason = f"hil bus {self.bus_name!r} disconnected this client: {reason}"
            else:
                self._replies.append((kind, wire.decode_json(body), t))
        del buf[:offset]

    def _wait_for(self, kind: Kind, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while True:
            for item in list(self._replies):
                if item[0] == kind:
                    self._replies.remove(item)
                    return item[1]
            left = deadline - time.monotonic()
            if left <= 0 or not self._fill(left):
                if self._closed_reason:
                    raise BusGoneError(self._closed_reason)
                raise can.CanTimeoutError(f"hil bus {self.bus_name!r} did not answer within {timeout:g} s")

    def _message(self, item: tuple[int, int, int, int, int, bytes]) -> can.Message:
        flags, dlc, seg, arb, t, body = item
        channel = self._segment_names[seg] if seg < len(self._segment_names) else self.bus_name
        return wire.decode_frame(flags, dlc, arb, t, body, channel)

    # ------------------------------------------------------------------ python-can API
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        segment = self._segment_index.get(msg.channel, 0) if msg.channel is not None else 0
        port = self._port
        if port is None:
            self._write(wire.encode_frame(msg, segment), timeout)
            return
        if self._closed_reason:
            raise BusGoneError(self._closed_reason)
        if not self._segment_ids:
            raise can.CanOperationError("a control-only connection sends no frames")
        data = bytes(msg.data) if msg.data is not None else b""
        if len(data) > wire.MAX_FRAME_DATA:
            raise ValueError(f"frame data of {len(data)} bytes: at most {wire.MAX_FRAME_DATA}")
        arb = msg.arbitration_id
        if not 0 <= arb < (1 << 29 if msg.is_extended_id else 1 << 11) and not msg.is_error_frame:
            raise ValueError(f"arbitration id 0x{arb:X} out of range")
        dlc = msg.dlc & 0xFF if msg.is_remote_frame else len(data)
        try:
            port.send(self._segment_ids[segment], arb, wire.frame_flags(msg), dlc, data, timeout)
        except SendTimeoutError as exc:
            raise can.CanOperationError(str(exc)) from None

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # Overridden: the base class re-waits on the wall clock, which is wrong for emulated time.
        port = self._port
        if port is not None and not self._filter_locally:
            ready = port.ready
            if ready:  # the common case under load: frames already pulled
                try:
                    rec = ready.popleft()
                except IndexError:  # another thread took the last one meanwhile
                    pass
                else:
                    return port.message(rec)
            elif timeout is not None and timeout <= 0 and not self._closed_reason and port.idle():
                return None  # the end of a drain, on every sample: what the receive path below would answer
        if port is not None:  # _recv_internal's ring case, one call less per wait
            with self._rlock:
                try:
                    return self._recv_ring(port, timeout)
                except OverrunError as exc:
                    raise self._overrun(exc) from None
        msg, _ = self._recv_internal(timeout)
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._port is not None:
            with self._rlock:
                try:
                    return self._recv_ring(self._port, timeout), True
                except OverrunError as exc:
                    raise self._overrun(exc) from None
        with self._rlock:
            if self._frames:
                return self._message(self._frames.popleft()), True
            if self.timed:
                return self._recv_lockstep(timeout), True
            if timeout is None:
                while not self._frames:
                    self._fill(None)
                return self._message(self._frames.popleft()), True
            deadline = time.monotonic() + max(0.0, timeout)
            while not self._frames:
                left = deadline - time.monotonic()
                if not self._fill(max(0.0, left)) and left <= 0:
                    return None, True
            return self._message(self._frames.popleft()), True

    def _overrun(self, exc: OverrunError) -> BusGoneError:
        """This client was overrun: it is disconnected (the error to raise)."""
        self._closed_reason = f"hil bus {self.bus_name!r} disconnected this client: {exc}"
        return BusGoneError(self._closed_reason)

    def _recv_ring(self, port: RingPort, timeout: float | None) -> can.Message | None:
        """The next frame on the ring transport (the receive lock held; OverrunError: see _overrun)."""
        if self._closed_reason:
            raise BusGoneError(self._closed_reason)
        local = self._filter_locally
        if self.timed:
            rec = port.take()
            while rec is not None and local and not self._matches_local(rec, port):
                rec = port.take()
            if rec is not None or (timeout is not None and timeout <= 0):
                return None if rec is None else port.message(rec)
            wake = shm.NEVER if timeout is None else port.now_ns() + max(1, round(timeout * 1e9))
            port.wait_lockstep(wake)
            rec = port.take()
            while rec is not None and local and not self._matches_local(rec, port):
                rec = port.take()
            return None if rec is None else port.message(rec)
        deadline = None if timeout is None else time.monotonic() + max(0.0, timeout)
        while True:
            rec = port.take()
            if rec is not None:
                if local and not self._matches_local(rec, port):
                    continue
                return port.message(rec)
            if deadline is not None and time.monotonic() >= deadline:
                return None
            port.wait_wall(deadline)

    def _matches_local(self, rec: tuple[Any, ...], port: RingPort) -> bool:
        return super()._matches_filters(port.message(rec))

    def _recv_lockstep(self, timeout: float | None) -> can.Message | None:
        if timeout is not None and timeout <= 0:
            return None  # every frame of this instant arrived before its TICK
        wake = wire.FOREVER if timeout is None else self._now_ns + max(1, round(timeout * 1e9))
        self._tick_ns = None
        self._write(wire.encode_control(Kind.BLOCK, time_ns=wake))
        while self._tick_ns is None:
            self._fill(None)
        self._now_ns = self._tick_ns
        return self._message(self._frames.popleft()) if self._frames else None

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        if getattr(self, "_sock", None) is None:
            return
        port = getattr(self, "_port", None)
        if port is not None:
            self._filter_locally = not port.set_filters(wire.filter_tuples(filters))
            return
        self._write(wire.encode_control(Kind.FILTERS, _filter_payload(filters)))

    def set_wake_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        """hil only: which accepted frames end a wait (None: all). The others stay queued until the
        client's next wait ends, so a frame consumed only at the next step does not wake it."""
        if self._port is not None:
            self._port.set_wake_filters(wire.filter_tuples(filters))

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        if self._port is not None and not self._closed_reason:
            with contextlib.suppress(Exception):  # frames a timed client sent at its last instant
                self._port.flush()
        if self._port is not None:  # now() keeps answering with the last bus time it held: read before
            self._now_ns = self._port.now_ns()  # leaving, which may let the clock move on at once
        super().shutdown()
        with contextlib.suppress(OSError):
            self._sock.close()
        if self._port is not None:
            self._port = None
            self._mapping.close()

    # ------------------------------------------------------------------ clock and control
    @property
    def timebase(self) -> HilBus:
        return self

    def now(self) -> float:
        """Seconds on the bus clock: emulated in lock-step mode, the bus's wall clock when paced."""
        port = self._port
        if port is not None:
            held = port.held_ns  # a timed client's clock between two waits (RingPort.now_ns, one call less)
            return (port.now_ns() if held is None else held) / 1e9
        if self.mode == TimeMode.LOCKSTEP:
            return self._now_ns / 1e9
        return (time.monotonic_ns() - self._epoch_ns) / 1e9

    def recv_until(self, deadline: float) -> can.Message | None:
        port = self._port
        held = None if port is None else port.held_ns  # as now() reads it, without its call
        now = self.now() if held is None else held / 1e9
        return self.recv(timeout=max(0.0, deadline - now))

    def sleep_until(self, deadline: float) -> bool:
        """hil only: a timed client that takes no frames waits until bus time ``deadline``, what
        ``recv_until(deadline)`` does when nothing comes, in one call (:meth:`RingPort.sleep_until`): True
        when it waited and nothing came (recv_until would have returned None). False when the general
        path must go on: frames to take (``recv_until`` returns them, it waited already), a deadline
        already reached, no ring."""
        port = self._port
        if port is None or not self.timed or self._closed_reason or self._filter_locally:
            return False
        held = port.held_ns
        now_ns = port.now_ns() if held is None else held
        timeout = deadline - now_ns / 1e9
        if not timeout > 0.0:
            return False
        with self._rlock:
            return port.sleep_until(now_ns + max(1, round(timeout * 1e9))) and port.idle()

    def loop_port(self) -> RingPort | None:
        """hil only: the ring port a node loop compiled on hil._native's C API (hil/_native_api.h) may run on:
        a timed client in lock-step time, or any client on a paced bus (the loop then waits on the wall clock),
        whose filters the rings apply, with hil._native built; else None."""
        port = self._port
        if port is None or futex.native is None or (port.lockstep and not port.timed) or self._filter_locally:
            return None
        return port

    def segment_id(self, channel: str | None) -> int | None:
        """hil only: the bus-wide id of segment ``channel`` (None: this client's first, the bus itself) on the
        ring transport; None for a segment this client did not join, and on the relay transport."""
        if self._port is None:  # the relay transport: no ring, no bus-wide segment ids
            return None
        segment = self._segment_index.get(channel) if channel is not None else 0
        return None if segment is None or segment >= len(self._segment_ids) else self._segment_ids[segment]

    def send_on_grid(self, msg: can.Message, first_ns: int, period_ns: int, count: int, until: float | None,
                     counter: int = 0, value: int = 0) -> Ticks | None:
        """hil only: a client that takes no frames (timed, in lock-step time) sends ``msg`` at ``count``
        instants first_ns + i period_ns (bus ns) up to bus time ``until``, what a loop of sleeps and
        :meth:`send` does, in one call (:meth:`RingPort.ticks`; paced, an instant that passed entirely is
        skipped). ``counter`` > 0: the frame's first byte counts 1..counter, ``value`` the last one sent.
        (frames sent, slept, value, rows) or None where the general path must go on (no ring, frames to
        take)."""
        port = self._port
        if port is None or (port.lockstep and not port.timed) or self._closed_reason or self._filter_locally:
            return None
        segment = self._segment_index.get(msg.channel, 0) if msg.channel is not None else 0
        data = bytes(msg.data) if msg.data is not None else b""
        with self._rlock:
            return port.ticks(self._segment_ids[segment], msg.arbitration_id, wire.frame_flags(msg), data, first_ns,
                              period_ns, count, until, counter, value)

    def request(self, cmd: str, timeout: float = 5.0, **arguments: Any) -> dict[str, Any]:
        """Ask the bus server something (``info``, ``inject``, ``busoff``, ``hold``, ``release``)."""
        with self._rlock:
            self._write(wire.encode_control(Kind.REQUEST, {"cmd": cmd, **arguments}))
            reply: dict[str, Any] = self._wait_for(Kind.REPLY, timeout)
        return reply

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        with contextlib.suppress(OSError):
            return [{"interface": "hil", "channel": p.name[: -len(".bus")]} for p in run_dir(False).glob("*.bus")]
        return []


def _exit_when_gone(bus: HilBus, method: Callable[P, R]) -> Callable[P, R]:
    """``method`` of ``bus``, with a :class:`BusGoneError` turned into ``SystemExit`` with its one-line message
    (the bus shut down first, so that no warning about it follows the line)."""

    @functools.wraps(method)
    def call(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return method(*args, **kwargs)
        except BusGoneError as exc:
            with contextlib.suppress(Exception):
                bus.shutdown()
            raise SystemExit(f"error: {exc}") from None

    return call


def control(name: str, address: str | None = None, timeout: float = 5.0) -> HilBus:
    """A control-only connection to bus ``name``: it joins no segment, so no frame reaches it."""
    return HilBus(channel=name, address=address, client_name=f"control-{os.getpid()}", connect_timeout=timeout,
                  control_only=True)


def _default_name(role: str | None = None) -> str:
    program = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] not in ("", "-", "-c") else "python"
    return f"{role or program}-{os.getpid()}"
