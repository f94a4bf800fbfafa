"""The tester's side of the bus: every frame recorded with its timestamp, raw requests, a cyclic master.

The suite sees a node only as a tester with a real device would: frames on the bus. :class:`Tester`
opens one python-can bus (``receive_own_messages=True``, so its own SYNC frames come back stamped
by the same clock as the node's answers: the bus's clock on ``hil:NAME``, the kernel's on
``socketcan:...``), records everything a reader thread receives, and waits for frames with
timeouts. :class:`CyclicMaster` plays the joint card: every period the RPDOs, then SYNC.

Wait limits (how long to wait for an answer at all) and timing tolerances scale with the
environment variable ``HIL_TIME_SCALE`` (default 1; the socketcan guest lane sets it, its Python
runs 13-25 times slower). Functional checks never relax.
"""

from __future__ import annotations

import contextlib
import os
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import can

from hil.bus.spec import BusSpec, open_bus, parse_bus_spec
from hil.canopen.protocol import (
    EMCY_BASE,
    RPDO_BASES,
    SDO_EXPEDITED,
    SDO_EXPEDITED_MAX,
    SDO_LAST_SEGMENT,
    SDO_SEGMENT_DATA,
    SDO_SIZE_INDICATED,
    SDO_TOGGLE,
    TPDO_BASES,
    ClientCommand,
    FunctionCode,
    ServerCommand,
    sdo_expedited_size,
    sdo_initiate,
    sdo_segment,
    sdo_specifier,
)

# the names the checks use, from the protocol's declaration
NMT_ID = int(FunctionCode.NMT)
SYNC_ID = int(FunctionCode.SYNC)
SDO_TX_BASE = int(FunctionCode.SDO_TX)  # server -> client
SDO_RX_BASE = int(FunctionCode.SDO_RX)  # client -> server
HEARTBEAT_BASE = int(FunctionCode.HEARTBEAT)
SDO_FRAME = struct.Struct("<BHB4s")  # command, index, subindex, data
ABORT_FRAME = struct.Struct("<BHBI")  # command, index, subindex, abort code
MAX_UPLOAD = 1 << 16  # bytes: a segmented upload longer than this has no end

__all__ = ["EMCY_BASE", "HEARTBEAT_BASE", "NMT_ID", "RPDO_BASES", "SDO_RX_BASE", "SDO_TX_BASE", "SYNC_ID",
           "TPDO_BASES", "Abort", "CheckTimeout", "CyclicMaster", "SdoAborted", "Tester", "abort_of", "frame_text",
           "limit", "time_scale", "tolerance"]

Predicate = Callable[[can.Message], bool]


def time_scale() -> float:
    """``HIL_TIME_SCALE`` (>= 1): how much slower than a normal host this machine runs."""
    try:
        return max(1.0, float(os.environ.get("HIL_TIME_SCALE", "1") or "1"))
    except ValueError:
        return 1.0


def limit(seconds: float) -> float:
    """A wait limit: how long to wait for something that must come."""
    return seconds * time_scale()


def tolerance(seconds: float) -> float:
    """A timing tolerance (never a functional one)."""
    return seconds * time_scale()


class CheckTimeout(AssertionError):
    """A frame the check waited for did not come in time."""


class SdoAborted(AssertionError):
    """The node answered an SDO request with an abort."""

    def __init__(self, index: int, subindex: int, code: int) -> None:
        self.index, self.subindex, self.code = index, subindex, code
        super().__init__(f"SDO 0x{index:04X}:{subindex:02X} aborted with 0x{code:08X}")


def frame_text(msg: can.Message) -> str:
    """``181#2102FF00000000`` (cansend notation) for messages."""
    return f"{msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}"


@dataclass(frozen=True)
class Abort:
    index: int
    subindex: int
    code: int


