"""``hil uniq``: one UNIQ joint controller card (N80C196KC, seed 002) as a process (docs/uniq.md).

    hil uniq --axis 3 --can hil:uniq --memory uniq [--routine seed|fixed] [--param kp=0.5]

Every 125 µs, on its amplifier's sensed frame (the bus's ``NAME/amp`` segment): it fills the card's
sensor structure in the global memory (``cardN.sensors``), reads its dual-port RAM (``cardN.dpram``:
torque, drive mode, velocity command), runs current or voltage control and sends the PWM command.
The global memory is made by the host (``hil up``, or ``hil mem create NAME --layout uniq``).
SIGTERM or SIGINT stops it; it then prints one line of counters.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

from hil import loopstats, realtime
from hil.bus.spec import DEFAULT_SYSTEM, open_bus
from hil.cli.amp import amp_segment_spec
from hil.cli.common import NodeStop, add_can_argument, node_resources, raise_stop
from hil.errors import ConfigError
from hil.uniq.link import MAX_AXES, SENSED_ID_BASE

log = logging.getLogger("hil.uniq")


def add_subparser(subparsers: Any) -> None:
    from firmware_models.uniq_voltage import RegenRoutine
    from hil.uniq.params import KEYS

    parser = subparsers.add_parser("uniq", help="run a UNIQ joint controller card (N80C196KC, seed 002)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                   epilog=f"--param keys (the motor the gains are derived from): {', '.join(KEYS)}")
    parser.add_argument("--axis", type=int, required=True, help="axis number, 1-based (card window axis - 1)")
    add_can_argument(parser)
    parser.add_argument("--memory", default=DEFAULT_SYSTEM, metavar="NAME", help="global memory name")
    parser.add_argument("--routine", choices=[r.value for r in RegenRoutine], default=RegenRoutine.SEED.value,
                        help="voltage control's regeneration routine: seed (as delivered, §7.3) or fixed")
    parser.add_argument("--param", action="append", metavar="KEY=VALUE",
                        help="a motor or bus parameter, or kp (repeatable)")
    parser.add_argument("--duration", type=float, help="stop after this many seconds of bus time")
    realtime.add_argument(parser)
    loopstats.add_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from firmware_models.uniq_voltage import RegenRoutine
    from hil.memory import GlobalMemory
    from hil.uniq.card import UniqCard
    from hil.uniq.params import parse_params

    if not 1 <= args.axis <= min(8, MAX_AXES):
        raise ConfigError(f"--axis must be 1..8, got {args.axis}")
    params = parse_params(args.param)
    spec = amp_segment_spec(args.can)
    card: UniqCard | None = None
    loop: loopstats.LoopStats | None = None
    with node_resources(raise_stop) as resources:
        try:
            mem = GlobalMemory.open(args.memory, side="card", card=args.axis - 1)
            resources.callback(mem.close)
            bus = open_bus(spec, can_filters=[{"can_id": SENSED_ID_BASE + args.axis, "can_mask": 0x7FF}])
            resources.callback(bus.shutdown)
            rt = realtime.apply_for_bus(bus, realtime.Role.CARD, enabled=not args.no_realtime)
            card = UniqCard(bus, mem, args.axis, params, RegenRoutine(args.routine))
            loop = loopstats.LoopStats(f"uniq{args.axis}", card.period, card.timebase.now, path=args.loop_stats,
                                       extra={"realtime": rt.as_dict()})
            resources.callback(loop.remove)
            log.info("UNIQ card axis %d on %s, memory %s, routine %s (%s)", args.axis, spec, args.memory,
                     args.routine, rt.summary())
            until = None if args.duration is None else card.timebase.now() + args.duration
            card.run(until=until, loop=loop)
        except NodeStop:
            log.info("UNIQ card: stopping on signal")
    if card is not None:
        print(f"uniq card axis {args.axis}: {card.stats.summary()}{' ' + loop.summary() if loop else ''}",
              file=sys.stdout, flush=True)
    return 0
