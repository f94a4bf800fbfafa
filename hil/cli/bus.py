"""``hil bus``: serve, list, inspect, record, bridge and disturb emulated CAN buses.

Every command but serve and list takes the bus as NAME or --system SYSTEM (a running system's
name, a profile or a .toml file: its bus); without either, the bus of the only system up, else of
the default system (scara).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from typing import Any

import can
from rich.console import Console
from rich.table import Table

from hil import realtime
from hil.bus.client import HilBus, control
from hil.bus.faults import FaultAction
from hil.bus.modes import TimeMode
from hil.bus.server import BusServer, block_stop_signals
from hil.bus.spec import open_bus, parse_bus_spec
from hil.errors import ConfigError
from hil.rundir import run_dir


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("bus", help="the emulated CAN bus", description=__doc__)
    sub = parser.add_subparsers(title="bus commands", metavar="ACTION", required=True)

    serve = sub.add_parser("serve", help="run a bus (the CAN wire and the bus clock) in this process")
    serve.add_argument("name")
    serve.add_argument("--mode", choices=tuple(TimeMode), default=TimeMode.PACED, help="time mode (default paced)")
    serve.add_argument("--quantum", type=float, default=10e-6, help="lock-step frame latency in s (default 10 us)")
    serve.add_argument("--bitrate", type=float, help="model the wire at this bit rate (default: instantaneous)")
    serve.add_argument("--data-bitrate", type=float, help="CAN FD data phase bit rate")
    serve.add_argument("--tcp", type=int, metavar="PORT", help="also listen on 127.0.0.1:PORT (0 = any free port)")
    serve.add_argument("--hold", action="store_true", help="lock-step: keep the clock still until 'hil bus release'")
    serve.add_argument("--transport", choices=["ring", "relay"], default=None,
                       help="ring: local clients exchange frames through shared-memory rings (the default); "
                            "relay: every frame through this process (the default with --bitrate)")
    serve.add_argument("--stall-timeout", type=float, default=2.0,
                       help="seconds a client may stop reading before it is disconnected as overrun")
    realtime.add_argument(serve)
    serve.set_defaults(func=_serve)

    lister = sub.add_parser("list", help="running buses and their clients")
    lister.set_defaults(func=_list)

    info = sub.add_parser("info", help="one bus's state as JSON")
    _add_name(info)
    info.set_defaults(func=_info)

    record = sub.add_parser("record", help="record a bus to any file python-can writes (.asc .blf .csv .log ...)")
    _add_name(record)
    record.add_argument("file")
    record.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    record.add_argument("--count", type=int, help="stop after this many frames")
    record.set_defaults(func=_record)

    bridge = sub.add_parser("bridge", help="join the bus to another python-can bus in both directions")
    _add_name(bridge)
    bridge.add_argument("--to", required=True, metavar="IFACE:CH", help="the other bus, e.g. socketcan:can0")
    bridge.set_defaults(func=_bridge)

    inject = sub.add_parser("inject", help="drop, delay or destroy the next N matching frames")
    _add_name(inject)
    inject.add_argument("action", choices=[a.value for a in FaultAction])
    inject.add_argument("--id", type=lambda s: int(s, 0), help="arbitration id to match (default: any)")
    inject.add_argument("--mask", type=lambda s: int(s, 0), help="id mask (default: all bits of --id)")
    inject.add_argument("--count", type=int, default=1, help="how many matching frames (default 1)")
    inject.add_argument("--delay", type=float, default=0.0, help="seconds, for 'delay'")
    inject.add_argument("--sender", help="only frames from this client name")
    inject.add_argument("--segment", metavar="SEGMENT",
                        help="the segment it acts on: mech, or '*' for every segment (default: the CAN wire)")
    inject.set_defaults(func=_inject)

    busoff = sub.add_parser("busoff", help="force a client bus-off (or --recover it)")
    _add_name(busoff)
    busoff.add_argument("client", help="client name or id (see 'hil bus list')")
    busoff.add_argument("--recover", action="store_true")
    busoff.set_defaults(func=_busoff)

    for verb, text in (("hold", "stop the lock-step clock"), ("release", "let the lock-step clock run")):
        p = sub.add_parser(verb, help=text)
        _add_name(p)
        p.set_defaults(func=_simple_request, cmd=verb)

    send = sub.add_parser("send", help="send one frame, cansend style: ID#DATA (ID of 8 hex digits = extended)")
    _add_name(send)
    send.add_argument("frame")
    send.set_defaults(func=_send)


def _add_name(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", nargs="?", help="the bus (default: the only system up, else scara)")
    parser.add_argument("--system", metavar="SYSTEM", help="a running system, a profile or a .toml file: its bus")


def bus_name(args: argparse.Namespace) -> str:
    """The bus NAME or --system names (an emulated system's bus has the system's name)."""
    from hil.cli.common import system_name

    return system_name(args.name, args.system)


def _serve(args: argparse.Namespace) -> int:
    if args.mode == TimeMode.PACED:  # the wire of a paced system: its latency adds to every frame
        realtime.apply_realtime(realtime.Role.BUS, enabled=not args.no_realtime)
    block_stop_signals()
    server = BusServer(args.name, mode=args.mode, quantum=args.quantum, bitrate=args.bitrate,
                       data_bitrate=args.data_bitrate, tcp_port=args.tcp, hold=args.hold,
                       stall_timeout=args.stall_timeout, transport=args.transport)
    tcp = f", tcp 127.0.0.1:{server.tcp_address[1]}" if server.tcp_address else ""
    print(f"bus {args.name}: {server.mode} mode, socket {server.path}{tcp}", flush=True)
    server.serve_forever()
    return 0


def _request(name: str, cmd: str, **arguments: Any) -> dict[str, Any]:
    with control(name) as bus:
        reply = bus.request(cmd, **arguments)
    if not reply.get("ok"):
        raise ConfigError(reply.get("error", "the bus refused the request"))
    return reply


def _list(args: argparse.Namespace) -> int:
    table = Table(title=f"hil buses in {run_dir()}")
    for col in ("bus", "mode", "clock", "frames", "client", "timed", "sent", "received", "state"):
        table.add_column(col)
    found = 0
    for path in sorted(run_dir().glob("*.bus")):
        name = path.name[: -len(".bus")]
        try:
            info = _request(name, "info")
        except Exception as exc:  # a stale socket or a bus that just stopped: say so, keep listing
            table.add_row(name, "-", "-", "-", f"(not answering: {exc})", "", "", "", "")
            continue
        found += 1
        head = [name, info["mode"], f"{info['now_ns'] / 1e9:.6f} s", str(info["frames"])]
        clients = [c for c in info["clients"] if c["segments"]] or [None]
        for client in clients:
            if client is None:
                table.add_row(*head, "(no clients)", "", "", "", "")
            else:
                state = "bus-off" if client["busoff"] else "active"
                table.add_row(*head, f"{client['name']} ({client['id']})", "yes" if client["timed"] else "",
                              str(client["submitted"]), str(client["delivered"]), state)
            head = ["", "", "", ""]
    console = Console(width=None if sys.stdout.isatty() else 200)  # pipes get whole rows, not wrapped cells
    console.print(table if found or table.row_count else f"no hil buses are running in {run_dir()}")
    return 0


def _info(args: argparse.Namespace) -> int:
    print(json.dumps(_request(bus_name(args), "info"), indent=2))
    return 0


def _simple_request(args: argparse.Namespace) -> int:
    _request(bus_name(args), args.cmd)
    return 0


def _inject(args: argparse.Namespace) -> int:
    arguments: dict[str, Any] = {"action": args.action, "count": args.count, "delay": args.delay,
                                 "sender": args.sender}
    if args.id is not None:
        arguments["can_id"] = args.id
        arguments["can_mask"] = args.mask if args.mask is not None else 0x1FFFFFFF
    if args.segment is not None:
        arguments["segment"] = args.segment
    name = bus_name(args)
    rule = str(_request(name, "inject", **arguments)["rule"])
    print(rule)
    scoped = rule.endswith(" on the CAN wire") or " on segment " in rule  # what the server says it armed
    if not scoped and args.sender is None and (hit := _link_ids(arguments.get("can_id", 0),
                                                               arguments.get("can_mask", 0))):
        print(f"note: the rule matches every segment of bus {name}, the mech link's {hit} too; to touch one "
              "node's frames only, add --sender CLIENT (hil bus list names them)", file=sys.stderr)
    return 0


def _link_ids(can_id: int, can_mask: int) -> str:
    """The mechanical link's identifiers (hil.plant.link) a rule matches, named, or '' (a rule has no segment:
    on the emulated bus the link segment's 0x101.., 0x181.., 0x201.. are also CANopen's PDO identifiers)."""
    from hil.host.system import MAX_AXES  # a system's axes (the link could carry more)
    from hil.plant.link import BRAKE_ID_BASE, SHAFT_ID_BASE, TORQUE_ID_BASE

    kinds = (("torque", TORQUE_ID_BASE), ("shaft", SHAFT_ID_BASE), ("brake", BRAKE_ID_BASE))
    hits = [f"0x{base + axis:X} ({kind} of axis {axis})" for kind, base in kinds for axis in range(1, MAX_AXES + 1)
            if (base + axis ^ can_id) & can_mask == 0]
    return ", ".join(hits[:3]) + (f" and {len(hits) - 3} more" if len(hits) > 3 else "")


def _busoff(args: argparse.Namespace) -> int:
    client: Any = int(args.client) if args.client.isdigit() else args.client
    _request(bus_name(args), "busoff", client=client, on=not args.recover)
    return 0


def parse_cansend(text: str) -> can.Message:
    """``123#DEADBEEF``, ``1ABCDEF0#00`` (extended), ``123#R`` (remote), ``123##1AABB`` (FD, flags nibble)."""
    ident, sep, payload = text.partition("#")
    try:
        arbitration_id = int(ident, 16)
        if payload.startswith("#"):
            flags = int(payload[1], 16)
            return can.Message(arbitration_id=arbitration_id, is_extended_id=len(ident) == 8, is_fd=True,
                               bitrate_switch=bool(flags & 1), data=bytes.fromhex(payload[2:].replace(".", "")))
        if payload.upper().startswith("R"):
            return can.Message(arbitration_id=arbitration_id, is_extended_id=len(ident) == 8, is_remote_frame=True,
                               dlc=int(payload[1:] or "0"))
        data = bytes.fromhex(payload.replace(".", ""))
    except (ValueError, IndexError):
        sep = ""
    if not sep:
        raise ConfigError(f"bad frame {text!r}: expected ID#DATA such as 123#DEADBEEF")
    return can.Message(arbitration_id=arbitration_id, is_extended_id=len(ident) == 8, data=data)


