"""``hil bus serve NAME``: the emulated CAN wire and the bus clock, as one process.

One selector loop owns every client connection. Frames from clients are stamped on the bus clock,
given their place in one global order (``seq``) and copied to every other client of the same
segment (and to the sender when it asked for its own frames). Nothing is dropped: a client that
does not read holds the others back (back-pressure) for at most ``stall_timeout`` seconds, and is
then disconnected with an overrun error.

Time (see docs/architecture.md, "Time"):

* paced: the bus clock is the wall clock since the bus started; frames go out as they come in
  (or, with a bit rate, when the emulated wire would have finished sending them).
* lock-step: the clock is emulated. Timed clients run at an instant until they send BLOCK (with
  the time they next want to wake). When every timed client is blocked, the clock jumps to the
  next event: a frame delivery or a wake-up. A frame sent at instant t is delivered at
  t + quantum (or at the end of its transmission with a bit rate), in a deterministic order.
"""

from __future__ import annotations

import contextlib
import enum
import itertools
import json
import logging
import os
import selectors
import signal
import socket
import struct
import time
from pathlib import Path
from typing import Any

from hil.bus import shm, wire
from hil.bus.control_requests import ControlRequests
from hil.bus.faults import FaultRules
from hil.bus.modes import TimeMode
from hil.bus.relay_hosting import RelayHosting, Scheduled
from hil.bus.ring import RingPort
from hil.bus.ring_hosting import Client, RingHosting
from hil.bus.shared_bus import SharedBus
from hil.bus.timing import TimingModel
from hil.bus.wire import HEADER, Kind
from hil.errors import ConfigError, ProtocolError
from hil.rundir import run_dir

log = logging.getLogger("hil.bus")

READ_CHUNK = 1 << 18
HIGH_WATER = 4 << 20  # bytes queued to one client before senders are held back
#: a client whose queue has not come back under this since it passed HIGH_WATER is still behind:
#: its stall time keeps running although the senders go on, so a steady slow reader is overrun
LOW_WATER = HIGH_WATER // 4
_LENGTH_AT = HEADER.size - 2  # the packet header's last field is the body length (u16)
DEFAULT_QUANTUM_NS = 10_000


STOP_SIGNALS = {signal.SIGTERM, signal.SIGINT}


def block_stop_signals() -> None:
    """Hold SIGTERM/SIGINT until serve_forever() can handle them, so the socket is always removed."""
    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)


class Transport(enum.Enum):
    RING = "ring"  # local clients exchange frames through shared-memory rings (hil/bus/ring.py)
    RELAY = "relay"  # every frame travels through this process (needed for the bit-timing model)


def socket_path(name: str) -> Path:
    if not name or "/" in name or name.startswith("."):
        raise ConfigError(f"bad bus name {name!r}: use letters, digits, '-' or '_'")
    return run_dir() / f"{name}.bus"


def info_path(name: str) -> Path:
    return run_dir() / f"{name}.bus.json"


