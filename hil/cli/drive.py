"""``hil drive``: a CSA12-style servo drive as a CANopen CiA 402 node; ``hil drive inject``: trip an alarm."""

from __future__ import annotations

import argparse
import logging
import signal
import struct
import threading
from types import FrameType

import can

from hil import loopstats, realtime
from hil.bus.spec import open_bus, parse_bus_spec
from hil.canopen.client import sdo_download
from hil.cli.common import add_can_argument
from hil.errors import ConfigError
from hil.plant.link import MAX_AXES, SEGMENT
from hil.servo_drive.alarms import Alarm
from hil.servo_drive.drive import ServoDrive
from hil.servo_drive.link import BusLink, InertiaLoad, SegmentLink, ShaftLink
from hil.servo_drive.objects import ALARM_CONTROL, CYCLE_PERIOD, PARAM_BY_KEY
from hil.servo_drive.params import parse_params

log = logging.getLogger(__name__)

MECH_FORMS = "segment (the bus's 'mech' segment), inertia[:J[:B]] (built-in load), or a bus spec IFACE:CHANNEL"
STOP_GRACE_S = 2  # s after SIGTERM before the drive leaves a wait that does not end
DEFAULT_LOAD_INERTIA = 3e-4  # kg*m^2: rotor 6e-5 plus a reflected load four times the rotor's


def mech_spec(spec: str | None, can_spec: str) -> str:
    """``--mech`` with its default: ``segment`` on the emulated bus, else ``inertia``."""
    if spec is None:
        return "segment" if parse_bus_spec(can_spec).is_emulated else "inertia"
    return spec


def open_drive_bus(can_spec: str, mech: str) -> can.BusABC:
    """The drive's bus; with ``--mech segment`` it also joins the emulated bus's ``mech`` segment."""
    spec = parse_bus_spec(can_spec)
    if mech != "segment":
        return open_bus(spec)
    if not spec.is_emulated:
        raise ConfigError(f"--mech segment needs the emulated bus (--can hil:NAME); valid forms: {MECH_FORMS}")
    if "extra_segments" in spec.options:
        return open_bus(spec)
    return open_bus(spec, extra_segments=SEGMENT)


def build_link(spec: str, bus: can.BusABC, axis: int) -> ShaftLink:
    """The shaft link of a resolved ``--mech`` value."""
    head, _, rest = spec.partition(":")
    if head == "segment":
        return SegmentLink(bus, axis)
    if head == "inertia":
        parts = [p for p in rest.split(":") if p] if rest else []
        try:
            inertia = float(parts[0]) if parts else DEFAULT_LOAD_INERTIA
            damping = float(parts[1]) if len(parts) > 1 else 0.0
            return InertiaLoad(axis, inertia, damping)
        except ValueError as exc:
            raise ConfigError(f"--mech {spec!r}: {exc}; valid forms: {MECH_FORMS}") from None
    return BusLink(open_bus(spec), axis, owns_bus=True)