def _send(args: argparse.Namespace) -> int:
    msg = parse_cansend(args.frame)
    with HilBus(channel=bus_name(args), client_name="hil-bus-send") as bus:
        bus.send(msg)
        bus.request("info")  # a round trip: the frame has reached the server when this returns
    return 0


def _stop_on_signals(event: threading.Event) -> None:
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: event.set())


DRAIN_LIMIT = 5.0  # wall s a stopped recorder may spend writing what it had received (a paced bus goes on)


def _record(args: argparse.Namespace) -> int:
    stop = threading.Event()
    _stop_on_signals(stop)
    deadline = None if args.duration is None else time.monotonic() + args.duration
    count = 0
    name = bus_name(args)
    with HilBus(channel=name, client_name="hil-bus-record") as bus, can.Logger(args.file) as writer:
        print(f"recording bus {name} to {args.file}", flush=True)
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            msg = bus.recv(timeout=0.1)
            if msg is None:
                continue
            writer.on_message_received(msg)
            count += 1
            if args.count is not None and count >= args.count:
                break
        if stop.is_set():  # stopped on a signal: the frames the bus has delivered already are still recorded
            drain_end = time.monotonic() + DRAIN_LIMIT
            while time.monotonic() < drain_end and (msg := bus.recv(timeout=0)) is not None:
                writer.on_message_received(msg)
                count += 1
    print(f"recorded {count} frames", flush=True)
    return 0


