"""``hil card``: one joint controller card as a process (docs/card.md).

    hil card --axis 1 --can hil:lab --memory lab --sync-producer
    hil card --axis 2 --can hil:lab --memory lab [--drive-node 2] [--period 0.001] [--node-id 0x22]

The card opens its bus with ``hil.bus.open_bus`` (on the emulated bus as a timed client, so it
takes part in a lock-step clock; harmless when paced) and the global memory NAME on the card's
side (the host creates it: ``hil mem create NAME`` or the launcher). SIGTERM or SIGINT stops it
cleanly (servo off, status OFF); it then prints one line of counters.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import TYPE_CHECKING, Any

import can

from hil import loopstats, realtime
from hil.bus.spec import DEFAULT_SYSTEM, open_bus, parse_bus_spec
from hil.cli.common import NodeStop, add_can_argument, node_resources, stop_handler
from hil.errors import ConfigError
from hil.joint_card.scaling import DEFAULT_COUNTS_PER_REV, DEFAULT_MONITOR_V_PER_RPM, AxisScale

if TYPE_CHECKING:
    from hil.joint_card.card import JointCard

log = logging.getLogger("hil.card")


def _int(text: str) -> int:
    return int(text, 0)


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("card", help="run a joint controller card (sample loop, D/A, A/D, downloads)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--axis", type=int, required=True, help="axis number, 1-based (card window axis - 1)")
    add_can_argument(parser)
    parser.add_argument("--memory", default=DEFAULT_SYSTEM, metavar="NAME",
                        help=f"global memory name, made by the host (default {DEFAULT_SYSTEM}, the default system's)")
    parser.add_argument("--drive-node", type=_int, help="CANopen node id of this axis's drive (default: the axis)")
    parser.add_argument("--period", type=float, help="sample period in s (default: the memory's, normally 0.001)")
    parser.add_argument("--sync-producer", action="store_true", help="send SYNC every period (one card: axis 1)")
    parser.add_argument("--node-id", type=_int,
                        help="the card's own CANopen node id: boot-up and heartbeat producer (default: none)")
    parser.add_argument("--heartbeat", type=float, default=0.1, help="CANopen heartbeat period in s (with --node-id)")
    parser.add_argument("--gear-ratio", type=float,
                        help="joint units per motor rad (default: the SCARA's 1/100, 1/80, 1/200, 1/75 by axis)")
    parser.add_argument("--gear-ratios", metavar="R1,R2,...",
                        help="the gear ratio of every axis, axis 1 first, for reading the other cards' exchange "
                             "entries (default: the SCARA's; this axis's own is --gear-ratio when given)")
    parser.add_argument("--counts-per-rev", type=int, default=DEFAULT_COUNTS_PER_REV,
                        help=f"encoder counts per motor revolution (default {DEFAULT_COUNTS_PER_REV})")
    parser.add_argument("--monitor-scale", type=float, default=DEFAULT_MONITOR_V_PER_RPM,
                        help=f"drive speed monitor in V/rpm (default {DEFAULT_MONITOR_V_PER_RPM})")
    parser.add_argument("--duration", type=float, help="stop after this many seconds of bus time")
    realtime.add_argument(parser)
    loopstats.add_argument(parser)
    parser.set_defaults(func=run)


def open_card_bus(spec_text: str, sync_producer: bool) -> can.BusABC:
    """The card's bus: a timed client on the emulated bus; the SYNC producer also receives its own frames."""
    spec = parse_bus_spec(spec_text)
    overrides: dict[str, Any] = {}
    if spec.is_emulated and "timed" not in spec.options:
        overrides["timed"] = True
    if sync_producer and "receive_own_messages" not in spec.options:
        overrides["receive_own_messages"] = True
    return open_bus(spec, **overrides)


def run(args: argparse.Namespace) -> int:
    # imported here: the firmware models pull in scipy, which every other hil command can do without
    from hil.joint_card.card import JointCard
    from hil.memory import GlobalMemory

    if not 1 <= args.axis <= 8:
        raise ConfigError(f"--axis must be 1..8, got {args.axis}")
    parse_bus_spec(args.can)  # a bad --can fails before anything opens
    default = AxisScale.for_axis(args.axis)
    scale = AxisScale(ratio=default.ratio if args.gear_ratio is None else args.gear_ratio,
                      counts_per_rev=args.counts_per_rev, monitor_v_per_rpm=args.monitor_scale)
    scales: dict[int, AxisScale] = {}
    if args.gear_ratios:
        try:
            ratios = [float(part) for part in args.gear_ratios.split(",") if part.strip()]
        except ValueError:
            raise ConfigError(f"--gear-ratios {args.gear_ratios!r}: expected comma-separated numbers") from None
        scales = {n: AxisScale(ratio=r, counts_per_rev=args.counts_per_rev, monitor_v_per_rpm=args.monitor_scale)
                  for n, r in enumerate(ratios, start=1)}
        if args.gear_ratio is None and args.axis in scales:
            scale = scales[args.axis]
    card: JointCard | None = None
    loop: loopstats.LoopStats | None = None
    with node_resources(stop_handler(lambda: card)) as resources:
        try:
            mem = GlobalMemory.open(args.memory, side="card", card=args.axis - 1)
            resources.callback(mem.close)
            bus = open_card_bus(args.can, args.sync_producer)
            resources.callback(bus.shutdown)
            card = JointCard(bus, mem, args.axis, args.drive_node, args.period, sync_producer=args.sync_producer,
                             node_id=args.node_id, heartbeat_period=args.heartbeat, scale=scale, scales=scales)
            # real-time once built: a start-up at a node's priority starves the bus server and the launcher
            rt = realtime.apply_for_bus(bus, realtime.Role.CARD, enabled=not args.no_realtime)
            card.loop = loop = loopstats.LoopStats(f"card{args.axis}", card.period, card.timebase.now,
                                                   path=args.loop_stats, extra={"realtime": rt.as_dict()})
            resources.callback(loop.remove)
            log.info("card axis %d on %s, memory %s, drive node %d, period %g s%s (%s)", args.axis, args.can,
                     args.memory, card.drive_node, card.period, ", SYNC producer" if args.sync_producer else "",
                     rt.summary())
            until = None if args.duration is None else card.timebase.now() + args.duration
            try:
                card.run(until=until)
            except NodeStop:
                card.shutdown()
        except NodeStop:
            log.info("card: stopped on signal")
            if card is not None:
                card.shutdown()
    if card is not None:
        fast = card.fast
        print(f"card axis {args.axis}: {card.stats.summary()} compiled_samples={fast.samples if fast else 0} "
              f"handed_back={fast.handed if fast else 0}{' ' + loop.summary() if loop else ''}",
              file=sys.stdout, flush=True)
    return 0
