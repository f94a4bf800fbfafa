"""The emulated bus's own wire protocol between bus clients and ``hil bus serve``.

A stream of packets over a Unix-domain socket (or TCP on 127.0.0.1). Every packet is a fixed
26-byte header followed by ``length`` payload bytes:

    kind u8 | flags u8 | dlc u8 | segment u8 | arbitration_id u32 | time i64 ns | seq u64 | length u16

FRAME packets carry CAN frames both ways (client->server: to send; server->client: delivered,
with ``time`` on the bus clock and ``seq`` the frame's place in the one global order). Control
packets carry a small JSON payload or use ``time`` alone (BLOCK/TICK of lock-step mode).
"""

from __future__ import annotations

import enum
import itertools
import json
import re
import struct
from typing import Any

import can

from hil.errors import ProtocolError

HEADER = struct.Struct("<BBBBIqQH")
MAX_PAYLOAD = 60_000
MAX_FRAME_DATA = 64
FOREVER = -1  # BLOCK without a wake-up time: wait for a frame only


class Kind(enum.IntEnum):
    FRAME = 1
    HELLO = 2  # client -> server, JSON: name, segments, timed, receive_own, filters
    WELCOME = 3  # server -> client, JSON: client id, mode, epoch, now, quantum
    FILTERS = 4  # client -> server, JSON list of python-can filters (or null)
    BLOCK = 5  # timed client -> server: done at this instant; wake me at `time` or on a frame
    TICK = 6  # server -> timed client: you run now, at `time`
    REQUEST = 7  # client -> server, JSON command (info, inject, hold, release, ...)
    REPLY = 8  # server -> client, JSON answer to a REQUEST
    ERROR = 9  # server -> client, JSON reason; the server closes the connection after it


class Flag(enum.IntFlag):
    EXTENDED = 0x01
    REMOTE = 0x02
    ERROR_FRAME = 0x04
    FD = 0x08
    BRS = 0x10
    ESI = 0x20
    OWN = 0x40  # delivered back to its own sender (python-can: is_rx False)


# Plain ints for the hot paths: IntFlag arithmetic costs microseconds per frame.
EXTENDED, REMOTE, ERROR_FRAME, FD, BRS, ESI, OWN = (int(f) for f in (
    Flag.EXTENDED, Flag.REMOTE, Flag.ERROR_FRAME, Flag.FD, Flag.BRS, Flag.ESI, Flag.OWN))
FRAME = int(Kind.FRAME)
#: the identifier of the error frame a client gets (SocketCAN's CAN_ERR_FLAG | CAN_ERR_CRTL, "controller problem")
ERROR_FRAME_ID = 0x20000000 | 0x004
_new_message = can.Message.__new__
#: what the receive path sets on a can.Message, in the order hil._native's message() takes them
#: (its M_* enum), with the flag bits it reads them from
MESSAGE_SLOTS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd",
                 "bitrate_switch", "error_state_indicator", "is_rx", "dlc", "data", "channel")
MESSAGE_FLAGS = (EXTENDED, REMOTE, ERROR_FRAME, FD, BRS, ESI, OWN)


def frame_flags(msg: can.Message) -> int:
    flags = 0
    if msg.is_extended_id:
        flags |= EXTENDED
    if msg.is_remote_frame:
        flags |= REMOTE
    if msg.is_error_frame:
        flags |= ERROR_FRAME
    if msg.is_fd:
        flags |= FD
        if msg.bitrate_switch:
            flags |= BRS
        if msg.error_state_indicator:
            flags |= ESI
    return flags


def encode_frame(msg: can.Message, segment: int = 0) -> bytes:
    data = bytes(msg.data) if msg.data is not None else b""
    length = len(data)
    if length > MAX_FRAME_DATA:
        raise ValueError(f"frame data of {length} bytes: at most {MAX_FRAME_DATA}")
    dlc = msg.dlc & 0xFF if msg.is_remote_frame else length  # a remote frame's DLC asks for data it has not
    return HEADER.pack(FRAME, frame_flags(msg), dlc, segment, msg.arbitration_id, 0, 0, length) + data