class BusServer(RingHosting, RelayHosting, ControlRequests):
    def __init__(
        self,
        name: str,
        mode: str = TimeMode.PACED,
        quantum: float = DEFAULT_QUANTUM_NS / 1e9,
        bitrate: float | None = None,
        data_bitrate: float | None = None,
        tcp_port: int | None = None,
        hold: bool = False,
        stall_timeout: float = 2.0,
        transport: str | None = None,
    ) -> None:
        if mode not in tuple(TimeMode):
            raise ConfigError(f"bad time mode {mode!r}: one of {', '.join(TimeMode)}")
        if transport is None:
            transport = Transport.RELAY.value if bitrate else Transport.RING.value
        if transport not in {t.value for t in Transport}:
            raise ConfigError(f"bad transport {transport!r}: one of {', '.join(t.value for t in Transport)}")
        if transport == Transport.RING.value and bitrate:
            raise ConfigError("the bit-timing model (--bitrate) runs in the relay: use --transport relay")
        if quantum <= 0 and mode == TimeMode.LOCKSTEP:
            raise ConfigError("the lock-step quantum must be positive")
        self.name = name
        self.mode = TimeMode(mode)
        self.quantum_ns = round(quantum * 1e9)
        self.timing = TimingModel(bitrate, data_bitrate)
        self.hold = hold
        self.stall_timeout = stall_timeout
        self.path = socket_path(name)
        self.sel = selectors.DefaultSelector()
        self.clients: dict[int, Client] = {}
        self.segment_ids: dict[str, int] = {}
        self.subscribers: dict[int, list[tuple[Client, int]]] = {}
        self.ids = itertools.count(1)
        self.seq = 0
        self.epoch_ns = time.monotonic_ns()
        self.now_ns = 0  # lock-step clock
        self._read_time = 0
        self.scheduled: list[Scheduled] = []  # heap: deliveries at known times
        self.pending: list[Scheduled] = []  # with a bit rate: waiting for the wire
        self.wire_free_at = 0
        self.busy_ns = 0
        self.faults = FaultRules()
        # Kept incrementally so that the per-packet loop never scans every client:
        self.running: set[int] = set()  # lock-step: timed clients running at this instant (not blocked)
        self.dirty: dict[int, Client] = {}  # clients with output waiting to be written
        self.stalled: set[int] = set()  # clients with more than HIGH_WATER bytes queued
        self._last_stall_check = 0.0
        self._clock_seen_ns = -1  # the lock-step clock as last seen, and when it last moved (stalled_s)
        self._clock_moved_at = time.monotonic()
        self.stopping = False
        self.listeners: list[socket.socket] = []
        self.transport = transport
        self.shared: SharedBus | None = None
        self.gateway: RingPort | None = None  # ring transport: the relay clients' (TCP) window on the rings
        self._bind_unix()
        if transport == Transport.RING.value:
            self._create_shared()
        self.tcp_address: tuple[str, int] | None = None
        if tcp_port is not None:
            self._bind_tcp(tcp_port)
        self._write_info()

    # ------------------------------------------------------------------ setup
    def _bind_unix(self) -> None:
        if self.path.exists():
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                probe.connect(str(self.path))
            except OSError:
                self.path.unlink()  # stale: its server died
            else:
                raise ConfigError(f"a bus named {self.name!r} is already running ({self.path})")
            finally:
                probe.close()
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            listener.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        self._listen(listener)

    def _bind_tcp(self, port: int) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", port))  # loopback only, never another address
        self.tcp_address = listener.getsockname()
        self._listen(listener)

    def _listen(self, listener: socket.socket) -> None:
        listener.listen(64)
        listener.setblocking(False)
        self.sel.register(listener, selectors.EVENT_READ, None)
        self.listeners.append(listener)

    def _segment_id(self, seg_name: str) -> int:
        gid = self.segment_ids.get(seg_name)
        if gid is None:
            if len(self.segment_ids) >= shm.MAX_SEGMENTS:
                raise ProtocolError(f"too many segments (at most {shm.MAX_SEGMENTS})")
            gid = self.segment_ids[seg_name] = len(self.segment_ids)
            if self.shared is not None:
                with self.shared.locked():
                    self.shared.header.segment_names[gid].value = seg_name.encode()[:31]
                    self.shared.header.nsegments = len(self.segment_ids)
        return gid

    def _write_info(self) -> None:
        info = {"name": self.name, "pid": os.getpid(), "mode": self.mode, "socket": str(self.path),
                "tcp": list(self.tcp_address) if self.tcp_address else None}
        path = info_path(self.name)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(info))
        os.chmod(tmp, 0o600)
        tmp.replace(path)

    def close(self) -> None:
        for client in list(self.clients.values()):
            self._drop(client, None)
        for listener in self.listeners:
            with contextlib.suppress(KeyError, ValueError):
                self.sel.unregister(listener)
            listener.close()
        self.listeners.clear()
        self.sel.close()
        self.path.unlink(missing_ok=True)
        info_path(self.name).unlink(missing_ok=True)
        if self.shared is not None:
            self.shared.map.close()
            self.shared = None

    # ------------------------------------------------------------------ clock
    def clock_ns(self) -> int:
        if self.mode == TimeMode.LOCKSTEP:
            return int(self.shared.header.now_ns) if self.shared is not None else self.now_ns
        return time.monotonic_ns() - self.epoch_ns

    def _watch_clock(self) -> None:
        now = self.clock_ns()
        if now != self._clock_seen_ns:
            self._clock_seen_ns = now
            self._clock_moved_at = time.monotonic()

    def stalled_s(self, client: Client) -> float:
        """Wall seconds the lock-step clock has stood still while ``client`` runs (0 when it waits):
        a node that is alive but never waits holds every other node, and ``hil status`` names it."""
        if self.mode != TimeMode.LOCKSTEP or not client.timed or client.holds_clock or self.hold:
            return 0.0
        if self.shared is not None and client.slot is not None:
            if self.shared.header.hold or self.shared.slots[client.slot].blocked:
                return 0.0
        elif client.blocked:
            return 0.0
        self._watch_clock()
        return round(time.monotonic() - self._clock_moved_at, 3)

    # ------------------------------------------------------------------ main loop
    def serve_forever(self) -> None:
        # A signal only sets a flag; the wake-up socket makes select() return so the loop sees it.
        wake_r, wake_w = socket.socketpair()
        wake_r.setblocking(False)
        wake_w.setblocking(False)
        self.sel.register(wake_r, selectors.EVENT_READ, "wakeup")
        signal.set_wakeup_fd(wake_w.fileno(), warn_on_full_buffer=False)
        for sig in STOP_SIGNALS:
            signal.signal(sig, self._on_signal)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)  # see block_stop_signals()
        log.info("bus %s serving on %s (%s mode)", self.name, self.path, self.mode)
        try:
            while not self.stopping:
                self.run_once(self._select_timeout())
            log.info("bus %s: stopping", self.name)
        finally:
            signal.set_wakeup_fd(-1)
            with contextlib.suppress(KeyError, ValueError):
                self.sel.unregister(wake_r)
            wake_r.close()
            wake_w.close()
            self.close()

    def _on_signal(self, signum: int, frame: object) -> None:
        self.stopping = True

    def _select_timeout(self) -> float | None:
        if self.shared is not None:
            # the rings need nothing from this loop; relay (TCP) clients get the rings' frames polled
            return 0.001 if self.gateway is not None else 0.5
        if self.mode == TimeMode.LOCKSTEP:
            return 0.0 if self._can_advance() and self._has_work() else None
        nxt = self._next_event_ns()
        if nxt is None:
            return 0.5 if any(c.stalled_since for c in self.clients.values()) else None
        return max(0.0, (nxt - self.clock_ns()) / 1e9)

    def run_once(self, timeout: float | None) -> None:
        holding_back = bool(self.stalled)
        for key, mask in self.sel.select(0.2 if holding_back and timeout is None else timeout):
            if key.data is None:
                self._accept(key.fileobj)  # type: ignore[arg-type]
                continue
            if key.data == "wakeup":
                with contextlib.suppress(OSError):
                    key.fileobj.recv(64)  # type: ignore[union-attr]
                continue
            client: Client = key.data
            if mask & selectors.EVENT_WRITE:
                self._flush(client)
            if mask & selectors.EVENT_READ and client.cid in self.clients and not holding_back:
                self._read(client)
        if self.shared is not None:
            self._pump_gateway()
            self._repair_lock()
        elif self.mode == TimeMode.LOCKSTEP:
            while self._can_advance() and self._advance():
                pass
        else:
            self._run_paced()
        for client in list(self.dirty.values()):
            self._flush(client)
        if self.stalled or time.monotonic() - self._last_stall_check > 0.5:
            self._check_stalls()
        if self.mode == TimeMode.LOCKSTEP:
            self._watch_clock()

    # ------------------------------------------------------------------ connections
    def _accept(self, listener: socket.socket) -> None:
        try:
            sock, _ = listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        client = Client(next(self.ids), sock, tcp=sock.family != socket.AF_UNIX)
        if not client.tcp:
            with contextlib.suppress(OSError):
                client.pid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, 12))[0]
        self.clients[client.cid] = client
        self.sel.register(sock, selectors.EVENT_READ, client)

    def _drop(self, client: Client, reason: str | None) -> None:
        if client.cid not in self.clients:
            return
        if reason:
            log.warning("bus %s: client %s (%d) disconnected: %s", self.name, client.name, client.cid, reason)
            packet = wire.encode_control(Kind.ERROR, {"reason": reason})
            with contextlib.suppress(OSError):  # best effort: the client may not be reading at all
                client.sock.settimeout(0.1)
                client.sock.sendall(bytes(client.outbuf[:client.partial]) + packet)  # at a packet boundary
        del self.clients[client.cid]
        self._free_slot(client)
        self._drop_gateway_if_unused()
        self.running.discard(client.cid)
        self.dirty.pop(client.cid, None)
        self.stalled.discard(client.cid)
        for subs in self.subscribers.values():
            subs[:] = [(c, i) for c, i in subs if c is not client]
        with contextlib.suppress(KeyError, ValueError):
            self.sel.unregister(client.sock)
        client.sock.close()

    def _drop_overrun(self, client: Client) -> None:
        """An overrun client that did not read its ERROR in time: what is left of it (the end of a
        packet, then the ERROR) goes into the socket if there is room, so a late reader still learns why."""
        with contextlib.suppress(OSError):
            client.sock.settimeout(0.1)
            client.sock.sendall(bytes(client.outbuf))
        client.outbuf.clear()
        self._drop(client, None)

    def _read(self, client: Client) -> None:
        try:
            chunk = client.sock.recv(READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(client, f"read failed: {exc}")
            return
        if not chunk:
            self._drop(client, None)
            log.info("bus %s: client %s (%d) left", self.name, client.name, client.cid)
            return
        self._read_time = time.monotonic_ns() - self.epoch_ns  # one bus time for the frames of one read
        buf = client.inbuf
        buf += chunk
        offset = 0
        size = HEADER.size
        end = len(buf)
        try:
            while end - offset >= size:
                kind, flags, dlc, seg, arb, t, _seq, length = HEADER.unpack_from(buf, offset)
                if kind != wire.FRAME or length > wire.MAX_FRAME_DATA:
                    wire.check_header(kind, length, wire.MAX_CLIENT_CONTROL)
                if end - offset - size < length:
                    break
                body = bytes(buf[offset + size: offset + size + length])
                offset += size + length
                if kind == wire.FRAME:
                    self._on_frame(client, flags, dlc, seg, arb, body)
                else:
                    self._on_control(client, Kind(kind), t, body)
                    if client.cid not in self.clients:
                        return
        except ProtocolError as exc:
            self._drop(client, f"protocol error: {exc}")
            return
        except Exception as exc:  # a bug meeting odd input: that client goes, the bus stays
            log.exception("bus %s: client %s (%d): packet not handled", self.name, client.name, client.cid)
            self._drop(client, f"internal error handling its packet: {exc!r}")
            return
        del buf[:offset]

    def _send(self, client: Client, packet: bytes) -> None:
        client.outbuf += packet
        self.dirty[client.cid] = client

    def _flush(self, client: Client) -> None:
        if client.cid not in self.clients:
            return
        try:
            sent = client.sock.send(client.outbuf) if client.outbuf else 0
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._drop(client, f"write failed: {exc}")
            return
        if sent:
            self._note_sent(client, sent)
        del client.outbuf[:sent]
        if not client.outbuf:
            self.dirty.pop(client.cid, None)
            if client.overrun_at is not None:
                self._drop(client, None)
                return
        want = bool(client.outbuf)
        if want != client.want_write:
            client.want_write = want
            events = selectors.EVENT_READ | (selectors.EVENT_WRITE if want else 0)
            self.sel.modify(client.sock, events, client)
        queued = len(client.outbuf)
        if queued > HIGH_WATER and client.overrun_at is None:
            client.stalled_since = client.stalled_since or time.monotonic()
            self.stalled.add(client.cid)  # the senders wait for it
        else:
            self.stalled.discard(client.cid)
            if queued <= LOW_WATER:
                client.stalled_since = None

    @staticmethod
    def _note_sent(client: Client, sent: int) -> None:
        """Keep ``client.partial`` (the rest of a packet whose start went out) across a send of ``sent`` bytes."""
        buf = client.outbuf
        end = client.partial
        while end < sent:  # packets are queued whole, so a header is always there to read
            end += HEADER.size + int.from_bytes(buf[end + _LENGTH_AT:end + HEADER.size], "little")
        client.partial = end - sent

    def _check_stalls(self) -> None:
        now = self._last_stall_check = time.monotonic()
        for client in list(self.clients.values()):
            if client.overrun_at is not None:
                if now - client.overrun_at > max(10.0, self.stall_timeout):
                    self._drop_overrun(client)
            elif client.stalled_since is not None and now - client.stalled_since > self.stall_timeout:
                # Like a CAN controller's receive FIFO overrun: the frames still queued for this client are
                # discarded, and it is told so (after what it already has in its socket) before it is closed.
                reason = (f"receive overrun: {client.name} stopped reading for more than {self.stall_timeout:g} s; "
                          f"{len(client.outbuf)} queued bytes were discarded and the client was disconnected")
                log.warning("bus %s: client %s (%d): %s", self.name, client.name, client.cid, reason)
                del client.outbuf[client.partial:]  # the packet it is in the middle of goes out whole
                client.outbuf += wire.encode_control(Kind.ERROR, {"reason": reason})
                client.overrun_at = now
                client.stalled_since = None
                self.stalled.discard(client.cid)
                self.running.discard(client.cid)
                self.dirty[client.cid] = client
                for subs in self.subscribers.values():
                    subs[:] = [(c, i) for c, i in subs if c is not client]
                if client.timed:
                    client.timed = False

    # ------------------------------------------------------------------ control packets
    def _on_control(self, client: Client, kind: Kind, t: int, body: bytes) -> None:
        if kind == Kind.HELLO:
            self._hello(client, wire.decode_json(body))
        elif not client.ready:
            raise ProtocolError(f"{kind.name} before HELLO")
        elif kind == Kind.FILTERS:
            client.filters = _parse_filters(wire.decode_json(body))
        elif kind == Kind.BLOCK:
            if not client.timed:
                raise ProtocolError("BLOCK from a client that is not timed")
            client.blocked = True
            self.running.discard(client.cid)
            client.wake_at = None if t == wire.FOREVER else max(t, self.now_ns)
        elif kind == Kind.REQUEST:
            self._send(client, wire.encode_control(Kind.REPLY, self._request(client, wire.decode_json(body))))
        else:
            raise ProtocolError(f"a client may not send {kind.name}")

    def _hello(self, client: Client, hello: Any) -> None:
        if client.ready or not isinstance(hello, dict):
            raise ProtocolError("bad HELLO")
        segments = hello.get("segments", [""])  # [] is a control-only connection
        if not isinstance(segments, list) or not all(wire.is_text(s) for s in segments) or len(segments) > 255:
            raise ProtocolError("bad segment list in HELLO (at most 255 names, each UTF-8 text)")
        name = hello.get("name", f"client-{client.cid}")
        if not wire.is_text(name):
            raise ProtocolError("bad client name in HELLO (UTF-8 text)")
        client.name = name[:64]
        client.timed = bool(hello.get("timed", False)) and self.mode == TimeMode.LOCKSTEP
        client.receive_own = bool(hello.get("receive_own", False))
        client.holds_clock = bool(hello.get("holds_clock", False))
        client.filters = _parse_filters(hello.get("filters"))
        on_ring = self.shared is not None and not client.tcp and bool(hello.get("ring"))
        if self.shared is not None and not on_ring and client.timed:
            client.timed = False  # a relay client of a ring bus does not take part in the clock
            log.warning("bus %s: client %s joins untimed (only local clients take part in the lock-step clock)",
                        self.name, client.name)
        for local, seg_name in enumerate(segments):
            gid = self._segment_id(seg_name)
            client.segments.append(gid)
            if not on_ring:
                self.subscribers.setdefault(gid, []).append((client, local))
        if on_ring:
            client.slot = self._attach_slot(client)
        elif self.shared is not None and client.segments:
            self._ensure_gateway(client.segments)
        client.ready = True
        client.blocked = not client.timed  # a timed client runs at the current instant until its first BLOCK
        if client.timed and client.slot is None:
            self.running.add(client.cid)
        log.info("bus %s: client %s (%d) joined segments %s%s", self.name, client.name, client.cid, segments,
                 " (timed)" if client.timed else "")
        self._send(client, wire.encode_control(Kind.WELCOME, {
            "client": client.cid, "mode": self.mode, "epoch_ns": self.epoch_ns, "now_ns": self.clock_ns(),
            "quantum_ns": self.quantum_ns, "timed": client.timed, "transport": self.transport,
            **({"slot": client.slot, "segment_ids": client.segments}
               if self.shared is not None and client.slot is not None else {}),
        }, time_ns=self.clock_ns()))
        if client.slot is not None and self.shared is not None:
            # the bus file's descriptor travels with the WELCOME bytes, which go out now and first
            packet = bytes(client.outbuf)
            client.outbuf.clear()
            client.sock.setblocking(True)
            try:
                socket.send_fds(client.sock, [packet], [self.shared.map.fd])
            finally:
                client.sock.setblocking(False)


def _parse_filters(raw: Any) -> list[tuple[int, int, bool | None]] | None:
    try:
        return wire.filter_tuples(raw)
    except ValueError as exc:
        raise ProtocolError(str(exc)) from None