class Tester:
    """One bus connection of the test suite; see the module docstring."""

    __test__ = False  # not a pytest test class (the checks import it)

    def __init__(self, spec: str | BusSpec) -> None:
        self.spec = parse_bus_spec(spec)
        self.bus = open_bus(self.spec, receive_own_messages=True)
        self.log: list[can.Message] = []
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, name="conformance-reader", daemon=True)
        self._reader.start()

    # --- life cycle ------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the reader and close the bus (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._reader.join(timeout=limit(2))
        self.bus.shutdown()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except (can.CanError, OSError, ValueError):
                if self._stop.is_set():
                    return
                time.sleep(0.01)
                continue
            if msg is None or msg.is_error_frame:
                continue
            with self._cond:
                self.log.append(msg)
                self._cond.notify_all()

    # --- frames ----------------------------------------------------------------------------------
    def send(self, cob_id: int, data: bytes | list[int] = b"") -> None:
        with self._send_lock:
            self.bus.send(can.Message(arbitration_id=cob_id, data=bytes(data), is_extended_id=False))

    def send_remote(self, cob_id: int, dlc: int) -> None:
        """A remote frame (RTR), e.g. a node guarding request."""
        with self._send_lock:
            self.bus.send(can.Message(arbitration_id=cob_id, is_remote_frame=True, dlc=dlc, is_extended_id=False))

    def mark(self) -> int:
        """A position in the log: frames received from now on come after it."""
        with self._cond:
            return len(self.log)

    def frames(self, since: int = 0, where: Predicate | None = None, until: int | None = None) -> list[can.Message]:
        with self._cond:
            got = self.log[since:until]
        return [m for m in got if where is None or where(m)]

    def wait_for(self, where: Predicate, timeout: float, since: int, what: str) -> tuple[int, can.Message]:
        """The first frame after ``since`` that matches, with its log position; CheckTimeout if none comes."""
        deadline = time.monotonic() + timeout
        position = since
        with self._cond:
            while True:
                while position < len(self.log):
                    msg = self.log[position]
                    position += 1
                    if where(msg):
                        return position - 1, msg
                left = deadline - time.monotonic()
                if left <= 0:
                    raise CheckTimeout(f"{what}: not seen within {timeout:.2f} s")
                self._cond.wait(timeout=left)

    def collect(self, seconds: float, where: Predicate | None = None) -> list[can.Message]:
        """Every matching frame received during the next ``seconds``."""
        start = self.mark()
        time.sleep(seconds)
        return self.frames(start, where)

    def quiet(self, seconds: float, where: Predicate, since: int | None = None) -> list[can.Message]:
        """Wait ``seconds``; the matching frames seen meanwhile (a check that none come)."""
        start = self.mark() if since is None else since
        time.sleep(seconds)
        return self.frames(start, where)

    # --- NMT, SYNC -------------------------------------------------------------------------------
    def nmt(self, command: int, node: int) -> None:
        self.send(NMT_ID, [command, node])

    def sync(self) -> None:
        self.send(SYNC_ID)

    @staticmethod
    def is_heartbeat(node: int) -> Predicate:
        return lambda m: m.arbitration_id == HEARTBEAT_BASE + node and not m.is_remote_frame

    @staticmethod
    def is_id(cob_id: int) -> Predicate:
        return lambda m: m.arbitration_id == cob_id and not m.is_remote_frame and not m.is_extended_id

    def heartbeat_states(self, node: int, count: int, since: int, timeout: float) -> list[int]:
        """The state bytes of the next ``count`` heartbeats after ``since``."""
        states = []
        position = since
        for _ in range(count):
            position, msg = self.wait_for(self.is_heartbeat(node), timeout, position, f"heartbeat of node {node}")
            position += 1
            states.append(msg.data[0] if msg.data else -1)
        return states

    # --- SDO as raw frames -----------------------------------------------------------------------
    def sdo(self, node: int, request: bytes | list[int], timeout: float | None = None) -> bytes:
        """Send one 8-byte SDO request to ``node``; the 8 data bytes of its answer."""
        start = self.mark()
        self.send(SDO_RX_BASE + node, bytes(request))
        _, reply = self.wait_for(self.is_id(SDO_TX_BASE + node), limit(1.0) if timeout is None else timeout,
                                 start, f"SDO answer of node {node} to {bytes(request).hex()}")
        return bytes(reply.data)

    def upload(self, node: int, index: int, subindex: int = 0) -> bytes:
        """Read an object (expedited or segmented); SdoAborted on an abort."""
        request = SDO_FRAME.pack(sdo_initiate(ClientCommand.INITIATE_UPLOAD), index, subindex, b"")
        reply = self.sdo(node, request)
        _check_reply(reply, index, subindex)
        command = reply[0]
        if sdo_specifier(command) != ServerCommand.INITIATE_UPLOAD:
            raise AssertionError(f"SDO upload 0x{index:04X}:{subindex:02X}: bad answer {reply.hex()}")
        if command & SDO_EXPEDITED:
            return reply[4:4 + sdo_expedited_size(command)]
        total = struct.unpack_from("<I", reply, 4)[0] if command & SDO_SIZE_INDICATED else None
        data = bytearray()
        toggle = 0
        while True:
            seg = self.sdo(node, bytes([sdo_segment(ClientCommand.UPLOAD_SEGMENT, toggle)]) + bytes(SDO_SEGMENT_DATA))
            _check_reply(seg, index, subindex, segment=True)
            if sdo_specifier(seg[0]) != ServerCommand.UPLOAD_SEGMENT or bool(seg[0] & SDO_TOGGLE) != bool(toggle):
                raise AssertionError(f"SDO upload segment: bad answer {seg.hex()} (toggle {toggle})")
            unused = (seg[0] >> 1) & 7
            data += seg[1:1 + SDO_SEGMENT_DATA - unused]
            if seg[0] & SDO_LAST_SEGMENT:
                break
            toggle ^= 1
            if len(data) > MAX_UPLOAD:
                raise AssertionError("SDO upload: more than 64 KiB without an end")
        if total is not None and total != len(data):
            raise AssertionError(f"SDO upload: {len(data)} bytes, initiate said {total}")
        return bytes(data)

    def download(self, node: int, index: int, subindex: int, data: bytes) -> None:
        """Write an object with an expedited download (1..4 bytes); SdoAborted on an abort."""
        if not 1 <= len(data) <= SDO_EXPEDITED_MAX:
            raise ValueError(f"expedited download takes 1..{SDO_EXPEDITED_MAX} bytes")
        command = sdo_initiate(ClientCommand.INITIATE_DOWNLOAD, len(data))
        reply = self.sdo(node, SDO_FRAME.pack(command, index, subindex, data))
        _check_reply(reply, index, subindex)
        if reply[0] != sdo_initiate(ServerCommand.INITIATE_DOWNLOAD):
            raise AssertionError(f"SDO download 0x{index:04X}:{subindex:02X}: bad answer {reply.hex()}")

    def download_segmented(self, node: int, index: int, subindex: int, data: bytes) -> None:
        """Write an object with a segmented download, size indicated; SdoAborted on an abort."""
        command = sdo_initiate(ClientCommand.INITIATE_DOWNLOAD) | SDO_SIZE_INDICATED
        reply = self.sdo(node, SDO_FRAME.pack(command, index, subindex, struct.pack("<I", len(data))))
        _check_reply(reply, index, subindex)
        if reply[0] != sdo_initiate(ServerCommand.INITIATE_DOWNLOAD):
            raise AssertionError(f"SDO download 0x{index:04X}:{subindex:02X}: bad answer {reply.hex()}")
        toggle = 0
        for offset in range(0, max(len(data), 1), SDO_SEGMENT_DATA):
            chunk = data[offset:offset + SDO_SEGMENT_DATA]
            last = offset + SDO_SEGMENT_DATA >= len(data)
            command = sdo_segment(ClientCommand.DOWNLOAD_SEGMENT, toggle, SDO_SEGMENT_DATA - len(chunk), last)
            seg = self.sdo(node, bytes([command]) + chunk.ljust(SDO_SEGMENT_DATA, b"\0"))
            _check_reply(seg, index, subindex, segment=True)
            if seg[0] != sdo_segment(ServerCommand.DOWNLOAD_SEGMENT, toggle):
                raise AssertionError(f"SDO download segment: bad answer {seg.hex()} (toggle {toggle})")
            toggle ^= 1

    def abort_transfer(self, node: int, index: int, subindex: int, code: int) -> None:
        """The client's abort (no answer expected)."""
        self.send(SDO_RX_BASE + node, ABORT_FRAME.pack(_ABORT, index, subindex, code))

    def read_int(self, node: int, index: int, subindex: int = 0, signed: bool = False) -> int:
        return int.from_bytes(self.upload(node, index, subindex), "little", signed=signed)

    def write_int(self, node: int, index: int, subindex: int, value: int, size: int) -> None:
        self.download(node, index, subindex, value.to_bytes(size, "little", signed=value < 0))


