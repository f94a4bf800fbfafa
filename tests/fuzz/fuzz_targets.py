"""Fuzz targets shared by the in-suite fuzz tests (tests/fuzz, a few hundred cases each) and the long
campaign (bench/fuzz.py, 10^5 cases per target). Seeded: a seed and a case count give the same inputs.

Each target feeds one parser from the outside, the way a peer or a user reaches it, and counts:

* ``crashes``: the process that parsed the input died (the bus server, the drive);
* ``untyped``: an exception that is not one of hil's typed errors (:class:`hil.errors.HilError`) escaped
  from an in-process parser, with the input that raised it (the first few kept as reproducers);
* ``tracebacks``: "Traceback" lines in the node's log after the run;
* ``dead``: the process no longer served a legitimate client after a batch.

Imported by module name (``from fuzz_targets import ...``): tests/fuzz is on the path of its tests, and
bench/fuzz.py puts it there.
"""

from __future__ import annotations

import contextlib
import json
import math
import random
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hil.bus.wire import HEADER, MAX_PAYLOAD, Kind, check_header, decode_frame, decode_json, filter_tuples
from hil.errors import HilError

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))

from support import bus_still_serves, start_bus_process, stop_process, wait_for  # noqa: E402

KEEP = 5  # reproducers kept per target


@dataclass
class Report:
    target: str
    cases: int = 0
    seconds: float = 0.0
    crashes: int = 0
    untyped: int = 0
    tracebacks: int = 0
    dead: int = 0
    no_reply: int = 0
    examples: list[str] = field(default_factory=list)

    def note(self, what: str) -> None:
        if len(self.examples) < KEEP:
            self.examples.append(what)

    @property
    def clean(self) -> bool:
        return not (self.crashes or self.untyped or self.tracebacks or self.dead)

    def line(self) -> str:
        rate = self.cases / self.seconds if self.seconds else 0.0
        return (f"{self.target:>8}: {self.cases} cases, {rate:,.0f} cases/s; crashes {self.crashes}, untyped "
                f"exceptions {self.untyped}, tracebacks in logs {self.tracebacks}, dead after a batch {self.dead}"
                + (f", requests without a reply {self.no_reply}" if self.no_reply else ""))


def tracebacks_in(log: Path) -> int:
    try:
        return log.read_text(errors="replace").count("Traceback")
    except OSError:
        return 0


# --- random values ------------------------------------------------------------------------------------------

HOSTILE_NUMBERS = ("NaN", "Infinity", "-Infinity", "1e400", "-1e400", "9" * 400, "-0", "1e-400", "0x10",
                   "4294967296", "18446744073709551616", "-1", "1.5")


def json_value(rng: random.Random, depth: int = 0) -> str:
    """A random JSON-ish text (it may be invalid on purpose: hostile number spellings, deep nesting)."""
    roll = rng.random()
    if depth > 3 or roll < 0.35:
        return rng.choice([*HOSTILE_NUMBERS, "null", "true", "false", '""', '"x"', str(rng.randint(-5, 5000)),
                           json.dumps("é" * rng.randint(0, 5)), '"\\ud800"', str(rng.random())])
    if roll < 0.42:
        n = rng.choice([20, 20, 200, 2000])
        return "[" * n + "]" * n if rng.random() < 0.7 else "{\"a\":" * n + "1" + "}" * n
    if roll < 0.7:
        return "[" + ",".join(json_value(rng, depth + 1) for _ in range(rng.randint(0, 4))) + "]"
    keys = ["name", "segments", "timed", "receive_own", "filters", "ring", "cmd", "can_id", "can_mask",
            "extended", "action", "count", "delay", "sender", "client", "on", "x"]
    items = [f"{json.dumps(rng.choice(keys))}:{json_value(rng, depth + 1)}" for _ in range(rng.randint(0, 5))]
    return "{" + ",".join(items) + "}"


