"""``hil amp``: one UNIQ axis's PWM amplifier and brushless motor as a process (seed 002, docs/uniq.md).

    hil amp --axis 3 --can hil:uniq [--param inductance=158e-6] [--mech-period 0.001]

It joins the bus's ``NAME/amp`` segment (its card) and ``NAME/mech`` (the plant), as a timed client,
waits for the plant's first shaft state, then runs the card's 125 µs periods: sensed values out, the
card's PWM command in, the model advanced exactly per switching interval, the mean motor torque of
every plant period to the plant. No command for --watchdog card periods: power off, phases shorted.
SIGTERM or SIGINT stops it; it then prints one line of counters.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from typing import Any

from hil import loopstats, realtime
from hil.bus.spec import BusSpec, open_bus, parse_bus_spec
from hil.cli.common import NodeStop, add_can_argument, node_resources, raise_stop
from hil.errors import ConfigError
from hil.plant.link import SEGMENT as MECH_SEGMENT
from hil.uniq.link import MAX_AXES, SEGMENT

log = logging.getLogger("hil.amp")


def amp_segment_spec(text: str) -> BusSpec:
    """``hil:NAME`` (or ``hil:NAME/amp``) as the amp segment's spec, a timed client of its clock."""
    spec = parse_bus_spec(text)
    if not spec.is_emulated:
        raise ConfigError(f"--can {text!r}: the amplifier's links are segments of the emulated bus (hil:NAME)")
    name = spec.channel.partition("/")[0]
    options = dict(spec.options)
    options.setdefault("timed", True)
    return replace(spec, channel=f"{name}/{SEGMENT}", options=options)


def add_subparser(subparsers: Any) -> None:
    from hil.uniq.amp_process import WATCHDOG_PERIODS
    from hil.uniq.params import KEYS

    parser = subparsers.add_parser("amp", help="run a UNIQ PWM amplifier and motor (seed 002), one per axis",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                   epilog=f"--param keys: {', '.join(KEYS)}")
    parser.add_argument("--axis", type=int, required=True, help=f"axis number 1..{MAX_AXES}")
    add_can_argument(parser)
    parser.add_argument("--param", action="append", metavar="KEY=VALUE",
                        help="a motor or bus parameter (repeatable; defaults: hil/amplifier/params.py)")
    parser.add_argument("--mech-period", type=float, default=1e-3,
                        help="the plant's period in s, a whole number of 125 us card periods")
    parser.add_argument("--watchdog", type=int, default=WATCHDOG_PERIODS,
                        help="card periods without a command before the power goes off")
    parser.add_argument("--duration", type=float, help="stop after this many seconds of bus time")
    realtime.add_argument(parser)
    loopstats.add_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.amplifier import CARD_SAMPLE_PERIOD
    from hil.uniq.amp_process import AmpProcess, check_periods, shaft_filters
    from hil.uniq.params import parse_params

    if not 1 <= args.axis <= MAX_AXES:
        raise ConfigError(f"--axis must be 1..{MAX_AXES}, got {args.axis}")
    check_periods(CARD_SAMPLE_PERIOD, args.mech_period, args.watchdog)  # before anything opens
    params = parse_params(args.param)
    spec = amp_segment_spec(args.can)
    process: AmpProcess | None = None
    loop: loopstats.LoopStats | None = None
    with node_resources(raise_stop) as resources:
        try:
            bus = open_bus(spec, extra_segments=MECH_SEGMENT, can_filters=shaft_filters(args.axis))
            resources.callback(bus.shutdown)
            rt = realtime.apply_for_bus(bus, realtime.Role.DRIVE, enabled=not args.no_realtime)
            process = AmpProcess(bus, args.axis, params, mech_period=args.mech_period, watchdog=args.watchdog)
            loop = loopstats.LoopStats(f"amp{args.axis}", process.period, process.timebase.now,
                                       path=args.loop_stats, extra={"realtime": rt.as_dict()})
            resources.callback(loop.remove)
            log.info("amplifier axis %d on %s + %s (%s)", args.axis, spec, MECH_SEGMENT, rt.summary())
            until = None if args.duration is None else process.timebase.now() + args.duration
            process.run(until=until, loop=loop)
        except NodeStop:
            log.info("amplifier: stopping on signal")
    if process is not None:
        print(f"amp axis {args.axis}: {process.stats.summary()}{' ' + loop.summary() if loop else ''}",
              file=sys.stdout, flush=True)
    return 0
