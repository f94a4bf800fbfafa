"""``hil sync``: the SYNC producer as a node of its own (hil.sync_producer).

    hil sync --can hil:lab --period 0.001 [--counter 16] [--duration 5] [--no-realtime]

It sends CANopen SYNC at exactly k T of the bus clock: paced, from its own CLOCK_MONOTONIC timer
(real-time scheduled when permitted, hil.realtime); lock-step, as a timed client of the emulated
clock. SIGTERM or SIGINT stops it; it then prints one line of counters.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import Any

from hil import loopstats, realtime
from hil.cli.common import NodeStop, add_can_argument, node_resources, stop_handler
from hil.errors import ConfigError

log = logging.getLogger("hil.sync")


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("sync", help="send CANopen SYNC every period, from its own timer",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_can_argument(parser)
    parser.add_argument("--period", type=float, default=1e-3, help="SYNC period in s (default 0.001)")
    parser.add_argument("--counter", type=int, default=0, metavar="N",
                        help="CiA 301 SYNC counter overflow value 2..240 (default 0: SYNC without data)")
    parser.add_argument("--duration", type=float, help="stop after this many seconds of bus time")
    realtime.add_argument(parser)
    loopstats.add_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.bus.spec import open_bus, parse_bus_spec
    from hil.loopstats import LoopStats
    from hil.realtime import Role, apply_for_bus
    from hil.sync_producer import LATE_FRACTION, SyncProducer

    if not args.period > 0:
        raise ConfigError(f"--period must be positive, got {args.period}")
    spec = parse_bus_spec(args.can)
    overrides: dict[str, Any] = {}
    if spec.is_emulated:
        overrides["client_name"] = f"sync-{os.getpid()}"
        if "timed" not in spec.options:
            overrides["timed"] = True  # takes part in a lock-step clock; harmless when paced
    producer: SyncProducer | None = None
    loop: LoopStats | None = None
    with node_resources(stop_handler(lambda: producer)) as resources:
        try:
            bus = open_bus(spec, **overrides)
            resources.callback(bus.shutdown)
            producer = SyncProducer(bus, args.period, counter=args.counter)
            # real-time once built: a start-up at a node's priority starves the bus server and the launcher
            rt = apply_for_bus(bus, Role.SYNC, enabled=not args.no_realtime)
            loop = LoopStats("sync", args.period, producer.timebase.now, late_after=LATE_FRACTION * args.period,
                             path=args.loop_stats, extra={"realtime": rt.as_dict()})
            resources.callback(loop.remove)
            producer.loop = loop
            log.info("SYNC every %g s on %s (%s; %s)", args.period, spec,
                     "lock-step" if producer.lockstep else "paced", rt.summary())
            until = None if args.duration is None else producer.timebase.now() + args.duration
            producer.run(until=until)
        except NodeStop:
            log.info("sync: stopped on signal")
    if producer is not None:
        print(f"sync: {producer.stats.summary()} {loop.summary() if loop else ''}".rstrip(), file=sys.stdout,
              flush=True)
    return 0