def filters_json(rng: random.Random) -> str:
    if rng.random() < 0.2:
        return json_value(rng)
    count = rng.choice([1000, 20000]) if rng.random() < 0.03 else rng.randint(0, 4)
    if count > 4:  # many rules: each one small (a huge payload is refused before it is parsed)
        one = f'{{"can_id":{rng.randint(0, 0x7FF)},"can_mask":{rng.choice(["2047", "0", "NaN", "1e400"])}}}'
    else:
        one = (f'{{"can_id":{rng.choice([*HOSTILE_NUMBERS, "1", "2047", json_value(rng)])},'
               f'"can_mask":{rng.choice([*HOSTILE_NUMBERS, "2047", json_value(rng)])}'
               + (f',"extended":{json_value(rng)}' if rng.random() < 0.3 else "") + "}")
    return "[" + ",".join([one] * count) + "]"


COMMANDS = ("info", "inject", "hold", "release", "busoff", "nosuch", "", "INFO")  # never "shutdown"


def request_json(rng: random.Random) -> str:
    if rng.random() < 0.15:
        return json_value(rng)
    cmd = rng.choice(COMMANDS)
    fields = [f'"cmd":{json.dumps(cmd) if rng.random() < 0.9 else json_value(rng)}']
    if cmd == "inject":
        # armed rules match only frames of a sender that never exists, so they cannot stop the bus's
        # legitimate traffic; everything else is random
        fields.append('"sender":"fuzz-nobody"')
        for key in ("action", "can_id", "can_mask", "extended", "count", "delay"):
            if rng.random() < 0.6:
                value = (json.dumps(rng.choice(["drop", "delay", "error", "x"])) if key == "action"
                         and rng.random() < 0.7 else rng.choice([*HOSTILE_NUMBERS, json_value(rng)]))
                fields.append(f'"{key}":{value}')
    elif cmd == "busoff":
        fields.append(f'"client":{json_value(rng)}')
        fields.append(f'"on":{json_value(rng)}')
    for _ in range(rng.randint(0, 2)):
        fields.append(f'"{rng.choice(["x", "cmd", "count"])}":{json_value(rng)}')
    return "{" + ",".join(fields) + "}"


def hello_json(rng: random.Random) -> str:
    if rng.random() < 0.3:
        return json_value(rng)
    fields = {"name": '"fuzz"', "segments": '[""]', "timed": "false", "receive_own": "false", "filters": "null",
              "ring": "false"}
    for key in rng.sample(sorted(fields), rng.randint(0, 3)):
        fields[key] = filters_json(rng) if key == "filters" else json_value(rng)
    if rng.random() < 0.1:
        del fields[rng.choice(sorted(fields))]
    return "{" + ",".join(f'"{k}":{v}' for k, v in fields.items()) + "}"


def packet(kind: int, body: bytes = b"", *, flags: int = 0, dlc: int = 0, segment: int = 0, ident: int = 0,
           time_ns: int = 0, seq: int = 0, length: int | None = None) -> bytes:
    body = body[:0xFFFF]  # the length field's limit; longer bodies are refused as oversize anyway
    return HEADER.pack(kind, flags, dlc, segment, ident, time_ns, seq, len(body) if length is None else length) + body


def random_packet(rng: random.Random) -> bytes:
    """One packet of any kind after the handshake, or garbage."""
    roll = rng.random()
    if roll < 0.08:
        return rng.randbytes(rng.randint(0, 64))
    if roll < 0.35:
        data = rng.randbytes(rng.choice([0, 1, 8, 9, 64, 65]) if rng.random() < 0.3 else rng.randint(0, 8))
        return packet(Kind.FRAME, data, flags=rng.randint(0, 255), dlc=rng.randint(0, 255),
                      segment=rng.choice([0, 0, 0, 1, 255]), ident=rng.choice([0x123, rng.getrandbits(32)]),
                      time_ns=rng.getrandbits(63) - (1 << 62), seq=rng.getrandbits(64))
    if roll < 0.5:
        return packet(Kind.FILTERS, filters_json(rng).encode(errors="surrogatepass"))
    if roll < 0.75:
        return packet(Kind.REQUEST, request_json(rng).encode(errors="surrogatepass"), ident=rng.getrandbits(32))
    if roll < 0.85:
        return packet(rng.choice([Kind.BLOCK, Kind.TICK, Kind.HELLO, Kind.WELCOME, Kind.REPLY, Kind.ERROR]),
                      rng.randbytes(rng.randint(0, 16)), time_ns=rng.getrandbits(63) - (1 << 62))
    body = rng.randbytes(rng.randint(0, 32))
    kind = rng.randint(0, 255)
    length = rng.choice([len(body), len(body) + 1000, MAX_PAYLOAD, MAX_PAYLOAD + 1, 65535, 0])
    return packet(kind, body, length=length)  # truncated, oversize or unknown