def decode_frame(
    flags: int, dlc: int, arbitration_id: int, time_ns: int, data: bytes, channel: str | None
) -> can.Message:
    # Filled in directly (Message has __slots__): the same object Message(..., check=False) makes,
    # at a third of the cost, which matters on the receive path of every frame.
    msg = _new_message(can.Message)
    msg.timestamp = time_ns / 1e9
    msg.arbitration_id = arbitration_id
    msg.is_extended_id = bool(flags & EXTENDED)
    msg.is_remote_frame = bool(flags & REMOTE)
    msg.is_error_frame = bool(flags & ERROR_FRAME)
    msg.is_fd = bool(flags & FD)
    msg.bitrate_switch = bool(flags & BRS)
    msg.error_state_indicator = bool(flags & ESI)
    msg.is_rx = not flags & OWN
    msg.dlc = dlc
    msg.data = bytearray(data)
    msg.channel = channel
    return msg


def encode_control(kind: Kind, payload: Any = None, time_ns: int = 0, aux: int = 0) -> bytes:
    try:
        body = b"" if payload is None else json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
    except ValueError as exc:  # NaN or infinity: not JSON, and no control value may be one
        raise ValueError(f"a control payload carries only finite numbers: {payload!r}") from exc
    if len(body) > MAX_PAYLOAD:
        raise ValueError("control payload too large")
    return HEADER.pack(kind, 0, 0, 0, aux, time_ns, 0, len(body)) + body


MAX_JSON_DEPTH = 8  # control payloads are flat objects and lists of filters: nothing nests deeper
#: what a client may send in one control packet: a HELLO with 64 filters is ~4 KB (the server's
#: replies may be larger, up to MAX_PAYLOAD), so one client cannot make the server parse much
MAX_CLIENT_CONTROL = 16 << 10
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")
_BRACKET_STEP = tuple(1 if b in b"[{" else -1 for b in range(256))


MAX_JSON_BRACKETS = 2048  # a HELLO with 1,000 filters has ~2,000; nothing legitimate has more


def _nesting(body: bytes) -> int:
    """The deepest bracket nesting of a JSON text, outside its strings (C-speed scans: no parse);
    ProtocolError when it has more brackets than any control payload needs."""
    brackets = _JSON_STRING.sub(b"", body).translate(None, _NOT_BRACKETS)
    if len(brackets) > MAX_JSON_BRACKETS:
        raise ProtocolError(f"malformed control payload: more than {MAX_JSON_BRACKETS} arrays and objects")
    return max(itertools.accumulate(map(_BRACKET_STEP.__getitem__, brackets)), default=0)


def is_text(value: object) -> bool:
    """A name the bus can store: a string that encodes to UTF-8 (JSON admits lone surrogates, which do not)."""
    if not isinstance(value, str):
        return False
    try:
        value.encode()
    except UnicodeEncodeError:
        return False
    return True


def decode_json(body: bytes) -> Any:
    """A control payload; ProtocolError for anything malformed, too deeply nested or non-finite.
    The nesting is checked on the bytes before the parse, so a hostile payload costs a scan only."""
    if body and _nesting(body) > MAX_JSON_DEPTH:
        raise ProtocolError(f"malformed control payload: nested deeper than {MAX_JSON_DEPTH}")
    try:
        return json.loads(body, parse_constant=_no_constant) if body else None
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError, ValueError) as exc:
        reason = "nested too deeply" if isinstance(exc, RecursionError) else exc
        raise ProtocolError(f"malformed control payload: {reason}") from None


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number a control payload may carry")


def check_header(kind: int, length: int, control_limit: int = MAX_PAYLOAD) -> None:
    """Reject what no well-behaved peer sends: unknown kinds and oversized packets (control
    packets above ``control_limit``: the server passes MAX_CLIENT_CONTROL)."""
    if kind not in Kind._value2member_map_:
        raise ProtocolError(f"unknown packet kind {kind}")
    limit = MAX_FRAME_DATA if kind == Kind.FRAME else control_limit
    if length > limit:
        raise ProtocolError(f"packet of kind {Kind(kind).name} with {length} payload bytes (at most {limit})")


def filter_tuples(raw: Any) -> list[tuple[int, int, bool | None]] | None:
    """python-can filters (dicts with can_id, can_mask and optionally extended) as (id, mask, extended)
    tuples; None stays None. ValueError names the first bad one (missing key, not a number, infinite)."""
    if raw is None:
        return None
    if not isinstance(raw, list | tuple):
        raise ValueError("filters must be a list")
    out = []
    for item in raw:
        try:
            ext = item.get("extended")
            out.append((int(item["can_id"]), int(item["can_mask"]), None if ext is None else bool(ext)))
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
            raise ValueError(f"bad CAN filter {item!r}: {exc}") from None
    return out