def run_drive(args: argparse.Namespace) -> int:
    if args.axis is None:
        raise ConfigError("hil drive: --axis is required (or use 'hil drive inject')")
    if not 1 <= args.axis <= MAX_AXES:
        raise ConfigError(f"--axis must be 1..{MAX_AXES}, got {args.axis}")
    node_id = args.node_id if args.node_id is not None else args.axis
    if not 1 <= node_id <= 127:
        raise ConfigError(f"--node-id must be 1..127, got {node_id}")
    params = parse_params(args.param)
    mech = mech_spec(args.mech, args.can)
    stop_requested = threading.Event()
    drive: ServoDrive | None = None

    def on_late(signum: int, frame: FrameType | None) -> None:
        # the loop did not come round (a lock-step clock held still blocks the wait): leave anyway
        raise SystemExit(0)

    def on_term(signum: int, frame: FrameType | None) -> None:
        stop_requested.set()
        if drive is not None:
            drive.stop()
        signal.signal(signal.SIGALRM, on_late)
        signal.alarm(STOP_GRACE_S)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_term)
    bus = open_drive_bus(args.can, mech)
    link: ShaftLink | None = None
    loop: loopstats.LoopStats | None = None
    try:
        link = build_link(mech, bus, args.axis)
        drive = ServoDrive(bus, node_id, link=link, axis=args.axis, params=params)
        # real-time once built: a start-up at a node's priority starves the bus server and the launcher
        rt = realtime.apply_for_bus(bus, realtime.Role.DRIVE, enabled=not args.no_realtime)
        loop = loopstats.LoopStats(f"drive{args.axis}", drive.store.get_int(CYCLE_PERIOD) * 1e-6, drive.timebase.now,
                                   path=args.loop_stats, extra={"realtime": rt.as_dict()})
        if stop_requested.is_set():
            drive.stop()
        log.info("drive axis %d node %d on %s (mech %s; %s)", args.axis, node_id, args.can, type(link).__name__,
                 rt.summary())
        drive.run(duration=args.duration, loop=loop)
        signal.alarm(0)
        c, d = drive.counters, drive.drive_counters
        print(f"drive axis {args.axis} node {node_id}: state={drive.state.name} syncs={c.syncs} rpdos={c.rpdos} "
              f"tpdos={c.tpdos} emcys={c.emcys} bad_frames={c.bad_frames} commands_ignored={d.commands_ignored} "
              f"internal_errors={c.internal_errors} compiled_steps={fast.steps if (fast := drive.fast) else 0} "
              f"handed_back={fast.handed if fast else 0} {loop.summary()}", flush=True)
    finally:
        if loop is not None:
            loop.remove()
        if link is not None:
            link.close()
        bus.shutdown()
    return 0


def run_inject(args: argparse.Namespace) -> int:
    try:
        alarm = Alarm.parse(args.alarm)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    subindex = 3 if args.release else 2 if args.hold else 1
    bus = open_bus(args.can)
    try:
        sdo_download(bus, args.node_id, ALARM_CONTROL, subindex, struct.pack("<B", alarm.number), args.timeout)
    finally:
        bus.shutdown()
    verb = "released" if args.release else "held" if args.hold else "injected"
    print(f"{verb} {alarm.cli_name} (alarm {alarm.number}, EMCY 0x{int(alarm.code):04X}) on node {args.node_id}")
    return 0


def add_subparser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    keys = ", ".join(PARAM_BY_KEY)
    parser = subparsers.add_parser(
        "drive",
        help="run a CSA12-style servo drive (CANopen CiA 402 node)",
        description=__doc__,
        epilog=f"--param keys: {keys}, cycle_period (us), heartbeat (ms), or 0xINDEX[:SUB]",
    )
    parser.add_argument("--axis", type=int, help="axis number (1..); the node id unless --node-id")
    parser.add_argument("--node-id", type=int, help="CANopen node id (default: the axis)")
    add_can_argument(parser)
    parser.add_argument("--mech", metavar="SPEC", help=f"shaft link: {MECH_FORMS}")
    parser.add_argument("--param", action="append", metavar="KEY=VALUE", help="set a drive parameter (repeatable)")
    parser.add_argument("--duration", type=float, help="stop after this many seconds of bus time")
    realtime.add_argument(parser)
    loopstats.add_argument(parser)
    parser.set_defaults(func=run_drive)
    sub = parser.add_subparsers(title="drive commands", metavar="COMMAND", required=False)
    inject = sub.add_parser("inject", help="trip an alarm in a running drive (through SDO 0x2110)")
    add_can_argument(inject)
    inject.add_argument("--node-id", type=int, required=True, help="the drive's node id")
    inject.add_argument("alarm", help=", ".join(a.cli_name for a in Alarm) + " (or the alarm number)")
    mode = inject.add_mutually_exclusive_group()
    mode.add_argument("--hold", action="store_true", help="the cause stays until --release")
    mode.add_argument("--release", action="store_true", help="remove a held cause")
    inject.add_argument("--timeout", type=float, default=1.0, help="SDO response timeout (s)")
    inject.set_defaults(func=run_inject)