def bus_case(rng: random.Random) -> bytes:
    """The bytes one raw connection sends: a handshake (or not) and a few packets."""
    roll = rng.random()
    if roll < 0.1:
        return rng.randbytes(rng.randint(0, 200))
    if roll < 0.35:
        body = hello_json(rng).encode(errors="surrogatepass")
        if len(body) > 60_000:
            body = body[:59_999]
        out = packet(Kind.HELLO, body)
        if rng.random() < 0.2:  # truncated
            out = out[: rng.randint(0, len(out))]
        return out
    if roll < 0.4:
        return random_packet(rng)  # before any HELLO
    hello = {"name": "fuzz", "segments": [""], "timed": False, "receive_own": rng.random() < 0.5,
             "filters": None, "ring": False}
    out = packet(Kind.HELLO, json.dumps(hello).encode())
    for _ in range(rng.randint(1, 4)):
        out += random_packet(rng)
    return out


# --- the bus server: raw connections ----------------------------------------------------------------------


def _raw(path: Path, timeout: float) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout)
    sock.connect(str(path))
    return sock


def fuzz_bus(name: str, proc: subprocess.Popen[bytes], run_dir: Path, cases: int, seed: int,
             batch: int = 200, log: Path | None = None) -> Report:
    """``cases`` raw connections to bus NAME (its server process ``proc``); after each batch the server
    must be alive and carry a legitimate python-can client's frames."""
    rng = random.Random(seed)
    report = Report("bus")
    path = run_dir / f"{name}.bus"
    t0 = time.perf_counter()
    for i in range(cases):
        data = bus_case(rng)
        try:
            sock = _raw(path, 2.0)
        except OSError as exc:
            report.crashes += proc.poll() is not None
            report.note(f"case {i} (seed {seed}): connect failed: {exc}")
            break
        try:
            with contextlib.suppress(OSError):
                sock.sendall(data)
                sock.shutdown(socket.SHUT_WR)
                while sock.recv(65536):
                    pass
        finally:
            sock.close()
        report.cases += 1
        if (i + 1) % batch == 0 or i + 1 == cases:
            if proc.poll() is not None:
                report.crashes += 1
                report.note(f"server exited with {proc.returncode} in cases {i + 1 - batch}..{i} (seed {seed})")
                break
            try:
                with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
                    ctl.request("release")  # type: ignore[attr-defined]  # a fuzzed "hold" is no failure
                bus_still_serves(name)
            except (can.CanError, AssertionError, OSError) as exc:
                report.dead += 1
                report.note(f"bus dead after cases {i + 1 - batch}..{i} (seed {seed}): {exc}")
                break
    report.seconds = time.perf_counter() - t0
    report.tracebacks = tracebacks_in(log or run_dir / f"{name}.log")
    return report


# --- the python-can client API: what an ordinary program passes to can.Bus(interface="hil") -------------

CLIENT_VALUES: tuple[Any, ...] = (math.inf, -math.inf, math.nan, 1e400, -1, 0, 0x7FF, 0x1FFFFFFF, 1 << 64, 1.5, "1",
                                  "x", "", None, True, [], {}, [1], b"\x01")


def client_case(rng: random.Random) -> dict[str, Any]:
    def value() -> Any:
        return rng.choice(CLIENT_VALUES)

    kwargs: dict[str, Any] = {}
    if rng.random() < 0.7:
        filt: dict[str, Any] = {"can_id": value() if rng.random() < 0.5 else rng.randint(0, 0x7FF),
                                "can_mask": value() if rng.random() < 0.5 else 0x7FF}
        if rng.random() < 0.3:
            filt["extended"] = value()
        if rng.random() < 0.1:
            del filt[rng.choice(sorted(filt))]
        kwargs["can_filters"] = rng.choice([[filt], [filt] * rng.randint(2, 300), filt, value()])
    if rng.random() < 0.3:
        kwargs["client_name"] = rng.choice(["é" * 50, "x" * 5000, "\x00", "a/b", value()])
    if rng.random() < 0.2:
        kwargs["receive_own_messages"] = value()
    if rng.random() < 0.2:
        kwargs["extra_segments"] = rng.choice(["mech", "a+b", "+", "x" * 300, value()])
    return kwargs