_ABORT = sdo_initiate(ServerCommand.ABORT)


def _check_reply(reply: bytes, index: int, subindex: int, segment: bool = False) -> None:
    if reply[0] == _ABORT:
        _, idx, sub, code = ABORT_FRAME.unpack(reply)
        raise SdoAborted(idx, sub, code)
    if not segment and struct.unpack_from("<HB", reply, 1) != (index, subindex):
        raise AssertionError(f"SDO answer for 0x{index:04X}:{subindex:02X} names another object: {reply.hex()}")


def abort_of(reply: bytes) -> Abort | None:
    """The abort an SDO answer carries, or None."""
    if len(reply) != ABORT_FRAME.size or reply[0] != _ABORT:
        return None
    _, idx, sub, code = ABORT_FRAME.unpack(reply)
    return Abort(idx, sub, code)


class CyclicMaster:
    """The joint card's part: every ``period`` the RPDOs set with :meth:`set_rpdo`, then SYNC.

    The SYNC frames come back to the tester (own messages) with the bus's timestamps, so a check
    can find "the TPDOs of SYNC k" in the log.
    """

    def __init__(self, tester: Tester, period: float) -> None:
        self.tester = tester
        self.period = period
        self.syncs = 0
        self._rpdos: dict[int, bytes | Callable[[], bytes]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def set_rpdo(self, cob_id: int, data: bytes | Callable[[], bytes] | None) -> None:
        """Send ``data`` (or what ``data()`` returns then) on ``cob_id`` before every SYNC from now on
        (None: stop sending it)."""
        with self._lock:
            if data is None:
                self._rpdos.pop(cob_id, None)
            else:
                self._rpdos[cob_id] = data if callable(data) else bytes(data)

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="conformance-master", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=limit(2))
            self._thread = None

    @contextlib.contextmanager
    def running(self) -> Iterator[CyclicMaster]:
        self.start()
        try:
            yield self
        finally:
            self.stop()

    def _run(self) -> None:
        next_at = time.monotonic()
        try:
            while not self._stop.is_set():
                with self._lock:
                    frames = list(self._rpdos.items())
                for cob, data in frames:
                    self.tester.send(cob, data() if callable(data) else data)
                self.tester.sync()
                self.syncs += 1
                next_at += self.period
                now = time.monotonic()
                if next_at < now:  # fell behind: keep the grid, never a burst
                    next_at = now + self.period
                self._stop.wait(next_at - now)
        except BaseException as exc:  # reported by the check that uses the master
            self.error = exc