def _bridge(args: argparse.Namespace) -> int:
    parse_bus_spec(args.to)  # a bad --to fails before anything opens
    stop = threading.Event()
    _stop_on_signals(stop)
    name = bus_name(args)
    with HilBus(channel=name, client_name=f"bridge-{args.to}") as ours, open_bus(args.to) as theirs:
        # Neither side receives its own frames, so a frame crosses once and never comes back: no echo loop.
        def pump(source: can.BusABC, sink: can.BusABC) -> None:
            while not stop.is_set():
                try:
                    msg = source.recv(timeout=0.1)
                except can.CanError as exc:  # a side went away: the bridge ends, and says why
                    print(f"bridge: {source.channel_info}: {exc}", file=sys.stderr, flush=True)
                    stop.set()
                    return
                if msg is None:
                    continue
                msg.channel = None
                try:
                    sink.send(msg, timeout=1.0)
                except can.CanOperationError as exc:  # this frame cannot cross (e.g. FD to a classic bus)
                    print(f"bridge: dropped frame 0x{msg.arbitration_id:X} to {sink.channel_info}: {exc}",
                          file=sys.stderr, flush=True)

        threads = [threading.Thread(target=pump, args=pair, daemon=True) for pair in ((ours, theirs), (theirs, ours))]
        for thread in threads:
            thread.start()
        print(f"bridging hil:{name} <-> {args.to}", flush=True)
        while not stop.is_set():
            stop.wait(0.2)
        for thread in threads:
            thread.join(timeout=1)
    return 0