def fuzz_client(name: str, proc: subprocess.Popen[bytes], run_dir: Path, cases: int, seed: int,
                batch: int = 100) -> Report:
    """``can.Bus(interface="hil", channel=NAME, **random)`` then a send: the client raises a typed error
    (HilError, can.CanError, ValueError) or works, and the server lives on and serves."""
    rng = random.Random(seed)
    report = Report("client")
    t0 = time.perf_counter()
    for i in range(cases):
        kwargs = client_case(rng)
        try:
            with can.Bus(interface="hil", channel=name, **kwargs) as bus:
                bus.send(can.Message(arbitration_id=0x3, is_extended_id=False, data=b"f"))
        except (HilError, can.CanError, ValueError):
            pass
        except Exception as exc:
            report.untyped += 1
            report.note(f"can.Bus(interface='hil', channel=..., **{kwargs!r:.300}) -> "
                        f"{type(exc).__name__}: {exc}"[:500])
        report.cases += 1
        if (i + 1) % batch == 0 or i + 1 == cases:
            if proc.poll() is not None:
                report.crashes += 1
                report.note(f"server exited with {proc.returncode} in cases {i + 1 - batch}..{i} (seed {seed})")
                break
            try:
                bus_still_serves(name)
            except (can.CanError, AssertionError, OSError) as exc:
                report.dead += 1
                report.note(f"bus dead after cases {i + 1 - batch}..{i} (seed {seed}): {exc}")
                break
    report.seconds = time.perf_counter() - t0
    report.tracebacks = tracebacks_in(run_dir / f"{name}.log")
    return report


# --- the wire decoder, in process -------------------------------------------------------------------------


def call_typed(report: Report, what: str, call: Callable[..., object], *args: Any,
           allowed: tuple[type[BaseException], ...] = ()) -> None:
    """Call ``call(*args)``; count and keep any exception that is neither a HilError nor ``allowed``."""
    try:
        call(*args)
    except HilError:
        pass
    except allowed:
        pass
    except Exception as exc:  # anything else is what this campaign looks for
        report.untyped += 1
        report.note(f"{what} -> {type(exc).__name__}: {exc}"[:300])


def fuzz_wire(cases: int, seed: int) -> Report:
    """The decoding side of hil/bus/wire.py: headers, JSON payloads, frames, filter lists."""
    rng = random.Random(seed)
    report = Report("wire")
    t0 = time.perf_counter()
    for _ in range(cases):
        raw = rng.randbytes(HEADER.size)
        kind, flags, dlc, _seg, ident, time_ns, _seq, length = HEADER.unpack(raw)
        call_typed(report, f"check_header({kind}, {length})", check_header, kind, length)
        body = (hello_json(rng) if rng.random() < 0.5 else request_json(rng)).encode(errors="surrogatepass")
        if rng.random() < 0.2:
            body = rng.randbytes(rng.randint(0, 40))
        call_typed(report, f"decode_json({body[:120]!r})", decode_json, body)
        data = rng.randbytes(rng.randint(0, 64))
        call_typed(report, f"decode_frame({flags}, {dlc}, {ident}, {time_ns}, <{len(data)} bytes>)",
               decode_frame, flags, dlc, ident, time_ns, data, None)
        try:
            value = decode_json(filters_json(rng).encode(errors="surrogatepass"))
        except HilError:
            value = rng.choice([None, 1, "x", [1], [{}], {"can_id": 1}])
        call_typed(report, f"filter_tuples({value!r:.120})", filter_tuples, value, allowed=(ValueError,))
        report.cases += 1
    report.seconds = time.perf_counter() - t0
    return report


# --- SDO requests to a real drive process ----------------------------------------------------------------

OD_INDEXES = (0x1000, 0x1001, 0x1005, 0x1008, 0x1014, 0x1017, 0x1018, 0x1200, 0x1400, 0x1600, 0x1800, 0x1A00,
              0x2000, 0x2004, 0x200D, 0x2100, 0x2110, 0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C, 0x6077)
#: SDO command bytes: expedited/segmented download and upload initiate, segments, block transfers, abort
SDO_COMMANDS = (0x20, 0x21, 0x22, 0x23, 0x27, 0x2B, 0x2F, 0x40, 0x60, 0x70, 0x00, 0x10, 0x80, 0xA0, 0xC0, 0xC4)


def sdo_case(rng: random.Random) -> bytes:
    if rng.random() < 0.1:
        return rng.randbytes(rng.randint(0, 8))
    index = rng.choice(OD_INDEXES) if rng.random() < 0.8 else rng.getrandbits(16)
    cmd = rng.choice(SDO_COMMANDS) if rng.random() < 0.8 else rng.getrandbits(8)
    if index in (0x1010, 0x1011):
        index = 0x1000  # store/restore parameters would write files of the run directory
    body = bytes([cmd, index & 0xFF, index >> 8, rng.choice([0, 0, 1, 2, 3, 255])]) + rng.randbytes(4)
    return body[: rng.choice([8, 8, 8, 8, rng.randint(0, 8)])]


def upload(bus: can.BusABC, node: int, index: int, sub: int = 0, timeout: float = 5.0) -> bytes | None:
    bus.send(can.Message(arbitration_id=0x600 + node, is_extended_id=False,
                         data=bytes([0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0])))
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None and msg.arbitration_id == 0x580 + node:
            return bytes(msg.data)
    return None


def fuzz_sdo(bus_name: str, drive: subprocess.Popen[bytes], log: Path, cases: int, seed: int, node: int = 1,
             batch: int = 200) -> Report:
    """``cases`` SDO requests (0x600+node) to a drive process; it must answer each full-length request
    (a response or an abort) and still answer an upload of 0x1000 after every batch."""
    rng = random.Random(seed)
    report = Report("sdo")
    t0 = time.perf_counter()
    response = 0x580 + node
    with can.Bus(interface="hil", channel=bus_name, client_name="fuzz-sdo",
                 can_filters=[{"can_id": response, "can_mask": 0x7FF, "extended": False}]) as bus:
        for i in range(cases):
            data = sdo_case(rng)
            bus.send(can.Message(arbitration_id=0x600 + node, is_extended_id=False, data=data))
            answered = len(data) == 8 and data[0] >> 5 != 4  # a client abort (ccs 4) has no answer
            got = bus.recv(timeout=2.0 if answered else 0.02)
            while bus.recv(timeout=0) is not None:
                pass
            if got is None and answered:
                report.no_reply += 1
                report.note(f"no reply to {data.hex()} (seed {seed}, case {i})")
            report.cases += 1
            if (i + 1) % batch == 0 or i + 1 == cases:
                if drive.poll() is not None:
                    report.crashes += 1
                    report.note(f"drive exited with {drive.returncode} in cases {i + 1 - batch}..{i} (seed {seed})")
                    break
                bus.send(can.Message(arbitration_id=0x600 + node, is_extended_id=False,
                                     data=bytes([0x80, 0, 0, 0, 0, 0, 0, 0])))  # abort any open transfer
                while bus.recv(timeout=0.05) is not None:
                    pass
                reply = upload(bus, node, 0x1000)
                if reply is None or reply[0] != 0x43:
                    report.dead += 1
                    report.note(f"drive does not answer an upload of 0x1000 after cases ..{i}: {reply!r}")
                    break
    report.seconds = time.perf_counter() - t0
    report.tracebacks = tracebacks_in(log)
    return report


@contextlib.contextmanager
def drive_on_bus(run_dir: Path, tag: str, node: int = 1) -> Iterator[tuple[str, subprocess.Popen[bytes], Path]]:
    """A bus and a ``hil drive`` on it (both processes, logs in the run directory); stopped afterwards."""
    name = f"{tag}"
    server = start_bus_process(name, run_dir=run_dir)
    log = run_dir / f"{name}-drive.log"
    try:
        with open(log, "wb") as out:
            drive = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "drive", "--axis", str(node),
                                      "--can", f"hil:{name}"], stdout=out, stderr=subprocess.STDOUT)
        try:
            with can.Bus(interface="hil", channel=name) as probe:
                wait_for(lambda: drive.poll() is not None or upload(probe, node, 0x1000, timeout=0.5) is not None,
                         30, f"drive {node} answering SDO on bus {name}")
            assert drive.poll() is None, f"drive exited with {drive.returncode}: {log.read_text()[-2000:]}"
            yield name, drive, log
        finally:
            stop_process(drive)
    finally:
        stop_process(server)
